"""Adaptive preload runs on the simulated bench, end to end: a simulated motor other than the
loop's nominal one is recovered; the choices are a function of the stored points (an
interrupted run resumed chooses what the uninterrupted one chose); the stop reason is stored;
an unreachable target is named with the run that would help; bad options are one error line."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labrig import store
from labrig.adaptive.cli import AdaptiveRunEngine, make_protocol
from labrig.adaptive.estimator import NAMES
from labrig.adaptive.loop import DECISION_COLUMNS, MIN_DEGREES_OF_FREEDOM
from labrig.bench.bench import connect
from labrig.bench.config import load_bench
from labrig.cli import main

TRUTH = {"k3_n_per_m": 3.0e9, "mu": 0.4}   # the simulated motor; the loop starts from paper
SETS = {"preload_step_n": "1.0"}
ADAPTIVE = {"adaptive": True, "adaptive_target": "k3=0.5%,mu=0.2%", "adaptive_max_points": 5,
            "adaptive_motor": "paper"}
SETTING = ["preload_target_n", "direction"]


@pytest.fixture(scope="module")
def bench_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("adaptive")
    (folder / "truth.toml").write_text('base = "paper"\nk3_n_per_m = 3.0e9\nmu = 0.4\n')
    text = load_bench().text
    assert 'motor = "paper"' in text
    path = folder / "bench.toml"
    # absolute: a resumed run reads the bench file stored in the archive
    path.write_text(text.replace('motor = "paper"', f'motor = "{folder / "truth.toml"}"'))
    return path


@pytest.fixture(scope="module")
def uninterrupted(bench_file):
    out = bench_file.parent / "whole.h5"
    status = main(["run", "preload", "--sim", "--bench", str(bench_file), "--seed", "7",
                   "--adaptive", "--target", "k3=0.5%,mu=0.2%", "--max-points", "5",
                   "--set", "adaptive_motor=paper", "--set", "preload_step_n=1.0",
                   "--progress", "none", "--out", str(out)])
    assert status == 0
    with store.open(out, "r") as a:
        run = a.runs[-1]
        return run.parameters, run.points, dict(run.summary), run.status


def test_the_run_records_why_each_point_was_chosen_with_units(uninterrupted):
    params, points, summary, status = uninterrupted
    assert status == "complete" and len(points) == 5
    units = points.attrs["units"]
    assert {c: units[c] for c in DECISION_COLUMNS} == DECISION_COLUMNS
    coarse = points["adaptive_coarse"].to_numpy()
    # three coarse points, then by the criterion (0) or, while the estimate is on a bound of
    # the fit's range, exploring (2)
    assert coarse[:3].tolist() == [1, 1, 1] and set(coarse[3:]) <= {0, 2} and 0 in coarse
    # the coarse points spread over the range; the chosen ones carry their criterion and sigma
    assert points["preload_target_n"][:3].tolist() == [1.0, 7.0, 12.0]
    chosen = points[coarse == 0]
    assert (chosen["criterion_per_s"] > 0).all()
    assert np.allclose(chosen["criterion_per_s"], chosen["criterion_gain"]
                       / chosen["cost_model_s"])
    assert chosen[["sigma_rel_k3", "sigma_rel_mu"]].notna().all().all()
    # the bench time: the clock's per point, summed
    assert np.allclose(np.cumsum(points["point_bench_time_s"]), points["bench_time_s"])
    assert summary["adaptive_stop"].startswith("max points (5) reached")


def test_the_final_estimate_recovers_the_simulated_motor_not_the_nominal(uninterrupted):
    _, _, summary, _ = uninterrupted
    for name, truth in TRUTH.items():
        value, sigma = summary[f"adaptive_{name}"], summary[f"adaptive_sigma_{name}"]
        assert math.isfinite(sigma) and sigma > 0
        assert abs(value - truth) <= 3 * sigma, (name, value, sigma, truth)
    # the nominal (paper: k3 2e9, mu 0.3) is not what it found
    assert abs(summary["adaptive_mu"] - 0.3) > 3 * summary["adaptive_sigma_mu"]


def test_a_resumed_run_chooses_what_the_uninterrupted_one_chose(bench_file, uninterrupted):
    params, whole, _, _ = uninterrupted
    out = bench_file.parent / "broken.h5"
    seen = []

    def interrupt(event):
        if event.kind == "point":
            seen.append(dict(event.values))
            if event.index == 3:  # the first chosen point is recorded, then Ctrl-C
                raise KeyboardInterrupt

    proto = make_protocol("preload", SETS, ADAPTIVE)
    with store.locked(out) as archive, connect(bench_file, sim=True, seed=7) as bench:
        result = AdaptiveRunEngine(bench, archive, observers=[interrupt], progress=False).run(
            proto)
    assert result.status == "aborted"
    with store.open(out, "r") as a:
        assert len(a.runs[-1].points) == 4  # the recorder kept the interrupted point
    # the choice travels with the engine's point events (live view, progress)
    assert "sigma_rel_k3" in seen[-1] and "criterion_per_s" in seen[-1]
    assert main(["run", "--resume", str(out), "--progress", "none"]) == 0
    with store.open(out, "r") as a:
        run = a.runs[-1]
        resumed, stored_params = run.points, run.parameters
    assert stored_params == params and len(resumed) == 5
    # the same bench seed: the points before the interruption are the same measurements ...
    assert np.array_equal(resumed[:4][SETTING], whole[:4][SETTING])
    # ... so the first point after the resume is chosen exactly as without the interruption
    cols = SETTING + [c for c in DECISION_COLUMNS if c not in
                      ("point_bench_time_s", "bench_time_s", "bench_time_model_s")]
    assert resumed.iloc[4][cols].tolist() == pytest.approx(whole.iloc[4][cols].tolist(),
                                                           rel=1e-12, nan_ok=True)


def test_an_unreachable_target_is_named_with_the_run_that_would_help(tmp_path):
    # at 10-12 N the paper motor is stalled by its tangential stiffness: the speed is ~0 and
    # says nothing about k3 or mu; the loop judges a target once the fit of its four parameters
    # (k3, mu, gamma, force gain) has three degrees of freedom: after 7 points
    proto = make_protocol("preload", {"preload_start_n": 10.0, "preload_stop_n": 12.0,
                                      "both_directions": False},
                          {**ADAPTIVE, "adaptive_target": "k3=3%,mu=3%",
                           "adaptive_max_points": 12})
    with store.locked(tmp_path / "x.h5") as archive, connect(None, sim=True) as bench:
        result = AdaptiveRunEngine(bench, archive, progress=False).run(proto)
    assert len(NAMES) == 4 and MIN_DEGREES_OF_FREEDOM == 3
    assert result.status == "complete" and result.n_points == 7
    stop = result.summary["adaptive_stop"]
    assert "k3 = 3 % is not reachable from preload points" in stop
    assert "an amplitude_frequency run" in stop and "a mechanical run" in stop


@pytest.mark.parametrize("argv, message", [
    (["run", "preload", "--sim", "--target", "k3=3%"], "--target need --adaptive"),
    (["run", "preload", "--sim", "--adaptive", "--target", "k3=300%"], "--target 'k3=300%'"),
    (["run", "preload", "--sim", "--adaptive", "--budget", "soon"], "--budget 'soon'"),
    (["run", "frequency_speed", "--sim", "--adaptive"], "has no adaptive variant"),
    (["campaign", "--sim", "--max-points", "3"], "--max-points need --adaptive"),
])
def test_bad_adaptive_options_are_one_error_line(argv, message, tmp_path, capsys):
    assert main([*argv, "--out", str(tmp_path / "x.h5")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("labrig: error:") and message in err[0]
    assert not (tmp_path / "x.h5").exists()


def test_an_adaptive_mechanical_run_chooses_loads_and_recovers_mu(tmp_path):
    proto = make_protocol("mechanical", {"load_max_n": 0.6, "load_step_n": 0.05},
                          {**ADAPTIVE, "adaptive_max_points": 8,
                           "adaptive_target": "k3=3%,mu=1%"})
    with store.locked(tmp_path / "m.h5") as archive, connect(None, sim=True) as bench:
        result = AdaptiveRunEngine(bench, archive, progress=False).run(proto)
    # a target is judged from the 7th point on (four parameters, three degrees of freedom)
    assert result.status == "complete" and result.n_points in (7, 8)
    with store.open(tmp_path / "m.h5", "r") as a:
        run = a.runs[-1]
        points = run.points
        assert run.protocol == "mechanical"  # read by the fit and the report as one
    assert points["load_target_n"][:3].tolist() == [0.0, 0.3, 0.6]
    assert set(points["adaptive_coarse"].iloc[3:]) <= {0.0, 2.0}
    assert set(points["load_target_n"].iloc[3:]) <= set(np.round(np.arange(13) * 0.05, 12))
    s = result.summary
    said = s["adaptive_stop"] + s.get("adaptive_notes", "")
    # speed vs load at one preload says ~nothing about k3: said, with the runs that would help
    assert "k3 = 3 % is not reachable from mechanical points" in said
    assert "amplitude_frequency run" in said
    # the simulated motor is the nominal paper here: mu = 0.3
    assert abs(s["adaptive_mu"] - 0.3) <= 3 * s["adaptive_sigma_mu"]


def test_the_budget_stops_the_run_before_a_point_it_cannot_pay_for(tmp_path, capsys):
    out = tmp_path / "b.h5"
    # no preload-change cost in the model: a point is settle + window + overhead = 1.25 s;
    # the simulated operator's tries take 2 s of bench clock each
    assert main(["run", "preload", "--sim", "--adaptive", "--budget", "6s",
                 "--set", "adaptive_preload_change_s=0", "--set", "adaptive_motor=paper",
                 "--progress", "none", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "adaptive_stop = budget 6 s of bench time spent" in printed
    assert "points in the order chosen" in printed
    with store.open(out, "r") as a:
        run = a.runs[-1]
        points, summary = run.points, dict(run.summary)
    spent = float(points["bench_time_s"].iloc[-1])
    assert summary["adaptive_stop"].startswith("budget 6 s")
    # every point was affordable when chosen; the next one would not have been
    before = np.r_[0.0, points["bench_time_s"].to_numpy()[:-1]]
    assert (before + 1.25 <= 6.0 + 1e-9).all() and spent + 1.25 > 6.0
    assert (tmp_path / "b-run-0001-adaptive.png").exists()


def test_an_adaptive_campaign_makes_amplitude_preload_and_mechanical_adaptive(tmp_path):
    from labrig.campaign import run_campaign

    out = tmp_path / "c.h5"
    result = run_campaign(
        None, sim=True, out=out, progress=False, fit=False, report=False,
        overrides={"amplitude_frequency": {"n_frequencies": 4},
                   "frequency_speed": {"n_frequencies": 2},
                   "step_resolution": {"cycles_list": "5,10"}},
        adaptive={**ADAPTIVE, "adaptive_max_points": 4})
    assert [r.status for r in result.runs] == ["complete"] * 5
    with store.open(out, "r") as a:
        kinds = {r.protocol: bool(r.parameters.get("adaptive")) for r in a.runs}
        stops = {r.protocol: dict(r.summary).get("adaptive_stop", "") for r in a.runs}
        prior = {r.protocol: dict(r.summary).get("adaptive_prior_runs", "") for r in a.runs}
        n = {r.protocol: len(r.points) for r in a.runs}
    assert kinds == {"amplitude_frequency": True, "preload": True, "mechanical": True,
                     "frequency_speed": False, "step_resolution": False}
    assert stops["preload"].startswith("max points (4)") and stops["mechanical"]
    # each adaptive run fits the earlier adaptive-capable runs' points with its own
    assert n["amplitude_frequency"] == 4 and prior["amplitude_frequency"] == ""
    assert prior["preload"] == "run-0001 (amplitude_frequency, 4 points)"
    assert prior["mechanical"] == ("run-0001 (amplitude_frequency, 4 points), "
                                   f"run-0002 (preload, {n['preload']} points)")


def test_the_report_links_the_sigma_figure_and_the_sequence(uninterrupted, bench_file, tmp_path):
    """write_adaptive_figures puts the run's figure beside the report and a section in its
    index.html linking it, with the points in the order chosen."""
    from labrig.adaptive.report import write_adaptive_figures

    archive = bench_file.parent / "whole.h5"
    (tmp_path / "index.html").write_text("<html><body><h1>report</h1></body></html>")
    figures = write_adaptive_figures(archive, tmp_path)
    assert [f.name for f in figures] == ["run-0001-adaptive.png"] and figures[0].stat().st_size
    page = (tmp_path / "index.html").read_text()
    assert page.index("<h1>report</h1>") < page.index('<section id="adaptive">') \
        < page.index("</body>")
    assert '<img src="run-0001-adaptive.png"' in page
    _, points, _, _ = uninterrupted
    # one line per point in the order chosen, the first coarse at 1 N
    rows = page.split("<pre>")[1].split("</pre>")[0].splitlines()[1:]
    assert len(rows) == len(points) and rows[0].split()[:2] == ["1", "1"]
    assert "coarse" in rows[0]


@pytest.mark.parametrize("protocol, first_s", [("amplitude_frequency", 3.28),
                                               ("mechanical", 21.25)])
def test_a_budget_below_the_first_point_ends_the_run_with_no_point_and_says_so(
        protocol, first_s, tmp_path, capsys):
    # the first point's modelled cost: amplitude at 500 Hz max(100 cycles, 0.15 s) + 40
    # cycles + 1 s overhead + 2 s frequency change; mechanical 0.05 s settle + 0.2 s window +
    # 1 s + 20 s load change
    out = tmp_path / "b.h5"
    assert main(["run", protocol, "--sim", "--adaptive", "--budget", "1s", "--progress",
                 "none", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    stop = (f"budget 1 s of bench time is less than the first point's modelled "
            f"{first_s:.3g} s")
    assert f"adaptive_stop = {stop}" in printed
    with store.open(out, "r") as a:
        run = a.runs[-1]
        assert run.status == "complete" and len(run.points) == 0
        assert dict(run.summary)["adaptive_stop"] == stop
