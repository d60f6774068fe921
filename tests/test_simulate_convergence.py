"""Numerical trust in the time-domain simulator (issue 11 item 1, docs/physics.md §7):
halving the step and doubling the settling leave the mean velocity within 0.5 % in full contact
and 2 % in contact loss; where the motion is erratic (window spread above 2 % of the mean) the
two runs agree within two standard errors; a trajectory's result does not depend on the rest of
its batch. The refined run is the independent reference (twice the steps per cycle, twice the
settling the stationarity test chose)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labrig.physics import load_motor, longitudinal
from labrig.physics import simulate as S
from labrig.physics.kinematics import StackDrive

PAPER = load_motor("paper")
DRIVE = StackDrive.symmetric()
#: the issue's hammering motor: softer, heavier foot, 3.2 kHz, 120 Vpp
ISSUE = PAPER.replace(m1_kg=0.015, m2_kg=0.7, k1_n_per_m=2.5e6, k2_n_per_m=3e7, k3_n_per_m=1.2e9)
ISSUE_DRIVE = StackDrive.symmetric(3200.0, 120.0, 60.0, 90.0)
BENCH = load_motor("bench")

CASES = [  # (motor, drive, preload N); contact loss below dF (3.8 N paper, 4.6 N issue)
    pytest.param(PAPER, DRIVE, 1.0, id="paper-1N-hammering"),
    pytest.param(PAPER, DRIVE, 3.0, id="paper-3N-partial"),
    pytest.param(PAPER, DRIVE, 4.0, id="paper-4N-full"),
    pytest.param(PAPER, DRIVE, 8.0, id="paper-8N-full"),
    pytest.param(PAPER, DRIVE, 11.0, id="paper-11N-rocking"),
    pytest.param(ISSUE, ISSUE_DRIVE, 2.0, id="issue-2N-hammering"),
    pytest.param(ISSUE, ISSUE_DRIVE, 5.0, id="issue-5N-full"),
    pytest.param(BENCH, DRIVE, 2.5, id="bench-2.5N-partial"),  # dF 6.05 N
    pytest.param(BENCH, DRIVE, 4.0, id="bench-4N-partial"),
    pytest.param(BENCH, DRIVE, 8.0, id="bench-8N-full"),
]


@pytest.mark.parametrize("params, drive, preload", CASES)
def test_halving_the_step_and_doubling_the_settling_leave_the_velocity(params, drive, preload):
    assert_converged(params, drive, preload)


def assert_converged(params, drive, preload: float) -> None:
    """The refined run (twice the steps per cycle, twice the settling) agrees with the default
    one: 0.5 % in full contact, 2 % in contact loss, two standard errors where erratic."""
    a = S.steady_state(params, drive, preload)
    assert a.settled[0]
    b = S.steady_state(params, drive, preload, steps_per_cycle=2 * a.steps_per_cycle,
                       settle_cycles=2 * int(a.settled_cycles[0]))
    va, vb = float(a.mean_velocity_m_s[0]), float(b.mean_velocity_m_s[0])
    full = preload >= longitudinal.contact_force_amplitude_n(params, drive)
    assert full == (a.contact_fraction[0] == 1.0)
    tip_speed = drive.omega_rad_s * S.tip_motion(params, drive).lateral_amplitude_m
    erratic = a.window_spread_m_s[0] > 0.02 * abs(va)
    if erratic:  # agree within two standard errors, each < 5 % of the scale of the motion
        se = math.hypot(a.standard_error_m_s[0], b.standard_error_m_s[0])
        assert max(a.standard_error_m_s[0], b.standard_error_m_s[0]) < 0.05 * max(
            abs(va), 0.01 * tip_speed)
        assert abs(va - vb) <= 2 * se
    else:
        assert abs(vb - va) / abs(va) < (0.005 if full else 0.02)


def test_batch_composition_does_not_change_a_result():
    """The same trajectory alone (serial kernel) and inside a batch of five (parallel kernel,
    other trajectories settling for other numbers of cycles) gives the same numbers."""
    pre = np.array([1.0, 2.0, 4.0, 8.0, 12.0])
    batch = S.speed_vs_preload(PAPER, DRIVE, pre)
    for i in (1, 2):
        alone = S.speed_vs_preload(PAPER, DRIVE, pre[i])
        assert alone.mean_velocity_m_s[0] == batch.mean_velocity_m_s[i]
        assert alone.settled_cycles[0] == batch.settled_cycles[i]
        assert alone.standard_error_m_s[0] == batch.standard_error_m_s[i]
    assert len(set(batch.settled_cycles.tolist())) > 1  # settled per trajectory


def test_impacts_are_sub_stepped_from_the_contact_period():
    """The sub-step resolves the foot's contact mode ``sqrt((k1 + k3) / m1)`` with
    ``IMPACT_STEPS_PER_CONTACT_PERIOD`` steps; the hold covers one contact period."""
    dt = S.time_step_s(PAPER, DRIVE)
    n_sub, hold = S.impact_substeps(PAPER, dt)
    tc = 2 * math.pi * math.sqrt(PAPER.m1_kg / (PAPER.k1_n_per_m + PAPER.k3_n_per_m))
    assert dt / n_sub <= tc / S.IMPACT_STEPS_PER_CONTACT_PERIOD * (1 + 1e-9)
    assert dt / (n_sub - 1) > tc / S.IMPACT_STEPS_PER_CONTACT_PERIOD
    assert hold * dt >= tc


def test_stationarity_test_on_synthetic_window_means():
    tol = 1e-6
    # geometric decay: the drift to come is d2 r / (1 - r)
    assert S.is_stationary(np.array([1.0, 1.0 + 1e-6, 1.0 + 1.5e-6]), np.zeros(3), tol)
    assert not S.is_stationary(np.array([1.0, 1.0 + 1e-5, 1.0 + 1.9e-5]), np.zeros(3), tol)
    # noise-dominated differences pass, a trend of the same size without noise does not
    assert S.is_stationary(np.array([1.0, 1.01, 0.995]), np.full(3, 0.01), tol)
    assert not S.is_stationary(np.array([1.0, 1.01, 1.02]), np.zeros(3), tol)


@pytest.mark.parametrize("params, preload", [(PAPER, 4.0), (PAPER, 8.0), (BENCH, 8.0)],
                         ids=["paper-4N", "paper-8N", "bench-8N"])
def test_observed_order_is_one(params, preload):
    """Three runs at h, h/2, h/4 from the same settled state (issue 22): the mean velocity
    converges at order p = log2(|v(h) - v(h/2)| / |v(h/2) - v(h/4)|) close to 1, the order
    ``simulate.OBSERVED_ORDER`` the error estimate's Richardson step assumes."""
    spc = S.steps_per_cycle_for(params, DRIVE)
    spc += spc % 2
    first = S._steady_run(params, DRIVE, np.array([preload]), np.array([0.0]), spc // 2,
                          S.IMPACT_STEPS_PER_CONTACT_PERIOD // 2, settle=None, measure=200,
                          window=S.WINDOW_CYCLES, tolerance=S.SETTLE_TOLERANCE,
                          cap=S.SETTLE_MAX_CYCLES)
    v = [float(first.mean[0])]
    for k in (1, 2):
        r = S._steady_run(params, DRIVE, np.array([preload]), np.array([0.0]), spc * 2 ** (k - 1),
                          S.IMPACT_STEPS_PER_CONTACT_PERIOD * 2 ** (k - 1), settle=300,
                          measure=200, window=S.WINDOW_CYCLES, tolerance=S.SETTLE_TOLERANCE,
                          cap=S.SETTLE_MAX_CYCLES, start=first.final)
        v.append(float(r.mean[0]))
    p = math.log2(abs(v[0] - v[1]) / abs(v[1] - v[2]))
    assert abs(p - S.OBSERVED_ORDER) < 0.35, (v, p)
