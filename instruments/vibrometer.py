"""Laser vibrometer as one instrument: a Polytec controller plus the oscilloscope that digitizes
its analog decoder outputs (the paper's foot-vibration measurement, Fig. 19).

The controller sets the decoder range; the scope records the velocity output (and the
displacement output where the controller has a displacement decoder); the drive-frequency
amplitude and phase come from a least-squares sine/cosine fit over whole cycles (a lock-in).
The phase is measured against drive channel 1: a third scope channel (bench key
``reference_channel``) records the HV amplifier's voltage monitor of stack 1 (or generator
channel 1 through a tee) in the same record, and the foot's phase is taken relative to that
sine's, so neither the scope's trigger instant nor the time since the generator's ``PHAS:SYNC``
enters it.
No emulator of its own: its registration (bench-file section ``[vibrometer]``, at the bottom)
wires the two instruments' emulators together (the scope's input functions read the controller
emulator's outputs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from labrig.bench.registry import (MAX_BAUD, MAX_TIMEOUT_S, REQUIRED, DriverContext,
                                   EmulatorContext, Endpoint, InstrumentSpec, Key, SectionValues,
                                   integer, number, register, text)
from labrig.emulator import Emulator
from labrig.instruments.keysight_infiniivision import InfiniiVisionEmulator, InfiniiVisionScope
from labrig.instruments.keysight_infiniivision.emulator import InputFunction
from labrig.instruments.polytec_ofv5000 import (OUTPUT_LIMIT_V, PolytecOFV5000,
                                                PolytecOFV5000Emulator)

__all__ = ["Vibrometer", "VibrometerTrace", "fit_sine", "whole_cycles"]


def whole_cycles(t_s: np.ndarray, frequency_hz: float) -> int:
    """Number of leading samples spanning the largest whole number of periods (>= 1 period)."""
    n = len(t_s)
    if n < 2:
        raise ValueError(f"need at least 2 samples, got {n}")
    dt = float(t_s[1] - t_s[0])
    cycles = math.floor(n * dt * frequency_hz + 1e-9)
    if cycles < 1:
        raise ValueError(f"record of {n * dt:g} s holds less than one period at "
                         f"frequency_hz = {frequency_hz:g}; lengthen the time window")
    return min(n, int(round(cycles / (frequency_hz * dt))))


def fit_sine(t_s: np.ndarray, y: np.ndarray, frequency_hz: float) -> tuple[float, float, float]:
    """Least-squares fit ``y = A sin(2 pi f t + phi) + c`` over whole cycles (a lock-in).

    Returns ``(A, phi_rad, c)`` with A >= 0 and phi in (-pi, pi].
    """
    if not frequency_hz > 0:
        raise ValueError(f"frequency_hz = {frequency_hz!r} must be > 0")
    n = whole_cycles(t_s, frequency_hz)
    w_t = 2 * math.pi * frequency_hz * np.asarray(t_s[:n], dtype=float)
    design = np.column_stack([np.sin(w_t), np.cos(w_t), np.ones(n)])
    (a, b, c), *_ = np.linalg.lstsq(design, np.asarray(y[:n], dtype=float), rcond=None)
    return float(math.hypot(a, b)), float(math.atan2(b, a)), float(c)


def _wrap(phase_rad: float) -> float:
    """Into (-pi, pi]."""
    return float(math.pi - (math.pi - phase_rad) % (2 * math.pi))


@dataclass(frozen=True)
class VibrometerTrace:
    """One vibrometer record (SI units).

    ``velocity_m_s = velocity_amplitude_m_s * sin(2 pi f t + record_velocity_phase_rad) + ...``
    with ``t`` = ``t_s`` (the scope record's time, zero at its trigger);
    ``amplitude_m = velocity_amplitude_m_s / (2 pi f)`` is the displacement amplitude at the
    drive frequency and ``phase_rad = velocity_phase_rad - pi/2`` its phase (sine convention).

    ``phase_reference`` says what ``velocity_phase_rad`` and ``phase_rad`` are relative to:
    ``"drive"``: the drive-frequency sine on the reference channel (its phase at the record's
    time zero is ``reference_phase_rad``), so ``velocity_phase_rad = record_velocity_phase_rad -
    reference_phase_rad``; ``"trigger"``: no reference channel, phases relative to the record's
    time zero (meaningful only if the scope triggers on the drive); ``"none"``: the reference
    channel carries no sine (not wired, drive off): both phases and ``reference_phase_rad`` NaN.
    ``displacement_source`` is ``"decoder"`` or ``"integrated"`` (velocity integrated, mean
    removed). ``overrange``: the controller's flag (or, without one, the velocity output
    reaching +-10 V); ``scope_clipped``: the scope's codes hit a rail on the velocity channel.
    """

    t_s: np.ndarray
    velocity_m_s: np.ndarray
    displacement_m: np.ndarray
    frequency_hz: float
    velocity_amplitude_m_s: float
    velocity_phase_rad: float
    amplitude_m: float
    phase_rad: float
    velocity_range_mm_s_per_v: float
    signal_level: int
    overrange: bool
    scope_clipped: bool
    displacement_source: str
    phase_reference: str
    reference_phase_rad: float
    record_velocity_phase_rad: float


class Vibrometer:
    """Vibrometer = Polytec controller + InfiniiVision scope channels.

    ``velocity_channel`` takes the velocity decoder output; ``displacement_channel`` the
    displacement decoder output (used only if the controller has a displacement decoder; ``None``
    to never use it); ``reference_channel`` (optional) a drive-frequency sine in phase with
    the drive (e.g. the HV amplifier's voltage monitor of stack 1, or generator channel 1 through
    a tee), making phases relative to it; it is recorded AC-coupled at
    ``reference_scale_v_per_div`` (V/div). Only the fundamental's phase is used, so a reference
    that clips on the scope still gives the right phase.
    """

    #: a reference fundamental below this fraction of the channel's full scale is "no signal"
    REFERENCE_MIN_FRACTION = 1e-3

    def __init__(self, controller: PolytecOFV5000, scope: InfiniiVisionScope,
                 velocity_channel: int = 1, displacement_channel: int | None = 2, *,
                 reference_channel: int | None = None,
                 reference_scale_v_per_div: float = 1.0) -> None:
        chans = [c for c in (velocity_channel, displacement_channel, reference_channel)
                 if c is not None]
        if len(set(chans)) != len(chans):
            raise ValueError(f"velocity_channel, displacement_channel and reference_channel must "
                             f"differ, got {velocity_channel}, {displacement_channel}, "
                             f"{reference_channel}")
        self.controller = controller
        self.scope = scope
        self.velocity_channel = velocity_channel
        self.displacement_channel = (displacement_channel if controller.has_displacement_decoder
                                     else None)
        self.reference_channel = reference_channel
        if not reference_scale_v_per_div > 0:
            raise ValueError(f"reference_scale_v_per_div = {reference_scale_v_per_div!r} V/div "
                             "must be > 0")
        self.reference_scale_v_per_div = float(reference_scale_v_per_div)
        self._velocity_scale: float | None = None
        self._velocity_range: float | None = None
        self._displacement_scale: float | None = None

    @property
    def channels(self) -> tuple[int, ...]:
        return tuple(c for c in (self.velocity_channel, self.displacement_channel,
                                 self.reference_channel) if c is not None)

    # -- setup -----------------------------------------------------------------------------
    def configure(self, velocity_range_mm_s_per_v: float, time_window_s: float, points: int, *,
                  channel_scale_v_per_div: float = 2.5,
                  reference_scale_v_per_div: float | None = None) -> None:
        """Set the decoder range, a ``time_window_s`` record of ``points`` samples, and DC-coupled
        decoder channels (``channel_scale_v_per_div`` = 2.5 puts the decoder's +-10 V on the 8
        divisions); the reference channel AC-coupled at ``reference_scale_v_per_div`` (default:
        the vibrometer's own)."""
        if not time_window_s > 0:
            raise ValueError(f"time_window_s = {time_window_s!r} must be > 0")
        self.set_range(velocity_range_mm_s_per_v)
        self.scope.time_scale_s_per_div = time_window_s / 10.0
        for c in self.channels:
            ch = self.scope.ch[c]
            ref = c == self.reference_channel
            ch.coupling = "AC" if ref else "DC"
            ch.offset_v = 0.0
            ch.scale_v_per_div = ((reference_scale_v_per_div or self.reference_scale_v_per_div)
                                  if ref else channel_scale_v_per_div)
        self.scope.setup_waveform(points)
        if self.displacement_channel is not None:
            self._displacement_scale = self.controller.displacement_scale_m_per_v

    def set_range(self, velocity_range_mm_s_per_v: float) -> None:
        """Set the velocity decoder range and remember its scale (read back unless the
        controller already verified the setting)."""
        self.controller.velocity_range_mm_s_per_v = velocity_range_mm_s_per_v
        self._velocity_range = (float(velocity_range_mm_s_per_v)
                                if self.controller.verify_settings
                                else float(self.controller.velocity_range_mm_s_per_v))
        self._velocity_scale = self._velocity_range * 1e-3

    # -- measurement -----------------------------------------------------------------------
    def measure(self, frequency_hz: float) -> VibrometerTrace:
        """Acquire once and fit the drive-frequency component (``frequency_hz``)."""
        if not frequency_hz > 0:
            raise ValueError(f"frequency_hz = {frequency_hz!r} must be > 0")
        if self._velocity_scale is None:
            self._velocity_range = float(self.controller.velocity_range_mm_s_per_v)
            self._velocity_scale = self._velocity_range * 1e-3
        self.scope.digitize(*self.channels)
        t_s, v_volts = self.scope.read_waveform(self.velocity_channel)
        pre = self.scope.last_preamble
        scope_clipped = False
        if pre is not None and v_volts.size:
            lo = (0 - pre.y_reference) * pre.y_increment + pre.y_origin
            hi = (65535 - pre.y_reference) * pre.y_increment + pre.y_origin
            tol = 0.5 * pre.y_increment
            scope_clipped = bool(v_volts.min() <= lo + tol or v_volts.max() >= hi - tol)
        velocity = v_volts * self._velocity_scale
        if self.displacement_channel is not None:
            if self._displacement_scale is None:
                self._displacement_scale = self.controller.displacement_scale_m_per_v
            _, d_volts = self.scope.read_waveform(self.displacement_channel)
            displacement = d_volts * self._displacement_scale
            source = "decoder"
        else:
            displacement = _integrate(t_s, velocity)
            source = "integrated"
        v_amp, record_phase, _ = fit_sine(t_s, velocity, frequency_hz)
        v_phase, ref_phase, reference = record_phase, 0.0, "trigger"
        if self.reference_channel is not None:
            t_ref, ref = self.scope.read_waveform(self.reference_channel)
            ref_amp, ref_phase, _ = fit_sine(t_ref, ref, frequency_hz)
            ref_pre = self.scope.last_preamble
            full_scale = (65536 * ref_pre.y_increment if ref_pre is not None
                          else 8 * self.reference_scale_v_per_div)
            if ref_amp >= self.REFERENCE_MIN_FRACTION * full_scale:
                v_phase, reference = _wrap(record_phase - ref_phase), "drive"
            else:
                v_phase = ref_phase = math.nan
                reference = "none"
        if self.controller.has_overrange_status:
            overrange = self.controller.is_overrange()
        else:
            overrange = bool(v_volts.size and np.max(np.abs(v_volts)) >= OUTPUT_LIMIT_V * 0.999)
        level = self.controller.signal_level
        return VibrometerTrace(
            t_s=t_s, velocity_m_s=velocity, displacement_m=displacement,
            frequency_hz=float(frequency_hz), velocity_amplitude_m_s=v_amp,
            velocity_phase_rad=v_phase, amplitude_m=v_amp / (2 * math.pi * frequency_hz),
            phase_rad=_wrap(v_phase - math.pi / 2) if math.isfinite(v_phase) else math.nan,
            velocity_range_mm_s_per_v=float(self._velocity_range or 0.0),
            signal_level=level, overrange=overrange, scope_clipped=scope_clipped,
            displacement_source=source, phase_reference=reference,
            reference_phase_rad=ref_phase, record_velocity_phase_rad=record_phase)

    def autorange(self, frequency_hz: float, *, headroom: float = 0.8,
                  max_tries: int | None = None) -> float:
        """Pick the finest velocity range that does not over-range; return it (mm/s/V).

        Measures at the coarsest range, moves to the finest range keeping the peak output below
        ``headroom`` x 10 V, then steps coarser while the controller reports over-range, at most
        ``max_tries`` measurements in all (default: number of ranges + 1). The controller is left
        at the returned range.
        """
        if not 0 < headroom <= 1:
            raise ValueError(f"headroom = {headroom!r} must be in (0, 1]")
        ranges = sorted(self.controller.velocity_ranges_mm_s_per_v)
        tries = len(ranges) + 1 if max_tries is None else int(max_tries)
        if tries < 1:
            raise ValueError(f"max_tries = {max_tries!r} must be >= 1")
        i = len(ranges) - 1
        self.set_range(ranges[i])
        trace = self.measure(frequency_hz)
        tries -= 1
        if trace.overrange:
            return ranges[i]
        peak_mm_s = float(np.max(np.abs(trace.velocity_m_s))) * 1e3
        needed = peak_mm_s / (headroom * OUTPUT_LIMIT_V)
        i = next((k for k, r in enumerate(ranges) if r >= needed), len(ranges) - 1)
        self.set_range(ranges[i])
        while tries > 0 and i < len(ranges) - 1:
            trace = self.measure(frequency_hz)
            tries -= 1
            if not trace.overrange:
                break
            i += 1
            self.set_range(ranges[i])
        return ranges[i]


def _integrate(t_s: np.ndarray, velocity_m_s: np.ndarray) -> np.ndarray:
    """Cumulative trapezoid integral of velocity, mean removed (m)."""
    if velocity_m_s.size < 2:
        return np.zeros_like(velocity_m_s)
    dt = np.diff(t_s)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (velocity_m_s[1:] + velocity_m_s[:-1]) * dt)])
    return x - x.mean()


# -- the bench: [vibrometer] = Polytec controller (serial) + InfiniiVision scope (VISA) --------

def _driver(ctx: DriverContext) -> Vibrometer:
    v = ctx.values
    return Vibrometer(PolytecOFV5000(ctx.transports["vibrometer_controller"]),
                      InfiniiVisionScope(ctx.transports["scope"]), integer(v, "velocity_channel"),
                      integer(v, "displacement_channel") or None,
                      reference_channel=integer(v, "reference_channel") or None,
                      reference_scale_v_per_div=number(v, "reference_scale_v_per_div"))


#: what the reference channel can be wired to -> the world's signal (generator volts, or
#: stack volts the amplifier's monitor scales by ``reference_gain_v_per_v``)
REFERENCE_SIGNALS = {"stack_monitor": "stack_voltage_v", "generator": "generator_output_v"}


def _reference_input(signal: str, gain_v_per_v: float) -> InputFunction:
    """Scope input (V) of a reference channel on drive channel 1's ``signal``."""
    field = REFERENCE_SIGNALS[signal]
    return lambda acq: gain_v_per_v * np.asarray(getattr(acq, field))[0]


def _emulators(ctx: EmulatorContext) -> Mapping[str, Emulator]:
    v = ctx.values
    controller = PolytecOFV5000Emulator(
        ctx.world, velocity_range_mm_s_per_v=number(v, "velocity_range_mm_s_per_v"))
    inputs: dict[int, InputFunction] = {integer(v, "velocity_channel"):
                                        controller.velocity_output_v}
    if displacement := integer(v, "displacement_channel"):
        inputs[displacement] = controller.displacement_output_v
    if reference := integer(v, "reference_channel"):
        inputs[reference] = _reference_input(text(v, "reference_signal"),
                                             number(v, "reference_gain_v_per_v"))
    return {"vibrometer_controller": controller, "scope": InfiniiVisionEmulator(ctx.world, inputs)}


def _check(values: SectionValues, sections: Mapping[str, SectionValues]) -> list[str]:
    keys = [k for k in ("velocity_channel", "displacement_channel", "reference_channel")
            if values[k]]
    return [f"[vibrometer] {a} and {b} are both {values[a]}: they must differ "
            f"(0: no displacement / reference channel)"
            for i, a in enumerate(keys) for b in keys[i + 1:] if values[a] == values[b]]


def _reading(vib: Vibrometer) -> str:
    ctrl = vib.controller
    return (f"range {ctrl.velocity_range_mm_s_per_v:g} mm/s/V, "
            f"signal level {ctrl.signal_level}")


register(InstrumentSpec(
    model="polytec_ofv5000", section="vibrometer", role="vibrometer",
    title="Polytec OFV-5000 controller (RS-232) + Keysight InfiniiVision scope on its outputs",
    keys={
        "controller": Key(str, REQUIRED, "serial port of the Polytec OFV-5000, or 'sim'"),
        "controller_baudrate": Key(int, 115200, "controller baud rate", lo=1, hi=MAX_BAUD),
        "scope": Key(str, REQUIRED, "VISA resource of the oscilloscope, or 'sim'"),
        "velocity_channel": Key(int, 1, "scope channel on the velocity output", lo=1, hi=4),
        "displacement_channel": Key(int, 2, "scope channel on the displacement output (0: none)",
                                    lo=0, hi=4),
        "reference_channel": Key(int, 0, "scope channel on a drive channel 1 signal (the phase "
                                 "reference; 0: none, no phase is measured)",
                                 lo=0, hi=4),
        "reference_scale_v_per_div": Key((int, float), 0.2, "scope scale of the reference "
                                         "channel (AC-coupled)", "V/div", lo=0.001, hi=5.0),
        "reference_signal": Key(str, "stack_monitor", "simulation: what the reference channel "
                                "sees: the HV amplifier's voltage monitor of stack 1, or "
                                "generator channel 1's output (tee)",
                                choices=tuple(REFERENCE_SIGNALS)),
        "reference_gain_v_per_v": Key((int, float), 0.01, "simulation: reference-channel volts per "
                                      "volt of the signal (the monitor's ratio; 1 for a tee)",
                                      "V/V", lo=0, hi=10.0, lo_open=True),
        "velocity_range_mm_s_per_v": Key((int, float), 5.0, "simulation: decoder range at "
                                         "power-on", "mm/s/V", lo=0, hi=10000.0,
                                         lo_open=True),
        "timeout_s": Key((int, float), 5.0, "I/O timeout", "s", lo=0, hi=MAX_TIMEOUT_S,
                         lo_open=True),
    },
    endpoints=(Endpoint("vibrometer_controller", "serial", "controller", "controller_baudrate"),
               Endpoint("scope", "visa", "scope")),
    driver=_driver, emulator=_emulators,
    instruments=lambda vib: {"vibrometer_controller": vib.controller, "scope": vib.scope},
    reading=_reading, check=_check))
