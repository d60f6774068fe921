"""A stator axis tilted against the mover's normal (``MotorParams.tilt_rad``, the paper's
"assembly error"): the normal penetration becomes ``y1 + sin(tilt) x_tip``, the tip's motion
along the mover ``x_tip - sin(tilt) y1``. Tilt 0 is the old model bit for bit; in full contact
the time domain agrees with the closed form (contact-force phasor from
:func:`labrig.physics.longitudinal.tilt_response`, exact-phase quadrature), in contact loss
with scipy's adaptive integration (tests/reference.py); the simulator stays converged with
tilt."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from labrig.physics import load_motor, longitudinal, thrust
from labrig.physics import simulate as S
from labrig.physics.kinematics import StackDrive

from reference import solve_ivp_reference
from test_simulate_convergence import assert_converged

PAPER = load_motor("paper")
DRIVE = StackDrive.symmetric()
#: a stiff stack (k1 = 1e8 N/m): the foot cannot give way to the tilt's normal motion, so the
#: contact force gains ~2.5 N in phase with x_tip (contact phase ~45 degrees at 0.05 rad);
#: rigid tangential contact and a 10 kg mover, where the cycle-averaged model is exact
STIFF = PAPER.replace(k1_n_per_m=1e8, tangential_stiffness_n_per_m=math.inf, mover_mass_kg=10.0)


def test_zero_tilt_reproduces_the_untilted_model_bit_for_bit():
    """Numbers of the model before ``tilt_rad`` existed (main at 09b1172), to the last bit."""
    assert PAPER.tilt_rad == 0.0
    ss = S.steady_state(PAPER, DRIVE, np.array([1.0, 3.0, 4.0, 11.0]),
                        np.array([0.0, 0.1, 0.2, 0.0]), settle_cycles=40, measure_cycles=20)
    assert ss.mean_velocity_m_s.tolist() == [0.009583572216641634, 0.008426969682037794,
                                             0.002321667830332664, -1.850230161468392e-05]
    assert ss.mean_normal_force_n.tolist() == [1.5956225327850728, 3.0472362420761474,
                                               3.999999993498152, 10.999999993498157]
    st = S.initial_state(PAPER, DRIVE, 2.0, mover_velocity_m_s=0.0)
    st, tr = S.advance(PAPER, DRIVE, st, 0.004, preload_n=2.0, record_stride=7)
    assert float(tr.normal_force_n.sum()) == 1859.0298010161441
    assert float(st.mover_x_m[0]) == 2.764001957541774e-06
    op = thrust.operating_point(PAPER, DRIVE, 4.0)
    assert (op.delta_f_n, op.contact_phase_rad) == (3.834660558299044, -0.001278988083345478)
    assert longitudinal.contact_force_amplitude_n(PAPER, DRIVE) == 3.834564762726322


@pytest.mark.parametrize("params, preload", [
    pytest.param(PAPER.replace(tilt_rad=0.05), 4.5, id="paper-tilt+0.05"),
    pytest.param(STIFF.replace(tilt_rad=0.05), 10.0, id="stiff-tilt+0.05"),
    pytest.param(STIFF.replace(tilt_rad=-0.05), 10.0, id="stiff-tilt-0.05"),
])
def test_full_contact_force_amplitude_is_the_time_domain_one(params, preload):
    """max - min of F_c over the steady cycles / 2 is the closed-form |(k3 + i w c3)(Y1 + P)|."""
    op = thrust.operating_point(params, DRIVE, preload)
    assert abs(op.delta_f_n) < preload  # full contact
    st = S.initial_state(params, DRIVE, preload)
    st, tr = S.advance(params, DRIVE, st, 8 / 2500.0, preload_n=preload, record_stride=1)
    fc = tr.normal_force_n[0, -2 * S.steps_per_cycle_for(params, DRIVE):]
    assert fc.min() > 0
    assert (fc.max() - fc.min()) / 2 == pytest.approx(abs(op.delta_f_n), rel=1e-3)
    assert longitudinal.contact_force_amplitude_n(params, DRIVE) == pytest.approx(
        abs(op.delta_f_n), rel=1e-4)
    if params.k1_n_per_m == STIFF.k1_n_per_m:  # the tilt moves it, here by a lot
        untilted = longitudinal.contact_force_amplitude_n(params.replace(tilt_rad=0.0), DRIVE)
        assert abs(op.delta_f_n) > 1.3 * untilted
        assert abs(math.degrees(op.contact_phase_rad)) > 30.0


@pytest.mark.parametrize("tilt", [0.05, -0.05])
def test_tilted_full_contact_matches_the_exact_phase_closed_form(tilt):
    """The thrust-velocity curve of the time domain against the root of the exact-phase
    cycle average (thrust.thrust_quadrature_n) with the tilted contact-force phasor; the
    untilted closed form misses it by more than the tolerance."""
    p, preload = STIFF.replace(tilt_rad=tilt), 10.0
    op = thrust.operating_point(p, DRIVE, preload)
    assert not op.closed_form_exact  # the contact force is off the tip velocity's phase
    op0 = thrust.operating_point(p.replace(tilt_rad=0.0), DRIVE, preload)
    loads = op.stall_force_n() * np.array([0.0, 0.3, 0.6])
    ss = S.thrust_velocity_curve(p, DRIVE, preload, loads)
    assert np.all(ss.contact_fraction == 1.0)
    w = op.tip_speed_m_s

    def root(o, f):
        return brentq(lambda v: float(o.thrust_n(v)) - f, -1e-3 * w, w, xtol=1e-12)

    expected = np.array([root(op, f) for f in loads])
    untilted = np.array([root(op0, f) for f in loads])
    np.testing.assert_array_less(np.abs(ss.mean_velocity_m_s - expected), 0.02 * expected)
    assert np.max(np.abs(untilted - expected) / expected) > 0.05


@pytest.mark.parametrize("params, preload", [
    pytest.param(PAPER.replace(tilt_rad=0.05), 1.0, id="paper-tilt+0.05-1N-hammering"),
    pytest.param(PAPER.replace(tilt_rad=-0.05), 3.0, id="paper-tilt-0.05-3N-partial"),
    pytest.param(STIFF.replace(tilt_rad=0.05, tangential_stiffness_n_per_m=3.5e6,
                               mover_mass_kg=0.5), 10.0, id="stiff-tilt+0.05-10N-full"),
])
def test_tilted_simulation_is_converged(params, preload):
    assert_converged(params, DRIVE, preload)


def test_tilted_hammering_agrees_with_the_solve_ivp_reference():
    """Contact loss at 2 N (the foot in contact 31 % of the cycle), tilt -0.05 rad, rigid
    tangential contact, 0.1 kg mover: 2 ms from a hammering state against scipy's adaptive
    integration of the same equations. The untilted motor from the same state moves 4.7 %
    faster, so the check sees the tilt."""
    p = PAPER.replace(tangential_stiffness_n_per_m=math.inf, mover_mass_kg=0.1, tilt_rad=-0.05)
    st = S.initial_state(p, DRIVE, 2.0, mover_velocity_m_s=0.0)
    st, _ = S.advance(p, DRIVE, st, 0.02, preload_n=2.0)
    duration = 2e-3
    ref = solve_ivp_reference(p, DRIVE, 2.0, 0.0, duration, state=st, n_samples=41)
    new, tr = S.advance(p, DRIVE, st, duration, preload_n=2.0, record_stride=1)
    assert 0.1 < np.mean(tr.normal_force_n > 0) < 0.9
    v = (new.mover_x_m[0] - st.mover_x_m[0]) / duration
    assert v == pytest.approx(ref.mean_velocity_m_s, rel=0.005)
    y1 = np.interp(ref.t_s[1:], tr.t_s, tr.tip_y_m[0])
    np.testing.assert_allclose(y1, ref.y1_m[1:], atol=0.01 * np.max(np.abs(tr.tip_y_m[0])))
    untilted, _ = S.advance(p.replace(tilt_rad=0.0), DRIVE, st, duration, preload_n=2.0)
    v0 = (untilted.mover_x_m[0] - st.mover_x_m[0]) / duration
    assert abs(v0 - v) > 0.03 * abs(v)
