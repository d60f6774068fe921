"""The design criterion: expected reduction of the targets' variance per second of bench time
(docs/adaptive.md, the criterion).

``F`` is the information matrix of ``x = (ln k3, ln mu)`` at the current estimate (data and
prior); a candidate ``c`` with model Jacobian row ``j_c = dv/dx`` and expected variance
``s_c^2`` adds ``j_c^T j_c / s_c^2``. With ``C = F^-1`` and ``C'`` after the candidate, over the
targets ``T`` not yet reached:

* D: ``gain = ln det C_TT - ln det C'_TT``;
* A: ``gain = sum_t (C_tt - C'_tt) / g_t^2`` (``g_t`` the relative goal);

and the criterion is ``gain / cost_s`` (:func:`labrig.adaptive.loop.bench_cost_s`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["gains", "best_reachable_sigma", "helping_runs"]

def helping_runs(name: str, run_kind: str) -> str:
    """The protocols other than ``run_kind`` whose ``adds_to_fit`` declaration says their runs
    inform ``name``, as a phrase."""
    from labrig.runner.protocol import registered_protocols

    runs = []
    for p, cls in registered_protocols().items():
        adds = cls.adds_to_fit
        if adds is not None and name in adds.informs and p != run_kind:
            runs.append(f"{'an' if p[0] in 'aeiou' else 'a'} {p} run ({adds.why})")
    return " or ".join(runs) if runs else "another kind of run"


def _marginal(info: np.ndarray, idx: list[int]) -> np.ndarray:
    return np.linalg.inv(info)[np.ix_(idx, idx)]


def gains(info: np.ndarray, jac: np.ndarray, sigma: np.ndarray, targets: list[int],
          goals: list[float], kind: str) -> np.ndarray:
    """The gain of each candidate (rows of ``jac``, expected standard errors ``sigma``) on the
    ``targets`` (coordinate indices; ``goals`` their relative goals): ``kind`` ``D`` or
    ``A`` (module docstring)."""
    before = _marginal(info, targets)
    g2 = np.asarray(goals, float) ** 2
    out = np.zeros(len(jac))
    ld0 = float(np.linalg.slogdet(before)[1])
    for c in range(len(jac)):
        j = jac[c]
        if not (np.all(np.isfinite(j)) and math.isfinite(sigma[c]) and sigma[c] > 0):
            continue
        after = _marginal(info + np.outer(j, j) / sigma[c] ** 2, targets)
        if kind == "D":
            out[c] = ld0 - float(np.linalg.slogdet(after)[1])
        else:
            out[c] = float(np.sum((np.diag(before) - np.diag(after)) / g2))
    return np.maximum(out, 0.0)


def best_reachable_sigma(info: np.ndarray, jac: np.ndarray, sigma: np.ndarray,
                         points: int) -> np.ndarray:
    """Per coordinate, the smallest 1-sigma (ln units) that ``points`` more candidate points
    could give: all at the single best candidate for it, or spread evenly over all of them
    (an estimate, not a bound: the information matrix is taken at today's estimate)."""
    ok = np.all(np.isfinite(jac), axis=1) & np.isfinite(sigma) & (sigma > 0)
    jac, sigma = jac[ok], sigma[ok]
    best = np.sqrt(np.diag(np.linalg.inv(info)))
    if len(jac) == 0 or points <= 0:
        return best
    each = [np.outer(j, j) / s ** 2 for j, s in zip(jac, sigma)]
    trials = [info + points * e for e in each] + [info + points * sum(each) / len(each)]
    for f in trials:
        best = np.minimum(best, np.sqrt(np.diag(np.linalg.inv(f))))
    return best
