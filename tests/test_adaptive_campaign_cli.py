"""``labrig campaign --sim --adaptive`` as a user runs it (a subprocess into a fresh folder):
the exit status, each adaptive run's stop reason printed and stored (``adaptive_stop``), the
points recorded in the order chosen with why, and the report's "Adaptive runs" section linking
each run's figure with that order (docs/adaptive.md)."""

from __future__ import annotations

import html
import re
import subprocess
import sys

import numpy as np
import pytest

from labrig import store

#: the adaptive protocols of the campaign, in its order, with the column of their setting
SETTING = {"amplitude_frequency": "frequency_hz", "preload": "preload_target_n",
           "mechanical": "load_target_n"}
MAX_POINTS = 4   # three coarse points, then one chosen by the loop in each adaptive run


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    folder = tmp_path_factory.mktemp("adaptive-campaign")
    proc = subprocess.run(
        [sys.executable, "-m", "labrig", "campaign", "--sim", "--adaptive", "--max-points",
         str(MAX_POINTS), "--target", "k3=3%,mu=3%", "--seed", "5", "--progress", "none",
         "--out", "c.h5"],
        cwd=folder, capture_output=True, text=True, timeout=900)
    with store.open(folder / "c.h5", "r") as archive:
        runs = [(r.name, r.protocol, dict(r.parameters), dict(r.summary), r.points, r.status)
                for r in archive.runs]
    return folder, proc, runs


def _adaptive(runs):
    return [r for r in runs if r[2].get("adaptive")]


def test_the_campaign_completes_with_three_adaptive_runs(campaign):
    _, proc, runs = campaign
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert [r[5] for r in runs] == ["complete"] * len(runs)
    assert [r[1] for r in _adaptive(runs)] == list(SETTING)
    # the grid protocols stay grids
    assert {r[1] for r in runs if not r[2].get("adaptive")} == {"frequency_speed",
                                                               "step_resolution"}


def test_each_stop_reason_is_printed_and_stored(campaign):
    _, proc, runs = campaign
    for name, protocol, params, summary, points, _ in _adaptive(runs):
        stop = summary["adaptive_stop"]
        assert params["adaptive_max_points"] == MAX_POINTS
        # printed under the run's line, as stored
        assert f"      adaptive_stop = {stop}\n" in proc.stdout
        line = next(x for x in proc.stdout.splitlines() if x.strip().startswith(name))
        assert f"{len(points)} points" in line
        if len(points) == MAX_POINTS:  # no judgement before 7 points: the limit stopped it
            assert stop.startswith(f"max points ({MAX_POINTS}) reached: sigma(k3)/k3 = ")
        else:  # fewer: judged from 7 points of the runs together (docs: the stop rules)
            assert stop.startswith(f"targets reached after {len(points)} points") or (
                "is not reachable from" in stop and "would help" in stop), stop
        # the sigmas the reason states are the stored final estimate's
        said = re.findall(r"sigma\((k3|mu)\)/\1 = ([0-9.e+-]+) %", stop)
        for short, pct in said:
            full = {"k3": "k3_n_per_m", "mu": "mu"}[short]
            rel = summary[f"adaptive_sigma_{full}"] / summary[f"adaptive_{full}"]
            assert float(pct) == pytest.approx(100 * rel, rel=5e-3, abs=5e-3)


def test_later_adaptive_runs_fit_the_earlier_runs_points(campaign):
    _, proc, runs = campaign
    (a, p, m) = _adaptive(runs)
    assert "adaptive_prior_runs" not in a[3]
    assert p[3]["adaptive_prior_runs"] == f"{a[0]} (amplitude_frequency, {len(a[4])} points)"
    assert m[3]["adaptive_prior_runs"] == (f"{a[0]} (amplitude_frequency, {len(a[4])} "
                                           f"points), {p[0]} (preload, {len(p[4])} points)")
    assert f"      adaptive_prior_runs = {m[3]['adaptive_prior_runs']}\n" in proc.stdout


def test_points_are_recorded_in_the_order_chosen_with_why(campaign):
    _, _, runs = campaign
    for name, protocol, params, summary, points, _ in _adaptive(runs):
        how = points["adaptive_coarse"].to_numpy()
        setting = points[SETTING[protocol]].to_numpy(float)
        # three coarse points first, spread over the range, ends included
        assert how[:3].tolist() == [1, 1, 1]
        if protocol == "preload":
            ends = params["preload_start_n"], params["preload_stop_n"]
        elif protocol == "mechanical":
            ends = 0.0, params["load_max_n"]
        else:
            ends = params["frequency_start_hz"], params["frequency_stop_hz"]
        assert setting[0] == pytest.approx(ends[0]) and setting[2] == pytest.approx(ends[1])
        assert ends[0] < setting[1] < ends[1]
        chosen = points.iloc[3:]
        assert set(chosen["adaptive_coarse"]) <= {0.0, 2.0}
        by_criterion = chosen[chosen["adaptive_coarse"] == 0]
        # why: the criterion per second of bench time is the gain over the modelled cost ...
        assert np.allclose(by_criterion["criterion_per_s"],
                           by_criterion["criterion_gain"] / by_criterion["cost_model_s"])
        assert (by_criterion["criterion_per_s"] > 0).all()
        # ... made at an estimate with its sigmas, recorded with the point
        assert chosen[["sigma_rel_k3", "sigma_rel_mu", "estimate_k3_n_per_m",
                       "estimate_mu"]].notna().all().all()
        # the bench time: the model's costs and the clock's per point, each summed in order
        assert np.allclose(np.cumsum(points["cost_model_s"]), points["bench_time_model_s"])
        assert np.allclose(np.cumsum(points["point_bench_time_s"]), points["bench_time_s"])


def test_the_report_links_each_figure_with_the_order_chosen(campaign):
    folder, proc, runs = campaign
    report = folder / "c-report"
    assert "\nreport c-report/index.html\n" in proc.stdout  # beside the archive given
    page = (report / "index.html").read_text(encoding="utf-8")
    assert page.count('<section id="adaptive"><h2>Adaptive runs</h2>') == 1
    section = page.split('<section id="adaptive">')[1].split("</section>")[0]
    for name, protocol, _, summary, points, _ in _adaptive(runs):
        figure = report / f"{name}-adaptive.png"
        assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f'<a href="{figure.name}"><img src="{figure.name}"' in section
        part = section.split(f"<h3>{name} {protocol}</h3>")[1].split("<h3>")[0]
        assert html.escape(summary["adaptive_stop"]) in part
        rows = part.split("<pre>")[1].split("</pre>")[0].splitlines()[1:]
        # one row per point, in the archive's order: number, setting, how it was chosen
        assert [int(r.split()[0]) for r in rows] == list(range(1, len(points) + 1))
        shown = [float(r.split()[1]) for r in rows]
        assert shown == pytest.approx(points[SETTING[protocol]].tolist(), rel=1e-3)
        hows = {0: "criterion", 1: "coarse", 2: "explore"}
        assert [hows[int(c)] in r for r, c in zip(rows, points["adaptive_coarse"])] \
            == [True] * len(rows)
