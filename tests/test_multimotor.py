"""Multi-motor batches (labrig.physics.simulate.advance_many, labrig.fit.model.velocities_many):
every trajectory with its own motor, step and impact sub-steps in one kernel call, equal bit for
bit to separate single-motor calls, whatever the batch order; the ``step_factor`` keyword of the
step bound (default = the step before the keyword existed, 1.0 close to it in full contact)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from labrig.physics import _kernel, load_motor, longitudinal
from labrig.physics import simulate as S
from labrig.physics.kinematics import StackDrive
from labrig.fit.model import SimSettings, VelocityGroups, steady_velocity_m_s, \
    steady_velocity_many

PAPER = load_motor("paper")
DRIVE = StackDrive.symmetric()  # 2.5 kHz
#: k3 over 1e8..1e11 N/m (400, 597, 1334, 4217 steps per cycle at 2.5 kHz; impact sub-steps
#: (n_sub, hold) (7, 64) for the softest, (20, 22) for the others), mu, gamma, g_F
MOTORS = [
    PAPER.replace(k3_n_per_m=1e8, mu=0.15, gamma=2.5, force_gain_n_per_v=0.085),
    PAPER,
    PAPER.replace(k3_n_per_m=1e10, mu=0.5, gamma=1.9, force_gain_n_per_v=0.070),
    PAPER.replace(k3_n_per_m=1e11, mu=0.22, gamma=2.6, force_gain_n_per_v=0.080),
]
#: per motor: hammering, partial contact (both below dF ~ 3.8 N) and full contact, N
PRELOADS = np.array([1.0, 3.0, 6.0])
CYCLES = 12


def _fields(st: S.SimState) -> list[np.ndarray]:
    return st.arrays() + [st.timer()]


def _batch():
    """Trajectory list (motor per trajectory), preloads, loads and start velocities."""
    ps = [p for p in MOTORS for _ in PRELOADS]
    pre = np.tile(PRELOADS, len(MOTORS))
    lo = np.linspace(0.0, 0.2, pre.size)
    v0 = np.linspace(0.0, 0.01, pre.size)
    return ps, pre, lo, v0


def test_the_motors_cover_different_steps_sub_steps_and_contact_loss():
    dts = [S.time_step_s(p, DRIVE) for p in MOTORS]
    subs = [S.impact_substeps(p, dt)[0] for p, dt in zip(MOTORS, dts)]
    assert len(set(dts)) == len(MOTORS) and len(set(subs)) == 2
    for p in MOTORS:  # contact loss at the lowest preloads, full contact at the highest
        df = longitudinal.contact_force_amplitude_n(p, DRIVE)
        assert PRELOADS[0] < PRELOADS[1] < df < PRELOADS[2]


def test_many_motors_equal_separate_single_motor_calls_bit_for_bit():
    ps, pre, lo, v0 = _batch()
    st = S.initial_state_many(ps, DRIVE, pre, lo, v0)
    new, trace = S.advance_many(ps, DRIVE, st, CYCLES / DRIVE.frequency_hz, preload_n=pre,
                                load_n=lo)
    assert trace is None and new.t_s == st.t_s + CYCLES / DRIVE.frequency_hz
    n = PRELOADS.size
    for j, p in enumerate(MOTORS):
        sl = slice(j * n, (j + 1) * n)
        one = S.initial_state(p, DRIVE, pre[sl], lo[sl], v0[sl])
        for a, b in zip(_fields(one), _fields(st)):
            np.testing.assert_array_equal(a, b[sl])
        alone, _ = S.advance(p, DRIVE, one, CYCLES / DRIVE.frequency_hz, preload_n=pre[sl],
                             load_n=lo[sl])
        for a, b in zip(_fields(alone), _fields(new)):
            np.testing.assert_array_equal(a, b[sl])
    # the hammering trajectories did sub-step (the impact timer is state)
    assert np.all(new.timer()[PRELOADS.size - 1::PRELOADS.size] == 0)  # full contact
    assert np.any(new.timer() > 0)  # a hammering trajectory is inside an impact hold


def test_batch_order_does_not_change_a_result():
    ps, pre, lo, v0 = _batch()
    st = S.initial_state_many(ps, DRIVE, pre, lo, v0)
    ref, _ = S.advance_many(ps, DRIVE, st, CYCLES / DRIVE.frequency_hz, preload_n=pre,
                            load_n=lo)
    perm = np.random.default_rng(3).permutation(len(ps))
    st_p = S.SimState(st.t_s, *(a[perm] for a in st.arrays()))
    new, _ = S.advance_many([ps[i] for i in perm], DRIVE, st_p, CYCLES / DRIVE.frequency_hz,
                            preload_n=pre[perm], load_n=lo[perm])
    inv = np.argsort(perm)
    for a, b in zip(_fields(ref), _fields(new)):
        np.testing.assert_array_equal(a, b[inv])


def test_lanes_cover_the_batch_once_and_balance_the_cost():
    """The parallel kernel's lanes (one per thread): each trajectory in exactly one lane, the
    lanes' total costs within the largest single cost of each other."""
    rng = np.random.default_rng(1)
    for batch, n_lanes in ((2304, 2), (37, 3), (5, 8), (1, 2)):
        cost = np.sort(rng.uniform(400, 4217, batch))  # sorted: the worst case for chunks
        order, start = _kernel.lanes(cost, n_lanes)
        assert start[0] == 0 and start[-1] == batch and np.all(np.diff(start) > 0)
        np.testing.assert_array_equal(np.sort(order), np.arange(batch))
        totals = [cost[order[a:b]].sum() for a, b in zip(start[:-1], start[1:])]
        assert len(totals) == min(n_lanes, batch)
        assert max(totals) - min(totals) <= cost.max()


def test_recording_needs_one_step_and_then_equals_single_motor_traces():
    pair = [PAPER, PAPER.replace(mu=0.5, gamma=2.5)]  # same k3: same step
    ps = [p for p in pair for _ in (0, 1)]
    pre = np.array([2.0, 5.0, 2.0, 5.0])
    st = S.initial_state_many(ps, DRIVE, pre)
    new, tr = S.advance_many(ps, DRIVE, st, 3 / DRIVE.frequency_hz, preload_n=pre,
                             record_stride=40)
    assert tr is not None
    for j, p in enumerate(pair):
        sl = slice(2 * j, 2 * j + 2)
        one, tr1 = S.advance(p, DRIVE, S.initial_state(p, DRIVE, pre[sl]), 3 / DRIVE.frequency_hz,
                             preload_n=pre[sl], record_stride=40)
        assert tr1 is not None
        np.testing.assert_array_equal(tr1.t_s, tr.t_s)
        for name in ("tip_x_m", "tip_y_m", "foot_velocity_m_s", "normal_force_n",
                     "friction_force_n", "mover_x_m", "mover_v_m_s"):
            np.testing.assert_array_equal(getattr(tr1, name), getattr(tr, name)[sl])
    mixed = [PAPER, MOTORS[3]]
    st2 = S.initial_state_many(mixed, DRIVE, 4.0)
    with pytest.raises(ValueError, match="record_stride"):
        S.advance_many(mixed, DRIVE, st2, 1e-4, preload_n=4.0, record_stride=10)
    S.advance_many(mixed, DRIVE, st2, 1e-4, preload_n=4.0)  # fine without recording


def test_bad_input_raises_value_error_naming_the_argument():
    st = S.initial_state_many(MOTORS, DRIVE, 4.0)
    assert st.batch == len(MOTORS)
    with pytest.raises(ValueError, match="params_list has 3 motors, the batch has 4"):
        S.advance_many(MOTORS[:3], DRIVE, st, 1e-4, preload_n=4.0)
    with pytest.raises(ValueError, match="params_list"):
        S.advance_many(PAPER, DRIVE, st, 1e-4, preload_n=4.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"params_list\[1\]"):
        S.initial_state_many([PAPER, "paper"], DRIVE, 4.0)  # type: ignore[list-item]
    with pytest.raises(ValueError, match="preload_n has 3 values, the batch has 4"):
        S.initial_state_many(MOTORS, DRIVE, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="load_n"):
        S.advance_many(MOTORS, DRIVE, st, 1e-4, preload_n=4.0, load_n=[0.0, 1.0])
    with pytest.raises(ValueError, match="mover_velocity_m_s"):
        S.initial_state_many(MOTORS, DRIVE, 4.0, 0.0, [0.0, 0.1])
    for bad in (0.0, 2.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="step_factor"):
            S.advance_many(MOTORS, DRIVE, st, 1e-4, preload_n=4.0, step_factor=bad)
        with pytest.raises(ValueError, match="step_factor"):
            S.steady_state(PAPER, DRIVE, 4.0, step_factor=bad)


def test_step_factor_default_is_the_step_before_the_keyword():
    """The default step bound is ``0.3 / w_max`` (the paper motor at 2.5 kHz: 597 steps per
    cycle), and the mover positions after 30 cycles equal those of the kernel before the
    parameter table (commit 09b1172; rtol 1e-12 leaves room for another libm only)."""
    w_max = 2 * np.pi * float(np.max(longitudinal.modes(PAPER)[0]))
    assert S.time_step_s(PAPER, DRIVE) == min(1 / (400 * DRIVE.frequency_hz), 0.3 / w_max)
    assert S.steps_per_cycle_for(PAPER, DRIVE) == 597
    assert S.steps_per_cycle_for(PAPER, DRIVE, step_factor=1.0) == 400
    st = S.initial_state(PAPER, DRIVE, [4.0, 8.0], 0.05)
    new, _ = S.advance(PAPER, DRIVE, st, 30 / DRIVE.frequency_hz, preload_n=[4.0, 8.0],
                       load_n=0.05)
    np.testing.assert_allclose(new.mover_x_m, [5.1418149494919104e-05, 1.2671456071286191e-05],
                               rtol=1e-12, atol=0)
    same, _ = S.advance(PAPER, DRIVE, st, 30 / DRIVE.frequency_hz, preload_n=[4.0, 8.0],
                        load_n=0.05, step_factor=S.STEP_FACTOR)
    np.testing.assert_array_equal(same.mover_x_m, new.mover_x_m)


def test_coarse_step_factor_stays_close_in_full_contact():
    """``step_factor = 1.0`` against the default 0.3 in full contact (1.1 to 2 x dF; k3 1e9 to
    1e11 N/m, mu 0.1 to 0.6; 150 + 100 cycles): measured velocity differences <= 0.012 % of
    the tip speed ``w x_P`` (k3 1e10, mu 0.6), i.e. <= 0.13 % of the velocity where it is
    above 5 % of the tip speed; asserted: 0.05 % of the tip speed (4x margin). Near zero net
    speed (mu 0.6, 2 dF) the relative difference is large only because the velocity is."""
    for k3 in (1e9, 1e10, 1e11):
        for mu in (0.1, 0.6):
            p = PAPER.replace(k3_n_per_m=k3, mu=mu)
            pre = np.array([1.1, 1.5, 2.0]) * longitudinal.contact_force_amplitude_n(p, DRIVE)
            a = S.steady_state(p, DRIVE, pre, settle_cycles=150, measure_cycles=100)
            b = S.steady_state(p, DRIVE, pre, settle_cycles=150, measure_cycles=100,
                               step_factor=1.0)
            assert np.all(a.contact_fraction == 1.0) and np.all(b.contact_fraction == 1.0)
            assert b.steps_per_cycle < a.steps_per_cycle
            tip = DRIVE.omega_rad_s * S.tip_motion(p, DRIVE).lateral_amplitude_m
            dv = np.abs(b.mean_velocity_m_s - a.mean_velocity_m_s)
            np.testing.assert_array_less(dv, 5e-4 * tip)


def test_coarse_step_factor_coarsens_impacts_and_stays_close_in_contact_loss():
    """``step_factor = 1.0`` also takes ``0.3 / 1.0`` of the default impact sub-steps; in contact
    loss (0.3 to 0.9 dF, k3 2e9 and 1e10 N/m; 20 + 20 cycles, the fit scan's windows) the
    velocities moved by <= 0.05 % of the tip speed ``w x_P``; asserted: 0.5 % (10x margin)."""
    p = PAPER.replace(k3_n_per_m=1e10)
    dt = S.time_step_s(p, DRIVE)
    tc = 2 * math.pi * math.sqrt(p.m1_kg / (p.k1_n_per_m + p.k3_n_per_m))
    assert S.impact_substeps(p, dt)[0] == math.ceil(dt * 400 / tc - 1e-9)
    assert S.impact_substeps(p, dt, S._impact_steps(1.0))[0] == math.ceil(dt * 120 / tc - 1e-9)
    assert S._impact_steps(S.STEP_FACTOR) is None
    for k3 in (2e9, 1e10):
        p = PAPER.replace(k3_n_per_m=k3)
        pre = np.array([0.3, 0.6, 0.9]) * longitudinal.contact_force_amplitude_n(p, DRIVE)
        a = S.steady_state(p, DRIVE, pre, settle_cycles=20, measure_cycles=20)
        b = S.steady_state(p, DRIVE, pre, settle_cycles=20, measure_cycles=20, step_factor=1.0)
        assert np.all(a.contact_fraction < 0.8)
        tip = DRIVE.omega_rad_s * S.tip_motion(p, DRIVE).lateral_amplitude_m
        np.testing.assert_array_less(np.abs(b.mean_velocity_m_s - a.mean_velocity_m_s),
                                     5e-3 * tip)


# ------------------------------------------------------------------------------- fit model
def _table() -> pd.DataFrame:
    """Three drive groups (2.5 kHz forward and reverse, 2 kHz), contact loss to full contact."""
    pre = [1.0, 2.0, 4.0, 6.0, 1.5, 5.0, 2.0, 5.0, 8.0]
    return pd.DataFrame({
        "frequency_hz": [2500.0] * 6 + [2000.0] * 3, "vpp_v": 100.0, "offset_v": 50.0,
        "direction": [1, 1, 1, 1, -1, -1, 1, 1, 1], "window_cycles": 8,
        "preload_n": pre, "load_n": [0.0, 0.1, 0.0, 0.2, 0.0, 0.0, 0.0, 0.1, 0.0],
        "velocity_m_s": [0.008, 0.009, 0.009, 0.005, -0.008, -0.006, 0.007, 0.007, 0.002]})


def test_velocities_many_equals_velocities_per_motor_bit_for_bit():
    groups = VelocityGroups(_table())
    settings = SimSettings((15, 15, 15), None, 400)
    many = groups.velocities_many(MOTORS, settings)
    assert groups.calls == len(groups) == 3 and groups.trajectories == 9 * len(MOTORS)
    for p, v in zip(MOTORS, many):
        single = groups.velocities(p, settings)[0]
        assert np.all(np.isfinite(v))
        np.testing.assert_array_equal(v, single)
    rows = np.array([0, 2, 4])  # two groups only
    calls = groups.calls
    sub = groups.velocities_many(MOTORS, settings, rows=rows, measure_cycles=5)
    assert groups.calls == calls + 2
    for p, v in zip(MOTORS, sub):
        np.testing.assert_array_equal(
            v, groups.velocities(p, settings, rows=rows, measure_cycles=5)[0])
        assert np.all(np.isnan(np.delete(v, rows))) and np.all(np.isfinite(v[rows]))
    coarse = groups.velocities_many(MOTORS[2:], settings, rows=rows, step_factor=1.0)
    np.testing.assert_array_equal(
        coarse[1], groups.velocities(MOTORS[3], settings, rows=rows, step_factor=1.0)[0])
    assert groups.velocities_many([], settings) == []


def test_steady_velocity_many_equals_steady_velocity_m_s():
    ps, pre, lo, v0 = _batch()
    kw = dict(settle_cycles=6, measure_cycles=4, steps_per_cycle=400)
    v = steady_velocity_many(ps, DRIVE, pre, lo, v0, **kw)
    for i, p in enumerate(ps):
        assert v[i] == steady_velocity_m_s(p, DRIVE, pre[i], lo[i], v0[i], **kw)[0]
