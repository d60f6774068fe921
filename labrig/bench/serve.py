"""Serve emulators to outside programs: a raw-socket SCPI port, a HiSLIP port or a pseudo-terminal.

:class:`TcpServer` listens like a LAN instrument's raw-socket port 5025 (several clients at once,
each with its own input state; the VISA resource ``TCPIP0::127.0.0.1::<port>::SOCKET``); :class:`PtyServer` opens a pseudo-terminal in
raw mode whose slave device (``/dev/pts/N``) a serial program such as pyserial opens like a real
port. Both relay bytes between the wire and one emulator (``emulator.receive`` in,
``emulator.output`` out) on a daemon thread, call ``emulator.poll()`` every ``poll_interval_s``
so streaming emulators can emit, and honour ``emulator.dropped`` (TCP: the connection is closed;
pty: the device goes silent until the fault is cleared).

:class:`~labrig.transport.hislip.HislipServer` (kind ``"hislip"``) serves an emulator over HiSLIP
(``TCPIP0::127.0.0.1::hislip0,<port>::INSTR``). :func:`serve_bench` sets up what ``labrig sim
serve`` serves for a bench file and :func:`served_bench_text` writes the bench file pointing at it.

Thread safety: the emulator is touched only from the server thread, and always while holding
``lock``; servers whose emulators share one simulated world pass the same lock
(:func:`serve_all` does) so their access is serialized.
"""

from __future__ import annotations

import errno
import logging
import os
import selectors
import socket
import threading
import time
import tty
from collections.abc import Iterator, Mapping
from contextlib import AbstractContextManager
from typing import IO, TYPE_CHECKING, Union

from labrig.transport.hislip import HislipServer
from labrig.transport.server_thread import ServerThread

if TYPE_CHECKING:  # pragma: no cover
    from labrig.bench.config import BenchConfig
    from labrig.bench.registry import BenchValue
    from labrig.emulator import Emulator
    from labrig.clock import Clock
    from labrig.sim.world import SimWorld

_RECV_SIZE = 1 << 16
#: default longest input line a client may send without a terminator (bytes)
MAX_LINE_BYTES = 1 << 20
#: default most reply bytes kept for one client that does not read them (bytes): a TCP client
#: is disconnected beyond it, a pty's unread output is discarded
MAX_REPLY_BYTES = 64 << 20

log = logging.getLogger("labrig.sim.serve")


def _check_reply_limit(max_reply_bytes: int) -> None:
    if not 1 <= int(max_reply_bytes) <= 1 << 34:
        raise ValueError(f"max_reply_bytes = {max_reply_bytes!r} is outside [1, 2**34] bytes")


#: what the servers of one world hold around every emulator call (a threading lock)
EmulatorLock = AbstractContextManager[object]


class _EmulatorServer(ServerThread):
    """Common part of the raw-socket and pty servers: the outgoing byte queue (the thread, the
    lock and the lifecycle are :class:`~labrig.transport.server_thread.ServerThread`'s)."""

    def __init__(self, emulator: Emulator, *, lock: EmulatorLock | None = None,
                 poll_interval_s: float = 0.01) -> None:
        super().__init__(emulator, lock=lock, poll_interval_s=poll_interval_s)
        self._out = bytearray()          # bytes taken from the emulator, not yet sent

    @property
    def resource(self) -> str:
        """Where clients reach this server (VISA resource or device path)."""
        raise NotImplementedError

    # -- emulator access (always under the lock) -------------------------------------------
    def _feed(self, data: bytes) -> None:
        with self.lock:
            self.emulator.receive(data)
            self._take_output()

    def _poll(self) -> None:
        with self.lock:
            self.emulator.poll()
            self._take_output()

    def _take_output(self) -> None:
        out = self.emulator.output
        if out:
            if self.emulator.dropped:
                out.clear()
                return
            if self._out:
                self._out += out
                out.clear()
            else:   # hand the buffer over without copying (big blocks); the emulator gets a new one
                self._out = out
                self.emulator.output = bytearray()

    def _discard_output(self) -> None:
        with self.lock:
            self.emulator.output.clear()
        self._out.clear()


class _Session:
    """One TCP client: its socket, its own unparsed input and its unsent reply bytes."""

    __slots__ = ("sock", "inbuf", "out", "overrun", "peer")

    def __init__(self, sock: socket.socket, peer: str) -> None:
        self.sock = sock
        self.inbuf = bytearray()    # the emulator's input buffer while this client is served
        self.out = bytearray()
        self.overrun = False        # discarding the rest of an over-long line
        self.peer = peer


class TcpServer(_EmulatorServer):
    """Raw-socket SCPI server for one emulator (like a LAN instrument's port 5025).

    ``TcpServer(emulator, host="127.0.0.1", port=0)``: port 0 picks a free port; ``.port`` and
    ``.resource`` (``TCPIP0::<host>::<port>::SOCKET``) tell the one chosen. Up to
    ``max_clients`` clients at once, like the sessions of a LAN instrument: each has its own
    input buffer (a half-sent line of one never mixes with another's) and gets the replies to
    its own messages, all talking to the same emulator under ``lock``; what the emulator emits
    on its own (``poll``: streaming) goes to the client that sent the last message. A client
    beyond ``max_clients`` gets one line saying so and is closed at once. A line longer than
    ``max_line_bytes`` without a terminator is discarded up to its terminator (memory stays
    bounded), the client gets an error line (and an SCPI emulator queues -363 "Input buffer
    overrun"), and a warning goes to the ``labrig.sim.serve`` logger. A client that lets more
    than ``max_reply_bytes`` of replies pile up unread is disconnected, with a warning there.
    A new client starts with no stale reply bytes. When ``emulator.dropped`` becomes true every connection is closed
    (and new ones are closed at once until the fault is cleared).
    """

    kind = "tcp"

    def __init__(self, emulator: Emulator, host: str = "127.0.0.1", port: int = 0, *,
                 lock: EmulatorLock | None = None, poll_interval_s: float = 0.01, max_clients: int = 8,
                 max_line_bytes: int = MAX_LINE_BYTES,
                 max_reply_bytes: int = MAX_REPLY_BYTES) -> None:
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"port = {port!r} is outside [0, 65535]")
        if not 1 <= int(max_clients) <= 1024:
            raise ValueError(f"max_clients = {max_clients!r} is outside [1, 1024]")
        if not 1 <= int(max_line_bytes) <= 1 << 31:
            raise ValueError(f"max_line_bytes = {max_line_bytes!r} is outside [1, 2**31] bytes")
        _check_reply_limit(max_reply_bytes)
        super().__init__(emulator, lock=lock, poll_interval_s=poll_interval_s)
        self.max_reply_bytes = int(max_reply_bytes)
        self.host = host
        self.max_clients = int(max_clients)
        self.max_line_bytes = int(max_line_bytes)
        try:
            self._listener = socket.create_server((host, int(port)), backlog=8)
        except OSError as exc:
            self._close_resources()
            raise ValueError(f"host = {host!r}, port = {port!r}: cannot listen: "
                             f"{exc.strerror or exc}") from None
        self._listener.setblocking(False)
        self.port: int = self._listener.getsockname()[1]
        self._sessions: dict[socket.socket, _Session] = {}
        self._current: _Session | None = None   # gets what the emulator emits on its own

    @property
    def resource(self) -> str:
        """The VISA resource string of this port."""
        return f"TCPIP0::{self.host}::{self.port}::SOCKET"

    @property
    def n_clients(self) -> int:
        """Clients connected now."""
        return len(self._sessions)

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        sel.register(self._listener, selectors.EVENT_READ, "listen")
        next_poll = time.monotonic() + self.poll_interval_s
        try:
            while not self._stop.is_set():
                wait = max(0.0, next_poll - time.monotonic()) if self._sessions else 0.1
                for key, events in sel.select(wait):
                    if key.data == "wake":
                        return
                    if key.data == "listen":
                        self._accept(sel)
                        continue
                    sess = self._sessions.get(key.fileobj)  # type: ignore[call-overload]
                    if sess is None:
                        continue
                    if events & selectors.EVENT_READ:
                        self._on_readable(sel, sess)
                    if sess.sock in self._sessions and events & selectors.EVENT_WRITE:
                        self._send(sel, sess)
                if self._sessions and time.monotonic() >= next_poll:
                    self._poll_into(self._current)
                    self._after_emulator(sel)
                    next_poll = time.monotonic() + self.poll_interval_s
        finally:
            for sess in list(self._sessions.values()):
                self._drop(sel, sess)
            sel.close()

    def _accept(self, sel: selectors.BaseSelector) -> None:
        try:
            conn, addr = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        if self.emulator.dropped:            # the instrument is "off the network"
            conn.close()
            return
        peer = f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) else str(addr)
        if len(self._sessions) >= self.max_clients:
            log.warning("%s port %d: refused %s: %d clients connected already (max_clients)",
                        self.emulator.model, self.port, peer, len(self._sessions))
            try:
                conn.setblocking(False)
                conn.send(f"labrig sim serve: {self.emulator.model} port {self.port} refuses "
                          f"the connection: {len(self._sessions)} clients connected already "
                          f"(max {self.max_clients})\n".encode())
            except OSError:
                pass
            conn.close()
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if not self._sessions:
            self._discard_output()
        sess = _Session(conn, peer)
        self._sessions[conn] = sess
        if self._current is None:
            self._current = sess
        sel.register(conn, selectors.EVENT_READ, "client")

    def _on_readable(self, sel: selectors.BaseSelector, sess: _Session) -> None:
        try:
            data = sess.sock.recv(_RECV_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:                         # client went away
            self._drop(sel, sess)
            return
        self._current = sess
        if sess.overrun:                     # discard the rest of the over-long line
            cut = min((i for i in (data.find(t) for t in self.emulator.request_terminators)
                       if i >= 0), default=-1)
            if cut < 0:
                return
            sess.overrun = False
            data = data[cut:]
        self._feed_from(sess, data)
        if len(sess.inbuf) > self.max_line_bytes:
            self._overrun(sess)
        self._after_emulator(sel)

    def _feed_from(self, sess: _Session, data: bytes) -> None:
        """The emulator takes ``data`` with ``sess``'s input buffer; its replies go to ``sess``."""
        emu = self.emulator
        with self.lock:
            saved, emu._inbuf = emu._inbuf, sess.inbuf
            try:
                emu.receive(data)
            finally:
                sess.inbuf, emu._inbuf = emu._inbuf, saved
            self._move_output(sess)

    def _poll_into(self, sess: _Session | None) -> None:
        with self.lock:
            self.emulator.poll()
            if sess is not None:
                self._move_output(sess)
            else:
                self.emulator.output.clear()

    def _move_output(self, sess: _Session) -> None:
        out = self.emulator.output
        if out:
            if not self.emulator.dropped:
                sess.out += out
            out.clear()

    def _overrun(self, sess: _Session) -> None:
        n = len(sess.inbuf)
        sess.inbuf.clear()
        sess.overrun = True
        log.warning("%s port %d: %s sent %d bytes without a line terminator (max_line_bytes = "
                    "%d): discarded up to the next terminator", self.emulator.model, self.port,
                    sess.peer, n, self.max_line_bytes)
        push = getattr(self.emulator, "push_error", None)
        if callable(push):
            with self.lock:
                push(-363, "Input buffer overrun")
        sess.out += (f"labrig sim serve: error: input line longer than {self.max_line_bytes} "
                     f"bytes without a terminator; discarded up to the next terminator"
                     ).encode() + self.emulator.reply_termination

    def _after_emulator(self, sel: selectors.BaseSelector) -> None:
        if self.emulator.dropped:
            for sess in list(self._sessions.values()):
                self._drop(sel, sess)
            return
        for sess in list(self._sessions.values()):
            if sess.out:
                self._send(sel, sess)
            if sess.sock in self._sessions and len(sess.out) > self.max_reply_bytes:
                log.warning("%s port %d: %s does not read its replies: %d bytes unread "
                            "(max_reply_bytes = %d): disconnected", self.emulator.model,
                            self.port, sess.peer, len(sess.out), self.max_reply_bytes)
                self._drop(sel, sess)

    def _send(self, sel: selectors.BaseSelector, sess: _Session) -> None:
        try:
            while sess.out:
                n = sess.sock.send(sess.out)
                del sess.out[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._drop(sel, sess)
            return
        sel.modify(sess.sock, selectors.EVENT_READ
                   | (selectors.EVENT_WRITE if sess.out else 0), "client")

    def _drop(self, sel: selectors.BaseSelector, sess: _Session) -> None:
        if self._sessions.pop(sess.sock, None) is None:
            return
        if self._current is sess:
            self._current = next(iter(self._sessions.values()), None)
        try:
            sel.unregister(sess.sock)
        except (KeyError, ValueError):
            pass
        sess.sock.close()

    def _close_resources(self) -> None:
        super()._close_resources()
        listener = getattr(self, "_listener", None)
        if listener is not None:
            listener.close()


class PtyServer(_EmulatorServer):
    """A pseudo-terminal in raw mode in front of one emulator.

    ``.port`` is the slave device path (e.g. ``/dev/pts/5``) to open with pyserial. The server
    keeps its own slave descriptor open so a client may close and reopen the port. While
    ``emulator.dropped`` the device is silent (input ignored, nothing sent). A line longer than
    ``max_line_bytes`` without a terminator is discarded up to its terminator, with a warning
    on the ``labrig.sim.serve`` logger (an SCPI emulator also queues -363); replies nobody
    reads beyond ``max_reply_bytes`` are discarded, with a warning.
    """

    kind = "pty"

    def __init__(self, emulator: Emulator, *, lock: EmulatorLock | None = None,
                 poll_interval_s: float = 0.01, max_line_bytes: int = MAX_LINE_BYTES,
                 max_reply_bytes: int = MAX_REPLY_BYTES) -> None:
        if not 1 <= int(max_line_bytes) <= 1 << 31:
            raise ValueError(f"max_line_bytes = {max_line_bytes!r} is outside [1, 2**31] bytes")
        _check_reply_limit(max_reply_bytes)
        super().__init__(emulator, lock=lock, poll_interval_s=poll_interval_s)
        self.max_line_bytes = int(max_line_bytes)
        self.max_reply_bytes = int(max_reply_bytes)
        self._overrun = False
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)             # no echo, no line editing, no CR/LF mapping
        os.set_blocking(self._master, False)
        self.port: str = os.ttyname(self._slave)

    @property
    def resource(self) -> str:
        """The serial device path (same as :attr:`port`)."""
        return self.port

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        sel.register(self._master, selectors.EVENT_READ, "pty")
        writing = False
        next_poll = time.monotonic() + self.poll_interval_s
        try:
            while not self._stop.is_set():
                for key, events in sel.select(max(0.0, next_poll - time.monotonic())):
                    if key.data == "wake":
                        return
                    if events & selectors.EVENT_READ:
                        try:
                            data = os.read(self._master, _RECV_SIZE)
                        except (BlockingIOError, InterruptedError):
                            data = b""
                        except OSError as exc:   # EIO: no slave open (cannot happen: we hold one)
                            if exc.errno != errno.EIO:
                                raise
                            data = b""
                        if data:
                            self._feed_bounded(data)
                if time.monotonic() >= next_poll:
                    self._poll()
                    next_poll = time.monotonic() + self.poll_interval_s
                self._write_out()
                if bool(self._out) != writing:
                    writing = bool(self._out)
                    sel.modify(self._master, selectors.EVENT_READ
                               | (selectors.EVENT_WRITE if writing else 0), "pty")
        finally:
            sel.close()

    def _feed_bounded(self, data: bytes) -> None:
        emu = self.emulator
        if self._overrun:                    # discard the rest of the over-long line
            cut = min((i for i in (data.find(t) for t in emu.request_terminators) if i >= 0),
                      default=-1)
            if cut < 0:
                return
            self._overrun = False
            data = data[cut:]
        self._feed(data)
        if len(emu._inbuf) > self.max_line_bytes:
            n = len(emu._inbuf)
            with self.lock:
                emu._inbuf.clear()
                push = getattr(emu, "push_error", None)
                if callable(push):
                    push(-363, "Input buffer overrun")
            self._overrun = True
            log.warning("%s %s: %d bytes without a line terminator (max_line_bytes = %d): "
                        "discarded up to the next terminator", emu.model, self.port, n,
                        self.max_line_bytes)
        if len(self._out) > self.max_reply_bytes:
            log.warning("%s %s: %d reply bytes unread (max_reply_bytes = %d): discarded",
                        emu.model, self.port, len(self._out), self.max_reply_bytes)
            self._out.clear()

    def _write_out(self) -> None:
        try:
            while self._out:
                n = os.write(self._master, self._out)
                del self._out[:n]
        except (BlockingIOError, InterruptedError):
            pass

    def _close_resources(self) -> None:
        super()._close_resources()
        os.close(self._master)
        os.close(self._slave)


#: any server :func:`serve_all` starts
Server = Union[_EmulatorServer, HislipServer]
SERVE_KINDS = ("tcp", "hislip", "pty")


class ServeGroup(Mapping[str, str]):
    """Running servers by name; as a mapping: name -> resource string (VISA resource for TCP and
    HiSLIP, device path for pty). ``stop()`` stops them all."""

    def __init__(self, servers: dict[str, Server], lock: EmulatorLock,
                 helpers: tuple[WorldTicker, ...] = ()) -> None:
        self.servers = servers
        self.lock = lock
        self.helpers = helpers     # more things to stop (a WorldTicker)

    def __getitem__(self, name: str) -> str:
        return self.servers[name].resource

    def __iter__(self) -> Iterator[str]:
        return iter(self.servers)

    def __len__(self) -> int:
        return len(self.servers)

    def stop(self) -> None:
        for helper in self.helpers:
            helper.stop()
        for server in self.servers.values():
            server.stop()

    def __enter__(self) -> ServeGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __repr__(self) -> str:
        return f"ServeGroup({dict(self)!r})"


def serve_all(emulators: dict[str, tuple[Emulator, str]], lock: EmulatorLock | None = None, *,
              host: str = "127.0.0.1", poll_interval_s: float = 0.01, max_clients: int = 8,
              max_line_bytes: int = MAX_LINE_BYTES,
              max_reply_bytes: int = MAX_REPLY_BYTES) -> ServeGroup:
    """Serve several emulators sharing one world: ``{name: (emulator, "tcp" | "hislip" |
    "pty")}``; one emulator may be served twice (raw socket and HiSLIP) under two names.

    All servers hold the same ``lock`` (a new ``threading.RLock`` when ``None``) around every
    emulator call. TCP and HiSLIP servers listen on ``host`` (loopback unless told otherwise)
    and take up to ``max_clients`` clients (sessions) each. Returns a started
    :class:`ServeGroup` (name -> resource).
    """
    lock = lock if lock is not None else threading.RLock()
    servers: dict[str, Server] = {}
    try:
        for name, (emulator, kind) in emulators.items():
            if kind == "tcp":
                servers[name] = TcpServer(emulator, host, lock=lock,
                                          poll_interval_s=poll_interval_s,
                                          max_clients=max_clients,
                                          max_line_bytes=max_line_bytes,
                                          max_reply_bytes=max_reply_bytes)
            elif kind == "hislip":
                servers[name] = HislipServer(emulator, host, lock=lock,
                                             poll_interval_s=poll_interval_s,
                                             max_clients=max_clients,
                                             max_program_bytes=max_line_bytes,
                                             max_reply_bytes=max_reply_bytes)
            elif kind == "pty":
                servers[name] = PtyServer(emulator, lock=lock, poll_interval_s=poll_interval_s,
                                          max_line_bytes=max_line_bytes,
                                          max_reply_bytes=max_reply_bytes)
            else:
                raise ValueError(f"emulators[{name!r}] kind = {kind!r} is not one of "
                                 f"{list(SERVE_KINDS)}")
        for server in servers.values():
            server.start()
    except BaseException:
        for server in servers.values():
            server.stop()
        raise
    return ServeGroup(servers, lock)


# ---------------------------------------------------------------------------------------------
# what `labrig sim serve` serves, and the bench file it writes
# ---------------------------------------------------------------------------------------------

#: the name ``labrig sim serve`` gives the control port of the bench's mechanics
HANDS = "operator"
#: instrument endpoints that speak HiSLIP as well as raw sockets: (bench model, endpoint name)
HISLIP_ENDPOINTS = frozenset({("keysight_33522b", "generator"), ("polytec_ofv5000", "scope")})
#: the served name of an endpoint's HiSLIP port: ``<endpoint>`` + this
HISLIP_SUFFIX = ".hislip"
#: what the written bench file uses for endpoints served both ways
LAN_CHOICES = ("hislip", "socket")


class WorldTicker:
    """Keeps a served world's physics near the wall clock: every ``interval_s`` (s), under the
    servers' ``lock``, ``world.catch_up(max_step_s)``. Without it the world integrates lazily,
    when an instrument is read, so the first read after a long wait with the drive on would
    take as long as integrating that wait (seconds on a busy machine, past an encoder's 1 s
    timeout), where a real instrument answers at once."""

    def __init__(self, world: SimWorld, lock: EmulatorLock, *, interval_s: float = 0.02,
                 max_step_s: float = 0.05) -> None:
        if not 0 < interval_s <= 1 or not 0 < max_step_s <= 1:
            raise ValueError(f"interval_s = {interval_s!r} s and max_step_s = {max_step_s!r} s "
                             f"must be in (0, 1] s")
        self.world, self.lock = world, lock
        self.interval_s, self.max_step_s = float(interval_s), float(max_step_s)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name="labrig-world-ticker")

    def start(self) -> WorldTicker:
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    def _run(self) -> None:
        while not self._stop.wait(self.interval_s):
            with self.lock:
                self.world.catch_up(self.max_step_s)


def serve_bench(config: BenchConfig, clock: Clock | None = None, *, host: str = "127.0.0.1",
                max_clients: int = 8) -> ServeGroup:
    """Serve the simulated bench of ``config`` (one world on ``clock``, default a real clock;
    a virtual one is the served clock of ``sim serve --clock served``): every SCPI endpoint on a
    raw TCP socket, the :data:`HISLIP_ENDPOINTS` also over HiSLIP (named ``<endpoint>.hislip``),
    every serial endpoint on a pseudo-terminal, and the bench's mechanics and the world's clock
    on a control port (:data:`HANDS`); a :class:`WorldTicker` keeps the world's physics near the
    clock. Returns the started :class:`ServeGroup`."""
    from labrig.bench import build_emulators, build_world
    from labrig.clock import RealClock
    from labrig.sim.hands import HandsEmulator

    clock = clock if clock is not None else RealClock()
    world = build_world(config, clock)
    emulators = build_emulators(config, world)
    served: dict[str, tuple[Emulator, str]] = {}
    for section, model in config.models.items():
        for ep in config.spec(section).endpoints:
            served[ep.name] = (emulators[ep.name], ep.serve_kind)
            if (model, ep.name) in HISLIP_ENDPOINTS:
                served[ep.name + HISLIP_SUFFIX] = (emulators[ep.name], "hislip")
    # the preload screw, the load weights and the world's clock
    served[HANDS] = (HandsEmulator(world, clock), "tcp")
    group = serve_all(served, host=host, max_clients=max_clients)
    group.helpers = (WorldTicker(world, group.lock).start(),)
    return group


def read_served_resources(stream: IO[str], timeout_s: float = 120.0) -> dict[str, str]:
    """The ``name resource`` lines ``labrig sim serve`` prints on ``stream`` before its
    ``serving`` line (name -> resource), read until that line, the end of the stream or
    ``timeout_s`` s."""
    resources: dict[str, str] = {}
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = stream.readline()
        if not line or line.startswith("serving"):
            break
        name, _, resource = line.strip().partition(" ")
        resources[name] = resource
    return resources


def served_bench_text(config: BenchConfig, resources: Mapping[str, str],
                      lan: str = "hislip", clock: str = "wall") -> str:
    """A bench file equal to ``config`` but with every resource pointing at the served emulators
    (``resources``: served name -> resource string; endpoints served both ways use their HiSLIP
    port with ``lan = "hislip"``, their raw socket with ``"socket"``, the other one in a comment),
    ``[bench] clock`` = ``clock`` (the served world's: ``"wall"`` or ``"served"``) and, when
    ``resources`` has the control port (:data:`HANDS`), a served operator using it
    (``[operator] kind = "served"``)."""
    from labrig.clock import CLOCK_KINDS

    if lan not in LAN_CHOICES:
        raise ValueError(f"lan = {lan!r} is not one of {list(LAN_CHOICES)}")
    if clock not in CLOCK_KINDS:
        raise ValueError(f"clock = {clock!r} is not one of {list(CLOCK_KINDS)}")
    if clock == "served" and HANDS not in resources:
        raise ValueError(f"clock = 'served' needs the control port ({HANDS!r}) in resources")
    replace: dict[tuple[str, str], BenchValue] = {("operator", "kind"): "terminal",
                                              ("bench", "clock"): clock}
    comments: dict[tuple[str, str], str] = {}
    if HANDS in resources:
        replace[("operator", "kind")] = "served"
        replace[("operator", "control")] = resources[HANDS]
    for section in config.models:
        for ep in config.spec(section).endpoints:
            socket_resource = resources[ep.name]
            hislip = resources.get(ep.name + HISLIP_SUFFIX)
            where = (section, ep.resource_key)
            if hislip is None:
                replace[where] = socket_resource
            elif lan == "hislip":
                replace[where], comments[where] = hislip, f"raw socket: {socket_resource}"
            else:
                replace[where], comments[where] = socket_resource, f"HiSLIP: {hislip}"
    lines = []
    for section, values in config.sections.items():
        lines.append(f"[{section}]")
        if section in config.models:
            lines.append(f'model = "{config.models[section]}"')
        for key, value in values.items():
            value = replace.get((section, key), value)
            line = f"{key} = {value!r}" if not isinstance(value, str) else f'{key} = "{value}"'
            note = comments.get((section, key))
            lines.append(line + (f"  # {note}" if note else ""))
        lines.append("")
    return "# written by `labrig sim serve`: the served emulators' resources\n" + "\n".join(lines)
