"""The terms a real bench adds and the model ladder that keeps them only when the data demand
it (docs/physics.md, terms a real bench adds; labrig/fit/ladder.py), the verdicts of a fit
that the data do not constrain, and ``labrig fit --json`` on every exit.

Every fit starts from the nominal ``paper`` motor, never from the truth."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from labrig import store
from labrig.fit import FitOptions, fit_archive
from labrig.fit.data import load_fit_data
from labrig.fit.procedure import fit_data
from labrig.fit.model import drive_for
from labrig.fit.parameters import PARAMETERS, term_names
from labrig.fit.synthetic import SyntheticCampaign, write_synthetic_campaign
from labrig.physics import simulate
from labrig.physics.kinematics import StackDrive
from labrig.physics.longitudinal import contact_force_amplitude_n
from labrig.physics.params import load_motor

PAPER = load_motor("paper")


def test_at_preload_resolves_the_hertzian_stiffnesses_and_the_rail_friction():
    p = PAPER.replace(contact_stiffness_exponent=1 / 3, rail_friction_n=0.1,
                      rail_friction_per_preload=0.02)
    q = p.at_preload(0.5)
    ratio = (0.5 / 4.0) ** (1 / 3)
    assert q.k3_n_per_m == pytest.approx(PAPER.k3_n_per_m * ratio, rel=1e-12)
    assert q.tangential_stiffness_n_per_m == pytest.approx(
        PAPER.tangential_stiffness_n_per_m * ratio, rel=1e-12)
    assert q.rail_friction_n == pytest.approx(0.1 + 0.02 * 0.5, rel=1e-12)
    assert not q.preload_dependent
    assert p.at_preload(4.0).k3_n_per_m == pytest.approx(PAPER.k3_n_per_m, rel=1e-12)
    assert PAPER.at_preload(3.0) is PAPER  # no terms: the same motor


def test_a_preload_dependent_motor_runs_each_preload_as_its_resolved_motor():
    p = PAPER.replace(contact_stiffness_exponent=1 / 3, rail_friction_per_preload=0.02)
    d = drive_for(2500.0, 100.0, 50.0, 1)
    pre = np.array([2.0, 5.0, 8.0])
    ss = simulate.steady_state(p, d, pre, 0.0, settle_cycles=40, measure_cycles=20)
    for i, f in enumerate(pre):
        one = simulate.steady_state(p.at_preload(f), d, [f], 0.0, settle_cycles=40,
                                    measure_cycles=20)
        assert ss.mean_velocity_m_s[i] == one.mean_velocity_m_s[0]
    # the many-motor path resolves them too, and the kernel refuses an unresolved motor
    state = simulate.initial_state_many([p] * 3, d, pre, 0.0, mover_velocity_m_s=0.0)
    ref = simulate.initial_state_many([p.at_preload(f) for f in pre], d, pre, 0.0,
                                      mover_velocity_m_s=0.0)
    assert np.array_equal(state.tangential_force_n, ref.tangential_force_n)
    with pytest.raises(ValueError, match="at_preload"):
        simulate._kernel_row(p, d)


def test_every_term_row_is_a_motor_field_held_in_the_base_model():
    terms = [q for q in PARAMETERS if q.role == "term"]
    assert [q.name for q in terms] == list(term_names())
    for q in terms:
        assert q.motor_field and hasattr(PAPER, q.motor_field) and not q.search


SPEC = SyntheticCampaign(preload_targets_n=(2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0),
                         directions=(1,), n_loads=8, measure_cycles=100)


@pytest.fixture(scope="module")
def rail_truth_fit(tmp_path_factory):
    """A motor with 0.12 N of rail friction (k3 and mu off nominal too), fitted from paper."""
    path = tmp_path_factory.mktemp("ladder") / "rail.h5"
    truth = PAPER.replace(k3_n_per_m=1.2e9, mu=0.35, rail_friction_n=0.12)
    write_synthetic_campaign(path, truth, SPEC, seed=3)
    return truth, fit_archive(path, motor="paper", write=False, allow_poor=True)


@pytest.mark.timeout(1200)
def test_the_ladder_keeps_the_rail_friction_the_data_demand(rail_truth_fit):
    truth, result = rail_truth_fit
    steps = {s["term"]: s for s in result.info["ladder"]}
    assert "rail_friction_n" in result.info["terms_kept"], result.format_ladder()
    step = steps["rail_friction_n"]
    assert step["delta_bic"] <= -2.0
    rail = result.parameters["rail_friction_n"]
    assert rail.role == "fitted" and rail.truth == pytest.approx(0.12)
    assert abs(rail.value - 0.12) < 3.0 * rail.std_error, (rail.value, rail.std_error)
    for n in ("k3_n_per_m", "mu"):
        p = result.parameters[n]
        assert abs(p.value - p.truth) < 3.0 * p.std_error, (n, p.value, p.truth, p.std_error)
    # the table prints the ladder and the terms kept
    text = result.format_table()
    assert "model ladder" in text and "terms kept: " in text and "rail_friction_n" in text


@pytest.mark.timeout(1200)
def test_the_ladder_adds_no_term_the_bench_lacks(tmp_path):
    path = tmp_path / "plain.h5"
    truth = PAPER.replace(k3_n_per_m=1.5e9, mu=0.35)
    write_synthetic_campaign(path, truth, SPEC, seed=4)
    result = fit_archive(path, motor="paper", write=False, allow_poor=True)
    assert result.info["terms_kept"] == [], result.format_ladder()
    assert result.info["ladder"][0]["term"] == "base"
    for n in term_names():
        assert result.parameters[n].role == "held"
        assert "not in the model" in result.parameters[n].verdict
    for n in ("k3_n_per_m", "mu"):
        p = result.parameters[n]
        assert abs(p.value - p.truth) < 2.0 * p.std_error, (n, p.value, p.truth, p.std_error)


@pytest.mark.timeout(1200)
def test_a_drive_end_mass_off_nominal_widens_the_errors_instead_of_biasing_them(tmp_path):
    """lhs-03 of benchmarks/bench_fit_recovery.py: m1 3.3 g where the fit holds the paper's
    10 g. Before the mass was probed, k3 came out identified 5.1 sigma and the force gain 8.9
    sigma from the truth (k3 and the force gain mimic the lighter foot), their errors being
    those with m1 known. Now their errors include what moving m1 changes (over 1.5 times the
    errors with m1 held), no parameter is identified more than 3 sigma off, and the probe at
    3 g moves k3 and the force gain towards the truth."""
    path = tmp_path / "light-foot.h5"
    truth = PAPER.replace(k3_n_per_m=4.787e8, mu=0.5031, gamma=1.973, force_gain_n_per_v=0.07424,
                          rail_friction_n=0.0597, m1_kg=0.00332)
    df = contact_force_amplitude_n(truth, StackDrive.symmetric(2500, 100, 50))
    write_synthetic_campaign(path, truth, SyntheticCampaign(
        mechanical_preload_n=round(max(1.2 * df, 2.0), 1), measure_cycles=100), seed=11)
    result = fit_archive(path, motor="paper", write=False, allow_poor=True)
    assert "m1_kg" not in result.parameters  # held, never fitted nor reported as a row
    for n, p in result.parameters.items():
        if p.identified and p.truth is not None and p.role != "held":
            assert abs(p.value - p.truth) <= 3.0 * p.std_error, (n, p.value, p.truth,
                                                                  p.std_error)
    held_m1 = np.sqrt(np.diag(np.asarray(result.info["covariance"], float)))  # m1 known
    for n in ("k3_n_per_m", "force_gain_n_per_v"):
        i = result.names.index(n)
        assert result.parameters[n].std_error > 1.5 * held_m1[i], (n, held_m1[i])
    probe = min(result.info["held_probes"], key=lambda q: q["value"])
    assert probe["name"] == "m1_kg" and probe["value"] == pytest.approx(0.003)
    for n in ("k3_n_per_m", "force_gain_n_per_v"):
        p = result.parameters[n]
        assert abs(probe["estimate"][n] - p.truth) < abs(p.value - p.truth), (n, probe)


@pytest.mark.timeout(1200)
def test_errors_larger_than_the_scatter_warn_and_do_not_fail(tmp_path):
    path = tmp_path / "overstated.h5"
    write_synthetic_campaign(path, PAPER.replace(k3_n_per_m=1.5e9), SPEC, seed=6)
    with store.open(path) as archive:
        data = load_fit_data(archive, motor="paper")
    big = dataclasses.replace(
        data, velocity=data.velocity.assign(sigma_m_s=4.0 * data.velocity["sigma_m_s"]),
        amplitude=data.amplitude.assign(sigma_m=4.0 * data.amplitude["sigma_m"]))
    result = fit_data(big, FitOptions(ladder=False))
    assert result.reduced_chi2 < 0.3
    assert not any("far below" in f for f in result.failures)
    assert any("far below 1" in w and "overstated" in w for w in result.warnings)


def _labrig(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "labrig", *args], capture_output=True,
                          text=True, timeout=600)


@pytest.mark.timeout(1200)
def test_a_fit_with_nothing_identified_fails_and_json_says_so(tmp_path):
    """One mechanical run: mu, k3 and gamma trade off along the thrust curve and the foot gain
    has no amplitude data, so nothing is identified: exit 3, and ``--json`` still prints
    JSON, with the reason and what to add."""
    path = tmp_path / "mech.h5"
    write_synthetic_campaign(path, PAPER, SPEC, seed=7,
                             statuses={"amplitude_frequency": "aborted", "preload": "aborted"})
    done = _labrig("fit", str(path), "--motor", "paper", "--json", "--no-ladder")
    assert done.returncode == 3, done.stderr
    out = json.loads(done.stdout)
    assert out["exit_status"] == 3 and out["stored"] is False
    assert any("no fitted parameter is identified" in f for f in out["failures"])
    assert any("amplitude_frequency" in a for a in out["info"]["advice"])
    assert "labrig: error: fit failed" in done.stderr


def test_fit_options_on_the_command_line_are_checked_before_any_work(tmp_path):
    done = _labrig("fit", str(tmp_path / "none.h5"), "--terms", "rail_friction_n,nope")
    assert done.returncode == 2
    assert "nope" in done.stderr and "rail_friction_per_preload" in done.stderr
    done = _labrig("fit", str(tmp_path / "none.h5"), "--json")
    assert done.returncode == 2
    assert json.loads(done.stdout) == {"error": f"no archive at {tmp_path / 'none.h5'}",
                                       "exit_status": 2}


def test_a_trajectory_run_once_is_taken_from_the_cache_bit_for_bit():
    """VelocityGroups remembers each trajectory (motor, row, preload, load, settings): asked
    again, alone or in another batch, it returns the same numbers without simulating."""
    import pandas as pd
    from labrig.fit.model import SimSettings, VelocityGroups

    table = pd.DataFrame({"frequency_hz": 2500.0, "vpp_v": 100.0, "offset_v": 50.0,
                          "direction": 1, "preload_n": [3.0, 5.0, 8.0], "load_n": 0.0,
                          "velocity_m_s": 2e-3, "window_cycles": 10})
    settings = SimSettings((10,), None, 200)
    other = PAPER.replace(k3_n_per_m=1e9)
    groups = VelocityGroups(table)
    both = groups.velocities_many([PAPER, other], settings)
    n = groups.trajectories
    assert n == 6
    again = groups.velocities(other, settings, rows=np.array([0, 2]))[0]
    assert groups.trajectories == n  # nothing simulated
    fresh = VelocityGroups(table).velocities(other, settings, rows=np.array([0, 2]))[0]
    assert np.array_equal(again[[0, 2]], fresh[[0, 2]]) and np.isnan(again[1])
    assert np.array_equal(again[[0, 2]], both[1][[0, 2]])
    # another preload is another trajectory
    groups.velocities(other, settings, variants=[(table["preload_n"].to_numpy() + 0.1,
                                                  table["load_n"].to_numpy())])
    assert groups.trajectories == n + 3
