"""In-process transport: the driver's bytes go straight to an emulator object and back."""

from __future__ import annotations

from typing import TYPE_CHECKING

from labrig.transport.base import Transport, TransportError, TransportTimeout, default_name

if TYPE_CHECKING:  # pragma: no cover
    from labrig.emulator import Emulator


class LoopbackTransport(Transport):
    """In-process transport: every byte written goes to ``emulator.receive``; reads take the
    emulator's output bytes. The emulator answers synchronously, so a reply that is not there
    when read never will be: that is a timeout, raised at once (no real waiting)."""

    def __init__(self, emulator: Emulator, *, resource: str | None = None, **kwargs) -> None:
        kwargs.setdefault("write_termination", emulator.reply_termination_for_driver_write())
        kwargs.setdefault("read_termination", emulator.reply_termination.decode("ascii"))
        kwargs.setdefault("name", default_name(emulator.model))
        super().__init__(resource or f"loopback://{emulator.model}", **kwargs)
        self.emulator = emulator
        self._closed = False

    def _check_open(self) -> None:
        if self._closed:
            raise TransportError(f"{self.resource}: transport is closed")
        if self.emulator.dropped:
            raise TransportError(f"{self.resource}: connection dropped by the instrument")

    def write_raw(self, data: bytes) -> None:
        self._check_open()
        self.emulator.receive(data)

    def read_bytes(self, n: int) -> bytes:
        self._check_open()
        out = self.emulator.output
        if len(out) < n:
            self.emulator.poll()
            if len(out) < n:
                raise TransportTimeout(f"{self.resource}: timeout after {self.timeout_s} s "
                                       f"waiting for {n} bytes (got {len(out)})")
        data = bytes(out[:n])
        del out[:n]
        return data

    def read_until(self, terminator: bytes) -> bytes:
        self._check_open()
        out = self.emulator.output
        i = out.find(terminator)
        if i < 0:
            self.emulator.poll()
            i = out.find(terminator)
            if i < 0:
                if self.emulator.dropped:
                    raise TransportError(f"{self.resource}: connection dropped by the instrument")
                raise TransportTimeout(f"{self.resource}: timeout after {self.timeout_s} s "
                                       f"waiting for a reply ending in {terminator!r}"
                                       f"{f' (partial {bytes(out)!r})' if out else ''}")
        data = bytes(out[:i])
        del out[:i + len(terminator)]
        return data

    def clear_input(self) -> None:
        self.emulator.output.clear()

    def close(self) -> None:
        self._closed = True
