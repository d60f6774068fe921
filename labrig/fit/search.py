"""Global stage of the fit: a space-filling scan of the fitted parameters over their physical
bounds, before the local least squares (:mod:`labrig.fit.passes`).

The local fit alone follows the k3-mu-gamma valley from wherever it starts, and which points
are in contact loss depends on k3 (``dF = k3 |Y1|``): started at a nominal motor whose
boundary lies above every preload, it keeps a handful of points and stops there. The scan:

1. candidates: a scrambled Sobol sequence (``scipy.stats.qmc``) over the searched coordinates
   (the rows of :data:`labrig.fit.parameters.PARAMETERS` with ``search=True`` that are free:
   k3 1e8-1e11 N/m and mu 0.05-0.8 on log scales; gamma, a decade either side of nominal, is
   profiled instead, item 2), plus the nominal motor; then short soft-L1 least-squares runs
   (multi-start) over all of them from the best few distinct candidates; the lowest cost of
   all wins;
2. profiled per candidate: the foot gain (the amplitude curve's scale; the amplitude model is
   linear in it, so its weighted least-squares value is one division) and gamma (the lateral
   amplitude, which scales the velocities: not linearly, the tangential compliance takes a
   share of the tip's travel, so ``LATERAL_ROUNDS`` secant rounds in ``ln gamma``, each a batched
   run of the better half of the candidates at their nominal gamma). With gamma profiled, the
   Sobol set covers the k3-mu plane only (``FitOptions.search_points``, default 32: as dense
   per coordinate as 180 points over all three);
3. every velocity point is simulated at every candidate (the time-domain model covers contact
   loss, so which points separate follows each candidate's own parameters), and scored twice
   from the same runs. The **tempered** cost, a chi-squared with the tolerance ``sigma_v + 2 %
   |v| + SCAN_FLOOR v_rms`` (:func:`tempered_tolerance_m_s`), finds basins: with the
   statistical errors alone every candidate off the truth's narrow valley misses by hundreds
   of sigma and the ranking there is rugged, while the floored cost falls smoothly towards the
   valley; it picks the gamma rounds' candidates, the multi-start's starts and, normally, the
   winner. The **statistical** cost, the velocities' ``-2 ln L`` (:func:`_scan_cost`) with
   each point's own error (:func:`scan_tolerance_m_s`: the reading error; the load cell's
   preload and load errors through the nominal motor's slopes, the effective variance of the
   local passes, :mod:`labrig.fit.problem`, here diagonal; the scan model's own error, its
   difference from the local passes' model at the nominal motor, and ``SCAN_MODEL_REL`` of the
   speed; the candidate's own unsteadiness in quadrature, whose ``ln`` variance term keeps a
   chaotic candidate from gaining by it), overrules the tempered winner when the likelihood
   ratio rejects it against the statistical cost's best at ``LIKELIHOOD_REJECT``: the floor,
   ~7x a preload run's effective error, can let a few points decide between basins
   (docs/fitting.md, the scan's cost). The amplitude points keep their own errors in both,
   each squared residual truncated at ``SEARCH_CAP`` (5 sigma: the foot gain is profiled, so
   they weigh little in the ranking and an unmodelled resonance reading cannot dominate it);
4. a candidate from which the local fit could not start (more than ``MAX_LEFT_OUT_FRACTION``
   of the points in contact loss, or too few velocity points left) ranks after every other:
   with few points it can explain them all in contact loss, leaving nothing to fit;
5. velocities: the time-domain kernel, every candidate's points in one batched run per drive
   group (:meth:`labrig.fit.model.VelocityGroups.velocities_many`; in the multi-start, the
   Jacobian's motors share one run), with short windows (``FitOptions.search_settle_cycles``,
   ``search_measure_cycles``) and a coarser step (``SCAN_STEP_FACTOR``). With a Dask client the
   candidates are split into chunks evaluated on its workers, and the multi-start runs there
   too.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2, qmc

from labrig.fit import progress
from labrig.fit.data import FitData
from labrig.fit.model import Parametrisation, SimSettings, VelocityGroups, amplitude_model_m, \
    submit_one_thread
from labrig.fit.problem import amplitude_contact_force_n, amplitude_selection, \
    velocity_selection
from labrig.fit.verdicts import MAX_LEFT_OUT_FRACTION

if TYPE_CHECKING:
    from distributed import Client

__all__ = ["global_search", "profile_foot_gain", "candidate_costs", "refine_candidate", "scan_tolerance_m_s",
           "nominal_slopes", "tempered_tolerance_m_s", "SEARCH_CAP", "SCAN_FLOOR", "SCAN_MODEL_REL", "SCAN_STEP_FACTOR"]

log = logging.getLogger("labrig.fit")

#: truncation of an amplitude point's squared residual in the scan (5 sigma)
SEARCH_CAP = 25.0
#: floor of the tempered velocity tolerance, as a fraction of the rms measured velocity
SCAN_FLOOR = 0.05
#: the tempered cost's winner is replaced by the statistical cost's when the likelihood ratio
#: rejects it at this level (module docstring, item 3)
LIKELIHOOD_REJECT = 1e-3
#: relative error of the scan's model (short windows, coarse step) against the local passes',
#: beside the difference measured at the nominal motor: part of the statistical tolerance
SCAN_MODEL_REL = 0.02
#: accuracy factor of the scan's time step (``step_factor / w_max``, :mod:`labrig.physics.simulate`;
#: 0.3 elsewhere): velocity Verlet is stable below 2, and the scan only ranks candidates
SCAN_STEP_FACTOR = 1.0
#: added to the scan cost of a candidate the local fit could not start from (:func:`_usable_first`)
USABLE_PENALTY = 1e12
#: rounds of the scan's gamma profile (item 2), each a batched run of the better half of the
#: candidates (at least ``LATERAL_KEEP``) at their first cost
LATERAL_ROUNDS = 2
LATERAL_KEEP = 8


def scan_tolerance_m_s(data: FitData,
                       slopes: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                       ) -> np.ndarray:
    """Data part of the global stage's velocity tolerance (m/s) per point (module docstring,
    item 3): ``sqrt(sigma_v^2 + (dv/dF0 sigma_F)^2 + (dv/dF_L sigma_L)^2 + e^2 + (SCAN_MODEL_REL
    v)^2)``; ``slopes``: ``(dv/dF0, dv/dF_L, e)`` (m/s per N; e the scan model's error at the
    nominal, m/s; :func:`nominal_slopes`), None for the bare reading errors."""
    vt = data.velocity
    v = vt["velocity_m_s"].to_numpy(float)
    var = vt["sigma_m_s"].to_numpy(float) ** 2 + (SCAN_MODEL_REL * v) ** 2
    if slopes is not None:
        var = var + (np.nan_to_num(slopes[0]) * vt["sigma_preload_n"].to_numpy(float)) ** 2 \
            + (np.nan_to_num(slopes[1]) * vt["sigma_load_n"].to_numpy(float)) ** 2 \
            + np.nan_to_num(slopes[2]) ** 2
    return np.sqrt(var)


def tempered_tolerance_m_s(data: FitData) -> np.ndarray:
    """Tempered velocity tolerance (m/s) per point, for finding basins (module docstring, item
    3): ``sigma_v + 2 % |v| + SCAN_FLOOR v_rms`` (``v_rms`` the rms measured velocity)."""
    v = data.velocity["velocity_m_s"].to_numpy(float)
    rms = float(np.sqrt(np.mean(v ** 2))) if v.size else 0.0
    return data.velocity["sigma_m_s"].to_numpy(float) + 0.02 * np.abs(v) + SCAN_FLOOR * rms


def nominal_slopes(par: Parametrisation, data: FitData, u: np.ndarray, settle_cycles: int,
                   measure_cycles: int, steps_per_cycle: int, client: Client | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(dv/dF0, dv/dF_L, scan model error)`` of the model at ``u`` (the nominal motor) per
    velocity point: slopes (m/s per N) by central differences of +-2 reading sigmas, as the
    local passes' (:class:`labrig.fit.problem.Problem`), with the scan's short simulations;
    the error (m/s) ``|v_scan - v_local|`` of the scan's short, coarse model against the local
    passes' (their settle cycles, each point's window, the fine step); ``client``: a Dask
    client for the simulations (:class:`labrig.fit.model.VelocityGroups`)."""
    vt = data.velocity
    groups = VelocityGroups(vt, client)
    pre, load = groups.preload_n, groups.load_n
    hp = 2.0 * vt["sigma_preload_n"].to_numpy(float)
    hl = 2.0 * vt["sigma_load_n"].to_numpy(float)
    lo_p = np.maximum(pre - hp, 0.0)
    st = SimSettings(tuple(settle_cycles for _ in range(len(groups))), None, steps_per_cycle)
    short = min([measure_cycles, *groups.windows])
    p = par.motor(u)
    outs = groups.velocities(p, st, [(lo_p, load), (pre + hp, load), (pre, load - hl),
                                     (pre, load + hl), (pre, load)],
                             measure_cycles=short, step_factor=SCAN_STEP_FACTOR)
    full = groups.velocities(p, SimSettings(groups.settle_cycles(p), None, steps_per_cycle))[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        dvdf = (outs[1] - outs[0]) / (pre + hp - lo_p)
        dvdl = np.where(hl > 0, (outs[3] - outs[2]) / np.where(hl > 0, 2 * hl, 1.0), 0.0)
    return np.nan_to_num(dvdf), np.nan_to_num(dvdl), np.nan_to_num(np.abs(outs[4] - full))


def _scan_cost(v_data: np.ndarray, v_model: np.ndarray, unsteady: np.ndarray,
               tol: np.ndarray) -> float:
    """Velocity part of the scan cost: ``-2 ln L`` of independent normal errors with variance
    ``tol^2 + unsteady^2`` (the data's and the candidate's own unsteadiness over its short
    window), up to a constant: ``sum r^2 / var + ln(var / tol^2)``. The log term is what a
    candidate pays for an error of its own making, so a chaotic candidate gains nothing by
    widening its own errors."""
    var = tol ** 2 + np.nan_to_num(unsteady) ** 2
    return float(np.sum((v_data - v_model) ** 2 / var + np.log(var / tol ** 2)))


def _profile_foot_gain(par: Parametrisation, data: FitData, u: np.ndarray) -> np.ndarray:
    """``u`` with the foot-gain coordinate at its weighted least-squares value over the
    amplitude points in full contact (the model is linear in the gain). Self-consistent only:
    an update is kept when the points that gave it are still in full contact at the new gain
    (else ``u``'s gain stays). A bench whose amplitude run is in contact loss measures the foot
    hammering (0.2 um where full contact gives 3 nm); a gain scaled onto those points would
    put every point into contact loss, i.e. explain them by a model that leaves them out.

    Without a tilt, the amplitude model and the contact-force amplitude are both proportional
    to the gain, so they are computed once at ``u`` and scaled (with a tilt the normal
    penetration has a lateral share, and each gain is evaluated)."""
    if "foot_gain_m_per_v" not in par.names or len(data.amplitude) == 0:
        return u
    j = par.index("foot_gain_m_per_v")
    u = u.copy()
    amp = data.amplitude
    y = amp["amplitude_m"].to_numpy(float)
    w_all = 1.0 / amp["sigma_m"].to_numpy(float) ** 2
    p = par.motor(u)
    linear = not p.tilt_rad
    if linear:
        m0, df0 = amplitude_model_m(p, amp), amplitude_contact_force_n(p, data)

    def at(v: np.ndarray, rho: float) -> tuple[np.ndarray, np.ndarray]:
        """(rows in full contact, model of every row) at ``v`` with the gain times ``rho``."""
        if linear:
            return amplitude_selection(p, data, rho * df0)[0], rho * m0
        q = v.copy()
        q[j] += math.log(rho)
        mq = par.motor(q)
        return amplitude_selection(mq, data)[0], amplitude_model_m(mq, amp)

    rho = 1.0
    for _ in range(2):  # the selection depends on the gain
        rows, m = at(u, rho)
        if rows.size == 0:
            break
        ratio = float(np.sum(w_all[rows] * m[rows] * y[rows])
                      / np.sum(w_all[rows] * m[rows] ** 2))
        if not (math.isfinite(ratio) and ratio > 0):
            break
        if not np.isin(rows, at(u, rho * ratio)[0]).all():
            break  # not self-consistent: the points that gave it separate at it
        rho *= ratio
    u[j] += math.log(rho)
    return u


profile_foot_gain = _profile_foot_gain


def _amplitude_cost(p: Any, data: FitData) -> float:
    """Truncated chi-squared of the amplitude points at motor ``p`` (a point outside the
    model's full-contact selection costs ``SEARCH_CAP``)."""
    if len(data.amplitude) == 0:
        return 0.0
    rows, _ = amplitude_selection(p, data)
    a_data = data.amplitude["amplitude_m"].to_numpy(float)
    a_sig = data.amplitude["sigma_m"].to_numpy(float)
    r = (a_data[rows] - amplitude_model_m(p, data.amplitude.iloc[rows])) / a_sig[rows]
    return float(np.sum(np.minimum(r ** 2, SEARCH_CAP))
                 + SEARCH_CAP * (len(data.amplitude) - rows.size))


def _lateral_rounds(par: Parametrisation, us: list[np.ndarray], velocities: list[np.ndarray],
                    v_data: np.ndarray, w: np.ndarray, history: list[list[tuple[float, float]]],
                    j: int) -> list[np.ndarray]:
    """One profiling round of the lateral coordinate ``j`` (gamma): move each candidate's
    ``ln gamma`` so that its model velocities scale onto the data (weighted least-squares scale
    ``s``, ``d ln gamma = ln s / m``), with ``m = -d ln s / d ln gamma`` from the candidate's
    previous round (1 in the first; within [0.5, 3]), inside the bounds."""
    lo, hi = (b[j] for b in par.bounds())
    out = []
    for u, v, hist in zip(us, velocities, history):
        den = float(np.sum(w * v * v))
        sc = float(np.sum(w * v * v_data)) / den if den > 0 else math.nan
        if not (math.isfinite(sc) and sc > 0):
            out.append(u)
            continue
        ls = math.log(sc)
        m = 1.0
        if hist and hist[-1][0] != u[j]:
            m = min(3.0, max(0.5, -(ls - hist[-1][1]) / (u[j] - hist[-1][0])))
        hist.append((float(u[j]), ls))
        u = u.copy()
        u[j] = min(hi, max(lo, u[j] + ls / m))
        out.append(u)
    return out


def candidate_costs(par: Parametrisation, data: FitData, candidates: list[np.ndarray],
                    settle_cycles: int, measure_cycles: int, steps_per_cycle: int,
                    lateral_rounds: int = 0, velocities: list[np.ndarray] | None = None,
                    tol: np.ndarray | None = None
                    ) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """Scan cost (module docstring, item 3) of each candidate ``u``, foot gain profiled first
    (unless ``velocities``, the model velocities of already profiled candidates, are given) and
    then gamma in ``lateral_rounds`` rounds (item 2); returns (costs, the profiled candidates,
    their model velocities in m/s). Every candidate's velocity points are in one batched
    simulator run per drive group and round (each motor at its own step,
    ``SCAN_STEP_FACTOR``). ``tol``: the data part of the statistical tolerance (m/s,
    :func:`scan_tolerance_m_s`; None: the bare reading errors). The costs are an ``(n, 2)``
    array: column 0 tempered (:func:`tempered_tolerance_m_s`, chi-squared), column 1
    statistical (:func:`_scan_cost`), both from the same runs. Each candidate's result depends
    on its own inputs only, so chunks of candidates can run on Dask workers."""
    if velocities is None:
        out = [_profile_foot_gain(par, data, np.asarray(u, float)) for u in candidates]
    else:
        out = [np.asarray(u, float) for u in candidates]
    if len(data.velocity) == 0 or not out:
        amp = np.array([_amplitude_cost(par.motor(u), data) for u in out])
        return np.column_stack([amp, amp]), out, [np.zeros(0) for _ in out]
    groups = VelocityGroups(data.velocity)
    v_data = data.velocity["velocity_m_s"].to_numpy(float)
    tol = scan_tolerance_m_s(data) if tol is None else np.asarray(tol, float)
    tempered = tempered_tolerance_m_s(data)
    st = SimSettings(tuple(settle_cycles for _ in range(len(groups))), None, steps_per_cycle)
    short = min([measure_cycles, *groups.windows])

    def simulate(us: list[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
        return groups._grouped_halves([(par.motor(u), groups.preload_n, groups.load_n, None)
                                       for u in us], st, short, SCAN_STEP_FACTOR)

    if velocities is None:
        v, du = simulate(out)
    else:
        v, du = list(velocities), [np.zeros_like(vk) for vk in velocities]
    if lateral_rounds and "gamma" in par.names:
        history: list[list[tuple[float, float]]] = [[] for _ in out]
        for _ in range(lateral_rounds):
            out = _lateral_rounds(par, out, v, v_data, tempered ** -2, history,
                                  par.index("gamma"))
            v, du = simulate(out)
    amp_costs = [_amplitude_cost(par.motor(u), data) for u in out]
    costs = np.array([[a + float(np.sum(((v_data - vk) / tempered) ** 2)),
                       a + _scan_cost(v_data, vk, dk, tol)]
                      for a, vk, dk in zip(amp_costs, v, du)])
    return costs.reshape(len(out), 2), out, v


def _chunked(client: Client | None, par: Parametrisation, data: FitData, cands: list[np.ndarray],
             args: tuple[int, int, int], lateral_rounds: int,
             velocities: list[np.ndarray] | None, tol: np.ndarray
             ) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """:func:`candidate_costs` here, or in chunks on the workers of a Dask ``client``."""
    if client is None:
        return candidate_costs(par, data, cands, *args, lateral_rounds, velocities, tol)
    n_chunks = max(1, min(len(cands), 4 * len(client.ncores())))
    bounds = np.linspace(0, len(cands), n_chunks + 1).astype(int)
    futures = [submit_one_thread(client, candidate_costs, par, data, cands[i:j], *args,
                                 lateral_rounds, None if velocities is None else velocities[i:j],
                                 tol)
               for i, j in zip(bounds[:-1], bounds[1:]) if j > i]
    results = client.gather(futures)
    return (np.concatenate([r[0] for r in results]), [u for r in results for u in r[1]],
            [v for r in results for v in r[2]])


def _evaluate(par: Parametrisation, data: FitData, cands: list[np.ndarray], opts: Any, spc: int,
              client: Client | None, lateral_rounds: int, tol: np.ndarray
              ) -> tuple[np.ndarray, list[np.ndarray]]:
    """Scan costs (``(n, 2)``, :func:`candidate_costs`) and profiled candidates: every
    candidate at its own gamma, then the better half by the tempered cost (at least
    ``LATERAL_KEEP``) through the gamma rounds (module docstring, item 2)."""
    args = (int(opts.search_settle_cycles), int(opts.search_measure_cycles), spc)
    costs, out, v = _chunked(client, par, data, cands, args, 0, None, tol)
    if lateral_rounds and "gamma" in par.names and len(data.velocity):
        keep = np.argsort(costs[:, 0], kind="stable")[:max(LATERAL_KEEP, (len(out) + 1) // 2)]
        c2, u2, _ = _chunked(client, par, data, [out[k] for k in keep], args, lateral_rounds,
                             [v[k] for k in keep], tol)
        for k, c, u in zip(keep, c2, u2):
            costs[k], out[k] = c, u
    return costs, out


def refine_candidate(par: Parametrisation, data: FitData, u0: np.ndarray, dims: np.ndarray,
                     settle_cycles: int, measure_cycles: int, steps_per_cycle: int,
                     max_nfev: int) -> np.ndarray:
    """A short soft-L1 least squares of the ``dims`` coordinates from ``u0`` over every velocity
    point in the tempered tolerance (:func:`tempered_tolerance_m_s`; foot gain profiled at
    every evaluation), with the scan's short simulations; the forward-difference Jacobian's
    motors share one batched run. Returns the end point. Plain data in and out (Dask
    worker)."""
    groups = VelocityGroups(data.velocity)
    v_data = data.velocity["velocity_m_s"].to_numpy(float)
    tol = tempered_tolerance_m_s(data)
    u0 = _profile_foot_gain(par, data, np.asarray(u0, float))
    if len(v_data) < dims.size:
        return u0
    st = SimSettings(tuple(settle_cycles for _ in range(len(groups))), None, steps_per_cycle)
    short = min([measure_cycles, *groups.windows])
    lo_b, hi_b = par.bounds()
    lo, hi = lo_b[dims], hi_b[dims]
    rel = par.fd_steps()[dims]

    def residuals(xs: list[np.ndarray]) -> list[np.ndarray]:
        motors = []
        for x in xs:
            u = u0.copy()
            u[dims] = x
            motors.append(par.motor(_profile_foot_gain(par, data, u)))
        v = groups.velocities_many(motors, st, measure_cycles=short,
                                   step_factor=SCAN_STEP_FACTOR)
        return [(v_data - vk) / tol for vk in v]

    def fun(x: np.ndarray) -> np.ndarray:
        return residuals([x])[0]

    def jac(x: np.ndarray) -> np.ndarray:
        # forward differences, stepping inwards at an upper bound (as least_squares' own)
        h = rel * np.maximum(1.0, np.abs(x))
        h = np.where(x + h > hi, -h, h)
        xs = [x] + [x + h[j] * np.eye(x.size)[j] for j in range(x.size)]
        r = residuals(xs)
        return np.column_stack([(r[j + 1] - r[0]) / h[j] for j in range(x.size)])

    x0 = np.clip(u0[dims], lo, hi)
    res = least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf",
                        x_scale=par.x_scale(dims), loss="soft_l1", f_scale=3.0, ftol=1e-3,
                        xtol=1e-3, max_nfev=max_nfev)
    u = u0.copy()
    u[dims] = res.x
    return _profile_foot_gain(par, data, u)


def _refine_all(par: Parametrisation, data: FitData, starts: list[np.ndarray], dims: np.ndarray,
                opts: Any, spc: int, client: Client | None) -> list[np.ndarray]:
    args = (dims, int(opts.search_settle_cycles), int(opts.search_measure_cycles), spc,
            int(opts.search_refine_nfev))
    if client is None:
        return [refine_candidate(par, data, u, *args) for u in starts]
    futures = [submit_one_thread(client, refine_candidate, par, data, u, *args) for u in starts]
    return list(client.gather(futures))


def _usable_first(par: Parametrisation, data: FitData, us: list[np.ndarray], costs: np.ndarray,
                  n_dims: int, contact_margin: float | None) -> np.ndarray:
    """``costs`` with ``USABLE_PENALTY`` added where the local fit could not start: more than
    ``MAX_LEFT_OUT_FRACTION`` of the points outside the model's domain (contact loss, which the
    scan simulates but the local fit leaves out), or no more velocity points in it than the
    searched coordinates. Such a candidate can explain the data in contact loss alone, with
    nothing left for the local fit."""
    groups = VelocityGroups(data.velocity)
    n = len(data.amplitude) + len(data.velocity)
    out = np.array(costs, float)
    for k, u in enumerate(us):
        p = par.motor(u)
        n_amp = amplitude_selection(p, data)[0].size
        n_vel = velocity_selection(p, data, groups, contact_margin)[0].size
        if n_vel <= n_dims or n - n_amp - n_vel > MAX_LEFT_OUT_FRACTION * n:
            out[k] += USABLE_PENALTY
    return out


def global_search(par: Parametrisation, data: FitData, u0: np.ndarray, free: np.ndarray,
                  opts: Any, spc: int, passes: list[dict], client: Client | None = None) -> np.ndarray:
    """Best candidate of the scan and multi-start (module docstring), as coordinates ``u``
    (foot gain profiled); ``u0`` (the nominal motor) is always a candidate. ``opts``:
    :class:`labrig.fit.procedure.FitOptions` (``search_points``, ``search_starts``,
    ``search_refine_nfev``, ``search_seed``, ...)."""
    dims = np.array([j for j in np.flatnonzero(free) if par.table[j].search], dtype=int)
    if dims.size == 0 or len(data.velocity) == 0:
        return _profile_foot_gain(par, data, u0)
    lo_b, hi_b = par.bounds()
    # gamma, when searched, is profiled per candidate (item 2), so the Sobol set covers the rest
    rounds = LATERAL_ROUNDS if "gamma" in par.names and par.index("gamma") in dims else 0
    sobol = dims[dims != par.index("gamma")] if rounds else dims
    cands = [u0.copy()]
    if sobol.size:
        sampler = qmc.Sobol(d=sobol.size, scramble=True, seed=opts.search_seed)
        n1 = 2 ** int(math.ceil(math.log2(max(2, opts.search_points))))
        for s in sampler.random(n1):
            u = u0.copy()
            u[sobol] = lo_b[sobol] + (hi_b[sobol] - lo_b[sobol]) * s
            cands.append(u)
    progress.stage("scan", f"{len(cands)} candidates")
    # the errors in variables at the nominal motor's slopes (module docstring, item 3)
    tol = scan_tolerance_m_s(data, nominal_slopes(
        par, data, u0, int(opts.search_settle_cycles), int(opts.search_measure_cycles), spc,
        client))
    costs, profiled = _evaluate(par, data, cands, opts, spc, client, rounds, tol)
    n_eval = len(cands)
    costs = _usable_first(par, data, profiled, costs, dims.size, opts.contact_margin)
    # multi-start: short local fits from the best distinct candidates by the tempered cost
    order = np.argsort(costs[:, 0])
    starts: list[np.ndarray] = []
    span = hi_b[dims] - lo_b[dims]
    for k in order:
        if len(starts) >= opts.search_starts:
            break
        if all(np.max(np.abs(profiled[k][dims] - s[dims]) / span) > 0.05 for s in starts):
            starts.append(profiled[k])
    progress.stage("starts", f"{len(starts)} short local fits")
    ends = _refine_all(par, data, starts, dims, opts, spc, client)
    c2, p2 = _evaluate(par, data, ends, opts, spc, client, rounds, tol)
    c2 = _usable_first(par, data, p2, c2, dims.size, opts.contact_margin)
    costs = np.concatenate([costs, c2])
    profiled += p2
    # the winner: the tempered cost's, unless the likelihood rejects it against the best
    # candidate by the statistical cost (-2 ln L ratio above chi2(0.999) for the searched dims)
    k = int(np.argmin(costs[:, 0]))
    k_stat = int(np.argmin(costs[:, 1]))
    if costs[k, 1] - costs[k_stat, 1] > float(chi2.ppf(1.0 - LIKELIHOOD_REJECT, dims.size)):
        k = k_stat
    passes.append({"pass": "global search", "candidates": n_eval, "starts": len(starts),
                   "best_cost": float(costs[k, 1]), "nominal_cost": float(costs[0, 1]),
                   "start_costs": [float(c) for c in costs[order[:len(starts)], 0]],
                   "end_costs": [float(c) for c in c2[:, 1]],
                   "estimate": par.values(profiled[k]), "dask": client is not None})
    log.info("global search: %d candidates, %d starts, best scan cost %.4g (nominal %.4g) "
             "at %s", n_eval, len(starts), costs[k, 1], costs[0, 1],
             ", ".join(f"{n} {v:.4g}" for n, v in par.values(profiled[k]).items()))
    return profiled[k]
