"""Verdicts: per parameter *identified* or not, and for the whole fit whether it failed.

A parameter is *not identified* when its 1-sigma error exceeds its row's ``max_rel_error``
times its value (:data:`labrig.fit.parameters.PARAMETERS`: 5 % for k3, mu, gamma and the gains,
so an identified value is within 10 % at 2 sigma; 100 % for eps_c), when ``|correlation| >
max_correlation`` with another fitted parameter, or when the data hold no information on it
(singular direction). A fit *fails* (:func:`fit_failures`) with no degrees of freedom, with
most points left out, with a chi-squared the noise does not explain (two-sided p-value
below ``POOR_FIT_P``: reduced chi-squared far above 1 for its degrees of freedom), or when no
fitted parameter is identified; a fit that fails by its chi-squared identifies no parameter
(:func:`misfit_reason`). A reduced chi-squared far *below* 1 is a warning
(:func:`chi2_low_note`: the stated errors are too large), not a failure.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import chi2 as chi2_dist

from labrig.fit.parameters import FitParameter

__all__ = ["parameter_reasons", "fit_failures", "chi2_low_note", "misfit_reason",
           "POOR_FIT_P", "MAX_LEFT_OUT_FRACTION"]

#: two-sided p-value of chi-squared below which the fit fails
POOR_FIT_P = 1e-3
#: a fit that leaves out more than this fraction of the points fails
MAX_LEFT_OUT_FRACTION = 0.5


def parameter_reasons(q: FitParameter, value: float, sigma: float, corr_row: np.ndarray,
                      names: list[str], pool: list[str], max_correlation: float) -> list[str]:
    """Why the parameter ``q`` is not identified (empty: identified)."""
    name = q.name
    reasons = []
    if not math.isfinite(sigma):
        reasons.append("the data hold no information on it (singular direction)")
    elif sigma > q.max_rel_error * abs(value):
        limit = "its value" if q.max_rel_error == 1.0 else f"{100 * q.max_rel_error:g} % of it"
        reasons.append(f"its 1-sigma uncertainty {sigma:.3g} exceeds {limit} ({value:.3g})")
    if q.role != "derived" and math.isfinite(sigma):
        for j, other in enumerate(names):
            if other != name and other in pool and np.isfinite(corr_row[j]) \
                    and abs(corr_row[j]) > max_correlation:
                reasons.append(f"|correlation| {abs(corr_row[j]):.4f} with {other} exceeds "
                               f"{max_correlation:g}")
    return reasons


def chi2_low_note(chi2: float, dof: int) -> str:
    """A warning (not a failure) when chi-squared is far *below* its degrees of freedom
    (two-sided p below ``POOR_FIT_P``): the stated errors are larger than the scatter, so the
    uncertainties are too large (conservative); empty otherwise."""
    if dof <= 0 or not math.isfinite(chi2):
        return ""
    p_lo = float(chi2_dist.cdf(chi2, dof))
    if p_lo >= POOR_FIT_P / 2:
        return ""
    return (f"reduced chi2 = {chi2 / dof:.3g} for {dof} degrees of freedom is far below 1 "
            f"(two-sided p = {2 * p_lo:.2g}): the stated measurement errors are larger than "
            "the scatter about the model, so the uncertainties are overstated (conservative)")


def misfit_reason(chi2: float, dof: int) -> str:
    """Why no parameter is identified when chi-squared rejects the model (two-sided p below
    ``POOR_FIT_P``, far *above* its degrees of freedom); empty otherwise. The covariance scaled
    by the reduced chi-squared still assumes the model is right: a systematic misfit biases the
    values by more than any error it gives (docs/fitting.md, what the errors mean)."""
    if _rejecting_p(chi2, dof) is None:
        return ""
    return (f"the model does not describe the data (reduced chi2 {chi2 / dof:.3g}): its error "
            "does not cover the misfit")


def _rejecting_p(chi2: float, dof: int) -> float | None:
    """The upper-tail p-value of ``chi2`` when it rejects the model (below ``POOR_FIT_P / 2``,
    the two-sided test's upper half), else None (also without degrees of freedom)."""
    if dof <= 0:
        return None
    p_hi = float(chi2_dist.sf(chi2, dof))
    return p_hi if p_hi < POOR_FIT_P / 2 else None


def fit_failures(chi2: float, dof: int, n_data: int, n_free: int, n_points: int,
                 n_left_out: int, n_contact_loss: int = 0) -> list[str]:
    """Reasons the fit failed (empty: it did not). ``n_contact_loss``: velocity points left out
    for separated contact (named, with the option that uses them, when most points are left
    out)."""
    out = []
    if dof <= 0:
        out.append(f"{n_data} data points for {n_free} parameters: no degrees of freedom")
    elif (p_hi := _rejecting_p(chi2, dof)) is not None:
        out.append(f"reduced chi2 = {chi2 / dof:.3g} for {dof} degrees of freedom is far "
                   f"above 1 (two-sided p = {2 * p_hi:.2g} < {POOR_FIT_P:g}): "
                   "the model does not describe the data within their errors")
    if n_points and n_left_out > MAX_LEFT_OUT_FRACTION * n_points:
        hint = (f"; {n_contact_loss} velocity points are in contact loss, left out by "
                "--contact-margin (FitOptions.contact_margin): without it the fit uses them"
                if n_contact_loss else "")
        out.append(f"{n_left_out} of {n_points} points left out (more than "
                   f"{100 * MAX_LEFT_OUT_FRACTION:g} %){hint}")
    return out
