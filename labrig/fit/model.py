"""Forward models of the fit and its parametrisation (docs/physics.md §2-8; SI units).

Fitted coordinates ``u`` (what the optimiser moves), all O(1) and zero at the nominal values:
one per row of :data:`labrig.fit.parameters.PARAMETERS` (``ln(value / nominal)`` for a log
row, ``value / scale`` for a linear one): k3 (Eq. 5), the foot gain ``a = g_F |H1(f_ref;
k3)|`` (m/V, nuisance), mu (Eq. 11), eps_c (N s/m, Eq. 11, bounded at 0) and gamma (Eq. 1,
nuisance).

The force amplitude per volt ``g_F`` (``force_gain_n_per_v``, ``F_a = g_F V``) is *derived*:
``g_F = a / |H1(f_ref; k3)|``. Why this nuisance and not ``g_F`` itself: the amplitude curve
fixes ``|Y1| = g_F V |H1| ~ g_F V / k3`` to a fraction of a percent, the velocity data fix the
contact-force amplitude ``dF = k3 |Y1|``; so ``k3 = dF / |A1|`` (notes section 8). In ``(k3,
g_F)`` the two errors are locked together by the tight ratio (correlation -> +1); in ``(k3, a)``
``a`` is what the vibrometer measures and ``k3`` carries the velocity data's information, with
little correlation between them. The result reports the ``(k3, g_F)`` correlation as well.

Models:

* amplitude (``amplitude_frequency`` runs): ``|Y1(f)| = F_a |H1(f; k3)|``, the damped two-mass
  response with contact damping (:func:`labrig.physics.longitudinal.frequency_response`), exact
  in full contact;
* velocity (``preload`` and ``mechanical`` runs): the time-domain steady state
  (:func:`steady_velocity_m_s`, the kernel of :mod:`labrig.physics.simulate`) at the measured
  preload and load, one batched run per drive (frequency, Vpp, offset, direction) and
  parameter vector, with fixed settle and measure cycles and the mover started at the measured
  velocity (so the model is a smooth, deterministic function of the parameters); many
  parameter vectors share one batched run per drive (:meth:`VelocityGroups.velocities_many`).

With a Dask client (:class:`VelocityGroups`'s ``client``), a batch of at least
``REMOTE_MIN_TRAJECTORIES`` new trajectories is split into chunks run on the workers (every
trajectory of a batch depends on its own inputs only, so the results are the same bit for bit);
smaller batches run here, where the round trip would cost more than the chunks save.
"""

from __future__ import annotations

import functools
import math
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np
import pandas as pd

from labrig.physics import longitudinal, simulate
from labrig.physics.kinematics import StackDrive, tip_motion
from labrig.physics.params import MotorParams
from labrig.fit.data import DEFAULT_WINDOW_CYCLES
from labrig.fit.parameters import DERIVED, PARAMETERS, FitParameter, fit_names

if TYPE_CHECKING:
    from distributed import Client, Future

__all__ = ["FIT_NAMES", "DERIVED_NAMES", "UNITS", "Parametrisation",
           "amplitude_model_m", "contact_force_amplitude_n", "steady_velocity_m_s",
           "steady_velocity_many", "steady_velocity_halves", "drive_for",
           "VelocityGroups", "SimSettings", "DEFAULT_WINDOW_CYCLES", "submit_one_thread"]

FIT_NAMES = fit_names()
DERIVED_NAMES = tuple(p.name for p in DERIVED)
UNITS = {p.name: p.unit for p in PARAMETERS + DERIVED}


def _h1_abs(p: MotorParams, freq_hz) -> np.ndarray:
    """``|H1(f)|`` (m/N): foot amplitude per newton of lumped force (Eqs. 5-8, damped); one
    frequency (the foot gain's reference, asked for at every parameter vector) is cached per
    motor."""
    if np.ndim(freq_hz) == 0:
        return np.asarray(_h1_abs_one(p, float(freq_hz)))
    return np.abs(longitudinal.frequency_response(p, freq_hz, 1.0)[..., 0])


@functools.lru_cache(maxsize=4096)
def _h1_abs_one(p: MotorParams, freq_hz: float) -> float:
    return float(np.abs(longitudinal.frequency_response(p, freq_hz, 1.0)[..., 0]))


@dataclass(frozen=True)
class Parametrisation:
    """Map between fit coordinates ``u`` and a motor (``base`` with the fitted fields set).

    ``start`` holds the nominal values of the table's parameters (``u = 0`` there; the bounds
    of relative-bounded parameters refer to them), ``reference_hz`` the frequency of the
    foot-gain nuisance, ``table`` the parameter rows (:data:`labrig.fit.parameters.PARAMETERS`).
    """

    base: MotorParams
    start: dict[str, float]
    reference_hz: float
    table: tuple[FitParameter, ...] = PARAMETERS

    @classmethod
    def at(cls, base: MotorParams, reference_hz: float, *, foot_gain_m_per_v: float | None = None,
           table: tuple[FitParameter, ...] = PARAMETERS, **values: float) -> Parametrisation:
        """Start at ``base``'s values (or ``values`` given), foot gain from ``base`` if None."""
        k3 = values.get("k3_n_per_m", base.k3_n_per_m)
        if foot_gain_m_per_v is None:
            foot_gain_m_per_v = base.force_gain_n_per_v * float(
                _h1_abs(base.replace(k3_n_per_m=k3), reference_hz))
        start = {}
        for q in table:
            if q.name == "foot_gain_m_per_v":
                start[q.name] = float(foot_gain_m_per_v)
            else:
                start[q.name] = float(values.get(q.name, getattr(base, q.motor_field or q.name)))
        return cls(base, start, float(reference_hz), table)

    @property
    def names(self) -> tuple[str, ...]:
        return fit_names(self.table)

    @property
    def n(self) -> int:
        return len(self.table)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on ``u`` from each row's physical bounds around its nominal value."""
        lo, hi = np.empty(self.n), np.empty(self.n)
        for j, q in enumerate(self.table):
            a, b = q.physical_bounds(self.start[q.name])
            lo[j], hi[j] = q.to_u(a, self.start[q.name]), q.to_u(b, self.start[q.name])
        return lo, hi

    def x_scale(self, idx) -> np.ndarray:
        """Typical step of each coordinate in ``idx`` (the rows' ``scale``)."""
        return np.array([self.table[j].scale for j in idx])

    def fd_steps(self) -> np.ndarray:
        return np.array([q.fd_step for q in self.table])

    def u_of(self, values: dict[str, float]) -> np.ndarray:
        """Coordinates of the physical ``values`` (keys of the table)."""
        return np.array([q.to_u(float(values[q.name]), self.start[q.name]) for q in self.table])

    def values(self, u) -> dict[str, float]:
        """Physical values of the fitted and derived parameters at ``u``."""
        u = np.asarray(u, dtype=float)
        out = {q.name: q.from_u(float(u[j]), self.start[q.name]) for j, q in enumerate(self.table)}
        # |H1(f_ref)| at k3 and at the held rows' values (the drive-end mass moves the mode)
        k3_motor = self.base.replace(k3_n_per_m=out.get("k3_n_per_m", self.base.k3_n_per_m),
                                     **{q.motor_field: out[q.name] for q in self.table
                                        if q.role == "held" and q.motor_field})
        if "foot_gain_m_per_v" in out:
            out["force_gain_n_per_v"] = out["foot_gain_m_per_v"] / float(
                _h1_abs(k3_motor, self.reference_hz))
        return out

    def motor(self, u) -> MotorParams:
        """The motor at ``u``: ``base`` with every row's motor field (and g_F) replaced."""
        v = self.values(u)
        changes = {q.motor_field: v[q.name] for q in self.table + DERIVED
                   if q.motor_field and q.name in v}
        for q in self.table:  # a difference step may cross a linear row's bound (e.g. 0)
            if q.transform == "linear" and q.motor_field in changes:
                lo, hi = q.physical_bounds(self.start[q.name])
                changes[q.motor_field] = min(hi, max(lo, changes[q.motor_field]))
        return self.base.replace(**changes)

    def physical_jacobian(self, u, names: tuple[str, ...]) -> np.ndarray:
        """``d(value_i)/d(u_j)`` for ``names`` (rows) at ``u``; the derived ``g_F`` by central
        differences of its closed map."""
        u = np.asarray(u, dtype=float)
        vals = self.values(u)
        t = np.zeros((len(names), self.n))
        fitted = self.names
        for i, name in enumerate(names):
            if name in fitted:
                j = fitted.index(name)
                t[i, j] = self.table[j].d_value_d_u(vals[name])
            else:
                for j in range(self.n):
                    h = 1e-5
                    up, dn = u.copy(), u.copy()
                    up[j] += h
                    dn[j] -= h
                    t[i, j] = (self.values(up)[name] - self.values(dn)[name]) / (2 * h)
        return t


def drive_for(frequency_hz: float, vpp_v: float, offset_v: float, direction: int) -> StackDrive:
    """The paper's symmetric quadrature drive: both stacks ``vpp_v / 2`` zero-to-peak on
    ``offset_v``, channel 2 at +90 degrees (forward, ``direction`` +1) or -90 (reverse)."""
    return StackDrive.symmetric(frequency_hz=float(frequency_hz), vpp=float(vpp_v),
                                offset_v=float(offset_v), phase_deg=90.0 * int(direction))


def _force_amplitude_n(p: MotorParams, vpp_v: np.ndarray) -> np.ndarray:
    """Lumped force amplitude ``F_a`` (N) of the symmetric drive at each ``vpp_v`` (kinematics,
    ``F = g_F |U1 + U2| / sqrt(2) = g_F V``); frequency and offset do not enter."""
    out = np.empty(len(vpp_v))
    for v in np.unique(vpp_v):
        out[vpp_v == v] = tip_motion(p, drive_for(1000.0, v, 0.0, 1)).force_amplitude_n
    return out


def amplitude_model_m(p: MotorParams, amplitude: pd.DataFrame) -> np.ndarray:
    """Foot amplitude ``|Y1| = F_a |H1(f; k3)|`` (m) at each amplitude point (Eqs. 5-8, damped,
    with contact damping: the full-contact linear response)."""
    if len(amplitude) == 0:
        return np.zeros(0)
    if p.preload_dependent:  # k3 at each point's preload (MotorParams.at_preload)
        return _by_preload(p, amplitude, amplitude_model_m)
    f = amplitude["frequency_hz"].to_numpy(float)
    if p.tilt_rad:  # the tilt's share of the foot motion (longitudinal.tilt_response)
        return np.array([longitudinal.foot_response(p, drive_for(a, b, 0.0, 1))[0]
                         for a, b in zip(f, amplitude["vpp_v"].to_numpy(float))])
    return _force_amplitude_n(p, amplitude["vpp_v"].to_numpy(float)) * _h1_abs(p, f)


def _by_preload(p: MotorParams, table: pd.DataFrame, model) -> np.ndarray:
    """``model(p resolved at each row's preload, rows)`` over ``table`` (rows without a
    preload: at the motor's reference preload ``contact_reference_preload_n``)."""
    pre = (table["preload_n"].to_numpy(float) if "preload_n" in table.columns
           else np.full(len(table), np.nan))
    pre = np.where(np.isfinite(pre), pre, p.contact_reference_preload_n)
    out = np.empty(len(table))
    for f0 in np.unique(pre):
        rows = np.flatnonzero(pre == f0)
        out[rows] = model(p.at_preload(float(f0)), table.iloc[rows])
    return out


def contact_force_amplitude_n(p: MotorParams, frequency_hz, vpp_v) -> np.ndarray:
    """Amplitude (N) of the contact force's AC part in full contact at each (frequency, Vpp) of
    the symmetric drive: ``|k3 + i w c3| |Y1|`` (``dF = k3 |Y1|`` of notes section 3 plus the
    contact damping's small share; with ``tilt_rad``, ``Y1`` is the normal penetration of the
    forward drive, :func:`labrig.physics.longitudinal.normal_penetration_phasor_m`). The
    contact stays closed while the preload is above it; the normal dynamics do not depend on
    the tangential ones, so this decides it exactly."""
    f = np.atleast_1d(np.asarray(frequency_hz, float))
    vpp = np.broadcast_to(np.asarray(vpp_v, float), f.shape)
    w = 2.0 * math.pi * f
    k = np.abs(p.k3_n_per_m + 1j * w * p.contact_damping_n_s_per_m)
    if p.tilt_rad:  # the normal penetration y1 + sin(tilt) x_tip, per (frequency, Vpp)
        pen = np.array([abs(longitudinal.normal_penetration_phasor_m(p, drive_for(a, b, 0.0, 1)))
                        for a, b in zip(f, vpp)])
        return k * pen
    return k * _force_amplitude_n(p, np.asarray(vpp)) * _h1_abs(p, f)


def steady_velocity_m_s(p: MotorParams, drive: StackDrive, preload_n, load_n, start_m_s, *,
                        settle_cycles: int, measure_cycles: int, steps_per_cycle: int,
                        step_factor: float = simulate.STEP_FACTOR) -> np.ndarray:
    """Steady mover velocity (m/s) of a batch: the time-domain model
    (:func:`labrig.physics.simulate.initial_state` with the mover at ``start_m_s``, then
    :func:`~labrig.physics.simulate.advance` over ``settle_cycles`` and ``measure_cycles``
    drive cycles; net displacement over the measured cycles / their duration).

    The same kernel and steps as :func:`~labrig.physics.simulate.steady_state`, which starts the
    mover at the closed-form velocity found by Python root finding per point: that start costs
    ~1.5 ms per point, about 2/3 of a typical batched call. The fit starts each point at its
    measured velocity instead (fixed data, so the model stays a deterministic function of the
    parameters), which also leaves less to settle. ``step_factor``: accuracy factor of the
    step bound (:func:`~labrig.physics.simulate.time_step_s`)."""
    batch = np.broadcast(np.atleast_1d(preload_n), np.atleast_1d(load_n),
                         np.atleast_1d(start_m_s)).size
    return steady_velocity_many([p] * batch, drive, preload_n, load_n, start_m_s,
                                settle_cycles=settle_cycles, measure_cycles=measure_cycles,
                                steps_per_cycle=steps_per_cycle, step_factor=step_factor)


def steady_velocity_many(ps: Sequence[MotorParams], drive: StackDrive, preload_n, load_n,
                         start_m_s, *, settle_cycles: int, measure_cycles: int,
                         steps_per_cycle: int, step_factor: float = simulate.STEP_FACTOR
                         ) -> np.ndarray:
    """:func:`steady_velocity_m_s` (m/s) of a batch in which trajectory ``i`` runs the motor
    ``ps[i]`` (``preload_n``, ``load_n``, ``start_m_s`` broadcast to ``len(ps)``), one kernel
    call per segment (:func:`~labrig.physics.simulate.advance_many`: each motor at its own
    step). Entry ``i`` equals ``steady_velocity_m_s(ps[i], drive, preload_n[i], ...)[0]`` bit
    for bit."""
    return steady_velocity_halves(ps, drive, preload_n, load_n, start_m_s,
                                  settle_cycles=settle_cycles, measure_cycles=measure_cycles,
                                  steps_per_cycle=steps_per_cycle, step_factor=step_factor)[0]


def steady_velocity_halves(ps: Sequence[MotorParams], drive: StackDrive, preload_n, load_n,
                           start_m_s, *, settle_cycles: int, measure_cycles: int,
                           steps_per_cycle: int, step_factor: float = simulate.STEP_FACTOR
                           ) -> tuple[np.ndarray, np.ndarray]:
    """``(velocity_m_s, unsteadiness_m_s)`` of :func:`steady_velocity_many`'s batch: the mean
    velocity over the ``measure_cycles`` window and ``|v_second - v_first|``, the mean
    velocities of its two halves (``measure_cycles // 2`` cycles, then the rest; 0 for a
    one-cycle window), a measure of how far each trajectory is from steady. The window is
    integrated as its two halves, so the unsteadiness costs no extra simulation."""
    period = 1.0 / drive.frequency_hz
    state = simulate.initial_state_many(ps, drive, preload_n, load_n,
                                        mover_velocity_m_s=start_m_s)
    kw = dict(preload_n=preload_n, load_n=load_n, steps_per_cycle=steps_per_cycle,
              step_factor=step_factor)
    if settle_cycles:
        state, _ = simulate.advance_many(ps, drive, state, settle_cycles * period, **kw)
    halves = [measure_cycles // 2, measure_cycles - measure_cycles // 2]
    halves = [h for h in halves if h > 0]
    xs = [state.mover_x_m.copy()]
    for h in halves:
        state, _ = simulate.advance_many(ps, drive, state, h * period, **kw)
        xs.append(state.mover_x_m.copy())
    v = (xs[-1] - xs[0]) / (measure_cycles * period)
    if len(halves) < 2:
        return v, np.zeros_like(v)
    v1 = (xs[1] - xs[0]) / (halves[0] * period)
    v2 = (xs[2] - xs[1]) / (halves[1] * period)
    return v, np.abs(v2 - v1)


@dataclass(frozen=True)
class SimSettings:
    """Time-domain settings held fixed during one optimisation pass: settle cycles per drive
    group, measure cycles (None: each group's measurement window, so the model of a point
    averages over the same window as its measurement), requested steps per cycle (the simulator
    raises it where stability needs)."""

    settle_cycles: tuple[int, ...]
    measure_cycles: int | None
    steps_per_cycle: int


#: trajectories a :class:`VelocityGroups` remembers before it forgets them all
CACHE_TRAJECTORIES = 20000
#: with a Dask client: the fewest new trajectories of one call sent to the workers (a round
#: trip costs about as much as a few trajectories; docs/research/fit-dask.md)
REMOTE_MIN_TRAJECTORIES = 8
#: with a Dask client: chunks per worker of a call's batches (more balance a shared machine's
#: uneven workers, fewer cost fewer round trips)
CHUNKS_PER_WORKER = 2
#: largest chunk of whole motors, relative to the mean chunk, before a batch is interleaved
BLOCK_IMBALANCE = 1.25


def _split(motors: Sequence[MotorParams], parts: int) -> list[np.ndarray]:
    """Positions of a batch (trajectory ``i`` runs ``motors[i]``) in about ``parts`` chunks:
    whole runs of one motor (a Jacobian's difference steps) kept together when they split into
    ``parts`` (or one more or fewer) chunks, none above ``BLOCK_IMBALANCE`` times the mean, so
    that each motor's set-up (step, start state) runs once per batch and each chunk holds the
    same mix of points; else interleaved, so that neighbouring points (alike in cost: contact
    loss costs several times full contact) go to different chunks."""
    n = len(motors)
    starts = [0] + [i for i in range(1, n) if motors[i] is not motors[i - 1]]
    edges = starts + [n]
    for q in (parts, parts + 1, parts - 1):  # one chunk more or fewer, for whole motors
        if q < 1 or q > len(starts) or (q == 1 and parts > 1):
            continue
        chunks = [np.arange(edges[blk[0]], edges[blk[-1] + 1])
                  for blk in np.array_split(np.arange(len(starts)), q)]
        if max(c.size for c in chunks) <= BLOCK_IMBALANCE * n / q:
            return chunks
    return [np.arange(k, n, parts) for k in range(min(parts, n))]


def _chunk_plan(batches: list[Sequence[MotorParams]], n_workers: int) -> list[list[np.ndarray]]:
    """Per batch (its trajectories' motors), its chunks (positions, :func:`_split`): about
    ``CHUNKS_PER_WORKER * n_workers`` chunks in all, of about equal size, each within one
    batch."""
    total = sum(len(m) for m in batches)
    target = max(1, math.ceil(total / max(1, CHUNKS_PER_WORKER * n_workers)))
    return [_split(m, max(1, round(len(m) / target))) if len(m) else [] for m in batches]


def submit_one_thread(client: Client, fn: Callable[..., object], *args: object,
                      **kwargs: object) -> Future:
    """``client.submit(fn, *args, **kwargs)`` (impure) run on one numba thread on its worker
    (:func:`labrig.physics.simulate.single_threaded`), its task key named after ``fn``."""
    return client.submit(simulate.single_threaded, fn, *args,
                         key=f"{fn.__name__}-{uuid.uuid4().hex}", pure=False, **kwargs)


class VelocityGroups:
    """The velocity points split into drive groups (frequency, Vpp, offset, direction and
    measurement window in drive cycles); each group is simulated as one batch per parameter
    vector.

    ``index[g]`` are the row numbers (in the velocity table) of group ``g``, ``drives[g]`` its
    :class:`StackDrive`, ``windows[g]`` its window (cycles). ``calls`` / ``trajectories`` count
    the batched runs (one per drive group simulated, whatever the number of variants or
    motors in it) and the trajectories they ran. ``client``: a ``dask.distributed`` client whose
    workers run the large batches (module docstring; None: all here)."""

    def __init__(self, velocity: pd.DataFrame, client: Client | None = None):
        self.table = velocity
        self.client = client
        self._n_workers: int | None = None  # asked of the scheduler once, at the first chunks
        win = (velocity["window_cycles"].to_numpy(int) if "window_cycles" in velocity.columns
               else np.full(len(velocity), DEFAULT_WINDOW_CYCLES))
        keys = list(zip(velocity["frequency_hz"], velocity["vpp_v"], velocity["offset_v"],
                        velocity["direction"], (int(w) for w in win)))
        self.keys = sorted(set(keys))
        self.index = [np.array([i for i, k in enumerate(keys) if k == key], dtype=int)
                      for key in self.keys]
        self.drives = [drive_for(*key[:4]) for key in self.keys]
        self.windows = [int(key[4]) for key in self.keys]
        self.preload_n = velocity["preload_n"].to_numpy(float)
        self.load_n = velocity["load_n"].to_numpy(float)
        self.start_m_s = velocity["velocity_m_s"].to_numpy(float)
        self.calls = 0
        self.trajectories = 0
        #: trajectories already run: key -> (velocity m/s, unsteadiness m/s)
        self._cache: dict[tuple, tuple[float, float]] = {}

    def __len__(self) -> int:
        return len(self.keys)

    def contact_ratio(self, p: MotorParams) -> np.ndarray:
        """``preload / contact-force amplitude`` per row (< 1: the contact opens)."""
        t = self.table
        if len(t) == 0:
            return np.zeros(0)
        if p.preload_dependent:
            df = _by_preload(p, t, lambda q, rows: contact_force_amplitude_n(
                q, rows["frequency_hz"].to_numpy(float), rows["vpp_v"].to_numpy(float)))
        else:
            df = contact_force_amplitude_n(p, t["frequency_hz"].to_numpy(float),
                                           t["vpp_v"].to_numpy(float))
        return self.preload_n / df

    def settle_cycles(self, p: MotorParams, factor: float = 1.0, floor: int = 40,
                      cap: int = 300) -> tuple[int, ...]:
        """Settling cycles per group: ``factor`` x :func:`simulate.auto_settle_cycles` at ``p``
        (six mover time constants from the closed-form slope), within ``[floor, cap]`` (the
        mover starts at its measured velocity, so little is left to settle; the cap keeps a
        far-off trial parameter vector from costing thousands of cycles)."""
        out = []
        for drive, idx in zip(self.drives, self.index):
            auto = simulate.auto_settle_cycles(p, drive, self.preload_n[idx], self.load_n[idx])
            out.append(int(min(cap, max(int(floor), math.ceil(factor * auto)))))
        return tuple(out)

    def velocities(self, p: MotorParams, settings: SimSettings, variants=None, rows=None,
                   measure_cycles: int | None = None, step_factor: float = simulate.STEP_FACTOR
                   ) -> list[np.ndarray]:
        """Model velocities (m/s) over the table for each variant, all variants of a group in
        one batched run. A variant is ``(preload_n, load_n)`` or ``(preload_n, load_n, rows)``
        (arrays over the table; default one variant, the measured values); only its rows (or
        ``rows``, default all) are simulated, NaN elsewhere. ``step_factor``: accuracy factor
        of the step bound (:func:`labrig.physics.simulate.time_step_s`)."""
        if variants is None:
            variants = [(self.preload_n, self.load_n)]
        return self._grouped([(p, var[0], var[1], var[2] if len(var) > 2 else rows)
                              for var in variants], settings, measure_cycles, step_factor)

    def velocities_many(self, ps: Sequence[MotorParams], settings: SimSettings, rows=None,
                        measure_cycles: int | None = None,
                        step_factor: float = simulate.STEP_FACTOR) -> list[np.ndarray]:
        """Model velocities (m/s) over the table for each motor of ``ps`` at the measured
        preloads and loads, NaN outside ``rows`` (default all): every motor of a drive group in
        one batched run (:func:`steady_velocity_many`, one kernel call per settle / measure
        segment, each motor at its own step), with the settle cycles of ``settings`` for all.
        Entry ``k`` equals ``self.velocities(ps[k], settings, rows=rows,
        measure_cycles=measure_cycles, step_factor=step_factor)[0]`` bit for bit."""
        return self._grouped([(p, self.preload_n, self.load_n, rows) for p in ps], settings,
                             measure_cycles, step_factor)

    def velocities_unsteady(self, p: MotorParams, settings: SimSettings, variants=None,
                            rows=None) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """:meth:`velocities` and, from the same runs, each variant's unsteadiness (m/s,
        :func:`steady_velocity_halves`; NaN outside its rows)."""
        if variants is None:
            variants = [(self.preload_n, self.load_n)]
        return self._grouped_halves([(p, var[0], var[1], var[2] if len(var) > 2 else rows)
                                     for var in variants], settings, None,
                                    simulate.STEP_FACTOR)

    def _grouped(self, jobs: list, settings: SimSettings, measure_cycles: int | None,
                 step_factor: float) -> list[np.ndarray]:
        """Velocities (m/s) over the table for each job ``(motor, preload_n, load_n, rows)``
        (arrays over the table; ``rows`` None: all), NaN outside its rows: every job's rows of
        a drive group in one batched run (:func:`steady_velocity_many`)."""
        return self._grouped_halves(jobs, settings, measure_cycles, step_factor)[0]

    def _grouped_halves(self, jobs: list, settings: SimSettings, measure_cycles: int | None,
                        step_factor: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """:meth:`_grouped` and each job's unsteadiness (:func:`steady_velocity_halves`). A
        trajectory already run (same motor, row, preload, load and settings) is taken from the
        cache instead: each trajectory of a batch is independent of the others (bit for bit),
        and a fit asks for many twice (the model at a pass's end and at the next one's start,
        a Jacobian's steps at the optimum and the statistics' central ones)."""
        n = len(self.table)
        outs = [np.full(n, np.nan) for _ in jobs]
        unsteady = [np.full(n, np.nan) for _ in jobs]
        if len(self._cache) > CACHE_TRAJECTORIES:
            self._cache.clear()
        batches = []  # per drive group with points: (g, setting, parts, keys, new, where)
        for g, idx_g in enumerate(self.index):
            parts = [idx_g if r is None else idx_g[np.isin(idx_g, r)] for *_, r in jobs]
            if sum(a.size for a in parts) == 0:
                continue
            setting = (g, settings.settle_cycles[g],
                       measure_cycles or settings.measure_cycles or self.windows[g],
                       settings.steps_per_cycle, float(step_factor))
            keys: list[tuple] = []  # per trajectory
            todo: dict[tuple, int] = {}  # new keys -> position in the batch
            where: list[tuple[MotorParams, int, float, float]] = []
            for job, a in zip(jobs, parts):
                pre_j = np.maximum(np.asarray(job[1], float)[a], 0.0)
                lo_j = np.asarray(job[2], float)[a]
                for i, f, w in zip(a, pre_j, lo_j):
                    key = (job[0], int(i), float(f), float(w)) + setting
                    keys.append(key)
                    if key not in self._cache and key not in todo:
                        todo[key] = len(where)
                        where.append((job[0], int(i), float(f), float(w)))
            batches.append((g, setting, parts, keys, todo, where))
        runs = [self._batch_args(g, setting, where, step_factor)
                for g, setting, _, _, _, where in batches]
        for (_, _, _, _, todo, where), (v, du) in zip(batches, self._run(runs)):
            if where:
                self.calls += 1
                self.trajectories += len(where)
                for key, k in todo.items():
                    self._cache[key] = (float(v[k]), float(du[k]))
        for g, _, parts, keys, _, _ in batches:
            k0 = 0
            for k, a in enumerate(parts):
                got = [self._cache[key] for key in keys[k0:k0 + a.size]]
                outs[k][a] = [q[0] for q in got]
                unsteady[k][a] = [q[1] for q in got]
                k0 += a.size
        return outs, unsteady

    def _batch_args(self, g: int, setting: tuple, where: list, step_factor: float) -> tuple:
        """Arguments of :func:`steady_velocity_halves` for the new trajectories ``where``
        (motor, row, preload, load) of group ``g`` at ``setting``."""
        return ([q[0] for q in where], self.drives[g], np.array([q[2] for q in where]),
                np.array([q[3] for q in where]), self.start_m_s[[q[1] for q in where]],
                dict(settle_cycles=setting[1], measure_cycles=setting[2],
                     steps_per_cycle=setting[3], step_factor=step_factor))

    def _run(self, runs: list[tuple]) -> list[tuple[np.ndarray, np.ndarray]]:
        """:func:`steady_velocity_halves` of each batch ``(motors, drive, preload, load, start,
        keywords)``: here, or with a client and at least ``REMOTE_MIN_TRAJECTORIES`` in all,
        in chunks on its workers (all submitted before any is gathered)."""
        sizes = [len(r[0]) for r in runs]
        if self.client is None or sum(sizes) < REMOTE_MIN_TRAJECTORIES:
            return [steady_velocity_halves(*r[:5], **r[5]) if n else (np.zeros(0), np.zeros(0))
                    for r, n in zip(runs, sizes)]
        if self._n_workers is None:
            self._n_workers = max(1, len(self.client.ncores()))
        plan = _chunk_plan([r[0] for r in runs], self._n_workers)
        futures = [[submit_one_thread(self.client, steady_velocity_halves, [ps[i] for i in pos],
                                      drive, pre[pos], load[pos], start[pos], **kw)
                    for pos in chunks]
                   for (ps, drive, pre, load, start, kw), chunks in zip(runs, plan)]
        done = self.client.gather(futures)
        out = []
        for n, chunks, results in zip(sizes, plan, done):
            v, du = np.empty(n), np.empty(n)
            for pos, (vc, dc) in zip(chunks, results):
                v[pos], du[pos] = vc, dc
            out.append((v, du))
        return out

    def unsteady(self, p: MotorParams, settings: SimSettings, rows=None) -> np.ndarray:
        """``|v_first - v_second|`` (m/s) per row (NaN outside ``rows``): the mean velocities of
        the two halves of each point's model window (the runs of :meth:`velocities`), a measure
        of how far the trajectory is from steady (:func:`steady_velocity_halves`)."""
        return self.velocities_unsteady(p, settings, rows=rows)[1][0]

    def steady_states(self, p: MotorParams, settings: SimSettings,
                      error_tolerance: float | None = None):
        """``(mean_velocity_m_s, contact_fraction, spread_m_s, error_m_s)`` over the table from
        :func:`labrig.physics.simulate.steady_state` (for the residual report); with
        ``error_tolerance`` (relative) each velocity carries the simulator's own error estimate
        (step by Richardson extrapolation, settling, standard error; docs/physics-numerics.md),
        else ``error_m_s`` is NaN."""
        n = len(self.table)
        v, c, s, e = (np.full(n, np.nan) for _ in range(4))
        for g, (drive, idx) in enumerate(zip(self.drives, self.index)):
            ss = simulate.steady_state(p, drive, np.maximum(self.preload_n[idx], 0.0),
                                       self.load_n[idx], settle_cycles=settings.settle_cycles[g],
                                       measure_cycles=settings.measure_cycles or self.windows[g],
                                       steps_per_cycle=settings.steps_per_cycle,
                                       error_tolerance=error_tolerance,
                                       max_refinements=0)  # the error at the fit's own step
            self.calls += 1
            self.trajectories += int(idx.size)
            v[idx], c[idx], s[idx] = ss.mean_velocity_m_s, ss.contact_fraction, ss.spread_m_s
            if ss.error_m_s is not None:
                e[idx] = ss.error_m_s
        return v, c, s, e
