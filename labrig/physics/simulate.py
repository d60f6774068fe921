"""Time-domain simulation of tip, contact and mover: batched, compiled, fixed step.

The model (docs/physics.md §2-6; all SI). ``y`` is measured from the static equilibrium
under the mean preload ``F0``, positive compressing the contact; only AC parts of the drive enter
(the DC offsets and the mean lumped force shift the static equilibrium, absorbed in ``F0``).

* Longitudinal two-mass model, paper Eq. 5 plus damping ``C = damping_matrix(p,
  include_contact=False)`` (notes section 2) and the unilateral contact (Eq. 12, notes section 3)::

      m1 y1'' =  F_ac(t) - k1 (y1 - y2) - (C y')_1 - (F_c - F0)
      m2 y2'' = -F_ac(t) - k2 y2 + k1 (y1 - y2) - (C y')_2
      F_c = max(0, F0 + k3 y_n + c3 y_n')  while F0 + k3 y_n > 0, else 0   (c3: contact damping)

  with the normal penetration ``y_n = y1 + sin(tilt) x_tip``: a stator axis tilted by
  ``tilt_rad`` against the mover's normal (assembly error) turns the lateral tip motion partly
  into normal motion, positive tilt pressing harder while the tip is forward of centre; the
  tip's motion along the mover is ``x_tip - sin(tilt) y1``. Left out: ``cos(tilt) - 1``
  (second order) and the friction's share ``sin(tilt) F_t`` of the force along the stator
  axis (at most ``mu |sin(tilt)|`` of the normal force: 1.5 % at the 0.05 rad range limit).

  ``F_ac(t) = F sin(wt + phi_F)`` from :func:`labrig.physics.kinematics.tip_motion`. In full
  contact this is exactly the linear model of :func:`longitudinal.frequency_response`.
* Tip lateral motion prescribed (quasi-static stacks, notes section 1):
  ``x_tip = X sin(wt + phi_x)``.
* Tangential contact: spring ``k_x`` (``tangential_stiffness_n_per_m``, compliance ``c_x = 1/k_x``,
  0 when infinite) between tip and contact point; Coulomb friction ``mu F_c`` (Eq. 11) with exact
  stick by a return-mapping step, plus ``eps_c * slip`` while slipping in contact. When the contact
  opens the tangential force is 0 (the spring relaxes). Departs from the paper, which has
  neither the compliance nor the separation (notes section 6 needs both for Fig. 18).
* Mover (notes section 5): ``M v' = F_t - F_L - F_rail sgn(v)``, the load ``F_L`` opposing +x.

Integration: velocity Verlet (kick-drift-kick) for the longitudinal masses and an implicit
(backward Euler) stick/slip step for the tangential force and the mover. Per step, with the
tangential force ``F_t`` (state), the new contact force ``F_c'`` and the tip's mean velocity over
the step ``v_tip' = (x_tip(t + dt) - x_tip(t)) / dt``::

    stick trial  F_t' = [c_x F_t + dt (v_tip' - v_m) + dt^2 F_L / M] / (c_x + dt^2 / M)
    |F_t'| <= mu F_c'   -> stick (contact point moves with the mover)
    F_c' == 0           -> F_t' = 0
    else, s = sgn(trial) F_t' = [s mu F_c' + eps_c (v_tip' + c_x F_t / dt - v_m + dt F_L / M)]
                                / [1 + eps_c (c_x / dt + dt / M)]
    v_m' = v_m + dt (F_t' - F_L) / M,  then |v_m'| reduced by dt F_rail / M (never past 0)
    x_m' = x_m + dt v_m'

The stick trial is the force that makes the contact point's velocity
``v_tip' - c_x (F_t' - F_t) / dt`` equal the mover's new velocity; the slip formula solves ``F_t' = s mu F_c' + eps_c slip'`` with the
same implicit velocities (with ``c_x = 0`` a stick step gives ``v_m' = v_tip'`` exactly, so the
mover follows the tip's displacement exactly). Using the step-mean tip velocity rather than the
end-of-step one cut the change on halving the step of a compliant contact at 600 steps per
cycle from 0.6-3 % to <= 0.15 % (full contact, 4-8 N; the error itself is about twice that
change, the scheme being first order). Rail friction is applied after the stick test (a
stick step with rail friction is then not exact).

Step size: ``dt <= min(1 / (steps_per_cycle f), s / w_max, s m_i / c_ii)`` with ``w_max`` the
highest undamped longitudinal mode (71 kHz foot-contact mode for the default motor; the last
bound guards strong contact damping) and the accuracy factor ``s = step_factor`` (default
``STEP_FACTOR = 0.3``; velocity Verlet is stable below ``w dt = 2``, and 1.0 moves full-contact
velocities by <= 0.012 % of the tip speed, tests/test_multimotor.py). Notes section 5: >= 400
steps per cycle for convergence.
Impacts (notes sections 6-7): a step in which the contact opens or closes, and the steps of one
contact period ``2 pi sqrt(m1 / (k1 + k3))`` after it, are integrated in sub-steps of
``1 / IMPACT_STEPS_PER_CONTACT_PERIOD`` of that period (:func:`impact_substeps`; a
``step_factor`` other than the default scales that count by ``STEP_FACTOR / step_factor``); the
remaining count is state (``SimState.impact_steps_left``).

Multi-motor batches (:func:`initial_state_many`, :func:`advance_many`): trajectory ``i`` runs
its own motor ``params_list[i]`` at its own step and impact sub-steps, all under one drive in
one kernel call (the fit's search evaluates many parameter vectors at once); each trajectory
equals its single-motor run bit for bit.

Steady state (:func:`steady_state`): each trajectory settles on its own, window by window,
until :func:`is_stationary` passes on its own window means, so a result does not depend on the
rest of its batch; ``window_spread_m_s`` and ``standard_error_m_s`` report the measurement's
window-to-window spread. The scheme is first order in the mean velocity (docs/physics-numerics.md):
halving the step moves it by about half its error, so "halving moves it by <= x" bounds the error
by about 2x, not x. Against the event-driven reference (tests/test_reference_solver.py) the
default step is off by 0.1-0.2 % of the speed in full contact at ``paper`` (more where the
speed is small against the tip speed: +1.7 % at 9.5 N). ``error_tolerance=`` gives each result
its own estimate (Richardson over a step pair + settling drift) and refines the step to meet it.

Known limits: in stick the tangential spring and the mover form an undamped oscillator at
``sqrt(k_x / M)`` (no tangential damping in the model): after the drive stops, a compliant-contact
mover keeps rocking with an amplitude up to ``mu F0 / k_x``. Near zero net speed (>= 10 N for the
default motor) the mover only rocks and the mean is erratic: look at ``standard_error_m_s``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from labrig.physics import _kernel
from labrig.physics import longitudinal, thrust
from labrig.physics.kinematics import StackDrive, tip_motion
from labrig.physics._kernel import set_kernel_threads, single_threaded
from labrig.physics.params import MotorParams

__all__ = [
    "SimState", "Trace", "SteadyState", "time_step_s", "steps_per_cycle_for", "initial_state",
    "advance", "steady_state", "speed_vs_preload", "thrust_velocity_curve",
    "closed_form_velocity_m_s", "auto_settle_cycles", "impact_substeps", "is_stationary",
    "initial_state_many", "advance_many", "STEP_FACTOR", "remaining_drift_m_s",
    "ERROR_FLOOR_TIP_SPEED", "OBSERVED_ORDER", "STEP_ERROR_SAFETY", "set_kernel_threads",
    "single_threaded",
]

#: minimum / maximum number of settling cycles chosen by :func:`auto_settle_cycles`
SETTLE_FLOOR_CYCLES = 30
SETTLE_CAP_CYCLES = 4000
#: window (cycles) of the stationarity test of :func:`steady_state`, its relative tolerance on
#: the drift still to come, and its cap (cycles)
WINDOW_CYCLES = 100
SETTLE_TOLERANCE = 1e-3
SETTLE_MAX_CYCLES = 40000
#: windows of a measurement for its window-to-window spread and standard error
MEASURE_BLOCKS = 10
#: time steps per contact period (:func:`impact_substeps`) inside impacts
IMPACT_STEPS_PER_CONTACT_PERIOD = 400
HOLD_CONTACT_PERIODS = 1.0
#: settling time in mover time constants (e^-6 = 0.25 % of the initial velocity error remains)
SETTLE_TIME_CONSTANTS = 6.0
#: default accuracy factor of the step bound ``step_factor / w_max`` (:func:`time_step_s`)
STEP_FACTOR = 0.3
#: default absolute floor of the error criterion of :func:`steady_state`, in units of the peak
#: tip speed ``w x_P`` (near-zero speeds are judged against it)
ERROR_FLOOR_TIP_SPEED = 1e-3
#: default number of step halvings :func:`steady_state` may add to meet ``error_tolerance``
MAX_REFINEMENTS = 2
#: number of times :func:`steady_state` may double the measurement to meet ``error_tolerance``
#: where the standard error fails it
MAX_MEASURE_EXTENSIONS = 2
#: observed order of the scheme in the mean velocity (docs/physics-numerics.md); Richardson's
#: error of the finer of two runs at ``h`` and ``2 h`` is ``|v(h) - v(2 h)| / (2^p - 1)``
OBSERVED_ORDER = 1.0
#: factor on Richardson's step error (the observed order scatters, 0.8-1.3, between points:
#: docs/physics-numerics.md)
STEP_ERROR_SAFETY = 1.5


# ----------------------------------------------------------------------------------------------
# plain data
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimState:
    """State of a batch of trajectories at time ``t_s`` (s); every array has shape (batch,).

    ``y1``, ``y2`` (m) and ``v1``, ``v2`` (m/s): foot and counterweight from the static equilibrium
    (positive compressing the contact); ``tangential_force_n`` (N) on the mover (+x drives it);
    ``mover_x_m`` (m), ``mover_v_m_s`` (m/s); ``impact_steps_left``: steps still sub-stepped
    after the last contact change (int, None = 0; kept so that segments resume exactly).
    """

    t_s: float
    y1: np.ndarray
    y2: np.ndarray
    v1: np.ndarray
    v2: np.ndarray
    tangential_force_n: np.ndarray
    mover_x_m: np.ndarray
    mover_v_m_s: np.ndarray
    impact_steps_left: np.ndarray | None = None

    @property
    def batch(self) -> int:
        """Number of trajectories."""
        return int(self.y1.shape[0])

    def arrays(self) -> list[np.ndarray]:
        """Float copies of the seven state arrays, kernel order."""
        return [np.array(a, dtype=float, copy=True) for a in
                (self.y1, self.y2, self.v1, self.v2, self.tangential_force_n, self.mover_x_m,
                 self.mover_v_m_s)]

    def timer(self) -> np.ndarray:
        """Int64 copy of ``impact_steps_left`` (zeros when None)."""
        if self.impact_steps_left is None:
            return np.zeros(self.batch, dtype=np.int64)
        return np.array(self.impact_steps_left, dtype=np.int64, copy=True)


@dataclass(frozen=True)
class Trace:
    """Samples every ``record_stride`` steps of :func:`advance`, after the step (the start point is
    not included, so consecutive segments concatenate). ``t_s`` has shape (n,), the rest
    (batch, n).

    ``tip_x_m``: prescribed lateral tip position (m); ``tip_y_m``: foot displacement ``y1`` (m,
    from the static equilibrium, + compressing the contact); ``foot_velocity_m_s``: the foot's
    longitudinal velocity ``y1'`` (what a vibrometer on the foot reads, m/s); ``normal_force_n``:
    contact force ``F_c`` (N); ``friction_force_n``: tangential force on the mover (N);
    ``mover_x_m`` (m), ``mover_v_m_s`` (m/s).
    """

    t_s: np.ndarray
    tip_x_m: np.ndarray
    tip_y_m: np.ndarray
    foot_velocity_m_s: np.ndarray
    normal_force_n: np.ndarray
    friction_force_n: np.ndarray
    mover_x_m: np.ndarray
    mover_v_m_s: np.ndarray

    @staticmethod
    def concatenate(traces: list[Trace]) -> Trace:
        """One trace from consecutive segments (same batch)."""
        if not traces:
            raise ValueError("Trace.concatenate needs at least one trace")
        return Trace(np.concatenate([t.t_s for t in traces]),
                     *(np.concatenate([getattr(t, name) for t in traces], axis=1)
                       for name in ("tip_x_m", "tip_y_m", "foot_velocity_m_s", "normal_force_n",
                                    "friction_force_n", "mover_x_m", "mover_v_m_s")))


@dataclass(frozen=True)
class SteadyState:
    """Steady-state result per trajectory (arrays of shape (batch,)).

    ``mean_velocity_m_s``: net mover displacement / time over the ``measure_cycles`` whole drive
    cycles after ``settle_cycles``; ``spread_m_s``: standard deviation of the per-cycle mean
    velocities (cycle-to-cycle spread: large when the contact separates erratically);
    ``mean_normal_force_n``: time-mean contact force (N); ``contact_fraction``: fraction of time
    time in contact. Inputs: ``preload_n``, ``load_n`` (N), cycles, steps per cycle, step (s),
    frequency (Hz); ``settle_cycles`` is the largest over the batch.

    Per trajectory: ``settled_cycles`` (cycles run before the measurement), ``settled`` (False
    where the stationarity test of :func:`steady_state` did not pass within its cap);
    ``window_spread_m_s``: standard deviation of the means of ``MEASURE_BLOCKS`` equal windows
    of the measurement (window-to-window spread); ``standard_error_m_s`` = that spread /
    sqrt(``MEASURE_BLOCKS``), the standard error of ``mean_velocity_m_s``.

    With ``steady_state(..., error_tolerance=...)`` only (else None), per trajectory, m/s:
    ``step_error_m_s`` (discretisation, Richardson over the last two steps),
    ``settle_error_m_s`` (drift still to come), ``error_m_s`` (their sum + 2 standard errors),
    ``error_allowed_m_s`` (the criterion), ``error_met`` (bool), ``extrapolated_velocity_m_s``
    (Richardson's extrapolation, no error bar of its own), ``steps_per_cycle_each`` (int; the
    scalar ``steps_per_cycle`` is then the largest, ``time_step_s`` the last run's),
    ``measure_cycles_each`` (int: a measurement doubled where the standard error failed).
    """

    preload_n: np.ndarray
    load_n: np.ndarray
    mean_velocity_m_s: np.ndarray
    spread_m_s: np.ndarray
    mean_normal_force_n: np.ndarray
    contact_fraction: np.ndarray
    settle_cycles: int
    measure_cycles: int
    steps_per_cycle: int
    time_step_s: float
    frequency_hz: float
    settled_cycles: np.ndarray | None = None
    settled: np.ndarray | None = None
    window_spread_m_s: np.ndarray | None = None
    standard_error_m_s: np.ndarray | None = None
    step_error_m_s: np.ndarray | None = None
    settle_error_m_s: np.ndarray | None = None
    error_m_s: np.ndarray | None = None
    error_allowed_m_s: np.ndarray | None = None
    error_met: np.ndarray | None = None
    extrapolated_velocity_m_s: np.ndarray | None = None
    steps_per_cycle_each: np.ndarray | None = None
    measure_cycles_each: np.ndarray | None = None


# ----------------------------------------------------------------------------------------------
# step size, parameters for the kernel
# ----------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=1024)
def _stability_step_s(p: MotorParams, step_factor: float = STEP_FACTOR) -> float:
    """Largest stable-and-accurate step (s): ``step_factor / w_max`` and ``step_factor m_i /
    c_ii``. Cached per (frozen, hashable) parameter set: the simulated world calls
    :func:`advance` thousands of times with the same motor, the fit's search many motors."""
    w_max = 2.0 * math.pi * float(np.max(longitudinal.modes(p)[0]))
    c = longitudinal.damping_matrix(p, include_contact=False)
    bounds = [step_factor / w_max]
    c11 = c[0, 0] + p.contact_damping_n_s_per_m
    if c11 > 0:
        bounds.append(step_factor * p.m1_kg / c11)
    if c[1, 1] > 0:
        bounds.append(step_factor * p.m2_kg / c[1, 1])
    return min(bounds)


def _check_step_factor(step_factor: float) -> float:
    sf = float(step_factor)
    if not (math.isfinite(sf) and 0.0 < sf < 2.0):
        raise ValueError(f"step_factor = {step_factor!r} is outside the allowed range (0, 2) "
                         "(velocity Verlet is stable below w dt = 2)")
    return sf


def _check_spc(steps_per_cycle: int) -> int:
    spc = int(steps_per_cycle)
    if spc < 1 or spc != steps_per_cycle:
        raise ValueError(f"steps_per_cycle = {steps_per_cycle!r} is outside the allowed range "
                         "[1, inf) (integer)")
    return spc


def time_step_s(params: MotorParams, drive: StackDrive, steps_per_cycle: int = 400, *,
                step_factor: float = STEP_FACTOR) -> float:
    """Largest step (s) :func:`advance` uses: ``min(1 / (steps_per_cycle f), step_factor /
    w_max, step_factor m_i / c_ii)``."""
    spc = _check_spc(steps_per_cycle)
    sf = _check_step_factor(step_factor)
    return min(1.0 / (spc * drive.frequency_hz), _stability_step_s(params, sf))


def steps_per_cycle_for(params: MotorParams, drive: StackDrive, steps_per_cycle: int = 400, *,
                        step_factor: float = STEP_FACTOR) -> int:
    """Whole number of steps per drive cycle: ``steps_per_cycle`` or more if stability needs it
    (the bound of :func:`time_step_s`)."""
    spc = _check_spc(steps_per_cycle)
    sf = _check_step_factor(step_factor)
    period = 1.0 / drive.frequency_hz
    return max(spc, int(math.ceil(period / _stability_step_s(params, sf) - 1e-9)))


@functools.lru_cache(maxsize=1024)
def _kernel_row(p: MotorParams, drive: StackDrive) -> np.ndarray:
    """The motor's row of the kernel's parameter table (``_kernel.P_*`` columns, read-only;
    cached like :func:`_stability_step_s`)."""
    if p.preload_dependent:
        raise ValueError("a motor with preload-dependent terms must be resolved at each "
                         "trajectory's preload first (MotorParams.at_preload)")
    tm = tip_motion(p, drive)
    c = longitudinal.damping_matrix(p, include_contact=False)
    kx = p.tangential_stiffness_n_per_m
    K = _kernel
    row = np.empty(K.N_PARAMS)
    row[K.P_X_AMP] = tm.lateral_amplitude_m
    row[K.P_PHI_X] = tm.lateral_phase_rad
    row[K.P_F_AMP] = tm.force_amplitude_n
    row[K.P_PHI_F] = tm.force_phase_rad
    row[K.P_M1] = p.m1_kg
    row[K.P_M2] = p.m2_kg
    row[K.P_K1] = p.k1_n_per_m
    row[K.P_K2] = p.k2_n_per_m
    row[K.P_K3] = p.k3_n_per_m
    row[K.P_C11], row[K.P_C12] = float(c[0, 0]), float(c[0, 1])
    row[K.P_C21], row[K.P_C22] = float(c[1, 0]), float(c[1, 1])
    row[K.P_C3] = p.contact_damping_n_s_per_m
    row[K.P_MU] = p.mu
    row[K.P_EPS] = p.viscous_n_s_per_m
    row[K.P_CX] = 0.0 if math.isinf(kx) else 1.0 / kx
    row[K.P_MOVER_MASS] = p.mover_mass_kg
    row[K.P_F_RAIL] = p.rail_friction_n
    row[K.P_S_TILT] = math.sin(p.tilt_rad)
    row.setflags(write=False)
    return row


@functools.lru_cache(maxsize=256)
def _contact_period_s(p: MotorParams) -> float:
    """Period (s) of the foot on the contact, ``2 pi / sqrt((k1 + k3) / m1)``: the impact time
    scale (an impact lasts about half of it)."""
    return 2.0 * math.pi * math.sqrt(p.m1_kg / (p.k1_n_per_m + p.k3_n_per_m))


def impact_substeps(params: MotorParams, dt_s: float,
                    steps_per_contact_period: int | None = None) -> tuple[int, int]:
    """``(n_sub, hold)`` for the kernel at step ``dt_s`` (s): a step with a contact change and
    the ``hold`` steps after it (one contact period, :func:`_contact_period_s`) are integrated
    as ``n_sub`` sub-steps, so an impact gets ``steps_per_contact_period`` (default
    ``IMPACT_STEPS_PER_CONTACT_PERIOD``) steps per contact period."""
    n = IMPACT_STEPS_PER_CONTACT_PERIOD if steps_per_contact_period is None \
        else int(steps_per_contact_period)
    if dt_s <= 0:
        return 1, 0
    tc = _contact_period_s(params)
    n_sub = max(1, int(math.ceil(dt_s * n / tc - 1e-9)))
    hold = int(math.ceil(HOLD_CONTACT_PERIODS * tc / dt_s)) + 1
    return n_sub, hold


def _impact_steps(step_factor: float) -> int | None:
    """Steps per contact period in impacts at accuracy factor ``step_factor``: the default
    (None) at ``STEP_FACTOR``, else ``IMPACT_STEPS_PER_CONTACT_PERIOD`` scaled by ``STEP_FACTOR
    / step_factor`` (a coarser step is coarser in impacts too), at least 20."""
    if step_factor == STEP_FACTOR:
        return None
    return max(20, int(round(IMPACT_STEPS_PER_CONTACT_PERIOD * STEP_FACTOR / step_factor)))


def _theta(drive: StackDrive, t_s: float) -> float:
    """Drive angle ``w t`` reduced to one period (rad), from the absolute time ``t_s``."""
    return drive.omega_rad_s * math.fmod(t_s, 1.0 / drive.frequency_hz)


def _batch_array(name: str, value, batch: int | None = None) -> np.ndarray:
    a = np.atleast_1d(np.asarray(value, dtype=float))
    if a.ndim != 1:
        raise ValueError(f"{name} must be a scalar or a 1-D array, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    if batch is not None:
        if a.shape[0] == 1:
            a = np.full(batch, a[0])
        elif a.shape[0] != batch:
            raise ValueError(f"{name} has {a.shape[0]} values, the batch has {batch}")
    return np.ascontiguousarray(a)


def _check_preload(preload: np.ndarray) -> None:
    if np.any(preload < 0):
        raise ValueError("preload_n must be in [0, inf) N")


@dataclass(frozen=True)
class _Steps:
    """Per-trajectory kernel inputs of one segment: step ``dt`` (s), ``n_steps``, impact
    ``n_sub`` / ``hold`` and the parameter table (batch, ``_kernel.N_PARAMS``)."""

    dt: np.ndarray
    n_steps: np.ndarray
    n_sub: np.ndarray
    hold: np.ndarray
    table: np.ndarray


def _steps_of(motors: list[MotorParams], index: np.ndarray, drive: StackDrive,
              per_motor, impact_steps: int | None = None) -> _Steps:
    """:class:`_Steps` of a batch whose trajectory ``b`` runs ``motors[index[b]]``;
    ``per_motor(p)`` gives a motor's ``(n_steps, dt)``; ``impact_steps``: steps per contact
    period in impacts (:func:`impact_substeps`; None: its default)."""
    m = len(motors)
    if m == 1:  # broadcast (the common single-motor call, kept cheap)
        batch = index.shape[0]
        n_1, dt_1 = per_motor(motors[0])
        sub_1, hold_1 = impact_substeps(motors[0], float(dt_1), impact_steps)
        return _Steps(np.full(batch, float(dt_1)), np.full(batch, n_1, dtype=np.int64),
                      np.full(batch, sub_1, dtype=np.int64),
                      np.full(batch, hold_1, dtype=np.int64),
                      np.tile(_kernel_row(motors[0], drive), (batch, 1)))
    dt, n = np.empty(m), np.empty(m, dtype=np.int64)
    n_sub, hold = np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64)
    rows = np.empty((m, _kernel.N_PARAMS))
    for j, p in enumerate(motors):
        n[j], dt[j] = per_motor(p)
        n_sub[j], hold[j] = impact_substeps(p, float(dt[j]), impact_steps)
        rows[j] = _kernel_row(p, drive)
    return _Steps(dt[index], n[index], n_sub[index], hold[index], rows[index])


def _run_steps(drive: StackDrive, arrays: list[np.ndarray], t0: float, steps: _Steps,
               preload: np.ndarray, load: np.ndarray, stride: int):
    """Call the kernel on ``arrays`` (the seven state arrays and the int64 impact timer, in
    place); returns (records or None, sum of F_c, contact steps)."""
    batch = preload.shape[0]
    n_rec = int(steps.n_steps[0]) // stride if stride > 0 and batch else 0
    recs = _kernel.empty_records(batch, n_rec)
    acc_fc = np.zeros(batch)
    acc_n = np.zeros(batch)
    args: list[Any] = [_theta(drive, t0), drive.omega_rad_s, steps.dt, steps.n_steps,
                       steps.n_sub, steps.hold, steps.table, preload, load, *arrays, int(stride),
                       *recs, acc_fc, acc_n]
    _kernel.integrate(*args)
    return (recs if stride > 0 else None), acc_fc, acc_n


def _run(params: MotorParams, drive: StackDrive, arrays: list[np.ndarray], t0: float,
         n_steps: int, dt: float, preload: np.ndarray, load: np.ndarray, stride: int,
         impact_steps: int | None = None):
    """:func:`_run_steps` with one motor, ``n_steps`` steps of ``dt`` seconds for the batch
    (``impact_steps``: steps per contact period in impacts, None: the default)."""
    steps = _steps_of([params], np.zeros(preload.shape[0], dtype=np.int64), drive,
                      lambda p: (int(n_steps), float(dt)), impact_steps)
    return _run_steps(drive, arrays, t0, steps, preload, load, stride)


# ----------------------------------------------------------------------------------------------
# closed-form helpers (notes section 4)
# ----------------------------------------------------------------------------------------------
def _thrust_curve(params: MotorParams, drive: StackDrive, preload: float):
    """``F_e(v)`` (N) of the corrected Eq. 16 (:func:`thrust.operating_point`, signed contact-force
    amplitude, so a reversed drive reverses the thrust) and ``w x_P`` (m/s)."""
    op = thrust.operating_point(params, drive, preload)

    def fe(v):
        return np.asarray(op.thrust_n(np.asarray(v, dtype=float)), dtype=float)
    return fe, op.tip_speed_m_s


def _closed_form_one(params: MotorParams, drive: StackDrive, preload: float, load: float) -> float:
    params = params.at_preload(preload)
    fe, vmax = _thrust_curve(params, drive, preload)
    if vmax == 0.0 or preload == 0.0:
        return 0.0
    rail = params.rail_friction_n
    f0 = float(fe(0.0))
    if abs(f0 - load) <= rail:
        return 0.0
    direction = 1.0 if f0 - load > rail else -1.0
    # residual on the side of the motion; the decreasing branch nearest to 0 is the stable root
    v = direction * np.linspace(0.0, vmax, 401)
    r = direction * (fe(v) - load - direction * rail)
    idx = np.flatnonzero((r[:-1] > 0) & (r[1:] <= 0))
    if idx.size == 0:
        return float(v[-1])
    i = int(idx[0])
    a, b, ra, rb = v[i], v[i + 1], r[i], r[i + 1]
    for _ in range(60):  # bisection (monotone bracket)
        m = 0.5 * (a + b)
        rm = direction * (float(fe(m)) - load - direction * rail)
        if rm > 0:
            a, ra = m, rm
        else:
            b, rb = m, rm
    return float(0.5 * (a + b))


def closed_form_velocity_m_s(params: MotorParams, drive: StackDrive, preload_n, load_n=0.0
                             ) -> np.ndarray:
    """Steady mover velocity (m/s) of the cycle-averaged model (corrected Eq. 16, notes section
    4): the stable root of ``F_e(v) = F_L + F_rail sgn(v)`` nearest to 0, within ``|v| <= w x_P``;
    0 when the drive cannot overcome load and rail friction. Arrays broadcast to a batch."""
    pre = _batch_array("preload_n", preload_n)
    lo = _batch_array("load_n", load_n)
    n = max(pre.shape[0], lo.shape[0])
    pre, lo = _batch_array("preload_n", pre, n), _batch_array("load_n", lo, n)
    return np.array([_closed_form_one(params, drive, float(a), float(b)) for a, b in zip(pre, lo)])


def auto_settle_cycles(params: MotorParams, drive: StackDrive, preload_n, load_n=0.0) -> int:
    """Settling cycles for :func:`steady_state`: ``6 M / |dF_e/dv|`` (six mover time constants,
    the slope of the closed-form thrust curve at its steady velocity) times ``f``, the largest
    over the batch, clipped to [30, 4000] cycles. Starting from the closed-form velocity, six
    time constants leave 0.25 % of the initial velocity error."""
    pre = _batch_array("preload_n", preload_n)
    lo = _batch_array("load_n", load_n)
    n = max(pre.shape[0], lo.shape[0])
    pre, lo = _batch_array("preload_n", pre, n), _batch_array("load_n", lo, n)
    worst = 0.0
    for f0, fl in zip(pre, lo):
        fe, vmax = _thrust_curve(params.at_preload(float(f0)), drive, float(f0))
        if vmax == 0.0:
            continue
        v = _closed_form_one(params, drive, float(f0), float(fl))
        h = 1e-3 * vmax
        v = float(np.clip(v, -vmax + h, vmax - h))
        slope = abs(float(fe(v + h) - fe(v - h)) / (2 * h))
        tau = params.mover_mass_kg / slope if slope > 0 else math.inf
        worst = max(worst, SETTLE_TIME_CONSTANTS * tau * drive.frequency_hz)
    if not math.isfinite(worst):
        return SETTLE_CAP_CYCLES
    return int(np.clip(math.ceil(worst), SETTLE_FLOOR_CYCLES, SETTLE_CAP_CYCLES))


# ----------------------------------------------------------------------------------------------
# public simulation API
# ----------------------------------------------------------------------------------------------
def initial_state(params: MotorParams, drive: StackDrive, preload_n, load_n=0.0,
                  mover_velocity_m_s=None, *, t_s: float = 0.0) -> SimState:
    """Start state of a batch at time ``t_s`` (s). ``preload_n``, ``load_n`` (N) and
    ``mover_velocity_m_s`` broadcast to one batch.

    Foot and counterweight start on the linear steady state (``frequency_response`` at ``t_s``),
    so full-contact runs start settled. The mover starts at rest at x = 0 with
    ``mover_velocity_m_s``, or when None at the closed-form steady velocity
    (:func:`closed_form_velocity_m_s`, within ``[-w x_P, w x_P]``; 0 with the drive off). The
    tangential force starts at the load plus rail friction, within ``+-mu F_c``. A motor with
    preload-dependent terms is resolved at each trajectory's preload
    (:meth:`MotorParams.at_preload`).
    """
    parts = [_batch_array("preload_n", preload_n), _batch_array("load_n", load_n)]
    if params.preload_dependent:
        n = max(a.shape[0] for a in parts + ([] if mover_velocity_m_s is None else
                                            [_batch_array("mover_velocity_m_s",
                                                          mover_velocity_m_s)]))
        return initial_state_many([params] * n, drive, preload_n, load_n, mover_velocity_m_s,
                                  t_s=t_s)
    if mover_velocity_m_s is not None:
        parts.append(_batch_array("mover_velocity_m_s", mover_velocity_m_s))
    batch = max(a.shape[0] for a in parts)
    pre = _batch_array("preload_n", parts[0], batch)
    lo = _batch_array("load_n", parts[1], batch)
    _check_preload(pre)
    if not math.isfinite(t_s):
        raise ValueError("t_s must be finite")
    tm = tip_motion(params, drive)
    y = (longitudinal.frequency_response(params, drive.frequency_hz, tm.force_amplitude_n)
         * np.exp(1j * tm.force_phase_rad))
    dy, pen = longitudinal.tilt_response(params, drive)
    if params.tilt_rad:
        y = y + dy
    e = np.exp(1j * _theta(drive, t_s))
    w = drive.omega_rad_s
    y1, y2 = float(np.imag(y[0] * e)), float(np.imag(y[1] * e))
    v1, v2 = float(np.imag(1j * w * y[0] * e)), float(np.imag(1j * w * y[1] * e))
    # normal penetration and its rate (the tilt's share added, longitudinal.tilt_response)
    yn = y1 + float(np.imag(pen * e)) if params.tilt_rad else y1
    vn = v1 + float(np.imag(1j * w * pen * e)) if params.tilt_rad else v1
    if mover_velocity_m_s is None:
        vmax = w * tm.lateral_amplitude_m
        vm = np.clip(closed_form_velocity_m_s(params, drive, pre, lo), -vmax, vmax)
    else:
        vm = _batch_array("mover_velocity_m_s", parts[2], batch)
    fc0 = np.maximum(0.0, pre + params.k3_n_per_m * yn + params.contact_damping_n_s_per_m * vn)
    fc0 = np.where(pre + params.k3_n_per_m * yn > 0, fc0, 0.0)
    lim = params.mu * fc0
    ft = np.clip(lo + params.rail_friction_n * np.sign(vm), -lim, lim)
    full = np.full(batch, 1.0)
    return SimState(float(t_s), y1 * full, y2 * full, v1 * full, v2 * full, ft,
                    np.zeros(batch), np.asarray(vm, dtype=float) * full)


def initial_state_many(params_list: Sequence[MotorParams], drive: StackDrive, preload_n,
                       load_n=0.0, mover_velocity_m_s=None, *, t_s: float = 0.0) -> SimState:
    """Start state of a batch in which trajectory ``i`` runs the motor ``params_list[i]``
    (the batch is ``len(params_list)``; ``preload_n``, ``load_n`` (N) and
    ``mover_velocity_m_s`` (m/s) broadcast to it). Row ``i`` equals row 0 of
    ``initial_state(params_list[i], drive, preload_n[i], load_n[i], ...)`` exactly."""
    motors, index = _motor_index(params_list)
    batch = index.shape[0]
    pre = _batch_array("preload_n", preload_n, batch)
    if any(p.preload_dependent for p in motors):
        motors, index = _motor_index(_at_preloads([motors[j] for j in index], pre))
    lo = _batch_array("load_n", load_n, batch)
    vm = (None if mover_velocity_m_s is None
          else _batch_array("mover_velocity_m_s", mover_velocity_m_s, batch))
    _check_preload(pre)
    out = [np.empty(batch) for _ in range(7)]
    for j, p in enumerate(motors):
        rows = np.flatnonzero(index == j)
        st = initial_state(p, drive, pre[rows], lo[rows], None if vm is None else vm[rows],
                           t_s=t_s)
        for o, a in zip(out, st.arrays()):
            o[rows] = a
    return SimState(float(t_s), *out)


def advance(params: MotorParams, drive: StackDrive, state: SimState, duration_s: float, *,
            preload_n, load_n=0.0, record_stride: int = 0, steps_per_cycle: int = 400,
            step_factor: float = STEP_FACTOR) -> tuple[SimState, Trace | None]:
    """Integrate ``duration_s`` seconds with a constant drive (amplitudes 0 = drive off) from
    ``state``; returns the new state (``state`` is not changed) and, if ``record_stride > 0``,
    a :class:`Trace` sampled every ``record_stride`` steps. Resumable segment by segment: the
    drive phase refers to the absolute time ``state.t_s``. The step is
    ``duration_s / ceil(duration_s / time_step_s(params, drive, steps_per_cycle,
    step_factor=step_factor))``.
    """
    if params.preload_dependent:
        return advance_many([params] * state.batch, drive, state, duration_s,
                            preload_n=preload_n, load_n=load_n, record_stride=record_stride,
                            steps_per_cycle=steps_per_cycle, step_factor=step_factor)
    return _advance([params], np.zeros(state.batch, dtype=np.int64), drive, state, duration_s,
                    preload_n, load_n, record_stride, steps_per_cycle, step_factor)


def advance_many(params_list: Sequence[MotorParams], drive: StackDrive, state: SimState,
                 duration_s: float, *, preload_n, load_n=0.0, record_stride: int = 0,
                 steps_per_cycle: int = 400, step_factor: float = STEP_FACTOR
                 ) -> tuple[SimState, Trace | None]:
    """:func:`advance` for a batch in which trajectory ``i`` runs the motor ``params_list[i]``
    (``len(params_list) == state.batch``), all under one drive, in one kernel call. Each motor
    gets its own step, ``duration_s / ceil(duration_s / time_step_s(params_list[i], ...))``,
    and impact sub-steps, so trajectory ``i`` equals trajectory 0 of ``advance(params_list[i],
    ...)`` on its own inputs bit for bit, whatever the rest of the batch and its order. With
    ``record_stride > 0`` every motor must have the same step count (same step; else
    ``ValueError``): the trace has one time axis."""
    motors, index = _motor_index(params_list, state.batch)
    if any(p.preload_dependent for p in motors):
        pre = _batch_array("preload_n", preload_n, state.batch)
        motors, index = _motor_index(_at_preloads([motors[j] for j in index], pre))
    return _advance(motors, index, drive, state, duration_s, preload_n, load_n, record_stride,
                    steps_per_cycle, step_factor)


def _motor_index(params_list: Sequence[MotorParams], batch: int | None = None
                 ) -> tuple[list[MotorParams], np.ndarray]:
    """Distinct motors of ``params_list`` (by identity) and each trajectory's index into them."""
    if isinstance(params_list, MotorParams):
        raise ValueError("params_list must be a sequence of MotorParams (one per trajectory), "
                         "got a single MotorParams")
    seq = list(params_list)
    if batch is not None and len(seq) != batch:
        raise ValueError(f"params_list has {len(seq)} motors, the batch has {batch}")
    seen: dict[int, int] = {}
    motors: list[MotorParams] = []
    index = np.empty(len(seq), dtype=np.int64)
    for i, p in enumerate(seq):
        if not isinstance(p, MotorParams):
            raise ValueError(f"params_list[{i}] must be a MotorParams, got {type(p).__name__}")
        j = seen.get(id(p))
        if j is None:
            j = seen[id(p)] = len(motors)
            motors.append(p)
        index[i] = j
    return motors, index


def _at_preloads(params_list: Sequence[MotorParams], preload: np.ndarray) -> list[MotorParams]:
    """``params_list`` with each preload-dependent motor resolved at its trajectory's preload
    (:meth:`MotorParams.at_preload`; one object per distinct motor and preload), the others
    unchanged (same objects)."""
    seq = list(params_list)
    if not any(isinstance(p, MotorParams) and p.preload_dependent for p in seq):
        return seq
    cache: dict[tuple[int, float], MotorParams] = {}
    out = []
    for p, f in zip(seq, np.broadcast_to(preload, (len(seq),))):
        if isinstance(p, MotorParams) and p.preload_dependent:
            key = (id(p), float(f))
            if key not in cache:
                cache[key] = p.at_preload(float(f))
            p = cache[key]
        out.append(p)
    return out


def _advance(motors: list[MotorParams], index: np.ndarray, drive: StackDrive, state: SimState,
             duration_s: float, preload_n, load_n, record_stride: int, steps_per_cycle: int,
             step_factor: float) -> tuple[SimState, Trace | None]:
    """:func:`advance_many` on distinct ``motors``, trajectory ``b`` running
    ``motors[index[b]]``."""
    if not (math.isfinite(duration_s) and duration_s >= 0):
        raise ValueError(f"duration_s = {duration_s!r} is outside the allowed range [0, inf) s")
    stride = int(record_stride)
    if stride < 0 or stride != record_stride:
        raise ValueError(f"record_stride = {record_stride!r} is outside the allowed range "
                         "[0, inf) (integer steps)")
    batch = state.batch
    pre = _batch_array("preload_n", preload_n, batch)
    lo = _batch_array("load_n", load_n, batch)
    _check_preload(pre)
    spc = _check_spc(steps_per_cycle)
    sf = _check_step_factor(step_factor)

    def per_motor(p: MotorParams) -> tuple[int, float]:
        dt_max = time_step_s(p, drive, spc, step_factor=sf)
        n = int(math.ceil(duration_s / dt_max - 1e-9)) if duration_s > 0 else 0
        return n, (duration_s / n if n else 0.0)

    steps = _steps_of(motors, index, drive, per_motor, _impact_steps(sf))
    if stride and batch and np.any(steps.n_steps != steps.n_steps[0]):
        raise ValueError(f"record_stride = {record_stride!r} needs the same step for every "
                         f"trajectory; the motors need {sorted(set(steps.n_steps.tolist()))} "
                         "steps")
    arrays = state.arrays() + [state.timer()]
    recs = None
    if batch and steps.n_steps.any():
        recs, _, _ = _run_steps(drive, arrays, state.t_s, steps, pre, lo, stride)
    new = SimState(state.t_s + duration_s, *arrays)
    if stride == 0:
        return new, None
    n_steps = int(steps.n_steps[0]) if batch else 0
    dt = float(steps.dt[0]) if batch else 0.0
    n_rec = n_steps // stride
    t = state.t_s + dt * stride * np.arange(1, n_rec + 1)
    tip_x = np.empty((batch, n_rec))
    for j, p in enumerate(motors):
        tip_x[index == j] = tip_motion(p, drive).lateral_position_m(t)
    if recs is None:
        recs = _kernel.empty_records(batch, 0)
    rec_y1, rec_v1, rec_fc, rec_ft, rec_xm, rec_vm = recs
    return new, Trace(t, tip_x, rec_y1, rec_v1, rec_fc, rec_ft, rec_xm, rec_vm)


def _measure_stats(x_cycles: np.ndarray, period: float
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean velocity, per-cycle spread, window spread and standard error (m/s) from the mover
    position at ``n + 1`` cycle ends (batch, n + 1)."""
    n = x_cycles.shape[1] - 1
    per_cycle = np.diff(x_cycles, axis=1) / period
    mean = (x_cycles[:, -1] - x_cycles[:, 0]) / (n * period)
    blocks = min(MEASURE_BLOCKS, n)
    edges = np.linspace(0, n, blocks + 1).astype(int)
    block_means = np.stack([(x_cycles[:, b] - x_cycles[:, a]) / ((b - a) * period)
                            for a, b in zip(edges[:-1], edges[1:])], axis=1)
    win = block_means.std(axis=1, ddof=1) if blocks > 1 else np.zeros(mean.shape)
    return mean, per_cycle.std(axis=1), win, win / math.sqrt(blocks)


def is_stationary(means_m_s: np.ndarray, errors_m_s: np.ndarray, tolerance_m_s: float) -> bool:
    """Stationarity test on the last three window means (m/s) of one trajectory and their
    standard errors: stationary when both successive differences are within twice their
    combined standard error (noise-dominated), or when they shrink geometrically (same sign,
    ratio r < 1) and the drift still to come, ``|d2| r / (1 - r)`` (Aitken), is at most
    ``tolerance_m_s``; also when both differences are below ``tolerance_m_s / 10``."""
    m1, m2, m3 = (float(v) for v in means_m_s[-3:])
    e1, e2, e3 = (float(v) for v in errors_m_s[-3:])
    d1, d2 = m2 - m1, m3 - m2
    if max(abs(d1), abs(d2)) <= 0.1 * tolerance_m_s:
        return True
    if abs(d1) <= 2 * math.hypot(e1, e2) and abs(d2) <= 2 * math.hypot(e2, e3):
        return True
    if d1 * d2 > 0 and abs(d2) < abs(d1):
        r = d2 / d1
        return abs(d2) * r / (1 - r) <= tolerance_m_s
    return False


def steady_state(params: MotorParams, drive: StackDrive, preload_n, load_n=0.0, *,
                 settle_cycles: int | None = None, measure_cycles: int = 200,
                 steps_per_cycle: int = 400, window_cycles: int = WINDOW_CYCLES,
                 tolerance: float = SETTLE_TOLERANCE, max_settle_cycles: int = SETTLE_MAX_CYCLES,
                 step_factor: float = STEP_FACTOR, error_tolerance: float | None = None,
                 error_floor: float = ERROR_FLOOR_TIP_SPEED,
                 max_refinements: int = MAX_REFINEMENTS) -> SteadyState:
    """Steady state of a batch (preloads and loads broadcast): start at :func:`initial_state`,
    settle, then measure over ``measure_cycles`` whole cycles with a whole number of steps per
    cycle (:func:`steps_per_cycle_for`).

    Settling: ``settle_cycles`` cycles for every trajectory when given; when None, each
    trajectory is settled on its own by a stationarity test (:func:`is_stationary`) on its
    own ``window_cycles``-cycle window means, with the tolerance ``tolerance * max(|v|,
    w x_P / 100)`` on the drift still to come, up to ``max_settle_cycles``. Each trajectory's
    result depends on its own inputs only, never on the rest of the batch. ``step_factor``: the
    accuracy factor of the step bound (:func:`time_step_s`).

    ``error_tolerance`` (relative, e.g. 0.01; None = one run at the default step, today's cost):
    each trajectory also runs at twice the step, and its discretisation error is estimated by
    Richardson extrapolation at the scheme's observed order 1 (``step_error_m_s`` = |v(h) -
    v(2h)| times ``STEP_ERROR_SAFETY``, docs/physics-numerics.md); the step is halved (up to ``max_refinements`` times, per
    trajectory) until ``error_m_s <= max(error_tolerance |v|, error_floor w x_P)``
    (``error_floor`` in units of the peak tip speed ``w x_P``); where twice the standard error
    fails it instead, the measurement is doubled (up to ``MAX_MEASURE_EXTENSIONS`` times).
    ``error_m_s`` = step error +
    settling error (the drift still to come, from the stationarity test) + twice the standard
    error; ``error_met`` says where the criterion holds."""
    measure = int(measure_cycles)
    if measure < 1 or measure != measure_cycles:
        raise ValueError(f"measure_cycles = {measure_cycles!r} is outside the allowed range "
                         "[1, inf) (integer)")
    window = int(window_cycles)
    if window < 2 or window != window_cycles:
        raise ValueError(f"window_cycles = {window_cycles!r} is outside the allowed range "
                         "[2, inf) (integer)")
    if not (math.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"tolerance = {tolerance!r} is outside the allowed range (0, inf)")
    if params.preload_dependent:
        return _steady_state_by_preload(
            params, drive, preload_n, load_n, settle_cycles=settle_cycles,
            measure_cycles=measure, steps_per_cycle=steps_per_cycle, window_cycles=window,
            tolerance=tolerance, max_settle_cycles=max_settle_cycles, step_factor=step_factor,
            error_tolerance=error_tolerance, error_floor=error_floor,
            max_refinements=max_refinements)
    settle: int | None = None
    if settle_cycles is not None:
        settle = int(settle_cycles)
        if settle < 0 or settle != settle_cycles:
            raise ValueError(f"settle_cycles = {settle_cycles!r} is outside the allowed range "
                             "[0, inf) (integer)")
    pre0 = _batch_array("preload_n", preload_n)
    lo0 = _batch_array("load_n", load_n)
    batch = max(pre0.shape[0], lo0.shape[0])
    pre = _batch_array("preload_n", pre0, batch)
    lo = _batch_array("load_n", lo0, batch)
    _check_preload(pre)
    sf = _check_step_factor(step_factor)
    run = functools.partial(_steady_run, params, drive, settle=settle, measure=measure,
                            window=window, tolerance=float(tolerance),
                            cap=int(max_settle_cycles))
    if error_tolerance is None:
        spc = steps_per_cycle_for(params, drive, steps_per_cycle, step_factor=sf)
        return _result(run(pre, lo, spc, None), pre, lo, measure, spc, drive)
    if not (math.isfinite(error_tolerance) and error_tolerance > 0):
        raise ValueError(f"error_tolerance = {error_tolerance!r} is outside the allowed range "
                         "(0, inf) (relative)")
    if not (math.isfinite(error_floor) and error_floor >= 0):
        raise ValueError(f"error_floor = {error_floor!r} is outside the allowed range [0, inf) "
                         "(fraction of the peak tip speed)")
    refinements = int(max_refinements)
    if refinements < 0 or refinements != max_refinements:
        raise ValueError(f"max_refinements = {max_refinements!r} is outside the allowed range "
                         "[0, inf) (integer)")
    return _steady_with_error(params, drive, pre, lo, run, measure, steps_per_cycle, sf,
                              float(error_tolerance), float(error_floor), refinements)


@dataclass
class _Run:
    """Raw per-trajectory result of :func:`_steady_run` (arrays of the sub-batch)."""

    mean: np.ndarray
    spread: np.ndarray
    fc: np.ndarray
    contact: np.ndarray
    settled_cycles: np.ndarray
    settled: np.ndarray
    window: np.ndarray
    se: np.ndarray
    drift: np.ndarray
    dt: float
    final: list[np.ndarray]


def _steady_run(params: MotorParams, drive: StackDrive, pre: np.ndarray, lo: np.ndarray,
                spc: int, impact_steps: int | None, *, settle: int | None, measure: int,
                window: int, tolerance: float, cap: int,
                start: list[np.ndarray] | None = None) -> _Run:
    """Settle and measure ``pre``/``lo`` at exactly ``spc`` steps per cycle, from
    :func:`initial_state` or from ``start`` (the kernel's arrays at a whole cycle, copied)."""
    if start is None:
        state = initial_state(params, drive, pre, lo)
        arrays = state.arrays() + [state.timer()]
    else:
        arrays = [np.array(a, copy=True) for a in start]
    batch = pre.shape[0]
    period = 1.0 / drive.frequency_hz
    dt = period / spc
    settled = np.ones(batch, dtype=bool)
    drift = np.zeros(batch)
    if settle is not None:
        if settle:
            _run(params, drive, arrays, 0.0, settle * spc, dt, pre, lo, 0, impact_steps)
        settled_cycles = np.full(batch, settle, dtype=np.int64)
    else:
        settled_cycles, settled, drift = _settle_each(params, drive, arrays, pre, lo, spc, dt,
                                                      window, tolerance, cap, impact_steps)
    x_start = arrays[5].copy()
    # every trajectory starts its measurement at a whole number of cycles: drive angle 0
    recs, acc_fc, acc_n = _run(params, drive, arrays, 0.0, measure * spc, dt, pre, lo, spc,
                               impact_steps)
    x_cycles = np.concatenate([x_start[:, None], recs[4]], axis=1)
    mean, spread, win, se = _measure_stats(x_cycles, period)
    n_steps = measure * spc
    return _Run(mean, spread, acc_fc / n_steps, acc_n / n_steps, settled_cycles, settled, win,
                se, drift, dt, arrays)


def _result(r: _Run, pre: np.ndarray, lo: np.ndarray, measure: int, spc: int,
            drive: StackDrive, **extra) -> SteadyState:
    batch = pre.shape[0]
    return SteadyState(
        preload_n=pre, load_n=lo, mean_velocity_m_s=r.mean, spread_m_s=r.spread,
        mean_normal_force_n=r.fc, contact_fraction=r.contact,
        settle_cycles=int(r.settled_cycles.max()) if batch else 0, measure_cycles=measure,
        steps_per_cycle=spc, time_step_s=r.dt, frequency_hz=drive.frequency_hz,
        settled_cycles=r.settled_cycles, settled=r.settled, window_spread_m_s=r.window,
        standard_error_m_s=r.se, **extra)


def _steady_with_error(params: MotorParams, drive: StackDrive, pre: np.ndarray, lo: np.ndarray,
                       run, measure: int, steps_per_cycle: int, sf: float, rel: float,
                       floor: float, refinements: int) -> SteadyState:
    """:func:`steady_state` with ``error_tolerance``: a run at ``h`` (at most the default step,
    an even number of steps per cycle) settled from :func:`initial_state`, one at ``2 h``
    settled again from its final state (settling once is what costs: the attractors differ by
    the step error only), then per trajectory, once where the contact switches and while the
    criterion fails and the step error dominates it, ``h / 2`` from the last final state, at
    most ``refinements`` times."""
    batch = pre.shape[0]
    tip_speed = drive.omega_rad_s * tip_motion(params, drive).lateral_amplitude_m
    spc_f = steps_per_cycle_for(params, drive, steps_per_cycle, step_factor=sf)
    spc_f += spc_f % 2
    base_impact = IMPACT_STEPS_PER_CONTACT_PERIOD if sf == STEP_FACTOR else _impact_steps(sf)
    assert base_impact is not None

    def impact(level: int) -> int:
        # steps per contact period in impacts at level (0: the run at 2 h, 1: at h)
        return max(10, int(round(base_impact * 2.0 ** (level - 1))))

    def rescaled(arrays: list[np.ndarray], factor: float) -> list[np.ndarray]:
        # the impact timer counts steps: scale it to the new step
        out = [np.array(a, copy=True) for a in arrays]
        out[-1] = np.ceil(out[-1] * factor).astype(np.int64)
        return out

    res = run(pre, lo, spc_f, impact(1))
    coarse = run(pre, lo, spc_f // 2, impact(0), start=rescaled(res.final, 0.5))
    v_coarse = coarse.mean.copy()
    settled_cycles = res.settled_cycles + coarse.settled_cycles
    spc_each = np.full(batch, spc_f, dtype=np.int64)
    factor = 1.0 / (2.0 ** OBSERVED_ORDER - 1.0)
    # contact switching (0 < contact fraction < 1): the first pair can be pre-asymptotic (its
    # difference small by chance, e.g. bench at 2.5 N), so those get a third step, and the
    # estimate is the larger of the last pair's difference and the previous one's / 2^p
    prev_diff = np.zeros(batch)
    forced = (res.contact > 0.0) & (res.contact < 1.0) if refinements > 0 else \
        np.zeros(batch, dtype=bool)
    passes = 0
    while True:
        diff = np.maximum(np.abs(res.mean - v_coarse), prev_diff / 2.0 ** OBSERVED_ORDER)
        step_err = STEP_ERROR_SAFETY * factor * diff
        settle_err = res.drift
        err = step_err + settle_err + 2.0 * res.se
        allowed = np.maximum(rel * np.abs(res.mean), floor * tip_speed)
        met = err <= allowed
        levels = np.round(np.log2(spc_each / spc_f)).astype(np.int64)
        todo = np.flatnonzero(((~met & (step_err > 0.5 * allowed)) | forced)
                              & (levels < refinements))
        forced[:] = False
        passes += 1
        if todo.size == 0 or passes > refinements:
            break
        for spc in np.unique(spc_each[todo]):
            g = todo[spc_each[todo] == spc]
            spc_next = int(spc) * 2
            nxt = run(pre[g], lo[g], spc_next, impact(2 + int(round(math.log2(spc / spc_f)))),
                      start=rescaled([a[g] for a in res.final], 2.0))
            prev_diff[g] = np.abs(res.mean[g] - v_coarse[g])
            v_coarse[g] = res.mean[g]
            settled_cycles[g] += nxt.settled_cycles
            for f in dataclasses.fields(_Run):
                if f.name == "final":
                    for a, b in zip(res.final, nxt.final):
                        a[g] = b
                elif f.name != "dt":
                    getattr(res, f.name)[g] = getattr(nxt, f.name)
            spc_each[g] = spc_next
    # where the standard error is what fails (a mover rocking near zero speed), measure longer
    # from the final state at the same step: twice, then four times the cycles
    measure_each = np.full(batch, measure, dtype=np.int64)
    for ext in range(1, MAX_MEASURE_EXTENSIONS + 1):
        noisy = np.flatnonzero(~met & (2.0 * res.se > 0.5 * allowed))
        if noisy.size == 0:
            break
        for spc in np.unique(spc_each[noisy]):
            g = noisy[spc_each[noisy] == spc]
            lev = 1 + int(round(math.log2(int(spc) / spc_f)))
            nxt = run(pre[g], lo[g], int(spc), impact(lev), start=[a[g] for a in res.final],
                      settle=0, measure=measure * 2 ** ext)
            for name in ("mean", "spread", "fc", "contact", "window", "se"):
                getattr(res, name)[g] = getattr(nxt, name)
            for a, b in zip(res.final, nxt.final):
                a[g] = b
            measure_each[g] = measure * 2 ** ext
        diff = np.maximum(np.abs(res.mean - v_coarse), prev_diff / 2.0 ** OBSERVED_ORDER)
        step_err = STEP_ERROR_SAFETY * factor * diff
        err = step_err + settle_err + 2.0 * res.se
        allowed = np.maximum(rel * np.abs(res.mean), floor * tip_speed)
        met = err <= allowed
    res.settled_cycles = settled_cycles
    extrapolated = res.mean + factor * (res.mean - v_coarse)
    return _result(res, pre, lo, measure, int(spc_each.max()) if batch else spc_f, drive,
                   step_error_m_s=step_err, settle_error_m_s=settle_err, error_m_s=err,
                   error_met=met, extrapolated_velocity_m_s=extrapolated,
                   steps_per_cycle_each=spc_each, error_allowed_m_s=allowed,
                   measure_cycles_each=measure_each)


def _steady_state_by_preload(params: MotorParams, drive: StackDrive, preload_n, load_n,
                             **kwargs: Any) -> SteadyState:
    """:func:`steady_state` of a motor with preload-dependent terms: each distinct preload
    runs its resolved motor (:meth:`MotorParams.at_preload`; every trajectory's result depends
    on its own inputs only, so the split changes nothing else). The scalar fields are the
    finest step's and the longest settling's."""
    pre0 = _batch_array("preload_n", preload_n)
    lo0 = _batch_array("load_n", load_n)
    n = max(pre0.shape[0], lo0.shape[0])
    pre, lo = _batch_array("preload_n", pre0, n), _batch_array("load_n", lo0, n)
    parts = []
    for f in np.unique(pre):
        rows = np.flatnonzero(pre == f)
        parts.append((rows, steady_state(params.at_preload(float(f)), drive, pre[rows], lo[rows],
                                         **kwargs)))
    if not parts:
        return steady_state(params.at_preload(1.0), drive, pre, lo, **kwargs)
    finest = max((ss for _, ss in parts), key=lambda ss: ss.steps_per_cycle)
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(SteadyState):
        first = getattr(parts[0][1], f.name)
        if isinstance(first, np.ndarray) and first.shape == (parts[0][0].size,):
            arr = np.empty(n, dtype=first.dtype)
            for rows, ss in parts:
                arr[rows] = getattr(ss, f.name)
            fields[f.name] = arr
        else:
            fields[f.name] = getattr(finest, f.name)
    fields["settle_cycles"] = max(ss.settle_cycles for _, ss in parts)
    return SteadyState(**fields)


def _settle_each(params: MotorParams, drive: StackDrive, arrays: list[np.ndarray],
                 pre: np.ndarray, lo: np.ndarray, spc: int, dt: float, window: int,
                 tolerance: float, cap: int, impact_steps: int | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Advance each trajectory of ``arrays`` (in place) window by window until it passes
    :func:`is_stationary`; returns the cycles run, whether it passed and the drift still to
    come (m/s, :func:`remaining_drift_m_s`), per trajectory."""
    batch = pre.shape[0]
    period = 1.0 / drive.frequency_hz
    tip_speed = drive.omega_rad_s * tip_motion(params, drive).lateral_amplitude_m
    means: list[list[float]] = [[] for _ in range(batch)]
    errs: list[list[float]] = [[] for _ in range(batch)]
    cycles = np.zeros(batch, dtype=np.int64)
    done = np.zeros(batch, dtype=bool)
    passed = np.zeros(batch, dtype=bool)
    drift = np.zeros(batch)
    while not done.all():
        idx = np.flatnonzero(~done)
        sub = [a[idx].copy() for a in arrays]
        x0 = sub[5].copy()
        recs, _, _ = _run(params, drive, sub, 0.0, window * spc, dt, pre[idx], lo[idx], spc,
                          impact_steps)
        for a, s_ in zip(arrays, sub):
            a[idx] = s_
        x_cycles = np.concatenate([x0[:, None], recs[4]], axis=1)
        per_cycle = np.diff(x_cycles, axis=1) / period
        m = (x_cycles[:, -1] - x_cycles[:, 0]) / (window * period)
        e = per_cycle.std(axis=1) / math.sqrt(window)
        cycles[idx] += window
        for j, b in enumerate(idx):
            means[b].append(float(m[j]))
            errs[b].append(float(e[j]))
            if len(means[b]) >= 3:
                tol = tolerance * max(abs(means[b][-1]), 0.01 * tip_speed)
                if is_stationary(np.array(means[b]), np.array(errs[b]), tol):
                    done[b] = passed[b] = True
            if cycles[b] >= cap:
                done[b] = True
            if done[b]:
                drift[b] = (remaining_drift_m_s(np.array(means[b]), np.array(errs[b]))
                            if len(means[b]) >= 3 else abs(means[b][-1]))
    return cycles, passed, drift


def remaining_drift_m_s(means_m_s: np.ndarray, errors_m_s: np.ndarray) -> float:
    """Estimate (m/s) of the drift of the window means still to come after the last window,
    from the last three window means and their standard errors (the settling error of
    :func:`steady_state`): 0 where the differences are noise (within twice their combined
    standard error; the noise is in the standard error), ``|d2| r / (1 - r)`` (Aitken) where
    they shrink geometrically (same sign, ratio r < 1), else ``|m3 - m1|`` (not settled: the
    last two windows' change as a floor)."""
    m1, m2, m3 = (float(v) for v in means_m_s[-3:])
    e1, e2, e3 = (float(v) for v in errors_m_s[-3:])
    d1, d2 = m2 - m1, m3 - m2
    if abs(d1) <= 2 * math.hypot(e1, e2) and abs(d2) <= 2 * math.hypot(e2, e3):
        return 0.0
    if d1 * d2 > 0 and abs(d2) < abs(d1):
        r = d2 / d1
        return abs(d2) * r / (1 - r)
    return abs(m3 - m1)


def speed_vs_preload(params: MotorParams, drive: StackDrive, preloads_n, **kwargs) -> SteadyState:
    """No-load steady state at each preload (N), one batch (Fig. 18). ``kwargs`` go to
    :func:`steady_state`."""
    return steady_state(params, drive, preloads_n, 0.0, **kwargs)


def thrust_velocity_curve(params: MotorParams, drive: StackDrive, preload_n: float, loads_n,
                          **kwargs) -> SteadyState:
    """Steady velocity at each load (N) at one preload, one batch (Fig. 20). ``kwargs`` go to
    :func:`steady_state`."""
    loads = _batch_array("loads_n", loads_n)
    return steady_state(params, drive, np.full(loads.shape[0], float(preload_n)), loads, **kwargs)
