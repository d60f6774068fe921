"""The `bench` preset meets the paper's *measured* targets (issue 11 item 3; Figs. 18-20):
fastest about 2.5 mm/s at about 4 N, slower below 2.5 N, about 0 above 10 N, stall about 0.5 N
at 4 N, resonance 0.6-1.1 kHz and < 3 % amplitude change over 2.2-3.5 kHz; read through
`labrig model summary --preset bench --json`, and on a finer preload grid than the summary's
(a motor can hide a narrow fast window between 1-N steps)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from labrig.cli import main
from labrig.physics import load_motor, simulate
from labrig.physics.kinematics import StackDrive

BENCH = load_motor("bench")
DRIVE = StackDrive.symmetric(2500.0, 100.0, 50.0, 90.0)


@pytest.fixture(scope="module")
def summary():
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["model", "summary", "--preset", "bench", "--json"]) == 0
    return json.loads(out.getvalue())


@pytest.mark.timeout(2400)  # its fixture: ~180 s of CPU; at load 13, 15 minutes (a hang guard)
def test_summary_reports_the_measured_targets(summary):
    t = summary["targets"]
    assert summary["preset"] == "bench"
    assert 2.0e-3 <= t["fastest_speed_m_s"] <= 3.0e-3  # Fig. 18: about 2.5 mm/s ...
    assert 3.5 <= t["fastest_preload_n"] <= 4.5  # ... at about 4 N
    assert t["low_preload_speed_m_s"] < 0.5 * t["fastest_speed_m_s"]  # slower below 2.5 N
    assert t["max_speed_at_10n_or_more_m_s"] < 0.05 * t["fastest_speed_m_s"]  # ~0 above 10 N
    assert 0.4 <= t["stall_at_4n_n"] <= 0.6  # Fig. 20
    assert 600.0 <= t["resonance_peak_hz"] <= 1100.0  # Fig. 19
    assert t["amplitude_change_2200_3500_hz_percent"] <= 3.0
    # the targets are read from the summary's own time-domain curve
    td = summary["time_domain"]
    assert t["speed_at_4n_m_s"] * 1e3 == td["mean_velocity_mm_s"][td["preloads_n"].index(4.0)]


def test_no_narrow_fast_window_between_the_summary_preloads():
    """On a 0.25-N grid over 2-7 N the curve still peaks near 4 N at about 2.5 mm/s (stage-4
    candidates of docs/research/bench-preset.md met the 1-N targets with a 5 mm/s spike at
    3.25 N)."""
    pre = np.arange(2.0, 7.01, 0.25)
    v = simulate.speed_vs_preload(BENCH, DRIVE, pre).mean_velocity_m_s
    assert v.max() <= 3.0e-3
    assert 3.5 <= pre[np.argmax(v)] <= 5.0
    rise = v[(pre >= 2.5) & (pre <= 4.0)]
    assert np.all(np.diff(rise) > 0)  # the speed rises with preload from 2.5 N to 4 N


def test_from_rest_as_on_the_bench():
    """The bench starts the mover at rest: after 0.4 s it runs at the steady-state speed (one
    regime per preload, not a start-dependent one)."""
    pre = np.array([2.0, 3.0, 4.0, 5.0, 8.0])
    state = simulate.initial_state(BENCH, DRIVE, pre, mover_velocity_m_s=0.0)
    state, _ = simulate.advance(BENCH, DRIVE, state, 0.4, preload_n=pre)
    x0 = state.mover_x_m.copy()
    state, _ = simulate.advance(BENCH, DRIVE, state, 0.1, preload_n=pre)
    v_rest = (state.mover_x_m - x0) / 0.1
    v_ss = simulate.speed_vs_preload(BENCH, DRIVE, pre).mean_velocity_m_s
    np.testing.assert_allclose(v_rest, v_ss, rtol=0.01, atol=2e-6)


def test_the_preset_is_the_best_candidate_of_the_sweep_that_found_it():
    """data/sweeps/bench-search-foot.toml scored by tools/bench_search.py gave
    docs/research/bench-search-foot.csv; its best row is the preset (the other fields are
    `paper`'s)."""
    import csv
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    spec = tomllib.loads((root / "data/sweeps/bench-search-foot.toml").read_text())
    with (root / "docs/research/bench-search-foot.csv").open() as fh:
        rows = sorted(csv.DictReader(fh), key=lambda r: float(r["score"]))
    searched = [k for k in spec["inputs"] if k != "preload_n"]
    assert len(rows) == np.prod([len(spec["inputs"][k]["values"]) for k in searched])
    best = {k: float(rows[0][k]) for k in searched}
    assert BENCH == load_motor(spec["sweep"]["motor"]).replace(**best)
