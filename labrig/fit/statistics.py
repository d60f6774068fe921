"""Statistics at the optimum: chi-squared, degrees of freedom, covariances, physical errors.

Covariance ``(J^T J)^-1`` from a central-difference Jacobian, times the reduced chi-squared
when that exceeds 1; once with only the free coordinates (conditional on the held ones) and once
with all of them free. Velocity points whose preload lies within 3 reading sigmas of the contact
boundary stay in the estimate but not in the covariance: ``v(F0)`` has a kink where the contact
opens, the likelihood has a corner there, and its curvature is no measure of the uncertainty
(with them the k3 error came out ~1 % against deviations of ~5 %).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.stats import chi2 as chi2_dist

from labrig.fit.model import Parametrisation
from labrig.fit.problem import Problem

#: what :func:`statistics` returns (chi2, dof, covariances, the Jacobian, ...)
Statistics = dict[str, Any]

__all__ = ["covariance", "statistics", "physical_errors", "secant_widened", "Statistics"]


def covariance(jac: np.ndarray, n_par: int) -> np.ndarray:
    """``(J^T J)^-1`` by SVD; parameters with a component in a (numerically) singular direction
    get infinite variance (and NaN covariances)."""
    if jac.size == 0 or n_par == 0:
        return np.diag(np.full(n_par, np.inf))
    _, s, vt = np.linalg.svd(jac, full_matrices=False)
    tol = max(jac.shape) * np.finfo(float).eps * (s[0] if s.size else 0.0) * 1e3
    good = s > max(tol, 1e-12)
    v_good = vt[good]
    cov = (v_good.T / s[good] ** 2) @ v_good
    if (~good).any() or s.size < n_par:
        v_bad = vt[~good]
        singular = np.any(np.abs(v_bad) > 1e-6, axis=0) if v_bad.size else np.zeros(n_par, bool)
        if s.size < n_par:  # fewer residuals than parameters
            singular[:] = True
        for j in np.flatnonzero(singular):
            cov[j, :] = cov[:, j] = np.nan
            cov[j, j] = np.inf
    return cov


def statistics(par: Parametrisation, problem: Problem, x, free: np.ndarray,
               band_sigma: float = 3.0, considered: np.ndarray | None = None) -> Statistics:
    """chi2, dof, p-value and the covariances of the coordinates: ``cov_cond`` with only
    ``free`` fitted, ``cov_all`` with every ``considered`` coordinate free (default all; the
    model ladder's terms not kept are not; scaled by chi2/dof when > 1). Coordinates outside
    ``considered`` get infinite variance in ``cov_all`` (``held`` rows zero: they are never
    fitted)."""
    r = problem.residual(x)
    considered = np.ones(par.n, bool) if considered is None else np.asarray(considered, bool)
    cons = np.flatnonzero(considered | free)
    jac = np.zeros((r.size, par.n))
    jac_f = np.zeros((r.size, par.n))  # for the errors (Problem.jacobian's ``floored``)
    jac[:, cons], jac_f[:, cons] = problem.jacobians(x, phys=cons, central=True)
    n_data = int(r.size)
    n_free = int(free.sum())
    dof = n_data - n_free
    chi2 = float(r @ r)
    red = chi2 / dof if dof > 0 else math.nan
    scale = red if (math.isfinite(red) and red > 1.0) else 1.0
    keep = np.ones(r.size, bool)
    keep[problem.n_amp + problem.near_boundary(x, band_sigma)] = False
    jk = jac_f[keep]
    cov_all = np.full((par.n, par.n), np.nan)
    # "all free" is every fit parameter: a held row (never fitted) stays known, not infinite
    np.fill_diagonal(cov_all, [0.0 if q.role == "held" else np.inf for q in par.table])
    cov_all[np.ix_(cons, cons)] = covariance(jk[:, cons], cons.size)
    cols = np.flatnonzero(free)
    cov_cond = np.zeros((par.n, par.n))
    cov_cond[np.ix_(cols, cols)] = covariance(jk[:, cols], cols.size)
    p_value = float(chi2_dist.sf(chi2, dof)) if dof > 0 else math.nan
    return dict(n_data=n_data, n_free=n_free, dof=dof, chi2=chi2, red=red, p_value=p_value,
                scaled=scale > 1.0, cov_all=cov_all * scale, cov_cond=cov_cond * scale,
                jac=jac, parts=problem.chi2_parts(x))


def physical_errors(par: Parametrisation, u, cov_u: np.ndarray, names: list[str]
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Errors, correlations and covariance of the reported parameters (units of each) from the
    covariance of ``u`` (delta method); a parameter touching an infinite-variance coordinate
    gets an infinite error."""
    tmat = par.physical_jacobian(u, tuple(names))
    inf = ~np.isfinite(np.diag(cov_u))
    cov_p = tmat @ np.where(np.isfinite(cov_u), cov_u, 0.0) @ tmat.T
    touch = (np.abs(tmat[:, inf]) > 0).any(axis=1) if inf.any() else np.zeros(len(names), bool)
    sig = np.sqrt(np.clip(np.diag(cov_p), 0, None))
    sig[touch] = np.inf
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov_p / np.outer(sig, sig)
    bad = touch | (sig == 0)
    corr[bad, :] = np.nan
    corr[:, bad] = np.nan
    np.fill_diagonal(corr, 1.0)
    cov_p[touch, :] = np.nan
    cov_p[:, touch] = np.nan
    return sig, corr, cov_p


#: the secant check's probes, in standard errors either side (:func:`secant_widened`)
SECANT_SIGMAS = 2.0
#: the most a secant widens an error
SECANT_MAX_FACTOR = 10.0


def secant_widened(problem: Problem, x, free: np.ndarray, st: Statistics,
                   start: np.ndarray | None = None) -> tuple[Statistics, np.ndarray]:
    """The errors of the free coordinates checked against the chi-squared itself: each is
    moved ``SECANT_SIGMAS`` standard errors either way, the others along with it by their
    linear regression on it (``cov[:, k] / sigma_k``: the linear profile), and chi-squared is
    computed there. A quadratic chi-squared rises by ``SECANT_SIGMAS**2`` (over the reduced
    chi-squared when the covariance is scaled); where it rises by less, the model is flatter
    than its Jacobian says (a valley the linearisation misses, or a Jacobian from jittery
    trajectories) and the coordinate's error is widened to where the secant rises by 1,
    ``sigma sqrt(expected / rise)`` (at most ``SECANT_MAX_FACTOR`` times), correlations kept.
    ``start``: the local passes' start (the global stage's winner), a secant too: a start
    ``delta`` away whose chi-squared is only ``rise`` above widens each error to at least
    ``|delta| / sqrt(max(rise, 1))`` (the error a quadratic through both points would give).
    Returns the statistics with the widened covariances and the factor per free coordinate."""
    cols = np.flatnonzero(free)
    cov = st["cov_cond"][np.ix_(cols, cols)]
    factors = np.ones(cols.size)
    r0 = problem.residual(x)
    c0 = float(r0 @ r0)
    lo, hi = problem.bounds()
    scale = st["red"] if st["scaled"] else 1.0
    expected = SECANT_SIGMAS ** 2 / scale
    for k in range(cols.size):
        sk = math.sqrt(cov[k, k]) if cov[k, k] > 0 else 0.0
        if not (math.isfinite(sk) and sk > 0):
            continue
        # a coordinate in a singular direction (NaN covariances, labrig.fit.statistics.
        # covariance) has no regression on this one: held
        d = np.where(np.isfinite(cov[:, k]), cov[:, k], 0.0) / sk
        for t in (-SECANT_SIGMAS, SECANT_SIGMAS):
            xt = np.asarray(x, float) + t * d
            if np.any(xt < lo) or np.any(xt > hi):
                continue
            rt = problem.residual(xt)
            rise = float(rt @ rt) - c0
            f = math.sqrt(expected / max(rise, expected / SECANT_MAX_FACTOR ** 2))
            factors[k] = max(factors[k], min(f, SECANT_MAX_FACTOR))
    if start is not None:
        xs = np.asarray(start, float)
        rs = problem.residual(xs)
        rise = (float(rs @ rs) - c0) * scale ** -1
        delta = np.abs(xs - np.asarray(x, float))
        sig = np.sqrt(np.clip(np.diag(cov), 0, None))
        with np.errstate(invalid="ignore", divide="ignore"):
            fs = np.where(sig > 0, delta / math.sqrt(max(rise, 1.0)) / sig, 1.0)
        factors = np.maximum(factors, np.minimum(np.nan_to_num(fs, nan=1.0), SECANT_MAX_FACTOR))
    if np.all(factors == 1.0):
        return st, factors
    out = dict(st)
    for key in ("cov_cond", "cov_all"):
        c = np.array(st[key], float, copy=True)
        with np.errstate(invalid="ignore"):
            c[cols, :] *= factors[:, None]
            c[:, cols] *= factors[None, :]
        out[key] = c
    return out, factors
