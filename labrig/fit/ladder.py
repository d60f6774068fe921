"""The model ladder: the terms a real bench adds, each kept only when the data demand it.

The base model fits k3, the foot gain, mu, gamma (and eps_c where identified). The ``term`` rows
of :data:`labrig.fit.parameters.PARAMETERS` (rail friction, its part proportional to preload,
the Hertzian preload exponent of the contact stiffness, stack mismatch, tilt; physical basis
in ``docs/physics.md``, terms a real bench adds) are held at the nominal motor's values. Forward
selection, one term per step:

1. screen: at the current optimum, the linearised chi-squared reduction of freeing each
   remaining term, ``(r . c_perp)^2 / |c_perp|^2`` (``r`` the whitened residuals, ``c_perp``
   the term's Jacobian column with its projection on the free columns removed; zero when the
   step would leave the term's bounds), one velocity evaluation per term;
2. refit: the term with the largest predicted reduction is freed and the local passes run
   from the current optimum;
3. criterion: the Bayesian information criterion ``BIC = chi2 + k ln n`` (``k`` free
   parameters, ``n`` points; chi-squared with the stated measurement errors, i.e. -2 ln L up
   to a constant). The term is kept when ``BIC`` falls by at least
   ``FitOptions.ladder_min_delta_bic`` (2: positive evidence on Kass and Raftery's scale);
   otherwise the ladder stops. No quasi-likelihood rescaling by the base model's reduced
   chi-squared: a base model that misses the data because it lacks a term would hide that
   term behind its own misfit.

Why BIC and not the likelihood-ratio test or AIC: the question is which physical terms the
bench has (model identification), not the best predictor; BIC is consistent for that (the
chance of keeping a term the bench does not have goes to 0 as points are added), where AIC
keeps a spurious term with a fixed probability (~16 % per term); the likelihood-ratio test
needs a significance level per step and its chi-squared law fails for a term at its bound
(rail friction >= 0, half a chi-squared with one degree of freedom).
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
from dataclasses import asdict, dataclass
from typing import Any, TypedDict

import numpy as np

from labrig.fit import progress
from labrig.fit.data import FitData
from labrig.fit.model import Parametrisation, VelocityGroups
from labrig.fit.passes import run_passes
from labrig.fit.problem import Problem
from labrig.fit.statistics import covariance

__all__ = ["LadderStep", "run_ladder", "bic", "held_term_covariances", "held_row_probes",
           "probe_errors"]

log = logging.getLogger("labrig.fit")

#: local passes and evaluations per pass of a ladder step (it starts at the optimum below it)
LADDER_PASSES = 2
LADDER_NFEV = 15
#: Gauss-Newton iterations of a held row's probe (:func:`held_row_probes`), the Jacobian frozen
PROBE_ITERATIONS = 2


class HeldProbe(TypedDict):
    """A held row's probe (:func:`held_row_probes`): the row, the coordinates at the probe's
    optimum, and its chi-squared minus the optimum's."""
    row: int
    u: np.ndarray
    delta_chi2: float


@dataclass(frozen=True)
class LadderStep:
    """One rung: ``term`` freed (``"base"`` for the base model), chi-squared, points and free
    parameters of its fit, ``bic`` (module docstring), ``delta_bic`` against the model kept
    before it, ``predicted_delta_chi2`` from the screen, whether it was ``kept``, a ``note``."""

    term: str
    chi2: float
    n_data: int
    n_free: int
    bic: float
    delta_bic: float
    predicted_delta_chi2: float
    kept: bool
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def bic(chi2: float, n_data: int, n_free: int) -> float:
    """``chi2 + n_free ln n_data`` (module docstring, item 3)."""
    return chi2 + n_free * math.log(max(n_data, 1))


def _screen(par: Parametrisation, problem: Problem, x: np.ndarray, terms: list[int],
            jac_free: np.ndarray | None = None, held: tuple[int, ...] | list[int] = ()
            ) -> tuple[dict[int, float], np.ndarray | None, np.ndarray | None]:
    """Linearised chi-squared reduction of freeing each term (module docstring, item 1), and
    the Jacobians it used (free columns, columns of ``terms`` then of ``held``: the ``held``
    rows, in the same batched run, for :func:`held_term_covariances`); ``jac_free``: the free
    columns' Jacobian at ``x`` if already at hand (the statistics')."""
    if not (terms or held) or problem.n_amp + problem.n_vel == 0:
        return {}, None, None
    r = problem.residual(x)
    cols = problem.jacobian(x, phys=np.array(list(terms) + list(held), dtype=int))
    if jac_free is not None:
        jf = jac_free
    else:
        jf = problem.jacobian(x) if problem.idx.size else np.zeros((r.size, 0))
    u = problem.split(x)
    lo, hi = par.bounds()
    out: dict[int, float] = {}
    for c, j in enumerate(terms):
        col = cols[:, c]
        if jf.shape[1]:
            coef, *_ = np.linalg.lstsq(jf, col, rcond=None)
            col = col - jf @ coef
        den = float(col @ col)
        if not (den > 0 and math.isfinite(den)):
            out[j] = 0.0
            continue
        step = -float(col @ r) / den  # r + col * step minimal
        at_lo, at_hi = u[j] <= lo[j] + 1e-12, u[j] >= hi[j] - 1e-12
        if (at_lo and step < 0) or (at_hi and step > 0):
            out[j] = 0.0
        else:
            out[j] = float((col @ r) ** 2 / den)
    return out, jf, cols


def held_term_covariances(par: Parametrisation, free: np.ndarray, terms: list[int],
                          jac_free: np.ndarray, jac_terms: np.ndarray, chi2: float
                          ) -> dict[int, np.ndarray]:
    """Per held coordinate ``j`` (a ladder term left out, or a ``held`` row such as the
    drive-end mass): the covariance of the coordinates (``par.n`` square; the free ones and
    ``j``) had ``j`` been freed as well, from the Jacobians at the optimum (``jac_terms``: one
    column per entry of ``terms``; scaled by the reduced chi-squared when above 1). A term the
    data do not demand, or a mass the bench does not measure, is not thereby known: a parameter
    whose error grows past its limit with it free cannot be told from it
    (:func:`labrig.fit.procedure.fit_data`'s verdicts)."""
    idx = [int(i) for i in np.flatnonzero(free)]
    n, k = jac_free.shape[0], len(idx) + 1
    scale = max(1.0, chi2 / (n - k)) if n > k else 1.0
    out = {}
    for c, j in enumerate(terms):
        cov = np.zeros((par.n, par.n))
        cols = np.array(idx + [int(j)], dtype=int)
        cov[np.ix_(cols, cols)] = covariance(np.column_stack([jac_free, jac_terms[:, c]]),
                                             len(cols)) * scale
        out[j] = cov
    return out


def run_ladder(par: Parametrisation, data: FitData, groups: VelocityGroups, u: np.ndarray,
               free: np.ndarray, opts: Any, spc: int, passes: list[dict], fitted: tuple,
               jac_free: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, tuple, list[LadderStep], dict[int, np.ndarray]]:
    """Forward selection over the term rows (module docstring) from the base fit ``fitted``
    = (x, problem, amplitude reasons, velocity reasons) at ``u`` with ``free``. Returns (u,
    free, fitted, steps) of the model kept. ``opts``: :class:`labrig.fit.procedure.FitOptions`
    (``terms``, ``ladder_min_delta_bic``); ``jac_free``: the base fit's Jacobian of the free
    coordinates at its optimum, if at hand (spares the first screen recomputing it). Also
    returns, per term left out, :func:`held_term_covariances` at the kept model's optimum (from
    the last screen, which was made there)."""
    x, problem = fitted[0], fitted[1]
    chi2 = problem.chi2(x)
    n = problem.n_amp + problem.n_vel
    k = int(free.sum())
    dof = n - k
    current = bic(chi2, n, k)
    steps = [LadderStep("base", chi2, n, k, current, 0.0, math.nan, True,
                        "" if dof > 0 else "no degrees of freedom")]
    names = par.names
    wanted = opts.terms if opts.terms is not None else tuple(
        q.name for q in par.table if q.role == "term")
    remaining = [names.index(t) for t in wanted if t in names and not free[names.index(t)]]
    # held rows (not ladder steps): their columns come with each screen's batched run
    held_rows = [j for j, q in enumerate(par.table) if q.role == "held" and not free[j]]
    # a rung starts at the optimum below it: fewer passes and evaluations than the base fit
    step_opts = dataclasses.replace(opts, max_passes=min(opts.max_passes, LADDER_PASSES),
                                    max_nfev=min(opts.max_nfev, LADDER_NFEV))
    log.info("model ladder: base chi2 %.4g, %d points, %d free, BIC %.4g", chi2, n, k, current)
    last: tuple | None = None  # the last screen (made at the kept model's optimum)
    while remaining:
        predicted, jf, jt = _screen(par, problem, x, remaining, jac_free, held_rows)
        jac_free = None  # valid at the base optimum only
        last = (list(remaining) + held_rows, jf, jt, problem.chi2(x))
        best = max(remaining, key=lambda j: predicted.get(j, 0.0))
        gain = predicted.get(best, 0.0)
        threshold = math.log(max(n, 1)) + opts.ladder_min_delta_bic
        if gain < threshold:
            for j in remaining:
                steps.append(LadderStep(names[j], math.nan, n, k + 1, math.nan, math.nan,
                                        predicted.get(j, 0.0), False,
                                        f"screened out: predicted chi2 reduction "
                                        f"{predicted.get(j, 0.0):.3g} < {threshold:.3g}"))
            log.info("model ladder: no remaining term predicts a chi2 reduction of %.3g",
                     threshold)
            break
        progress.stage("ladder", f"+ {names[best]}")
        trial = free.copy()
        trial[best] = True
        u2, x2, prob2, ar2, vr2 = run_passes(par, data, groups, u, trial, step_opts, spc,
                                             passes, robust_first=False)
        chi2_2 = prob2.chi2(x2)
        n2 = prob2.n_amp + prob2.n_vel
        b2 = bic(chi2_2, n2, k + 1)
        delta = b2 - current
        kept = delta <= -opts.ladder_min_delta_bic
        note = "" if n2 == n else f"{n2} points used (base step {n})"
        steps.append(LadderStep(names[best], chi2_2, n2, k + 1, b2, delta, gain, kept, note))
        log.info("model ladder: %s free: chi2 %.4g, BIC %.4g (delta %+.3g, predicted chi2 "
                 "reduction %.3g): %s", names[best], chi2_2, b2, delta, gain,
                 "kept" if kept else "not kept")
        remaining.remove(best)
        if not kept:
            for j in remaining:
                steps.append(LadderStep(names[j], math.nan, n, k + 1, math.nan, math.nan,
                                        predicted.get(j, 0.0), False,
                                        "not tried: the ladder stopped at the step before"))
            break
        u, free, k, current, n = u2, trial, k + 1, b2, n2
        x, problem = x2, prob2
        fitted = (x2, prob2, ar2, vr2)
        last = None
    if last is None and held_rows:  # every term kept: the held rows' columns at the optimum
        _, jf, jt = _screen(par, problem, x, [], None, held_rows)
        last = (held_rows, jf, jt, problem.chi2(x))
    held = {}
    if last is not None and last[1] is not None and last[2] is not None:
        held = held_term_covariances(par, free, last[0], last[1], last[2], last[3])
    return u, free, fitted, steps, held


def _probe_values(par: Parametrisation, j: int, u_held: float) -> list[float]:
    """Coordinates at which held row ``j`` (held at ``u_held``) is probed: each bound that
    differs from it, and the midpoint between the two (geometric for a log row)."""
    lo, hi = par.bounds()
    out = []
    for b in (lo[j], hi[j]):
        if abs(b - u_held) > 1e-9:
            out += [0.5 * (b + u_held), float(b)]
    return out


def held_row_probes(par: Parametrisation, problem: Problem, x: np.ndarray,
                    jac_free: np.ndarray, free: np.ndarray) -> list[HeldProbe]:
    """Each ``held`` row (the drive-end mass) moved to the probes of :func:`_probe_values` with
    the free coordinates refitted, by Gauss-Newton steps with the optimum's Jacobian
    ``jac_free`` frozen (selection and effective errors held). A secant where
    :func:`held_term_covariances` takes the tangent: the model is far from linear in the mass
    (the foot's free mode moves through the drive band), and a better optimum can lie a factor
    3 away while the tangent says the data fix the mass to a few per cent. Returns per probe
    ``{"row": j, "u": coordinates at the probe's optimum, "delta_chi2": its chi-squared minus
    the optimum's}``."""
    held_rows = [j for j, q in enumerate(par.table) if q.role == "held" and not free[j]]
    if not held_rows or problem.n_amp + problem.n_vel == 0 or jac_free.shape[1] == 0:
        return []
    r0 = problem.residual(x)
    chi0 = float(r0 @ r0)
    lo, hi = problem.bounds()
    out: list[HeldProbe] = []
    for j in held_rows:
        for uj in _probe_values(par, j, float(problem.u_base[j])):
            q = copy.copy(problem)
            q.u_base = problem.u_base.copy()
            q.u_base[j] = uj
            q._cache = None
            xb = np.asarray(x, float).copy()
            r = q.residual(xb)
            c = float(r @ r)
            for _ in range(PROBE_ITERATIONS):
                xn = np.clip(xb - np.linalg.lstsq(jac_free, r, rcond=None)[0], lo, hi)
                rn = q.residual(xn)
                cn = float(rn @ rn)
                if not cn < c:
                    break
                gain = c - cn
                xb, r, c = xn, rn, cn
                if gain < 0.1:
                    break
            out.append({"row": j, "u": q.split(xb), "delta_chi2": c - chi0})
            log.info("held %s probed at %.4g %s: chi2 %+.3g against the optimum",
                     par.names[j], par.values(q.split(xb))[par.names[j]], par.table[j].unit,
                     c - chi0)
    return out


def probe_errors(par: Parametrisation, u: np.ndarray, sigma: np.ndarray, names: list[str],
                 probes: list[HeldProbe]) -> dict[int, np.ndarray]:
    """Per held row: the errors of ``names`` (``sigma`` at the optimum ``u``) widened by its
    probes, ``sqrt(sigma^2 + delta^2 / max(delta_chi2, 1))`` with ``delta`` the parameter's
    shift to the probe's optimum (the largest over the row's probes). For a model linear in the
    row this is exactly the error with the row free (``delta / sqrt(delta_chi2)`` is the shift
    per standard error of the row); a probe the data cannot tell from the optimum
    (``delta_chi2 <= 1``, or below 0: a better optimum) widens each error to at least its
    shift."""
    at = par.values(u)
    out: dict[int, np.ndarray] = {}
    for pr in probes:
        v = par.values(pr["u"])
        delta = np.array([v[n] - at[n] if n in v else 0.0 for n in names])
        wide = np.sqrt(np.asarray(sigma, float) ** 2 + delta ** 2 / max(pr["delta_chi2"], 1.0))
        j = pr["row"]
        out[j] = wide if j not in out else np.maximum(out[j], wide)
    return out
