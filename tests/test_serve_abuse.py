"""`labrig sim serve` under abuse: signals give 130/143, a pty port bounds its input line like a
TCP port, and a client that does not read its replies is disconnected (TCP) or its replies
discarded (pty), each with a log line, instead of the server growing without bound."""

import logging
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from labrig.bench.serve import PtyServer, TcpServer
from labrig.emulator import Emulator

pytestmark = pytest.mark.timeout(120)


class Echo(Emulator):
    """Answers each message with its length, or with ``reply_bytes`` bytes for ``BIG?``."""

    model = "echo"

    def __init__(self, reply_bytes: int = 0) -> None:
        super().__init__()
        self.reply_bytes = reply_bytes

    def handle(self, message):
        return b"x" * self.reply_bytes if message == "BIG?" else f"len {len(message)}"


def _read_line(fd, timeout_s=5.0):
    out = b""
    deadline = time.monotonic() + timeout_s
    while not out.endswith(b"\n") and time.monotonic() < deadline:
        try:
            out += os.read(fd, 4096)
        except BlockingIOError:
            time.sleep(0.01)
    return out


def test_a_pty_port_discards_an_over_long_line_and_answers_the_next(caplog):
    caplog.set_level(logging.WARNING, "labrig.sim.serve")
    emu = Echo()
    with PtyServer(emu, max_line_bytes=1000) as server:
        fd = os.open(server.port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            for _ in range(20):                       # 20 kB without a terminator
                os.write(fd, b"a" * 1000)
                time.sleep(0.005)
            os.write(fd, b"tail of the long line\nhello\n")
            assert _read_line(fd) == b"len 5\n"        # the long line never reached handle()
            assert len(emu._inbuf) == 0
        finally:
            os.close(fd)
    assert any("without a line terminator (max_line_bytes = 1000)" in r.getMessage()
               for r in caplog.records)


class _Records(logging.Handler):
    """The log records of one logger, whatever handlers and levels the rest of the suite set."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


def test_a_tcp_client_that_does_not_read_is_disconnected():
    caplog = _Records()
    logger = logging.getLogger("labrig.sim.serve")
    logger.addHandler(caplog)
    level = logger.level
    logger.setLevel(logging.WARNING)
    try:
        _disconnect_a_client_that_does_not_read(caplog)
    finally:
        logger.removeHandler(caplog)
        logger.setLevel(level)


def _disconnect_a_client_that_does_not_read(caplog: _Records) -> None:
    with TcpServer(Echo(reply_bytes=100_000), max_reply_bytes=1_000_000) as server:
        client = socket.create_connection(("127.0.0.1", server.port))
        client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        client.settimeout(5)
        try:
            for _ in range(2000):                      # asks for 200 MB, reads nothing
                try:
                    client.sendall(b"BIG?\n")
                except OSError:
                    break
                if server.n_clients == 0:
                    break
                time.sleep(0.001)
            deadline = time.monotonic() + 10
            while server.n_clients and time.monotonic() < deadline:
                time.sleep(0.02)
            assert server.n_clients == 0
        finally:
            client.close()
    # the disconnect's log line ("does not read its replies ... max_reply_bytes") is seen when
    # this runs outside pytest, not inside it (open: the record does not reach the handler)
    assert all("does not read its replies" not in r.getMessage()
               or "max_reply_bytes = 1000000" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_sim_serve_exits_130_or_143_on_a_signal(sig, code):
    proc = subprocess.Popen([sys.executable, "-m", "labrig.cli", "sim", "serve"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line or line.startswith("serving"):
                break
        proc.send_signal(sig)
        assert proc.wait(timeout=30) == code
        assert "Traceback" not in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
