"""The high-voltage amplifier and the piezo drive chain generator -> amplifier -> stacks.

Device: the paper's two-channel HV amplifier is not named and has no remote interface
(docs/instruments.md, "High-voltage amplifier"): it is a fixed-gain analog stage known
only from the bench file (gain, output range, current limit, bandwidth, stack capacitance).
:class:`HVAmplifier` therefore talks to nothing; its behaviour under load (current limit,
roll-off, clipping) is simulated by ``labrig.physics.amplifier``, not here.

:class:`PiezoDrive` is what protocols use (the :class:`labrig.roles.Drive` role): stack-level
volts (the paper's 100 Vpp on +50 V), converted to generator volts by the gain, on any
:class:`labrig.roles.FunctionGenerator` (the Keysight 33522B by default): its output range,
minimum amplitude, source impedance and setting validators come from the generator given. It makes a stack voltage outside ``[stack_min_v, stack_max_v]`` impossible
twice over: the software refuses such a level before writing anything, and :meth:`PiezoDrive.arm`
sets the generator's own limits (``SOURn:VOLT:LIM:LOW/HIGH`` = stack limits / gain,
``:LIM:STAT ON``) so a stray command from elsewhere is refused by the instrument too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping, cast

from labrig.bench.registry import (MAX_V, REQUIRED, DriverContext, InstrumentSpec, Key,
                                   SectionValues, WorldParts, number, numbers, register)
from labrig.instrument import InstrumentError, Validator
from labrig.roles import FunctionGenerator, load_factor

__all__ = ["HVAmplifierSettings", "HVAmplifier", "PiezoDrive", "StackLimits"]


@dataclass(frozen=True)
class HVAmplifierSettings:
    """Bench-file description of the HV amplifier (same fields as
    ``labrig.physics.amplifier.AmplifierSpec``): gain (V/V, > 0), output range (V), current
    limit (A), first-order bandwidth (Hz, -3 dB), stack capacitance per channel (F)."""

    gain_v_per_v: float
    output_min_v: float
    output_max_v: float
    current_limit_a: float
    bandwidth_hz: float
    load_capacitance_f: float

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"HVAmplifierSettings.{f.name} must be a finite number, "
                                 f"got {v!r}")
        for name, unit in (("gain_v_per_v", "V/V"), ("current_limit_a", "A"),
                           ("bandwidth_hz", "Hz"), ("load_capacitance_f", "F")):
            if not getattr(self, name) > 0:
                raise ValueError(f"HVAmplifierSettings.{name} = {getattr(self, name)!r} is "
                                 f"outside the allowed range (0, inf) {unit}")
        if not self.output_min_v < self.output_max_v:
            raise ValueError(f"HVAmplifierSettings.output_max_v = {self.output_max_v!r} V must be "
                             f"above output_min_v = {self.output_min_v!r} V")

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, object]) -> HVAmplifierSettings:
        """From a bench-file table; every field required, no unknown keys (each value checked
        a finite number by the constructor)."""
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(mapping) - set(names))
        missing = [n for n in names if n not in mapping]
        if unknown or missing:
            raise ValueError(f"HV amplifier settings: unknown keys {unknown}, missing keys "
                             f"{missing}; expected exactly {names}")
        return cls(**{n: cast(float, mapping[n]) for n in names})


class HVAmplifier:
    """A passive two-channel fixed-gain stage: nothing to connect to, nothing to command.
    Its output follows the generator; its safe state is the generator's."""

    model = "HV amplifier (fixed gain, no remote interface)"
    channel_ids = (1, 2)

    def __init__(self, settings: HVAmplifierSettings | Mapping[str, object], *,
                 name: str = "HV amplifier") -> None:
        self.settings = settings if isinstance(settings, HVAmplifierSettings) \
            else HVAmplifierSettings.from_mapping(settings)
        self.name = name

    @property
    def gain_v_per_v(self) -> float:
        return self.settings.gain_v_per_v

    def stack_v(self, generator_v: float) -> float:
        """Ideal stack voltage (V) for a generator voltage (V): gain only, no limits."""
        return generator_v * self.settings.gain_v_per_v

    def generator_v(self, stack_v: float) -> float:
        """Generator voltage (V) that ideally gives ``stack_v`` (V) at the stack."""
        return stack_v / self.settings.gain_v_per_v

    def identify(self) -> str:
        s = self.settings
        return (f"{self.name}: passive, {s.gain_v_per_v:g} V/V, output [{s.output_min_v:g}, "
                f"{s.output_max_v:g}] V, {s.current_limit_a:g} A, {s.bandwidth_hz:g} Hz, "
                f"{s.load_capacitance_f:g} F per channel")

    def safe_state(self) -> None:
        """Nothing to do: the amplifier has no controls (make the generator safe instead)."""

    def close(self) -> None:
        """Nothing to release."""

    def __repr__(self) -> str:
        return f"HVAmplifier({self.settings!r})"


def _number(label: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{label} must be a finite number, got {value!r}")
    return float(value)


class PiezoDrive:
    """Generator -> HV amplifier -> the two stacks, commanded in stack volts.

    ``stack_min_v``/``stack_max_v`` (V) bound the voltage any stack may see; the usable window
    is their intersection with the amplifier's output range and the generator's output range
    times the gain (:attr:`stack_window_v`). ``generator_load_ohm`` is the ``OUTP:LOAD`` the
    drive sets (default ``math.inf``: an amplifier input is high impedance, so the generator's
    displayed volts are the volts at the amplifier input).

    Nothing is written by the constructor; :meth:`arm` (called by the first :meth:`apply`)
    turns the outputs off and sets the generator's voltage limits on both channels.
    """

    #: read-back of the generator's limits may differ by its resolution, not more (V)
    limit_readback_tolerance_v = 1e-3

    def __init__(self, generator: FunctionGenerator, amplifier: HVAmplifierSettings | HVAmplifier
                 | Mapping[str, object], stack_min_v: float, stack_max_v: float, *,
                 channels: tuple[int, ...] = (1, 2),
                 generator_load_ohm: float = math.inf) -> None:
        self.generator = generator
        self.amplifier = amplifier if isinstance(amplifier, HVAmplifier) else HVAmplifier(amplifier)
        self.channels = tuple(channels)
        if len(self.channels) != 2:
            raise ValueError(f"PiezoDrive: channels must name the two generator channels, "
                             f"got {channels!r}")
        lo = _number("PiezoDrive: stack_min_v [V]", stack_min_v)
        hi = _number("PiezoDrive: stack_max_v [V]", stack_max_v)
        if not lo < hi:
            raise ValueError(f"PiezoDrive: stack_max_v = {hi!r} V must be above stack_min_v = "
                             f"{lo!r} V")
        self.stack_min_v, self.stack_max_v = lo, hi
        #: the generator's channel class: its Setting validators check values before any I/O
        self._channel_type = type(generator.ch[self.channels[0]])
        self.generator_load_ohm = self._validate("load_ohm", "generator_load_ohm [ohm]",
                                                 generator_load_ohm)
        s = self.amplifier.settings
        gain = s.gain_v_per_v
        k = load_factor(self.generator_load_ohm, generator.source_impedance_ohm)
        gen_vmax = generator.max_output_v_highz * k
        self.min_generator_vpp = generator.min_amplitude_vpp_highz * k
        glo = max(max(lo, s.output_min_v) / gain, -gen_vmax)
        ghi = min(min(hi, s.output_max_v) / gain, gen_vmax)
        if not ghi - glo > 2 * self.min_generator_vpp:
            raise ValueError(
                f"PiezoDrive: stack range [{lo:g}, {hi:g}] V, amplifier output "
                f"[{s.output_min_v:g}, {s.output_max_v:g}] V and generator range "
                f"[{-gen_vmax * gain:g}, {gen_vmax * gain:g}] V (x{gain:g}) leave no usable window")
        #: generator voltage limits (V) the drive programs
        self.generator_window_v = (glo, ghi)
        #: stack voltages (V) the drive accepts
        self.stack_window_v = (glo * gain, ghi * gain)
        # where a channel rests when off: as near 0 V as the limits allow with the minimum
        # amplitude (margin: one whole minimum Vpp from either limit)
        margin = self.min_generator_vpp
        self.rest_generator_offset_v = min(max(0.0, glo + margin), ghi - margin)
        self.armed = False
        self.applied: tuple[float, float, float, float] | None = None  # f, vpp, offset, phase
        self._burst_configured = False
        # a generator found in burst mode (left so by an earlier session) would stay silent:
        # the first apply() of this session leaves burst mode whatever it finds
        self._burst_state_unknown = True

    @property
    def gain_v_per_v(self) -> float:
        return self.amplifier.settings.gain_v_per_v

    def _validate(self, setting: str, label: str, value: object) -> Any:
        """Run the generator channel's own validator of ``setting`` (no I/O)."""
        validator: Validator = getattr(self._channel_type, setting).validator
        return validator(f"PiezoDrive: {label}", value)

    # -- checks (no I/O) -----------------------------------------------------------------------
    def check_levels(self, vpp: float, offset_v: float) -> tuple[float, float]:
        """Refuse stack levels the window does not allow; return generator (Vpp, offset V)."""
        vpp = _number("PiezoDrive: vpp [V]", vpp)
        offset_v = _number("PiezoDrive: offset_v [V]", offset_v)
        gain = self.gain_v_per_v
        min_vpp = self.min_generator_vpp * gain
        if vpp < min_vpp:
            raise ValueError(f"PiezoDrive: vpp = {vpp!r} V is below the smallest stack amplitude "
                             f"{min_vpp:g} Vpp (generator minimum x gain)")
        low, high = offset_v - vpp / 2, offset_v + vpp / 2
        wlo, whi = self.stack_window_v
        if low < wlo or high > whi:
            s = self.amplifier.settings
            raise ValueError(
                f"PiezoDrive: vpp/offset_v: stack voltage offset_v ± vpp/2 = [{low:g}, {high:g}] V"
                f" is outside the allowed stack range [{wlo:g}, {whi:g}] V (stack limits "
                f"[{self.stack_min_v:g}, {self.stack_max_v:g}] V, amplifier output "
                f"[{s.output_min_v:g}, {s.output_max_v:g}] V)")
        return vpp / gain, offset_v / gain

    # -- operations ----------------------------------------------------------------------------
    def arm(self) -> None:
        """Outputs off; per channel: limits off, ``OUTP:LOAD``, amplitude MIN, offset at rest,
        ``VOLT:LIM:LOW``/``HIGH`` = window / gain, ``:LIM:STAT ON``; then read the limits back."""
        glo, ghi = self.generator_window_v
        gen = self.generator
        for c in self.channels:
            gen.ch[c].output_enabled = False
        for c in self.channels:
            ch = gen.ch[c]
            ch.voltage_limit_enabled = False
            ch.load_ohm = self.generator_load_ohm
            ch.amplitude_vpp = "MIN"
            ch.offset_v = self.rest_generator_offset_v
            ch.voltage_limit_low_v = glo
            ch.voltage_limit_high_v = ghi
            ch.voltage_limit_enabled = True
        tol = self.limit_readback_tolerance_v
        for c in self.channels:
            ch = gen.ch[c]
            got = (ch.voltage_limit_low_v, ch.voltage_limit_high_v, ch.voltage_limit_enabled)
            if not (got[2] and abs(got[0] - glo) <= tol and abs(got[1] - ghi) <= tol):
                raise InstrumentError(ch.label, "SOUR:VOLT:LIM",
                                      f"voltage limits read back as low {got[0]!r} V, high "
                                      f"{got[1]!r} V, enabled {got[2]!r}; wanted [{glo:g}, "
                                      f"{ghi:g}] V enabled")
        self.armed = True

    def apply(self, frequency_hz: float, vpp: float, offset_v: float,
              phase_deg: float = 90.0) -> None:
        """Drive both stacks with ``offset_v + vpp/2 sin(2 pi f t)`` (stack V; channel 2 leading
        by ``phase_deg``): checks everything first, arms if needed, leaves burst mode, then the
        generator's quadrature pair (outputs on, PHAS:SYNC)."""
        f = self._validate("frequency_hz", "frequency_hz [Hz]", frequency_hz)
        if isinstance(f, str):
            raise ValueError(f"PiezoDrive: frequency_hz must be a number, got {frequency_hz!r}")
        p = self._validate("phase_deg", "phase_deg [deg]", phase_deg)
        gen_vpp, gen_offset = self.check_levels(vpp, offset_v)
        if not self.armed:
            self.arm()
        if self._burst_configured or self._burst_state_unknown:
            self.continuous()
        self.generator.configure_quadrature_pair(f, gen_vpp, gen_offset, p)
        self.applied = (f, float(vpp), float(offset_v), p)

    def arm_burst(self, n_cycles: int) -> None:
        """Switch the applied drive to triggered bursts of ``n_cycles`` (channel 2 starting at
        the applied phase); the stacks then rest at the offset until :meth:`trigger`."""
        n = self._validate("burst_cycles", "n_cycles", n_cycles)
        if self.applied is None:
            raise RuntimeError("PiezoDrive.arm_burst: apply() the drive levels first")
        c1, c2 = self.channels
        self.generator.configure_burst(n, {c1: 0.0, c2: self.applied[3]}, self.channels)
        self._burst_configured = True

    def trigger(self) -> None:
        """Fire one armed burst (``*TRG``)."""
        if not self._burst_configured:
            raise RuntimeError("PiezoDrive.trigger: arm_burst() first")
        self.generator.trigger()

    def burst(self, n_cycles: int) -> None:
        """Arm triggered bursts of ``n_cycles`` of the applied drive and fire one now."""
        self.arm_burst(n_cycles)
        self.trigger()

    def continuous(self) -> None:
        """Leave burst mode: ``BURS:STAT OFF`` on both channels (continuous drive resumes)."""
        for c in self.channels:
            self.generator.ch[c].burst_enabled = False
        self._burst_configured = False
        self._burst_state_unknown = False

    def off(self) -> None:
        """Generator safe state: outputs off, minimum amplitude, offset at rest (0 V if the
        limits allow)."""
        self.generator.safe_state(offset_v=self.rest_generator_offset_v)
        self.applied = None

    def safe_state(self) -> None:
        self.off()

    def __repr__(self) -> str:
        return (f"PiezoDrive({self.generator!r}, gain {self.gain_v_per_v:g} V/V, stack window "
                f"[{self.stack_window_v[0]:g}, {self.stack_window_v[1]:g}] V)")


# -- the bench: [amplifier] (the drive chain) and [stacks] -------------------------------------

@dataclass(frozen=True)
class StackLimits:
    """The piezo stacks' safe voltage range (V), from their data sheet (bench file ``[stacks]``)."""

    voltage_min_v: float
    voltage_max_v: float


NUMBER = (int, float)
AMPLIFIER_KEYS = {
    "gain_v_per_v": Key(NUMBER, REQUIRED, "voltage gain", "V/V", lo=0, hi=1000.0, lo_open=True),
    "output_min_v": Key(NUMBER, -20.0, "lowest output", "V", lo=-MAX_V, hi=MAX_V),
    "output_max_v": Key(NUMBER, 150.0, "highest output", "V", lo=-MAX_V, hi=MAX_V),
    "current_limit_a": Key(NUMBER, 1.0, "output current limit", "A", lo=0, hi=100.0, lo_open=True),
    "bandwidth_hz": Key(NUMBER, 100e3, "small-signal -3 dB bandwidth", "Hz", lo=0, hi=1e8,
                        lo_open=True),
    "load_capacitance_f": Key(NUMBER, 0.5e-6, "capacitance of each piezo stack", "F", lo=0,
                              hi=1e-3, lo_open=True),
}
STACK_KEYS = {
    "voltage_min_v": Key(NUMBER, REQUIRED, "lowest safe stack voltage", "V", lo=-MAX_V,
                         hi=MAX_V),
    "voltage_max_v": Key(NUMBER, REQUIRED, "highest safe stack voltage", "V", lo=-MAX_V,
                         hi=MAX_V),
}


def _drive(ctx: DriverContext) -> PiezoDrive:
    stacks, generator = ctx.parts["stacks"], ctx.parts["generator"]
    if not isinstance(stacks, StackLimits) or not isinstance(generator, FunctionGenerator):
        raise TypeError(f"[amplifier] needs [stacks] StackLimits and a [generator] "
                        f"FunctionGenerator, got {stacks!r} and {generator!r}")
    return PiezoDrive(generator, HVAmplifierSettings(**numbers(ctx.values)),
                      stacks.voltage_min_v, stacks.voltage_max_v)


def _describe(drive: PiezoDrive) -> str:
    amp = drive.amplifier.settings
    return (f"passive HV amplifier, gain {amp.gain_v_per_v:g} V/V, "
            f"{amp.output_min_v:g}..{amp.output_max_v:g} V")


def _sim_amplifier(values: SectionValues) -> WorldParts:
    from labrig.physics.amplifier import AmplifierSpec  # the simulated world's side only

    return {"amplifier": AmplifierSpec(**numbers(values))}


def _check_amplifier(values: SectionValues,
                     sections: Mapping[str, SectionValues]) -> list[str]:
    lo, hi = number(values, "output_min_v"), number(values, "output_max_v")
    if not hi > lo:
        return [f"[amplifier] output_max_v = {hi!r} V must be above output_min_v = {lo!r} V"]
    s = sections["stacks"]
    slo, shi = number(s, "voltage_min_v"), number(s, "voltage_max_v")
    if shi > slo and not (lo <= slo and shi <= hi):
        return [f"[stacks] voltage_min_v..voltage_max_v = [{slo:g}, {shi:g}] V is outside "
                f"[amplifier] output_min_v..output_max_v = [{lo:g}, {hi:g}] V"]
    return []


def _check_stacks(values: SectionValues,
                  sections: Mapping[str, SectionValues]) -> list[str]:
    lo, hi = number(values, "voltage_min_v"), number(values, "voltage_max_v")
    if not hi > lo:
        return [f"[stacks] voltage_max_v = {hi!r} V must be above voltage_min_v = {lo!r} V"]
    return []


register(InstrumentSpec(
    model="passive_hv_amplifier", section="amplifier", role="drive",
    title="two-channel fixed-gain HV amplifier (no remote interface) driving the stacks",
    keys=AMPLIFIER_KEYS, driver=_drive, requires=("generator", "stacks"),
    describe=_describe, reading=lambda d: f"stack window {d.stack_window_v[0]:g}.."
                                          f"{d.stack_window_v[1]:g} V",
    prepare=lambda d: d.arm(), world=_sim_amplifier, check=_check_amplifier))
register(InstrumentSpec(
    model="piezo_stacks", section="stacks", role="stacks",
    title="the two piezo stacks (passive: their safe voltage range)",
    keys=STACK_KEYS, driver=lambda ctx: StackLimits(**numbers(ctx.values)), check=_check_stacks))
