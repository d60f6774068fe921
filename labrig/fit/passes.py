"""Local optimisation passes (``scipy.optimize.least_squares``, trust region reflective).

Each pass holds the data selection fixed (:mod:`labrig.fit.problem`); after it the selection
is made again at the new estimate. Passes repeat until the selection no longer changes and the
estimate moved less than 0.2 sigma (after the soft-L1 first pass: until the plain least
squares' Gauss-Newton step from its end is below 0.1 sigma). If the selection comes back to
an earlier one (a point on the contact boundary flips in and out) or the passes run out, the
pass with the lowest chi-squared per point is kept. The first pass may use a soft-L1 loss
(points the start misjudges should not drag it), later passes plain least squares.

The optimiser can stall where the time-domain model is rough in the parameters (its trust
region shrinks on steps whose predicted reduction the model's jitter hides). :func:`settle`
checks the end: the Gauss-Newton step from it, with the central-difference Jacobian of the
statistics, is taken (halved up to twice) while it lowers chi-squared and moves more than
``SETTLE_SIGMA`` standard errors; what it still moves at the end is reported, and a fit that
does not settle calls no parameter identified (:func:`labrig.fit.procedure.fit_data`).
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from labrig.fit import progress
from labrig.fit.data import FitData
from labrig.fit.model import Parametrisation, SimSettings, VelocityGroups
from labrig.fit.problem import Problem, amplitude_selection, velocity_selection

__all__ = ["run_passes", "settle", "gauss_newton_step"]

log = logging.getLogger("labrig.fit")

#: after a soft-L1 pass: no least-squares pass when its Gauss-Newton step, at the new start
#: with its effective errors, is below this many standard errors in every coordinate
ROBUST_SETTLED_SIGMA = 0.1


#: an end from which the Gauss-Newton step moves more than this many standard errors (in any
#: free coordinate) is not an optimum (:func:`settle`)
SETTLE_SIGMA = 1.0
#: Gauss-Newton steps :func:`settle` takes at most
SETTLE_STEPS = 3


def gauss_newton_step(jac: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Gauss-Newton step ``-J^+ r`` and the standard errors ``sqrt(diag (J^T J)^+)`` of
    the coordinates (``jac``: d residual / d coordinate, one column per free coordinate)."""
    return -np.linalg.lstsq(jac, r, rcond=None)[0], standard_errors(jac)


def standard_errors(jac: np.ndarray) -> np.ndarray:
    """``sqrt(diag (J^T J)^+)``: the coordinates' standard errors of a whitened residual's
    Jacobian ``jac`` (one column per free coordinate)."""
    return np.sqrt(np.clip(np.diag(np.linalg.pinv(jac.T @ jac)), 0, None))


def _in_sigma(step: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.nan_to_num(np.abs(step) / np.where(sigma > 0, sigma, np.inf))


def settle(problem: Problem, x: np.ndarray, jac: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                      bool]:
    """Gauss-Newton steps from the passes' end ``x`` (module docstring); ``jac``: the free
    coordinates' Jacobian at ``x``. Returns (x, what the last step would still move in
    standard errors per free coordinate, whether ``x`` changed)."""
    lo, hi = problem.bounds()
    r = problem.residual(x)
    chi2 = float(r @ r)
    moved = False
    for k in range(SETTLE_STEPS + 1):
        try:
            step, sigma = gauss_newton_step(jac, r)
        except np.linalg.LinAlgError:
            return x, np.full(x.size, np.inf), moved
        size = _in_sigma(np.clip(x + step, lo, hi) - x, sigma)
        if size.max(initial=0.0) <= SETTLE_SIGMA or k == SETTLE_STEPS:
            return x, size, moved
        for t in (1.0, 0.5, 0.25):
            xn = np.clip(x + t * step, lo, hi)
            rn = problem.residual(xn)
            if float(rn @ rn) < chi2 - 1e-3:
                break
        else:  # the linear step does not hold: what it predicts is the model's jitter
            return x, size, moved
        log.info("fit settle: Gauss-Newton step %d (x %.2g) moves %.3g sigma, chi2 %.4g -> "
                 "%.4g", k + 1, t, float(size.max()) * t, chi2, float(rn @ rn))
        x, r, chi2, moved = xn, rn, float(rn @ rn), True
        jac = problem.jacobian(x, central=True)
    return x, size, moved


def _linear_step_sigma(problem: Problem) -> float:
    """Largest Gauss-Newton step of the plain least squares at ``problem.x0`` (clipped to the
    bounds), in standard errors: what a least-squares pass from there would still move. The
    Jacobian's motors are those of the soft-L1 pass's last Jacobian, so the simulations are
    mostly the velocity cache's (:class:`labrig.fit.model.VelocityGroups`)."""
    x0 = problem.x0
    if problem.n_amp + problem.n_vel <= x0.size:
        return float("inf")
    lo, hi = problem.bounds()
    try:
        step, sigma = gauss_newton_step(problem.jacobian(x0), problem.residual(x0))
    except np.linalg.LinAlgError:
        return float("inf")
    return float(_in_sigma(np.clip(x0 + step, lo, hi) - x0, sigma).max(initial=0.0))


def run_passes(par: Parametrisation, data: FitData, groups: VelocityGroups, u: np.ndarray,
               free: np.ndarray, opts: Any, spc: int, passes: list[dict],
               robust_first: bool) -> tuple[np.ndarray, np.ndarray, Problem, dict, dict]:
    """Passes over the ``free`` coordinates from ``u``; returns (u, x, problem, amplitude
    reasons, velocity reasons). ``opts``: :class:`labrig.fit.procedure.FitOptions`."""
    idx = np.flatnonzero(free)
    seen: list[tuple] = []
    done: list[tuple] = []  # ((robust, chi2 per point), u, x, problem, reasons...)
    converged = robust = False
    for k in range(opts.max_passes + 1):
        p = par.motor(u)
        settings = SimSettings(groups.settle_cycles(p, opts.settle_factor) if len(groups) else (),
                               opts.measure_cycles, spc)
        amp_rows, amp_reasons = amplitude_selection(p, data)
        used, vel_reasons = velocity_selection(p, data, groups, opts.contact_margin)
        if amp_rows.size + used.size == 0:
            raise ValueError("no data point is usable: every amplitude and velocity point is "
                             "in the separated-contact regime at the current estimate")
        selection = (tuple(amp_rows), tuple(used))
        settled = converged and bool(seen) and selection == seen[-1] and not robust
        if not settled and (selection in seen[:-1] or k == opts.max_passes):
            log.info("fit passes: the selection did not settle (%s); keeping the best pass",
                     "it came back to an earlier one" if k < opts.max_passes else "out of passes")
            plain = [d for d in done if not d[0][0]] or done  # prefer least-squares passes
            _, u, x, problem, amp_reasons, vel_reasons = min(plain, key=lambda d: d[0])
            return u, x, problem, amp_reasons, vel_reasons
        # the model's unsteadiness at the pass's start: an error of the model, not a reason
        # to leave a point out (labrig.fit.problem.velocity_selection); from the same run as
        # the model at the start and its slopes (not built when the passes end without it)
        problem = Problem(par, data, groups, amp_rows, used, u, idx, settings,
                          unsteadiness=True)
        if robust and seen and selection == seen[-1] and _linear_step_sigma(problem) < \
                ROBUST_SETTLED_SIGMA:
            log.info("fit passes: the least-squares step after the soft-L1 pass is below "
                     "%.2g sigma; no further pass", ROBUST_SETTLED_SIGMA)
            settled = True
        if settled:
            return u, problem.x0, problem, amp_reasons, vel_reasons
        seen.append(selection)
        robust = robust_first and k == 0
        progress.stage("local pass", f"{k + 1}, {amp_rows.size} + {used.size} points")
        lo, hi = problem.bounds()
        res = least_squares(problem.residual, np.clip(problem.x0, lo, hi), jac=problem.jacobian,
                            bounds=(lo, hi), method="trf", x_scale=problem.x_scale(),
                            ftol=2e-4, xtol=1e-5, gtol=1e-10, max_nfev=opts.max_nfev,
                            loss="soft_l1" if robust else "linear", f_scale=3.0)
        u_new = problem.split(res.x)
        try:
            sigma = standard_errors(np.asarray(res.jac))  # problem.jacobian's dense array
        except np.linalg.LinAlgError:
            sigma = np.full(idx.size, np.inf)
        max_move = float(_in_sigma(u_new[idx] - u[idx], sigma).max(initial=0.0))
        converged = max_move < 0.2
        u = u_new
        r = problem.residual(res.x)
        n_pts = max(1, problem.n_amp + problem.n_vel)
        done.append(((robust, float(r @ r) / n_pts), u.copy(), res.x.copy(), problem,
                     amp_reasons, vel_reasons))
        passes.append({"pass": len([q for q in passes if isinstance(q["pass"], int)]) + 1,
                       "free": [par.names[j] for j in idx], "loss": "soft_l1" if robust
                       else "linear", "nfev": int(res.nfev), "njev": int(res.njev or 0),
                       "cost": float(res.cost), "status": int(res.status),
                       "n_amplitude": int(amp_rows.size), "n_velocity": int(used.size),
                       "max_move_sigma": max_move, "estimate": par.values(u)})
        log.info("fit pass %d: cost %.4g, %d evaluations, %d + %d points, moved %.3g sigma "
                 "(%s); %s", passes[-1]["pass"], res.cost, res.nfev, amp_rows.size, used.size,
                 max_move, res.message,
                 ", ".join(f"{n} {v:.4g}" for n, v in par.values(u).items()))
    raise AssertionError("unreachable")
