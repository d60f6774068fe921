"""The measured-bench targets of a motor (docs/physics.md §7; paper Figs. 18-20) from the
time-domain simulator: fastest no-load speed over preload and where, speed and hung-weight
stall at 4 N, residual speed at >= 10 N, longitudinal resonance and flatness over 2.2-3.5 kHz.
All SI (speeds m/s, forces N, frequencies Hz)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from labrig.physics import longitudinal
from labrig.physics.kinematics import StackDrive
from labrig.physics.params import MotorParams

__all__ = ["PRELOADS_N", "Targets", "zero_crossing_load_n", "targets", "targets_from_curves"]

#: preloads (N) of the Fig. 18 curve the targets are read from
PRELOADS_N: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0)


@dataclass(frozen=True)
class Targets:
    """``fastest_speed_m_s`` at ``fastest_preload_n`` over :data:`PRELOADS_N`;
    ``speed_at_4n_m_s``; ``stall_at_4n_n`` (load where the velocity crosses zero);
    ``max_speed_at_10n_or_more_m_s`` (largest |v| at >= 10 N); ``low_preload_speed_m_s``
    (largest speed below 2.5 N) and its ``low_preload_window_spread_m_s``;
    ``resonance_peak_hz``; ``amplitude_change_2200_3500_hz_percent``."""

    fastest_speed_m_s: float
    fastest_preload_n: float
    speed_at_4n_m_s: float
    stall_at_4n_n: float
    max_speed_at_10n_or_more_m_s: float
    low_preload_speed_m_s: float
    low_preload_window_spread_m_s: float
    resonance_peak_hz: float
    amplitude_change_2200_3500_hz_percent: float

    def to_dict(self) -> dict[str, float]:
        """Plain ``{name: float}`` (units in the names)."""
        return {k: float(v) for k, v in asdict(self).items()}


def zero_crossing_load_n(loads_n: np.ndarray, velocity_m_s: np.ndarray) -> float:
    """Load (N) where the velocity first goes from > 0 to <= 0, linearly interpolated; NaN if
    it never does."""
    v = np.asarray(velocity_m_s, dtype=float)
    f = np.asarray(loads_n, dtype=float)
    cross = np.flatnonzero((v[:-1] > 0) & (v[1:] <= 0))
    if not cross.size:
        return float("nan")
    i = int(cross[0])
    return float(f[i] + (f[i + 1] - f[i]) * v[i] / (v[i] - v[i + 1]))


def targets_from_curves(params: MotorParams, preloads_n, steady, stall_at_4n_n: float
                        ) -> Targets:
    """:class:`Targets` from a computed no-load curve: ``steady`` (a
    :class:`~labrig.physics.simulate.SteadyState` over ``preloads_n``, N) and the stall at 4 N
    (N); the 4 N speed is that of the preload nearest to 4 N."""
    pre = np.asarray(preloads_n, dtype=float)
    v = np.asarray(steady.mean_velocity_m_s, dtype=float)
    best = int(np.argmax(v))
    i4 = int(np.argmin(np.abs(pre - 4.0)))
    high = pre >= 10.0
    low = pre < 2.5
    win = getattr(steady, "window_spread_m_s", None)
    win = np.asarray(steady.spread_m_s if win is None else win, dtype=float)
    j = int(np.flatnonzero(low)[np.argmax(v[low])]) if low.any() else best
    return Targets(
        fastest_speed_m_s=float(v[best]), fastest_preload_n=float(pre[best]),
        speed_at_4n_m_s=float(v[i4]), stall_at_4n_n=float(stall_at_4n_n),
        max_speed_at_10n_or_more_m_s=float(np.max(np.abs(v[high]))) if high.any() else 0.0,
        low_preload_speed_m_s=float(v[j]), low_preload_window_spread_m_s=float(win[j]),
        resonance_peak_hz=float(longitudinal.resonance_peak_hz(params)),
        amplitude_change_2200_3500_hz_percent=float(longitudinal.amplitude_change_percent(params)))


def targets(params: MotorParams, drive: StackDrive | None = None,
            preloads_n: tuple[float, ...] = PRELOADS_N, max_load_n: float = 1.2) -> Targets:
    """:class:`Targets` of a motor at ``drive`` (default the paper's 2.5 kHz, 100 Vpp, +50 V,
    90 deg), converged steady states (:func:`labrig.physics.simulate.steady_state`); the stall
    from 25 loads in ``[0, max_load_n]`` N at 4 N."""
    from labrig.physics import simulate  # at call time (a stand-in may replace the module)

    d = StackDrive.symmetric() if drive is None else drive
    pre = np.asarray(preloads_n, dtype=float)
    ss = simulate.speed_vs_preload(params, d, pre)
    loads = np.linspace(0.0, max_load_n, 25)
    stall = zero_crossing_load_n(loads, simulate.thrust_velocity_curve(params, d, 4.0, loads)
                                 .mean_velocity_m_s)
    return targets_from_curves(params, pre, ss, stall)
