"""The mover's quadrature encoder through a US Digital QSB (USB serial, hex-ASCII registers).

Real device: US Digital QSB-D/-M/-S USB quadrature interface, "QSB Command List" (document
version 1.28, 5/5/2021) and US Digital's Linux example programs; see docs/instruments.md,
"Mover encoder - US Digital QSB".

Confirmed (command list as used by public code: TMT's QSBLinearEncoderReader, US Digital examples):
  * USB serial (FTDI) 230400 8N1 (:attr:`QSBEncoder.default_baud_rate`); commands end in CR, LF
    or CR LF: ``R<rr>`` read register, ``W<rr><hex>`` write (data up to 8 hex digits), ``S<rr>``
    stream; a command sent while streaming (``R0E`` in the examples) stops the stream;
  * reply ``<r|w|s><rr><8 hex data>[<8 hex timestamp>]!`` + end of record, or ``e<code>``; the
    ``!`` is always present in current firmware; ``S0E`` is answered at once with a first record;
  * end-of-record register 0x15: bit0 LF, bit1 CR (sent as CR LF), bit2 timestamp appended,
    bit3 spaces between the fields; default 0x03;
  * 0x00 mode (0 = quadrature), 0x03 count mode (MDR0), 0x04 MDR1 / direction, 0x08 preset
    (max count), 0x09 clear (``W092`` clears the counter), 0x0B stream threshold (counts),
    0x0C stream interval, 0x0D timestamp reset (``W0D1``), 0x0E counter, 0x14 version,
    0x15 end of record, 0x16 save settings;
  * timestamp and interval unit 1/512 s = 1.953125 ms (the notes' "1.95 ms"); interval 0 is the
    fastest rate; the counter and the timestamp are 32-bit and wrap.

Checked and corrected: docs/instruments.md says ``W030B`` = up, 4X, modulo-N and ``W030C`` = 1X.
Those are the comments of US Digital's examples, and they cannot both hold under one bit layout
(0x0B and 0x0C differ in both the low and the next two bits). Under the LS7366R MDR0 layout the
QSB mirrors, bits 1:0 select the quadrature (00 clock/direction, 01 1X, 10 2X, 11 4X) and bits 3:2
the count mode (00 free-running, 01 single cycle, 10 range limit, 11 modulo-N): 0x0B = 4X range
limit, 0x0C = clock/direction modulo-N. TMT's reader (citing command list v1.28) writes 1/2/3 to
0x03 for 1X/2X/4X, which agrees with that layout. :meth:`QSBEncoder.configure` therefore writes
0x01/0x02/0x03 (free-running, so the count wraps at 2^32 and can be unwrapped).

Inferred (flagged): the version word layout (bits 31:12 serial number, 11:8 product 0 QSB-D /
1 QSB-M / 2 QSB-S, 7:0 firmware, from TMT's reader); that a write's new end-of-record value
already applies to its own reply (the driver accepts records with or without timestamp and
spaces, so it does not matter); the error codes (not public; the emulator uses
:data:`ERROR_CODES`).
"""

from __future__ import annotations

from labrig.bench.registry import (MAX_BAUD, MAX_TIMEOUT_S, REQUIRED, DriverContext,
                                   EmulatorContext, Endpoint, InstrumentSpec, Key, number,
                                   register)
from labrig.emulator import Emulator
from labrig.instruments.usdigital_qsb.driver import (REG_EOR, CountUnwrapper, QSBEncoder, QSBRecord,
                                                     QSBVersion, format_record, parse_record,
                                                     signed32)
from labrig.instruments.usdigital_qsb.emulator import QSBEmulator

__all__ = ["QSBEncoder", "QSBEmulator", "QSBRecord", "QSBVersion", "CountUnwrapper", "REG_EOR",
           "format_record", "parse_record", "signed32"]



#: emulator default (and the bench file's): the scale reading's jitter, 1 sigma (m): 0.3 of a 50 nm
#: count, so that repeated velocity readings scatter as a line fit's standard error states
DEFAULT_NOISE_M = 1.5e-8


def _driver(ctx: DriverContext) -> QSBEncoder:
    return QSBEncoder(ctx.transports["encoder"],
                      resolution_m_per_count=number(ctx.values, "resolution_m_per_count"))


def _emulators(ctx: EmulatorContext) -> dict[str, Emulator]:
    return {"encoder": QSBEmulator(ctx.world, number(ctx.values, "resolution_m_per_count"),
                                   noise_m=number(ctx.values, "noise_m"))}


register(InstrumentSpec(
    model="usdigital_qsb", section="encoder", role="encoder",
    title="US Digital QSB quadrature interface on the mover's scale (USB serial)",
    keys={
        "port": Key(str, REQUIRED, "serial port of the US Digital QSB, or 'sim'"),
        "baudrate": Key(int, QSBEncoder.default_baud_rate, "baud rate", lo=1, hi=MAX_BAUD),
        "resolution_m_per_count": Key((int, float), REQUIRED, "scale resolution per 4X count",
                                      "m", lo=0, hi=1, lo_open=True, hi_open=True),
        "timeout_s": Key((int, float), 1.0, "I/O timeout", "s", lo=0, hi=MAX_TIMEOUT_S,
                         lo_open=True),
        "noise_m": Key((int, float), DEFAULT_NOISE_M, "simulation: reading jitter of the "
                       "scale (vibration, interpolation), 1 sigma", "m", lo=0, hi=1e-3),
    },
    endpoints=(Endpoint("encoder", "serial", "port", "baudrate"),),
    driver=_driver, emulator=_emulators, prepare=lambda enc: enc.configure(),
    reading=lambda enc: f"{enc.position_m() * 1e3:.6f} mm"))
