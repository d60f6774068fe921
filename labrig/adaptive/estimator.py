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

The model is linearised on a lattice of ``x`` (nodes :data:`LATTICE` apart): at a node, each
distinct bench setting (the protocol's target preload, load, direction and drive) is simulated
once per variant -- the node, each coordinate stepped, the preload stepped either side (and
the load) -- in one batched run per drive, and kept; a point is the model of its setting
corrected to its measured forces (to second order in the preload). A fit is a chain of
linear solves, each at the node of the previous solution, until the solution stays in its
node's cell: a decision re-simulates only when the estimate moves to a new node or a setting
is new, and the result is a deterministic function of the data and the start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labrig.fit.model import drive_for
from labrig.fit.parameters import parameter
from labrig.physics import simulate
from labrig.physics.params import MotorParams

__all__ = ["Settings", "Observations", "Estimate", "LoopModel", "PRIOR_SIGMA", "NAMES",
           "TARGETS"]

#: the estimated parameters (motor fields), in coordinate order; the first two are the targets
NAMES = ("k3_n_per_m", "mu", "gamma", "force_gain_n_per_v")
TARGETS = NAMES[:2]
#: 1-sigma width of the prior on each coordinate (ln)
PRIOR_SIGMA = 2.0
#: forward-difference step of the coordinates (ln)
FD_STEP = 0.03
#: spacing of the linearisation nodes in each coordinate (ln)
LATTICE = 0.1
#: preload step either side (N) and load step (N) of the force slopes
PRELOAD_STEP_N = 0.05
LOAD_STEP_N = 0.05
#: floor on a velocity's standard error (m/s), as the fit's
VELOCITY_SIGMA_FLOOR_M_S = 2e-6
#: accuracy factor of the loop model's time step (simulate.STEP_FACTOR is 0.3): 0.6 moves a
#: full-contact speed by <= 0.1 % (0.6 % in contact loss) at a third of the cost
STEP_FACTOR = 0.6
#: linear solves (nodes visited) per fit at most
MAX_NODES = 8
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


@dataclass(frozen=True)
class Observations:
    """Measured velocities (m/s) at the target ``settings`` with the measured forces' offsets
    from the targets (preload, load: N) and the standard errors of the velocity (m/s) and of
    the preload and load readings (N)."""

    settings: Settings
    velocity_m_s: np.ndarray
    sigma_m_s: np.ndarray
    sigma_preload_n: np.ndarray
    sigma_load_n: np.ndarray
    preload_offset_n: np.ndarray
    load_offset_n: np.ndarray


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
                   halves: bool = False) -> list[np.ndarray]:
        """Model velocities (m/s) at ``settings`` for each job ``(motor, preload_n, load_n)``:
        every job of a drive in one batched run, the mover started at rest and driven
        ``settle_cycles`` (the protocol's ``settle_s``), then averaged over each point's window,
        as a point is measured. With ``halves``, after the jobs' velocities comes the first
        job's unsteadiness ``|v_first_half - v_second_half| / 2`` (m/s), the model's own
        uncertainty (as the fit's, :mod:`labrig.fit.problem`)."""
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
            period = 1.0 / drive.frequency_hz
            half = max(1, int(key[4]) // 2)
            kw = dict(preload_n=pre, load_n=lo, steps_per_cycle=self.steps_per_cycle,
                      step_factor=self.step_factor)
            state = simulate.initial_state_many(motors, drive, pre, lo, mover_velocity_m_s=0.0)
            if self.settle_cycles:
                state, _ = simulate.advance_many(motors, drive, state,
                                                 self.settle_cycles * period, **kw)
            xs = [state.mover_x_m.copy()]
            for _ in range(2):
                state, _ = simulate.advance_many(motors, drive, state, half * period, **kw)
                xs.append(state.mover_x_m.copy())
            self.calls += 1
            self.trajectories += len(motors)
            v = (xs[2] - xs[0]) / (2 * half * period)
            for k in range(len(jobs)):
                outs[k][rows] = v[k * rows.size:(k + 1) * rows.size]
            if halves:
                d = np.abs((xs[2] - xs[1]) - (xs[1] - xs[0])) / (2 * half * period)
                outs[-1][rows] = d[:rows.size]
        return outs

    def table(self, node: tuple[int, ...], settings: Settings) -> np.ndarray:
        """The linearisation at ``node`` of each setting, rows ``[v, dv/dx (one per
        coordinate), dv/dF0, d2v/dF0^2, dv/dF_L, u]`` (m/s and per unit ln, N, N^2): the
        settings not simulated at this node before in one batched run per drive."""
        keys = settings.keys()
        missing = sorted({k for k in keys if (node, k) not in self._rows})
        if missing:
            arr = np.array(missing, float)
            s = Settings(*(arr[:, j] for j in range(6)), arr[:, 6].astype(int))
            x = np.asarray(node, float) * LATTICE
            base = self.motor(x)
            pre, load = s.preload_n, s.load_n
            down = np.minimum(PRELOAD_STEP_N, pre / 2)
            jobs = [(base, pre, load), (base, pre + PRELOAD_STEP_N, load), (base, pre - down, load)]
            for j in range(len(NAMES)):
                xj = x.copy()
                xj[j] += FD_STEP
                jobs.append((self.motor(xj), pre, load))
            if self.with_load:
                jobs.append((base, pre, load + LOAD_STEP_N))
            out = self.velocities(s, jobs, halves=True)
            v, up, dn = out[0], out[1], out[2]
            rows = np.zeros((len(s), _ROW))
            rows[:, _V] = v
            rows[:, _J] = np.column_stack([(out[3 + j] - v) / FD_STEP for j in range(len(NAMES))])
            rows[:, _DF] = (up - dn) / (PRELOAD_STEP_N + down)
            rows[:, _D2F] = 2 * ((up - v) / PRELOAD_STEP_N - (v - dn) / down) \
                / (PRELOAD_STEP_N + down)
            rows[:, _DL] = (out[3 + len(NAMES)] - v) / LOAD_STEP_N if self.with_load else 0.0
            rows[:, _U] = out[-1]
            for k, r in zip(missing, rows):
                self._rows[(node, k)] = r
        return np.array([self._rows[(node, k)] for k in keys])

    def linearise(self, x, settings: Settings) -> tuple[np.ndarray, ...]:
        """``(v, J, dv/dF0, dv/dF_L, u)`` at the node of ``x`` for ``settings`` (model
        velocities m/s, ``J = dv/dx`` per unit ln, slopes per N, unsteadiness m/s)."""
        t = self.table(self.node(x), settings)
        return t[:, _V], t[:, _J], t[:, _DF], t[:, _DL], t[:, _U]

    # the fit ----------------------------------------------------------------------------------
    def _solve(self, obs: Observations, node: tuple[int, ...], x) -> tuple[np.ndarray, ...]:
        """One linear solve at ``node`` from ``x``: ``(x_new, information, chi2)``."""
        t = self.table(node, obs.settings)
        xn = np.asarray(node, float) * LATTICE
        df, dl = obs.preload_offset_n, obs.load_offset_n
        slope = t[:, _DF] + t[:, _D2F] * df
        m0 = t[:, _V] + t[:, _DF] * df + 0.5 * t[:, _D2F] * df ** 2 + t[:, _DL] * dl
        var = (np.maximum(obs.sigma_m_s, VELOCITY_SIGMA_FLOOR_M_S) ** 2 + t[:, _U] ** 2
               + (slope * obs.sigma_preload_n) ** 2 + (t[:, _DL] * obs.sigma_load_n) ** 2)
        w, r, jac = _finite_rows(1.0 / var, obs.velocity_m_s - m0, t[:, _J])
        prior = self.prior_information()
        info = jac.T @ (w[:, None] * jac) + prior
        d = np.linalg.solve(info, jac.T @ (w * r) - prior @ xn)
        x = np.asarray(x, float)
        step = np.clip(xn + d - x, -1.0, 1.0)  # at most a factor e per solve
        x_new = np.clip(x + step, self.lo, self.hi)
        res = r - jac @ (x_new - xn)
        return x_new, info, float(np.sum(w * res * res))

    def scan_start(self, obs: Observations, n_k3: int = 5, n_mu: int = 4) -> np.ndarray:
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
        pre = s.preload_n + obs.preload_offset_n
        load = s.load_n + obs.load_offset_n
        outs = self.velocities(s, [(self.motor(x), pre, load) for x in grid])
        sig = np.maximum(obs.sigma_m_s, VELOCITY_SIGMA_FLOOR_M_S)
        # a 5 % floor of the measured speeds, so the cost falls smoothly towards the answer
        tol = np.hypot(sig, 0.05 * np.sqrt(np.mean(obs.velocity_m_s ** 2)))
        cost = [float(np.nansum(((obs.velocity_m_s - v) / tol) ** 2) + x @ x / PRIOR_SIGMA ** 2)
                for v, x in zip(outs, grid)]
        return np.array(grid[int(np.argmin(cost))])

    def fit(self, obs: Observations, x0=None) -> Estimate:
        """Linear solves from ``x0`` (None: :meth:`scan_start`), each at the node of the last
        solution, until a solution stays in its node's cell (at most :data:`MAX_NODES`); the
        covariance scaled by the reduced chi-squared when above 1."""
        x = self.scan_start(obs) if x0 is None else np.clip(np.asarray(x0, float), self.lo,
                                                               self.hi)
        for _ in range(MAX_NODES):
            node = self.node(x)
            x, info, chi2 = self._solve(obs, node, x)
            if self.node(x) == node:
                break
        n = len(obs.settings)
        cov = np.linalg.inv(info)
        dof = n - len(NAMES)
        red = chi2 / dof if dof > 0 else 1.0
        if red > 1.0:
            cov = cov * red
        return Estimate(x=x, values=self.values(x), covariance=cov,
                        information=np.linalg.inv(cov), chi2=chi2, n=n)


def _finite_rows(w: np.ndarray, r: np.ndarray, jac: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weight 0 for a point whose model velocity, slope or error is not finite (a model that
    did not run there), so one such point cannot poison the information matrix."""
    ok = np.isfinite(w) & np.isfinite(r) & np.all(np.isfinite(jac), axis=1)
    return np.where(ok, w, 0.0), np.where(ok, r, 0.0), np.where(ok[:, None], jac, 0.0)
