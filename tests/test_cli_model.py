"""``labrig model summary`` / ``curves``: output against direct calls of the physics functions
and the time-domain simulator."""

import contextlib
import csv
import io
import json
import math

import numpy as np
import pytest

from labrig.cli import main
from labrig.physics import longitudinal as lon
from labrig.physics.params import load_motor


@pytest.mark.parametrize("preset", ["paper", "table1", "section5", "bench"])
def test_summary_json_contains_modes(preset, capsys):
    assert main(["model", "summary", "--preset", preset, "--json", "--no-time-domain"]) == 0
    s = json.loads(capsys.readouterr().out)
    freqs, _ = lon.modes(load_motor(preset))
    np.testing.assert_allclose(s["modes_hz"], freqs)
    p = load_motor(preset)
    assert s["lateral_amplitude_um"] == pytest.approx(math.sqrt(2) * p.gamma * p.stack_gain_m_per_v * 50 * 1e6)
    cf = s["closed_form"]
    if s["contact_force_amplitude_n"] <= 4.0:  # full contact at the 4 N preload: 2 mu dF / pi
        assert cf["stall_force_n"] == pytest.approx(2 * p.mu * s["contact_force_amplitude_n"] / math.pi)
    assert s["time_domain"]["available"] is False


def test_summary_text_shows_the_time_domain_simulator(capsys):
    """The printed speed-vs-preload table is the simulator's own result at the default drive
    (computed here by a direct call)."""
    from labrig.physics import simulate
    from labrig.physics.kinematics import StackDrive

    assert main(["model", "summary"]) == 0
    out = capsys.readouterr().out
    assert "Hz" in out and "mm/s" in out and "N" in out
    pre = np.array([1, 2, 3, 4, 6, 8, 10, 12], float)
    ss = simulate.speed_vs_preload(load_motor("paper"), StackDrive.symmetric(
        frequency_hz=2500.0, vpp=100.0, offset_v=50.0, phase_deg=90.0), pre,
        error_tolerance=0.01)
    rows = [line.split() for line in out.splitlines()]
    for f0, v, e, ok, sp, c in zip(pre, ss.mean_velocity_m_s, ss.error_m_s, ss.error_met,
                                   ss.spread_m_s, ss.contact_fraction):
        err = f"{e * 1e3:.4f}" + ("" if ok else "*")
        assert [f"{f0:.1f}", f"{v * 1e3:.4f}", err, f"{sp * 1e3:.4f}", f"{c:.2f}"] in rows
    # the closed form's domain and its disagreement with the time domain at the 4 N preload
    assert "outside" in out and "tangential compliance" in out
    assert "WARNING: closed form" in out


def test_summary_json_warns_outside_the_closed_form_domain(capsys):
    """paper at 765 Hz, 11 N (issue 22): closed form +2.013 mm/s, time domain about -0.45."""
    assert main(["model", "summary", "--json", "--frequency", "765", "--preload", "11"]) == 0
    s = json.loads(capsys.readouterr().out)
    dom, agr = s["closed_form"]["domain"], s["closed_form"]["agreement"]
    assert dom["applies"] is False and any("near a mode" in r for r in dom["reasons"])
    assert agr["closed_form_mm_s"] == pytest.approx(2.013, abs=1e-3)
    assert agr["time_domain_mm_s"] == pytest.approx(-0.451, abs=0.01)
    assert agr["agrees"] is False and "warning" in agr
    td = s["time_domain"]
    assert len(td["error_mm_s"]) == 8 and all(e >= 0 for e in td["error_mm_s"])


def test_curves_write_csv_and_png(tmp_path, capsys):
    assert main(["model", "curves", "--preset", "section5", "--out", str(tmp_path)]) == 0
    for name in ("amplitude_frequency", "thrust_velocity", "speed_preload"):
        assert (tmp_path / f"{name}.csv").stat().st_size > 0
        assert (tmp_path / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "thrust_velocity_time_domain.csv").exists()
    with (tmp_path / "amplitude_frequency.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    f = np.array([float(r["frequency_hz"]) for r in rows])
    a = np.array([float(r["foot_amplitude_m"]) for r in rows])
    assert f.min() == pytest.approx(100.0) and f.max() == pytest.approx(5000.0)
    p = load_motor("section5")
    fa = p.force_gain_n_per_v * 50.0
    np.testing.assert_allclose(a, np.abs(lon.frequency_response(p, f, fa)[:, 0]), rtol=1e-6)
    # the time-domain points are the simulator's steady states at the listed preloads
    from labrig.physics import simulate
    from labrig.physics.kinematics import StackDrive
    with (tmp_path / "speed_preload_time_domain.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    pre = np.array([float(r["preload_n"]) for r in rows])
    v = np.array([float(r["mean_velocity_m_s"]) for r in rows])
    np.testing.assert_array_equal(pre, [1, 2, 3, 4, 6, 8, 10, 12])
    ss = simulate.speed_vs_preload(p, StackDrive.symmetric(), pre)
    np.testing.assert_allclose(v, ss.mean_velocity_m_s, rtol=1e-6, atol=1e-12)
    assert "wrote" in capsys.readouterr().out


@pytest.fixture(scope="module")
def default_summary():
    """``labrig model summary --json`` at the defaults, parsed (one run, ~40 s, for the tests
    that read it)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["model", "summary", "--json"]) == 0
    return json.loads(out.getvalue())


def test_real_time_domain_summary(default_summary):
    s = default_summary
    td = s["time_domain"]
    assert td["available"] is True
    assert len(td["mean_velocity_mm_s"]) == len(td["spread_mm_s"]) == 8
    assert all(math.isfinite(v) for v in td["mean_velocity_mm_s"])
    # the measured-bench targets, read from the same curves; each point has its window spread
    assert len(td["window_spread_mm_s"]) == len(td["settled_cycles"]) == 8
    t = s["targets"]
    assert t["speed_at_4n_m_s"] * 1e3 == td["mean_velocity_mm_s"][3]
    assert t["fastest_speed_m_s"] * 1e3 == max(td["mean_velocity_mm_s"])
    assert t["fastest_preload_n"] == 3.0
    assert t["stall_at_4n_n"] == td["stall_force_n"]
    assert 600 <= t["resonance_peak_hz"] <= 1100 and t["amplitude_change_2200_3500_hz_percent"] < 3


def test_bad_preset_is_an_error(capsys):
    assert main(["model", "summary", "--preset", "nope", "--no-time-domain"]) == 2
    assert "unknown motor preset" in capsys.readouterr().err


def test_summary_reports_the_time_domain_stall(default_summary):
    """The printed stall force is where the time-domain velocity crosses zero (checked here on
    a finer load grid of its own)."""
    from labrig.physics import simulate
    from labrig.physics.kinematics import StackDrive
    td = default_summary["time_domain"]
    loads = np.linspace(0.40, 0.50, 21)
    v = simulate.thrust_velocity_curve(load_motor("paper"), StackDrive.symmetric(), 4.0,
                                       loads).mean_velocity_m_s
    stall = np.interp(0.0, v[::-1], loads[::-1])
    assert td["stall_force_n"] == pytest.approx(stall, rel=0.02)
