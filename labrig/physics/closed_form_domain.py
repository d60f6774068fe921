"""Where the closed form (corrected Eq. 16, :mod:`labrig.physics.thrust`) predicts the time
domain: a heavy mover, a rigid tangential contact and a drive away from the longitudinal modes
(docs/physics-numerics.md, "The closed form's domain").

The cycle-averaged thrust assumes a mover whose velocity does not change within a cycle (ripple
``mu (F0 + |dF|) / (M w^2 x_P)`` of the peak tip speed), a contact point that moves with the tip
(elastic stick displacement ``mu (F0 + |dF|) / k_x`` of the stroke ``x_P``) and a contact force
that is the linear response's (a drive near a mode lets the contact's nonlinearity move the
modes: the relative distance ``|f / f_i - 1|`` to every undamped mode)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from labrig.physics import longitudinal
from labrig.physics.kinematics import StackDrive, tip_motion
from labrig.physics.params import MotorParams

__all__ = ["ClosedFormDomain", "closed_form_domain", "MAX_RIPPLE", "MAX_STICK_RATIO",
           "MIN_MODE_DISTANCE", "AGREEMENT_TOLERANCE", "AGREEMENT_FLOOR_TIP_SPEED"]

#: largest mover velocity ripple over a cycle, in units of the peak tip speed
MAX_RIPPLE = 0.05
#: largest elastic stick displacement of the tangential contact, in units of the stroke x_P
MAX_STICK_RATIO = 0.05
#: smallest relative distance of the drive frequency from every longitudinal mode
MIN_MODE_DISTANCE = 0.1
#: relative difference closed form / time domain beyond which ``labrig model summary`` warns,
#: with an absolute floor in units of the peak tip speed
AGREEMENT_TOLERANCE = 0.05
AGREEMENT_FLOOR_TIP_SPEED = 0.01


@dataclass(frozen=True)
class ClosedFormDomain:
    """``ok``: all three criteria hold; ``reasons``: one line per failed criterion;
    ``ripple`` (fraction of the tip speed), ``stick_ratio`` (fraction of x_P),
    ``mode_distance`` (relative, nearest mode ``nearest_mode_hz``). Unpacks as
    ``ok, reasons = closed_form_domain(...)``."""

    ok: bool
    reasons: tuple[str, ...]
    ripple: float
    stick_ratio: float
    mode_distance: float
    nearest_mode_hz: float

    def __iter__(self) -> Iterator:
        return iter((self.ok, self.reasons))

    def to_dict(self) -> dict:
        """Plain dict (JSON) with the thresholds."""
        return {"applies": self.ok, "reasons": list(self.reasons),
                "mover_ripple_of_tip_speed": self.ripple, "max_mover_ripple": MAX_RIPPLE,
                "stick_displacement_of_stroke": self.stick_ratio,
                "max_stick_displacement": MAX_STICK_RATIO,
                "mode_distance_relative": self.mode_distance,
                "nearest_mode_hz": self.nearest_mode_hz,
                "min_mode_distance": MIN_MODE_DISTANCE}


def closed_form_domain(params: MotorParams, drive: StackDrive, preload_n: float
                       ) -> ClosedFormDomain:
    """Whether the closed form applies to ``params`` under ``drive`` at ``preload_n`` (N)."""
    if not (math.isfinite(preload_n) and preload_n >= 0):
        raise ValueError(f"preload_n = {preload_n!r} is outside the allowed range [0, inf) N")
    x_p = tip_motion(params, drive).lateral_amplitude_m
    w = drive.omega_rad_s
    df = longitudinal.contact_force_amplitude_n(params, drive)
    peak_friction = params.mu * (preload_n + abs(df))
    ripple = (peak_friction / (params.mover_mass_kg * w * w * x_p) if x_p > 0 else 0.0)
    kx = params.tangential_stiffness_n_per_m
    stick = 0.0 if math.isinf(kx) or x_p == 0 else peak_friction / (kx * x_p)
    modes = np.asarray(longitudinal.modes(params)[0], dtype=float)
    dist = np.abs(drive.frequency_hz / modes - 1.0)
    i = int(np.argmin(dist))
    reasons = []
    if ripple > MAX_RIPPLE:
        reasons.append(f"light mover: velocity ripple {ripple:.3f} of the tip speed > "
                       f"{MAX_RIPPLE:g} (mover mass {params.mover_mass_kg:g} kg)")
    if stick > MAX_STICK_RATIO:
        reasons.append(f"tangential compliance: elastic stick {stick:.3f} of the stroke x_P > "
                       f"{MAX_STICK_RATIO:g} (k_x {kx:.3g} N/m)")
    if dist[i] < MIN_MODE_DISTANCE:
        reasons.append(f"near a mode: {drive.frequency_hz:g} Hz is {100 * dist[i]:.1f} % from "
                       f"the {modes[i]:.1f} Hz mode (< {100 * MIN_MODE_DISTANCE:g} %)")
    return ClosedFormDomain(not reasons, tuple(reasons), float(ripple), float(stick),
                            float(dist[i]), float(modes[i]))
