"""steady_state's opt-in error estimate and the closed form's domain (issue 22 items 1 and 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labrig.physics import load_motor
from labrig.physics import simulate as S
from labrig.physics.closed_form_domain import closed_form_domain
from labrig.physics.kinematics import StackDrive

PAPER = load_motor("paper")
DRIVE = StackDrive.symmetric()


def test_default_call_is_unchanged_and_carries_no_estimate():
    a = S.steady_state(PAPER, DRIVE, 8.0)
    assert a.error_m_s is None and a.step_error_m_s is None
    assert a.steps_per_cycle == S.steps_per_cycle_for(PAPER, DRIVE)


def test_estimate_is_richardson_over_the_step_pair():
    """The fine run is the default step rounded to an even count; the step error is
    STEP_ERROR_SAFETY x |v(h) - v(2h)| (order 1), recomputed here from two plain runs."""
    e = S.steady_state(PAPER, DRIVE, 8.0, error_tolerance=0.01)
    spc = int(e.steps_per_cycle_each[0])
    assert spc % 2 == 0 and spc >= S.steps_per_cycle_for(PAPER, DRIVE)
    fine = S._steady_run(PAPER, DRIVE, np.array([8.0]), np.array([0.0]), spc,
                         S.IMPACT_STEPS_PER_CONTACT_PERIOD, settle=None, measure=200,
                         window=S.WINDOW_CYCLES, tolerance=S.SETTLE_TOLERANCE,
                         cap=S.SETTLE_MAX_CYCLES)
    assert fine.mean[0] == e.mean_velocity_m_s[0]
    v_2h = e.mean_velocity_m_s[0] - (e.extrapolated_velocity_m_s[0] - e.mean_velocity_m_s[0])
    assert math.isclose(e.step_error_m_s[0],
                        S.STEP_ERROR_SAFETY * abs(e.mean_velocity_m_s[0] - v_2h), rel_tol=1e-9)
    assert e.error_met[0]
    assert e.error_m_s[0] >= e.step_error_m_s[0] + e.settle_error_m_s[0]


def test_a_tight_tolerance_refines_the_step_per_trajectory():
    e = S.steady_state(PAPER, DRIVE, [4.0, 8.0], error_tolerance=1e-4, error_floor=0.0,
                       max_refinements=1)
    base = S.steps_per_cycle_for(PAPER, DRIVE)
    assert np.all(e.steps_per_cycle_each == 2 * (base + base % 2))
    alone = S.steady_state(PAPER, DRIVE, 8.0, error_tolerance=1e-4, error_floor=0.0,
                           max_refinements=1)
    assert alone.mean_velocity_m_s[0] == e.mean_velocity_m_s[1]  # batch independence


def test_remaining_drift_of_synthetic_window_means():
    # geometric approach with ratio 1/2: the drift to come equals the last difference
    assert math.isclose(S.remaining_drift_m_s(np.array([1.0, 1.004, 1.006]), np.zeros(3)),
                        0.002, rel_tol=1e-9)
    assert S.remaining_drift_m_s(np.array([1.0, 1.01, 0.995]), np.full(3, 0.01)) == 0.0
    assert S.remaining_drift_m_s(np.array([1.0, 1.01, 1.03]), np.zeros(3)) == pytest.approx(0.03)


@pytest.mark.parametrize("bad", [0.0, -0.1, math.nan])
def test_bad_error_tolerance_names_the_argument(bad):
    with pytest.raises(ValueError, match="error_tolerance"):
        S.steady_state(PAPER, DRIVE, 4.0, error_tolerance=bad)


def test_closed_form_domain_by_hand():
    """paper: stick 0.3 (4 + dF) / (3.5e6 x_P) of the stroke (outside); a rigid contact brings
    it inside; 765 Hz lies 2 % from the 750 Hz mode."""
    ok, reasons = closed_form_domain(PAPER, DRIVE, 4.0)
    assert not ok and len(reasons) == 1 and "tangential compliance" in reasons[0]
    rigid = PAPER.replace(tangential_stiffness_n_per_m=1e9)
    d = closed_form_domain(rigid, DRIVE, 4.0)
    assert d.ok and d.reasons == ()
    from labrig.physics.kinematics import tip_motion
    from labrig.physics.longitudinal import contact_force_amplitude_n
    x_p = tip_motion(PAPER, DRIVE).lateral_amplitude_m
    df = contact_force_amplitude_n(PAPER, DRIVE)
    assert math.isclose(d.stick_ratio, 0.3 * (4.0 + df) / (1e9 * x_p), rel_tol=1e-12)
    assert math.isclose(d.ripple, 0.3 * (4.0 + df) / (0.5 * DRIVE.omega_rad_s ** 2 * x_p),
                        rel_tol=1e-12)
    near = closed_form_domain(rigid, StackDrive.symmetric(765.0), 11.0)
    assert not near.ok and any("near a mode" in r for r in near.reasons)
    with pytest.raises(ValueError, match="preload_n"):
        closed_form_domain(PAPER, DRIVE, -1.0)
