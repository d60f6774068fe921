"""Time-domain simulator (labrig.physics.simulate) against independent expectations: the
closed-form cycle-averaged thrust (corrected Eq. 16), the linear frequency response (Eqs. 5-8),
Coulomb sliding in closed form, damped eigenvalues, an adaptive scipy integration of the same
equations, and the Fig. 18 trends of docs/physics.md §6."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from scipy.linalg import eig
from scipy.optimize import brentq

from labrig.physics import load_motor, longitudinal, thrust
from labrig.physics import simulate as S
from labrig.physics.kinematics import StackDrive, tip_motion

from reference import solve_ivp_reference

PRELOAD = 4.0  # N, full contact for the paper preset (dF ~ 3.8 N)


@pytest.fixture(scope="module")
def paper():
    return load_motor("paper")


@pytest.fixture(scope="module")
def drive():
    return StackDrive.symmetric()


@pytest.fixture(scope="module")
def rigid(paper):
    """Rigid tangential contact, 1 kg mover: the regime where the closed form is accurate."""
    return paper.replace(tangential_stiffness_n_per_m=math.inf, mover_mass_kg=1.0)


def _closed_form_root(params, drive, preload, load):
    """Steady velocity of the cycle-averaged model: root of F_e(v) = load (thrust.py)."""
    vmax = thrust.operating_point(params, drive, preload).tip_speed_m_s
    return brentq(lambda v: thrust.thrust_curve(params, drive, preload, v) - load, -1e-3 * vmax,
                  vmax, xtol=1e-12)


# (a) -------------------------------------------------------------------------------------------
def test_rigid_full_contact_matches_closed_form_thrust_curve(rigid, drive):
    assert longitudinal.contact_force_amplitude_n(rigid, drive) <= PRELOAD  # full contact
    stall = thrust.stall_force(rigid, drive, PRELOAD)
    v0 = thrust.no_load_speed(rigid, drive, PRELOAD)
    loads = stall * np.array([0.0, 0.225, 0.45, 0.675, 0.9])
    ss = S.thrust_velocity_curve(rigid, drive, PRELOAD, loads)
    expected = np.array([_closed_form_root(rigid, drive, PRELOAD, f) for f in loads])
    assert np.all(ss.contact_fraction == 1.0)
    # 2 % relative; near stall the velocity is small, so add 0.5 % of the no-load speed
    tol = 0.02 * np.abs(expected) + np.where(loads > 0.8 * stall, 0.005 * v0, 0.0)
    np.testing.assert_array_less(np.abs(ss.mean_velocity_m_s - expected), tol)


# (b) -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kx", [math.inf, 3.5e6])
def test_outputs_off_mover_stays_and_contact_force_is_preload(paper, drive, kx):
    p = paper.replace(tangential_stiffness_n_per_m=kx)
    off = drive.off()
    load = 0.5  # below mu * F0 = 1.2 N: static friction holds it
    st = S.initial_state(p, off, PRELOAD, load)
    assert st.mover_v_m_s[0] == 0.0
    new, tr = S.advance(p, off, st, 0.01, preload_n=PRELOAD, load_n=load, record_stride=50)
    assert np.all(tr.mover_v_m_s == 0.0)
    assert np.all(np.abs(tr.mover_x_m) < 1e-15)
    np.testing.assert_allclose(tr.normal_force_n, PRELOAD, rtol=1e-12)
    np.testing.assert_allclose(tr.friction_force_n, load, rtol=1e-9)
    assert new.t_s == pytest.approx(0.01)


def test_outputs_off_overload_slides_back_as_coulomb_predicts(rigid, drive):
    """Load above mu F0: M v' = mu F0 - eps v - F_L, v(0) = 0 (slip = -v > 0)."""
    p, off, load = rigid, drive.off(), 2.0
    st = S.initial_state(p, off, PRELOAD, load)
    t_end = 0.02
    new, _ = S.advance(p, off, st, t_end, preload_n=PRELOAD, load_n=load)
    m, eps, drive_f = p.mover_mass_kg, p.viscous_n_s_per_m, p.mu * PRELOAD - load
    v_exact = drive_f / eps * (1 - math.exp(-eps * t_end / m))
    x_exact = drive_f / eps * (t_end - m / eps * (1 - math.exp(-eps * t_end / m)))
    assert new.mover_v_m_s[0] == pytest.approx(v_exact, rel=1e-4)
    assert new.mover_x_m[0] == pytest.approx(x_exact, rel=1e-3)


def test_rail_friction_stops_a_coasting_mover_without_reversing_it(rigid, drive):
    """No contact friction, rail friction only: v(t) = v0 - F_rail t / M until it stops."""
    p = rigid.replace(mu=0.0, viscous_n_s_per_m=0.0, rail_friction_n=0.5)
    off, v0 = drive.off(), 2e-3
    st = S.initial_state(p, off, PRELOAD, 0.0, mover_velocity_m_s=v0)
    t_stop = v0 * p.mover_mass_kg / p.rail_friction_n
    half, _ = S.advance(p, off, st, 0.5 * t_stop, preload_n=PRELOAD)
    assert half.mover_v_m_s[0] == pytest.approx(0.5 * v0, rel=1e-3)
    end, _ = S.advance(p, off, half, t_stop, preload_n=PRELOAD)
    assert end.mover_v_m_s[0] == 0.0
    assert end.mover_x_m[0] == pytest.approx(0.5 * v0 * t_stop, rel=1e-3)


# (c) -------------------------------------------------------------------------------------------
def test_minus_90_degrees_reverses_the_velocity(paper, drive):
    back = StackDrive.symmetric(phase_deg=-90.0)
    fwd = S.speed_vs_preload(paper, drive, [PRELOAD, 6.0])
    rev = S.speed_vs_preload(paper, back, [PRELOAD, 6.0])
    assert np.all(fwd.mean_velocity_m_s > 0)
    np.testing.assert_allclose(-rev.mean_velocity_m_s, fwd.mean_velocity_m_s, rtol=0.01)


# (d) -------------------------------------------------------------------------------------------
def test_frictionless_full_contact_foot_amplitude_is_the_linear_response(paper, drive):
    p = paper.replace(mu=0.0, viscous_n_s_per_m=0.0)
    tm = tip_motion(p, drive)
    y_lin = longitudinal.frequency_response(p, drive.frequency_hz, tm.force_amplitude_n)
    period = 1.0 / drive.frequency_hz
    st = S.initial_state(p, drive, PRELOAD)
    st, _ = S.advance(p, drive, st, 20 * period, preload_n=PRELOAD)
    _, tr = S.advance(p, drive, st, 4 * period, preload_n=PRELOAD, record_stride=1)
    y1 = tr.tip_y_m[0]
    assert np.all(tr.normal_force_n > 0)
    amp = 0.5 * (y1.max() - y1.min())
    assert amp == pytest.approx(abs(y_lin[0]), rel=0.01)
    assert np.all(tr.friction_force_n == 0.0) and np.all(tr.mover_v_m_s == tr.mover_v_m_s[0, 0])


# (e) -------------------------------------------------------------------------------------------
def test_agrees_with_solve_ivp_reference_on_a_short_span(rigid, drive):
    p = rigid.replace(mover_mass_kg=0.1)  # light mover: accelerates from rest within the span
    st = S.initial_state(p, drive, PRELOAD, 0.1, mover_velocity_m_s=0.0)
    duration = 8e-3
    ref = solve_ivp_reference(p, drive, PRELOAD, 0.1, duration, state=st, n_samples=21)
    new, tr = S.advance(p, drive, st, duration, preload_n=PRELOAD, load_n=0.1, record_stride=1)
    v_lab = (new.mover_x_m[0] - st.mover_x_m[0]) / duration
    assert v_lab == pytest.approx(ref.mean_velocity_m_s, rel=0.01)
    assert new.mover_v_m_s[0] == pytest.approx(ref.mover_v_m_s[-1], rel=0.01)
    # foot displacement at the reference's sample times, within 1 % of its amplitude
    y1 = np.interp(ref.t_s[1:], tr.t_s, tr.tip_y_m[0])
    amp = np.max(np.abs(tr.tip_y_m[0]))
    np.testing.assert_allclose(y1, ref.y1_m[1:], atol=0.01 * amp)


# (f) -------------------------------------------------------------------------------------------
def test_steady_state_momentum_and_normal_force_balance(paper, drive):
    """Cycle means at steady state: contact force = preload (y from the static equilibrium),
    tangential force on the mover = load (its velocity no longer changes)."""
    load = 0.2
    st = S.initial_state(paper, drive, PRELOAD, load)
    period = 1.0 / drive.frequency_hz
    st, _ = S.advance(paper, drive, st, 100 * period, preload_n=PRELOAD, load_n=load)
    _, tr = S.advance(paper, drive, st, 50 * period, preload_n=PRELOAD, load_n=load,
                      record_stride=1)
    assert tr.normal_force_n.mean() == pytest.approx(PRELOAD, rel=2e-3)
    assert tr.friction_force_n.mean() == pytest.approx(load, abs=0.01 * paper.mu * PRELOAD)


def test_free_decay_after_drive_off_follows_damped_eigenvalues(paper, drive):
    """Drive off, foot in contact: the slow mode decays at -Re(lambda) of the damped linear
    system (M, C incl. contact damping, K)."""
    m = longitudinal.mass_matrix(paper)
    k = longitudinal.stiffness_matrix(paper)
    c = longitudinal.damping_matrix(paper, include_contact=True)
    a = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(m, k), -np.linalg.solve(m, c)]])
    lam = eig(a)[0]
    slow = lam[np.argmin(np.abs(lam))]
    sigma, f_slow = -slow.real, abs(slow.imag) / (2 * math.pi)
    p = paper.replace(mu=0.0, viscous_n_s_per_m=0.0)
    st = S.initial_state(p, drive, PRELOAD)
    st, _ = S.advance(p, drive.off(), st, 3e-3, preload_n=PRELOAD)  # fast mode dies out
    _, tr = S.advance(p, drive.off(), st, 30e-3, preload_n=PRELOAD, record_stride=1)
    y1 = tr.tip_y_m[0]
    win = 1.0 / f_slow

    def envelope(t0):
        sel = (tr.t_s >= t0) & (tr.t_s < t0 + win)
        return np.max(np.abs(y1[sel]))
    t1, t2 = tr.t_s[0], tr.t_s[0] + 20e-3
    assert envelope(t2) / envelope(t1) == pytest.approx(math.exp(-sigma * (t2 - t1)), rel=0.02)


def test_segments_resume_exactly_and_results_pickle(paper, drive):
    st = S.initial_state(paper, drive, [3.0, 4.0, 6.0], 0.1)
    dt = S.time_step_s(paper, drive)
    n = 3000
    whole, tw = S.advance(paper, drive, st, 2 * n * dt, preload_n=[3.0, 4.0, 6.0], load_n=0.1,
                          record_stride=100)
    half, t1 = S.advance(paper, drive, st, n * dt, preload_n=[3.0, 4.0, 6.0], load_n=0.1,
                         record_stride=100)
    half, t2 = S.advance(paper, drive, half, n * dt, preload_n=[3.0, 4.0, 6.0], load_n=0.1,
                         record_stride=100)
    joined = S.Trace.concatenate([t1, t2])
    np.testing.assert_allclose(joined.t_s, tw.t_s, rtol=1e-12)
    np.testing.assert_allclose(joined.mover_x_m, tw.mover_x_m, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(half.y1, whole.y1, rtol=1e-6, atol=1e-18)
    assert half.t_s == pytest.approx(whole.t_s)
    again = pickle.loads(pickle.dumps((whole, tw)))
    np.testing.assert_array_equal(again[1].normal_force_n, tw.normal_force_n)
    assert tw.mover_x_m.shape == (3, 2 * n // 100) and tw.t_s.shape == (2 * n // 100,)


def test_bad_input_raises_value_error_naming_the_field(paper, drive):
    st = S.initial_state(paper, drive, PRELOAD)
    with pytest.raises(ValueError, match="duration_s"):
        S.advance(paper, drive, st, -1.0, preload_n=PRELOAD)
    with pytest.raises(ValueError, match="preload_n"):
        S.initial_state(paper, drive, -1.0)
    with pytest.raises(ValueError, match="load_n"):
        S.advance(paper, drive, st, 1e-3, preload_n=PRELOAD, load_n=[0.0, 1.0])
    with pytest.raises(ValueError, match="steps_per_cycle"):
        S.steady_state(paper, drive, PRELOAD, steps_per_cycle=0)


# (g) The Fig. 18 trends of notes section 6 for the paper preset are checked, row by row of the
# targets table, in tests/test_targets.py (from rest, as on the bench: the separated regime below
# dF has several attractors, so a run started at the closed-form speed lands on the fast one).
