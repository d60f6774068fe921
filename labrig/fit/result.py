"""The fit's output: :class:`FitResult`, a plain dataclass that turns into JSON."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

__all__ = ["FitResult", "ParameterEstimate"]


def _clean(x: Any) -> Any:
    """JSON-safe copy: numpy to Python, non-finite floats to None."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, np.generic):
        return _clean(x.item())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


@dataclass(frozen=True)
class ParameterEstimate:
    """One parameter: value and standard error (SI, ``unit``), how it entered the fit
    (``role``: ``fitted``, ``derived`` (from fitted ones) or ``held`` (at the motor's value,
    because the data do not identify it); ``interest``: a parameter of interest or a nuisance),
    the identifiability verdict and, in simulation, the truth beside it.

    ``std_error`` is conditional on the held parameters (for a held one: its error had it been
    fitted); ``std_error_all_free`` is the error with every fit parameter free."""

    name: str
    unit: str
    value: float
    std_error: float
    std_error_all_free: float
    role: str
    interest: bool
    identified: bool
    verdict: str
    truth: float | None = None

    @property
    def deviation_sigma(self) -> float | None:
        """``(value - truth) / std_error`` (None without a truth or a finite error)."""
        if self.truth is None or not (math.isfinite(self.std_error) and self.std_error > 0):
            return None
        return (self.value - self.truth) / self.std_error

    @property
    def deviation_percent(self) -> float | None:
        """``100 (value - truth) / truth`` (None without a non-zero truth)."""
        if self.truth is None or self.truth == 0:
            return None
        return 100.0 * (self.value - self.truth) / self.truth


@dataclass(frozen=True)
class FitResult:
    """A model fit to an archive's runs.

    ``parameters``: every reported parameter (fitted, derived and held), in the order of
    ``names``; ``correlation``: their correlation matrix with the held parameters held (rows /
    columns in ``names`` order; NaN for a held one; a derived parameter's correlations follow
    from its map, e.g. ``force_gain_n_per_v`` with ``k3``); ``info["correlation_all_free"]``:
    the same with every fit parameter free;
    ``reduced_chi2`` = chi2 / dof with ``dof = n_data - n_free``; ``covariance_scaled``: the
    covariance was multiplied by ``reduced_chi2`` because it exceeded 1. ``residuals``: per run,
    one dict per point (kind, point, data, model, sigma = effective standard error, normalised
    residual, used, reason when left out). ``warnings``: every not-identified parameter and other
    caveats (also logged to the ``labrig.fit`` logger); ``failures``: why the fit failed (empty
    when it did not; :mod:`labrig.fit.verdicts`).
    """

    names: list[str]
    parameters: dict[str, ParameterEstimate]
    correlation: np.ndarray
    chi2: float
    reduced_chi2: float
    n_data: int
    n_free: int
    dof: int
    covariance_scaled: bool
    residuals: dict[str, list[dict[str, Any]]]
    runs_used: list[str]
    motor_source: str
    model_version: str
    warnings: list[str] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)
    failures: list[str] = field(default_factory=list)

    @property
    def failed(self) -> bool:
        """True when the fit failed (``failures`` says why: no degrees of freedom, most points
        left out, or a reduced chi-squared far from 1)."""
        return bool(self.failures)

    @property
    def values(self) -> dict[str, float]:
        return {n: self.parameters[n].value for n in self.names}

    @property
    def std_errors(self) -> dict[str, float]:
        return {n: self.parameters[n].std_error for n in self.names}

    @property
    def identified(self) -> dict[str, bool]:
        return {n: self.parameters[n].identified for n in self.names}

    def correlation_of(self, a: str, b: str) -> float:
        """Correlation between parameters ``a`` and ``b``."""
        return float(self.correlation[self.names.index(a), self.names.index(b)])

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (non-finite numbers become None)."""
        params = {}
        for n in self.names:
            p = self.parameters[n]
            d = asdict(p)
            d["deviation_sigma"] = p.deviation_sigma
            d["deviation_percent"] = p.deviation_percent
            params[n] = d
        return _clean({
            "names": list(self.names),
            "parameters": params,
            "values": self.values,
            "std_errors": self.std_errors,
            "correlation": self.correlation,
            "chi2": self.chi2,
            "reduced_chi2": self.reduced_chi2,
            "n_data": self.n_data,
            "n_free": self.n_free,
            "dof": self.dof,
            "covariance_scaled": self.covariance_scaled,
            "residuals": self.residuals,
            "runs_used": list(self.runs_used),
            "motor_source": self.motor_source,
            "model_version": self.model_version,
            "warnings": list(self.warnings),
            "failures": list(self.failures),
            "info": self.info,
        })

    def to_store(self) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
        """``(result, array_attrs)`` for :meth:`labrig.store.Archive.write_fit`: the
        :meth:`to_dict` scalars, the correlation matrices and the covariance as numpy arrays
        (datasets), the residuals as a table group (column datasets)."""
        d = self.to_dict()
        info = dict(d["info"])
        names = list(self.names)
        arrays = {"correlation": np.asarray(self.correlation, float)}
        attrs: dict[str, dict[str, Any]] = {"correlation": {"unit": "1", "names": names}}
        for key in ("correlation_all_free", "covariance"):
            if key in self.info:
                arrays[key] = np.asarray(self.info[key], float)
                info.pop(key, None)
                attrs[key] = {"unit": "1" if key.startswith("correlation") else
                              "product of the row's and column's units (names, unit_of)",
                              "names": names}
        attrs["covariance"] = {**attrs.get("covariance", {}),
                               "unit_of": [self.parameters[n].unit for n in names]}
        d["info"] = info
        d.update(arrays)
        d["residuals"] = {run: rows for run, rows in d["residuals"].items()}
        return d, {k: v for k, v in attrs.items() if k in arrays}

    def format_ladder(self) -> list[str]:
        """Lines of the model ladder (:mod:`labrig.fit.ladder`): chi2, points, free
        parameters, BIC and its change per step, and which terms were kept."""
        steps = self.info.get("ladder") or []
        if not steps:
            return []

        def num(v: Any, fmt: str) -> str:
            return "" if v is None or (isinstance(v, float) and not math.isfinite(v)) \
                else format(v, fmt)
        out = ["model ladder (BIC = chi2 + k ln n; a term is kept when it lowers BIC by "
               ">= 2):",
               f"  {'step':<28} {'chi2':>10} {'n':>4} {'k':>3} {'BIC':>10} {'dBIC':>9} "
               f"{'screen':>9}  verdict"]
        for q in steps:
            verdict = "base model" if q["term"] == "base" else ("kept" if q["kept"]
                                                                else "not kept")
            note = f" ({q['note']})" if q.get("note") else ""
            out.append(f"  {q['term']:<28} {num(q['chi2'], '10.2f'):>10} {q['n_data']:>4} "
                       f"{q['n_free']:>3} {num(q['bic'], '10.2f'):>10} "
                       f"{num(q['delta_bic'], '+9.2f'):>9} "
                       f"{num(q['predicted_delta_chi2'], '9.3g'):>9}  {verdict}{note}")
        kept = self.info.get("terms_kept") or []
        out.append(f"  terms kept: {', '.join(kept) if kept else 'none'}")
        return out

    def format_misfit(self) -> list[str]:
        """Lines of the residuals by run and preload (or load) range, when the fit misses
        (``info["residuals_by_range"]``)."""
        rows = self.info.get("residuals_by_range") or []
        if not rows:
            return []
        out = ["where the model misses (velocity residuals by range; mean of (data - model) "
               "/ sigma, chi2 share):"]
        for r in rows:
            out.append(f"  {r['run']} {r['protocol']:<12} {r['variable']} {r['range']:<14} "
                       f"{r['n']:>3} points  mean {r['mean_normalized']:+8.2f}  chi2 "
                       f"{r['chi2']:10.1f} ({100 * r['chi2_share']:.0f} %)")
        return out

    def format_table(self) -> str:
        """A text table: value +- sigma, sigma with every fit parameter free, unit, verdict and
        (simulation) truth and deviation."""
        has_truth = any(self.parameters[n].truth is not None for n in self.names)
        out_of_model = [n for n in self.names if self.parameters[n].role == "held"
                        and self.parameters[n].verdict.startswith("not identified: not in the "
                                                                   "model")]
        head = (f"{'parameter':<26} {'value':>12} {'± sigma':>10} {'σ all free':>10} "
                f"{'unit':<6} {'verdict':<14}")
        if has_truth:
            head += f" {'truth':>11} {'dev/σ':>7} {'dev %':>8}"
        lines = [head, "-" * len(head)]
        for n in self.names:
            if n in out_of_model:
                continue
            p = self.parameters[n]
            tag = {"fitted": "", "derived": " (derived)", "held": " (held)"}.get(p.role, "")
            verdict = "identified" if p.identified else "NOT identified"
            line = (f"{n:<26} {p.value:>12.5g} {p.std_error:>10.3g} "
                    f"{p.std_error_all_free:>10.3g} {p.unit:<6} {verdict:<14}")
            if has_truth:
                t = "" if p.truth is None else f"{p.truth:.5g}"
                ds = p.deviation_sigma
                dp = p.deviation_percent
                line += (f" {t:>11} {'' if ds is None else f'{ds:+.2f}':>7}"
                         f" {'' if dp is None else f'{dp:+.2f}':>8}")
            lines.append(line + tag)
        if out_of_model:
            lines.append("not in the model (held at the motor's values): "
                         + ", ".join(f"{n} = {self.parameters[n].value:.4g} "
                                     f"{self.parameters[n].unit}" for n in out_of_model))
        lines.append("")
        lines.append(f"chi2 = {self.chi2:.2f} for {self.dof} degrees of freedom "
                     f"({self.n_data} points, {self.n_free} free parameters): reduced chi2 = "
                     f"{self.reduced_chi2:.3f}"
                     + (" (covariance scaled by it)" if self.covariance_scaled else ""))
        if "force_gain_n_per_v" in self.names and "k3_n_per_m" in self.names:
            lines.append("correlation k3-force_gain (physical parametrisation) = "
                         f"{self.correlation_of('k3_n_per_m', 'force_gain_n_per_v'):+.4f}; "
                         "k3-foot_gain (fitted) = "
                         f"{self.correlation_of('k3_n_per_m', 'foot_gain_m_per_v'):+.4f}")
        strong = []
        fitted = [n for n in self.names if self.parameters[n].role != "derived"]
        for i, a in enumerate(fitted):
            for b in fitted[i + 1:]:
                c = self.correlation_of(a, b)
                if math.isfinite(c) and abs(c) >= 0.5:
                    strong.append(f"{a}-{b} {c:+.3f}")
        if strong:
            lines.append("correlations |r| >= 0.5 (held parameters excluded): " + ", ".join(strong))
        lines.append(f"runs: {', '.join(self.runs_used)}; motor: {self.motor_source}; "
                     f"model: {self.model_version}")
        me = self.info.get("model_error") or {}
        if me:
            lines.append(f"model error (simulator's own estimate at the optimum): at most "
                         f"{me['max_m_s'] * 1e3:.3g} mm/s, {me['max_over_sigma']:.2g} of a "
                         f"point's error; {me['n_over_third_sigma']} of {me['n']} points above "
                         "a third of it")
        cf = self.info.get("closed_form_domain") or {}
        if cf:
            where = (f"at {cf['preload_n']:.3g} N, {cf['frequency_hz']:.4g} Hz")
            agree = cf.get("agreement") or {}
            both = (f" (closed form {agree['closed_form_mm_s']:+.3f} mm/s, time domain "
                    f"{agree['time_domain_mm_s']:+.3f} mm/s)" if agree else "")
            lines.append("model: time domain at every point; the closed form (corrected Eq. 16) "
                         + (f"would apply to the fitted motor {where}" if cf.get("applies") else
                            f"would not apply to the fitted motor {where}: "
                            + "; ".join(cf.get("reasons", []))) + both)
            if agree.get("warning"):
                lines.append(f"warning: {agree['warning']}")
        lines += self.format_ladder()
        lines += self.format_misfit()
        for a in self.info.get("advice", []):
            lines.append(f"advice: {a}")
        for w in self.warnings:
            lines.append(f"warning: {w}")
        return "\n".join(lines)
