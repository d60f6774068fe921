"""The fit's procedure (docs/physics.md §8): :func:`fit_data`.

1. nominal start: the known motor (``--motor``, default the bench file's) supplies every fixed
   parameter and the start values; a simulated run's stored truth is used only to score the
   result (``truth`` beside each estimate), never to start or bound the fit;
2. global stage (:mod:`labrig.fit.search`): a Sobol scan of k3, mu and gamma over physical
   bounds with the foot gain profiled, each candidate's contact-loss points decided from its own
   parameters, scored by a truncated chi-squared;
3. local passes (:mod:`labrig.fit.passes`, problem in :mod:`labrig.fit.problem`): weighted
   least squares with the effective-variance errors in variables; the selection of contact-loss
   points is made again after each pass; the model of each velocity point averages over the
   same number of drive cycles as its measurement window (``window_s`` of its run);
4. eps_c: with ``viscous="auto"`` it is held at the motor's value while the others are fitted;
   at the optimum the linearised error it would have when free decides whether it is fitted
   too or reported *not identified*;
5. statistics (:mod:`labrig.fit.statistics`) and verdicts (:mod:`labrig.fit.verdicts`): errors
   conditional on the held parameters and with all free, correlations, identifiability per
   parameter, and whether the fit failed (``FitResult.failures``).

Each parameter is declared once in :data:`labrig.fit.parameters.PARAMETERS`.

Why the time domain in the residual and not the closed form times a correction ratio: the
default motor's tangential compliance and mover mass halve the no-load speed at 4 N (closed
form 7.8 mm/s, time domain 3.8) and the ratio changes with preload and with every parameter; a
ratio frozen per iteration diverged on a typical campaign (k3 x35 after three iterations;
``benchmarks/bench_fit.py``).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from labrig.version import __version__
from labrig.fit.advice import advice, residuals_by_range
from labrig.fit.data import FitData
from labrig.fit.model import DERIVED_NAMES, Parametrisation, VelocityGroups, _h1_abs, \
    amplitude_model_m
from labrig.fit.ladder import LadderStep, held_row_probes, probe_errors, run_ladder
from labrig.fit.parameters import PARAMETERS, FitParameter, fit_names, parameter, \
    reported_names, term_names
from labrig.fit.passes import SETTLE_SIGMA, run_passes, settle
from labrig.fit.problem import Problem
from labrig.fit.result import FitResult, ParameterEstimate
from labrig.fit.search import global_search, profile_foot_gain
from labrig.fit.statistics import Statistics, physical_errors, secant_widened, statistics
from labrig.physics import simulate
from labrig.fit.verdicts import chi2_low_note, fit_failures, misfit_reason, parameter_reasons

__all__ = ["FitOptions", "fit_data", "MODEL_VERSION", "REPORTED_NAMES", "INTEREST_NAMES"]

log = logging.getLogger("labrig.fit")

MODEL_VERSION = f"labrig {__version__} corrected-Eq16+time-domain"
#: order of the reported parameters (from the parameter table)
REPORTED_NAMES = reported_names()
INTEREST_NAMES = tuple(p.name for p in PARAMETERS if p.role == "interest")
#: relative tolerance of the simulator's error estimate of each velocity at the optimum (the
#: residual table's ``model_error_m_s``; docs/physics-numerics.md)
MODEL_ERROR_TOLERANCE = 0.01
#: the local passes go on from the settle step's end when it lowered chi-squared below this
#: fraction of the passes' end and would still move a parameter over ``SETTLE_SIGMA``
RESUME_CHI2_FRACTION = 0.5


@dataclass(frozen=True)
class FitOptions:
    """Settings of :func:`fit_data` (the defaults suit a typical campaign).

    ``measure_cycles``: drive cycles each model velocity averages over (None: the point's
    measurement window, ``window_s`` of its run times the frequency); ``settle_factor``:
    settling cycles as a multiple of the simulator's estimate (six mover time constants, at
    least 40); ``steps_per_cycle``: requested time steps per cycle (None: the bench file's);
    ``max_passes``: selection updates; ``max_nfev``: model evaluations per pass;
    ``contact_margin``: None (default) uses every velocity point the model computes steadily
    (contact loss included); a fraction leaves out points whose preload is more than it below
    the contact-force amplitude; ``max_correlation``: above it a parameter is not
    identified; ``start``: start values overriding the motor's (names of
    ``parameters``); ``viscous``: ``auto`` (fit eps_c only if the data
    identify it), ``free`` or ``fixed``; ``fixed``: other names held at their start;
    ``global_search``: run the global stage (:mod:`labrig.fit.search`); ``search_points``:
    its Sobol set (rounded up to a power of 2); ``search_starts``: short local fits from the
    best distinct candidates; ``search_refine_nfev``: their evaluations; ``search_settle_cycles`` / ``search_measure_cycles``: its short
    simulations (cycles); ``search_seed``: the Sobol scrambling seed; ``parameters``: the
    table of fitted parameters (:data:`labrig.fit.parameters.PARAMETERS`; must hold k3, the
    foot gain, mu, eps_c and gamma, and may add rows); ``ladder``: run the model ladder over
    the ``term`` rows (:mod:`labrig.fit.ladder`); ``terms``: the terms it may add (None: every
    ``term`` row); ``ladder_min_delta_bic``: the BIC decrease a term must bring to be kept."""

    measure_cycles: int | None = None
    settle_factor: float = 1.0
    steps_per_cycle: int | None = None
    max_passes: int = 4
    max_nfev: int = 30
    contact_margin: float | None = None
    max_correlation: float = 0.99
    start: dict | None = None
    viscous: str = "auto"
    fixed: tuple[str, ...] = ()
    global_search: bool = True
    search_points: int = 32
    search_starts: int = 4
    search_refine_nfev: int = 10
    search_settle_cycles: int = 20
    search_measure_cycles: int = 20
    search_seed: int = 0
    parameters: tuple[FitParameter, ...] = PARAMETERS
    ladder: bool = True
    terms: tuple[str, ...] | None = None
    ladder_min_delta_bic: float = 2.0

    def __post_init__(self) -> None:
        checks = {"settle_factor": (self.settle_factor, 0.1, "[0.1, inf)"),
                  "max_passes": (self.max_passes, 1, "[1, inf)"),
                  "max_nfev": (self.max_nfev, 1, "[1, inf)"),
                  "search_points": (self.search_points, 1, "[1, inf)"),
                  "search_starts": (self.search_starts, 1, "[1, inf)"),
                  "search_refine_nfev": (self.search_refine_nfev, 1, "[1, inf)"),
                  "search_settle_cycles": (self.search_settle_cycles, 0, "[0, inf)"),
                  "search_measure_cycles": (self.search_measure_cycles, 1, "[1, inf)")}
        if self.contact_margin is not None:
            checks["contact_margin"] = (self.contact_margin, 0.0, "[0, inf) or None")
        if self.measure_cycles is not None:
            checks["measure_cycles"] = (self.measure_cycles, 1, "[1, inf) or None")
        for name, (v, lo, rng) in checks.items():
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v)
                                           and v >= lo):
                raise ValueError(f"FitOptions.{name} = {v!r} is outside the allowed range {rng}")
        if self.steps_per_cycle is not None and not (isinstance(self.steps_per_cycle, int)
                                                     and self.steps_per_cycle >= 1):
            raise ValueError(f"FitOptions.steps_per_cycle = {self.steps_per_cycle!r} is outside "
                             "the allowed range [1, inf) (integer) or None")
        if not 0 < self.max_correlation <= 1:
            raise ValueError(f"FitOptions.max_correlation = {self.max_correlation!r} is outside "
                             "the allowed range (0, 1]")
        if self.viscous not in ("auto", "free", "fixed"):
            raise ValueError(f"FitOptions.viscous = {self.viscous!r} is not one of 'auto', "
                             "'free', 'fixed'")
        names = fit_names(self.parameters)
        missing = sorted(set(fit_names()) - set(names))
        if missing or len(set(names)) != len(names):
            raise ValueError(f"FitOptions.parameters must hold each of {list(fit_names())} "
                             f"once; missing {missing}, given {list(names)}")
        bad = sorted(set(self.fixed) - set(names))
        if bad:
            raise ValueError(f"FitOptions.fixed has unknown name(s) {bad}; allowed: "
                             f"{list(names)}")
        if self.terms is not None:
            bad = sorted(set(self.terms) - set(term_names(self.parameters)))
            if bad:
                raise ValueError(f"FitOptions.terms has unknown name(s) {bad}; allowed: "
                                 f"{list(term_names(self.parameters))}")
        if not (math.isfinite(self.ladder_min_delta_bic) and self.ladder_min_delta_bic >= 0):
            raise ValueError(f"FitOptions.ladder_min_delta_bic = {self.ladder_min_delta_bic!r} "
                             "is outside the allowed range [0, inf)")
        bad = sorted(set(self.start or {}) - set(names))
        if bad:
            raise ValueError(f"FitOptions.start has unknown name(s) {bad}; allowed: "
                             f"{list(names)}")


def _start(data: FitData, opts: FitOptions, reference_hz: float) -> Parametrisation:
    """Nominal start: the known motor's values, overridden by ``opts.start``; the foot gain from
    the amplitude data in full contact by weighted linear least squares (the model is linear in
    it), where that gain keeps them in full contact."""
    values = dict(opts.start or {})
    par = Parametrisation.at(data.motor, reference_hz,
                             foot_gain_m_per_v=values.pop("foot_gain_m_per_v", None),
                             table=opts.parameters, **values)
    if len(data.amplitude) and "foot_gain_m_per_v" not in (opts.start or {}):
        # self-consistent only (labrig.fit.search.profile_foot_gain): a gain scaled onto
        # amplitude points in contact loss would leave those very points out
        a = par.values(profile_foot_gain(par, data, par.u_of(par.start)))["foot_gain_m_per_v"]
        par = Parametrisation(par.base, {**par.start, "foot_gain_m_per_v": a},
                              par.reference_hz, par.table)
    return par


def fit_data(data: FitData, options: FitOptions | None = None, *, client: Any = None
             ) -> FitResult:
    """Fit k3, mu, eps_c and the nuisances (foot gain, i.e. force amplitude, and gamma) to
    ``data`` (:func:`labrig.fit.data.load_fit_data`) from the nominal motor ``data.motor``;
    see the module docstring. ``client``: a ``dask.distributed`` client whose workers run
    the global stage and the large simulation batches of every stage (None: in this process)."""
    opts = options or FitOptions()
    t_start = time.perf_counter()
    vt = data.velocity
    reference_hz = float(np.median(vt["frequency_hz"])) if len(vt) else (
        float(np.median(data.amplitude["frequency_hz"])) if len(data.amplitude) else 2500.0)
    par = _start(data, opts, reference_hz)
    groups = VelocityGroups(vt, client)
    spc = int(opts.steps_per_cycle or data.steps_per_cycle)
    FIT_NAMES = par.names
    table = opts.parameters
    UNITS = {q.name: q.unit for q in table + tuple(parameter(n) for n in DERIVED_NAMES)}
    i_eps = FIT_NAMES.index("viscous_n_s_per_m")
    is_term = np.array([q.role == "term" for q in table])
    # held rows (the drive-end mass): never fitted, never in the all-free errors; they widen
    # the errors below (labrig.fit.ladder.held_term_covariances)
    is_held = np.array([q.role == "held" for q in table])
    free = np.array([n not in opts.fixed for n in FIT_NAMES]) & ~is_term & ~is_held
    if opts.viscous in ("auto", "fixed"):
        free[i_eps] = False
    no_velocity_note = ""
    if len(vt) == 0:
        # the amplitude curve alone measures the foot gain (F_a / k3 when the foot mode is far):
        # nothing else can move, so nothing else is fitted
        free &= np.array([n == "foot_gain_m_per_v" for n in FIT_NAMES])
        no_velocity_note = ("no velocity data (preload or mechanical runs): k3, mu, eps_c and "
                            "gamma held at the motor's values; the amplitude curve alone gives "
                            "only the foot gain, i.e. F_a / k3")
        log.info(no_velocity_note)
    if not free.any():
        raise ValueError("FitOptions.fixed and viscous hold every parameter: nothing to fit")
    u = par.u_of(par.start)
    passes: list[dict] = []
    if opts.global_search and len(groups):
        u = global_search(par, data, u, free, opts, spc, passes, client=client)
    u_start = u.copy()  # the local passes' start: a secant for the errors (_settled)
    u, x, problem, amp_reasons, vel_reasons = run_passes(
        par, data, groups, u, free, opts, spc, passes, robust_first=True)
    st = statistics(par, problem, x, free, considered=~is_term & ~is_held)
    eps_note = ""
    if opts.viscous == "auto":
        v = st["cov_all"][i_eps, i_eps]
        s_eps = math.sqrt(v) if np.isfinite(v) else math.inf
        eps0 = par.start["viscous_n_s_per_m"]
        if s_eps < max(abs(eps0), 1e-12):  # the data identify eps_c: fit it too
            free[i_eps] = True
            u, x, problem, amp_reasons, vel_reasons = run_passes(
                par, data, groups, u, free, opts, spc, passes, robust_first=False)
            st = statistics(par, problem, x, free, considered=~is_term & ~is_held)
        else:
            eps_note = (f"eps_c held at the motor's {eps0:.3g} N s/m: free, its 1-sigma "
                        f"uncertainty would be {s_eps:.3g} N s/m (linearised at the optimum); "
                        "the other errors are conditional on it ('std_error_all_free': with "
                        "eps_c free)")
            log.info(eps_note)
    ladder: list[LadderStep] = []
    held_terms: dict[int, np.ndarray] = {}
    if opts.ladder and len(vt) and (is_term | is_held).any():
        u, free, (x, problem, amp_reasons, vel_reasons), ladder, held_terms = run_ladder(
            par, data, groups, u, free, opts, spc, passes, (x, problem, amp_reasons, vel_reasons),
            jac_free=st["jac"][:, np.flatnonzero(free)])
        if any(s.kept for s in ladder[1:]):
            st = statistics(par, problem, x, free, considered=(~is_term & ~is_held) | free)
    # the kept model's end settled and its errors checked (the ladder starts from the passes'
    # own end: a settled base would change the terms its greedy steps try)
    considered = (~is_term & ~is_held) | free
    chi_end = problem.chi2(x)
    x, st, unsettled = _settled(par, problem, x, free, st, considered, u_start)
    chi_settled = problem.chi2(x)
    if max(unsettled.values(), default=0.0) > SETTLE_SIGMA and \
            chi_settled < RESUME_CHI2_FRACTION * chi_end:
        # the settle step left the passes' end far behind, still moving: they stopped (out of
        # passes, or their selection cycling) away from an optimum; they go on from there
        log.info("fit: the settle step lowered chi2 %.4g -> %.4g and would move on; local "
                 "passes again from there", chi_end, chi_settled)
        u, x, problem, amp_reasons, vel_reasons = run_passes(
            par, data, groups, problem.split(x), free, opts, spc, passes, robust_first=False)
        st = statistics(par, problem, x, free, considered=considered)
        x, st, unsettled = _settled(par, problem, x, free, st, considered, u_start)
    u = problem.split(x)
    names = list(reported_names(table))
    sig_c, corr_c, covp_c = physical_errors(par, u, st["cov_cond"], names)
    sig_a, corr_a, _ = physical_errors(par, u, st["cov_all"], names)
    # each fitted parameter's error had one term left out of the model (or one held row) been
    # free as well
    sig_h = {FIT_NAMES[j]: physical_errors(par, u, cov, names)[0]
             for j, cov in held_terms.items()}
    # and had a held row (the drive-end mass) been elsewhere in its range: probed, not fitted
    probes = (held_row_probes(par, problem, x, st["jac"][:, np.flatnonzero(free)], free)
              if len(vt) and is_held.any() else [])
    for j, wide in probe_errors(par, u, sig_c, names, probes).items():
        sig_h[FIT_NAMES[j]] = np.maximum(sig_h[FIT_NAMES[j]], wide) if FIT_NAMES[j] in sig_h \
            else wide
    values = par.values(u)
    truth = _truth_values(data, par)
    n_left_out = len(amp_reasons) + len(vel_reasons) + len(data.dropped)
    n_points = len(data.amplitude) + len(vt) + len(data.dropped)
    failures = fit_failures(st["chi2"], st["dof"], st["n_data"], st["n_free"], n_points,
                            n_left_out, len(vel_reasons))
    warnings: list[str] = [f"fit failed: {f}" for f in failures]
    if no_velocity_note:
        warnings.append(no_velocity_note)
    rough = {n: m for n, m in unsettled.items() if m > SETTLE_SIGMA}
    if rough:
        warnings.append("the fit did not settle: a Gauss-Newton step from its end would move "
                        + ", ".join(f"{n} {m:.2g} sigma" for n, m in rough.items()))
        log.warning(warnings[-1])
    if st["scaled"]:
        log.info("reduced chi2 %.3f > 1: covariance scaled by it", st["red"])
    free_names = [FIT_NAMES[j] for j in np.flatnonzero(free)]
    # a chi-squared that rejects the model: its errors are not the estimates' (the misfit is
    # systematic, and a biased value is as sure as an unbiased one), so nothing is identified
    rejected = misfit_reason(st["chi2"], st["dof"])
    params: dict[str, ParameterEstimate] = {}
    for i in sorted(range(len(names)), key=lambda i: names[i] in DERIVED_NAMES):
        name = names[i]
        held = name in FIT_NAMES and name not in free_names
        value = values[name]
        s, corr = (float(sig_a[i]), corr_a) if held else (float(sig_c[i]), corr_c)
        # a term left out of the model is not thereby known: the error is the largest with
        # any one of them free as well (labrig.fit.ladder.held_term_covariances)
        widened = ""
        if not held and sig_h:
            s_t, widened = max((float(sh[i]) if np.isfinite(sh[i]) else math.inf, term)
                               for term, sh in sig_h.items())
            if s_t > s:
                s = s_t
            else:
                widened = ""
        pool = list(FIT_NAMES) if held else free_names
        reasons = parameter_reasons(parameter(name, table), value, s, corr[i], names, pool,
                                    opts.max_correlation)
        if name in DERIVED_NAMES and any(not params[n].identified
                                         for n in ("k3_n_per_m", "foot_gain_m_per_v")):
            reasons.append("derived from k3 and the foot gain, not both identified")
        role = parameter(name, table).role
        if held and role == "term":
            step = next((q for q in ladder if q.term == name), None)
            reasons = [f"not in the model: held at the motor's value {value:.4g} {UNITS[name]}"
                       + (f" ({step.note or 'the ladder did not keep it'})" if step else
                          " (model ladder off)")]
        elif held:
            reasons.append(f"held at the motor's value {value:.4g} {UNITS[name]} while the "
                           "others were fitted")
        elif reasons and widened:
            how = ("not measured" if parameter(widened, table).role == "held"
                   else "not in the model")
            reasons.append(f"its error is the one with {widened} free as well ({how}, held "
                           f"at the motor's {values[widened]:.4g} {UNITS[widened]}): the data "
                           "cannot tell them apart")
        if rejected and not held:
            reasons.append(rejected)
        if not held and name in FIT_NAMES and unsettled.get(name, 0.0) > SETTLE_SIGMA:
            reasons.append(f"the fit did not settle: a Gauss-Newton step from its end would "
                           f"move it {unsettled[name]:.2g} sigma (the model is rough in the "
                           "parameters here)")
        ok = not reasons
        verdict = "identified" if ok else "not identified: " + "; ".join(reasons)
        params[name] = ParameterEstimate(
            name=name, unit=UNITS[name], value=float(value), std_error=s,
            std_error_all_free=float(sig_a[i]),
            role="held" if held else ("derived" if role == "derived" else "fitted"),
            interest=role == "interest", identified=ok, verdict=verdict,
            truth=truth.get(name))
        if not ok and not (held and role == "term"):
            msg = f"{name} = {value:.4g} ± {s:.3g} {UNITS[name]} is {verdict}"
            warnings.append(msg)
            log.warning(msg)
    params = {n: params[n] for n in names}
    fitted_names = [n for n in free_names if n in params]
    if fitted_names and not rejected and not any(params[n].identified for n in fitted_names):
        failures.append("no fitted parameter is identified: the data do not constrain the "
                        "model")
        warnings.insert(0, f"fit failed: {failures[-1]}")
    for pr in probes:
        if pr["delta_chi2"] < -2.0:  # positive evidence (BIC scale) for the other value
            nm = FIT_NAMES[pr["row"]]
            msg = (f"{nm} held at the motor's {values[nm]:.4g} {UNITS[nm]}, but the data are "
                   f"described better with {par.values(pr['u'])[nm]:.4g} {UNITS[nm]} (chi2 "
                   f"lower by {-pr['delta_chi2']:.3g}, the others refitted): it is not "
                   "measured, so the errors cover the difference")
            warnings.append(msg)
            log.warning(msg)
    low = chi2_low_note(st["chi2"], st["dof"])
    if low:
        warnings.append(low)
        log.warning(low)
    for f in failures:
        log.warning("fit failed: %s", f)
    residuals = _residual_table(data, problem, x, amp_reasons, vel_reasons)
    misfit = (residuals_by_range(residuals, st["chi2"])
              if rejected else [])
    hints = advice(par, u, data, free_names, {n: params[n].identified for n in params},
                   bool(failures), misfit, ladder)
    i_k3, i_gf = names.index("k3_n_per_m"), names.index("force_gain_n_per_v")
    info = {"passes": passes, "n_model_evaluations": sum(q.get("nfev", 0) for q in passes),
            "simulator_runs": groups.calls, "simulated_trajectories": groups.trajectories,
            "free": free_names, "held": [n for n in FIT_NAMES if n not in free_names],
            "viscous_note": eps_note, "advice": hints, "residuals_by_range": misfit,
            "ladder": [q.to_dict() for q in ladder],
            "terms_kept": [q.term for q in ladder[1:] if q.kept],
            "held_probes": [{"name": FIT_NAMES[pr["row"]],
                             "value": par.values(pr["u"])[FIT_NAMES[pr["row"]]],
                             "delta_chi2": pr["delta_chi2"],
                             "estimate": {n: par.values(pr["u"])[n] for n in names}}
                            for pr in probes], "p_value": st["p_value"], "chi2_parts": st["parts"],
            "reference_frequency_hz": reference_hz, "start": dict(par.start),
            "settle_cycles": list(problem.settings.settle_cycles),
            "measure_cycles": (problem.settings.measure_cycles
                               or (max(groups.windows) if len(groups) else None)),
            "window_cycles": sorted(set(groups.windows)),
            "steps_per_cycle_requested": problem.settings.steps_per_cycle,
            "n_amplitude_used": problem.n_amp, "n_velocity_used": problem.n_vel,
            "n_left_out": n_left_out, "n_points": n_points,
            "load_cell_reading_sigma_n": data.load_cell.reading_sigma_n,
            "correlation_k3_force_gain": float(corr_c[i_k3, i_gf]),
            "correlation_all_free": corr_a, "covariance": covp_c,
            "fitted_coordinates": ", ".join(
                f"{'ln ' if q.transform == 'log' else ''}{q.name}" for q in par.table)}
    info["closed_form_domain"] = _closed_form_note(par.motor(u), vt)
    info["model_error"] = _model_error_note(residuals)
    info["wall_time_s"] = time.perf_counter() - t_start
    return FitResult(names=names, parameters=params, correlation=corr_c, chi2=st["chi2"],
                     reduced_chi2=st["red"], n_data=st["n_data"], n_free=st["n_free"],
                     dof=st["dof"], covariance_scaled=st["scaled"], residuals=residuals,
                     runs_used=list(data.runs_used), motor_source=data.motor_source,
                     model_version=MODEL_VERSION, warnings=warnings, info=info,
                     failures=failures)


def _model_error_note(residuals: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """The simulator's own error estimate of the used velocity points at the optimum: the
    largest in m/s and as a fraction of the point's error, and how many exceed a third of
    it (where the model's error would matter against the data's)."""
    rows = [r for rs in residuals.values() for r in rs
            if r.get("kind") == "velocity" and r.get("used") and math.isfinite(
                r.get("model_error_m_s", math.nan))]
    if not rows:
        return {}
    ratio = [r["model_error_m_s"] / r["sigma"] for r in rows if r["sigma"] > 0]
    return {"max_m_s": max(r["model_error_m_s"] for r in rows),
            "max_over_sigma": max(ratio) if ratio else math.nan,
            "n_over_third_sigma": int(sum(x > 1 / 3 for x in ratio)), "n": len(rows),
            "tolerance_relative": MODEL_ERROR_TOLERANCE}


def _closed_form_note(p: Any, velocity: Any) -> dict[str, Any]:
    """Whether the closed form (corrected Eq. 16) would apply to the fitted motor at the
    velocity data's median preload and drive (:func:`labrig.physics.closed_form_domain`); the
    fit's model is the time domain everywhere, so this only tells the reader whether the
    closed form may stand in for it."""
    from labrig.physics.closed_form_domain import closed_form_domain
    from labrig.fit.model import drive_for

    if len(velocity) == 0:
        return {}
    row = velocity.iloc[int(np.argsort(velocity["preload_n"].to_numpy())[len(velocity) // 2])]
    drive = drive_for(row["frequency_hz"], row["vpp_v"], row["offset_v"], 1)
    preload = float(row["preload_n"])
    from labrig.physics.summary import closed_form_agreement

    q = p.at_preload(preload)
    ss = simulate.steady_state(q, drive, [preload], error_tolerance=MODEL_ERROR_TOLERANCE)
    return {"preload_n": preload, "frequency_hz": float(row["frequency_hz"]),
            **closed_form_domain(q, drive, preload).to_dict(),
            "agreement": closed_form_agreement(q, drive, preload, ss)}


def _settled(par: Parametrisation, problem: Problem, x: np.ndarray, free: np.ndarray,
             st: Statistics, considered: np.ndarray, u_start: np.ndarray
             ) -> tuple[np.ndarray, Statistics, dict[str, float]]:
    """:func:`labrig.fit.passes.settle` from the passes' end ``x`` with the statistics' ``st``
    Jacobian; the statistics again where it moved; the errors checked by secants
    (:func:`labrig.fit.statistics.secant_widened`, ``u_start`` the passes' start). Returns
    (x, statistics, what a further Gauss-Newton step would move each free parameter, in
    standard errors)."""
    idx = np.flatnonzero(free)
    x2, size, moved = settle(problem, x, st["jac"][:, idx])
    if moved:
        st = statistics(par, problem, x2, free, considered=considered)
    st, factors = secant_widened(problem, x2, free, st, start=u_start[idx])
    for k, j in enumerate(idx):
        if factors[k] > 1.0:
            log.info("%s: error widened %.2gx by the secant check (chi2 rises less than its "
                     "Jacobian says)", par.names[j], factors[k])
    return x2, st, {par.names[j]: float(size[k]) for k, j in enumerate(idx)}


def _truth_values(data: FitData, par: Parametrisation) -> dict[str, float]:
    """The simulated motor's values of the reported parameters (empty for bench data)."""
    t = data.truth
    if not t:
        return {}
    fields = {q.name: q.motor_field for q in par.table if q.motor_field}
    fields.update({n: n for n in DERIVED_NAMES})
    out = {name: float(t[f]) for name, f in fields.items() if f in t}
    try:
        from labrig.physics.params import MotorParams

        known = {f: t[f] for f in MotorParams().to_dict() if f in t}
        m = MotorParams.from_dict(known)
        out["foot_gain_m_per_v"] = m.force_gain_n_per_v * float(_h1_abs(m, par.reference_hz))
    except (ValueError, TypeError):
        pass
    return out


def _residual_table(data: FitData, problem: Problem, x, amp_reasons: dict, vel_reasons: dict
                    ) -> dict[str, list[dict[str, Any]]]:
    """Per run, one dict per point. Velocity points: ``model`` at the readings, ``sigma`` the
    effective standard error ``sqrt(sigma_v^2 + (dv/dF0 sigma_F)^2 + (dv/dF_L sigma_L)^2)``
    (slopes at the last pass's start), ``normalized`` = (data - model) / sigma."""
    out: dict[str, list[dict]] = {r: [] for r in data.runs_used}
    u = problem.split(x)
    p = problem.par.motor(u)
    at = data.amplitude
    if len(at):
        model = amplitude_model_m(p, at)
        for i in range(len(at)):
            row = at.iloc[i]
            s = float(row["sigma_m"])
            out[row["run"]].append({
                "kind": "amplitude", "point": int(row["point"]),
                "frequency_hz": float(row["frequency_hz"]), "data": float(row["amplitude_m"]),
                "model": float(model[i]), "sigma": s,
                "normalized": float((row["amplitude_m"] - model[i]) / s),
                "used": i not in amp_reasons, "reason": amp_reasons.get(i, "")})
    vt = data.velocity
    if len(vt):
        g = problem.groups
        if problem.n_vel == len(vt):  # every row used: the model at x is at hand
            v_read = np.full(len(vt), np.nan)
            v_read[problem.used] = problem.models(x)[1]
        else:
            v_read = g.velocities(p, problem.settings)[0]
        _, c, spread, model_err = g.steady_states(p, problem.settings,
                                                  error_tolerance=MODEL_ERROR_TOLERANCE)
        ratio = g.contact_ratio(p)
        pos = {int(r): q for q, r in enumerate(problem.used)}
        dvdf, dvdl = problem.slopes
        for i in range(len(vt)):
            row = vt.iloc[i]
            q = pos.get(i)
            extra: dict[str, float] = {}
            if q is None:
                s = float(row["sigma_m_s"])
            else:
                s = float(math.sqrt(problem.v_sigma[q] ** 2 + (dvdf[q] * problem.f_sigma[q]) ** 2
                                    + (dvdl[q] * problem.l_sigma[q]) ** 2))
                extra = {"dv_dpreload_m_s_per_n": float(dvdf[q]),
                         "dv_dload_m_s_per_n": float(dvdl[q]),
                         "model_unsteadiness_m_s": float(problem.model_sigma[q])}
            out[row["run"]].append({
                "kind": "velocity", "protocol": row["protocol"], "point": int(row["point"]),
                "preload_n": float(row["preload_n"]), "load_n": float(row["load_n"]),
                "direction": int(row["direction"]), "data": float(row["velocity_m_s"]),
                "model": float(v_read[i]), "model_spread_m_s": float(spread[i]),
                "model_error_m_s": float(model_err[i]),
                "model_contact_fraction": float(c[i]),
                "preload_over_contact_force_amplitude": float(ratio[i]), "sigma": s,
                "normalized": float((row["velocity_m_s"] - v_read[i]) / s),
                "window_cycles": int(row["window_cycles"]),
                "used": q is not None, "reason": vel_reasons.get(i, ""), **extra})
    for d in data.dropped:
        out.setdefault(d["run"], []).append({"kind": "dropped", "point": d["point"],
                                             "used": False, "reason": d["reason"]})
    return out
