"""The adaptive declaration of a protocol: what the adaptive loop (:mod:`labrig.adaptive`,
docs/adaptive.md) needs of it, declared on the class as ``adaptive``."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["AdaptiveSpec"]


@dataclass(frozen=True)
class AdaptiveSpec:
    """``setting``: the step key of the manual setting the loop chooses, a model input
    (``preload_n`` or ``load_n``, N); ``target``: the column recording that setting's target;
    ``allowed``: the protocol's method giving the values its range allows (N, ascending);
    ``directions``: the protocol's method giving the directions measured at each (None: one,
    the sign of ``phase_deg``); ``change_cost``: the adaptive option (s) of the bench-time
    model that a change of the setting costs; ``max_points``: the default point limit. What
    a protocol's runs inform is its ``adds_to_fit`` (:class:`labrig.runner.protocol.FitInformation`),
    which the loop names when a target is not reachable from another protocol's points."""

    setting: str | None = None
    target: str | None = None
    allowed: str | None = None
    directions: str | None = None
    change_cost: str = ""
    max_points: int = 24
