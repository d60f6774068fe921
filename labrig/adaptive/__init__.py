"""Adaptive runs: each next point chosen by the fit's expected gain per second of bench time
(docs/adaptive.md)."""

from labrig.adaptive.options import AdaptiveOptions, parse_duration_s, parse_targets
from labrig.adaptive.protocols import ADAPTIVE_PROTOCOLS, adaptive_class, is_adaptive

__all__ = ["AdaptiveOptions", "parse_targets", "parse_duration_s", "ADAPTIVE_PROTOCOLS",
           "adaptive_class", "is_adaptive"]
