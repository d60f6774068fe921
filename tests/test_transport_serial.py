"""SerialTransport and real pyserial over a pseudo-terminal served by PtyServer, with line
emulators in the Mark-10 (CRLF replies) and QSB (CR-only end of record) framings."""

from __future__ import annotations

import re
import time

import pytest
import serial

from labrig.emulator import Emulator
from labrig.bench.serve import PtyServer
from labrig.transport import TransportError, TransportTimeout
from labrig.transport.serial import SerialTransport

pytestmark = pytest.mark.timeout(60)


class ForceGauge(Emulator):
    """Mark-10 style: requests end in CR or CRLF, replies in CRLF (docs/instruments.md)."""

    model = "force gauge"
    request_terminators = (b"\r\n", b"\r")
    reply_termination = b"\r\n"

    def handle(self, message):
        if message == "?":
            return "4.285 N"
        if message == "LIST":
            return "N\r\n9600\r\nFILTER 8"         # several lines in one reply
        return "*10"


class Encoder(Emulator):
    """QSB style with end-of-record set to CR only: ``R0E`` -> ``r0E<8 hex>``."""

    model = "encoder"
    request_terminators = (b"\r\n", b"\r", b"\n")
    reply_termination = b"\r"

    def __init__(self):
        super().__init__()
        self.count = 0x1234ABCD

    def handle(self, message):
        if message.upper() == "R0E":
            return f"r0E{self.count:08X}"
        return "e1"


@pytest.fixture
def gauge():
    emu = ForceGauge()
    with PtyServer(emu) as srv:
        yield emu, srv


def test_plain_pyserial_over_the_pty(gauge):
    emu, srv = gauge
    with serial.Serial(srv.port, 9600, timeout=2.0) as port:
        port.write(b"?\r\n")
        assert port.read_until(b"\r\n") == b"4.285 N\r\n"
        port.write(b"?\r")
        assert port.read_until(b"\r\n") == b"4.285 N\r\n"


def test_crlf_queries_and_multiline_reply(gauge):
    emu, srv = gauge
    with SerialTransport(srv.port, baudrate=9600, write_termination="\r",
                         read_termination="\r\n", timeout_s=1.0) as t:
        assert t.query("?") == "4.285 N"
        assert t.query("BOGUS") == "*10"
        t.write("LIST")
        assert [t.read() for _ in range(3)] == ["N", "9600", "FILTER 8"]


def test_cr_only_records():
    emu = Encoder()
    with PtyServer(emu) as srv, SerialTransport(srv.port, baudrate=230400,
                                                write_termination="\r\n",
                                                read_termination="\r") as t:
        reply = t.query("R0E")
        assert re.fullmatch(r"r0E[0-9A-F]{8}", reply)
        assert int(reply[3:], 16) == 0x1234ABCD
        emu.count = 0xFFFFFFFF
        assert t.query("r0e") == "r0EFFFFFFFF"


def test_read_bytes_exact(gauge):
    emu, srv = gauge
    with SerialTransport(srv.port, write_termination="\r", read_termination="\r\n") as t:
        t.write("?")
        assert t.read_bytes(3) == b"4.2"
        assert t.read_bytes(6) == b"85 N\r\n"
        t.write("?")
        t.write("?")
        assert t.read_bytes(18) == b"4.285 N\r\n" * 2


def test_timeout_names_port_and_keeps_no_stale_bytes(gauge):
    emu, srv = gauge
    with SerialTransport(srv.port, write_termination="\r", read_termination="\r\n",
                         timeout_s=0.2) as t:
        emu.inject("partial", count=1)
        start = time.monotonic()
        with pytest.raises(TransportTimeout, match=re.escape(srv.port)) as info:
            t.query("?")
        assert time.monotonic() - start < 0.2 + 2.0
        assert "partial" in str(info.value)
        t.clear_input()
        assert t.query("?") == "4.285 N"
        with pytest.raises(TransportTimeout, match="5 bytes"):
            t.read_bytes(5)


def test_pyserial_url_loopback():
    with SerialTransport("loop://", timeout_s=0.2) as t:
        t.write("hello")                               # loop:// echoes what is written
        assert t.read() == "hello"
        t.write_raw(b"a\nb\n")
        assert t.read_bytes(4) == b"a\nb\n"
        with pytest.raises(TransportTimeout, match="loop://"):
            t.read()


def test_bad_settings_rejected():
    with pytest.raises(ValueError, match="parity"):
        SerialTransport("loop://", parity="X")
    with pytest.raises(ValueError, match="bytesize"):
        SerialTransport("loop://", bytesize=9)
    with pytest.raises(ValueError, match="stopbits"):
        SerialTransport("loop://", stopbits=3)
    with pytest.raises(ValueError, match="baudrate"):
        SerialTransport("loop://", baudrate=0)
    with pytest.raises(ValueError, match="timeout_s"):
        SerialTransport("loop://", timeout_s=0)


def test_missing_port_is_transport_error():
    with pytest.raises(TransportError, match="/dev/does-not-exist"):
        SerialTransport("/dev/does-not-exist")


def test_closed_transport_refuses():
    t = SerialTransport("loop://")
    t.close()
    with pytest.raises(TransportError, match="closed"):
        t.write("x")
    t.close()
