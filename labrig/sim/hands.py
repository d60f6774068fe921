"""The simulated bench's mechanics as a served port: the preload screw, the load weights and the
world's clock.

``labrig sim serve`` serves a :class:`HandsEmulator` on a TCP port of its own (the bench file it
writes names it as ``[operator] control``), so an operator on another process moves the served
world's screw and weights. A line protocol, LF-terminated both ways, one reply per command:

``*IDN?``           ``labrig,simulated bench mechanics,0,1``
``PRELOAD <N>``     the screw holds <N> newtons (> 0); the load cell sits under the stator: ``OK``
``PRELOAD?``        the force the screw holds (N)
``LOAD <N>``        weights pulling <N> newtons (>= 0) hang from the mover; the load cell sits
                    in the string: ``OK``
``LOAD?``           the force of the weights (N)
``CLOCK?``          ``served`` when the world keeps its own (virtual) clock, ``wall`` when it
                    runs on the wall clock
``TIME?``           the world's time (s)
``WAIT <s>``        a served clock only: the world's time advances <s> seconds (>= 0, at most
                    ``labrig.clock.SERVED_STEP_S``) at once; replied (the new time, s) once the
                    physics has caught up
``UNTIL <t>``       a served clock only: the world's time advances towards <t> (s), by at most
                    ``SERVED_STEP_S`` (none if already past); replied like ``WAIT``

Anything else, or a value out of range, is answered ``ERR <reason>``.
"""

from __future__ import annotations

import math
from typing import Protocol

from labrig.clock import SERVED_STEP_S
from labrig.emulator import Emulator

__all__ = ["HandsEmulator", "IDENTITY"]

IDENTITY = "labrig,simulated bench mechanics,0,1"


class Mechanics(Protocol):
    """The preload screw and the load weights of a simulated bench (forces in N)."""

    @property
    def preload_n(self) -> float: ...

    @property
    def load_n(self) -> float: ...

    def set_preload(self, force_n: float, /) -> None: ...

    def set_load(self, force_n: float, /) -> None: ...


class Timekeeping(Protocol):
    """The served world's clock (``labrig.clock.Clock``) and the physics that follows it."""

    virtual: bool

    def now_s(self) -> float: ...

    def wait(self, seconds: float, /) -> None: ...

    def advance_to(self, t_s: float, /) -> None: ...


class HandsEmulator(Emulator):
    """The control port of a served simulated bench, acting on ``world`` (anything with
    ``set_preload``, ``set_load``, ``preload_n`` and ``load_n``, in N) and, given ``clock`` (the
    world's), answering for it: ``WAIT`` and ``UNTIL`` advance a virtual ``clock`` and then call
    ``world.sync()``, so the physics has caught up when the reply goes out."""

    model = "simulated bench mechanics"

    def __init__(self, world: Mechanics, clock: Timekeeping | None = None) -> None:
        super().__init__()
        self.world = world
        self.clock = clock

    def handle(self, message: str) -> str:
        head, _, arg = message.strip().partition(" ")
        command = head.upper()
        if command == "*IDN?":
            return IDENTITY
        if command in ("PRELOAD?", "LOAD?"):
            value = self.world.preload_n if command == "PRELOAD?" else self.world.load_n
            return f"{float(value):.9g}"
        if command in ("PRELOAD", "LOAD"):
            try:
                value = float(arg)
            except ValueError:
                return f"ERR {command} needs a force in N, got {arg.strip()!r}"
            if not math.isfinite(value):
                return f"ERR {command} {arg.strip()}: not a finite force"
            try:
                (self.world.set_preload if command == "PRELOAD" else self.world.set_load)(value)
            except ValueError as exc:
                return f"ERR {exc}"
            return "OK"
        if command in ("CLOCK?", "TIME?", "WAIT", "UNTIL") and self.clock is not None:
            return self._clock(command, arg.strip())
        clock_commands = ", CLOCK?, TIME?, WAIT <s>, UNTIL <t>" if self.clock else ""
        return (f"ERR unknown command {head!r}; commands: *IDN?, PRELOAD <N>, PRELOAD?, "
                f"LOAD <N>, LOAD?{clock_commands}")

    def _clock(self, command: str, arg: str) -> str:
        clock = self.clock
        assert clock is not None
        if command == "CLOCK?":
            return "served" if clock.virtual else "wall"
        if command == "TIME?":
            return f"{clock.now_s():.17g}"
        if not clock.virtual:
            return (f"ERR {command}: this world runs on the wall clock (serve it with "
                    f"`labrig sim serve --clock served` to wait on its own clock)")
        try:
            value = float(arg)
        except ValueError:
            return f"ERR {command} needs a time in s, got {arg!r}"
        if command == "UNTIL":
            if not math.isfinite(value):
                return f"ERR UNTIL {arg}: not a finite time"
            if value - clock.now_s() <= SERVED_STEP_S:
                clock.advance_to(value)      # exactly there (no-op if already past)
            else:
                clock.wait(SERVED_STEP_S)
        elif not 0 <= value <= SERVED_STEP_S:
            return f"ERR WAIT {arg}: outside the allowed range [0, {SERVED_STEP_S:g}] s"
        else:
            clock.wait(value)
        sync = getattr(self.world, "sync", None)
        if callable(sync):
            sync()
        return f"{clock.now_s():.17g}"
