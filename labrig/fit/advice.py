"""What to do after a fit: parameters at their bounds, the run that would add the missing
information (each protocol's ``adds_to_fit`` declaration), the preset nearest to the fitted
motor, and where the model misses the data (velocity residuals by run and preload or load
range)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, TypedDict

import numpy as np

from labrig.fit.data import FitData
from labrig.fit.model import Parametrisation
from labrig.runner.protocol import fit_protocols

if TYPE_CHECKING:  # pragma: no cover
    from labrig.fit.ladder import LadderStep

__all__ = ["ResidualRange", "residuals_by_range", "advice", "missing_runs", "nearest_preset"]


class ResidualRange(TypedDict):
    """One range of a run's varied setting (:func:`residuals_by_range`); forces in N."""

    run: str
    protocol: str
    variable: str
    range: str
    low_n: float
    high_n: float
    n: int
    mean_normalized: float
    chi2: float
    chi2_share: float


#: ranges a run's velocity points are split into (equal counts) for :func:`residuals_by_range`
RANGES = 4


def residuals_by_range(residuals: Mapping[str, Sequence[Mapping[str, object]]], chi2: float
                       ) -> list[ResidualRange]:
    """Per run and range of its varied setting (preload in a preload run, load in a
    mechanical run), the used velocity points' count, mean normalised residual and chi2
    (sum of squared normalised residuals; ``chi2_share`` of the fit's ``chi2``)."""
    out: list[ResidualRange] = []
    for run, rows in residuals.items():
        vel = [r for r in rows if r.get("kind") == "velocity" and r.get("used")]
        if not vel:
            continue
        pre = np.array([r["preload_n"] for r in vel])
        load = np.array([r["load_n"] for r in vel])
        variable, values = (("preload", pre) if np.ptp(pre) >= np.ptp(load) else ("load", load))
        z = np.array([r["normalized"] for r in vel])
        order = np.argsort(values, kind="stable")
        for part in np.array_split(order, min(RANGES, len(order))):
            if part.size == 0:
                continue
            lo, hi = float(values[part].min()), float(values[part].max())
            c2 = float(np.sum(z[part] ** 2))
            out.append({"run": run, "protocol": str(vel[0]["protocol"]), "variable": variable,
                        "range": f"{lo:.3g}-{hi:.3g} N", "low_n": lo, "high_n": hi,
                        "n": int(part.size), "mean_normalized": float(np.mean(z[part])),
                        "chi2": c2, "chi2_share": c2 / chi2 if chi2 > 0 else 0.0})
    return out


def nearest_preset(par: Parametrisation, u: np.ndarray, names: list[str]) -> tuple[str, float]:
    """The shipped motor preset closest to the fitted motor over the fitted coordinates
    ``names`` (distance: rms of each coordinate's difference in units of its row's ``scale``),
    and that distance."""
    from labrig.physics.params import load_motor, preset_names

    values = par.values(u)
    best, dist = "", math.inf
    for name in preset_names():
        m = load_motor(name)
        d2, k = 0.0, 0
        for q in par.table:
            if q.name not in names or not q.motor_field:
                continue
            a, b = values[q.name], float(getattr(m, q.motor_field))
            if q.transform == "log":
                if a <= 0 or b <= 0:
                    continue
                d = math.log(a / b) / q.scale
            else:
                d = (a - b) / q.scale
            d2 += d * d
            k += 1
        if k and math.sqrt(d2 / k) < dist:
            best, dist = name, math.sqrt(d2 / k)
    return best, dist


def missing_runs(data: FitData) -> list[str]:
    """One line per protocol declaring what its run adds to a fit (``adds_to_fit``) of which
    ``data`` holds no run, in campaign order: a velocity protocol's runs by their ``protocol``
    column, an amplitude protocol's by any amplitude point."""
    present = set(data.velocity["protocol"]) if len(data.velocity) else set()
    out = []
    known = list(fit_protocols().values())
    for cls in sorted(known, key=lambda c: (c.campaign_order is None, c.campaign_order or 0,
                                            known.index(c))):
        adds = cls.adds_to_fit
        has_run = len(data.amplitude) > 0 if cls.fit_role == "amplitude" else cls.name in present
        if adds is None or has_run:
            continue
        where = ", ".join(x for x in (cls.figure, adds.how) if x)
        article = "an" if cls.name[:1] in "aeiou" else "a"
        out.append(f"add {article} {cls.name} run{f' ({where})' if where else ''}: {adds.why}")
    return out


def advice(par: Parametrisation, u: np.ndarray, data: FitData, free_names: list[str],
           identified: dict[str, bool], failed: bool, misfit: Sequence[ResidualRange],
           ladder: Sequence[LadderStep]) -> list[str]:
    """One line per thing to do (module docstring); empty for a good fit with every fitted
    parameter identified."""
    out = []
    values = par.values(u)
    for q in par.table:
        if q.name not in free_names:
            continue
        lo, hi = q.physical_bounds(par.start[q.name])
        v = values[q.name]
        for side, b in (("lower", lo), ("upper", hi)):
            if math.isfinite(b) and abs(v - b) <= 1e-6 * max(abs(b), abs(v), 1e-30) + (
                    1e-12 if b == 0 else 0.0):
                out.append(f"{q.name} is at its {side} bound {b:.4g} {q.unit}: the best model "
                           "lies outside the physical range searched")
    not_identified = [n for n in free_names if not identified.get(n, True)]
    if not_identified or failed:
        out += missing_runs(data)
    if failed and misfit:
        worst = max(misfit, key=lambda r: r["chi2"])
        side = "slower" if worst["mean_normalized"] < 0 else "faster"
        out.append(f"the model misses most in {worst['run']} ({worst['protocol']}) at "
                   f"{worst['variable']} {worst['range']}: the data are {side} than the model "
                   f"there (mean {worst['mean_normalized']:+.1f} sigma, "
                   f"{100 * worst['chi2_share']:.0f} % of chi2)")
        base = ladder[0].chi2 if ladder else math.nan
        tried = [s for s in ladder[1:] if math.isfinite(s.chi2)]
        if tried:
            gains = ", ".join(f"{s.term} {s.chi2 - base:+.3g}" for s in tried)
            out.append(f"chi2 change of each term the ladder tried ({gains}): no term a real "
                       "bench adds (docs/physics.md) accounts for this region")
    if free_names:
        name, dist = nearest_preset(par, u, free_names)
        if name:
            out.append(f"nearest motor preset to the fitted motor: {name} (rms distance "
                       f"{dist:.2g} coordinate scales over {', '.join(free_names)})")
    return out
