"""The default ('paper') preset meets each row of the targets table, docs/physics.md §7.

At 2.5 kHz, 100 Vpp with +50 V offset, preload 4 N unless the row says otherwise; computed with
the model directly (the protocol tests check the same rows through the simulated bench)."""

import numpy as np
import pytest

from labrig.physics import load_motor, longitudinal, simulate
from labrig.physics.kinematics import StackDrive

PAPER = load_motor("paper")
DRIVE = StackDrive.symmetric(2500.0, 100.0, 50.0, 90.0)


def test_longitudinal_resonance_peak_between_600_and_1100_hz():
    assert 600.0 <= longitudinal.resonance_peak_hz(PAPER) <= 1100.0


def test_amplitude_change_over_2_2_to_3_5_khz_at_most_3_percent():
    f = np.linspace(2200.0, 3500.0, 200)
    a = np.abs(longitudinal.frequency_response(PAPER, f)[:, 0])
    assert (a.max() - a.min()) / a.mean() * 100 <= 3.0


def test_no_load_speed_between_3_5_and_5_mm_s():
    v = simulate.steady_state(PAPER, DRIVE, 4.0).mean_velocity_m_s[0]
    assert 3.5e-3 <= v <= 5e-3


def test_stall_thrust_between_0_4_and_0_6_n():
    loads = np.linspace(0.0, 0.8, 17)
    v = simulate.thrust_velocity_curve(PAPER, DRIVE, 4.0, loads).mean_velocity_m_s
    i = np.flatnonzero((v[:-1] > 0) & (v[1:] <= 0))[0]
    stall = loads[i] + (loads[i + 1] - loads[i]) * v[i] / (v[i] - v[i + 1])
    assert 0.4 <= stall <= 0.6


def test_speed_vs_preload_unstable_low_best_near_4_reciprocates_high():
    """Unstable below 2.5 N (contact lost: the foot hammers), best near 4 N, no net motion
    above 10 N (the tip sticks elastically and the mover only rocks)."""
    preloads = np.array([1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0, 12.0])
    # from rest, as on the bench (the hammering regime depends on where it starts)
    state = simulate.initial_state(PAPER, DRIVE, preloads, mover_velocity_m_s=0.0)
    state, _ = simulate.advance(PAPER, DRIVE, state, 0.05, preload_n=preloads)
    cycles, spc = 200, 400
    state, tr = simulate.advance(PAPER, DRIVE, state, cycles / 2500.0, preload_n=preloads,
                                 record_stride=spc // 10)
    x = tr.mover_x_m[:, 9::10]  # position at the end of every cycle
    per_cycle = np.diff(x, axis=1) * 2500.0
    v = (x[:, -1] - x[:, 0]) / ((cycles - 1) / 2500.0)
    spread = per_cycle.std(axis=1)
    contact = (tr.normal_force_n > 0).mean(axis=1)
    low = preloads < 2.5
    assert np.all(contact[low] < 1.0)  # abnormal contact: the foot leaves the mover
    assert np.all(spread[low] / np.abs(v[low]) > 0.01)  # erratic, cycle to cycle
    stable = preloads >= 2.5
    best = preloads[stable][np.argmax(v[stable])]
    assert 2.5 <= best <= 5.0
    high = preloads >= 10.0
    assert np.all(np.abs(v[high]) < 0.05 * v.max())


def test_step_resolution_about_v0_over_f_per_cycle():
    """A burst of N cycles from rest moves the mover about N v0/f (less the start-up)."""
    v0 = simulate.steady_state(PAPER, DRIVE, 4.0).mean_velocity_m_s[0]
    n = 100
    state = simulate.initial_state(PAPER, DRIVE, 4.0, mover_velocity_m_s=0.0)
    state, _ = simulate.advance(PAPER, DRIVE, state, n / 2500.0, preload_n=4.0)
    state, _ = simulate.advance(PAPER, DRIVE.off(), state, 0.02, preload_n=4.0)
    step = state.mover_x_m[0] / n
    assert step == pytest.approx(v0 / 2500.0, rel=0.15)
    assert 0.5e-6 <= step <= 2e-6  # the paper's "about 1 um"
