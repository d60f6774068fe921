"""Instrument base: declarative settings and readings, channels, error checking, safe state.

A driver declares one line per setting, as PyMeasure's ``Instrument.control`` does::

    class Generator(Instrument):
        class Channel(InstrumentChannel):
            frequency_hz = Setting.scpi("SOUR{ch}:FREQ", "Output frequency.", unit="Hz",
                                        validator=in_range(1e-6, 30e6))
        ch = Channels(Channel, (1, 2))

``gen.ch[1].frequency_hz = 2.5e3`` validates, writes ``SOUR1:FREQ 2500``, then (for instruments
with an error queue) checks ``SYST:ERR?``; reading it queries ``SOUR1:FREQ?``. A channel is declared
once, not once per channel. Every error names the instrument, the command and the reply.

Connect hygiene (:meth:`Instrument.connect`, run by :func:`connect_instruments` when a bench
connects): a bare write terminator ends any half-sent command an earlier client left, every reply
still arriving is discarded, and instruments with an error queue get ``*CLS`` and have the queue
read until it reports no error, so an earlier client cannot poison a run. Inferred: that every
instrument ignores an empty line (the SCPI standard says so; the serial manuals are silent).
"""

from __future__ import annotations

import math
import time
from typing import (Any, Callable, Generic, Iterator, Mapping, Protocol, SupportsFloat,
                    SupportsIndex, TypeVar, overload)

from labrig.transport import Transport, TransportError, TransportTimeout


class InstrumentError(RuntimeError):
    """An instrument refused a command, answered nonsense, or did not answer."""

    def __init__(self, instrument: str, command: str, problem: str, reply: str | None = None):
        text = f"{instrument}: command {command!r}: {problem}"
        if reply is not None:
            text += f" (reply {reply!r})"
        super().__init__(text)
        self.instrument = instrument
        self.command = command
        self.reply = reply


# -- validators ----------------------------------------------------------------------------------

#: a value a setting sends or a reply parses to
Scalar = float | int | str | bool
#: ``validator(label, value)`` -> the value to send; raises ``ValueError`` naming ``label``
Validator = Callable[[str, object], Any]
#: value -> its command token (``format_number``, ``str``)
Formatter = Callable[[Any], str]
#: Python value -> the token sent (keys of one type: ``{True: "ON", False: "OFF"}``)
TokenMap = Mapping[Any, str]
T = TypeVar("T")
R = TypeVar("R")


class SettingOwner(Protocol):
    """What a :class:`Setting` talks through: an instrument or one of its channels."""

    @property
    def label(self) -> str: ...

    def template_args(self) -> dict[str, object]: ...

    def write(self, command: str) -> None: ...

    def query(self, command: str) -> str: ...


def as_float(value: object) -> float:
    """``float(value)``, typed: ``TypeError`` for what ``float`` does not take."""
    if not isinstance(value, (SupportsFloat, SupportsIndex, str, bytes)):
        raise TypeError(f"float() argument must be a string or a real number, not "
                        f"{type(value).__name__!r}")
    return float(value)


def in_range(lo: float, hi: float) -> Validator:
    """Accept numbers in [lo, hi]; the error names the setting, the allowed range and the unit."""

    def check(label: str, value: object) -> float:
        try:
            v = as_float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{label} must be a number, got {value!r}") from None
        if math.isnan(v) or not lo <= v <= hi:
            raise ValueError(f"{label} = {value!r} is outside the allowed range [{lo:g}, {hi:g}]")
        return v

    check.range = (lo, hi)  # type: ignore[attr-defined]
    return check


def one_of(*allowed: Scalar) -> Validator:
    """Accept only the listed values (strings compared case-insensitively)."""
    folded = {a.upper() if isinstance(a, str) else a: a for a in allowed}

    def check(label: str, value: object) -> Scalar:
        key = value.upper() if isinstance(value, str) else value
        if key not in folded:
            raise ValueError(f"{label} = {value!r} is not one of {list(allowed)}")
        return folded[key]

    return check


def parse_bool(text: str) -> bool:
    """``1``/``ON`` -> True, ``0``/``OFF`` -> False."""
    t = text.strip().upper()
    if t in ("1", "ON"):
        return True
    if t in ("0", "OFF"):
        return False
    raise ValueError(f"not a boolean reply: {text!r}")


def format_number(value: float) -> str:
    """Shortest exact text of a float for a command argument (``2500``, ``0.001``)."""
    return repr(float(value)) if not float(value).is_integer() else str(int(value))


# -- descriptors ---------------------------------------------------------------------------------

class Setting(Generic[T]):
    """A setting (or, without ``set``, a reading) declared in one line.

    ``get``/``set`` are command templates; ``{ch}`` is the channel id and ``{value}`` the formatted
    value. ``validator(label, value)`` returns the value to send or raises ``ValueError``;
    ``values`` maps Python values to the tokens sent; ``parse`` turns a reply into a value.
    ``snapshot``: read back into a run's settings snapshot (:meth:`Instrument.read_settings`;
    default: settings that can be both set and read, not readings, which are measurements).
    """

    @overload
    def __init__(self: Setting[float], get: str | None, set: str | None, doc: str, *,
                 unit: str = "", validator: Validator | None = None,
                 values: TokenMap | None = None, format: Formatter = ...,
                 snapshot: bool | None = None) -> None: ...

    @overload
    def __init__(self, get: str | None, set: str | None, doc: str, *, unit: str = "",
                 validator: Validator | None = None, parse: Callable[[str], T],
                 values: TokenMap | None = None, format: Formatter = ...,
                 snapshot: bool | None = None) -> None: ...

    def __init__(self, get: str | None, set: str | None, doc: str, *, unit: str = "",
                 validator: Validator | None = None,
                 parse: Callable[[str], T] = float,  # type: ignore[assignment]
                 values: TokenMap | None = None,
                 format: Formatter = format_number,
                 snapshot: bool | None = None) -> None:
        self.get, self.set, self.unit = get, set, unit
        self.snapshot = (get is not None and set is not None) if snapshot is None else snapshot
        self.validator, self.parse, self.values, self.format = validator, parse, values, format
        self.__doc__ = f"{doc} [{unit}]" if unit else doc
        self.name = "?"

    @overload
    @classmethod
    def scpi(cls, command: str, doc: str, *, unit: str = "", validator: Validator | None = None,
             values: TokenMap | None = None, format: Formatter = ...,
             snapshot: bool | None = None) -> Setting[float]: ...

    @overload
    @classmethod
    def scpi(cls, command: str, doc: str, *, unit: str = "", validator: Validator | None = None,
             parse: Callable[[str], R], values: TokenMap | None = None,
             format: Formatter = ...,
             snapshot: bool | None = None) -> Setting[R]: ...

    @classmethod
    def scpi(cls, command: str, doc: str, *, unit: str = "", validator: Validator | None = None,
             parse: Callable[[str], R] = float,  # type: ignore[assignment]
             values: TokenMap | None = None, format: Formatter = format_number,
             snapshot: bool | None = None) -> Setting[R]:
        """An SCPI setting: query ``command?``, set ``command <value>``."""
        return cls(command + "?", command + " {value}", doc, unit=unit, validator=validator,
                   parse=parse, values=values, format=format, snapshot=snapshot)

    @overload
    @classmethod
    def reading(cls, get: str, doc: str, *, unit: str = "", validator: Validator | None = None,
                values: TokenMap | None = None, format: Formatter = ...,
                snapshot: bool | None = None) -> Setting[float]: ...

    @overload
    @classmethod
    def reading(cls, get: str, doc: str, *, unit: str = "", validator: Validator | None = None,
                parse: Callable[[str], R], values: TokenMap | None = None,
                format: Formatter = ...,
                snapshot: bool | None = None) -> Setting[R]: ...

    @classmethod
    def reading(cls, get: str, doc: str, *, unit: str = "", validator: Validator | None = None,
                parse: Callable[[str], R] = float,  # type: ignore[assignment]
                values: TokenMap | None = None, format: Formatter = format_number,
                snapshot: bool | None = None) -> Setting[R]:
        """A read-only value."""
        return cls(get, None, doc, unit=unit, validator=validator, parse=parse, values=values,
                   format=format, snapshot=snapshot)

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    @overload
    def __get__(self, obj: None, objtype: type | None = None) -> Setting[T]: ...

    @overload
    def __get__(self, obj: SettingOwner, objtype: type | None = None) -> T: ...

    def __get__(self, obj: SettingOwner | None,
                objtype: type | None = None) -> Setting[T] | T:
        if obj is None:
            return self
        if self.get is None:
            raise AttributeError(f"{obj.label}.{self.name} is write-only")
        command = self.get.format(**obj.template_args())
        reply = obj.query(command)
        try:
            return self.parse(reply)
        except (ValueError, IndexError) as exc:
            raise InstrumentError(obj.label, command, f"cannot parse reply: {exc}", reply) from None

    def __set__(self, obj: SettingOwner, value: object) -> None:
        if self.set is None:
            raise AttributeError(f"{obj.label}.{self.name} is read-only")
        label = f"{obj.label}: {self.name}" + (f" [{self.unit}]" if self.unit else "")
        if self.validator is not None:
            value = self.validator(label, value)
        if self.values is not None:
            if value not in self.values:
                raise ValueError(f"{label} = {value!r} is not one of {list(self.values)}")
            token = self.values[value]
        else:
            token = self.format(value)
        obj.write(self.set.format(value=token, **obj.template_args()))


C = TypeVar("C", bound="InstrumentChannel")


class Channels(Generic[C]):
    """Declare a driver's channels once: ``ch = Channels(MyChannel, (1, 2))`` -> ``inst.ch[1]``."""

    def __init__(self, channel_class: type[C], ids: tuple[int, ...]) -> None:
        self.channel_class, self.ids = channel_class, ids
        self.name = "ch"

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    @overload
    def __get__(self, obj: None, objtype: type | None = None) -> Channels[C]: ...

    @overload
    def __get__(self, obj: Instrument, objtype: type | None = None) -> ChannelMap[C]: ...

    def __get__(self, obj: Instrument | None,
                objtype: type | None = None) -> Channels[C] | ChannelMap[C]:
        if obj is None:
            return self
        cache = obj.__dict__.setdefault("_channels", {})
        if self.name not in cache:
            cache[self.name] = ChannelMap({i: self.channel_class(obj, i) for i in self.ids})
        return cache[self.name]


class ChannelMap(dict[int, C]):
    """Channel id -> channel object; iterating yields the channels."""

    def __iter__(self) -> Iterator[C]:  # type: ignore[override]
        return iter(self.values())

    def __getitem__(self, key: int) -> C:
        try:
            return super().__getitem__(key)
        except KeyError:
            raise ValueError(f"channel {key!r} does not exist; channels: {list(self.keys())}") from None


# -- base classes --------------------------------------------------------------------------------

class Instrument:
    """Driver base: talks through a :class:`~labrig.transport.Transport`.

    Subclasses set ``model`` (the real device's name), ``has_error_queue`` (SCPI ``SYST:ERR?``
    checked after every write when ``check_errors``), and override :meth:`safe_state`.
    """

    model = "instrument"
    has_error_queue = False
    error_query = "SYST:ERR?"
    #: how long (s) :meth:`connect` waits for stale replies still on their way
    connect_settle_s = 0.05
    #: at most this many stale lines, or this long (s), are discarded by :meth:`connect`
    connect_max_stale_lines = 10_000
    connect_max_drain_s = 2.0

    def __init__(self, transport: Transport, *, name: str | None = None,
                 check_errors: bool = True) -> None:
        self.transport = transport
        self.name = name or self.model
        self.check_errors_after_write = check_errors and self.has_error_queue

    @property
    def label(self) -> str:
        return self.name

    def template_args(self) -> dict[str, object]:
        return {}

    # -- wire ------------------------------------------------------------------------------
    def write(self, command: str) -> None:
        """Send a command; then, for instruments with an error queue, raise on any error."""
        self._carry(command, lambda: self.transport.write(command))
        if self.check_errors_after_write:
            self.check_errors(after=command)

    def query(self, command: str) -> str:
        """Send a query and return its reply line."""
        reply = self._carry(command, lambda: self.transport.query(command))
        return self.validate_reply(command, reply)

    def query_block(self, command: str) -> bytes:
        """Send a query answered by an IEEE-488.2 definite-length block."""
        return self._carry(command, lambda: self.transport.query_block(command))

    def validate_reply(self, command: str, reply: str) -> str:
        """Reject replies that are not printable ASCII (garbled line); subclasses add rules."""
        if not reply.isascii() or not reply.isprintable():
            raise InstrumentError(self.label, command, "garbled reply", reply)
        return reply

    def _carry(self, command: str, action: Callable[[], R]) -> R:
        try:
            return action()
        except TransportError as exc:
            self.transport.clear_input()
            raise InstrumentError(self.label, command, str(exc)) from exc

    def check_errors(self, after: str = "") -> None:
        """Read the error queue until empty; raise :class:`InstrumentError` listing the entries."""
        if not self.has_error_queue:
            return
        errors: list[str] = []
        for _ in range(32):  # a 20-entry queue plus margin: never loop forever
            reply = self.query(self.error_query)
            code = reply.split(",", 1)[0].strip()
            try:
                if int(code) == 0:
                    break
            except ValueError:
                raise InstrumentError(self.label, self.error_query, "bad error-queue reply",
                                      reply) from None
            errors.append(reply)
        if errors:
            raise InstrumentError(self.label, after or self.error_query,
                                  "instrument reported " + "; ".join(errors))

    # -- lifecycle -------------------------------------------------------------------------
    def connect(self) -> None:
        """Connect hygiene: end a half-sent command, discard stale replies, and (error queue)
        ``*CLS`` then read the queue until ``+0``. Raises :class:`InstrumentError` if the
        instrument does not answer or its queue does not empty."""
        t = self.transport
        self._carry("(empty line)", lambda: t.write_raw(t.write_termination.encode(t.encoding)))
        self.discard_stale_input()
        if self.has_error_queue:
            self._carry("*CLS", lambda: t.write("*CLS"))
            self._empty_error_queue()

    def discard_stale_input(self) -> int:
        """Read and drop every reply line arriving within ``connect_settle_s`` of the last
        (bounded by ``connect_max_stale_lines`` and ``connect_max_drain_s``), then clear the
        transport's input; returns the number of lines dropped."""
        import time

        t = self.transport
        saved = t.timeout_s
        dropped = 0
        deadline = time.monotonic() + self.connect_max_drain_s
        try:
            t.timeout_s = self.connect_settle_s
            while dropped < self.connect_max_stale_lines and time.monotonic() < deadline:
                try:
                    t.read()
                except TransportTimeout:
                    break
                except TransportError as exc:
                    raise InstrumentError(self.label, "(discarding stale replies)",
                                          str(exc)) from exc
                dropped += 1
        finally:
            t.timeout_s = saved
            t.clear_input()
        return dropped

    def _empty_error_queue(self) -> None:
        """Read the error queue until it reports no error; stale non-error lines are dropped."""
        last = ""
        for _ in range(64):  # a 20-entry queue (cleared by *CLS) plus margin
            last = self.query(self.error_query)
            try:
                if int(last.split(",", 1)[0].strip()) == 0:
                    return
            except ValueError:
                self.transport.clear_input()
        raise InstrumentError(self.label, self.error_query,
                              "error queue did not empty after *CLS", last)

    def identify(self) -> str:
        """The instrument's identity string (``*IDN?`` for SCPI)."""
        return self.query("*IDN?")

    def read_settings(self) -> dict[str, dict[str, Scalar | None]]:
        """Read back every declared setting marked ``snapshot`` (:func:`declared_settings`):
        name (``ch[1].frequency_hz`` for a channel's) -> ``{"value": v, "unit": u}``, or
        ``{"error": text, "unit": u}`` when the read fails. Raises no ``Exception``: after a
        failed read the stale replies are dropped and the error queue is read (its entries
        join the error text), so the failure cannot poison the next command. A read that
        times out on an instrument that then does not answer its error queue either (or has
        none) ends the read-back: the remaining settings are not asked."""
        out: dict[str, dict[str, Scalar | None]] = {}
        silent = ""
        for name, owner, setting in declared_settings(self):
            if not setting.snapshot or setting.get is None:
                continue
            if silent:
                out[name] = {"error": f"not read: the instrument did not answer {silent}",
                             "unit": setting.unit}
                continue
            try:
                out[name] = {"value": _plain(setting.__get__(owner)), "unit": setting.unit}
            except Exception as exc:  # noqa: BLE001 - a failed read is recorded, never raised
                text, answering = self._recover(exc)
                out[name] = {"error": text, "unit": setting.unit}
                if not answering:
                    silent = name
        return out

    def _recover(self, exc: Exception) -> tuple[str, bool]:
        """The text of a failed read-back after clearing what it may have left behind, and
        whether the instrument still answers."""
        text = str(exc) or type(exc).__name__
        timed_out = isinstance(exc.__cause__, TransportTimeout)
        try:
            self.discard_stale_input()
            self.check_errors(after="(settings read-back)")
        except Exception as more:  # noqa: BLE001 - the error queue's entries join the text
            text += f"; then {more}"
            if isinstance(more.__cause__, TransportTimeout):
                return text, False
        return text, not timed_out or self.has_error_queue

    def safe_state(self) -> None:
        """All outputs off, voltages zero. Drivers with outputs override this."""

    def close(self) -> None:
        self.transport.close()

    def __enter__(self) -> Instrument:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.transport.resource!r})"


def declared_settings(owner: SettingOwner
                      ) -> Iterator[tuple[str, SettingOwner, Setting[object]]]:
    """``(name, object, setting)`` for every :class:`Setting` declared on ``owner`` (an
    instrument or a channel), then on its :class:`Channels` (``ch[1].frequency_hz``), most
    derived class first, each name once."""
    seen: set[str] = set()
    for klass in type(owner).__mro__:
        for name, attr in vars(klass).items():
            if name in seen:
                continue
            seen.add(name)
            if isinstance(attr, Setting):
                yield name, owner, attr
            elif isinstance(attr, Channels):
                for channel in getattr(owner, name):
                    for sub, obj, setting in declared_settings(channel):
                        yield f"{name}[{channel.id}].{sub}", obj, setting


def _plain(value: object) -> Scalar | None:
    """A read-back value as JSON holds it: bool, int, float, str (anything else as text)."""
    if isinstance(value, (bool, int, float, str)) or value is None:
        return value
    item = getattr(value, "item", None)   # a numpy scalar
    if callable(item):
        value = item()
        if isinstance(value, (bool, int, float, str)):
            return value
    return str(value)


def connect_instruments(instruments: dict[str, Instrument]) -> list[str]:
    """Run every instrument's :meth:`Instrument.connect`; returns the problems met
    (``"name: error"``), trying every instrument whatever happens to one."""
    problems: list[str] = []
    for name, inst in instruments.items():
        try:
            inst.connect()
        except Exception as exc:  # noqa: BLE001 - report every instrument
            problems.append(f"{name}: {exc}")
    return problems


class InstrumentChannel:
    """One channel of an instrument: its settings format ``{ch}`` with the channel id and it
    talks through the parent instrument (so errors name the instrument and the channel)."""

    def __init__(self, parent: Instrument, id: int) -> None:
        self.parent, self.id = parent, id

    @property
    def label(self) -> str:
        return f"{self.parent.label} channel {self.id}"

    def template_args(self) -> dict[str, object]:
        return {"ch": self.id}

    def write(self, command: str) -> None:
        self.parent.write(command)

    def query(self, command: str) -> str:
        return self.parent.query(command)
