"""Emulator side of :mod:`labrig.instruments.keysight_infiniivision`."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Callable

import numpy as np

from labrig.emulator import (ILLEGAL_PARAMETER, ScpiEmulator, ScpiError, scpi_bool, scpi_float,
                             scpi_keyword, scpi_number)
from labrig.instruments._coverage import Covered, LeftOut
from labrig.instruments.keysight_infiniivision.driver import CHANNEL_IDS, MAX_POINTS, MIN_POINTS
from labrig.instruments.keysight_infiniivision.measure import QUANTITIES, Record, measure
from labrig.sim.interface import Acquisition, AcquisitionWorld

__all__ = ["InfiniiVisionEmulator"]


def _block8(payload: bytes) -> bytes:
    """``#8<8-digit length><payload>``: the InfiniiVision block header (always 8 digits)."""
    return b"#8" + f"{len(payload):08d}".encode("ascii") + payload


def _nr3(value: float) -> str:
    """Short NR3 text as in the scope's summary queries (``+1.00000E-03``)."""
    return f"{value:+.5E}"


InputFunction = Callable[[Any], "np.ndarray | float"]

#: the reply to a measurement that cannot be made
NO_MEASUREMENT = "+9.9E+37"
#: preamble "type" field per :ACQuire:TYPE
ACQUIRE_TYPE_CODES = {"NORM": 0, "PEAK": 1, "AVER": 2, "HRES": 3}
#: divisions from the left edge to the time reference per :TIMebase:REFerence (10 on screen)
REFERENCE_DIVISIONS = {"LEFT": 1.0, "CENT": 5.0, "RIGH": 9.0}


@dataclass
class _ChannelState:
    scale_v_per_div: float = 1.0
    offset_v: float = 0.0
    coupling: str = "DC"
    displayed: bool = False
    bandwidth_limit: bool = False
    inverted: bool = False
    label: str = ""
    probe: float = 1.0
    impedance: str = "ONEM"


@dataclass
class _Record:
    """One channel's last acquisition: 16-bit codes and the scaling they were taken with."""

    codes: np.ndarray  # uint16
    x_increment: float
    x_origin: float
    y_increment: float
    y_origin: float


class InfiniiVisionEmulator(ScpiEmulator):
    """An InfiniiVision scope answering the driver's SCPI from a simulated world.

    ``inputs`` maps a channel to a function of one world acquisition returning that channel's
    input voltage (array of the acquisition's length, or a scalar). Each ``:DIG`` calls
    ``world.acquire(dt_s, n)`` once, with ``n`` = ``:WAV:POIN`` and ``dt_s`` = 10 divisions x time
    scale / n, and feeds the same acquisition to every connected channel. Without a world the
    acquisition holds only ``t_s`` (the emulator's own clock) and ``frequency_hz = 0``.

    Samples are quantised to 16-bit codes: 8 vertical divisions span the codes, code 32768 is
    the channel offset, and codes clip at 0 and 65535 as a real scope clips an overdriven input.
    ``noise_v_rms`` adds front-end noise from ``world.rng`` (default none; divided by
    sqrt(``:ACQ:COUN``) in AVERage mode). AC coupling removes the record's mean; ``:CHAN:INV``
    flips the sign; ``:CHAN:PROB`` multiplies the input (volts at the probe tip; scale and offset
    follow a change of it). No physics: the input functions say what the probes see.

    ``:MEASure`` queries are computed from the source's displayed record (a new acquisition
    while running, the last one when stopped; :mod:`.measure`); the edge ``:TRIGger`` settings
    are held and range-checked but do not re-time the record. ``COVERAGE`` and ``LEFT_OUT``
    (below) declare what of the programming guide is emulated (docs/emulators.md).

    Transfer: ``:WAV:FORM WORD`` (16-bit), ``BYTE`` (the codes' high byte) or ``ASCii`` (volts,
    comma-separated, in the same ``#8`` block). When ``:WAV:POIN`` is set below the record's
    length after ``:DIG``, every k-th point is sent (k = ceil(record / points)), as a scope
    sends fewer points than it holds.
    """

    model = "DSOX3024T"
    identity = "KEYSIGHT TECHNOLOGIES,DSOX3024T,MY12345678,07.50.2021102830"
    channel_ids = CHANNEL_IDS
    y_reference = 32768
    divisions_x = 10
    divisions_y = 8

    def __init__(self, world: AcquisitionWorld | None = None,
                 inputs: dict[int, InputFunction] | None = None, *,
                 noise_v_rms: float = 0.0) -> None:
        super().__init__()
        inputs = dict(inputs or {})
        for c in inputs:
            if c not in self.channel_ids:
                raise ValueError(f"inputs channel = {c!r} is not one of {list(self.channel_ids)}")
        if noise_v_rms < 0:
            raise ValueError(f"noise_v_rms = {noise_v_rms!r} V must be >= 0")
        self.world = world
        self.inputs = inputs
        self.noise_v_rms = float(noise_v_rms)
        self.acquisitions = 0  # number of :DIG served
        self._own_t_s = 0.0
        self.reset()
        self._register()

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> None:
        """``*RST`` (and ``:SYST:PRES``): default setup, channel 1 on, records cleared."""
        self.time_scale_s_per_div = 1e-4
        self.time_position_s = 0.0
        self.time_reference = "CENT"
        self.time_mode = "MAIN"
        self.acquire_type = "NORM"
        self.acquire_mode = "RTIM"
        self.acquire_count = 8
        self.channels = {c: _ChannelState(displayed=(c == 1), label=str(c))
                         for c in self.channel_ids}
        self.source = 1
        self.format = "WORD"
        self.byte_order = "MSBF"
        self.unsigned = True
        self.points = 10_000
        self.points_mode = "NORM"
        self.records: dict[int, _Record] = {}
        self.running = True
        self.trigger_mode = "EDGE"
        self.trigger_sweep = "AUTO"
        self.trigger_source = "CHAN1"
        self.trigger_slope = "POS"
        self.trigger_coupling = "DC"
        self.trigger_holdoff_s = 40e-9
        self.trigger_levels: dict[str, float] = {}
        self.measure_source = 1

    def _register(self) -> None:
        c = self.command
        c("TIMebase", query=lambda s, a: self._timebase_summary())
        c("TIMebase[:MAIN]:SCALe", set=self._set_float("time_scale_s_per_div", 1e-9, 50.0),
          query=lambda s, a: scpi_float(self.time_scale_s_per_div))
        c("TIMebase[:MAIN]:RANGe", set=self._set_time_range,
          query=lambda s, a: scpi_float(self.divisions_x * self.time_scale_s_per_div))
        c("TIMebase[:MAIN]:POSition", set=self._set_float("time_position_s", -500.0, 500.0),
          query=lambda s, a: scpi_float(self.time_position_s))
        c("TIMebase:REFerence", set=self._keyword_attr("time_reference",
                                                       ("LEFT", "CENTer", "RIGHt")),
          query=lambda s, a: self.time_reference)
        c("TIMebase:MODE", set=self._keyword_attr("time_mode", ("MAIN", "WINDow", "XY", "ROLL")),
          query=lambda s, a: self.time_mode)
        c("ACQuire:TYPE", set=self._keyword_attr("acquire_type", ("NORMal", "AVERage",
                                                                  "HRESolution", "PEAK")),
          query=lambda s, a: self.acquire_type)
        c("ACQuire:MODE", set=self._keyword_attr("acquire_mode", ("RTIMe", "SEGMented")),
          query=lambda s, a: self.acquire_mode)
        c("ACQuire:COUNt", set=self._set_acquire_count, query=lambda s, a: str(self.acquire_count))
        c("CHANnel#", query=lambda s, a: self._channel_summary(s))
        c("CHANnel#:SCALe", set=self._set_scale,
          query=lambda s, a: scpi_float(self._chan(s).scale_v_per_div))
        c("CHANnel#:RANGe", set=self._set_chan_range,
          query=lambda s, a: scpi_float(self.divisions_y * self._chan(s).scale_v_per_div))
        c("CHANnel#:OFFSet", set=self._set_chan("offset_v", -100.0, 100.0),
          query=lambda s, a: scpi_float(self._chan(s).offset_v))
        c("CHANnel#:COUPling", set=self._chan_keyword("coupling", ("AC", "DC")),
          query=lambda s, a: self._chan(s).coupling)
        c("CHANnel#:IMPedance", set=self._chan_keyword("impedance", ("ONEMeg", "FIFTy")),
          query=lambda s, a: self._chan(s).impedance)
        c("CHANnel#:DISPlay", set=self._chan_flag("displayed"),
          query=lambda s, a: "1" if self._chan(s).displayed else "0")
        c("CHANnel#:BWLimit", set=self._chan_flag("bandwidth_limit"),
          query=lambda s, a: "1" if self._chan(s).bandwidth_limit else "0")
        c("CHANnel#:INVert", set=self._chan_flag("inverted"),
          query=lambda s, a: "1" if self._chan(s).inverted else "0")
        c("CHANnel#:LABel", set=self._set_label, query=lambda s, a: f'"{self._chan(s).label}"')
        c("CHANnel#:PROBe", set=self._set_probe,
          query=lambda s, a: scpi_float(self._chan(s).probe))
        c("CHANnel#:UNITs", set=self._set_units, query=lambda s, a: "VOLT")
        c("DIGitize", set=self._digitize)
        c("RUN", set=lambda s, a: setattr(self, "running", True))
        c("STOP", set=lambda s, a: setattr(self, "running", False))
        c("SINGle", set=lambda s, a: self._digitize(s, []))
        c("AUToscale", set=lambda s, a: None)
        c("SYSTem:PRESet", set=lambda s, a: self.reset())
        self._register_trigger()
        self._register_measure()
        c("WAVeform:SOURce", set=self._set_source, query=lambda s, a: f"CHAN{self.source}")
        c("WAVeform:FORMat", set=self._set_format,
          query=lambda s, a: "ASC" if self.format == "ASCII" else self.format)
        c("WAVeform:BYTeorder", set=self._set_byte_order, query=lambda s, a: self.byte_order)
        c("WAVeform:UNSigned", set=lambda s, a: setattr(self, "unsigned", scpi_bool(a[0])),
          query=lambda s, a: "1" if self.unsigned else "0")
        c("WAVeform:POINts:MODE", set=self._set_points_mode, query=lambda s, a: self.points_mode)
        c("WAVeform:POINts", set=self._set_points, query=lambda s, a: str(self._points_query()))
        c("WAVeform:PREamble", query=lambda s, a: self._preamble())
        c("WAVeform:DATA", query=lambda s, a: self._data())
        c("WAVeform:TYPE", query=lambda s, a: {"NORM": "NORM", "PEAK": "PEAK", "AVER": "AVER",
                                               "HRES": "HRES"}[self.acquire_type])
        c("WAVeform:COUNt", query=lambda s, a: str(self.acquire_count
                                                   if self.acquire_type == "AVER" else 1))
        for i, name in enumerate(("XINCrement", "XORigin", "XREFerence", "YINCrement", "YORigin",
                                  "YREFerence")):
            c(f"WAVeform:{name}", query=self._preamble_field(4 + i))

    def _register_trigger(self) -> None:
        """``:TRIGger`` (edge trigger): mode, sweep, source, slope, level per source, coupling,
        holdoff. Held and range-checked; the record is not re-timed on the trigger."""
        c = self.command
        c("TRIGger:MODE", set=self._keyword_attr("trigger_mode", ("EDGE",)),
          query=lambda s, a: self.trigger_mode)
        c("TRIGger:SWEep", set=self._keyword_attr("trigger_sweep", ("AUTO", "NORMal")),
          query=lambda s, a: self.trigger_sweep)
        c("TRIGger[:EDGE]:SOURce", set=self._set_trigger_source,
          query=lambda s, a: self.trigger_source)
        c("TRIGger[:EDGE]:SLOPe", set=self._keyword_attr("trigger_slope", (
            "POSitive", "NEGative", "EITHer", "ALTernate")), query=lambda s, a: self.trigger_slope)
        c("TRIGger[:EDGE]:COUPling", set=self._keyword_attr("trigger_coupling", (
            "AC", "DC", "LFReject")), query=lambda s, a: self.trigger_coupling)
        c("TRIGger[:EDGE]:LEVel", set=self._set_trigger_level, query=self._trigger_level_query)
        c("TRIGger:HOLDoff", set=self._set_float("trigger_holdoff_s", 40e-9, 10.0),
          query=lambda s, a: scpi_float(self.trigger_holdoff_s))

    def _trigger_source_arg(self, text: str) -> str:
        t = text.strip().upper()
        if t in ("EXT", "EXTERNAL"):
            return "EXT"
        if t == "LINE":
            return "LINE"
        return f"CHAN{self._source_channel(t)}"

    def _set_trigger_source(self, s: list[int | None], a: list[str]) -> None:
        if len(a) != 1:
            raise ScpiError(-109, "Missing parameter")
        self.trigger_source = self._trigger_source_arg(a[0])

    def _trigger_level_range(self, source: str) -> tuple[float, float]:
        """Levels a source takes (V): an analog channel 0.75 x full scale about its offset;
        EXT +-8 V (inferred); LINE none."""
        if source.startswith("CHAN"):
            st = self.channels[int(source[4:])]
            half = 0.75 * self.divisions_y * st.scale_v_per_div
            return st.offset_v - half, st.offset_v + half
        if source == "EXT":
            return -8.0, 8.0
        raise ScpiError(-221, "Settings conflict")

    def _set_trigger_level(self, s: list[int | None], a: list[str]) -> None:
        """``:TRIG:LEV <level>[,<source>]`` (source default: the trigger source)."""
        if not a or len(a) > 2:
            raise ScpiError(-109, "Missing parameter") if not a else ScpiError(-108, (
                "Parameter not allowed"))
        source = self._trigger_source_arg(a[1]) if len(a) == 2 else self.trigger_source
        lo, hi = self._trigger_level_range(source)
        self.trigger_levels[source] = scpi_number(a[0], minimum=lo, maximum=hi)

    def _trigger_level_query(self, s: list[int | None], a: list[str]) -> str:
        source = self._trigger_source_arg(a[0]) if a else self.trigger_source
        if source == "LINE":
            raise ScpiError(-221, "Settings conflict")
        return scpi_float(self.trigger_levels.get(source, 0.0))

    def _register_measure(self) -> None:
        """``:MEASure``: the source, ``:MEAS:CLE``, and each quantity of
        :data:`~labrig.instruments.keysight_infiniivision.measure.QUANTITIES` as a query with
        an optional source (VAV: ``[interval][,source]``, VRMS: ``[interval][,type][,source]``)
        and as a command (which sets the source)."""
        c = self.command
        c("MEASure:SOURce", set=self._set_measure_source,
          query=lambda s, a: f"CHAN{self.measure_source}")
        c("MEASure:CLEar", set=lambda s, a: None)
        for header, key in QUANTITIES.items():
            c(f"MEASure:{header}", set=self._measure_setter(key),
              query=self._measure_query(key))

    def _set_measure_source(self, s: list[int | None], a: list[str]) -> None:
        if not a or len(a) > 2:
            raise ScpiError(-109, "Missing parameter") if not a else ScpiError(-108, (
                "Parameter not allowed"))
        self.measure_source = self._source_channel(a[0])

    def _measure_args(self, key: str, a: list[str]) -> tuple[int, str, bool]:
        """(source channel, interval, ac) from a measurement's arguments."""
        interval, ac, source = "DISP", False, self.measure_source
        options = {"VAV": ("CYCLe", "DISPlay"), "VRMS": ("CYCLe", "DISPlay")}.get(key, ())
        args = [x for x in a if x]
        if args and options and not args[0].upper().startswith("CHAN"):
            interval = scpi_keyword(args.pop(0), options)
        if args and key == "VRMS" and not args[0].upper().startswith("CHAN"):
            ac = scpi_keyword(args.pop(0), ("AC", "DC")) == "AC"
        if len(args) > 1:
            raise ScpiError(-108, "Parameter not allowed")
        if args:
            source = self._source_channel(args[0])
        return source, interval, ac

    def _measure_setter(self, key: str) -> Callable[[list[int | None], list[str]], None]:
        def setter(s: list[int | None], a: list[str]) -> None:
            self.measure_source = self._measure_args(key, a)[0]
        return setter

    def _measure_query(self, key: str) -> Callable[[list[int | None], list[str]], str]:
        def query(s: list[int | None], a: list[str]) -> str:
            source, interval, ac = self._measure_args(key, a)
            self.measure_source = source
            rec = self._measured_record(source)
            value = None if rec is None else measure(rec, key, interval=interval, ac=ac)
            return NO_MEASUREMENT if value is None else scpi_float(value)
        return query

    def _measured_record(self, channel: int) -> Record | None:
        """The displayed record of ``channel`` in volts: while running a new acquisition of the
        displayed channels; when stopped the last one. None if the channel is not on screen."""
        if not self.channels[channel].displayed:
            return None
        if self.running:
            self._digitize([], [])
            self.running = True
        rec = self.records.get(channel)
        if rec is None:
            return None
        volts = (rec.codes.astype(float) - self.y_reference) * rec.y_increment + rec.y_origin
        return Record(volts, rec.x_increment)

    def _set_scale(self, s: list[int | None], a: list[str]) -> None:
        """``:CHAN:SCAL``: 1 mV/div .. 5 V/div at the scope input, times the probe factor."""
        st = self._chan(s)
        st.scale_v_per_div = scpi_number(a[0], minimum=1e-3 * st.probe, maximum=5.0 * st.probe)

    def _set_chan_range(self, s: list[int | None], a: list[str]) -> None:
        st = self._chan(s)
        span = scpi_number(a[0], minimum=self.divisions_y * 1e-3 * st.probe,
                           maximum=self.divisions_y * 5.0 * st.probe)
        st.scale_v_per_div = span / self.divisions_y

    def _set_probe(self, s: list[int | None], a: list[str]) -> None:
        """``:CHAN:PROB`` 0.1..10000: scale and offset follow (same setting at the input)."""
        st = self._chan(s)
        probe = scpi_number(a[0], minimum=0.1, maximum=10000.0)
        k = probe / st.probe
        st.probe, st.scale_v_per_div, st.offset_v = probe, st.scale_v_per_div * k, st.offset_v * k

    def _preamble_field(self, index: int) -> Callable[[list[int | None], list[str]], str]:
        """Query handler answering field ``index`` of the preamble (``:WAV:XINC?`` ...)."""
        return lambda s, a: self._preamble().split(",")[index]

    def _chan(self, suffixes: list[int | None]) -> _ChannelState:
        n = suffixes[0] if suffixes and suffixes[0] is not None else 1
        if n not in self.channels:
            raise ScpiError(-113, "Undefined header")
        return self.channels[n]

    def _set_float(self, attr: str, lo: float, hi: float) -> Callable:
        def setter(s: list[int | None], a: list[str]) -> None:
            setattr(self, attr, scpi_number(a[0], minimum=lo, maximum=hi))
        return setter

    def _set_chan(self, attr: str, lo: float, hi: float) -> Callable:
        def setter(s: list[int | None], a: list[str]) -> None:
            setattr(self._chan(s), attr, scpi_number(a[0], minimum=lo, maximum=hi))
        return setter

    def _keyword_attr(self, attr: str, options: tuple[str, ...]) -> Callable:
        def setter(s: list[int | None], a: list[str]) -> None:
            setattr(self, attr, scpi_keyword(a[0], options))
        return setter

    def _chan_keyword(self, attr: str, options: tuple[str, ...]) -> Callable:
        def setter(s: list[int | None], a: list[str]) -> None:
            setattr(self._chan(s), attr, scpi_keyword(a[0], options))
        return setter

    def _chan_flag(self, attr: str) -> Callable:
        def setter(s: list[int | None], a: list[str]) -> None:
            setattr(self._chan(s), attr, scpi_bool(a[0]))
        return setter

    def _set_time_range(self, s: list[int | None], a: list[str]) -> None:
        span = scpi_number(a[0], minimum=self.divisions_x * 1e-9, maximum=self.divisions_x * 50.0)
        self.time_scale_s_per_div = span / self.divisions_x

    def _set_acquire_count(self, s: list[int | None], a: list[str]) -> None:
        n = scpi_number(a[0], minimum=2, maximum=65536)
        if not float(n).is_integer():
            raise ScpiError(-222, "Data out of range")
        self.acquire_count = int(n)

    def _set_label(self, s: list[int | None], a: list[str]) -> None:
        text = ",".join(a).strip()
        if len(text) < 2 or text[0] != text[-1] or text[0] not in "'\"":
            raise ScpiError(-151, "Invalid string data")
        self._chan(s).label = text[1:-1].upper()[:10]

    def _set_units(self, s: list[int | None], a: list[str]) -> None:
        if scpi_keyword(a[0], ("VOLT", "AMPere")) != "VOLT":
            raise ScpiError(-221, "Settings conflict (only VOLT emulated)")

    def _timebase_summary(self) -> str:
        return (f":TIM:MODE {self.time_mode};REF {self.time_reference};"
                f"MAIN:RANG {_nr3(self.divisions_x * self.time_scale_s_per_div)};"
                f"POS {_nr3(self.time_position_s)}")

    def _channel_summary(self, s: list[int | None]) -> str:
        n = s[0] if s and s[0] is not None else 1
        st = self._chan(s)
        return (f":CHAN{n}:RANG {_nr3(self.divisions_y * st.scale_v_per_div)};"
                f"OFFS {_nr3(st.offset_v)};COUP {st.coupling};IMP {st.impedance};"
                f"DISP {int(st.displayed)};BWL {int(st.bandwidth_limit)};INV {int(st.inverted)};"
                f'LAB "{st.label}";UNIT VOLT;PROB {_nr3(st.probe)};PROB:SKEW {_nr3(0.0)};'
                f"STYP SING")

    def _source_channel(self, text: str) -> int:
        m = re.fullmatch(r"CHAN(?:NEL)?(\d+)", text.strip(), re.IGNORECASE)
        if not m or int(m.group(1)) not in self.channel_ids:
            raise ScpiError(*ILLEGAL_PARAMETER)
        return int(m.group(1))

    def _set_source(self, s: list[int | None], a: list[str]) -> None:
        self.source = self._source_channel(a[0])

    def _set_format(self, s: list[int | None], a: list[str]) -> None:
        value = a[0].upper()
        if value in ("ASC", "ASCII"):
            value = "ASCII"
        elif value not in ("WORD", "BYTE"):
            raise ScpiError(*ILLEGAL_PARAMETER)
        self.format = value

    def _set_byte_order(self, s: list[int | None], a: list[str]) -> None:
        value = {"MSBF": "MSBF", "MSBFIRST": "MSBF", "LSBF": "LSBF", "LSBFIRST": "LSBF"}.get(
            a[0].upper())
        if value is None:
            raise ScpiError(*ILLEGAL_PARAMETER)
        self.byte_order = value

    def _set_points_mode(self, s: list[int | None], a: list[str]) -> None:
        value = {"NORM": "NORM", "NORMAL": "NORM", "MAX": "MAX", "MAXIMUM": "MAX",
                 "RAW": "RAW"}.get(a[0].upper())
        if value is None:
            raise ScpiError(*ILLEGAL_PARAMETER)
        self.points_mode = value

    def _set_points(self, s: list[int | None], a: list[str]) -> None:
        if a and a[0].strip().upper() in ("MAX", "MAXIMUM"):
            self.points = MAX_POINTS
            return
        value = scpi_number(a[0], minimum=MIN_POINTS, maximum=MAX_POINTS)
        if not float(value).is_integer():
            raise ScpiError(-222, "Data out of range")
        self.points = int(value)

    def _points_query(self) -> int:
        """``:WAV:POIN?``: the points the next transfer holds (the setting before any :DIG)."""
        rec = self.records.get(self.source)
        return self.points if rec is None else self._transferred(rec)[0].size

    # -- acquisition -----------------------------------------------------------------------
    def _digitize(self, s: list[int | None], a: list[str]) -> None:
        chosen = ([self._source_channel(x) for x in a] if a else
                  [c for c, st in self.channels.items() if st.displayed])
        n = self.points
        dt = self.divisions_x * self.time_scale_s_per_div / n
        acq = self._acquire(dt, n)
        x_origin = (self.time_position_s
                    - REFERENCE_DIVISIONS[self.time_reference] * self.time_scale_s_per_div)
        rng = getattr(self.world, "rng", None)
        noise = self.noise_v_rms
        if self.acquire_type == "AVER":
            noise /= math.sqrt(self.acquire_count)
        self.records = {}
        for c in chosen:
            st = self.channels[c]
            fn = self.inputs.get(c)
            volts = (np.zeros(n) if fn is None else
                     np.broadcast_to(np.asarray(fn(acq), dtype=float), (n,)))
            volts = volts * (-st.probe if st.inverted else st.probe)
            if noise > 0 and rng is not None:
                volts = volts + rng.normal(0.0, noise, n)
            if st.coupling == "AC":
                volts = volts - volts.mean()
            y_inc = self.divisions_y * st.scale_v_per_div / 65536.0
            codes = np.rint((volts - st.offset_v) / y_inc) + self.y_reference
            np.clip(codes, 0, 65535, out=codes)
            self.records[c] = _Record(codes.astype(np.uint16), dt, x_origin, y_inc, st.offset_v)
        self.acquisitions += 1
        self.running = False

    def _acquire(self, dt: float, n: int) -> Acquisition | SimpleNamespace:
        if self.world is not None:
            return self.world.acquire(dt, n)
        t = self._own_t_s + dt * np.arange(n)
        self._own_t_s += dt * n
        return SimpleNamespace(t_s=t, frequency_hz=0.0)

    # -- transfer --------------------------------------------------------------------------
    def _transferred(self, rec: _Record) -> tuple[np.ndarray, float]:
        """The codes sent for ``rec`` and their x_increment (s): every k-th point when
        ``:WAV:POIN`` asks for fewer points than the record holds."""
        step = max(1, math.ceil(rec.codes.size / self.points))
        return (rec.codes if step == 1 else rec.codes[::step]), rec.x_increment * step

    def _encoded(self) -> tuple[_Record | None, int, float, int]:
        """Current source record, bytes per point, y_increment and y_reference as sent."""
        rec = self.records.get(self.source)
        if self.format == "BYTE":
            y_inc = rec.y_increment * 256 if rec else 0.0
            return rec, 1, y_inc, (128 if self.unsigned else 0)
        y_inc = rec.y_increment if rec else 0.0
        return rec, 2, y_inc, (self.y_reference if self.unsigned else 0)

    def _preamble(self) -> str:
        rec, width, y_inc, y_ref = self._encoded()
        fmt = {"BYTE": 0, "WORD": 1, "ASCII": 4}[self.format]
        if rec is not None:
            codes, x_inc = self._transferred(rec)
            points, x_org, y_org = codes.size, rec.x_origin, rec.y_origin
        else:
            points, x_inc, x_org, y_org = 0, 0.0, 0.0, 0.0
        count = self.acquire_count if self.acquire_type == "AVER" else 1
        return ",".join([f"{fmt:+d}", f"{ACQUIRE_TYPE_CODES[self.acquire_type]:+d}",
                         f"{points:+d}", f"{count:+d}", scpi_float(x_inc), scpi_float(x_org),
                         "+0", scpi_float(y_inc), scpi_float(y_org), f"{y_ref:+d}"])

    def _data(self) -> bytes:
        rec, width, _, _ = self._encoded()
        if rec is None:
            self.push_error(-230, "Data corrupt or stale")
            return _block8(b"")
        codes, _ = self._transferred(rec)
        if self.format == "ASCII":
            volts = (codes.astype(float) - self.y_reference) * rec.y_increment + rec.y_origin
            return _block8(",".join(f"{v:+.6E}" for v in volts).encode("ascii"))
        order = ">" if self.byte_order == "MSBF" else "<"
        if width == 1:
            codes8 = (codes >> 8).astype(np.uint8)
            data = codes8 if self.unsigned else (codes8.astype(np.int16) - 128).astype(np.int8)
            return _block8(data.tobytes())
        if self.unsigned:
            data = codes.astype(order + "u2")
        else:
            data = (codes.astype(np.int32) - self.y_reference).astype(order + "i2")
        return _block8(data.tobytes())


# -- coverage of the InfiniiVision 1000/2000 X programmer's guides (docs/emulators.md) ----------

_T = "tests/test_stock_drivers.py::"
COVERAGE = (
    Covered("Channel", ("CHAN#:LAB", "CHAN#:PROB", "CHAN#:SCAL", "CHAN#:RANG", "CHAN#:OFFS",
                        "CHAN#:COUP", "CHAN#:BWL", "CHAN#:INV", "CHAN#:DISP", "CHAN#:IMP",
                        "CHAN#"),
            "yes: labels upper-cased, 10 characters; probe 0.1 .. 10000 (scale and offset "
            "follow); 1 mV .. 5 V/div times the probe", _T + "test_scope_channel_label_and_probe",
            query_only=("CHAN#",)),
    Covered("Timebase", ("TIM:REF", "TIM:RANG", "TIM:POS", "TIM:SCAL", "TIM:MODE", "TIM"),
            "yes: x_origin = position - reference divisions x scale; 1 ns .. 50 s/div",
            _T + "test_scope_timebase_reference_range_and_position", query_only=("TIM",)),
    Covered("Acquisition", ("ACQ:TYPE", "ACQ:COUN", "ACQ:MODE"),
            "partly: AVERage divides the front-end noise by sqrt(count), 2 .. 65536",
            _T + "test_scope_acquisition_count_and_type"),
    Covered("Trigger (edge)", ("TRIG:MODE", "TRIG:SWE", "TRIG:SOUR", "TRIG:EDGE:SOUR",
                               "TRIG:SLOP", "TRIG:EDGE:SLOP", "TRIG:LEV", "TRIG:EDGE:LEV",
                               "TRIG:EDGE:COUP", "TRIG:HOLD"),
            "partly: held and range-checked (level within 0.75 x full scale of the source); "
            "records are not re-timed on the trigger",
            _T + "test_scope_trigger_source_level_and_slope"),
    Covered("Measure", ("MEAS:SOUR", "MEAS:CLE", *(f"MEAS:{h}" for h in (
                "FREQ", "PER", "VPP", "VMAX", "VMIN", "VTOP", "VBAS", "VAMP", "VAV", "VRMS",
                "DUTY", "NDUT", "PWID", "NWID", "RIS", "FALL", "OVER"))),
            "yes: computed from the displayed record (a new acquisition while running), "
            "+9.9E+37 when it cannot be made",
            _T + "test_scope_measurements_of_a_known_sine; "
            + _T + "test_stock_drivers_drive_the_simulated_bench_and_see_the_vibrometer",
            set_only=("MEAS:CLE",)),
    Covered("Waveform", ("WAV:FORM", "WAV:PRE", "WAV:POIN", "WAV:POIN:MODE", "WAV:SOUR",
                         "WAV:BYT", "WAV:UNS", "WAV:DATA", "WAV:XINC", "WAV:XOR", "WAV:XREF",
                         "WAV:YINC", "WAV:YOR", "WAV:YREF", "WAV:TYPE", "WAV:COUN", "DIG"),
            "yes: BYTE, WORD and ASCii, every preamble field",
            _T + "test_scope_waveform_preamble_in_every_format",
            set_only=("DIG",),
            query_only=("WAV:PRE", "WAV:DATA", "WAV:XINC", "WAV:XOR", "WAV:XREF", "WAV:YINC",
                        "WAV:YOR", "WAV:YREF", "WAV:TYPE", "WAV:COUN")),
)
LEFT_OUT = (
    LeftOut("Trigger alignment of the record, trigger modes other than EDGE, `:TER?`",
            "the record starts when :DIG asks the world; re-timing it would shift the phase "
            "labrig's lock-in reads against the reference channel"),
    LeftOut("`MEAS:VUPP`/`VMID`/`VLOW`, user thresholds (`MEAS:DEF`), statistics, delay and "
            "phase", "thresholds stay at the 10/50/90 % defaults; `VOV` and `SLEW`, which "
            "QCoDeS's measurement subsystem also offers, are Infiniium names (-113)"),
    LeftOut("AVERage mode's 1000-point transfer limit, PEAK pairs, HRESolution",
            "the record holds one sample per point; types are held and reported"),
    LeftOut("QCoDeS's KeysightInfiniium instrument itself",
            "it drives the Infiniium family (its start-up sends `:SYST:HEAD`, "
            "`:WAV:STREAMING`, `:ACQ:BAND:TESTLIMITS?`); its measurement subsystem is used "
            "instead"),
    LeftOut("`:SYST:SET?`, `:DISP:DATA?` (screen images), FFT/MATH/WMEMory sources",
            "no physics behind them; -113"),
    LeftOut("The Infiniium argument order `:TRIG:LEV CHAN<n>,<level>` (QCoDeS's Infiniium "
            "channels send it)", "an InfiniiVision takes the level first; the emulator answers "
            "-224 (the second argument is not a source)"),
    LeftOut("Per-model ranges of the 1000 X (2 channels, 5 ns/div)",
            "one emulator serves the family as the 4-channel DSOX3024T labrig's bench uses "
            "(1 ns/div .. 50 s/div); the stock drivers' commands are the same"),
)
