"""One decision of the adaptive loop: fit the points so far, check the stop rules, choose the
candidate with the largest gain per second of bench time (docs/adaptive.md).

A decision is a deterministic function of the recorded points and the options: the estimate
starts from the last recorded one (warm start; the nominal-start grid scan for the first), and
ties go to the first candidate in the protocol's order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from labrig.adaptive.criterion import best_reachable_sigma, gains, helping_runs
from labrig.adaptive.estimator import (AMPLITUDE_MODEL_REL, VELOCITY_MODEL_REL, VELOCITY_SIGMA_FLOOR_M_S,
                                       Amplitudes,
                                       Estimate, LoopModel, Observations, Settings, repeats)
from labrig.adaptive.options import AdaptiveOptions

__all__ = ["Decision", "decide", "bench_cost_s", "DECISION_COLUMNS"]

#: the columns each adaptive point records about why it was chosen (name -> unit)
DECISION_COLUMNS: dict[str, str] = {
    "adaptive_coarse": "1",            # 1: coarse, 0: by the criterion, 2: exploration
    "criterion_gain": "1",             # the chosen candidate's gain (D: ln det ratio)
    "criterion_per_s": "1/s",          # gain / modelled bench time
    "cost_model_s": "s",               # the bench-time model's cost of the point
    "sigma_rel_k3": "1",               # relative 1-sigma of k3 before the point
    "sigma_rel_mu": "1",               # relative 1-sigma of mu before the point
    "estimate_k3_n_per_m": "N/m",      # the estimate the choice was made at
    "estimate_mu": "1",
    "estimate_gamma": "1",
    "estimate_force_gain_n_per_v": "N/V",
    "bench_time_model_s": "s",         # cumulative modelled bench time after the point
    "point_bench_time_s": "s",         # the point's own time on the bench clock
    "bench_time_s": "s",               # cumulative bench-clock time of the run's points
}

_SHORT = {"k3_n_per_m": "k3", "mu": "mu"}
#: a target the candidates cannot reach with this many more points is not identifiable here
IDENTIFIABLE_POINTS = 100
#: degrees of freedom of the fit before a target is judged (reached or not reachable)
MIN_DEGREES_OF_FREEDOM = 3


def bench_cost_s(keys: np.ndarray, current: float | None, measure_s: float | np.ndarray,
                 change_s: float) -> np.ndarray:
    """Modelled bench time (s) of each candidate: its measurement ``measure_s`` (one for all,
    or one per candidate), plus ``change_s`` where its setting (``keys``: preload or load
    target, drive frequency) differs from the ``current`` one."""
    keys = np.asarray(keys, float)
    change = np.ones(keys.size, bool) if current is None or not math.isfinite(current) \
        else ~np.isclose(keys, current, rtol=0, atol=1e-9)
    return measure_s + change_s * change


@dataclass
class Decision:
    """``choice``: the candidate index (None: stop, ``reason`` says why); ``columns``: the
    decision's record (:data:`DECISION_COLUMNS` but the point's own times); ``estimate``:
    the fit it was made at; ``notes``: targets the candidates cannot reach."""

    choice: int | None
    reason: str
    columns: dict[str, float]
    estimate: Estimate | None
    notes: list[str] = field(default_factory=list)


def _sig_text(est: Estimate) -> str:
    s = est.sigma_rel
    return ", ".join(f"sigma({_SHORT[n]})/{_SHORT[n]} = {100 * s[n]:.2f} %" for n in s)


def at_bound(model: LoopModel, est: Estimate) -> bool:
    """The estimate sits on a bound of the fit's physical range (the data do not locate it)."""
    return bool(np.any(np.isclose(est.x, model.lo, atol=1e-6))
                or np.any(np.isclose(est.x, model.hi, atol=1e-6)))


def _sigma_with(info: np.ndarray, jac: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per coordinate, the 1-sigma (ln) with every candidate's Jacobian row added at its
    information ``weight`` (1/(m/s)^2)."""
    ok = np.all(np.isfinite(jac), axis=1) & np.isfinite(weights)
    f = info + (jac[ok].T * weights[ok]) @ jac[ok]
    return np.sqrt(np.diag(np.linalg.inv(f)))


def min_points(model: LoopModel) -> int:
    """Points before the loop judges a target reached or not reachable: the estimated
    parameters plus :data:`MIN_DEGREES_OF_FREEDOM`."""
    return len(model.NAMES) + MIN_DEGREES_OF_FREEDOM


def candidate_rows(model: LoopModel, x, obs: Observations, candidates: Settings | Amplitudes
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What one more point at each candidate adds, at ``x``: ``(J, s2, c2, k)``, the model's
    Jacobian row (per unit ln), the point's own variance ``s2`` (averaged over repeats), the
    variance ``c2`` shared by the points at one setting (not averaged) and the points ``k``
    at the candidate's setting already. Velocity candidates (:class:`Settings`): ``s2`` the
    run's median stated velocity variance, ``c2`` the model's unsteadiness, the force
    readings' share and :data:`VELOCITY_MODEL_REL` of the model ((m/s)^2); amplitude candidates (:class:`Amplitudes`): ``s2`` the power
    law through the measured errors, ``c2`` :data:`AMPLITUDE_MODEL_REL` of the model (m^2),
    ``J`` 0 where the contact opens at ``x``."""
    if isinstance(candidates, Amplitudes):
        a, jac = model.amplitude_rows(x, candidates)
        # where the contact opens the full-contact model does not hold: no information
        jac = np.where(model.full_contact(x, candidates)[:, None], jac, 0.0)
        s2 = model.amplitude_sigma_m(candidates.frequency_hz, obs.amplitudes) ** 2
        counts: dict[tuple, int] = {}
        for key in obs.amplitudes.keys():
            counts[key] = counts.get(key, 0) + 1
        k = np.array([counts.get(key, 0) for key in candidates.keys()], float)
        return jac, s2, (AMPLITUDE_MODEL_REL * a) ** 2, k
    n = len(candidates)
    sp = np.full(n, float(np.median(obs.sigma_preload_n)) if len(obs.settings) else 0.0)
    sl = np.full(n, float(np.median(obs.sigma_load_n)) if len(obs.settings) else 0.0)
    sig = np.maximum(obs.sigma_m_s, VELOCITY_SIGMA_FLOOR_M_S)
    s2 = np.full(n, float(np.median(sig)) ** 2 if sig.size else VELOCITY_SIGMA_FLOOR_M_S ** 2)
    v, jac, dvdf, dvdl, unsteady = model.linearise(x, candidates)
    shared = unsteady ** 2 + (dvdf * sp) ** 2 + (dvdl * sl) ** 2 + (VELOCITY_MODEL_REL * v) ** 2
    return jac, s2, shared, repeats(candidates, obs.settings)


def decide(opts: AdaptiveOptions, model: LoopModel, obs: Observations, x_warm,
           candidates: Settings | Amplitudes, keys: np.ndarray, current_key: float | None,
           measure_s: float | np.ndarray, change_s: float, n_done: int, bench_time_s: float,
           run_kind: str, measured_keys: np.ndarray | None = None) -> Decision:
    """The next point among ``candidates`` (``keys``: their manual setting for the cost), or
    why the run stops; while the estimate is on a bound of the fit's range, the candidate
    farthest from the ``measured_keys`` (exploration, ``adaptive_coarse = 2``).
    ``x_warm``: the last recorded estimate, the fit's start (None: scan from the nominal);
    ``bench_time_s``: the bench-clock time the run's points took so far; ``run_kind``: the
    protocol, for the not-reachable message."""
    est = model.fit(obs, x_warm)
    names = list(model.NAMES)
    unmet = [t for t, g in opts.targets.items() if est.sigma_rel[t] > g]
    sig = est.sigma_rel
    cols = {"sigma_rel_k3": sig["k3_n_per_m"], "sigma_rel_mu": sig["mu"],
            **{f"estimate_{n}": est.values[n] for n in names},
            "adaptive_coarse": 0.0}
    # too few points for the covariance to say anything (the reduced chi-squared needs a few
    # degrees of freedom; velocity points, which carry every parameter, at least as many):
    # go on with every target
    few = len(obs) < min_points(model) or 0 < len(obs.settings) < min_points(model)
    if not unmet and not few and x_warm is not None:
        # confirmed from the nominal-start scan: the linearisation at the warm estimate's node
        # can claim information a fit from elsewhere does not see (a point at a stick-slip
        # threshold); unconfirmed, the decision is made at the scan's fit
        fresh = model.fit(obs, None)
        if any(fresh.sigma_rel[t] > g for t, g in opts.targets.items()):
            est = fresh
            sig = est.sigma_rel
            unmet = [t for t, g in opts.targets.items() if sig[t] > g]
            cols.update({"sigma_rel_k3": sig["k3_n_per_m"], "sigma_rel_mu": sig["mu"],
                         **{f"estimate_{n}": est.values[n] for n in names}})
    if not unmet and not few:
        return Decision(None, f"targets reached after {n_done} points: {_sig_text(est)}",
                        cols, est)
    bound = at_bound(model, est)
    notes: list[str] = []
    active = list(unmet) if unmet else list(opts.targets)
    if not bound:  # what the candidates can reach, judged at an estimate the data locate
        jac, sv2, shared, k = candidate_rows(model, est.x, obs, candidates)

        def added(m: np.ndarray) -> np.ndarray:
            """Information weight (1/(m/s)^2, 1/m^2) of m more points at each candidate: that
            of the mean of k + m points over that of k (the shared part not averaged)."""
            before = np.where(k > 0, 1.0 / (sv2 / np.maximum(k, 1) + shared), 0.0)
            return np.maximum(1.0 / (sv2 / (k + m) + shared) - before, 1e-300)

        sigma_c = 1.0 / np.sqrt(added(np.ones(len(k))))
        # what more points could reach: all at the best single candidate, or spread evenly
        spread = np.full(len(k), max(1.0, IDENTIFIABLE_POINTS / max(len(k), 1)))
        reach = np.minimum(
            best_reachable_sigma(est.information, jac,
                                 1.0 / np.sqrt(added(np.full(len(k), IDENTIFIABLE_POINTS))
                                               / IDENTIFIABLE_POINTS), IDENTIFIABLE_POINTS),
            _sigma_with(est.information, jac, added(spread)))
        notes = [f"target {_SHORT[t]} = {100 * opts.targets[t]:g} % is not reachable from "
                 f"{run_kind} points: the candidates add ~no information on it (at best "
                 f"{100 * reach[names.index(t)]:.3g} % with {IDENTIFIABLE_POINTS} more "
                 f"points); {helping_runs(t, run_kind)} would help"
                 for t in unmet if reach[names.index(t)] > opts.targets[t]]
        if few:
            notes = []
        else:
            active = [t for t in unmet if reach[names.index(t)] <= opts.targets[t]]
    if n_done >= opts.max_points:
        return Decision(None, f"max points ({opts.max_points}) reached: {_sig_text(est)}",
                        cols, est, notes)
    if not active:
        return Decision(None, "; ".join(notes), cols, est, notes)
    cost = bench_cost_s(keys, current_key, measure_s, change_s)
    affordable = np.ones(len(cost), bool) if opts.budget_s is None else \
        bench_time_s + cost <= opts.budget_s
    if not affordable.any():
        return Decision(None, f"budget {opts.budget_s:g} s of bench time spent "
                        f"({bench_time_s:.1f} s): {_sig_text(est)}", cols, est, notes)
    if bound:
        # the data do not locate the optimum yet: the unmeasured setting farthest from the
        # measured ones, before any judgement of what the candidates can reach
        measured = np.unique(np.asarray([] if measured_keys is None else measured_keys, float))
        far = np.array([np.min(np.abs(measured - k)) if measured.size else 0.0 for k in keys])
        far = np.where(affordable, far, -np.inf)
        choice = int(np.argmax(far))
        cols.update({"adaptive_coarse": 2.0, "criterion_gain": math.nan,
                     "criterion_per_s": math.nan, "cost_model_s": float(cost[choice])})
        return Decision(choice, "", cols, est)
    g = gains(est.information, jac, sigma_c, [names.index(t) for t in active],
              [opts.targets[t] for t in active], opts.criterion)
    if few and not np.max(g, initial=0.0) > 0:
        # before the fit is judged the held nuisances can make a target look met or out of
        # reach: the candidate adding most on every estimated parameter (D over all)
        g = gains(est.information, jac, sigma_c, list(range(len(names))),
                  [1.0] * len(names), "D")
    crit = np.where(affordable, g / cost, -np.inf)
    choice = int(np.argmax(crit))
    if not g[choice] > 0:
        return Decision(None, "no candidate adds information on "
                        + ", ".join(_SHORT[t] for t in active), cols, est, notes)
    cols.update({"criterion_gain": float(g[choice]), "criterion_per_s": float(crit[choice]),
                 "cost_model_s": float(cost[choice])})
    return Decision(choice, "", cols, est, notes)
