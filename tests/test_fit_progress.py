"""The fit's progress: its stages logged at INFO, as lines, as a bar with an ETA, or nothing
(``labrig fit --progress`` / ``--quiet``, ``fit_archive(progress=...)``)."""

from __future__ import annotations

import io
import logging

import numpy as np
import pytest

import labrig
from labrig.cli import main
from labrig.fit import FitOptions, FitProgress, fit_archive
from labrig.fit import progress as fit_progress
from labrig.fit.synthetic import SyntheticCampaign, write_synthetic_campaign
from labrig.physics.params import load_motor

#: a short scan, one start, one pass: every stage of the procedure, in seconds
FAST = FitOptions(search_points=2, search_starts=1, search_refine_nfev=2, max_passes=1,
                  max_nfev=3, viscous="fixed")


class Tty(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A small synthetic campaign of the paper motor: 8 amplitude, 4 preload, 4 load points."""
    path = tmp_path_factory.mktemp("progress") / "small.h5"
    spec = SyntheticCampaign(amplitude_frequencies_hz=tuple(np.linspace(1000, 5000, 8)),
                             preload_targets_n=(3.0, 5.0, 7.0, 9.0), directions=(1,),
                             n_loads=4, measure_cycles=40, mechanical_preload_n=6.0)
    write_synthetic_campaign(path, load_motor("paper"), spec, seed=3)
    return path


def _stages(lines):
    return [line.split("labrig fit: ", 1)[1].split(":", 1)[0].split(" (")[0]
            for line in lines if line.startswith("labrig fit: ")]


def test_cli_prints_one_line_per_stage_with_lines(small, capsys):
    assert main(["fit", str(small), "--no-write", "--json", "--progress", "lines"]) == 0
    captured = capsys.readouterr()
    info = __import__("json").loads(captured.out)["info"]
    lines = captured.err.splitlines()
    # the procedure's own record of what it did: one scan, its starts, the local passes
    search = info["passes"][0]
    n_passes = sum(isinstance(p["pass"], int) for p in info["passes"])
    assert search["pass"] == "global search" and n_passes >= 1
    assert _stages(lines) == ["scan", "starts"] + ["local pass"] * n_passes + ["done"]
    assert f"labrig fit: scan: {search['candidates']} candidates" in captured.err
    assert f"labrig fit: starts: {search['starts']} short local fits" in captured.err
    assert f"labrig fit: local pass: {n_passes}, " in captured.err
    assert lines[-1].startswith("labrig fit: done (")


def test_cli_quiet_prints_nothing_on_stderr(small, capsys):
    assert main(["fit", str(small), "--no-write", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    assert "reduced chi2" in captured.out


def test_bad_progress_value_refused(small, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["fit", str(small), "--progress", "loud"])
    assert exc.value.code == 2
    assert "--progress" in capsys.readouterr().err
    with pytest.raises(ValueError, match="progress = 'loud'; allowed"):
        fit_archive(small, progress="loud")


def test_stages_logged_at_info(small, caplog):
    with caplog.at_level(logging.INFO, logger="labrig.fit"):
        result = labrig.fit_archive(small, options=FAST, write=False, progress=False)
    records = [r for r in caplog.records if hasattr(r, "fit_stage")]
    assert all(r.levelno == logging.INFO and r.name == "labrig.fit" for r in records)
    n_passes = sum(isinstance(p["pass"], int) for p in result.info["passes"])
    assert n_passes == 1                                   # FAST allows one pass
    assert [r.fit_stage for r in records] == ["scan", "starts", "local pass"]
    assert records[0].getMessage() == "scan: 3 candidates"  # 2 Sobol points and the nominal
    one = result.info["passes"][-1]  # the pass's own record of the points it used
    assert records[2].getMessage() == (f"local pass: 1, {one['n_amplitude']} + "
                                       f"{one['n_velocity']} points")


def test_bar_on_a_terminal_shows_the_stage_and_an_eta(small):
    out = Tty()
    shown = []
    fit_archive(small, options=FAST, progress=FitProgress("bar", out,
                                                          [lambda n, d: shown.append(n)]))
    text = out.getvalue()
    frames = text.replace("\n", "\r").split("\r")
    assert any(f.startswith("fit: scan: 3 candidates:") and "ETA" in f for f in frames)
    assert frames[-2].startswith("fit: done: 100%")        # closed full, then a newline
    assert shown == ["scan", "starts", "local pass"]


def test_bar_is_silent_when_not_a_terminal(small):
    out = io.StringIO()
    fit_archive(small, options=FAST, progress=FitProgress("bar", out))
    assert out.getvalue() == ""


def test_bar_total_drops_planned_stages_that_never_came_and_adds_unplanned_ones():
    """Weights by hand: scan 5, starts 12, three passes of 5 planned (32); two
    passes come, then an unplanned ladder step of its own weight (the third pass stays planned
    until the fit ends)."""
    w = fit_progress.STAGE_WEIGHTS
    out = Tty()
    with fit_progress.display(FitProgress("bar", out)) as shown:
        fit_progress.plan(FitOptions())
        assert shown.total == pytest.approx(w["scan"] + w["starts"]
                                            + 3 * w["local pass"])
        for name in ("scan", "starts", "local pass", "local pass"):
            fit_progress.stage(name)
        assert shown.done == pytest.approx(w["scan"] + w["starts"]
                                           + w["local pass"])
        fit_progress.stage("ladder", "+ rail friction")    # unplanned: one call adds it
        assert shown.total == pytest.approx(w["scan"] + w["starts"]
                                            + 3 * w["local pass"] + w["ladder"])
    assert shown.done == shown.total == pytest.approx(w["scan"] + w["starts"]
                                                      + 2 * w["local pass"] + w["ladder"])
    assert [s[0] for s in shown.stages][-1] == "ladder"
    assert "fit: ladder: + rail friction" in out.getvalue()


def test_no_search_plan_drops_the_scan():
    with fit_progress.display(FitProgress("none")) as shown:
        fit_progress.plan(FitOptions(global_search=False, max_passes=1))
        assert shown.total == fit_progress.STAGE_WEIGHTS["local pass"]
        fit_progress.stage("local pass")
        fit_progress.stage("local pass")   # the second adds its weight
    assert shown.total == 2 * fit_progress.STAGE_WEIGHTS["local pass"]


def test_interrupted_fit_closes_the_display_as_interrupted():
    out = io.StringIO()
    with pytest.raises(KeyboardInterrupt):
        with fit_progress.display("lines", out):
            fit_progress.stage("scan", "3 candidates")
            raise KeyboardInterrupt
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("labrig fit: scan: 3 candidates (")
    assert lines[-1].startswith("labrig fit: interrupted (")
    fit_progress.stage("scan")  # no display any more: only logged, nothing printed
    assert out.getvalue().splitlines() == lines


def test_bar_is_a_widget_in_a_notebook(small, tmp_path):
    """In a real kernel (nbclient + ipykernel) the fit's bar is a Jupyter widget, ending at
    "done"."""
    import nbformat
    from nbclient import NotebookClient

    code = ("import labrig\nfrom labrig.fit import FitOptions\n"
            f"fit = labrig.fit_archive({str(small)!r}, write=False, options=FitOptions("
            "search_points=2, search_starts=1, search_refine_nfev=2, max_passes=1, "
            "max_nfev=3, viscous='fixed'))")
    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(code)])
    NotebookClient(nb, timeout=240, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = nb.cells[0].outputs
    assert not [o for o in outputs if o.output_type == "error"], outputs
    widgets = [o for o in outputs
               if "application/vnd.jupyter.widget-view+json" in o.get("data", {})]
    assert len(widgets) == 1, outputs
    states = nb.metadata.get("widgets", {}).get(
        "application/vnd.jupyter.widget-state+json", {}).get("state", {})
    values = [s["state"].get("value") for s in states.values()]
    texts = [v.replace("\u2007", " ") for v in values if isinstance(v, str)]
    assert any(t.startswith("fit: done: 100%") for t in texts), texts
    # the bar's end: scan, starts and FAST's one pass, by their weights
    w = fit_progress.STAGE_WEIGHTS
    assert w["scan"] + w["starts"] + w["local pass"] in values
