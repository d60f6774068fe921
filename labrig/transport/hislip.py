"""A HiSLIP server (IVI-6.1, synchronized mode) in front of one emulator.

LAN instruments such as the Keysight 33522B and the InfiniiVision scopes are reached as
``TCPIP0::<host>::hislip0::INSTR``: the High-Speed LAN Instrument Protocol, two TCP connections
per session (a synchronous channel for the instrument's messages, an asynchronous one for
locks, device clear and the status byte), every message a 16-byte header
(``"HS"``, type, control code, 32-bit parameter, 64-bit payload length, network order) and its
payload. :class:`HislipServer` serves one emulator that way (the VISA resource
``TCPIP0::<host>::hislip0,<port>::INSTR``), next to the raw-socket server of the same emulator
(:class:`labrig.bench.serve.TcpServer`), both holding the same ``lock`` around every emulator call.

What it does (IVI-6.1 HiSLIP 1.0/1.1/2.0 in synchronized mode; the version answered is the lower
of the client's and 2.0):

- ``Initialize``/``InitializeResponse`` on the synchronous channel (sub-address ``hislip0``,
  a new session ID), then ``AsyncInitialize``/``AsyncInitializeResponse`` on the asynchronous one;
- ``Data``/``DataEnd``: the payloads of one message are gathered up to its ``DataEnd`` (END: a
  missing LF is added) and given to the emulator; its reply goes back as ``Data``... ``DataEnd``
  carrying the message ID of the ``DataEnd`` that asked, in payloads of at most the client's
  maximum message size; ``Trigger`` is the emulator's ``*TRG``;
- ``AsyncMaximumMessageSize``: the client's limit is kept, the server's
  (:data:`MAX_MESSAGE_BYTES`) returned;
- ``AsyncDeviceClear``/``DeviceClearComplete``/``DeviceClearAcknowledge``: the session's partial
  input and its unsent replies are dropped, messages are discarded until ``DeviceClearComplete``;
- ``AsyncLock`` request (exclusive: empty lock string; shared: the string names the lock; waits
  up to the request's timeout, ms) and release; while a session holds the exclusive lock (or a
  group holds a shared one) the instrument messages of other sessions wait unprocessed, so their
  reads time out; a closed session's locks are released. ``AsyncLockInfo``;
- ``AsyncRemoteLocalControl`` (codes 0-6; the state is :attr:`HislipServer.remote`,
  :attr:`~HislipServer.remote_enabled`, :attr:`~HislipServer.local_lockout`);
- ``AsyncStatusQuery``: the status byte (the emulator's ``status_byte()`` if it has one, else 0)
  with MAV (0x10) while a reply was sent that the client has not reported delivered;
- ``Error`` (unknown message type or control code, a message too large: its payload skipped) and
  ``FatalError`` (a header without ``"HS"``, a wrong initialization sequence, instrument messages
  before both channels exist, too many clients), which closes the session.

Not implemented: overlapped mode (a client asking for it gets synchronized mode), TLS and SASL
(HiSLIP 2.0's ``StartTLS``, ``GetDescriptors``... are answered ``Error`` "unrecognized message
type"), ``Interrupted`` (a reply is always sent whole; pyvisa-py drops stale replies by message
ID), service requests (``AsyncServiceRequest``). Locks bind HiSLIP sessions only: the raw-socket
port of the same emulator ignores them.
"""

from __future__ import annotations

import logging
import selectors
import socket
import struct
import time
from collections import deque
from contextlib import AbstractContextManager
from typing import TYPE_CHECKING

from labrig.transport.server_thread import ServerThread

if TYPE_CHECKING:  # pragma: no cover
    from labrig.emulator import Emulator

__all__ = ["HislipServer", "HEADER", "MESSAGE_TYPES", "MAX_MESSAGE_BYTES", "SUB_ADDRESS",
           "SERVER_VERSION", "VENDOR_ID"]

#: the message header: prologue "HS", type, control code, parameter, payload length (bytes)
HEADER = struct.Struct("!2sBBIQ")

INITIALIZE, INITIALIZE_RESPONSE, FATAL_ERROR, ERROR = 0, 1, 2, 3
ASYNC_LOCK, ASYNC_LOCK_RESPONSE, DATA, DATA_END = 4, 5, 6, 7
DEVICE_CLEAR_COMPLETE, DEVICE_CLEAR_ACKNOWLEDGE = 8, 9
ASYNC_REMOTE_LOCAL_CONTROL, ASYNC_REMOTE_LOCAL_RESPONSE, TRIGGER = 10, 11, 12
ASYNC_MAX_MSG_SIZE, ASYNC_MAX_MSG_SIZE_RESPONSE = 15, 16
ASYNC_INITIALIZE, ASYNC_INITIALIZE_RESPONSE, ASYNC_DEVICE_CLEAR = 17, 18, 19
ASYNC_STATUS_QUERY, ASYNC_STATUS_RESPONSE, ASYNC_DEVICE_CLEAR_ACKNOWLEDGE = 21, 22, 23
ASYNC_LOCK_INFO, ASYNC_LOCK_INFO_RESPONSE = 24, 25

#: message type codes of IVI-6.1 (2.0 adds 26-38: descriptors, TLS, SASL; 128-255 vendor)
MESSAGE_TYPES = {
    0: "Initialize", 1: "InitializeResponse", 2: "FatalError", 3: "Error", 4: "AsyncLock",
    5: "AsyncLockResponse", 6: "Data", 7: "DataEnd", 8: "DeviceClearComplete",
    9: "DeviceClearAcknowledge", 10: "AsyncRemoteLocalControl", 11: "AsyncRemoteLocalResponse",
    12: "Trigger", 13: "Interrupted", 14: "AsyncInterrupted", 15: "AsyncMaximumMessageSize",
    16: "AsyncMaximumMessageSizeResponse", 17: "AsyncInitialize", 18: "AsyncInitializeResponse",
    19: "AsyncDeviceClear", 20: "AsyncServiceRequest", 21: "AsyncStatusQuery",
    22: "AsyncStatusResponse", 23: "AsyncDeviceClearAcknowledge", 24: "AsyncLockInfo",
    25: "AsyncLockInfoResponse",
}

# FatalError codes
FATAL_UNIDENTIFIED, FATAL_BAD_HEADER, FATAL_NO_BOTH_CHANNELS, FATAL_BAD_INIT = 0, 1, 2, 3
FATAL_TOO_MANY_CLIENTS = 4
# Error codes
ERROR_UNIDENTIFIED, ERROR_MESSAGE_TYPE, ERROR_CONTROL_CODE, ERROR_VENDOR = 0, 1, 2, 3
ERROR_TOO_LARGE = 4
# AsyncLockResponse control codes
LOCK_FAILURE, LOCK_SUCCESS, LOCK_SUCCESS_SHARED, LOCK_ERROR = 0, 1, 2, 3

#: the sub-address the server answers (``TCPIP0::host::hislip0,PORT::INSTR``)
SUB_ADDRESS = "hislip0"
#: the highest protocol version served (major, minor)
SERVER_VERSION = (2, 0)
#: the server's vendor ID in AsyncInitializeResponse (two ASCII letters)
VENDOR_ID = b"LR"
#: the largest message (bytes, header included) the server accepts: AsyncMaximumMessageSize's answer
MAX_MESSAGE_BYTES = 1 << 20
#: the client's limit until it sends AsyncMaximumMessageSize (bytes, header included)
DEFAULT_CLIENT_MAX_BYTES = 1 << 20
#: default longest instrument message (all Data payloads up to DataEnd, bytes)
MAX_PROGRAM_BYTES = 1 << 20
#: default most unsent reply bytes kept for a session that does not read (bytes)
MAX_REPLY_BYTES = 64 << 20
#: most instrument messages kept waiting while another session holds the lock
MAX_HELD_MESSAGES = 256
#: non-data messages larger than this are refused (bytes of payload)
MAX_CONTROL_PAYLOAD = 1 << 12

log = logging.getLogger("labrig.sim.serve")


def pack(mtype: int, control: int = 0, param: int = 0, payload: bytes = b"") -> bytes:
    """One HiSLIP message: header and payload."""
    return HEADER.pack(b"HS", mtype, control, param & 0xFFFF_FFFF, len(payload)) + payload


class _Conn:
    """One TCP connection: unparsed input, unsent output (whole messages), its role."""

    __slots__ = ("sock", "peer", "inbuf", "out", "out_offset", "out_bytes", "role", "session",
                 "skip", "closed")

    def __init__(self, sock: socket.socket, peer: str) -> None:
        self.sock = sock
        self.peer = peer
        self.inbuf = bytearray()
        self.out: deque[tuple[bytes | memoryview, bool]] = deque()  # (buffer, starts a message)
        self.out_offset = 0          # bytes of out[0] already sent
        self.out_bytes = 0
        self.role = ""               # "", "sync" or "async"
        self.session: _Session | None = None
        self.skip = 0                # payload bytes of a refused message still to discard
        self.closed = False


class _Session:
    """One HiSLIP session: its two channels, its message state and its locks."""

    def __init__(self, sid: int, version: tuple[int, int], sync: _Conn) -> None:
        self.id = sid
        self.version = version
        self.sync: _Conn = sync
        self.async_: _Conn | None = None
        self.client_max = DEFAULT_CLIENT_MAX_BYTES
        self.data = bytearray()      # Data payloads of the message being received
        self.overrun = False         # discarding a too-long message up to its DataEnd
        self.inbuf = bytearray()     # the emulator's input buffer while this session is served
        self.message_id = 0xFFFF_FF00
        self.clearing = False
        self.mav = False
        self.held: deque[tuple[int, int, int, bytes]] = deque()
        self.exclusive = 0           # nesting count of the exclusive lock held
        self.shared = 0              # nesting count of the shared lock held
        self.lock_wait: tuple[float, str | None] | None = None  # (deadline, shared name|None)


class HislipServer(ServerThread):
    """HiSLIP server for one emulator (a LAN instrument's port 4880).

    ``HislipServer(emulator, host="127.0.0.1", port=0)``: port 0 picks a free port; ``.port``
    and ``.resource`` (``TCPIP0::<host>::hislip0,<port>::INSTR``) tell the one chosen. Up to
    ``max_clients`` sessions; ``lock`` (a ``threading.Lock``-like object) is held around every
    emulator call, shared with the other servers of the same world. An instrument message longer
    than ``max_program_bytes`` is refused (Error "message too large", and -363 queued on an SCPI
    emulator); a session letting more than ``max_reply_bytes`` of replies pile up unread is
    closed. ``emulator.dropped`` closes every session (and new ones at once).
    """

    kind = "hislip"

    def __init__(self, emulator: Emulator, host: str = "127.0.0.1", port: int = 0, *,
                 lock: AbstractContextManager[object] | None = None,
                 poll_interval_s: float = 0.01, max_clients: int = 8,
                 max_program_bytes: int = MAX_PROGRAM_BYTES,
                 max_reply_bytes: int = MAX_REPLY_BYTES) -> None:
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"port = {port!r} is outside [0, 65535]")
        if not 1 <= int(max_clients) <= 1024:
            raise ValueError(f"max_clients = {max_clients!r} is outside [1, 1024]")
        if not 1 <= int(max_program_bytes) <= 1 << 31:
            raise ValueError(f"max_program_bytes = {max_program_bytes!r} is outside "
                             f"[1, 2**31] bytes")
        if not 1 <= int(max_reply_bytes) <= 1 << 34:
            raise ValueError(f"max_reply_bytes = {max_reply_bytes!r} is outside [1, 2**34] bytes")
        super().__init__(emulator, lock=lock, poll_interval_s=poll_interval_s)
        self.host = host
        self.max_clients = int(max_clients)
        self.max_program_bytes = int(max_program_bytes)
        self.max_reply_bytes = int(max_reply_bytes)
        #: remote/local state set by AsyncRemoteLocalControl (and remote on any message)
        self.remote_enabled = True
        self.remote = False
        self.local_lockout = False
        try:
            self._listener = socket.create_server((host, int(port)), backlog=16)
        except OSError as exc:
            ServerThread._close_resources(self)
            raise ValueError(f"host = {host!r}, port = {port!r}: cannot listen: "
                             f"{exc.strerror or exc}") from None
        self._listener.setblocking(False)
        self.port: int = self._listener.getsockname()[1]
        self._sel = selectors.DefaultSelector()
        self._conns: dict[socket.socket, _Conn] = {}
        self._sessions: dict[int, _Session] = {}
        self._next_id = 1
        self._current: _Session | None = None   # gets what the emulator emits on its own
        self._exclusive_owner: _Session | None = None
        self._shared_name: str | None = None
        self._shared_holders: set[_Session] = set()

    # -- lifecycle -------------------------------------------------------------------------
    @property
    def resource(self) -> str:
        """The VISA resource string of this server."""
        return f"TCPIP0::{self.host}::{SUB_ADDRESS},{self.port}::INSTR"

    @property
    def n_sessions(self) -> int:
        """Sessions open now."""
        return len(self._sessions)

    def _close_resources(self) -> None:
        """Close every session, the selector, the listener and the wake pipe."""
        for conn in list(self._conns.values()):
            self._close_conn(conn)
        self._sel.close()
        self._listener.close()
        super()._close_resources()

    # -- the thread --------------------------------------------------------------------------
    def _run(self) -> None:
        sel = self._sel
        sel.register(self._wake_r, selectors.EVENT_READ, None)
        sel.register(self._listener, selectors.EVENT_READ, "listen")
        next_poll = time.monotonic() + self.poll_interval_s
        while not self._stop.is_set():
            now = time.monotonic()
            wait = max(0.0, next_poll - now) if self._sessions else 0.1
            deadlines = [s.lock_wait[0] for s in self._sessions.values() if s.lock_wait]
            if deadlines:
                wait = min(wait, max(0.0, min(deadlines) - now))
            events = sel.select(wait)
            # synchronous channels first: a status query or lock release sent after a message
            # finds that message processed
            events.sort(key=lambda e: 0 if getattr(e[0].data, "role", "") == "sync" else 1)
            for key, mask in events:
                data = key.data
                if data is None:
                    return
                if data == "listen":
                    self._accept()
                    continue
                conn: _Conn = data
                if conn.closed:
                    continue
                if mask & selectors.EVENT_READ:
                    self._on_readable(conn)
                if not conn.closed and mask & selectors.EVENT_WRITE:
                    self._flush(conn)
            self._expire_lock_waits()
            if self._sessions and time.monotonic() >= next_poll:
                self._poll()
                next_poll = time.monotonic() + self.poll_interval_s

    def _accept(self) -> None:
        try:
            sock, addr = self._listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        if self.emulator.dropped:           # the instrument is "off the network"
            sock.close()
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        peer = f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) else str(addr)
        conn = _Conn(sock, peer)
        self._conns[sock] = conn
        self._sel.register(sock, selectors.EVENT_READ, conn)

    def _on_readable(self, conn: _Conn) -> None:
        try:
            data = conn.sock.recv(1 << 18)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._close_session_of(conn)
            return
        buf = conn.inbuf
        buf += data
        size = HEADER.size
        while not conn.closed:
            if conn.skip:
                n = min(conn.skip, len(buf))
                del buf[:n]
                conn.skip -= n
                if conn.skip:
                    return
            if len(buf) < size:
                return
            prologue, mtype, control, param, length = HEADER.unpack_from(buf)
            if prologue != b"HS":
                self._fatal(conn, FATAL_BAD_HEADER, f"poorly formed message header: prologue "
                            f"{bytes(prologue)!r}, not b'HS'")
                return
            limit = MAX_MESSAGE_BYTES if mtype in (DATA, DATA_END) else MAX_CONTROL_PAYLOAD
            if length > limit:
                del buf[:size]
                conn.skip = length
                self._error(conn, ERROR_TOO_LARGE, f"{MESSAGE_TYPES.get(mtype, mtype)} payload "
                            f"of {length} bytes is larger than {limit} bytes: discarded")
                sess = conn.session
                if sess is not None and mtype in (DATA, DATA_END):
                    sess.data.clear()
                    sess.overrun = mtype == DATA
                continue
            if len(buf) < size + length:
                return
            payload = bytes(buf[size:size + length])
            del buf[:size + length]
            self._dispatch(conn, mtype, control, param, payload)

    # -- sending -----------------------------------------------------------------------------
    def _send(self, conn: _Conn, *parts: bytes | memoryview, starts: bool = True) -> None:
        if conn.closed:
            return
        for i, part in enumerate(parts):
            conn.out.append((part, starts and i == 0))
            conn.out_bytes += len(part)
        self._flush(conn)
        if not conn.closed and conn.out_bytes > self.max_reply_bytes:
            log.warning("%s HiSLIP port %d: %s does not read its replies: %d bytes unread "
                        "(max_reply_bytes = %d): session closed", self.emulator.model,
                        self.port, conn.peer, conn.out_bytes, self.max_reply_bytes)
            self._close_session_of(conn)

    def _flush(self, conn: _Conn) -> None:
        try:
            while conn.out:
                bufs = [memoryview(b) for b, _ in list(conn.out)[:64]]
                if conn.out_offset:
                    bufs[0] = bufs[0][conn.out_offset:]
                n = conn.sock.sendmsg(bufs)
                conn.out_bytes -= n
                while n and conn.out:
                    left = len(conn.out[0][0]) - conn.out_offset
                    if n >= left:
                        n -= left
                        conn.out.popleft()
                        conn.out_offset = 0
                    else:
                        conn.out_offset += n
                        n = 0
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            self._close_session_of(conn)
            return
        self._sel.modify(conn.sock, selectors.EVENT_READ
                         | (selectors.EVENT_WRITE if conn.out else 0), conn)

    def _error(self, conn: _Conn, code: int, text: str) -> None:
        log.warning("%s HiSLIP port %d: %s: Error %d: %s", self.emulator.model, self.port,
                    conn.peer, code, text)
        self._send(conn, pack(ERROR, code, 0, text.encode("ascii", "replace")))

    def _fatal(self, conn: _Conn, code: int, text: str) -> None:
        """Send FatalError and close the connection (and its session)."""
        log.warning("%s HiSLIP port %d: %s: FatalError %d: %s", self.emulator.model, self.port,
                    conn.peer, code, text)
        try:
            conn.sock.setblocking(True)
            conn.sock.settimeout(0.5)
            conn.sock.sendall(pack(FATAL_ERROR, code, 0, text.encode("ascii", "replace")))
        except OSError:
            pass
        self._close_session_of(conn)

    # -- connections and sessions ------------------------------------------------------------
    def _close_conn(self, conn: _Conn) -> None:
        if conn.closed:
            return
        conn.closed = True
        self._conns.pop(conn.sock, None)
        try:
            self._sel.unregister(conn.sock)
        except (KeyError, ValueError, RuntimeError):
            pass
        conn.sock.close()

    def _close_session_of(self, conn: _Conn) -> None:
        sess = conn.session
        self._close_conn(conn)
        if sess is None:
            return
        self._close_conn(sess.sync)
        if sess.async_ is not None:
            self._close_conn(sess.async_)
        if self._sessions.pop(sess.id, None) is None:
            return
        if self._current is sess:
            self._current = next(iter(self._sessions.values()), None)
        had_lock = sess.exclusive or sess.shared
        sess.exclusive = sess.shared = 0
        sess.lock_wait = None
        self._drop_locks(sess)
        if had_lock:
            self._locks_changed()

    def _close_all(self) -> None:
        for conn in list(self._conns.values()):
            self._close_session_of(conn)

    # -- dispatch -----------------------------------------------------------------------------
    def _dispatch(self, conn: _Conn, mtype: int, control: int, param: int,
                  payload: bytes) -> None:
        if not conn.role:
            if mtype == INITIALIZE:
                self._initialize(conn, param, payload)
            elif mtype == ASYNC_INITIALIZE:
                self._async_initialize(conn, param)
            else:
                self._fatal(conn, FATAL_BAD_INIT, f"invalid initialization sequence: "
                            f"{MESSAGE_TYPES.get(mtype, mtype)} before Initialize or "
                            f"AsyncInitialize")
            return
        if mtype == FATAL_ERROR:
            log.warning("%s HiSLIP port %d: %s sent FatalError %d: %s", self.emulator.model,
                        self.port, conn.peer, control, payload.decode("ascii", "replace"))
            self._close_session_of(conn)
            return
        if mtype == ERROR:
            log.warning("%s HiSLIP port %d: %s sent Error %d: %s", self.emulator.model,
                        self.port, conn.peer, control, payload.decode("ascii", "replace"))
            return
        if mtype in (INITIALIZE, ASYNC_INITIALIZE):
            self._fatal(conn, FATAL_BAD_INIT, f"invalid initialization sequence: "
                        f"{MESSAGE_TYPES[mtype]} on an initialized channel")
            return
        sess = conn.session
        assert sess is not None
        if conn.role == "sync":
            self._sync_message(sess, conn, mtype, control, param, payload)
        else:
            self._async_message(sess, conn, mtype, control, param, payload)

    def _unrecognized(self, conn: _Conn, mtype: int) -> None:
        if mtype >= 128:
            self._error(conn, ERROR_VENDOR, f"unrecognized vendor-defined message {mtype}")
        else:
            name = MESSAGE_TYPES.get(mtype, str(mtype))
            self._error(conn, ERROR_MESSAGE_TYPE, f"unrecognized message type {name} on the "
                        f"{'synchronous' if conn.role == 'sync' else 'asynchronous'} channel "
                        f"(this server: synchronized mode, no TLS)")

    def _initialize(self, conn: _Conn, param: int, payload: bytes) -> None:
        major, minor = (param >> 24) & 0xFF, (param >> 16) & 0xFF
        sub = payload.decode("ascii", "replace")
        if sub != SUB_ADDRESS:
            self._fatal(conn, FATAL_UNIDENTIFIED, f"unknown sub-address {sub!r} (this server: "
                        f"{SUB_ADDRESS!r})")
            return
        if len(self._sessions) >= self.max_clients:
            log.warning("%s HiSLIP port %d: refused %s: %d sessions open already (max_clients)",
                        self.emulator.model, self.port, conn.peer, len(self._sessions))
            self._fatal(conn, FATAL_TOO_MANY_CLIENTS, f"server refused the connection: "
                        f"{len(self._sessions)} sessions open already (max {self.max_clients})")
            return
        version = min((major, minor), SERVER_VERSION)
        sid = self._next_id
        while sid in self._sessions or sid == 0:
            sid = (sid + 1) & 0xFFFF
        self._next_id = (sid + 1) & 0xFFFF
        sess = _Session(sid, version, conn)
        conn.role, conn.session = "sync", sess
        self._sessions[sid] = sess
        if self._current is None:
            self._current = sess
        self._send(conn, pack(INITIALIZE_RESPONSE, 0,
                              (version[0] << 24) | (version[1] << 16) | sid))

    def _async_initialize(self, conn: _Conn, param: int) -> None:
        sess = self._sessions.get(param & 0xFFFF)
        if sess is None or sess.async_ is not None:
            self._fatal(conn, FATAL_BAD_INIT, f"invalid initialization sequence: "
                        f"AsyncInitialize for session {param} "
                        f"({'not open' if sess is None else 'has its asynchronous channel'})")
            return
        conn.role, conn.session = "async", sess
        sess.async_ = conn
        vendor = (VENDOR_ID[0] << 8) | VENDOR_ID[1]
        self._send(conn, pack(ASYNC_INITIALIZE_RESPONSE, 0, vendor))

    # -- the synchronous channel ----------------------------------------------------------------
    def _sync_message(self, sess: _Session, conn: _Conn, mtype: int, control: int, param: int,
                      payload: bytes) -> None:
        if mtype in (DATA, DATA_END, TRIGGER):
            if sess.async_ is None:
                self._fatal(conn, FATAL_NO_BOTH_CHANNELS, "attempt to use the connection "
                            "without both channels established")
                return
            if sess.clearing:
                return                     # discarded until DeviceClearComplete
            if sess.held or not self._may_access(sess):
                if len(sess.held) >= MAX_HELD_MESSAGES:
                    self._error(conn, ERROR_UNIDENTIFIED, "the instrument is locked by another "
                                "session: message discarded")
                    return
                sess.held.append((mtype, control, param, payload))
                return
            self._instrument_message(sess, mtype, control, param, payload)
        elif mtype == DEVICE_CLEAR_COMPLETE:
            if not sess.clearing:
                self._error(conn, ERROR_UNIDENTIFIED, "DeviceClearComplete without "
                            "AsyncDeviceClear")
                return
            sess.clearing = False
            sess.message_id = 0xFFFF_FF00
            # synchronized mode whatever the client asked (overlap bit 0 of the control code)
            self._send(conn, pack(DEVICE_CLEAR_ACKNOWLEDGE, 0, 0))
        else:
            self._unrecognized(conn, mtype)

    def _instrument_message(self, sess: _Session, mtype: int, control: int, param: int,
                            payload: bytes) -> None:
        sess.message_id = param
        sess.mav = False                 # a new message: any unread reply is abandoned
        self._current = sess
        if self.remote_enabled:
            self.remote = True
        if mtype == TRIGGER:
            self._feed(sess, b"*TRG" + self.emulator.request_terminators[0])
            return
        if not sess.overrun:
            sess.data += payload
            if len(sess.data) > self.max_program_bytes:
                n = len(sess.data)
                sess.data.clear()
                sess.overrun = True
                push = getattr(self.emulator, "push_error", None)
                if callable(push):
                    with self.lock:
                        push(-363, "Input buffer overrun")
                self._error(sess.sync, ERROR_TOO_LARGE, f"message longer than "
                            f"{self.max_program_bytes} bytes ({n} so far): discarded up to its "
                            f"DataEnd")
        if mtype == DATA_END:
            if sess.overrun:
                sess.overrun = False
                return
            message = bytes(sess.data)
            sess.data.clear()
            terms = self.emulator.request_terminators
            if not any(message.endswith(t) for t in terms):
                message += terms[0]       # END terminates the message
            self._feed(sess, message)

    def _feed(self, sess: _Session, message: bytes) -> None:
        """The emulator takes ``message`` with the session's own input buffer; its reply is sent
        as Data... DataEnd with the session's current message ID."""
        emu = self.emulator
        with self.lock:
            saved, emu._inbuf = emu._inbuf, sess.inbuf
            try:
                emu.receive(message)
            finally:
                sess.inbuf, emu._inbuf = emu._inbuf, saved
            sess.inbuf.clear()            # END: nothing carries over to the next message
            reply = self._take_output()
        self._after_emulator()
        if reply and not sess.sync.closed:
            self._reply(sess, reply)

    def _take_output(self) -> bytearray:
        out = self.emulator.output
        if not out:
            return bytearray()
        self.emulator.output = bytearray()
        if self.emulator.dropped:
            return bytearray()
        return out

    def _reply(self, sess: _Session, reply: bytearray) -> None:
        step = max(1, min(sess.client_max, MAX_MESSAGE_BYTES) - HEADER.size)
        view = memoryview(reply)
        n = len(reply)
        for start in range(0, n, step):
            end = min(n, start + step)
            mtype = DATA_END if end == n else DATA
            self._send(sess.sync, HEADER.pack(b"HS", mtype, 0, sess.message_id, end - start),
                       view[start:end])
        sess.mav = True

    def _poll(self) -> None:
        with self.lock:
            self.emulator.poll()
            out = self._take_output()
        self._after_emulator()
        sess = self._current
        if out and sess is not None and not sess.sync.closed:
            self._reply(sess, out)

    def _after_emulator(self) -> None:
        if self.emulator.dropped:
            self._close_all()

    # -- the asynchronous channel ---------------------------------------------------------------
    def _async_message(self, sess: _Session, conn: _Conn, mtype: int, control: int, param: int,
                       payload: bytes) -> None:
        if mtype == ASYNC_MAX_MSG_SIZE:
            if len(payload) != 8:
                self._error(conn, ERROR_UNIDENTIFIED, f"AsyncMaximumMessageSize needs an 8-byte "
                            f"payload, got {len(payload)} bytes")
                return
            sess.client_max = max(HEADER.size + 1, struct.unpack("!Q", payload)[0])
            self._send(conn, pack(ASYNC_MAX_MSG_SIZE_RESPONSE, 0, 0,
                                  struct.pack("!Q", MAX_MESSAGE_BYTES)))
        elif mtype == ASYNC_DEVICE_CLEAR:
            self._device_clear(sess)
            self._send(conn, pack(ASYNC_DEVICE_CLEAR_ACKNOWLEDGE, 0, 0))  # prefers synchronized
        elif mtype == ASYNC_STATUS_QUERY:
            if control & 1:               # RMT delivered: the client read the whole reply
                sess.mav = False
            status = getattr(self.emulator, "status_byte", None)
            with self.lock:
                stb = int(status()) & 0xFF if callable(status) else 0
            stb = (stb | 0x10) if sess.mav else (stb & ~0x10)
            self._send(conn, pack(ASYNC_STATUS_RESPONSE, stb, 0))
        elif mtype == ASYNC_LOCK:
            if control == 0:
                self._send(conn, pack(ASYNC_LOCK_RESPONSE, self._release(sess), 0))
            elif control == 1:
                self._lock_request(sess, param, payload)
            else:
                self._error(conn, ERROR_CONTROL_CODE, f"AsyncLock control code {control} is "
                            f"not 0 (release) or 1 (request)")
        elif mtype == ASYNC_LOCK_INFO:
            holders = set(self._shared_holders)
            if self._exclusive_owner is not None:
                holders.add(self._exclusive_owner)
            self._send(conn, pack(ASYNC_LOCK_INFO_RESPONSE,
                                  int(self._exclusive_owner is not None), len(holders)))
        elif mtype == ASYNC_REMOTE_LOCAL_CONTROL:
            if not self._remote_local(control):
                self._error(conn, ERROR_CONTROL_CODE, f"AsyncRemoteLocalControl control code "
                            f"{control} is not one of 0-6")
                return
            self._send(conn, pack(ASYNC_REMOTE_LOCAL_RESPONSE, 0, 0))
        else:
            self._unrecognized(conn, mtype)

    def _device_clear(self, sess: _Session) -> None:
        sess.clearing = True
        sess.data.clear()
        sess.inbuf.clear()
        sess.overrun = False
        sess.held.clear()
        sess.mav = False
        out = sess.sync.out
        keep = [out[0]] if out and sess.sync.out_offset else []   # a message half sent
        if keep:    # and the rest of that message (parts that do not start a message)
            for buf, starts in list(out)[1:]:
                if starts:
                    break
                keep.append((buf, starts))
        out.clear()
        out.extend(keep)
        sess.sync.out_bytes = sum(len(b) for b, _ in keep) - sess.sync.out_offset

    def _remote_local(self, code: int) -> bool:
        if code in (0, 2):
            self.remote_enabled = self.remote = self.local_lockout = False
        elif code == 1:
            self.remote_enabled = True
        elif code == 3:
            self.remote_enabled = self.remote = True
        elif code == 4:
            self.remote_enabled = self.local_lockout = True
        elif code == 5:
            self.remote_enabled = self.remote = self.local_lockout = True
        elif code == 6:
            self.remote = False
        else:
            return False
        return True

    # -- locks ------------------------------------------------------------------------------------
    def _may_access(self, sess: _Session) -> bool:
        """Whether the session's instrument messages are processed now."""
        if self._exclusive_owner is not None:
            return self._exclusive_owner is sess
        return not self._shared_holders or sess in self._shared_holders

    def _grantable(self, sess: _Session, name: str | None) -> bool:
        owner = self._exclusive_owner
        if owner is not None and owner is not sess:
            return False
        if name is None:        # exclusive: no other group may hold the shared lock
            return not self._shared_holders or sess in self._shared_holders
        return self._shared_name in (None, name)

    def _grant(self, sess: _Session, name: str | None) -> None:
        if name is None:
            self._exclusive_owner = sess
            sess.exclusive += 1
        else:
            self._shared_name = name
            self._shared_holders.add(sess)
            sess.shared += 1

    def _lock_request(self, sess: _Session, timeout_ms: int, payload: bytes) -> None:
        conn = sess.async_
        assert conn is not None
        try:
            name = payload.decode("ascii") or None
        except UnicodeDecodeError:
            self._send(conn, pack(ASYNC_LOCK_RESPONSE, LOCK_ERROR, 0))
            return
        if sess.lock_wait is not None or (name is not None and sess.shared
                                          and self._shared_name != name):
            # a second request while one waits, or another shared lock than the one held
            self._send(conn, pack(ASYNC_LOCK_RESPONSE, LOCK_ERROR, 0))
            return
        if self._grantable(sess, name):
            self._grant(sess, name)
            self._send(conn, pack(ASYNC_LOCK_RESPONSE, LOCK_SUCCESS, 0))
            self._locks_changed()
            return
        if timeout_ms == 0:
            self._send(conn, pack(ASYNC_LOCK_RESPONSE, LOCK_FAILURE, 0))
            return
        sess.lock_wait = (time.monotonic() + timeout_ms / 1000.0, name)

    def _release(self, sess: _Session) -> int:
        if sess.exclusive:
            sess.exclusive -= 1
            if not sess.exclusive:
                self._exclusive_owner = None
            code = LOCK_SUCCESS
        elif sess.shared:
            sess.shared -= 1
            if not sess.shared:
                self._drop_locks(sess)
            code = LOCK_SUCCESS_SHARED
        else:
            return LOCK_ERROR
        self._locks_changed()
        return code

    def _drop_locks(self, sess: _Session) -> None:
        if self._exclusive_owner is sess and not sess.exclusive:
            self._exclusive_owner = None
        if not sess.shared:
            self._shared_holders.discard(sess)
            if not self._shared_holders:
                self._shared_name = None

    def _locks_changed(self) -> None:
        """Grant waiting lock requests that can be now, then run held messages that may."""
        for sess in list(self._sessions.values()):
            if sess.lock_wait is not None and self._grantable(sess, sess.lock_wait[1]):
                name = sess.lock_wait[1]
                sess.lock_wait = None
                self._grant(sess, name)
                if sess.async_ is not None:
                    self._send(sess.async_, pack(ASYNC_LOCK_RESPONSE, LOCK_SUCCESS, 0))
        for sess in list(self._sessions.values()):
            while sess.held and self._may_access(sess) and sess.id in self._sessions:
                mtype, control, param, payload = sess.held.popleft()
                self._instrument_message(sess, mtype, control, param, payload)

    def _expire_lock_waits(self) -> None:
        now = time.monotonic()
        for sess in list(self._sessions.values()):
            if sess.lock_wait is not None and now >= sess.lock_wait[0]:
                sess.lock_wait = None
                if sess.async_ is not None:
                    self._send(sess.async_, pack(ASYNC_LOCK_RESPONSE, LOCK_FAILURE, 0))
