"""Polytec OFV-5000 vibrometer controller (serial): driver and emulator.

The controller's RS-232 port (115200 8N1, LF both ways) sets the decoder ranges and reports
status; the velocity (and displacement) signal leaves it as an analog voltage that an
oscilloscope digitizes (see :mod:`labrig.instruments.vibrometer`). Commands from Polytec's
"RS-232 Interface Commands: OFV-5000 User Manual" as used in public lab code, see
docs/instruments.md, "Laser vibrometer".

Confirmed (public code): ``Get,VeloDec,0,Range`` -> ``125mm/s/V``; ``Set,VeloDec,0,Range,5mm/s/V``
(no reply); ``Get,VeloDec,0,MaxFreq`` -> e.g. ``20MHz`` or ``Not Available``;
``Get,SignalLevel,0,Value`` -> integer; ``GetDevInfo,Controller,0,Name``;
``Set,Interface,0,Echo,Off``; ``Get,DisplDec,0,Range``; decoder ranges written like ``5mm/s/V``,
``1m/s/V``, ``50nm/V``, ``20um/V``, ``1mm/V``. Ranges seen in public code: VD-08 0.2-50 mm/s/V,
VD-09 5 mm/s/V-1 m/s/V, DD-900 50 nm/V-5 mm/V.

Also seen in public code (Polytec's "RS-232 Interface Commands" as used there): decoder numbers
differ between installations (one has VD-08 = ``VeloDec,0``, VD-09 = ``VeloDec,1``, DD-300 =
``DisplDec,0``, DD-900 = ``DisplDec,1``); ``GetDevInfo,<decoder>,<n>,Name`` answers
``not Installed`` and the other ``GetDevInfo`` items ``Not Available`` for a decoder that is not
there; ``Get,VeloDec,<n>,SignalDelay`` (e.g. ``8.16 us``), ``GetDevInfo,VeloDec,<n>,MaxFreq``,
``Get,Controller,0,Version``, ``Get,SensorHead,0,Name``, ``Get,Interface,0,BaudRate``. The
emulator's decoder numbers are settable (``velocity_decoder_index``,
``displacement_decoder_index``), as the driver's are.

Inferred (configurable here): the default velocity range list (1, 2, 5, 10, 20, 50, 100, 200,
500, 1000 mm/s/V are seen in public code; 125 only as a reply example; 25 only on the OFV-3001's
OVD-02), the ``Set,DisplDec,<n>,Range,<r>`` setter, the over-range query
(``Get,VeloDec,<n>,OverRange`` -> ``0``/``1``, modelled on the OFV-3001's ``OVR``), the error reply
(``Error: ...``), the ``GetDevInfo,VeloDec,<n>,Range`` list format (comma-separated), the signal
level scale (0-100 here) and the echo format (each received line echoed with LF before the
reply); the emulator's version text, signal-delay value and sensor-head name, and ``Not
Available`` from ``Get`` on a decoder that is not there.
"""

from __future__ import annotations

import re
from collections import deque
from typing import Callable, Sequence, overload

import numpy as np

from labrig.emulator import Emulator
from labrig.instrument import Formatter, Instrument, InstrumentError, Setting, SettingOwner, \
    as_float, format_number, one_of, parse_bool
from labrig.sim.interface import Acquisition, NoiseSource
from labrig.transport import Transport

__all__ = ["PolytecOFV5000", "PolytecOFV5000Emulator", "VELOCITY_RANGES_MM_S_PER_V",
           "DISPLACEMENT_RANGES_NM_PER_V", "parse_velocity_range_mm_s_per_v",
           "format_velocity_range", "parse_displacement_range_nm_per_v",
           "format_displacement_range", "parse_frequency_hz", "format_frequency"]

#: default velocity-decoder ranges, mm/s/V (see the module docstring for which are confirmed)
VELOCITY_RANGES_MM_S_PER_V = (1.0, 2.0, 5.0, 10.0, 20.0, 25.0, 50.0, 100.0, 125.0, 200.0, 500.0,
                              1000.0)
#: DD-900 displacement ranges seen in public code, nm/V (inferred for other decoders)
DISPLACEMENT_RANGES_NM_PER_V = (50.0, 100.0, 200.0, 500.0, 1e3, 2e3, 5e3, 1e4, 2e4, 5e4, 1e5, 2e5,
                                5e5, 1e6, 2e6, 5e6)
ERROR_PREFIX = "Error"  # inferred form of the controller's error reply
OUTPUT_LIMIT_V = 10.0   # decoder analog output swing, +-V

_NUM = r"([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"


# -- range and frequency text ------------------------------------------------------------------

def parse_velocity_range_mm_s_per_v(text: str) -> float:
    """``125mm/s/V`` -> 125.0, ``1m/s/V`` -> 1000.0, ``500um/s/V`` -> 0.5 (trailing words such
    as ``LP`` ignored)."""
    m = re.match(_NUM + r"\s*(mm|m|um|µm)/s/V", text.strip())
    if not m:
        raise ValueError(f"not a velocity range: {text!r}")
    return float(m.group(1)) * {"mm": 1.0, "m": 1e3, "um": 1e-3, "µm": 1e-3}[m.group(2)]


def format_velocity_range(mm_s_per_v: float) -> str:
    """125 -> ``125mm/s/V``; 1000 and more in m/s/V (``1m/s/V``) as the controller writes it."""
    if mm_s_per_v >= 1000.0:
        return format_number(mm_s_per_v / 1000.0) + "m/s/V"
    return format_number(mm_s_per_v) + "mm/s/V"


def parse_displacement_range_nm_per_v(text: str) -> float:
    """``50nm/V`` -> 50.0, ``20um/V`` -> 2e4, ``1mm/V`` -> 1e6."""
    m = re.match(_NUM + r"\s*(nm|um|µm|mm)/V", text.strip())
    if not m:
        raise ValueError(f"not a displacement range: {text!r}")
    return float(m.group(1)) * {"nm": 1.0, "um": 1e3, "µm": 1e3, "mm": 1e6}[m.group(2)]


def format_displacement_range(nm_per_v: float) -> str:
    """50 -> ``50nm/V``, 2e4 -> ``20um/V``, 1e6 -> ``1mm/V``."""
    if nm_per_v >= 1e6:
        return format_number(nm_per_v / 1e6) + "mm/V"
    if nm_per_v >= 1e3:
        return format_number(nm_per_v / 1e3) + "um/V"
    return format_number(nm_per_v) + "nm/V"


def parse_frequency_hz(text: str) -> float:
    """``20MHz`` / ``20 MHz`` / ``1.5kHz`` / ``500Hz`` -> Hz."""
    m = re.match(_NUM + r"\s*([kKmMgG]?)Hz$", text.strip())
    if not m:
        raise ValueError(f"not a frequency: {text!r}")
    return float(m.group(1)) * {"": 1.0, "k": 1e3, "m": 1e6, "g": 1e9}[m.group(2).lower()]


def format_frequency(hz: float) -> str:
    """1.5e6 -> ``1.5MHz``, 2e4 -> ``20kHz``, 500 -> ``500Hz``."""
    for scale, unit in ((1e9, "GHz"), (1e6, "MHz"), (1e3, "kHz")):
        if hz >= scale:
            return f"{hz / scale:g}{unit}"
    return f"{hz:g}Hz"


# -- driver ------------------------------------------------------------------------------------

class _RangeSetting(Setting[float]):
    """A decoder range validated against the driver instance's own range list (``ranges_attr``)
    and, when the driver's ``verify_settings`` is set, read back after setting (the controller
    answers nothing to ``Set``, so the read-back is what catches a refused value)."""

    def __init__(self, get: str, set: str, doc: str, *, ranges_attr: str, unit: str,
                 parse: Callable[[str], float], format: Formatter) -> None:
        super().__init__(get, set, doc, unit=unit, parse=parse, format=format)
        self.ranges_attr = ranges_attr

    @overload
    def __get__(self, obj: None, objtype: type | None = None) -> Setting[float]: ...

    @overload
    def __get__(self, obj: SettingOwner, objtype: type | None = None) -> float: ...

    def __get__(self, obj: SettingOwner | None,
                objtype: type | None = None) -> Setting[float] | float:
        if obj is not None and not getattr(obj, self.ranges_attr):
            raise ValueError(f"{obj.label}: {self.name}: this controller has no such decoder")
        return super().__get__(obj, objtype)

    def __set__(self, obj: SettingOwner, value: object) -> None:
        if not isinstance(obj, PolytecOFV5000):
            raise TypeError(f"{self.name} is a setting of PolytecOFV5000, not of {obj!r}")
        label = f"{obj.label}: {self.name} [{self.unit}]"
        allowed = getattr(obj, self.ranges_attr)
        if not allowed:
            raise ValueError(f"{label}: this controller has no such decoder")
        try:
            number = as_float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{label} must be a number, got {value!r}") from None
        number = one_of(*allowed)(label, number)
        super().__set__(obj, number)
        if obj.verify_settings:
            got = self.__get__(obj)
            if not np.isclose(got, number, rtol=1e-9):
                raise InstrumentError(obj.label, str(self.set).format(
                                          value=self.format(number), **obj.template_args()),
                                      f"read back {got:g} {self.unit}, not {number:g}")


class PolytecOFV5000(Instrument):
    """Polytec OFV-5000 vibrometer controller on its RS-232 port (115200 8N1, LF both ways).

    ``velocity_decoder``/``displacement_decoder`` are the decoder indices in ``VeloDec,<n>`` /
    ``DisplDec,<n>`` (installations differ; ``None``: no displacement decoder). Range lists are
    per decoder model (see the module docstring: partly inferred). Replies that equal a command
    just sent are taken as the controller's echo and skipped, so echo on or off both work.
    """

    model = "Polytec OFV-5000"
    has_error_queue = False
    serial_settings = {"baudrate": 115200, "bytesize": 8, "parity": "N", "stopbits": 1}

    velocity_range_mm_s_per_v = _RangeSetting(
        "Get,VeloDec,{vdec},Range", "Set,VeloDec,{vdec},Range,{value}",
        "Velocity decoder range (output scale).", unit="mm/s/V",
        ranges_attr="velocity_ranges_mm_s_per_v", parse=parse_velocity_range_mm_s_per_v,
        format=format_velocity_range)
    displacement_range_nm_per_v = _RangeSetting(
        "Get,DisplDec,{ddec},Range", "Set,DisplDec,{ddec},Range,{value}",
        "Displacement decoder range (setter form inferred).", unit="nm/V",
        ranges_attr="displacement_ranges_nm_per_v", parse=parse_displacement_range_nm_per_v,
        format=format_displacement_range)
    max_frequency_hz = Setting.reading("Get,VeloDec,{vdec},MaxFreq",
                                       "Velocity decoder's maximum frequency at its range.",
                                       unit="Hz", parse=parse_frequency_hz)
    signal_level = Setting.reading("Get,SignalLevel,0,Value",
                                   "Optical signal level (integer; 0-100 in the emulator).",
                                   parse=int)
    echo = Setting("Get,Interface,0,Echo", "Set,Interface,0,Echo,{value}",
                   "Controller echoes received commands.", parse=parse_bool,
                   format=lambda v: "On" if v else "Off")

    def __init__(self, transport: Transport, *, velocity_decoder: int = 0,
                 displacement_decoder: int | None = None,
                 velocity_ranges_mm_s_per_v: Sequence[float] = VELOCITY_RANGES_MM_S_PER_V,
                 displacement_ranges_nm_per_v: Sequence[float] = DISPLACEMENT_RANGES_NM_PER_V,
                 overrange_command: str | None = "Get,VeloDec,{vdec},OverRange",
                 verify_settings: bool = True, name: str | None = None,
                 check_errors: bool = True) -> None:
        super().__init__(transport, name=name, check_errors=check_errors)
        self.velocity_decoder = int(velocity_decoder)
        self.displacement_decoder = (None if displacement_decoder is None
                                     else int(displacement_decoder))
        self.velocity_ranges_mm_s_per_v = tuple(sorted(float(r)
                                                       for r in velocity_ranges_mm_s_per_v))
        self.displacement_ranges_nm_per_v = (
            () if displacement_decoder is None
            else tuple(sorted(float(r) for r in displacement_ranges_nm_per_v)))
        self.overrange_command = overrange_command
        self.verify_settings = verify_settings
        self._unanswered: deque[str] = deque(maxlen=64)  # sent lines whose echo may still come

    @property
    def has_displacement_decoder(self) -> bool:
        return self.displacement_decoder is not None

    @property
    def has_overrange_status(self) -> bool:
        return self.overrange_command is not None

    def template_args(self) -> dict[str, object]:
        return {"vdec": self.velocity_decoder, "ddec": self.displacement_decoder}

    # -- wire ------------------------------------------------------------------------------
    def write(self, command: str) -> None:
        super().write(command)
        self._unanswered.append(command)

    def query(self, command: str) -> str:
        self._unanswered.append(command)
        reply = self._carry(command, lambda: self.transport.query(command))
        for _ in range(len(self._unanswered)):
            if reply not in self._unanswered:
                break
            while self._unanswered and self._unanswered.popleft() != reply:
                pass
            reply = self._carry(command, self.transport.read)
        self._unanswered.clear()
        return self.validate_reply(command, reply)

    def validate_reply(self, command: str, reply: str) -> str:
        reply = super().validate_reply(command, reply)
        if reply.startswith(ERROR_PREFIX):
            self.transport.clear_input()
            raise InstrumentError(self.label, command, "controller reported an error", reply)
        return reply

    # -- commands --------------------------------------------------------------------------
    def identify(self) -> str:
        """Controller name (``GetDevInfo,Controller,0,Name``)."""
        return self.query("GetDevInfo,Controller,0,Name")

    def echo_off(self) -> None:
        """``Set,Interface,0,Echo,Off``: the controller stops echoing commands."""
        self.write("Set,Interface,0,Echo,Off")

    @property
    def velocity_scale_m_s_per_v(self) -> float:
        """Velocity output scale in SI: the range (mm/s/V) / 1000."""
        return self.velocity_range_mm_s_per_v * 1e-3

    @property
    def displacement_scale_m_per_v(self) -> float:
        """Displacement output scale in SI: the range (nm/V) * 1e-9."""
        if not self.has_displacement_decoder:
            raise ValueError(f"{self.label}: displacement_scale_m_per_v: no displacement decoder "
                             "configured (displacement_decoder=None)")
        return self.displacement_range_nm_per_v * 1e-9

    def is_overrange(self) -> bool:
        """Velocity decoder over-range status (inferred command, see ``overrange_command``)."""
        if self.overrange_command is None:
            raise ValueError(f"{self.label}: is_overrange: no over-range command configured "
                             "(overrange_command=None)")
        command = self.overrange_command.format(**self.template_args())
        reply = self.query(command)
        try:
            return parse_bool(reply)
        except ValueError as exc:
            raise InstrumentError(self.label, command, f"cannot parse reply: {exc}",
                                  reply) from None


# -- emulator ----------------------------------------------------------------------------------

class PolytecOFV5000Emulator(Emulator):
    """An OFV-5000 controller: answers the serial commands and turns world motion into the
    decoders' analog output voltages (read by the scope emulator's input functions).

    :meth:`velocity_output_v` / :meth:`displacement_output_v` take a world acquisition
    (``foot_velocity_m_s``, ``foot_displacement_m``, ``t_s``) and return volts: motion / range
    plus white noise from ``world.rng`` (density in (m/s)/sqrt(Hz) or m/sqrt(Hz), over the
    bandwidth min(Nyquist, ``max_frequency_hz``)), clipped at +-10 V. A clipped output sets that
    decoder's over-range flag (which reflects the most recent output computed). The signal level
    is ``nominal_signal_level`` divided by how far the unclipped output would exceed 10 V: an
    emulator convention standing for a decoder losing lock when over-ranged (the real level is
    the optical return). Unknown commands and bad values answer ``Error: ...`` (inferred form).
    No physics of its own.
    """

    model = "OFV-5000"

    def __init__(self, world: NoiseSource | None = None, *,
                 velocity_ranges_mm_s_per_v: Sequence[float] = VELOCITY_RANGES_MM_S_PER_V,
                 velocity_range_mm_s_per_v: float = 125.0,
                 displacement_ranges_nm_per_v: Sequence[float] | None = None,
                 displacement_range_nm_per_v: float | None = None,
                 velocity_noise_density_m_s_rthz: float = 2e-8,
                 displacement_noise_density_m_rthz: float = 1e-12,
                 max_frequency_hz: float = 1.5e6, nominal_signal_level: int = 80,
                 controller_name: str = "OFV-5000", velocity_decoder_name: str = "VD-09",
                 displacement_decoder_name: str = "DD-900", echo: bool = False,
                 velocity_decoder_index: int = 0, displacement_decoder_index: int = 0,
                 velocity_signal_delay_s: float = 8.16e-6, firmware_version: str = "2.10",
                 sensor_head_name: str = "OFV-505") -> None:
        super().__init__()
        self.world = world
        self.velocity_decoder_index = int(velocity_decoder_index)
        self.displacement_decoder_index = int(displacement_decoder_index)
        self.velocity_signal_delay_s = float(velocity_signal_delay_s)
        self.firmware_version = firmware_version
        self.sensor_head_name = sensor_head_name
        self.velocity_ranges = tuple(sorted(float(r) for r in velocity_ranges_mm_s_per_v))
        if velocity_range_mm_s_per_v not in self.velocity_ranges:
            raise ValueError(f"velocity_range_mm_s_per_v = {velocity_range_mm_s_per_v!r} is not "
                             f"one of {list(self.velocity_ranges)}")
        self.velocity_range_mm_s_per_v = float(velocity_range_mm_s_per_v)
        self.displacement_ranges = (tuple(sorted(float(r) for r in displacement_ranges_nm_per_v))
                                    if displacement_ranges_nm_per_v else ())
        if self.displacement_ranges:
            d = (displacement_range_nm_per_v if displacement_range_nm_per_v is not None
                 else self.displacement_ranges[-1])
            if d not in self.displacement_ranges:
                raise ValueError(f"displacement_range_nm_per_v = {d!r} is not one of "
                                 f"{list(self.displacement_ranges)}")
            self.displacement_range_nm_per_v: float | None = float(d)
        else:
            self.displacement_range_nm_per_v = None
        for name, v in (("velocity_noise_density_m_s_rthz", velocity_noise_density_m_s_rthz),
                        ("displacement_noise_density_m_rthz", displacement_noise_density_m_rthz),
                        ("max_frequency_hz", max_frequency_hz)):
            if not v >= 0:
                raise ValueError(f"{name} = {v!r} must be >= 0")
        self.velocity_noise_density_m_s_rthz = float(velocity_noise_density_m_s_rthz)
        self.displacement_noise_density_m_rthz = float(displacement_noise_density_m_rthz)
        self.max_frequency_hz = float(max_frequency_hz)
        self.nominal_signal_level = int(nominal_signal_level)
        self.controller_name = controller_name
        self.velocity_decoder_name = velocity_decoder_name
        self.displacement_decoder_name = displacement_decoder_name
        self.echo = echo
        self.velocity_overrange = False
        self.displacement_overrange = False
        self._excess = {"velo": 1.0, "displ": 1.0}  # peak |unclipped output| / limit, >= 1

    @property
    def signal_level(self) -> int:
        return int(round(self.nominal_signal_level / max(self._excess.values())))

    # -- analog outputs --------------------------------------------------------------------
    def _output(self, signal: np.ndarray, t_s: np.ndarray, scale_per_v: float,
                density: float, key: str) -> tuple[np.ndarray, bool]:
        volts = np.asarray(signal, dtype=float) / scale_per_v
        rng = getattr(self.world, "rng", None)
        t = np.asarray(t_s, dtype=float)
        if rng is not None and density > 0 and t.size > 1:
            dt = float(t[1] - t[0])
            bandwidth = min(0.5 / dt, self.max_frequency_hz) if dt > 0 else 0.0
            sigma_v = density * np.sqrt(bandwidth) / scale_per_v
            volts = volts + rng.normal(0.0, sigma_v, volts.shape)
        peak = float(np.max(np.abs(volts))) if volts.size else 0.0
        self._excess[key] = max(1.0, peak / OUTPUT_LIMIT_V)
        over = peak > OUTPUT_LIMIT_V
        return np.clip(volts, -OUTPUT_LIMIT_V, OUTPUT_LIMIT_V), over

    def velocity_output_v(self, acquisition: Acquisition) -> np.ndarray:
        """Velocity decoder output (V) for ``acquisition.foot_velocity_m_s``."""
        out, self.velocity_overrange = self._output(
            acquisition.foot_velocity_m_s, acquisition.t_s, self.velocity_range_mm_s_per_v * 1e-3,
            self.velocity_noise_density_m_s_rthz, "velo")
        return out

    def displacement_output_v(self, acquisition: Acquisition) -> np.ndarray:
        """Displacement decoder output (V) for ``acquisition.foot_displacement_m``."""
        if self.displacement_range_nm_per_v is None:
            raise ValueError("displacement_output_v: this controller has no displacement decoder "
                             "(displacement_ranges_nm_per_v not given)")
        out, self.displacement_overrange = self._output(
            acquisition.foot_displacement_m, acquisition.t_s,
            self.displacement_range_nm_per_v * 1e-9, self.displacement_noise_density_m_rthz,
            "displ")
        return out

    # -- serial commands -------------------------------------------------------------------
    def handle(self, message: str) -> str | None:
        if self.echo:
            self.emit(message.encode("ascii", errors="replace") + self.reply_termination)
        fields = [f.strip() for f in message.strip().split(",")]
        try:
            return self._command(fields)
        except _Refused as exc:
            return f"{ERROR_PREFIX}: {exc}"

    def _command(self, f: list[str]) -> str | None:
        verb = f[0]
        key = tuple(f[1:4])
        velo = ("VeloDec", str(self.velocity_decoder_index))
        displ = ("DisplDec", str(self.displacement_decoder_index))
        has_displ = self.displacement_range_nm_per_v is not None
        absent = (len(f) == 4 and f[1] in ("VeloDec", "DisplDec")
                  and (key[:2] not in (velo, displ) or (key[:2] == displ and not has_displ)))
        if verb == "GetDevInfo" and len(f) == 4:
            if absent:
                return "not Installed" if key[2] == "Name" else "Not Available"
            if key == ("Controller", "0", "Name"):
                return self.controller_name
            if key == (*velo, "Name"):
                return self.velocity_decoder_name
            if key == (*velo, "Range"):
                return ",".join(format_velocity_range(r) for r in self.velocity_ranges)
            if key == (*velo, "MaxFreq"):
                return format_frequency(self.max_frequency_hz)
            if key[:2] == displ and key[2] in ("Name", "Range"):
                return (self.displacement_decoder_name if key[2] == "Name" else
                        ",".join(format_displacement_range(r) for r in self.displacement_ranges))
        elif verb == "Get" and len(f) == 4:
            if absent:
                return "Not Available"
            if key == (*velo, "SignalDelay"):
                return f"{self.velocity_signal_delay_s * 1e6:g} us"
            if key == ("Controller", "0", "Version"):
                return self.firmware_version
            if key == ("SensorHead", "0", "Name"):
                return self.sensor_head_name
            if key == ("Interface", "0", "BaudRate"):
                return "115200"
            if key == (*velo, "Range"):
                return format_velocity_range(self.velocity_range_mm_s_per_v)
            if key == (*velo, "MaxFreq"):
                return format_frequency(self.max_frequency_hz)
            if key == (*velo, "Name"):
                return self.velocity_decoder_name
            if key == (*velo, "OverRange"):
                return "1" if self.velocity_overrange else "0"
            if key == ("SignalLevel", "0", "Value"):
                return str(self.signal_level)
            if key == ("Interface", "0", "Echo"):
                return "On" if self.echo else "Off"
            if key[:2] == displ and key[2] in ("Range", "OverRange", "Name"):
                if key[2] == "Range" and self.displacement_range_nm_per_v is not None:
                    return format_displacement_range(self.displacement_range_nm_per_v)
                if key[2] == "Name":
                    return self.displacement_decoder_name
                return "1" if self.displacement_overrange else "0"
        elif verb == "Set" and len(f) == 5:
            value = f[4]
            if key == (*velo, "Range"):
                self.velocity_range_mm_s_per_v = self._pick(
                    value, parse_velocity_range_mm_s_per_v, self.velocity_ranges)
                return None
            if key == (*displ, "Range") and has_displ:
                self.displacement_range_nm_per_v = self._pick(
                    value, parse_displacement_range_nm_per_v, self.displacement_ranges)
                return None
            if key == ("Interface", "0", "Echo"):
                if value not in ("On", "Off"):
                    raise _Refused(f"invalid value {value!r}")
                self.echo = value == "On"
                return None
        raise _Refused("unknown command")

    @staticmethod
    def _pick(text: str, parse: Callable[[str], float], allowed: tuple[float, ...]) -> float:
        try:
            value = parse(text)
        except ValueError:
            raise _Refused(f"invalid value {text!r}") from None
        for r in allowed:
            if np.isclose(r, value, rtol=1e-9):
                return r
        raise _Refused(f"invalid value {text!r}")


class _Refused(Exception):
    """A command the emulated controller answers with an error line."""
