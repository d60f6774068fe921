"""The loop's estimate of the motor from the points so far (docs/adaptive.md, the estimate).

A weighted least-squares fit of the time-domain velocity model (the kernel of
:mod:`labrig.physics.simulate`, as :mod:`labrig.fit.model`) over what the fixed fit fits of a
velocity run: k3 and mu (the targets) and the nuisances gamma and the force gain, in the
coordinates ``x = ln(value / nominal)``; the rest (viscous friction, the bench terms) held at
the nominal motor's values, as the fit's base model holds its terms. Errors in variables by
effective variance, ``sigma^2 = sigma_v^2 + u^2 + (dv/dF0 sigma_F)^2 + (dv/dF_L sigma_L)^2``
(``u`` the model's own unsteadiness over the window); a weak Gaussian prior
``x ~ N(0, PRIOR_SIGMA^2)`` keeps the information matrix regular before the data identify
every coordinate.

The model is linearised on lattices of ``x``: at a node (:data:`LATTICE` apart) each distinct
bench setting (the protocol's target preload, load, direction and drive) is simulated at the
node and with the preload stepped either side (and the load); at a coarse node
(:data:`JACOBIAN_LATTICE` apart) with each coordinate stepped (the Jacobian, reused by the
nodes around it); every run of a drive batched in one simulator call, and kept. A point is
the model of its setting corrected to its measured forces (to second order in the preload).
The fit is Levenberg-Marquardt on these linearisations: a decision simulates only where the
estimate reaches a new node or a setting is new, and its result is a deterministic function
of the data and the start (the resumed run repeats it).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from labrig.fit.model import amplitude_model_m, contact_force_amplitude_n, drive_for
from labrig.fit.parameters import parameter
from labrig.physics import simulate
from labrig.physics.params import MotorParams

__all__ = ["Settings", "Amplitudes", "Observations", "Estimate", "LoopModel", "PRIOR_SIGMA",
           "NAMES", "TARGETS", "AMPLITUDE_MODEL_REL", "VELOCITY_MODEL_REL", "repeats", "no_settings", "no_amplitudes",
           "no_observations"]

#: the estimated parameters (motor fields), in coordinate order; the first two are the targets
NAMES = ("k3_n_per_m", "mu", "gamma", "force_gain_n_per_v")
TARGETS = NAMES[:2]
#: 1-sigma width of the prior on each coordinate (ln)
PRIOR_SIGMA = 2.0
#: forward-difference step of the coordinates (ln)
FD_STEP = 0.03
#: spacing of the linearisation nodes in each coordinate (ln): the model's value and force
#: slopes at the fine lattice, its Jacobian in the coordinates at the coarse one (reused by
#: the fine nodes around it)
LATTICE = 0.1
JACOBIAN_LATTICE = 0.2
#: the window (cycles) a setting is first averaged over; the rest of its window is simulated
#: only where the model is not steady over it (its halves differ by more than STEADY_REL)
SHORT_WINDOW_CYCLES = 100
STEADY_REL = 1e-4
#: preload step either side (N) and load step (N) of the force slopes
PRELOAD_STEP_N = 0.05
LOAD_STEP_N = 0.05
#: floor on a velocity's standard error (m/s), as the fit's
VELOCITY_SIGMA_FLOOR_M_S = 2e-6
#: accuracy factor of the loop model's time step (simulate.STEP_FACTOR is 0.3): 0.6 moves a
#: full-contact speed by <= 0.1 % (0.6 % in contact loss) at a third of the cost
STEP_FACTOR = 0.6
#: accuracy factor of the Jacobian's (and the design's) runs: differences of runs at one step
JACOBIAN_STEP_FACTOR = 1.0
#: the nuisances are held at the nominal while the points number fewer than the estimated
#: parameters plus this
HOLD_NUISANCES_BELOW = 3
#: Levenberg-Marquardt trials per fit at most
MAX_STEPS = 12
#: a trial whose cost, with the Jacobian of the current coarse node standing in for its own
#: (its value and force slopes simulated at its node), exceeds this many times the current
#: cost is rejected before its own coarse node is simulated (the Jacobian moves the model
#: over at most half a lattice spacing)
TRIAL_SCREEN = 1.25
#: relative model error of a velocity point, shared by the points at one setting: the loop's
#: model averages the window's displacement from rest after ``settle_s``, the bench fits the
#: encoder's line over it (on the embedded simulated bench they differ by 0.2-0.8 % in full
#: contact at the paper motor's settings, 1.5-2 % near stall)
VELOCITY_MODEL_REL = 0.005
#: relative model error of an amplitude point, shared by the points at one frequency: the
#: held terms (k2, damping, masses) and the drive's frequency setting
AMPLITUDE_MODEL_REL = 0.005
#: floor on an amplitude point's standard error (m)
AMPLITUDE_SIGMA_FLOOR_M = 1e-13
#: columns of a setting's linearisation row
_V, _J, _DF, _D2F, _DL, _U = 0, slice(1, 1 + len(NAMES)), 5, 6, 7, 8
_ROW = 9


@dataclass(frozen=True)
class Settings:
    """Bench settings of a set of points (arrays of one length, SI units): preload and load
    (N), direction (+1/-1), drive frequency (Hz), Vpp and offset (V), window (drive cycles)."""

    preload_n: np.ndarray
    load_n: np.ndarray
    direction: np.ndarray
    frequency_hz: np.ndarray
    vpp_v: np.ndarray
    offset_v: np.ndarray
    window_cycles: np.ndarray

    def __len__(self) -> int:
        return int(self.preload_n.size)

    def keys(self) -> list[tuple[float, ...]]:
        """One hashable key per setting (forces rounded to 1 uN)."""
        return [(round(float(a), 6), round(float(b), 6), float(c), float(d), float(e),
                 float(f), int(g))
                for a, b, c, d, e, f, g in zip(self.preload_n, self.load_n, self.direction,
                                               self.frequency_hz, self.vpp_v, self.offset_v,
                                               self.window_cycles)]


def no_settings() -> Settings:
    """An empty set of settings."""
    e = np.zeros(0)
    return Settings(e, e, e, e, e, e, np.zeros(0, int))


@dataclass(frozen=True)
class Amplitudes:
    """Foot-amplitude points (``amplitude_frequency``): drive frequency (Hz), Vpp (V) and
    preload reading (N; NaN: unknown) of each, the measured amplitude (m) and its standard
    error (m); as candidates the last two are empty."""

    frequency_hz: np.ndarray
    vpp_v: np.ndarray
    preload_n: np.ndarray
    amplitude_m: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    sigma_m: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return int(self.frequency_hz.size)

    def keys(self) -> list[tuple[float, float]]:
        """One hashable key per point (frequency to 1 uHz, Vpp)."""
        return [(round(float(f), 6), float(v)) for f, v in zip(self.frequency_hz, self.vpp_v)]

    def concat(self, other: Amplitudes) -> Amplitudes:
        return Amplitudes(*(np.concatenate([getattr(self, n), getattr(other, n)])
                            for n in ("frequency_hz", "vpp_v", "preload_n", "amplitude_m",
                                      "sigma_m")))


def no_amplitudes() -> Amplitudes:
    return Amplitudes(np.zeros(0), np.zeros(0), np.zeros(0))


@dataclass(frozen=True)
class Observations:
    """Measured velocities (m/s) at the target ``settings`` with the measured forces' offsets
    from the targets (preload, load: N) and the standard errors of the velocity (m/s) and of
    the preload and load readings (N); ``amplitudes``: foot-amplitude points fitted with
    them."""

    settings: Settings
    velocity_m_s: np.ndarray
    sigma_m_s: np.ndarray
    sigma_preload_n: np.ndarray
    sigma_load_n: np.ndarray
    preload_offset_n: np.ndarray
    load_offset_n: np.ndarray
    amplitudes: Amplitudes = dataclasses.field(default_factory=no_amplitudes)

    def __len__(self) -> int:
        """All points, velocity and amplitude."""
        return len(self.settings) + len(self.amplitudes)

    def concat(self, other: Observations) -> Observations:
        """These points and ``other``'s."""
        s = Settings(*(np.concatenate([getattr(self.settings, f.name),
                                       getattr(other.settings, f.name)])
                       for f in dataclasses.fields(Settings)))
        rest = {f.name: np.concatenate([getattr(self, f.name), getattr(other, f.name)])
                for f in dataclasses.fields(Observations)
                if f.name not in ("settings", "amplitudes")}
        return Observations(s, amplitudes=self.amplitudes.concat(other.amplitudes), **rest)


def no_observations() -> Observations:
    e = np.zeros(0)
    return Observations(no_settings(), e, e, e, e, e, e)


@dataclass(frozen=True)
class Estimate:
    """The loop's estimate: ``x`` (ln coordinates of :data:`NAMES`), ``values`` (their units),
    ``covariance`` of ``x`` (so ``sqrt(diag)`` is the relative 1-sigma), ``information`` (its
    inverse, prior included), chi-squared and the number of points."""

    x: np.ndarray
    values: dict[str, float]
    covariance: np.ndarray
    information: np.ndarray
    chi2: float
    n: int

    @property
    def sigma_rel(self) -> dict[str, float]:
        """Relative 1-sigma of the targets (k3, mu)."""
        s = np.sqrt(np.maximum(np.diag(self.covariance), 0.0))
        return {n: float(s[i]) for i, n in enumerate(TARGETS)}

    @property
    def sigma_rel_all(self) -> dict[str, float]:
        """Relative 1-sigma of every estimated parameter."""
        s = np.sqrt(np.maximum(np.diag(self.covariance), 0.0))
        return {n: float(s[i]) for i, n in enumerate(NAMES)}


class LoopModel:
    """The velocity model over :data:`NAMES` around the nominal motor ``nominal``;
    ``with_load``: the points' loads vary (their load slope enters the errors)."""

    NAMES = NAMES

    def __init__(self, nominal: MotorParams, *, steps_per_cycle: int = 100,
                 settle_cycles: int = 100, with_load: bool = False,
                 step_factor: float = STEP_FACTOR) -> None:
        self.nominal = nominal
        self.steps_per_cycle = int(steps_per_cycle)
        self.settle_cycles = int(settle_cycles)
        self.with_load = bool(with_load)
        self.step_factor = float(step_factor)
        lo, hi = [], []
        for n in NAMES:
            a, b = parameter(n).physical_bounds(float(getattr(nominal, n)))
            lo.append(math.log(a / getattr(nominal, n)))
            hi.append(math.log(b / getattr(nominal, n)))
        #: the fit's physical bounds, as coordinates
        self.lo, self.hi = np.array(lo), np.array(hi)
        self._rows: dict[tuple, np.ndarray] = {}
        #: batched runs and trajectories simulated so far
        self.calls = 0
        self.trajectories = 0

    # coordinates ------------------------------------------------------------------------------
    def motor(self, x) -> MotorParams:
        """The nominal motor with the estimated fields at ``x``."""
        return self.nominal.replace(**{n: float(getattr(self.nominal, n)) * math.exp(float(v))
                                       for n, v in zip(NAMES, x)})

    def values(self, x) -> dict[str, float]:
        return {n: float(getattr(self.nominal, n)) * math.exp(float(v)) for n, v in zip(NAMES, x)}

    def x_of(self, values: dict[str, float]) -> np.ndarray:
        """Coordinates of ``values`` (a name missing: the nominal)."""
        return np.array([math.log(float(values.get(n, getattr(self.nominal, n)))
                                  / float(getattr(self.nominal, n))) for n in NAMES])

    @staticmethod
    def node(x) -> tuple[int, ...]:
        """The lattice node nearest ``x`` (integer multiples of :data:`LATTICE`)."""
        return tuple(int(round(float(v) / LATTICE)) for v in x)

    @staticmethod
    def prior_information() -> np.ndarray:
        return np.eye(len(NAMES)) / PRIOR_SIGMA ** 2

    # simulation -------------------------------------------------------------------------------
    def velocities(self, settings: Settings, jobs: list[tuple[MotorParams, np.ndarray,
                                                               np.ndarray]],
                   halves: bool = False, step_factor: float | None = None) -> list[np.ndarray]:
        """Model velocities (m/s) at ``settings`` for each job ``(motor, preload_n, load_n)``:
        every job of a drive in one batched run, the mover started at rest and driven
        ``settle_cycles`` (the protocol's ``settle_s``), then averaged over each point's window,
        as a point is measured. With ``halves``, after the jobs' velocities comes the first
        job's unsteadiness ``|v_first_half - v_second_half| / 2`` (m/s), the model's own
        uncertainty (as the fit's, :mod:`labrig.fit.problem`). ``step_factor``: the time
        step's accuracy factor (None: the model's)."""
        s = settings
        keys = list(zip(s.frequency_hz, s.vpp_v, s.offset_v, s.direction, s.window_cycles))
        outs = [np.full(len(s), np.nan) for _ in range(len(jobs) + int(halves))]
        for key in sorted(set(keys)):
            rows = np.array([i for i, k in enumerate(keys) if k == key], dtype=int)
            motors = [job[0] for job in jobs for _ in rows]
            pre = np.maximum(np.concatenate([np.asarray(job[1], float)[rows] for job in jobs]),
                             0.0)
            lo = np.maximum(np.concatenate([np.asarray(job[2], float)[rows] for job in jobs]),
                            0.0)
            drive = drive_for(key[0], key[1], key[2], int(key[3]))
            v, d = self._window(motors, drive, pre, lo, int(key[4]), rows.size,
                                self.step_factor if step_factor is None else step_factor)
            self.calls += 1
            self.trajectories += len(motors)
            for k in range(len(jobs)):
                outs[k][rows] = v[k * rows.size:(k + 1) * rows.size]
            if halves:
                outs[-1][rows] = d[:rows.size]
        return outs

    def _window(self, motors: list[MotorParams], drive, pre: np.ndarray, lo: np.ndarray,
                window: int, per_job: int, step_factor: float
                ) -> tuple[np.ndarray, np.ndarray]:
        """Mean velocity (m/s) over ``window`` cycles after ``settle_cycles`` from rest, and the
        unsteadiness ``|v_first_half - v_second_half| / 2`` (m/s), of a batch of jobs of
        ``per_job`` settings each: first over :data:`SHORT_WINDOW_CYCLES`, then the whole
        window for the settings whose first job is not steady over it."""
        period = 1.0 / drive.frequency_hz
        spc = self.steps_per_cycle

        def advance(ms: list[MotorParams], st: simulate.SimState, cycles: int,
                    rows: slice | np.ndarray) -> simulate.SimState:
            out, _ = simulate.advance_many(ms, drive, st, cycles * period, preload_n=pre[rows],
                                           load_n=lo[rows], steps_per_cycle=spc,
                                           step_factor=step_factor)
            return out

        every = slice(None)
        state = simulate.initial_state_many(motors, drive, pre, lo, mover_velocity_m_s=0.0)
        if self.settle_cycles:
            state = advance(motors, state, self.settle_cycles, every)
        x0 = state.mover_x_m.copy()
        half = max(1, window // 2)
        short = max(1, min(window, SHORT_WINDOW_CYCLES) // 2)
        if short >= half:
            short = half
        xs = [x0]
        for _ in range(2):
            state = advance(motors, state, short, every)
            xs.append(state.mover_x_m.copy())
        v = (xs[2] - xs[0]) / (2 * short * period)
        d = np.abs((xs[2] - xs[1]) - (xs[1] - xs[0])) / (2 * short * period)
        if short == half:
            return v, d
        steady = d[:per_job] <= STEADY_REL * np.abs(v[:per_job])
        idx = np.flatnonzero(~np.tile(steady, len(motors) // per_job))
        if idx.size:
            sub = simulate.SimState(
                state.t_s, y1=state.y1[idx], y2=state.y2[idx], v1=state.v1[idx],
                v2=state.v2[idx], tangential_force_n=state.tangential_force_n[idx],
                mover_x_m=state.mover_x_m[idx], mover_v_m_s=state.mover_v_m_s[idx],
                impact_steps_left=(None if state.impact_steps_left is None
                                   else state.impact_steps_left[idx]))
            ms = [motors[i] for i in idx]
            sub = advance(ms, sub, half - 2 * short, idx)
            mid = sub.mover_x_m.copy()
            sub = advance(ms, sub, half, idx)
            end = sub.mover_x_m
            v[idx] = (end - x0[idx]) / (2 * half * period)
            d[idx] = np.abs((end - mid) - (mid - x0[idx])) / (2 * half * period)
        return v, d

    def _simulate(self, s: Settings, x: np.ndarray, variants: str) -> list[np.ndarray]:
        """``velocities`` of the jobs of ``variants``: ``"value"`` the motor at ``x``, the
        preload stepped either side (and the load); ``"jacobian"`` the motor at ``x``, each
        coordinate stepped, the preload stepped up (and the load)."""
        pre, load = s.preload_n, s.load_n
        if variants == "value":
            base = self.motor(x)
            down = np.minimum(PRELOAD_STEP_N, pre / 2)
            jobs = [(base, pre, load), (base, pre + PRELOAD_STEP_N, load),
                    (base, pre - down, load)]
            if self.with_load:
                jobs.append((base, pre, load + LOAD_STEP_N))
            return self.velocities(s, jobs, halves=True)
        base = self.motor(x)
        jobs = [(base, pre, load)]
        for j in range(len(NAMES)):
            xj = x.copy()
            xj[j] += FD_STEP
            jobs.append((self.motor(xj), pre, load))
        jobs.append((base, pre + PRELOAD_STEP_N, load))
        if self.with_load:
            jobs.append((base, pre, load + LOAD_STEP_N))
        return self.velocities(s, jobs, halves=True, step_factor=JACOBIAN_STEP_FACTOR)

    def _missing(self, tag: tuple, keys: list[tuple]) -> Settings | None:
        missing = sorted({k for k in keys if (tag, k) not in self._rows})
        if not missing:
            return None
        arr = np.array(missing, float)
        return Settings(preload_n=arr[:, 0], load_n=arr[:, 1], direction=arr[:, 2],
                        frequency_hz=arr[:, 3], vpp_v=arr[:, 4], offset_v=arr[:, 5],
                        window_cycles=arr[:, 6].astype(int))

    def table(self, node: tuple[int, ...], settings: Settings,
              jacobian_from: tuple[int, ...] | None = None) -> np.ndarray:
        """The linearisation at ``node`` of each setting, rows ``[v, dv/dx (one per
        coordinate), dv/dF0, d2v/dF0^2, dv/dF_L, u]`` (m/s and per unit ln, N, N^2): ``v``,
        the force slopes and ``u`` at the node, ``dv/dx`` at its coarse node
        (:data:`JACOBIAN_LATTICE`); what was not simulated before in one batched run per
        drive. ``jacobian_from``: a node whose coarse node's ``dv/dx`` stands in for the
        node's own (a trial's screen, :meth:`_lm_pass`)."""
        keys = settings.keys()
        x = np.asarray(node, float) * LATTICE
        fine = ("value", node)
        s = self._missing(fine, keys)
        if s is not None:
            out = self._simulate(s, x, "value")
            v, up, dn = out[0], out[1], out[2]
            down = np.minimum(PRELOAD_STEP_N, s.preload_n / 2)
            rows = np.zeros((len(s), 5))
            rows[:, 0] = v
            rows[:, 1] = (up - dn) / (PRELOAD_STEP_N + down)
            rows[:, 2] = 2 * ((up - v) / PRELOAD_STEP_N - (v - dn) / down) \
                / (PRELOAD_STEP_N + down)
            rows[:, 3] = (out[3] - v) / LOAD_STEP_N if self.with_load else 0.0
            rows[:, 4] = out[-1]
            for k, r in zip(s.keys(), rows):
                self._rows[(fine, k)] = r
        coarse = ("jacobian", self.coarse_node(node if jacobian_from is None
                                               else jacobian_from))
        self._coarse_rows(coarse, keys)
        t = np.zeros((len(keys), _ROW))
        for i, k in enumerate(keys):
            f = self._rows[(fine, k)]
            t[i, _V] = f[0]
            t[i, _J] = self._rows[(coarse, k)][_J]
            t[i, _DF], t[i, _D2F], t[i, _DL], t[i, _U] = f[1:]
        return t

    @staticmethod
    def coarse_node(node: tuple[int, ...]) -> tuple[int, ...]:
        """The coarse node (multiples of :data:`JACOBIAN_LATTICE`) of a node."""
        ratio = JACOBIAN_LATTICE / LATTICE
        return tuple(int(round(v / ratio)) for v in node)

    def _coarse_rows(self, tag: tuple, keys: list[tuple]) -> None:
        s = self._missing(tag, keys)
        if s is None:
            return
        x = np.asarray(tag[1], float) * JACOBIAN_LATTICE
        out = self._simulate(s, x, "jacobian")
        v = out[0]
        rows = np.zeros((len(s), _ROW))
        rows[:, _V] = v
        rows[:, _J] = np.column_stack([(out[1 + j] - v) / FD_STEP for j in range(len(NAMES))])
        rows[:, _DF] = (out[1 + len(NAMES)] - v) / PRELOAD_STEP_N
        if self.with_load:
            rows[:, _DL] = (out[2 + len(NAMES)] - v) / LOAD_STEP_N
        rows[:, _U] = out[-1]
        for k, r in zip(s.keys(), rows):
            self._rows[(tag, k)] = r

    def linearise(self, x, settings: Settings) -> tuple[np.ndarray, ...]:
        """``(v, J, dv/dF0, dv/dF_L, u)`` for ``settings`` at the coarse node of ``x`` (the
        design's linearisation: model velocities m/s, ``J = dv/dx`` per unit ln, slopes per
        N, unsteadiness m/s)."""
        tag = ("jacobian", self.coarse_node(self.node(x)))
        keys = settings.keys()
        self._coarse_rows(tag, keys)
        t = np.array([self._rows[(tag, k)] for k in keys])
        return t[:, _V], t[:, _J], t[:, _DF], t[:, _DL], t[:, _U]

    # the foot amplitude -----------------------------------------------------------------------
    def amplitude_m(self, x, points: Amplitudes) -> np.ndarray:
        """Model foot amplitude ``|Y1| = F_a |H1(f; k3)|`` (m) at ``points`` for the motor at
        ``x`` (:func:`labrig.fit.model.amplitude_model_m`, full contact)."""
        if not len(points):
            return np.zeros(0)
        table = pd.DataFrame({"frequency_hz": points.frequency_hz, "vpp_v": points.vpp_v})
        return amplitude_model_m(self.motor(x), table)

    def amplitude_rows(self, x, points: Amplitudes) -> tuple[np.ndarray, np.ndarray]:
        """``(a, da/dx)`` at ``x`` itself (closed form, no lattice): model amplitudes (m) and
        their forward differences per unit ln (:data:`FD_STEP`)."""
        x = np.asarray(x, float)
        a = self.amplitude_m(x, points)
        jac = np.zeros((len(points), len(NAMES)))
        # without a tilt the amplitude is F_a |H1(k3)| with F_a = g_F V: mu and gamma do not
        # enter (their differences are 0) and the force gain's is a (e^h - 1) / h exactly
        closed = not self.nominal.tilt_rad
        for j, name in enumerate(NAMES):
            if closed and name in ("mu", "gamma"):
                continue
            if closed and name == "force_gain_n_per_v":
                jac[:, j] = a * math.expm1(FD_STEP) / FD_STEP
                continue
            xj = x.copy()
            xj[j] += FD_STEP
            jac[:, j] = (self.amplitude_m(xj, points) - a) / FD_STEP
        return a, jac

    def full_contact(self, x, points: Amplitudes) -> np.ndarray:
        """Per amplitude point, whether the motor at ``x`` keeps the contact closed there
        (the preload above the contact-force amplitude,
        :func:`labrig.fit.model.contact_force_amplitude_n`), where the full-contact model
        holds: the points the fit uses, as the fit's ``amplitude_selection``. A point
        without a preload reading counts."""
        if not len(points):
            return np.zeros(0, bool)
        df = contact_force_amplitude_n(self.motor(x), points.frequency_hz, points.vpp_v)
        return ~(np.asarray(points.preload_n, float) <= df)

    def amplitude_sigma_m(self, frequency_hz, measured: Amplitudes) -> np.ndarray:
        """Expected standard error (m) of a new amplitude point at each ``frequency_hz``: the
        power law in frequency through the ``measured`` points' errors (their median where
        they span one frequency)."""
        f = np.asarray(frequency_hz, float)
        ok = np.isfinite(measured.sigma_m) & (measured.sigma_m > 0)
        mf, ms = measured.frequency_hz[ok], measured.sigma_m[ok]
        if not ms.size:
            return np.full(f.size, np.nan)
        if np.unique(mf).size < 2:
            return np.full(f.size, float(np.median(ms)))
        slope, icpt = np.polyfit(np.log(mf), np.log(ms), 1)
        return np.maximum(np.exp(icpt + slope * np.log(f)), AMPLITUDE_SIGMA_FLOOR_M)

    def _amplitude_linear(self, obs: Observations, x, free: np.ndarray, keep: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The amplitude points' ``(w, r, J)`` at ``x`` (as :meth:`_linear`'s), those not in
        ``keep`` weighed 0: errors the point's and, shared by the points at one frequency,
        :data:`AMPLITUDE_MODEL_REL` of the model."""
        amp = obs.amplitudes
        a, jac = self.amplitude_rows(x, amp)
        var = np.maximum(amp.sigma_m, AMPLITUDE_SIGMA_FLOOR_M) ** 2 \
            + _amplitude_repeats(amp) * (AMPLITUDE_MODEL_REL * a) ** 2
        w, r, jac = _finite_rows(np.where(keep, 1.0 / var, 0.0), amp.amplitude_m - a, jac)
        return w, np.where(keep, r, 0.0), np.where(keep[:, None], jac, 0.0) * free

    # the fit ----------------------------------------------------------------------------------
    def _linear(self, obs: Observations, x, free: np.ndarray, keep: np.ndarray | None = None,
                jacobian_from: tuple[int, ...] | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """The data's linearisation at the node of ``x``: ``(w, r, J, cost)`` with ``r`` the
        residuals (m/s) at ``x`` itself, ``w`` their weights (1/(m/s)^2), ``J`` per unit ln and
        ``cost`` chi-squared plus the prior's; ``free``: 1 for a free coordinate, 0 for one
        held (its column of ``J`` is 0); ``keep``: the amplitude points fitted (None:
        those in full contact at ``x``); ``jacobian_from``: as :meth:`table`'s."""
        x = np.asarray(x, float)
        node = self.node(x)
        t = self.table(node, obs.settings, jacobian_from)
        xn = np.asarray(node, float) * LATTICE
        df, dl = obs.preload_offset_n, obs.load_offset_n
        slope = t[:, _DF] + t[:, _D2F] * df
        m = (t[:, _V] + t[:, _J] @ (x - xn) + t[:, _DF] * df + 0.5 * t[:, _D2F] * df ** 2
             + t[:, _DL] * dl)
        # the model's unsteadiness and the force readings' share are the same for every point
        # of one setting: k points there weigh as their mean (the shared part not averaged)
        shared = t[:, _U] ** 2 + (slope * obs.sigma_preload_n) ** 2 \
            + (t[:, _DL] * obs.sigma_load_n) ** 2 + (VELOCITY_MODEL_REL * t[:, _V]) ** 2
        var = np.maximum(obs.sigma_m_s, VELOCITY_SIGMA_FLOOR_M_S) ** 2 \
            + repeats(obs.settings) * shared
        w, r, jac = _finite_rows(1.0 / var, obs.velocity_m_s - m, t[:, _J])
        jac = jac * free
        if len(obs.amplitudes):
            if keep is None:
                keep = self.full_contact(x, obs.amplitudes)
            wa, ra, ja = self._amplitude_linear(obs, x, free, keep)
            w, r, jac = np.concatenate([w, wa]), np.concatenate([r, ra]), np.vstack([jac, ja])
        cost = float(np.sum(w * r * r) + x @ self.prior_information() @ x)
        return w, r, jac, cost

    def scan_start(self, obs: Observations, n_k3: int = 4, n_mu: int = 3) -> np.ndarray:
        """The best grid point (by a chi-squared with a 5 % floor on the errors) of k3 and mu
        over the fit's physical bounds, the nominal included, the nuisances at the nominal:
        the first fit's start."""
        lo_k, hi_k = parameter("k3_n_per_m").bounds
        lo_m, hi_m = parameter("mu").bounds
        k3s = np.geomspace(max(lo_k, 1e8), min(hi_k, 2e10), n_k3)
        mus = np.geomspace(max(lo_m, 0.05), hi_m, n_mu)
        grid = [np.zeros(len(NAMES))] + [self.x_of({"k3_n_per_m": a, "mu": b})
                                         for a in k3s for b in mus]
        s = obs.settings
        cost = np.array([float(x @ x) / PRIOR_SIGMA ** 2 for x in grid])
        if len(s):
            outs = self._scan_velocities(obs, grid, (n_k3, n_mu))
            sig = np.maximum(obs.sigma_m_s, VELOCITY_SIGMA_FLOOR_M_S)
            # a 5 % floor of the measured speeds, so the cost falls smoothly towards the answer
            tol = np.hypot(sig, 0.05 * np.sqrt(np.mean(obs.velocity_m_s ** 2)))
            cost += [float(np.nansum(((obs.velocity_m_s - v) / tol) ** 2)) for v in outs]
        amp = obs.amplitudes
        if len(amp):  # the same 5 % floor
            tol_a = np.hypot(np.maximum(amp.sigma_m, AMPLITUDE_SIGMA_FLOOR_M),
                             0.05 * np.sqrt(np.mean(amp.amplitude_m ** 2)))
            # a point in contact loss at a grid point counts 1 (its expected chi-squared)
            cost += [float(np.nansum(np.where(self.full_contact(x, amp), (
                (amp.amplitude_m - self.amplitude_m(x, amp)) / tol_a) ** 2, 1.0)))
                for x in grid]
        return np.array(grid[int(np.argmin(cost))])

    def _scan_velocities(self, obs: Observations, grid: list[np.ndarray], shape: tuple
                         ) -> list[np.ndarray]:
        """Model velocities (m/s) of each point at each motor of the scan's ``grid``, at the
        point's measured forces: a point scanned before (by any model of this configuration
        in the process, :func:`_scan_cache`) is not simulated again."""
        s = obs.settings
        pre = s.preload_n + obs.preload_offset_n
        load = s.load_n + obs.load_offset_n
        keys = [(k, round(float(a), 9), round(float(b), 9))
                for k, a, b in zip(s.keys(), pre, load)]
        cache = _scan_cache((self.nominal, self.steps_per_cycle, self.settle_cycles,
                             self.step_factor, shape))
        first: dict[tuple, int] = {}
        for i, k in enumerate(keys):
            if k not in cache:
                first.setdefault(k, i)
        if first:
            idx = np.array(sorted(first.values()), dtype=int)
            sub = Settings(*(getattr(s, f.name)[idx] for f in dataclasses.fields(Settings)))
            runs = self.velocities(sub, [(self.motor(x), pre[idx], load[idx]) for x in grid])
            for j, i in enumerate(idx):
                cache[keys[i]] = np.array([v[j] for v in runs])
        table = np.array([cache[k] for k in keys])
        return [table[:, g] for g in range(len(grid))]

    def _levenberg_marquardt(self, obs: Observations, x, free: np.ndarray
                             ) -> tuple[np.ndarray, ...]:
        """Levenberg-Marquardt over the ``free`` coordinates from ``x``, the amplitude points
        in full contact at ``x`` fitted (then, if that changed at the end, once more from
        there): ``(x, w, r, J, free)`` at the end."""
        keep = self.full_contact(x, obs.amplitudes)
        out = self._lm_pass(obs, x, free, keep)
        again = self.full_contact(out[0], obs.amplitudes)
        if not np.array_equal(again, keep):
            out = self._lm_pass(obs, out[0], free, again)
        return out

    def _lm_pass(self, obs: Observations, x, free: np.ndarray, keep: np.ndarray
                 ) -> tuple[np.ndarray, ...]:
        prior = self.prior_information()
        w, r, jac, cost = self._linear(obs, x, free, keep)
        lam = 1e-3
        for _ in range(MAX_STEPS):
            info = jac.T @ (w[:, None] * jac) + prior
            grad = jac.T @ (w * r) - prior @ x * free
            step = np.linalg.solve(info + lam * np.diag(np.diag(info)), grad)
            x_new = np.clip(x + np.clip(step, -1.0, 1.0), self.lo, self.hi)
            # screened with the current coarse node's Jacobian (whatever was simulated
            # before, so the path does not depend on the cache): a trial clearly worse is
            # rejected without simulating its own coarse node
            trial = self._linear(obs, x_new, free, keep, jacobian_from=self.node(x))
            if trial[3] <= TRIAL_SCREEN * cost:
                trial = self._linear(obs, x_new, free, keep)
            if trial[3] <= cost:
                moved = float(np.max(np.abs(x_new - x)))
                x, (w, r, jac, cost) = x_new, trial
                lam = max(lam / 4.0, 1e-6)
                if moved < LATTICE / 10:
                    break
            else:
                lam *= 8.0
                if lam > 1e6:
                    break
        return x, w, r, jac, free

    def fit(self, obs: Observations, x0=None) -> Estimate:
        """Levenberg-Marquardt from ``x0`` (None: :meth:`scan_start`; with fewer than
        ``len(NAMES) + HOLD_NUISANCES_BELOW`` points the nuisances held at the nominal, their
        covariance the prior's) on the lattice's
        linearisations: a step is kept when the cost at its own node falls; ends when a kept
        step is below a tenth of the lattice spacing (at most :data:`MAX_STEPS` trials). The
        covariance is the data's at the end, scaled by the reduced chi-squared when above
        1."""
        free = np.ones(len(NAMES))
        held = len(obs) < len(NAMES) + HOLD_NUISANCES_BELOW
        if x0 is None or held:
            # the scan's start, or too few points to say anything on the nuisances: k3 and mu
            # first, the nuisances at the nominal
            free[len(TARGETS):] = 0.0
        x = self.scan_start(obs) if x0 is None else np.clip(np.asarray(x0, float), self.lo,
                                                               self.hi)
        if held:
            x[len(TARGETS):] = 0.0
        x, w, r, jac, free = self._levenberg_marquardt(obs, x, free)
        if x0 is None and not held:
            x, w, r, jac, free = self._levenberg_marquardt(obs, x, np.ones(len(NAMES)))
        n = len(obs)
        info = jac.T @ (w[:, None] * jac) + self.prior_information()
        chi2 = float(np.sum(w * r * r))
        cov = np.linalg.inv(info)
        dof = n - int(free.sum())
        red = chi2 / dof if dof > 0 else 1.0
        if red > 1.0:
            cov = cov * red
        return Estimate(x=x, values=self.values(x), covariance=cov,
                        information=np.linalg.inv(cov), chi2=chi2, n=n)


#: scan velocities per model configuration (nominal motor, steps per cycle, settling, step
#: factor, grid shape): point key -> velocity (m/s) at each grid motor; the last few kept
_SCAN_CACHES: dict[tuple, dict[tuple, np.ndarray]] = {}
_SCAN_CACHES_KEPT = 4


def _scan_cache(config: tuple) -> dict[tuple, np.ndarray]:
    """The scan's velocities of a model configuration, shared by the runs of a process (a
    campaign's later run scans the earlier runs' points again); each trajectory of a batch
    is independent of the others (:func:`labrig.physics.simulate.advance_many`), and a
    point's window is decided by its nominal motor's run, so a cached value is the one a new
    batch would give."""
    cache = _SCAN_CACHES.pop(config, None)
    if cache is None:
        cache = {}
        while len(_SCAN_CACHES) >= _SCAN_CACHES_KEPT:
            _SCAN_CACHES.pop(next(iter(_SCAN_CACHES)))
    _SCAN_CACHES[config] = cache
    return cache


def repeats(settings: Settings, among: Settings | None = None) -> np.ndarray:
    """Per setting of ``settings``, the points at the same setting in ``among`` (default
    ``settings`` itself, the point counted)."""
    counts: dict[tuple, int] = {}
    for k in (settings if among is None else among).keys():
        counts[k] = counts.get(k, 0) + 1
    return np.array([counts.get(k, 0) for k in settings.keys()], float)


def _amplitude_repeats(points: Amplitudes) -> np.ndarray:
    """Per amplitude point, the points at its frequency and Vpp (itself counted)."""
    keys = points.keys()
    counts: dict[tuple, int] = {}
    for k in keys:
        counts[k] = counts.get(k, 0) + 1
    return np.array([counts[k] for k in keys], float)


def _finite_rows(w: np.ndarray, r: np.ndarray, jac: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weight 0 for a point whose model velocity, slope or error is not finite (a model that
    did not run there), so one such point cannot poison the information matrix."""
    ok = np.isfinite(w) & np.isfinite(r) & np.all(np.isfinite(jac), axis=1)
    return np.where(ok, w, 0.0), np.where(ok, r, 0.0), np.where(ok[:, None], jac, 0.0)
