"""The compiled kernel against an independent event-driven reference (issue 22 item 2):
``tests/reference.py::hybrid_reference`` integrates the same equations with scipy's LSODA,
events at every contact change and exact stick/slip (no regularisation). At 16 fixed points
(full contact, hammering, smooth contact loss, near-zero speed, loads, ``paper``, ``bench``,
``table1`` and off-preset motors) the kernel's velocity over a window of cycles lies within its
own error estimate (Richardson over its step ladder, ``simulate.STEP_ERROR_SAFETY``) plus the
reference's tolerance; at five points with a short mover time constant (full contact, contact
loss, smooth contact loss) the steady state of ``steady_state(..., error_tolerance=...)`` lies
within its stated ``error_m_s``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labrig.physics import load_motor
from labrig.physics import simulate as S
from labrig.physics.kinematics import StackDrive, tip_motion
from reference import hybrid_reference, kernel_window

pytestmark = pytest.mark.slow

PAPER = load_motor("paper")
BENCH = load_motor("bench")
TABLE1 = load_motor("table1")
DRIVE = StackDrive.symmetric()
#: off-preset motors: the hammering motor of issue 11, a light mover on a stiffer contact
ISSUE = PAPER.replace(m1_kg=0.015, m2_kg=0.7, k1_n_per_m=2.5e6, k2_n_per_m=3e7, k3_n_per_m=1.2e9)
ISSUE_DRIVE = StackDrive.symmetric(3200.0, 120.0, 60.0, 90.0)
LIGHT = PAPER.replace(mover_mass_kg=0.1, tangential_stiffness_n_per_m=1e7)
#: the reference's own tolerance on a window velocity, in units of the peak tip speed (LSODA at
#: rtol 1e-9 against Radau: < 1e-9 over a cycle, test_lsoda_and_radau_agree)
REFERENCE_TOLERANCE = 2e-5
WINDOW_CYCLES = 4
START_CYCLES = 200

POINTS = [  # (motor, drive, preload N, load N)
    pytest.param(PAPER, DRIVE, 1.0, 0.0, id="paper-1N-hammering"),
    pytest.param(PAPER, DRIVE, 3.0, 0.0, id="paper-3N-contact-loss"),
    pytest.param(PAPER, DRIVE, 4.0, 0.0, id="paper-4N-full"),
    pytest.param(PAPER, DRIVE, 4.0, 0.3, id="paper-4N-load-0.3N"),
    pytest.param(PAPER, DRIVE, 8.0, 0.0, id="paper-8N-full"),
    pytest.param(PAPER, DRIVE, 9.5, 0.0, id="paper-9.5N-slow"),
    pytest.param(PAPER, DRIVE, 11.0, 0.0, id="paper-11N-near-zero"),
    pytest.param(PAPER, StackDrive.symmetric(765.0), 11.0, 0.0, id="paper-765Hz-11N-mode"),
    pytest.param(BENCH, DRIVE, 2.5, 0.0, id="bench-2.5N-smooth-loss"),
    pytest.param(BENCH, DRIVE, 4.0, 0.0, id="bench-4N-smooth-loss"),
    pytest.param(BENCH, DRIVE, 4.0, 0.2, id="bench-4N-load-0.2N"),
    pytest.param(BENCH, DRIVE, 8.0, 0.0, id="bench-8N-full"),
    pytest.param(ISSUE, ISSUE_DRIVE, 2.0, 0.0, id="issue-2N-hammering"),
    pytest.param(ISSUE, ISSUE_DRIVE, 5.0, 0.0, id="issue-5N-full"),
    pytest.param(LIGHT, DRIVE, 6.0, 0.0, id="light-mover-6N"),
    pytest.param(TABLE1, StackDrive.symmetric(2720.0), 9.5, 0.0, id="table1-2720Hz-9.5N"),
]


def _start(params, drive, preload, load, cycles):
    st = S.initial_state(params, drive, preload, load)
    return S.advance(params, drive, st, cycles / drive.frequency_hz, preload_n=preload,
                     load_n=load)[0]


def _step_pair(params, drive) -> tuple[int, int]:
    """Steps per cycle of the finer run of ``steady_state(..., error_tolerance=...)``."""
    spc = S.steps_per_cycle_for(params, drive)
    return spc + spc % 2, S.IMPACT_STEPS_PER_CONTACT_PERIOD


@pytest.mark.parametrize("params, drive, preload, load", POINTS)
def test_kernel_window_within_its_error_estimate(params, drive, preload, load):
    """The step ladder of ``steady_state(..., error_tolerance=...)``: ``2 h`` and ``h``, and
    ``h / 2`` where the contact switches; the estimate of the finest value is
    ``STEP_ERROR_SAFETY`` x the larger of the last difference and the one before / 2."""
    st = _start(params, drive, preload, load, START_CYCLES)
    spc, imp = _step_pair(params, drive)
    v_2h, _ = kernel_window(params, drive, st, preload, load, WINDOW_CYCLES, spc // 2, imp // 2)
    v_h, contact = kernel_window(params, drive, st, preload, load, WINDOW_CYCLES, spc, imp)
    v, diff = v_h, abs(v_h - v_2h)
    if 0.0 < contact < 1.0:
        v, _ = kernel_window(params, drive, st, preload, load, WINDOW_CYCLES, 2 * spc, 2 * imp)
        diff = max(abs(v - v_h), diff / 2)
    estimate = S.STEP_ERROR_SAFETY * diff
    ref = hybrid_reference(params, drive, preload, load, state=st, settle_cycles=0,
                           measure_cycles=WINDOW_CYCLES, windows=1)
    tip = drive.omega_rad_s * tip_motion(params, drive).lateral_amplitude_m
    assert abs(v - ref.mean_velocity_m_s) <= estimate + REFERENCE_TOLERANCE * tip, (
        v_2h, v_h, v, ref.mean_velocity_m_s)


STEADY = [  # (motor, drive, preload, load, reference settling cycles: ~3 mover time constants)
    pytest.param(PAPER, DRIVE, 4.0, 0.3, 20, id="paper-4N-load-0.3N"),
    pytest.param(PAPER, DRIVE, 8.0, 0.0, 20, id="paper-8N"),
    pytest.param(BENCH, DRIVE, 8.0, 0.0, 20, id="bench-8N"),
    pytest.param(PAPER, DRIVE, 3.0, 0.0, 40, id="paper-3N-contact-loss"),
    pytest.param(BENCH, DRIVE, 4.0, 0.0, 30, id="bench-4N-smooth-loss"),
]


@pytest.mark.parametrize("params, drive, preload, load, ref_settle", STEADY)
def test_steady_state_within_its_stated_error(params, drive, preload, load, ref_settle):
    """The reference starts from the kernel's settled state and settles on its own for about
    three mover time constants (measured: 5-13 cycles at these points) before measuring."""
    ss = S.steady_state(params, drive, preload, load, error_tolerance=0.01)
    st = _start(params, drive, preload, load, int(ss.settled_cycles[0]))
    ref = hybrid_reference(params, drive, preload, load, state=st, settle_cycles=ref_settle,
                           measure_cycles=5, windows=1)
    tip = drive.omega_rad_s * tip_motion(params, drive).lateral_amplitude_m
    v = float(ss.mean_velocity_m_s[0])
    assert ss.error_met[0]
    assert abs(v - ref.mean_velocity_m_s) <= float(ss.error_m_s[0]) + REFERENCE_TOLERANCE * tip
    # the estimate is not vacuous: within 3x of the true error or below the reference tolerance
    assert float(ss.error_m_s[0]) <= max(3 * abs(v - ref.mean_velocity_m_s),
                                         10 * REFERENCE_TOLERANCE * tip)


def test_lsoda_and_radau_agree():
    """The reference's two stiff integrators agree over a cycle of contact loss with impacts
    (events at every contact change and stick/slip switch)."""
    st = _start(PAPER, DRIVE, 3.0, 0.0, START_CYCLES)
    a = hybrid_reference(PAPER, DRIVE, 3.0, 0.0, state=st, settle_cycles=0, measure_cycles=1,
                         windows=1, method="LSODA")
    b = hybrid_reference(PAPER, DRIVE, 3.0, 0.0, state=st, settle_cycles=0, measure_cycles=1,
                         windows=1, method="Radau")
    tip = DRIVE.omega_rad_s * tip_motion(PAPER, DRIVE).lateral_amplitude_m
    assert a.events == b.events > 4
    assert math.isclose(a.mean_velocity_m_s, b.mean_velocity_m_s, rel_tol=0,
                        abs_tol=1e-3 * REFERENCE_TOLERANCE * tip)


def test_reference_conserves_the_linear_full_contact_response():
    """Drive off the mover's motion: with a preload far above dF the contact never opens and the
    foot follows the linear steady state (longitudinal.frequency_response) the start state
    is on; the reference keeps it there over two cycles."""
    pre = 30.0
    st = S.initial_state(PAPER, DRIVE, pre)
    r = hybrid_reference(PAPER, DRIVE, pre, 0.0, state=st, settle_cycles=0, measure_cycles=2,
                         windows=1)
    end = S.initial_state(PAPER, DRIVE, pre, t_s=2 / DRIVE.frequency_hz)
    assert np.allclose(r.final[:4], [end.y1[0], end.y2[0], end.v1[0], end.v2[0]],
                       rtol=1e-4, atol=1e-4 * np.abs(r.final[:4]).max())
