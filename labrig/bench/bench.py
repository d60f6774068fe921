"""The bench: connected instruments, a clock and an operator, built from a bench file.

Every instrument comes from the registry (:mod:`labrig.bench.registry`): for each section of the
bench file, its model's driver factory builds the part (a driver, or a composite such as the
vibrometer or the drive chain) on transports opened from the section's resource keys. In
simulated mode each transport is an in-process loopback carrying the same bytes to the model's
emulator on one shared :class:`~labrig.sim.world.SimWorld`; on the bench, pyvisa (SCPI
instruments) and pyserial (serial instruments), with a real clock, or the served world's own
clock when ``[bench] clock = "served"`` (:func:`bench_clock`). The operator is the one
``[operator] kind`` names (:func:`make_operator`): a person at the terminal, or a simulated one
on the simulated world or on a served bench's control port.

Protocols get :meth:`Bench.for_protocols`: the six roles of :class:`labrig.roles.ProtocolBench`
and nothing else, so they cannot tell hardware from simulation. The full :class:`Bench` (world,
emulators, raw drivers) stays with the run engine, the CLI and tests. ``with connect() as
bench:`` puts every instrument in its safe state and closes it on leaving, even on an error.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, cast

import numpy as np

from labrig.bench import registry
from labrig.bench.config import BenchConfig, load_bench
from labrig.bench.operator import (Hands, Operator, ServedHands, SimulatedOperator,
                                   TerminalOperator)
from labrig.bench.registry import DriverContext, EmulatorContext, InstrumentSpec
from labrig.instrument import Instrument, connect_instruments
from labrig.roles import ROLE_INTERFACES, BenchView, Drive, Encoder, ForceSensor, Vibrometer
from labrig.clock import Clock, RealClock, ServedClock, VirtualClock
from labrig.transport import LoopbackTransport, Transport, default_name

if TYPE_CHECKING:  # pragma: no cover
    from labrig.bench.registry import WorldParts
    from labrig.emulator import Emulator
    from labrig.sim.world import SimWorld

__all__ = ["Bench", "Emulators", "connect", "build_world", "build_emulators"]

log = logging.getLogger("labrig.bench")


class Emulators(dict):
    """Endpoint name -> emulator of a simulated bench, all on one world
    (``emulators["generator"]`` or ``emulators.generator``)."""

    def __getattr__(self, name: str) -> Emulator:
        try:
            return self[name]
        except KeyError:
            raise AttributeError(f"no emulator {name!r}; emulators: {list(self)}") from None


@dataclass
class Bench:
    """A connected bench: one part per bench-file section, a clock and an operator.

    ``parts[section]`` is what the section's model built (``bench.generator``,
    ``bench.vibrometer``... by section name); :attr:`drive`, :attr:`encoder`, :attr:`load_cell`
    and :attr:`vibrometer` are the parts playing the protocol roles. ``world`` and
    ``emulators`` exist only in simulated mode (the run engine reads the true motor parameters
    from the world for the archive); protocols get :meth:`for_protocols`, without them.
    """

    config: BenchConfig
    mode: str
    clock: Clock
    operator: Operator
    parts: dict[str, object]
    world: SimWorld | None = None
    emulators: Emulators | None = None
    _identities: dict[str, str] = field(default_factory=dict)

    # -- parts by section and by role ------------------------------------------------------
    def spec(self, section: str) -> InstrumentSpec:
        return self.config.spec(section)

    def role(self, role: str) -> object:
        """The part playing ``role`` (``"drive"``, ``"force_sensor"``...); :func:`connect`
        checked it provides the role's interface (``labrig.roles.ROLE_INTERFACES``)."""
        for section, part in self.parts.items():
            if self.spec(section).role == role:
                return part
        raise LookupError(f"bench {self.config.source}: no section plays the role {role!r}")

    def __getattr__(self, name: str) -> object:
        parts = self.__dict__.get("parts")
        if parts is not None and name in parts:
            return parts[name]
        raise AttributeError(f"{type(self).__name__!s} has no attribute or section {name!r}")

    @property
    def drive(self) -> Drive:
        return cast(Drive, self.role(registry.PROTOCOL_ROLES["drive"]))

    @property
    def encoder(self) -> Encoder:
        return cast(Encoder, self.role(registry.PROTOCOL_ROLES["encoder"]))

    @property
    def load_cell(self) -> ForceSensor:
        return cast(ForceSensor, self.role(registry.PROTOCOL_ROLES["load_cell"]))

    @property
    def vibrometer(self) -> Vibrometer:
        return cast(Vibrometer, self.role(registry.PROTOCOL_ROLES["vibrometer"]))

    def for_protocols(self) -> BenchView:
        """What a protocol gets: the drive, encoder, load cell, vibrometer, operator and clock."""
        return BenchView(drive=self.drive, encoder=self.encoder, load_cell=self.load_cell,
                         vibrometer=self.vibrometer, operator=self.operator, clock=self.clock)

    # -- instruments ---------------------------------------------------------------------------
    def instruments(self) -> dict[str, Instrument]:
        """Every remote-controlled instrument by endpoint name."""
        out: dict[str, Instrument] = {}
        for section, part in self.parts.items():
            out.update(self.spec(section).part_instruments(part))
        return out

    def identities(self) -> dict[str, str]:
        """Each instrument's identity string (asked once, then remembered), then a line for
        each passive part."""
        if not self._identities:
            for name, inst in self.instruments().items():
                self._identities[name] = inst.identify()
            for section, part in self.parts.items():
                describe = self.spec(section).describe
                if describe is not None:
                    self._identities[section] = describe(part)
        return dict(self._identities)

    def readings(self) -> dict[str, str]:
        """A short live reading of every part that has one (``labrig bench check``)."""
        out = {}
        for section, part in self.parts.items():
            reading = self.spec(section).reading
            if reading is not None:
                out[section] = reading(part)
        return out

    def motor_truth(self) -> dict[str, float] | None:
        """The simulated motor's parameters (the truth a fit is scored against); None on a bench."""
        return self.world.motor.to_dict() if self.world is not None else None

    def safe_state(self) -> list[str]:
        """Hardware first: the parts that drive outputs (the drive chain: generator outputs off,
        voltages at rest), then every instrument's safe state. Never raises; returns the problems
        met (an instrument not answering)."""
        actions: list[tuple[str, Callable[[], object]]] = []
        for section, part in self.parts.items():
            safe = getattr(part, "safe_state", None)
            if not isinstance(part, Instrument) and callable(safe):
                actions.append((self.spec(section).role, safe))
        actions += [(n, i.safe_state) for n, i in self.instruments().items()]
        problems: list[str] = []
        log.info("safe state: %s", ", ".join(name for name, _ in actions))
        for name, action in actions:
            try:
                action()
            except Exception as exc:  # noqa: BLE001 - keep going: every output must go off
                problems.append(f"{name}: {exc}")
                log.warning("safe state: %s: %s", name, exc)
        return problems

    def close(self) -> None:
        log.info("closing %s", ", ".join(self.instruments()))
        for inst in self.instruments().values():
            try:
                inst.close()
            except Exception:  # noqa: BLE001
                pass
        close_hands(self.operator)

    def __enter__(self) -> Bench:
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.safe_state()
        finally:
            self.close()


# ----------------------------------------------------------------------------------------------
# building
# ----------------------------------------------------------------------------------------------

def build_world(config: BenchConfig, clock: Clock) -> SimWorld:
    """The shared simulated motor for a simulated bench (``[bench]`` motor, seed, steps per
    cycle; the parts' contributions, e.g. the amplifier model)."""
    from labrig.physics import load_motor
    from labrig.sim.world import SimWorld

    b = config.bench
    parts: WorldParts = {}
    for section in config.models:
        contribute = config.spec(section).world
        if contribute is not None:
            parts.update(contribute(config[section]))
    return SimWorld(load_motor(b["motor"]), clock=clock, seed=b["seed"],
                    steps_per_cycle=b["steps_per_cycle"], **parts)


def build_emulators(config: BenchConfig, world: SimWorld) -> Emulators:
    """Every endpoint's emulator, all reading and writing ``world``."""
    out = Emulators()
    for section in config.models:
        spec = config.spec(section)
        if spec.emulator is None:
            continue
        made = dict(spec.emulator(EmulatorContext(config[section], world, config)))
        want = [ep.name for ep in spec.endpoints]
        if sorted(made) != sorted(want):
            raise ValueError(f"instrument {spec.model!r}: its emulator factory made {sorted(made)}"
                             f", not one emulator per endpoint {want}")
        out.update((name, made[name]) for name in want)
    return out


#: bench time a simulated person takes per adjustment (s): "sim" on a virtual clock (in-process,
#: or a served world's own clock: it costs no wall time), "served" on a served bench on the wall
#: clock (where it only lets the served world's clock move on)
SECONDS_PER_TRY = {"sim": 2.0, "served": 0.02}


def operator_kind(config: BenchConfig, simulated: bool) -> str:
    """The operator ``[operator] kind`` asks for on this bench (``auto`` resolved), checked
    before anything is connected: ``ValueError`` naming the key and the kinds when the bench
    cannot give it (a simulated person needs a simulated bench or a served one's control port)."""
    from labrig.bench.config import OPERATOR_KINDS

    op = config.operator
    kind, control = op["kind"], op["control"]
    where = f"bench file {config.source}: [operator]"
    hands = simulated or bool(control)
    if kind == "auto":
        return "terminal" if not hands else ("simulated" if simulated else "served")
    if kind == "served" and not simulated and not control:
        raise ValueError(f"{where} kind = 'served' needs [operator] control, the control port "
                         f"of a bench served by `labrig sim serve --write-bench` (kinds: "
                         f"{list(OPERATOR_KINDS)})")
    if kind != "terminal" and not hands:
        raise ValueError(f"{where} kind = {kind!r} needs a simulated bench to act on: run with "
                         f"--sim, or give [operator] control (a served bench's control port); "
                         f"on a real bench use kind = 'terminal' (kinds: {list(OPERATOR_KINDS)})")
    return kind


def make_operator(config: BenchConfig, simulated: bool, clock: Clock,
                  world: SimWorld | None, served: ServedHands | None = None) -> Operator:
    """The operator of :func:`operator_kind`, acting on the bench's hands: the simulated world
    in-process, or the control port of a served bench (``[operator] control``, reached through
    ``served`` when given, else opened here; with ``--sim`` the in-process world replaces it, as
    it replaces every served instrument)."""
    op = config.operator
    kind = operator_kind(config, simulated)
    hands: Hands | None = world
    if not simulated and op["control"]:
        hands = served if served is not None else served_hands(
            op["control"], op["control_timeout_s"], f"bench file {config.source}: [operator]")
    if kind == "terminal":
        return TerminalOperator(hands=hands)
    rng = world.rng if world is not None else np.random.default_rng(config.bench["seed"])
    assert hands is not None   # operator_kind: a simulated person has the world or a control port
    return SimulatedOperator(hands, clock, rng, setting_error_n=op["setting_error_n"],
                             seconds_per_try=SECONDS_PER_TRY["sim" if clock.virtual else "served"])


def clock_kind(config: BenchConfig, simulated: bool) -> str:
    """What the protocols wait on: ``"virtual"`` (in-process simulation), ``"wall"`` or
    ``"served"`` (``[bench] clock``), checked before anything is connected: ``ValueError``
    naming the key when a served clock has no control port to be reached on."""
    from labrig.clock import CLOCK_KINDS

    if simulated:
        return "virtual"
    kind = config.bench["clock"]
    if kind == "served" and not config.operator["control"]:
        raise ValueError(f"bench file {config.source}: [bench] clock = 'served' needs "
                         f"[operator] control, the control port of a world served by `labrig "
                         f"sim serve --clock served`; a real bench runs on clock = 'wall' "
                         f"(kinds: {list(CLOCK_KINDS)})")
    return kind


def bench_clock(config: BenchConfig, hands: ServedHands | None) -> Clock:
    """The clock of a (real or served) bench: the wall clock, or with ``[bench] clock =
    "served"`` the served world's over ``hands`` (its control port). On a served bench the
    file's clock must be the one the world keeps (``CLOCK?``): ``ConnectionError`` naming
    ``[bench] clock`` otherwise (a wall-clock campaign on a world that waits for ``WAIT``
    would see a frozen motor; a served clock cannot move a world on the wall clock)."""
    kind = config.bench["clock"]
    if hands is not None:
        try:
            served = hands.clock_kind()
        except ValueError:   # a control port without a clock: a world on the wall clock
            served = "wall"
        if served != kind:
            raise ConnectionError(
                f"bench file {config.source}: [bench] clock = {kind!r}, but the world served at "
                f"[operator] control = {hands.transport.resource!r} runs on the "
                f"{'wall clock' if served == 'wall' else 'served clock'}: set [bench] clock = "
                f"{served!r} (or serve it with `labrig sim serve --clock {kind}`)")
        if kind == "served":
            return ServedClock(hands.ask)
    return RealClock()


def close_hands(operator: Operator) -> None:
    """Close the served control port an operator holds (if any)."""
    hands = getattr(operator, "hands", None)
    if isinstance(hands, ServedHands):
        try:
            hands.close()
        except Exception:  # noqa: BLE001
            pass


def served_hands(resource: str, timeout_s: float, where: str) -> ServedHands:
    """The served bench's mechanics at ``resource`` (its control port), identified once."""
    from labrig.sim.hands import IDENTITY
    from labrig.transport.visa import VisaTransport

    try:
        transport = VisaTransport(resource, timeout_s=timeout_s, name=default_name("operator"))
    except Exception as exc:  # noqa: BLE001 - name the key
        raise ConnectionError(f"{where} control = {resource!r}: cannot reach the served "
                              f"bench's control port: {exc}") from exc
    hands = ServedHands(transport, "[operator] control")
    try:
        ident = hands.identify()
    except BaseException:
        transport.close()
        raise
    if ident != IDENTITY:
        transport.close()
        raise ConnectionError(f"{where} control = {resource!r} answers *IDN? with {ident!r}, "
                              f"not a served bench's control port ({IDENTITY!r})")
    return hands


def _open(section: str, key: str, make: Callable[[], Transport]) -> Transport:
    try:
        t = make()
    except Exception as exc:  # noqa: BLE001 - name the instrument and where it was looked for
        raise ConnectionError(f"bench: cannot reach [{section}] {key}: {exc}") from exc
    log.info("[%s] %s: opened %r", section, t.name, t)
    return t


def connect(config: BenchConfig | str | Path | None = None, *, sim: bool | None = None,
            seed: int | None = None) -> Bench:
    """Connect every instrument of a bench file (default: the embedded simulated bench).

    ``sim=True`` replaces every instrument by its emulator, whatever the resources say;
    ``sim=None`` simulates when every resource is ``"sim"``. ``seed`` overrides the file's.
    Use as ``with connect(...) as bench:`` to leave it safe and closed.
    """
    if not isinstance(config, BenchConfig):
        config = load_bench(config)
    if seed is not None:
        from labrig.bench.config import CORE_SCHEMA

        checked = CORE_SCHEMA["bench"]["seed"].check(seed, "--seed")
        sections = {k: dict(v) for k, v in config.sections.items()}
        sections["bench"]["seed"] = checked
        config = dataclasses.replace(config, sections=sections)
    simulated = config.all_simulated if sim is None else sim
    log.info("connecting bench %s (%s)", config.source, "simulated" if simulated else "hardware")
    if not simulated:
        mixed = [f"[{s}] {k}" for s, k, value in config.resources() if value == "sim"]
        if mixed:
            raise ValueError(f"bench file {config.source}: {mixed} say 'sim' on a real bench; "
                             "give every instrument's resource, or run with --sim")
    operator_kind(config, simulated)  # a bench that cannot give this operator: refused first
    clock_kind(config, simulated)     # nor a served clock without its control port
    chosen = {s: config.spec(s) for s in config.models}
    order = registry.build_order(chosen)
    world = emulators = None
    transports: dict[str, Transport] = {}
    if simulated:
        clock: Clock = VirtualClock()
        world = build_world(config, clock)
        emulators = build_emulators(config, world)
        transports = {n: LoopbackTransport(e, name=default_name(n)) for n, e in emulators.items()}
    else:
        clock = RealClock()   # replaced by bench_clock below, once the control port answers
        try:
            for s in order:
                for ep in chosen[s].endpoints:
                    transports[ep.name] = _open(s, ep.resource_key,
                                                functools.partial(ep.open, config[s]))
        except BaseException:
            for t in transports.values():
                t.close()
            raise
    served: ServedHands | None = None
    try:
        op = config.operator
        if not simulated and op["control"]:
            served = served_hands(op["control"], op["control_timeout_s"],
                                  f"bench file {config.source}: [operator]")
        if not simulated:
            clock = bench_clock(config, served)
        operator = make_operator(config, simulated, clock, world, served)
    except BaseException:
        for t in transports.values():
            t.close()
        if served is not None:
            served.close()
        raise
    parts: dict[str, object] = {}
    try:
        for s in order:
            spec = chosen[s]
            ctx = DriverContext(config[s], {ep.name: transports[ep.name] for ep in spec.endpoints},
                                {r: parts[r] for r in spec.requires}, config)
            part = spec.driver(ctx)
            interface = ROLE_INTERFACES.get(spec.role)
            if interface is not None and not isinstance(part, interface):
                raise TypeError(f"[{s}] model {spec.model!r} built a {type(part).__name__}, "
                                f"which does not provide labrig.roles.{interface.__name__} (role "
                                f"{spec.role!r})")
            parts[s] = part
    except BaseException:
        for t in transports.values():
            t.close()
        close_hands(operator)
        raise
    bench = Bench(config, "sim" if simulated else "bench", clock, operator,
                  {s: parts[s] for s in chosen}, world, emulators)
    log.info("connect hygiene: %s", ", ".join(bench.instruments()))
    where = {ep.name: f"[{s}] {ep.resource_key} = {config[s][ep.resource_key]!r}"
             for s in chosen for ep in chosen[s].endpoints}
    problems = [f"{where.get(name, name)}: {problem.partition(': ')[2]}"
                for name, inst in bench.instruments().items()
                for problem in connect_instruments({name: inst})]
    problems = problems or bench.safe_state()  # clean, then safe
    if problems:
        bench.close()
        raise ConnectionError("bench: instruments not answering: " + "; ".join(problems))
    try:
        for s in order:
            prepare = chosen[s].prepare
            if prepare is not None:
                prepare(parts[s])
    except BaseException:
        bench.safe_state()
        bench.close()
        raise
    log.info("bench connected: %s", ", ".join(f"[{s}] {m}" for s, m in config.models.items()))
    return bench
