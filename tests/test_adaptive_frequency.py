"""Frequency-adaptive amplitude runs on the simulated bench, with a simulated motor other than
the loop's nominal (paper): each drive frequency is chosen among the range's, records why and
costs what the bench-time model says; amplitude points alone cannot tell k3 from the force
gain (the run says so and names the preload run), a preload run after it fits both kinds of
points and recovers k3 to a few percent; an interrupted run resumed chooses what the
uninterrupted one chose."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labrig import store
from labrig.adaptive.cli import AdaptiveRunEngine, make_protocol
from labrig.adaptive.estimator import LoopModel
from labrig.adaptive.loop import DECISION_COLUMNS
from labrig.adaptive.protocols import run_observations
from labrig.bench.bench import connect
from labrig.bench.config import load_bench
from labrig.cli import main
from labrig.physics.params import load_motor

#: the simulated motor; the loop starts from paper (k3 2e9 N/m, mu 0.3, force gain 0.076 N/V)
TRUTH = {"k3_n_per_m": 3.0e9, "mu": 0.4, "force_gain_n_per_v": 0.07}
ADAPTIVE = {"adaptive": True, "adaptive_target": "k3=3%,mu=3%", "adaptive_motor": "paper"}
FREQUENCIES = np.geomspace(500.0, 5000.0, 30)  # the protocol's default range


@pytest.fixture(scope="module")
def bench_file(tmp_path_factory):
    folder = tmp_path_factory.mktemp("adaptive_frequency")
    body = 'base = "paper"\n' + "".join(f"{k} = {v!r}\n" for k, v in TRUTH.items())
    (folder / "truth.toml").write_text(body)
    text = load_bench().text
    assert 'motor = "paper"' in text
    path = folder / "bench.toml"
    path.write_text(text.replace('motor = "paper"', f'motor = "{folder / "truth.toml"}"'))
    return path


def _run(bench_file, out, protocol, max_points):
    assert main(["run", protocol, "--sim", "--bench", str(bench_file), "--seed", "5",
                 "--adaptive", "--target", "k3=3%,mu=3%", "--max-points", str(max_points),
                 "--set", "adaptive_motor=paper", "--progress", "none", "--out", str(out)]) == 0


@pytest.fixture(scope="module")
def campaign(bench_file):
    """An adaptive amplitude run, then an adaptive preload run in the same archive."""
    out = bench_file.parent / "c.h5"
    _run(bench_file, out, "amplitude_frequency", 10)
    _run(bench_file, out, "preload", 16)
    with store.open(out, "r") as a:
        return [(r.protocol, dict(r.parameters), r.points, dict(r.summary)) for r in a.runs]


def test_each_frequency_is_one_of_the_range_and_records_why(campaign):
    _, params, points, summary = campaign[0]
    assert params["adaptive"] and len(points) == 7  # judged at 7: 4 parameters + 3 dof
    units = points.attrs["units"]
    assert {c: units[c] for c in DECISION_COLUMNS} == DECISION_COLUMNS
    f = points["frequency_hz"].to_numpy()
    # the candidates: 12 of the range's 30 spread evenly; the coarse ones its ends and middle
    candidates = FREQUENCIES[np.unique(np.round(np.linspace(0, 29, 12)).astype(int))]
    assert f[:3] == pytest.approx(FREQUENCIES[[0, 14, 29]], rel=1e-12)
    assert all(np.isclose(candidates, x, rtol=1e-12).any() for x in f[3:])
    coarse = points["adaptive_coarse"].to_numpy()
    assert coarse.tolist() == [1, 1, 1, 0, 0, 0, 0]
    # the bench-time model by hand: a frequency change 2 s, the protocol's wait max(100
    # cycles, 0.15 s), the 40-cycle record and 1 s overhead
    def cost(freq, changed):
        return 2.0 * changed + max(100 / freq, 0.15) + 40 / freq + 1.0
    expected = [cost(x, i == 0 or not math.isclose(x, f[i - 1])) for i, x in enumerate(f)]
    assert points["cost_model_s"].tolist() == pytest.approx(expected, rel=1e-9)
    assert points["bench_time_model_s"].tolist() == pytest.approx(np.cumsum(expected), rel=1e-9)
    chosen = points[coarse == 0]
    assert (chosen["criterion_per_s"] > 0).all()
    assert np.allclose(chosen["criterion_per_s"], chosen["criterion_gain"]
                       / chosen["cost_model_s"])
    # amplitude points measure F_a |H1(k3)| ~ force gain / k3 only: k3 alone is out of reach,
    # and the stop says which run would help
    stop = summary["adaptive_stop"]
    assert "k3 = 3 % is not reachable from amplitude_frequency points" in stop
    assert "a preload run" in stop


def test_amplitude_and_preload_points_together_recover_k3(campaign):
    (_, amp_params, amp_points, _), (protocol, params, points, summary) = campaign
    assert protocol == "preload" and params["adaptive"]
    assert summary["adaptive_prior_runs"] == "run-0001 (amplitude_frequency, 7 points)"
    for name, truth in TRUTH.items():
        value, sigma = summary[f"adaptive_{name}"], summary[f"adaptive_sigma_{name}"]
        assert math.isfinite(sigma) and 0 < sigma
        assert abs(value - truth) <= 3 * sigma, (name, value, sigma, truth)
    # k3 to a few percent, and not the nominal's 2e9
    k3, s_k3 = summary["adaptive_k3_n_per_m"], summary["adaptive_sigma_k3_n_per_m"]
    assert s_k3 / k3 < 0.05 and abs(k3 - 2.0e9) > 10 * s_k3
    # the amplitude points are what bring it under the goal: the same preload points fitted
    # alone leave k3 above 3 % (the loop's estimator, from the nominal)
    model = LoopModel(load_motor("paper"), settle_cycles=125)
    alone = run_observations("preload", params, points)
    amp = run_observations("amplitude_frequency", amp_params, amp_points)
    assert alone is not None and amp is not None
    s_alone = model.fit(alone[0], None).sigma_rel["k3_n_per_m"]
    s_both = model.fit(alone[0].concat(amp[0]), None).sigma_rel["k3_n_per_m"]
    assert s_both == pytest.approx(s_k3 / k3, rel=0.3)
    assert s_both <= 0.03 < s_alone


def test_a_resumed_frequency_run_chooses_what_the_uninterrupted_one_chose(bench_file,
                                                                          campaign):
    _, params, whole, _ = campaign[0]
    out = bench_file.parent / "broken.h5"

    def interrupt(event):
        if event.kind == "point" and event.index == 4:  # two chosen points recorded, Ctrl-C
            raise KeyboardInterrupt

    proto = make_protocol("amplitude_frequency", {}, {**ADAPTIVE, "adaptive_max_points": 10})
    with store.locked(out) as archive, connect(bench_file, sim=True, seed=5) as bench:
        result = AdaptiveRunEngine(bench, archive, observers=[interrupt], progress=False).run(
            proto)
    assert result.status == "aborted"
    assert main(["run", "--resume", str(out), "--progress", "none"]) == 0
    with store.open(out, "r") as a:
        resumed = a.runs[-1].points
    # the recorder kept the interrupted point; the points before the resume are the same
    # measurements (the same bench seed), so the first point after it is chosen exactly as
    # without the interruption (its decision made from them alone)
    assert len(resumed) > 5 and np.array_equal(resumed["amplitude_m"][:5], whole["amplitude_m"][:5])
    cols = ["frequency_hz"] + [c for c in DECISION_COLUMNS if c not in
                               ("point_bench_time_s", "bench_time_s")]
    assert resumed[cols][:6].to_numpy().ravel().tolist() == pytest.approx(
        whole[cols][:6].to_numpy().ravel().tolist(), rel=1e-12, nan_ok=True)
