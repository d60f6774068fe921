"""Options of an adaptive run: targets, budget, point limit, criterion, bench-time model.

Parsed from the command line (``--target k3=3%,mu=3%``, ``--budget 30min``, ``--max-points N``)
and stored with the run as protocol parameters (``adaptive_*``), so a resumed run decides as
the interrupted one did (docs/adaptive.md).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from labrig.runner.protocol import Param

__all__ = ["TARGET_NAMES", "parse_targets", "format_targets", "parse_duration_s",
           "ADAPTIVE_PARAMS", "AdaptiveOptions"]

#: target name -> the parameter it means (motor field, SI unit)
TARGET_NAMES = {"k3": "k3_n_per_m", "k3_n_per_m": "k3_n_per_m", "mu": "mu"}
#: the parameters the loop estimates, in coordinate order
ESTIMATED = ("k3_n_per_m", "mu")
UNITS = {"k3_n_per_m": "N/m", "mu": "1"}

_DURATION_UNITS = {"s": 1.0, "sec": 1.0, "min": 60.0, "m": 60.0, "h": 3600.0, "hr": 3600.0}


def parse_targets(text: str) -> dict[str, float]:
    """``"k3=3%,mu=0.03"`` -> ``{"k3_n_per_m": 0.03, "mu": 0.03}`` (relative 1-sigma goals);
    ``ValueError`` naming ``--target`` and what it allows."""
    out: dict[str, float] = {}
    allowed = "NAME=PERCENT% or NAME=FRACTION, NAME one of k3, mu, e.g. k3=3%,mu=3%"
    for item in (s.strip() for s in str(text).split(",")):
        if not item:
            continue
        name, sep, value = item.partition("=")
        key = TARGET_NAMES.get(name.strip())
        if not sep or key is None:
            raise ValueError(f"--target {item!r}: expected {allowed}")
        value = value.strip()
        try:
            rel = float(value[:-1]) / 100.0 if value.endswith("%") else float(value)
        except ValueError:
            raise ValueError(f"--target {item!r}: {value!r} is not a number; expected "
                             f"{allowed}") from None
        if not (math.isfinite(rel) and 0 < rel < 1):
            hint = (f"; {value} is a fraction ({100 * rel:g} %): for {value} % write "
                    f"{name.strip()}={value}%" if math.isfinite(rel) and rel >= 1
                    and not value.endswith("%") else "")
            raise ValueError(f"--target {item!r}: the relative 1-sigma goal must be in (0, 1) "
                             f"(0 %-100 %){hint}")
        out[key] = rel
    if not out:
        raise ValueError(f"--target {text!r}: expected {allowed}")
    return out


def format_targets(targets: dict[str, float]) -> str:
    """The stored form of ``targets`` (``k3=3%,mu=3%``)."""
    short = {"k3_n_per_m": "k3", "mu": "mu"}
    return ",".join(f"{short[k]}={100 * v:g}%" for k, v in targets.items())


def parse_duration_s(text: str) -> float:
    """``"30min"``, ``"1.5h"``, ``"90s"``, ``"600"`` (s) -> seconds; ``ValueError`` naming
    ``--budget``."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*([a-z]*)\s*", str(text))
    if not m or m.group(2) not in ("", *_DURATION_UNITS):
        raise ValueError(f"--budget {text!r}: expected a bench time such as 30min, 1.5h, 90s "
                         "or 600 (seconds)")
    value = float(m.group(1)) * _DURATION_UNITS.get(m.group(2), 1.0)
    if not value > 0:
        raise ValueError(f"--budget {text!r}: must be > 0")
    return value


#: the parameters an adaptive protocol adds to its base protocol's (stored with the run)
ADAPTIVE_PARAMS: tuple[Param, ...] = (
    Param("adaptive", True, "", "adaptive run: the next point is chosen from the fit",
          kind=bool),
    Param("adaptive_target", "k3=3%,mu=3%", "", "relative 1-sigma goals (--target)",
          kind=str, allowed="NAME=P% list, NAME in k3, mu"),
    Param("adaptive_budget_s", 0.0, "s", "bench-time budget (--budget; 0: none)", 0.0, 1e7),
    Param("adaptive_max_points", 30, "", "largest number of points (--max-points)", 1, 10000,
          kind=int),
    Param("adaptive_coarse_points", 3, "", "coarse points spread over the range first", 2, 50,
          kind=int),
    Param("adaptive_criterion", "D", "", "D: log-determinant gain of the targets' covariance; "
          "A: trace gain scaled by the goals", choices=("D", "A")),
    Param("adaptive_motor", "paper", "", "nominal motor (preset or TOML) the loop's fit starts "
          "from and holds the other parameters at", kind=str, allowed="preset name or path"),
    Param("adaptive_candidates", 12, "", "candidate settings over the allowed range", 2, 200,
          kind=int),
    Param("adaptive_preload_change_s", 60.0, "s", "bench-time model: the operator's preload "
          "change and load-cell settling", 0.0, 1e5),
    Param("adaptive_load_change_s", 20.0, "s", "bench-time model: hanging a load and its "
          "settling", 0.0, 1e5),
    Param("adaptive_frequency_change_s", 2.0, "s", "bench-time model: a drive-frequency "
          "change (the generator's and the vibrometer decoder's settling)", 0.0, 1e5),
    Param("adaptive_overhead_s", 1.0, "s", "bench-time model: per point besides settle_s and "
          "window_s (load-cell readings, drive on/off)", 0.0, 1e5),
    Param("adaptive_steps_per_cycle", 100, "", "time steps per drive cycle of the loop's model",
          16, 4000, kind=int),
)


@dataclass(frozen=True)
class AdaptiveOptions:
    """The loop's options, from a protocol's ``adaptive_*`` values."""

    targets: dict[str, float]
    budget_s: float | None
    max_points: int
    coarse_points: int
    criterion: str
    motor: str
    candidates: int
    preload_change_s: float
    load_change_s: float
    frequency_change_s: float
    overhead_s: float
    steps_per_cycle: int

    @classmethod
    def from_values(cls, values: dict) -> AdaptiveOptions:
        budget = float(values["adaptive_budget_s"])
        return cls(targets=parse_targets(values["adaptive_target"]),
                   budget_s=budget if budget > 0 else None,
                   max_points=int(values["adaptive_max_points"]),
                   coarse_points=int(values["adaptive_coarse_points"]),
                   criterion=str(values["adaptive_criterion"]),
                   motor=str(values["adaptive_motor"]),
                   candidates=int(values["adaptive_candidates"]),
                   preload_change_s=float(values["adaptive_preload_change_s"]),
                   load_change_s=float(values["adaptive_load_change_s"]),
                   frequency_change_s=float(values["adaptive_frequency_change_s"]),
                   overhead_s=float(values["adaptive_overhead_s"]),
                   steps_per_cycle=int(values["adaptive_steps_per_cycle"]))
