"""Manual actions on the bench: turning the preload screw, hanging load weights.

Protocols ask an :class:`Operator`; the run engine records and checks every step
(:mod:`labrig.runner.manual`). A :class:`TerminalOperator` prompts the person at the terminal with
the live load-cell reading until it is within the tolerance (or they type an explicit override);
a :class:`SimulatedOperator` does the same job with realistic setting error. Both act on
:class:`Hands` when the bench has some: the simulated world in-process, or a served bench's
control port (:class:`ServedHands`, ``[operator] control``), where the terminal operator's
confirmation moves the screw and the weights.
"""

from __future__ import annotations

import math
import select
import sys
from typing import Callable, Protocol, TextIO, runtime_checkable

import numpy as np

from labrig.clock import Clock
from labrig.runner.events import OperatorAborted
from labrig.runner.manual import in_tolerance

__all__ = ["Operator", "TerminalOperator", "SimulatedOperator", "OperatorAborted", "Hands",
           "ServedHands", "OVERRIDE_WORD"]

ReadForce = Callable[[], float]


@runtime_checkable
class Hands(Protocol):
    """What moves the simulated bench's mechanics (:class:`~labrig.sim.world.SimWorld`, or
    :class:`ServedHands` over a served bench's control port). Forces in N."""

    @property
    def preload_n(self) -> float:
        """The force the preload screw holds now (N)."""
        ...

    @property
    def load_n(self) -> float:
        """The force of the weights hanging from the mover now (N)."""
        ...

    def set_preload(self, preload_n: float) -> None:
        """Turn the screw so that it holds ``preload_n`` (N, > 0)."""
        ...

    def set_load(self, load_n: float) -> None:
        """Hang weights pulling ``load_n`` (N, >= 0; 0 removes them)."""
        ...


class ServedHands:
    """The mechanics of a bench served by ``labrig sim serve``, reached through its control port
    (a line protocol, :class:`labrig.sim.hands.HandsEmulator`) on a
    :class:`~labrig.transport.Transport`. ``where`` names the bench-file key in errors."""

    def __init__(self, transport, where: str = "[operator] control") -> None:
        self.transport = transport
        self.where = where

    def ask(self, command: str) -> str:
        """One command on the control port and its reply (``ERR ...`` raises ``ValueError``)."""
        return self._ask(command)

    def clock_kind(self) -> str:
        """``"served"`` or ``"wall"``: the clock the served world keeps (``CLOCK?``)."""
        return self._ask("CLOCK?")

    def _ask(self, command: str) -> str:
        try:
            reply = self.transport.query(command).strip()
        except Exception as exc:  # noqa: BLE001 - name the key the port came from
            raise ConnectionError(f"{self.where} {self.transport.resource}: {exc}") from exc
        if reply.startswith("ERR"):
            raise ValueError(f"{self.where}: the served bench refused {command!r}: {reply[3:].strip()}")
        return reply

    def identify(self) -> str:
        return self._ask("*IDN?")

    @property
    def preload_n(self) -> float:
        return float(self._ask("PRELOAD?"))

    @property
    def load_n(self) -> float:
        return float(self._ask("LOAD?"))

    def set_preload(self, preload_n: float) -> None:
        self._ask(f"PRELOAD {float(preload_n):.9g}")

    def set_load(self, load_n: float) -> None:
        self._ask(f"LOAD {float(load_n):.9g}")

    def close(self) -> None:
        self.transport.close()


class Operator:
    """The person at the bench. Forces in N. ``set_preload``/``set_load`` return True when the
    person explicitly accepted a reading outside the tolerance (an override, recorded with the
    point), False when the reading is within it."""

    def set_preload(self, target_n: float, read_force_n: ReadForce,
                    tolerance_n: float = 0.1) -> bool:
        """Adjust the preload screw until the load cell (under the stator) reads ``target_n``."""
        raise NotImplementedError

    def set_load(self, target_n: float, read_force_n: ReadForce,
                 tolerance_n: float = 0.02) -> bool:
        """Hang weights on the mover's string until the load cell in it reads ``target_n``
        (0: remove all weights)."""
        raise NotImplementedError

    def notify(self, message: str) -> None:
        """Tell the operator something (no confirmation needed)."""


#: what the person types to accept a reading outside the tolerance
OVERRIDE_WORD = "override"


class TerminalOperator(Operator):
    """Prompts at the terminal with the live load-cell reading. Enter re-reads the load cell:
    the step is done when the reading is within the tolerance; otherwise it prompts again,
    unless the person types ``override`` (accepting the reading as it is; recorded). EOF or a
    closed stdin raises :class:`OperatorAborted`.

    With ``hands`` (a simulated or served bench) the typed line moves the mechanics before the
    load cell is read: Enter sets the asked value, a number (N) sets that value instead."""

    def __init__(self, stdin: TextIO | None = None, stdout: TextIO | None = None,
                 refresh_s: float = 0.3, hands: Hands | None = None) -> None:
        self.stdin = stdin if stdin is not None else sys.stdin
        self.stdout = stdout if stdout is not None else sys.stdout
        self.refresh_s = refresh_s
        self.hands = hands
        #: every override: (what was asked, target N, reading N, tolerance N)
        self.overrides: list[tuple[str, float, float, float]] = []

    def _closed(self, what: str) -> OperatorAborted:
        self.stdout.write("\n")
        self.stdout.flush()
        return OperatorAborted(f"the operator's input (stdin) ended at '{what}': run aborted, "
                               f"completed points kept")

    def _readline(self, what: str, read_force_n: ReadForce, show: Callable[[float], str]
                  ) -> tuple[str, float]:
        """Show the live reading until a line is typed; the line and the last reading."""
        stdin = self.stdin
        try:
            live = stdin is not None and not stdin.closed and stdin.isatty()
        except (ValueError, OSError):
            live = False
        while True:
            reading = read_force_n()
            self.stdout.write("\r" + show(reading))
            self.stdout.flush()
            try:
                if stdin is None or stdin.closed:
                    raise self._closed(what)
                if live:
                    ready, _, _ = select.select([stdin], [], [], self.refresh_s)
                    if not ready:
                        continue
                line = stdin.readline()
            except (ValueError, OSError):  # closed underneath us
                raise self._closed(what) from None
            if not line:
                raise self._closed(what)
            return line.strip(), reading

    def _move(self, apply: Callable[[float], None] | None, line: str, target_n: float) -> None:
        """On a bench with hands: Enter sets the target, a number sets that value (N)."""
        if apply is None or line.lower() == OVERRIDE_WORD:
            return
        try:
            value = float(line) if line else target_n
        except ValueError:
            self.stdout.write(f"\n'{line}' is not a force in N (Enter sets {target_n:.3f} N)")
            return
        if math.isfinite(value) and value >= 0:
            apply(value)

    def _step(self, what: str, target_n: float, read_force_n: ReadForce,
              tolerance_n: float, apply: Callable[[float], None] | None = None) -> bool:
        hint = ("press Enter to set it (or type a value in N)" if apply is not None
                else "press Enter when set")
        while True:
            def show(reading: float) -> str:
                return f"{what} -- load cell reads {reading:8.3f} N -- {hint} "
            line, _ = self._readline(what, read_force_n, show)
            self._move(apply, line, target_n)
            reading = read_force_n()  # the value that counts: read after the person says so
            if in_tolerance(reading, target_n, tolerance_n):
                self.stdout.write("\n")
                return False
            if line.lower() == OVERRIDE_WORD:
                self.overrides.append((what, target_n, reading, tolerance_n))
                self.stdout.write(f"\noverride: accepted {reading:.3f} N for {target_n:.3f} N "
                                  f"(+-{tolerance_n:.3f}); recorded with the point\n")
                self.stdout.flush()
                return True
            self.stdout.write(f"\nload cell reads {reading:.3f} N, outside {target_n:.3f} N "
                              f"+-{tolerance_n:.3f}\n")
            hint = f"adjust and press Enter, or type '{OVERRIDE_WORD}' to accept it"

    def set_preload(self, target_n: float, read_force_n: ReadForce,
                    tolerance_n: float = 0.1) -> bool:
        apply = None if self.hands is None else self._positive(self.hands.set_preload)
        return self._step(f"Turn the preload screw to {target_n:.2f} N (+-{tolerance_n:.2f})",
                          target_n, read_force_n, tolerance_n, apply)

    @staticmethod
    def _positive(set_preload: Callable[[float], None]) -> Callable[[float], None]:
        return lambda value: set_preload(max(value, 0.05))  # the screw never lets go entirely

    def set_load(self, target_n: float, read_force_n: ReadForce,
                 tolerance_n: float = 0.02) -> bool:
        what = ("Remove all load weights" if target_n == 0
                else f"Hang load weights for {target_n:.3f} N (+-{tolerance_n:.3f})")
        return self._step(what, target_n, read_force_n, tolerance_n,
                          None if self.hands is None else self.hands.set_load)

    def notify(self, message: str) -> None:
        self.stdout.write(message + "\n")
        self.stdout.flush()


class SimulatedOperator(Operator):
    """Sets preload and load on simulated ``hands`` (the world, or a served bench's control
    port) as a careful person would: a turn of the preload screw lands within
    ``setting_error_n`` (1 sigma, N) of what was intended, then they read the load cell and
    correct until it shows the target within the tolerance; load weights are calibrated masses,
    within ``weight_tolerance`` (relative, 1 sigma) of their nominal force, and they read the
    load cell until it shows the target. Each try takes ``seconds_per_try`` of bench time; after
    ``max_tries`` the step fails with :class:`OperatorAborted` naming the target and reading."""

    def __init__(self, hands: Hands, clock: Clock, rng: np.random.Generator, *,
                 setting_error_n: float = 0.05, seconds_per_try: float = 2.0,
                 max_tries: int = 8, weight_tolerance: float = 0.005) -> None:
        self.hands, self.clock, self.rng = hands, clock, rng
        self.setting_error_n = setting_error_n
        self.seconds_per_try = seconds_per_try
        self.max_tries = max_tries
        self.weight_tolerance = weight_tolerance
        self.log: list[str] = []

    @property
    def world(self) -> Hands:
        """The hands (kept under its former name)."""
        return self.hands

    def _give_up(self, what: str, target_n: float, tolerance_n: float, reading: float) -> None:
        raise OperatorAborted(
            f"the simulated operator could not {what} {target_n:g} N (+-{tolerance_n:g}) in "
            f"{self.max_tries} tries: the load cell reads {reading:.6g} N")

    def set_preload(self, target_n: float, read_force_n: ReadForce,
                    tolerance_n: float = 0.1) -> bool:
        self.log.append(f"set preload {target_n} N")
        intended = self.hands.preload_n
        reading = math.nan
        for _ in range(self.max_tries):
            step = target_n - read_force_n()
            if math.isfinite(step):
                intended = intended + step
            self.hands.set_preload(max(0.05, intended + self.rng.normal(0.0,
                                                                         self.setting_error_n)))
            self.clock.wait(self.seconds_per_try)
            reading = read_force_n()
            if in_tolerance(reading, target_n, tolerance_n):
                return False
        self._give_up("set the preload to", target_n, tolerance_n, reading)
        return False

    def set_load(self, target_n: float, read_force_n: ReadForce,
                 tolerance_n: float = 0.02) -> bool:
        """Hang calibrated weights (within ``weight_tolerance`` of the target), then read the
        load cell in the string until it shows the target."""
        self.log.append(f"set load {target_n} N")
        error = self.rng.normal(0.0, self.weight_tolerance) if target_n else 0.0
        self.hands.set_load(max(0.0, target_n * (1.0 + error)))
        reading = math.nan
        for _ in range(self.max_tries):
            self.clock.wait(self.seconds_per_try)
            reading = read_force_n()
            if in_tolerance(reading, target_n, tolerance_n):
                return False
        self._give_up("hang weights for", target_n, tolerance_n, reading)
        return False

    def notify(self, message: str) -> None:
        self.log.append(message)
