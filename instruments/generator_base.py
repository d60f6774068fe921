"""What every two-channel function generator driver and emulator shares, whatever the model.

Driver side: validators, formats and parsers for the per-model channel ``Setting`` declarations,
and :class:`GeneratorInstrument`, the model-independent parts of
:class:`labrig.roles.FunctionGenerator` (``configure_quadrature_pair``, ``configure_burst``,
``safe_state``) written on top of the model's channel settings, with small hooks for what
differs. Emulator side: :class:`GeneratorEmulator`, channel-state bookkeeping of an SCPI
generator and the publishing of its outputs to the simulated world
(``set_generator_output``, ``phase_sync``, ``trigger_burst``). Each model module keeps its
own wire commands, ranges and quirks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Callable, Generic, Mapping, TypeVar

from labrig.emulator import (DATA_OUT_OF_RANGE, UNDEFINED_HEADER, ScpiEmulator, ScpiError,
                             scpi_bool, scpi_keyword, scpi_number)
from labrig.instrument import Instrument, InstrumentError, Validator, as_float, format_number
from labrig.roles import load_factor
from labrig.sim.interface import GeneratorOutput, GeneratorWorld

__all__ = ["ON_OFF", "LEVEL_TOKENS", "level", "whole", "load_validator", "format_level",
           "format_load", "load_parser", "parse_token", "parse_count", "generator_reading",
           "GeneratorInstrument", "GeneratorChannelState", "GeneratorEmulator",
           "SETTINGS_CONFLICT", "TRIGGER_IGNORED"]

ON_OFF = {True: "ON", False: "OFF"}
LEVEL_TOKENS = ("MIN", "MAX", "DEF")


# -- validators, formats, parsers -----------------------------------------------------------------

def level(numeric: Validator) -> Validator:
    """``numeric`` (a validator with a ``range``), also passing the SCPI tokens MIN/MAX/DEF
    through (upper-cased) for the instrument to resolve."""

    def check(label: str, value: object) -> object:
        if isinstance(value, str) and value.strip().upper() in LEVEL_TOKENS:
            return value.strip().upper()
        return numeric(label, value)

    check.range = numeric.range  # type: ignore[attr-defined]
    return check


def whole(lo: int, hi: int) -> Callable[[str, object], int]:
    """Whole numbers in [lo, hi] (e.g. burst cycles)."""

    def check(label: str, value: object) -> int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
            raise ValueError(f"{label} must be a whole number in [{lo}, {hi}], got {value!r}")
        if not lo <= value <= hi:
            raise ValueError(f"{label} = {value!r} is outside the allowed range [{lo}, {hi}]")
        return int(value)

    check.range = (lo, hi)  # type: ignore[attr-defined]
    return check


def load_validator(lo: float, hi: float) -> Callable[[str, object], float]:
    """A load in ohms in [lo, hi], or ``math.inf`` (high impedance)."""

    def check(label: str, value: object) -> float:
        try:
            v = as_float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{label} must be a number of ohms or math.inf, "
                             f"got {value!r}") from None
        if v == math.inf:
            return v
        if not lo <= v <= hi:
            raise ValueError(f"{label} = {value!r} is outside the allowed range [{lo:g}, {hi:g}] "
                             f"ohm (or math.inf for high impedance)")
        return v

    return check


def format_level(value: float | str) -> str:
    """A number, or a MIN/MAX/DEF token as it is."""
    return value if isinstance(value, str) else format_number(value)


def format_load(value: float) -> str:
    return "INF" if value == math.inf else format_number(value)


def load_parser(infinity_reply: float) -> Callable[[str], float]:
    """Parse a load query; ``infinity_reply`` (and above) is ``math.inf``."""

    def parse(reply: str) -> float:
        v = float(reply)
        return math.inf if v >= infinity_reply else v

    return parse


def parse_token(reply: str) -> str:
    token = reply.strip().strip('"').upper()
    if not token:
        raise ValueError("empty reply")
    return token


def parse_count(reply: str) -> int:
    return int(round(float(reply)))


def generator_reading(gen: GeneratorInstrument) -> str:
    """The registry's one-line reading of a generator: its outputs' states."""
    return f"outputs {[gen.ch[c].output_enabled for c in gen.channel_ids]}"


# -- driver ---------------------------------------------------------------------------------------

class GeneratorInstrument(Instrument):
    """The model-independent parts of :class:`labrig.roles.FunctionGenerator` on top of the
    model's channel settings (``function``, ``frequency_hz``, ``amplitude_vpp``, ``offset_v``,
    ``phase_deg``, ``output_enabled``, ``burst_mode``, ``burst_cycles``, ``burst_phase_deg``,
    ``burst_enabled``, the burst trigger source and the ``frequency_coupling_*`` settings).

    A model declares ``ch = Channels(...)``, ``channel_ids``, the role's constants, its wire
    commands ``phase_sync()`` and ``trigger()``, and sets the hooks below.
    """

    ch: Any  # Channels(<the model's channel class>, channel_ids)
    channel_ids: tuple[int, ...] = (1, 2)
    max_output_v_highz: float
    min_amplitude_vpp_highz: float
    source_impedance_ohm: float
    #: channel setting and value that make a burst wait for :meth:`trigger` (software trigger)
    burst_trigger_setting: str
    burst_trigger_value: str
    #: frequency-coupling mode and ratio are refused while coupling is on: switch it off first
    coupling_locks_settings = False

    def phase_sync(self) -> None:
        raise NotImplementedError

    def _check(self, name: str, value: object) -> Any:
        """Run a channel setting's validator without writing anything."""
        setting = getattr(type(self).ch.channel_class, name)
        assert setting.validator is not None
        return setting.validator(f"{self.label}: {name}"
                                 + (f" [{setting.unit}]" if setting.unit else ""), value)

    def _sine_args(self, what: str, frequency_hz: object, amplitude_vpp: object,
                   offset_v: object, phase_deg: object) -> tuple[float, float, float, float]:
        """A sine's frequency, amplitude, offset and phase through the channel validators;
        numbers only (no MIN/MAX/DEF), for ``what`` (the method's name, in the error)."""
        f = self._check("frequency_hz", frequency_hz)
        a = self._check("amplitude_vpp", amplitude_vpp)
        o = self._check("offset_v", offset_v)
        p = self._check("phase_deg", phase_deg)
        if any(isinstance(v, str) for v in (f, a, o)):
            raise ValueError(f"{self.label}: {what} needs numbers, not MIN/MAX/DEF tokens")
        return f, a, o, p

    def _frequency_coupling(self) -> Any:
        """The object holding the ``frequency_coupling_*`` settings (default: channel 1)."""
        return self.ch[self.channel_ids[0]]

    def _check_quadrature_levels(self, amplitude_vpp: float, offset_v: float) -> None:
        """Hook: refuse the quadrature levels before anything is written (default: nothing)."""

    # -- compound operations ------------------------------------------------------------------
    def configure_quadrature_pair(self, frequency_hz: float, amplitude_vpp: float,
                                  offset_v: float, phase_deg: float = 90.0) -> None:
        """Two equal sines, channel 2 leading channel 1 by ``phase_deg`` (deg), both outputs on.

        Order: (coupling off, if the model locks the coupling settings while coupled;) per
        channel function ``SIN``, frequency, amplitude ``MIN``, offset, amplitude; frequency
        coupling mode ``RAT``, ratio 1, coupling on; phases 0 and ``phase_deg``; both outputs
        on; :meth:`phase_sync`. The amplitude goes to its minimum before the offset changes so
        no intermediate (old amplitude, new offset) pair leaves the output or voltage-limit
        range. All arguments are checked before anything is written.
        """
        f, a, o, p = self._sine_args("configure_quadrature_pair", frequency_hz, amplitude_vpp,
                                     offset_v, phase_deg)
        vmax = self.max_output_v_highz
        if abs(o) + a / 2 > vmax:
            raise ValueError(f"{self.label}: offset_v ± amplitude_vpp/2 = [{o - a / 2:g}, "
                             f"{o + a / 2:g}] V is outside the output range "
                             f"[{-vmax:g}, {vmax:g}] V (high-Z)")
        self._check_quadrature_levels(a, o)
        coupling = self._frequency_coupling()
        if self.coupling_locks_settings:
            coupling.frequency_coupling_enabled = False
        for c in self.ch:
            c.function = "SIN"
            c.frequency_hz = f
            c.amplitude_vpp = "MIN"
            c.offset_v = o
            c.amplitude_vpp = a
        coupling.frequency_coupling_mode = "RAT"
        coupling.frequency_coupling_ratio = 1
        coupling.frequency_coupling_enabled = True
        c1, c2 = self.ch[1], self.ch[2]
        c1.phase_deg = 0
        c2.phase_deg = p
        c1.output_enabled = True
        c2.output_enabled = True
        self.phase_sync()

    def configure_burst(self, n_cycles: int, phases_deg: Mapping[int, float] | None = None,
                        channels: tuple[int, ...] = (1, 2)) -> None:
        """Arm triggered bursts of ``n_cycles`` on ``channels``, fired by :meth:`trigger`:
        per channel burst mode ``TRIG``, cycles, start phase (default 0), the software burst
        trigger (:attr:`burst_trigger_setting` = :attr:`burst_trigger_value`), burst on.
        Checked before anything is written."""
        phases = dict(phases_deg or {})
        n = self._check("burst_cycles", n_cycles)
        for c in channels:
            self.ch[c]  # raises for an unknown channel
        unknown = set(phases) - set(channels)
        if unknown:
            raise ValueError(f"{self.label}: phases_deg names channels {sorted(unknown)} that are "
                             f"not in channels {channels}")
        checked = {c: self._check("burst_phase_deg", phases.get(c, 0.0)) for c in channels}
        for c in channels:
            ch = self.ch[c]
            ch.burst_mode = "TRIG"
            ch.burst_cycles = n
            ch.burst_phase_deg = checked[c]
            setattr(ch, self.burst_trigger_setting, self.burst_trigger_value)
            ch.burst_enabled = True

    def safe_state(self, offset_v: float = 0.0) -> None:
        """Both outputs off first, then per channel amplitude to its minimum and offset to
        ``offset_v`` (0 V; a caller whose voltage-limit window excludes 0 V passes a value inside
        it). Every step is attempted; failures are raised together at the end."""
        o = self._check("offset_v", offset_v)
        errors: list[str] = []
        steps: list[tuple[int, str, object]] = [(c, "output_enabled", False)
                                             for c in self.channel_ids]
        steps += [(c, name, value) for c in self.channel_ids
                  for name, value in (("amplitude_vpp", "MIN"), ("offset_v", o))]
        for c, name, value in steps:
            try:
                setattr(self.ch[c], name, value)
            except InstrumentError as exc:
                errors.append(str(exc))
        if errors:
            raise InstrumentError(self.label, "safe_state", "not all steps succeeded: "
                                  + " | ".join(errors))


# -- emulator -------------------------------------------------------------------------------------

SETTINGS_CONFLICT = (-221, "Settings conflict")
TRIGGER_IGNORED = (-211, "Trigger ignored")
PARAMETER_NOT_ALLOWED = (-108, "Parameter not allowed")
_REL = 1e-9  # tolerance on level comparisons (float formatting round trips)


@dataclass
class GeneratorChannelState:
    """One channel's settings as the instrument holds them (levels at the set load); a model
    subclasses it for its defaults and its own settings."""

    function: str = "SIN"
    frequency_hz: float = 1e3
    amplitude_vpp: float = 0.1
    offset_v: float = 0.0
    phase_deg: float = 0.0
    output_on: bool = False
    load_ohm: float = 50.0
    voltage_unit: str = "VPP"
    burst_mode: str = "TRIG"
    burst_cycles: int = 1
    burst_phase_deg: float = 0.0
    burst_enabled: bool = False


S = TypeVar("S", bound=GeneratorChannelState)


class GeneratorEmulator(ScpiEmulator, Generic[S]):
    """An SCPI function generator's state and its link to the simulated world.

    ``world`` (:class:`~labrig.sim.interface.GeneratorWorld`, or ``None`` to just keep state)
    gets ``set_generator_output(channel, GeneratorOutput)`` whenever a channel's output changes
    (and on ``*RST``), ``phase_sync()`` from :meth:`_phase_sync` and ``trigger_burst()`` from
    :meth:`_fire` (``*TRG`` with a burst armed, see :meth:`_armed`). ``actual_load_ohm``
    (default: each channel's ``OUTP:LOAD``) is the load really connected; when it differs, the
    reported volts are the physical ones.

    A model registers its command tree in ``_register`` (handlers below are shared), and gives
    :meth:`_new_channel`, :meth:`_range`, :meth:`_check_levels`, :meth:`_armed` and the class
    attributes. Frequency coupling (instrument-wide): ``coupling_enabled``, ``coupling_mode``
    (``RAT``/``OFFS``), ``coupling_ratio`` (f2/f1), ``coupling_offset_hz`` (f2 - f1).
    """

    channel_ids: tuple[int, ...] = (1, 2)
    source_impedance_ohm = 50.0
    min_frequency_hz = 1e-6
    #: maximum frequency per waveform (short form of the function)
    max_frequency_hz: Mapping[str, float]
    #: long forms of the function keywords (``SINusoid``)
    function_keywords: tuple[str, ...]
    burst_mode_keywords: tuple[str, ...] = ("TRIGgered", "GATed")
    load_range_ohm: tuple[float, float] = (1.0, 10e3)
    #: ``OUTP:LOAD?`` reply for INFinity
    infinity_load_reply: str
    coupling_mode_default = "OFFS"
    coupling_enabled: bool
    coupling_mode: str
    coupling_ratio: float
    coupling_offset_hz: float

    def __init__(self, world: GeneratorWorld | None = None, *, identity: str | None = None,
                 actual_load_ohm: float | None = None) -> None:
        super().__init__()
        if identity is not None:
            self.identity = identity
        self.world = world
        self.actual_load_ohm = actual_load_ohm
        self.channels: dict[int, S] = {c: self._new_channel() for c in self.channel_ids}
        self.coupling_enabled = False
        self.coupling_mode = self.coupling_mode_default
        self.coupling_ratio = 1.0
        self.coupling_offset_hz = 0.0
        self._published: dict[int, GeneratorOutput] = {}
        self._register()
        self.reset()

    # -- per model -----------------------------------------------------------------------------
    def _register(self) -> None:
        raise NotImplementedError

    def _new_channel(self) -> S:
        """A channel at its ``*RST`` settings."""
        raise NotImplementedError

    def _range(self, c: S, frequency_hz: float | None = None) -> tuple[float, float, float]:
        """(min Vpp, max Vpp, max |level| V) at the channel's load setting (and frequency)."""
        raise NotImplementedError

    def _check_levels(self, c: S, amplitude_vpp: float, offset_v: float) -> None:
        """-222 unless these levels are allowed."""
        raise NotImplementedError

    def _armed(self) -> list[S]:
        """The channels a software trigger fires."""
        raise NotImplementedError

    def _default_vpp(self, c: S) -> float:
        """The amplitude ``DEF`` means."""
        return GeneratorChannelState.amplitude_vpp

    def _check_new_frequency(self, c: S, frequency_hz: float) -> None:
        """Hook: refuse a frequency (in range for the function) for other reasons."""

    def _rescale_levels(self, c: S, scale: float) -> None:
        """A new load setting: the displayed levels follow (same physical output)."""
        c.amplitude_vpp *= scale
        c.offset_v *= scale

    def _float(self, value: float) -> str:
        """A numeric reply."""
        raise NotImplementedError

    # -- helpers -------------------------------------------------------------------------------
    def _ch(self, suffixes: list[int | None]) -> S:
        return self.channels[self._n(suffixes)]

    def _n(self, suffixes: list[int | None]) -> int:
        n = suffixes[0] if suffixes and suffixes[0] is not None else 1
        if n not in self.channels:
            raise ScpiError(*UNDEFINED_HEADER)
        return n

    @staticmethod
    def _one(args: list[str]) -> str:
        if len(args) != 1:
            raise ScpiError(-109, "Missing parameter") if not args else \
                ScpiError(*PARAMETER_NOT_ALLOWED)
        return args[0]

    @staticmethod
    def _none(args: list[str]) -> None:
        if args:
            raise ScpiError(*PARAMETER_NOT_ALLOWED)

    def _load_factor(self, load_ohm: float) -> float:
        """Level at the load / open-circuit level of the source impedance."""
        return load_factor(load_ohm, self.source_impedance_ohm)

    def _amplitude_arg(self, c: S, text: str, frequency_hz: float | None = None) -> float:
        """Amplitude argument in the channel's unit -> Vpp, range-checked."""
        lo, hi, _ = self._range(c, frequency_hz)
        t = text.strip().upper()
        if t in ("MIN", "MINIMUM", "MAX", "MAXIMUM", "DEF", "DEFAULT"):
            return {"MIN": lo, "MAX": hi, "DEF": self._default_vpp(c)}[t[:3]]
        try:
            value = float(t)
        except ValueError:
            raise ScpiError(-104, "Data type error") from None
        if c.voltage_unit == "VRMS":
            value *= 2 * math.sqrt(2)  # sine crest factor
        elif c.voltage_unit == "DBM":
            if c.load_ohm == math.inf:
                raise ScpiError(*SETTINGS_CONFLICT)
            value = 2 * math.sqrt(2) * math.sqrt(1e-3 * c.load_ohm * 10 ** (value / 10))
        if not lo * (1 - _REL) <= value <= hi * (1 + _REL):
            raise ScpiError(*DATA_OUT_OF_RANGE)
        return value

    @staticmethod
    def _amplitude_in_unit(c: GeneratorChannelState) -> float:
        if c.voltage_unit == "VRMS":
            return c.amplitude_vpp / (2 * math.sqrt(2))
        if c.voltage_unit == "DBM":
            vrms = c.amplitude_vpp / (2 * math.sqrt(2))
            return 10 * math.log10(vrms ** 2 / c.load_ohm / 1e-3)
        return c.amplitude_vpp

    def _apply_sine_args(self, c: S, a: list[str], n_args: int) -> tuple[S, float, float, float]:
        """``APPL:SIN [f[,amp[,offset...]]]`` (at most ``n_args`` arguments): (the channel as a
        sine, trial copy; f, Vpp, offset), range-checked; omitted ones are the channel's."""
        if len(a) > n_args:
            raise ScpiError(*PARAMETER_NOT_ALLOWED)
        trial = replace(c, function="SIN")
        f = scpi_number(a[0], minimum=self.min_frequency_hz, maximum=self.max_frequency_hz["SIN"],
                        default=1e3) if a else c.frequency_hz
        vpp = self._amplitude_arg(trial, a[1], f) if len(a) > 1 else c.amplitude_vpp
        vmax = self._range(trial)[2]
        off = scpi_number(a[2], minimum=-vmax, maximum=vmax, default=0.0) if len(a) > 2 \
            else c.offset_v
        return trial, f, vpp, off

    def _max_frequency(self, c: S) -> float:
        return self.max_frequency_hz[c.function]

    def _coupled_frequencies(self, n: int, f: float) -> dict[int, float]:
        """New frequencies of both channels when channel ``n`` is set to ``f`` (ratio f2/f1,
        offset f2 - f1)."""
        if not self.coupling_enabled:
            return {n: f}
        if self.coupling_mode == "RAT":
            f1 = f if n == 1 else f / self.coupling_ratio
            f2 = f if n == 2 else f * self.coupling_ratio
        else:
            f1 = f if n == 1 else f - self.coupling_offset_hz
            f2 = f if n == 2 else f + self.coupling_offset_hz
        return {1: f1, 2: f2}

    def _set_frequencies(self, freqs: dict[int, float]) -> None:
        for m, fm in freqs.items():
            cm = self.channels[m]
            if not self.min_frequency_hz * (1 - _REL) <= fm <= self._max_frequency(cm) * (1 + _REL):
                raise ScpiError(*DATA_OUT_OF_RANGE)
            self._check_new_frequency(cm, fm)
        for m, fm in freqs.items():
            self.channels[m].frequency_hz = fm

    # -- setters -------------------------------------------------------------------------------
    def _set_function(self, s: list[int | None], a: list[str]) -> None:
        c = self._ch(s)
        c.function = scpi_keyword(self._one(a), self.function_keywords)
        if c.frequency_hz > self._max_frequency(c):
            c.frequency_hz = self._max_frequency(c)
            self.push_error(*SETTINGS_CONFLICT)

    def _set_frequency(self, s: list[int | None], a: list[str]) -> None:
        n, c = self._n(s), self._ch(s)
        f = scpi_number(self._one(a), minimum=self.min_frequency_hz,
                        maximum=self._max_frequency(c), default=1e3)
        self._set_frequencies(self._coupled_frequencies(n, f))

    def _set_amplitude(self, s: list[int | None], a: list[str]) -> None:
        c = self._ch(s)
        vpp = self._amplitude_arg(c, self._one(a))
        self._check_levels(c, vpp, c.offset_v)
        c.amplitude_vpp = vpp

    def _set_unit(self, s: list[int | None], a: list[str]) -> None:
        c = self._ch(s)
        unit = scpi_keyword(self._one(a), ("VPP", "VRMS", "DBM"))
        if unit == "DBM" and c.load_ohm == math.inf:
            raise ScpiError(*SETTINGS_CONFLICT)
        c.voltage_unit = unit

    def _set_offset(self, s: list[int | None], a: list[str]) -> None:
        c = self._ch(s)
        vmax = self._range(c)[2]
        off = scpi_number(self._one(a), minimum=-vmax, maximum=vmax, default=0.0)
        self._check_levels(c, c.amplitude_vpp, off)
        c.offset_v = off

    def _set_burst_mode(self, s: list[int | None], a: list[str]) -> None:
        self._ch(s).burst_mode = scpi_keyword(self._one(a), self.burst_mode_keywords)

    def _set_burst_state(self, s: list[int | None], a: list[str]) -> None:
        self._ch(s).burst_enabled = scpi_bool(self._one(a))

    def _set_output(self, s: list[int | None], a: list[str]) -> None:
        self._ch(s).output_on = scpi_bool(self._one(a))

    def _set_load(self, s: list[int | None], a: list[str]) -> None:
        c = self._ch(s)
        t = self._one(a).strip().upper()
        if t in ("INF", "INFINITY"):
            load = math.inf
        else:
            load = scpi_number(t, minimum=self.load_range_ohm[0], maximum=self.load_range_ohm[1],
                               default=50.0)
        if load == math.inf and c.voltage_unit == "DBM":
            raise ScpiError(*SETTINGS_CONFLICT)
        scale = self._load_factor(load) / self._load_factor(c.load_ohm)
        c.load_ohm = load
        self._rescale_levels(c, scale)

    def _load_query(self, s: list[int | None], a: list[str]) -> str:
        load = self._ch(s).load_ohm
        return self.infinity_load_reply if load == math.inf else self._float(load)

    # -- common commands, world ----------------------------------------------------------------
    def reset(self) -> None:
        """``*RST``: factory defaults on both channels; the world hears about both outputs."""
        self.channels = {c: self._new_channel() for c in self.channel_ids}
        self.coupling_enabled = False
        self.coupling_mode = self.coupling_mode_default
        self.coupling_ratio = 1.0
        self.coupling_offset_hz = 0.0
        self._publish(force=True)

    def trigger(self) -> None:
        """``*TRG``: fire the armed bursts (:meth:`_armed`); otherwise -211."""
        if not self._armed():
            raise ScpiError(*TRIGGER_IGNORED)
        self._fire()

    def _fire(self) -> None:
        """The bursts start: the world hears the outputs, then ``trigger_burst()``."""
        self._publish()
        if self.world is not None:
            self.world.trigger_burst()

    def _phase_sync(self, s: list[int | None], a: list[str]) -> None:
        """Restart both channels' phases together: the world hears the outputs, then
        ``phase_sync()``."""
        self._ch(s)
        self._none(a)
        self._publish()
        if self.world is not None:
            self.world.phase_sync()

    def signal(self, channel: int) -> GeneratorOutput:
        """The signal at ``channel``'s BNC output now."""
        c = self.channels[channel]
        scale = 1.0
        if self.actual_load_ohm is not None:
            scale = self._load_factor(self.actual_load_ohm) / self._load_factor(c.load_ohm)
        return GeneratorOutput(on=c.output_on, function=c.function, frequency_hz=c.frequency_hz,
                               amplitude_vpp=c.amplitude_vpp * scale, offset_v=c.offset_v * scale,
                               phase_deg=c.burst_phase_deg if c.burst_enabled else c.phase_deg,
                               burst_enabled=c.burst_enabled, burst_cycles=c.burst_cycles)

    def _publish(self, force: bool = False) -> None:
        for n in self.channel_ids:
            out = self.signal(n)
            if force or self._published.get(n) != out:
                self._published[n] = out
                if self.world is not None:
                    self.world.set_generator_output(n, out)

    def _dispatch(self, unit: str) -> str | bytes | None:
        reply = super()._dispatch(unit)
        self._publish()
        return reply
