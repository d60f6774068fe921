"""LC1015 load cell read through a Mark-10-compatible force indicator (RS-232, GCL2 commands).

Real device: the paper's LC1015 pressure sensor is read "on the dynamometer with the measurement
accuracy of 0.1 N" (preload adjustment, Fig. 17); neither the sensor's vendor nor the indicator is
identified in public sources, so labrig speaks the Mark-10 command set, "Gauge Control Language 2":
Mark-10 Series 5 User's Guide §9.8 "Command Set / GCL2" (same in Omega DFG55 User's Guide §9.6)
and Series 4 User's Guide §9.1.3-9.1.4 "Data Communication / Command Responses". See
docs/instruments.md, "LC1015 load cell and its indicator".

Confirmed in those manuals:
  * commands end in CR or CR LF (the LF is ignored); replies end in CR LF;
  * ``?`` displayed reading (depends on the operating mode), ``?C`` current, ``?PT``/``?PC`` peak
    tension/compression, ``?A`` average (Average mode), ``?ET`` external-trigger reading;
  * a reading is the number, a space and the unit if enabled ("Data format" menu), e.g.
    ``-18.78 lbF`` (18.78 lbF of tension) or ``4.285 N`` (compression); the polarity may be
    inverted or omitted; the number of decimals follows capacity and resolution;
  * ``LB OZ KG G N MN KN`` select the unit, ``CUR``/``PT``/``PC`` the display mode, ``CLR``
    clears the peaks, ``Z`` zeroes the display and clears the peaks;
  * ``LIST`` dumps the settings, e.g. ``V1.00;LBF;CUR;FLTC8;FLTP1;AOUT00;AOFF5;FULL;MIT;POL;B0``
    (firmware first, unit second, battery last) -- Series 5 only;
  * errors: ``*10`` illegal command, ``*11`` not applicable, ``*12`` invalid specifier,
    ``*22`` value too large.

Inferred (configurable, flagged here):
  * the baud rate: not in the manuals; public code uses 9600 8N1 (:attr:`default_baud_rate`,
    a bench setting);
  * whether a setting command (``Z``, ``CLR``, units) is answered on success: assumed not
    (``write_ack=False``); with ``write_ack=True`` the driver reads one line after each command;
  * ``identify``: the indicator has no ``*IDN?``; the driver reports its bench model string plus
    the ``LIST`` dump, or the model string alone if ``LIST`` is refused;
  * peak readings: returned in the compression-positive convention whatever sign the indicator
    prints (tension peak <= 0, compression peak >= 0).

The emulator (:class:`Mark10Emulator`) reads the true force from the shared sim world and adds a
zero offset, Gaussian noise and the display resolution (0.1 N default, as in the paper).
"""

from __future__ import annotations

import math
import re

import numpy as np

from labrig.bench.registry import (MAX_BAUD, MAX_TIMEOUT_S, REQUIRED, DriverContext,
                                   EmulatorContext, Endpoint, InstrumentSpec, Key, number,
                                   register)
from labrig.emulator import Emulator
from labrig.instrument import Instrument, InstrumentError, Setting
from labrig.sim.interface import ForceWorld
from labrig.transport import Transport

# -- units ---------------------------------------------------------------------------------------

#: 1 lbf = 0.45359237 kg x 9.80665 m/s^2 (exact by definition)
#: emulator defaults (and the bench file's): display resolution and reading noise, 1 sigma (N)
DEFAULT_RESOLUTION_N = 0.1
DEFAULT_NOISE_N = 0.03
LBF_N = 4.4482216152605
#: 1 kgf = standard gravity x 1 kg (exact)
KGF_N = 9.80665

#: unit as the indicator prints it -> (newtons per unit, command that selects it)
UNITS: dict[str, tuple[float, str]] = {
    "lbF": (LBF_N, "LB"),
    "ozF": (LBF_N / 16.0, "OZ"),
    "kgF": (KGF_N, "KG"),
    "gF": (KGF_N * 1e-3, "G"),
    "N": (1.0, "N"),
    "mN": (1e-3, "MN"),
    "kN": (1e3, "KN"),
}
UNIT_COMMANDS: dict[str, str] = {unit: cmd for unit, (_, cmd) in UNITS.items()}
COMMAND_UNITS: dict[str, str] = {cmd: unit for unit, cmd in UNIT_COMMANDS.items()}
# every spelling seen in replies, LIST dumps or commands, upper-cased -> canonical unit
_UNIT_SPELLINGS: dict[str, str] = {u.upper(): u for u in UNITS} | dict(COMMAND_UNITS)

#: GCL2 error codes (Series 5 User's Guide §9.8)
ERROR_CODES: dict[int, str] = {
    10: "illegal command",
    11: "not applicable",
    12: "invalid specifier",
    22: "value too large",
}

_READING = re.compile(r"\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*([A-Za-z]+)?\s*")
_ERROR = re.compile(r"\s*\*(\d+)\s*")


def canonical_unit(text: object) -> str:
    """``'lbf'``, ``'LBF'``, ``'LB'`` -> ``'lbF'``; ValueError naming the allowed units."""
    unit = _UNIT_SPELLINGS.get(str(text).strip().upper())
    if unit is None:
        raise ValueError(f"force unit {text!r} is not one of {list(UNITS)} "
                         f"(or the commands {list(COMMAND_UNITS)})")
    return unit


def force_to_n(value: float, unit: str) -> float:
    """A force in ``unit`` (any spelling of :data:`UNITS`) in newtons."""
    return float(value) * UNITS[canonical_unit(unit)][0]


def parse_reading(reply: str) -> tuple[float, str | None]:
    """``'-18.78 lbF'`` -> ``(-18.78, 'lbF')``; ``'4.285'`` (unit off) -> ``(4.285, None)``."""
    m = _READING.fullmatch(reply)
    if not m:
        raise ValueError(f"not a force reading: {reply!r}")
    return float(m.group(1)), (canonical_unit(m.group(2)) if m.group(2) else None)


def _unit_from_list(reply: str) -> str:
    """The unit field (second) of a ``LIST`` dump."""
    fields = reply.split(";")
    if len(fields) < 2:
        raise ValueError(f"LIST reply has no unit field: {reply!r}")
    return canonical_unit(fields[1])


def _unit_validator(label: str, value: object) -> str:
    try:
        return canonical_unit(value)
    except ValueError as exc:
        raise ValueError(f"{label}: {exc}") from None


# -- driver --------------------------------------------------------------------------------------

class Mark10Indicator(Instrument):
    """Force indicator of the LC1015 load cell; forces in newtons, compression > 0.

    ``unit`` is the unit the indicator is known to display (used when it prints numbers without
    unit); it follows every unit the indicator prints and every unit command sent.
    ``write_termination`` is CR (or CR LF); replies end in CR LF.
    """

    model = "Mark-10-compatible force indicator (LC1015 load cell)"
    default_baud_rate = 9600  # inferred (public code); a bench setting, 8N1

    display_unit = Setting("LIST", "{value}",
                           "Display unit: read from the LIST dump (Series 5), set with "
                           "LB OZ KG G N MN KN", validator=_unit_validator, values=UNIT_COMMANDS,
                           parse=_unit_from_list)

    def __init__(self, transport: Transport, *, name: str | None = None, unit: str = "N",
                 write_termination: str = "\r", invert_polarity: bool = False,
                 write_ack: bool = False, model: str | None = None) -> None:
        if write_termination not in ("\r", "\r\n"):
            raise ValueError(f"write_termination = {write_termination!r} is not one of "
                             f"['\\r', '\\r\\n']")
        if model is not None:
            self.model = model
        super().__init__(transport, name=name)
        transport.write_termination = write_termination
        transport.read_termination = "\r\n"
        self.known_unit = canonical_unit(unit)
        self.polarity = -1.0 if invert_polarity else 1.0
        self.write_ack = write_ack

    # -- wire ------------------------------------------------------------------------------
    def write(self, command: str) -> None:
        """Send a command; with ``write_ack`` read and check its one-line answer."""
        super().write(command)
        if self.write_ack:
            reply = self._carry(command, self.transport.read)
            self._raise_if_error(command, reply)
        if command in COMMAND_UNITS:
            self.known_unit = COMMAND_UNITS[command]

    def query(self, command: str) -> str:
        """Send a query; an error reply ``*NN`` raises :class:`InstrumentError`."""
        reply = super().query(command)
        self._raise_if_error(command, reply)
        return reply

    def _raise_if_error(self, command: str, reply: str) -> None:
        m = _ERROR.fullmatch(reply)
        if m:
            code = int(m.group(1))
            meaning = ERROR_CODES.get(code, "undocumented error code")
            self.transport.clear_input()
            raise InstrumentError(self.label, command, f"indicator error *{code}: {meaning}",
                                  reply)

    def _reading_n(self, command: str) -> float:
        reply = self.query(command)
        try:
            value, unit = parse_reading(reply)
        except ValueError as exc:
            raise InstrumentError(self.label, command, f"cannot parse reply: {exc}",
                                  reply) from None
        if unit is None:
            unit = self.known_unit
        else:
            self.known_unit = unit
        return self.polarity * value * UNITS[unit][0]

    # -- readings (N, compression > 0) -----------------------------------------------------
    def force_n(self) -> float:
        """The displayed reading ``?`` (current or a peak, per the display mode) [N]."""
        return self._reading_n("?")

    def current_n(self) -> float:
        """The current (real-time) reading ``?C`` [N]."""
        return self._reading_n("?C")

    def peak_tension_n(self) -> float:
        """The tension peak ``?PT`` since the last CLR/Z, as a force <= 0 [N]."""
        return -abs(self._reading_n("?PT"))

    def peak_compression_n(self) -> float:
        """The compression peak ``?PC`` since the last CLR/Z, as a force >= 0 [N]."""
        return abs(self._reading_n("?PC"))

    def average_n(self) -> float:
        """The Average-mode reading ``?A`` [N]; ``*11`` (not applicable) raises when the
        indicator has no average."""
        return self._reading_n("?A")

    def read_mean_n(self, n: int) -> float:
        """Mean of ``n`` current readings (``?C``), 1 <= n <= 100000 [N]."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= 100_000:
            raise ValueError(f"{self.label}: n = {n!r} is outside the allowed range "
                             f"[1, 100000] (an integer)")
        return float(np.mean([self.current_n() for _ in range(int(n))]))

    # -- commands --------------------------------------------------------------------------
    def zero(self) -> None:
        """``Z``: zero the display (the present load becomes 0) and clear the peaks."""
        self.write("Z")

    def clear_peaks(self) -> None:
        """``CLR``: clear the peak tension and compression."""
        self.write("CLR")

    def set_unit(self, unit: str) -> None:
        """Select the display unit (``'N'``, ``'lbF'``, ... or the command ``'LB'``, ...)."""
        self.display_unit = unit

    def list_settings(self) -> list[str]:
        """The ``LIST`` dump split at ``;`` (firmware version first, unit second)."""
        return self.query("LIST").split(";")

    def identify(self) -> str:
        """Bench model string plus the ``LIST`` dump (no ``*IDN?`` on this indicator; inferred
        approach). A refused ``LIST`` (``*10``, e.g. Series 4) leaves the model string alone."""
        try:
            listing = self.query("LIST")
        except InstrumentError as exc:
            if exc.reply is not None and _ERROR.fullmatch(exc.reply):
                return f"{self.model} (no LIST; model from the bench file)"
            raise
        return f"{self.model}; LIST {listing}"


# -- emulator ------------------------------------------------------------------------------------

def _nice_step(step: float) -> float:
    """The 1-2-5 x 10^k step nearest (in log) to ``step``."""
    e = math.floor(math.log10(step) + 1e-9)
    mantissa = step / 10.0 ** e
    best = min((1.0, 2.0, 5.0, 10.0), key=lambda c: abs(math.log(mantissa / c)))
    return best * 10.0 ** e


class Mark10Emulator(Emulator):
    """A Mark-10-compatible indicator on the LC1015 load cell of the shared sim world.

    A reading is ``world.load_cell_force_n() + zero_offset_n - tare + N(0, noise_n)``, shown
    rounded to the display resolution ``resolution_n`` (N; in other units the nearest 1-2-5
    step) in the current unit. ``Z`` sets the tare to the present noise-free load (so it removes
    ``zero_offset_n``) and clears the peaks. Peaks follow the readings taken (the emulator samples
    only when asked). ``?A`` averages ``average_samples`` fresh readings. Without a world the
    load is 0 N and the noise comes from ``numpy.random.default_rng(seed)``.
    """

    model = "mark10-indicator"
    request_terminators = (b"\r\n", b"\r")
    reply_termination = b"\r\n"

    def __init__(self, world: ForceWorld | None = None, resolution_n: float = DEFAULT_RESOLUTION_N,
                 noise_n: float = DEFAULT_NOISE_N,
                 zero_offset_n: float = 0.0, *, unit: str = "N", show_unit: bool = True,
                 mode: str = "CUR", average_samples: int = 10, firmware: str = "V1.00",
                 seed: int | None = None) -> None:
        super().__init__()
        if not resolution_n > 0:
            raise ValueError(f"resolution_n = {resolution_n!r} N is outside the allowed range "
                             f"(0, inf) N")
        if not noise_n >= 0:
            raise ValueError(f"noise_n = {noise_n!r} N is outside the allowed range [0, inf) N")
        if mode not in ("CUR", "PT", "PC"):
            raise ValueError(f"mode = {mode!r} is not one of ['CUR', 'PT', 'PC']")
        if not 1 <= average_samples <= 10_000:
            raise ValueError(f"average_samples = {average_samples!r} is outside the allowed "
                             f"range [1, 10000]")
        self.world = world
        self.resolution_n = float(resolution_n)
        self.noise_n = float(noise_n)
        self.zero_offset_n = float(zero_offset_n)
        self.unit = canonical_unit(unit)
        self.show_unit = show_unit
        self.mode = mode
        self.average_samples = int(average_samples)
        self.firmware = firmware
        self.tare_n = 0.0
        self.peak_tension_n = 0.0      # magnitude
        self.peak_compression_n = 0.0
        self._rng = world.rng if world is not None else np.random.default_rng(seed)

    # -- the load --------------------------------------------------------------------------
    def _load_n(self) -> float:
        true = float(self.world.load_cell_force_n()) if self.world is not None else 0.0
        return true + self.zero_offset_n - self.tare_n

    def sample_n(self) -> float:
        """One noisy reading (N, before display rounding); updates the peaks."""
        f = self._load_n() + (float(self._rng.normal(0.0, self.noise_n)) if self.noise_n else 0.0)
        self.peak_compression_n = max(self.peak_compression_n, f)
        self.peak_tension_n = max(self.peak_tension_n, -f)
        return f

    def display_step(self) -> float:
        """Display step in the current unit."""
        return _nice_step(self.resolution_n / UNITS[self.unit][0])

    def format_reading(self, value_n: float) -> str:
        """``value_n`` as the indicator prints it: rounded to the display step, unit suffix."""
        step = self.display_step()
        value = round(value_n / UNITS[self.unit][0] / step) * step
        decimals = max(0, -math.floor(math.log10(step) + 1e-9))
        text = f"{value:.{decimals}f}"
        if float(text) == 0.0:
            text = text.lstrip("-")
        return f"{text} {self.unit}" if self.show_unit else text

    # -- wire ------------------------------------------------------------------------------
    def handle(self, message: str) -> str | None:
        cmd = message.strip()
        if cmd == "?C":
            return self.format_reading(self.sample_n())
        if cmd == "?":
            f = self.sample_n()
            if self.mode == "PT":
                f = -self.peak_tension_n
            elif self.mode == "PC":
                f = self.peak_compression_n
            return self.format_reading(f)
        if cmd == "?PT":
            self.sample_n()
            return self.format_reading(-self.peak_tension_n)
        if cmd == "?PC":
            self.sample_n()
            return self.format_reading(self.peak_compression_n)
        if cmd == "?A":
            return self.format_reading(
                float(np.mean([self.sample_n() for _ in range(self.average_samples)])))
        if cmd == "?ET":
            return "*11"  # no external-trigger reading: not applicable
        if cmd == "Z":
            self.tare_n += self._load_n()
            self._clear_peaks()
            return None
        if cmd == "CLR":
            self._clear_peaks()
            return None
        if cmd in COMMAND_UNITS:
            self.unit = COMMAND_UNITS[cmd]
            return None
        if cmd in ("CUR", "PT", "PC"):
            self.mode = cmd
            return None
        if cmd == "LIST":
            return f"{self.firmware};{self.unit.upper()};{self.mode};FLTC0;FLTP0;AOFF0;POL;B0"
        return "*10"

    def _clear_peaks(self) -> None:
        self.peak_tension_n = 0.0
        self.peak_compression_n = 0.0



# -- the bench: [load_cell] ------------------------------------------------------------------------

def _driver(ctx: DriverContext) -> Mark10Indicator:
    return Mark10Indicator(ctx.transports["load_cell"])


def _emulators(ctx: EmulatorContext) -> dict[str, Emulator]:
    v = ctx.values
    return {"load_cell": Mark10Emulator(ctx.world, resolution_n=number(v, "resolution_n"),
                                        noise_n=number(v, "noise_n"))}


register(InstrumentSpec(
    model="mark10", section="load_cell", role="force_sensor",
    title="load cell through a Mark-10-compatible force indicator (RS-232)",
    keys={
        "port": Key(str, REQUIRED, "serial port of the force indicator, or 'sim'"),
        "baudrate": Key(int, Mark10Indicator.default_baud_rate, "baud rate", lo=1, hi=MAX_BAUD),
        "resolution_n": Key((int, float), DEFAULT_RESOLUTION_N, "simulation: display resolution",
                            "N", lo=0, hi=10.0, lo_open=True),
        "noise_n": Key((int, float), DEFAULT_NOISE_N, "simulation: reading noise, 1 sigma", "N",
                       lo=0, hi=10.0),  # 10 N: half the largest preload a protocol sets
        "timeout_s": Key((int, float), 1.0, "I/O timeout", "s", lo=0, hi=MAX_TIMEOUT_S,
                         lo_open=True),
    },
    endpoints=(Endpoint("load_cell", "serial", "port", "baudrate"),),
    driver=_driver, emulator=_emulators, reading=lambda cell: f"{cell.force_n():.3f} N"))
