"""Fixed-gain high-voltage amplifier driving a capacitive piezo stack (docs/instruments.md,
"High-voltage amplifier"; not in the paper, which does not name its amplifier).

The stage, in order: gain; first-order bandwidth roll-off (AC only, DC passes at full gain);
current limit -- a stack is a capacitor ``C``, the peak current of ``V sin(wt)`` is ``C w V``,
so the amplitude cannot exceed ``I_lim / (C w)``; finally the output range clips the waveform.
Simplifications: the current-limited output is kept sinusoidal at the reduced amplitude (a real
slew-limited stage makes a triangle-like wave); a clipped waveform is reported by its mean and
the amplitude of its fundamental (its phase is unchanged, clipping ``g(sin wt)`` adds no cosine
term), with flags saying harmonics are present.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labrig.physics.kinematics import StackDrive

__all__ = ["AmplifierSpec", "AmplifierOutput", "amplifier_output", "stack_voltage", "stack_drive"]

_N_CLIP = 8192  # samples per cycle for the fundamental of a clipped sine


@dataclass(frozen=True)
class AmplifierSpec:
    """HV amplifier and its load: gain (V/V), output range (V), current limit (A), first-order
    bandwidth (Hz, -3 dB), stack capacitance (F)."""

    gain_v_per_v: float = 20.0
    output_min_v: float = -20.0
    output_max_v: float = 150.0
    current_limit_a: float = 1.0
    bandwidth_hz: float = 20e3
    load_capacitance_f: float = 0.5e-6

    def __post_init__(self) -> None:
        for name in ("gain_v_per_v", "output_min_v", "output_max_v", "current_limit_a",
                     "bandwidth_hz", "load_capacitance_f"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
                raise ValueError(f"AmplifierSpec.{name} must be a number, got {v!r}")
        for name, unit in (("gain_v_per_v", "V/V"), ("current_limit_a", "A"),
                           ("bandwidth_hz", "Hz"), ("load_capacitance_f", "F")):
            if not getattr(self, name) > 0:
                raise ValueError(f"AmplifierSpec.{name} = {getattr(self, name)!r} is outside the "
                                 f"allowed range (0, inf) {unit}")
        if not (math.isfinite(self.output_min_v) and math.isfinite(self.output_max_v)
                and self.output_min_v < self.output_max_v):
            raise ValueError(f"AmplifierSpec.output_max_v = {self.output_max_v!r} must be finite "
                             f"and above output_min_v = {self.output_min_v!r} V")


@dataclass(frozen=True)
class AmplifierOutput:
    """Stack voltage produced by the amplifier: ``offset_v + amplitude_v sin(wt - phase_lag_rad)``
    (fundamental and mean if clipped), with what limited it."""

    amplitude_v: float
    offset_v: float
    phase_lag_rad: float
    unlimited_amplitude_v: float  # after gain and roll-off, before the current limit
    peak_current_a: float  # C w amplitude_v of the delivered (pre-clip) sine
    current_limited: bool
    clipped_low: bool
    clipped_high: bool

    @property
    def clipped(self) -> bool:
        return self.clipped_low or self.clipped_high


def amplifier_output(spec: AmplifierSpec, gen_amplitude_v: float, gen_offset_v: float,
                     frequency_hz: float) -> AmplifierOutput:
    """Stack voltage for a generator sine of ``gen_amplitude_v`` (zero-to-peak, V) on
    ``gen_offset_v`` (V) at ``frequency_hz`` (Hz), with limiting flags."""
    for name, v in (("gen_amplitude_v", gen_amplitude_v), ("gen_offset_v", gen_offset_v),
                    ("frequency_hz", frequency_hz)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v!r}")
    if gen_amplitude_v < 0:
        raise ValueError(f"gen_amplitude_v = {gen_amplitude_v!r} is outside the allowed range "
                         "[0, inf) V")
    if not frequency_hz > 0:
        raise ValueError(f"frequency_hz = {frequency_hz!r} is outside the allowed range (0, inf) Hz")
    ratio = frequency_hz / spec.bandwidth_hz
    amp = spec.gain_v_per_v * gen_amplitude_v / math.sqrt(1.0 + ratio ** 2)
    lag = math.atan(ratio)
    offset = spec.gain_v_per_v * gen_offset_v
    cw = spec.load_capacitance_f * 2.0 * math.pi * frequency_hz
    amp_i = min(amp, spec.current_limit_a / cw)
    limited = amp_i < amp
    lo, hi = spec.output_min_v, spec.output_max_v
    clip_lo, clip_hi = offset - amp_i < lo, offset + amp_i > hi
    if clip_lo or clip_hi:
        th = 2.0 * math.pi * np.arange(_N_CLIP) / _N_CLIP
        g = np.clip(offset + amp_i * np.sin(th), lo, hi)
        out_offset = float(g.mean())
        out_amp = float(2.0 * np.mean(g * np.sin(th)))
    else:
        out_offset, out_amp = offset, amp_i
    return AmplifierOutput(out_amp, out_offset, lag, amp, cw * amp_i, limited, clip_lo, clip_hi)


def stack_voltage(spec: AmplifierSpec, gen_amplitude_v: float, gen_offset_v: float,
                  frequency_hz: float) -> tuple[float, float, float]:
    """``(amplitude_v, offset_v, phase_lag_rad)`` of the stack voltage: gain, first-order roll-off,
    current limit ``V <= I_lim / (C w)``, then output-range clipping (see
    :func:`amplifier_output` for the flags reporting limiting and clipping)."""
    out = amplifier_output(spec, gen_amplitude_v, gen_offset_v, frequency_hz)
    return out.amplitude_v, out.offset_v, out.phase_lag_rad


def stack_drive(spec: AmplifierSpec, frequency_hz: float, gen_amplitude_v: float,
                gen_offset_v: float, phase_deg: float = 90.0) -> StackDrive:
    """The :class:`StackDrive` two identical amplifier channels make from a generator pair of equal
    amplitude and offset, channel 2 at ``phase_deg`` after channel 1 (both lag equally)."""
    out = amplifier_output(spec, gen_amplitude_v, gen_offset_v, frequency_hz)
    lag = math.degrees(out.phase_lag_rad)
    return StackDrive(frequency_hz, out.amplitude_v, out.amplitude_v, out.offset_v, out.offset_v,
                      -lag, phase_deg - lag)
