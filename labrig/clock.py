"""The bench clock: protocols wait on it, never on ``time.sleep``.

:class:`RealClock` is wall time (the bench). :class:`VirtualClock` is simulated time: waiting
advances it instantly, so a simulated protocol runs as fast as the physics can be computed.
:class:`ServedClock` is the virtual clock of a world served by ``labrig sim serve --clock
served``, read and advanced over its control port (``[bench] clock = "served"``).
"""

from __future__ import annotations

import math
import time
from typing import Callable

#: the kinds of ``[bench] clock``: the wall clock, or the served world's own clock
CLOCK_KINDS = ("wall", "served")
#: longest step (s) a served clock takes per request (``WAIT``, ``UNTIL``): a longer wait is
#: several requests, so each reply (sent once the served world has integrated its step, ~10 ms
#: with the drive on) comes within the control port's I/O timeout however long the wait
SERVED_STEP_S = 0.1


class Clock:
    """Seconds since the clock started; ``wait`` blocks (real) or jumps (virtual)."""

    virtual = False

    def now_s(self) -> float:
        raise NotImplementedError

    def wait(self, seconds: float) -> None:
        """Let ``seconds`` (s, >= 0) pass on the bench."""
        raise NotImplementedError

    def wait_until(self, t_s: float) -> None:
        """Wait until the clock reads ``t_s`` (s); no-op if already past."""
        dt = t_s - self.now_s()
        if dt > 0:
            self.wait(dt)

    def advance_to(self, t_s: float) -> None:
        """Let a simulated acquisition that ended at ``t_s`` move virtual time (no-op if real)."""

    @staticmethod
    def _check(seconds: float) -> float:
        if not seconds >= 0:
            raise ValueError(f"wait time = {seconds!r} s is outside the allowed range [0, inf) s")
        return float(seconds)


class RealClock(Clock):
    """Wall-clock time (monotonic), for the real bench."""

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now_s(self) -> float:
        return time.monotonic() - self._t0

    def wait(self, seconds: float) -> None:
        time.sleep(self._check(seconds))


class VirtualClock(Clock):
    """Simulated time: ``wait`` advances it at once."""

    virtual = True

    def __init__(self, start_s: float = 0.0) -> None:
        self._t = float(start_s)

    def now_s(self) -> float:
        return self._t

    def wait(self, seconds: float) -> None:
        self._t += self._check(seconds)

    def advance_to(self, t_s: float) -> None:
        if t_s > self._t:
            self._t = float(t_s)


class ServedClock(Clock):
    """The clock of a served world (``labrig sim serve --clock served``): ``now_s`` is the
    world's time (``TIME?``); ``wait(dt)`` and ``wait_until(t)`` let it advance at once, in
    steps of at most :data:`SERVED_STEP_S` (``WAIT dt``, ``UNTIL t``), each answered with the
    world's new time once its physics has caught up. ``ask(command) -> reply`` is one round
    trip on the control port (:mod:`labrig.sim.hands`)."""

    virtual = True

    def __init__(self, ask: Callable[[str], str]) -> None:
        self._ask = ask

    def now_s(self) -> float:
        return float(self._ask("TIME?"))

    def wait(self, seconds: float) -> None:
        seconds = self._check(seconds)
        if seconds == 0:
            return
        n = math.ceil(seconds / SERVED_STEP_S)
        if seconds / n > SERVED_STEP_S:   # the division rounded down
            n += 1
        for _ in range(n):
            self._ask(f"WAIT {seconds / n:.17g}")

    def wait_until(self, t_s: float) -> None:
        if not math.isfinite(t_s):
            raise ValueError(f"wait until t = {t_s!r} s: not a finite time")
        last = -math.inf
        while (now := float(self._ask(f"UNTIL {t_s:.17g}"))) < t_s:
            if now <= last:
                raise ConnectionError(f"served clock: UNTIL {t_s:.17g} left the time at {now!r} s")
            last = now
