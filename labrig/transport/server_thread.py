"""The thread of a server that serves one emulator (raw socket, pseudo-terminal or HiSLIP).

:class:`ServerThread` owns the lifecycle every such server shares: ``start()`` and ``stop()``
(both idempotent; ``stop`` wakes the thread's ``select`` at once through a pipe and releases
the port), the lock held around every emulator call (shared by the servers of one world) and
the poll interval (s) at which the thread lets the emulator emit on its own. A subclass
writes ``_run`` (its select loop, which must watch ``_wake_r``) and extends
``_close_resources``.
"""

from __future__ import annotations

import os
import threading
from contextlib import AbstractContextManager
from typing import TYPE_CHECKING, Self

if TYPE_CHECKING:  # pragma: no cover
    from labrig.emulator import Emulator

__all__ = ["ServerThread"]


class ServerThread:
    """Start/stop, the wake pipe and the emulator lock of one emulator's server thread."""

    kind = "?"

    def __init__(self, emulator: Emulator, *, lock: AbstractContextManager[object] | None = None,
                 poll_interval_s: float = 0.01) -> None:
        if not 0.0 < poll_interval_s <= 1.0:
            raise ValueError(f"poll_interval_s = {poll_interval_s!r} is outside (0, 1] s")
        self.emulator = emulator
        self.lock = lock if lock is not None else threading.Lock()
        self.poll_interval_s = float(poll_interval_s)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self._wake_r, self._wake_w = os.pipe()   # wakes the thread at once on stop()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)

    def start(self) -> Self:
        """Start the server thread (idempotent); returns ``self``."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run_safely, daemon=True,
                                            name=f"labrig-{self.kind}-{self.emulator.model}")
            self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the thread (waiting at most ``timeout_s`` s) and release the port (idempotent)."""
        if self._closed:
            return
        self._stop.set()
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout_s)
            if thread.is_alive():  # pragma: no cover - never seen; leak rather than race
                return
        if not self._closed:
            self._closed = True
            self._close_resources()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run_safely(self) -> None:
        try:
            self._run()
        except Exception:  # pragma: no cover - reported by threading's excepthook
            if not self._stop.is_set():
                raise

    def _run(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _close_resources(self) -> None:
        os.close(self._wake_r)
        os.close(self._wake_w)
