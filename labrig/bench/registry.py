"""The instrument registry: every instrument model a bench file may name, with its schema.

Each instrument module registers itself with one call at its bottom::

    register(InstrumentSpec(model="keysight_33522b", section="generator",
                            role="function_generator", title="Keysight 33522B", keys={...},
                            endpoints=(Endpoint("generator", "visa", "resource"),),
                            driver=..., emulator=...))

A spec says which bench-file ``[section]`` the model fills (``model = "..."`` in that section
selects it; the first model registered for a section is its default), the section's keys (type,
default, unit, range: the schema lives beside the driver), how the model is reached (its
:class:`Endpoint`\\ s: ``"visa"`` or ``"serial"``, none for passive parts), and factories for the
driver and the emulators. The bench (:mod:`labrig.bench.bench`), the bench-file loader
(:mod:`labrig.bench.config`), ``labrig bench check`` and ``labrig sim serve`` loop over
:func:`sections`; none of them names an instrument.

Built-in instruments are the modules of :data:`BUILTIN_MODULES`; other packages add theirs
through the entry-point group ``labrig.instruments`` (an entry point naming a module that calls
:func:`register`, or an :class:`InstrumentSpec`, or a callable returning one or several).
"""

from __future__ import annotations

import importlib
import math
import warnings
from dataclasses import dataclass, field
from importlib import metadata
from typing import TYPE_CHECKING, Callable, Generic, Iterable, Mapping, Protocol, TypedDict, TypeVar

if TYPE_CHECKING:  # pragma: no cover
    from labrig.emulator import Emulator
    from labrig.instrument import Instrument
    from labrig.physics.amplifier import AmplifierSpec
    from labrig.sim.interface import World
    from labrig.transport import Transport

__all__ = ["REQUIRED", "BenchValue", "SectionValues", "WorldParts", "number", "integer", "text",
           "numbers", "Key", "Endpoint",
           "DriverContext", "EmulatorContext", "InstrumentSpec",
           "register", "unregister", "sections", "models", "spec",
           "BUILTIN_MODULES", "ENTRY_POINT_GROUP", "PROTOCOL_ROLES", "required_sections",
           "MAX_BAUD", "MAX_TIMEOUT_S", "MAX_V"]

class _Required:
    """The type of :data:`REQUIRED`."""

    def __repr__(self) -> str:
        return "REQUIRED"


#: marks a key that a bench file must give
REQUIRED = _Required()

#: a bench-file value as its :class:`Key` accepted it (a number key's value is a float)
BenchValue = str | int | float | bool
#: one parsed bench-file section: key -> value, defaults filled in
SectionValues = Mapping[str, BenchValue]


def number(values: SectionValues, key: str) -> float:
    """``values[key]`` of a number key (``TypeError`` for a string or a boolean: a schema
    that does not declare ``key`` a number)."""
    v = values[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TypeError(f"bench-file key {key!r} = {v!r} is not a number")
    return float(v)


def integer(values: SectionValues, key: str) -> int:
    """``values[key]`` of an ``int`` key (``TypeError`` for any other value)."""
    v = values[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise TypeError(f"bench-file key {key!r} = {v!r} is not an integer")
    return v


def text(values: SectionValues, key: str) -> str:
    """``values[key]`` of a ``str`` key (``TypeError`` for any other value)."""
    v = values[key]
    if not isinstance(v, str):
        raise TypeError(f"bench-file key {key!r} = {v!r} is not a string")
    return v


def numbers(values: SectionValues) -> dict[str, float]:
    """A section of number keys only, as floats (the keyword arguments of a settings class)."""
    return {k: number(values, k) for k in values}

#: the modules of labrig's own instruments, in bench-file section order
BUILTIN_MODULES = ("labrig.instruments.keysight_33500b", "labrig.instruments.hv_amplifier",
                   "labrig.instruments.vibrometer", "labrig.instruments.mark10_indicator",
                   "labrig.instruments.usdigital_qsb", "labrig.instruments.rigol_dg1000z")
ENTRY_POINT_GROUP = "labrig.instruments"
#: what a protocol sees of a bench (labrig.roles.ProtocolBench attribute -> role); the sections
#: that fill these roles (and the sections they require) must be in every bench file
PROTOCOL_ROLES = {"drive": "drive", "encoder": "encoder", "load_cell": "force_sensor",
                  "vibrometer": "vibrometer"}
TRANSPORT_KINDS = ("visa", "serial")
#: physical ceilings shared by instrument keys: serial baud rate (USB-serial chips stop near
#: 12 Mbaud), I/O timeout (s; an hour without a reply is a dead instrument) and any stack,
#: amplifier or generator voltage (V; piezo stacks and HV amplifiers stay below 10 kV)
MAX_BAUD = 12_000_000
MAX_TIMEOUT_S = 3600.0
MAX_V = 10_000.0


@dataclass(frozen=True)
class Key:
    """One bench-file key: accepted ``type`` (a tuple for several), ``default`` (or
    :data:`REQUIRED`), meaning, unit, allowed range ``lo..hi`` (``lo_open``/``hi_open``: bound
    excluded) or ``choices``. A number is always finite (``inf`` and ``nan`` are refused
    whatever the range); a TOML boolean is never a number; an ``int`` key takes no float."""

    type: type | tuple[type, ...]
    default: BenchValue | _Required
    doc: str
    unit: str = ""
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[object, ...] = ()

    @property
    def required(self) -> bool:
        return self.default is REQUIRED

    @property
    def default_value(self) -> BenchValue | None:
        """The default, None for a REQUIRED key."""
        return None if isinstance(self.default, _Required) else self.default

    def check(self, value: object, where: str) -> BenchValue:
        """``value`` if allowed, else ``ValueError`` starting with ``where`` (file, section, key)."""
        meaning = self.doc
        types = self.type if isinstance(self.type, tuple) else (self.type,)
        if float in types and int not in types:
            types = (*types, int)  # TOML writes 2 for 2.0
        if isinstance(value, bool) and bool not in types or not isinstance(value, types) \
                or not isinstance(value, (str, int, float)):
            raise ValueError(f"{where} = {value!r} must be {_type_name(self.type)} ({meaning})")
        if self.choices and value not in self.choices:
            raise ValueError(f"{where} = {value!r} is not one of {list(self.choices)} ({meaning})")
        if isinstance(value, int) and float in types:
            value = float(value)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(value):  # no bench value is infinite or NaN, whatever its range
                raise ValueError(f"{where} = {value!r} must be a finite number in "
                                 f"{self.range_text()} ({meaning})")
            lo_ok = value > self.lo if self.lo_open else value >= self.lo
            hi_ok = value < self.hi if self.hi_open else value <= self.hi
            if math.isnan(value) or not (lo_ok and hi_ok):
                raise ValueError(f"{where} = {value!r} is outside the allowed range "
                                 f"{self.range_text()} ({meaning})")
        return value

    def range_text(self) -> str:
        lb = "(" if self.lo_open or self.lo == -math.inf else "["
        rb = ")" if self.hi_open or self.hi == math.inf else "]"
        unit = f" {self.unit}" if self.unit else ""
        return f"{lb}{_bound(self.lo)}, {_bound(self.hi)}{rb}{unit}"


def _bound(x: float) -> str:
    """A range bound as written: whole numbers below 1e15 in full (4294967295), else ``%g``."""
    return str(int(x)) if math.isfinite(x) and x == int(x) and abs(x) < 1e15 else f"{x:g}"


def _type_name(typ: type | tuple[type, ...]) -> str:
    if isinstance(typ, tuple):
        return "a number" if float in typ else " or ".join(t.__name__ for t in typ)
    return {str: "a string", int: "an integer", bool: "true or false"}.get(typ, typ.__name__)


@dataclass(frozen=True)
class Endpoint:
    """One connection of an instrument model: its ``name`` on the bench (identities, emulators,
    ``labrig sim serve``), transport ``kind`` (``"visa"``: SCPI over pyvisa, served on a TCP
    socket; ``"serial"``: pyserial, served on a pseudo-terminal) and the section keys holding the
    resource string (``"sim"``: the emulator), the baud rate (serial) and the I/O timeout (s)."""

    name: str
    kind: str
    resource_key: str
    baudrate_key: str | None = None
    timeout_key: str = "timeout_s"

    def __post_init__(self) -> None:
        if self.kind not in TRANSPORT_KINDS:
            raise ValueError(f"Endpoint {self.name!r}: kind = {self.kind!r} is not one of "
                             f"{list(TRANSPORT_KINDS)}")
        if self.kind == "serial" and self.baudrate_key is None:
            raise ValueError(f"Endpoint {self.name!r}: a serial endpoint needs a baudrate_key")

    @property
    def serve_kind(self) -> str:
        """How ``labrig sim serve`` offers it: ``"tcp"`` (VISA) or ``"pty"`` (serial)."""
        return "tcp" if self.kind == "visa" else "pty"

    def open(self, values: SectionValues) -> Transport:
        """The real transport to ``values[resource_key]``, named after the endpoint."""
        from labrig.transport import default_name

        timeout = number(values, self.timeout_key)
        name = default_name(self.name)   # the wire log's labrig.wire.<name>
        if self.kind == "visa":
            from labrig.transport.visa import VisaTransport

            return VisaTransport(text(values, self.resource_key), timeout_s=timeout, name=name)
        from labrig.transport.serial import SerialTransport

        assert self.baudrate_key is not None
        return SerialTransport(text(values, self.resource_key),
                               baudrate=integer(values, self.baudrate_key),
                               timeout_s=timeout, name=name)


class BenchSections(Protocol):
    """A parsed bench file as a factory sees it (:class:`labrig.bench.config.BenchConfig`):
    ``config[section][key]``, defaults filled in."""

    def __getitem__(self, section: str) -> SectionValues: ...


@dataclass(frozen=True)
class DriverContext:
    """What a driver factory gets: its section's ``values`` (defaults filled in), one connected
    transport per endpoint (``transports[endpoint.name]``), the parts already built for the
    sections it ``requires`` (``parts[section]``) and the whole bench ``config``."""

    values: SectionValues
    transports: Mapping[str, Transport]
    parts: Mapping[str, object]
    config: BenchSections


@dataclass(frozen=True)
class EmulatorContext:
    """What an emulator factory gets: its section's ``values``, the simulated ``world`` (typed
    :class:`labrig.sim.interface.World`) and the whole bench ``config``."""

    values: SectionValues
    world: World
    config: BenchSections


class WorldParts(TypedDict, total=False):
    """What parts give the simulated world (:class:`labrig.sim.world.SimWorld` keywords)."""

    amplifier: AmplifierSpec


#: the type of the part a spec's driver factory builds
P = TypeVar("P")


@dataclass(frozen=True)
class InstrumentSpec(Generic[P]):
    """Everything the bench needs of one instrument model (``P``: the part's type).

    - ``model``: the name a bench file selects it by (``[generator] model = "keysight_33522b"``).
    - ``section``, ``role``: the bench-file section it fills and the role its part plays
      (``"drive"``, ``"encoder"``, ``"force_sensor"``, ``"vibrometer"``: the interfaces of
      :mod:`labrig.roles`, or a role of one's own); every model of a section has the same role.
    - ``keys``: the section's schema (``model`` is implied).
    - ``endpoints``: how it is reached; empty for a passive part (no transport).
    - ``driver(ctx) -> part``: the connected object (a driver, or a composite of drivers).
    - ``emulator(ctx) -> {endpoint name: emulator}``: one emulator per endpoint, on the world.
    - ``requires``: sections whose parts the driver factory needs (built first).
    - ``instruments(part) -> {endpoint name: Instrument}``: the remote-controlled instruments
      in the part (default: the part itself on the single endpoint).
    - ``describe(part) -> str``: identity line of a passive part.
    - ``reading(part) -> str``: a short live reading for ``labrig bench check``.
    - ``prepare(part)``: called once every instrument is in its safe state (e.g. arm limits).
    - ``world(values) -> dict``: keyword arguments this part gives the simulated world.
    - ``check(values, sections) -> [problem, ...]``: cross-checks against other sections, each
      problem naming ``[section] key``.
    """

    model: str
    section: str
    role: str
    title: str
    keys: Mapping[str, Key]
    driver: Callable[[DriverContext], P]
    emulator: Callable[[EmulatorContext], Mapping[str, Emulator]] | None = None
    endpoints: tuple[Endpoint, ...] = ()
    requires: tuple[str, ...] = ()
    instruments: Callable[[P], Mapping[str, Instrument]] | None = None
    describe: Callable[[P], str] | None = None
    reading: Callable[[P], str] | None = None
    prepare: Callable[[P], None] | None = None
    world: Callable[[SectionValues], WorldParts] | None = None
    check: Callable[[SectionValues, Mapping[str, SectionValues]], list[str]] | None = None
    order: int = field(default=0, compare=False)

    def __post_init__(self) -> None:
        if "model" in self.keys:
            raise ValueError(f"instrument {self.model!r}: 'model' is not a key of its own")
        for ep in self.endpoints:
            missing = [k for k in (ep.resource_key, ep.baudrate_key, ep.timeout_key)
                       if k is not None and k not in self.keys]
            if missing:
                raise ValueError(f"instrument {self.model!r}: endpoint {ep.name!r} names keys "
                                 f"{missing} that are not in its keys")
        if self.endpoints and self.emulator is None:
            raise ValueError(f"instrument {self.model!r}: a remote instrument needs an emulator "
                             f"factory (the simulated bench must be able to stand in for it)")

    @property
    def transport(self) -> str:
        """``"visa"``, ``"serial"``, ``"visa+serial"`` (composite) or ``"none"`` (passive)."""
        kinds = sorted({ep.kind for ep in self.endpoints}, key=TRANSPORT_KINDS.index)
        return "+".join(kinds) or "none"

    def part_instruments(self, part: P) -> dict[str, Instrument]:
        from labrig.instrument import Instrument

        if self.instruments is not None:
            return dict(self.instruments(part))
        if len(self.endpoints) == 1:
            if not isinstance(part, Instrument):
                raise TypeError(f"instrument {self.model!r}: its part {part!r} is not an "
                                f"Instrument; a part of its own type needs instruments=")
            return {self.endpoints[0].name: part}
        return {}

    def defaults(self) -> dict[str, BenchValue]:
        """Keys with a default (REQUIRED keys left out)."""
        return {k: v for k, key in self.keys.items() if (v := key.default_value) is not None}


# -- the registry ----------------------------------------------------------------------------------

_SPECS: dict[tuple[str, str], InstrumentSpec] = {}   # (section, model) -> spec
_COUNTER = [0]
_LOADED = [False]


def _priority(spec: InstrumentSpec) -> int:
    """Built-ins in :data:`BUILTIN_MODULES` order, then the rest in registration order."""
    module = getattr(spec.driver, "__module__", "") or ""
    for i, name in enumerate(BUILTIN_MODULES):
        if module == name or module.startswith(name + "."):
            return i
    return len(BUILTIN_MODULES)


def register(spec: InstrumentSpec, *, replace: bool = False) -> InstrumentSpec:
    """Add ``spec`` to the registry (``ValueError`` if its section already has that model,
    unless ``replace``, or if its role differs from the section's)."""
    key = (spec.section, spec.model)
    if key in _SPECS and not replace:
        raise ValueError(f"instrument model {spec.model!r} is already registered for "
                         f"[{spec.section}]")
    for other in _SPECS.values():
        if other.section == spec.section and other.role != spec.role and other.model != spec.model:
            raise ValueError(f"instrument {spec.model!r}: [{spec.section}] holds role "
                             f"{other.role!r} (model {other.model!r}), not {spec.role!r}")
    _COUNTER[0] += 1
    object.__setattr__(spec, "order", _COUNTER[0])
    _SPECS[key] = spec
    return spec


def unregister(section: str, model: str) -> None:
    """Remove a model (tests)."""
    _SPECS.pop((section, model), None)


def load(*, force: bool = False) -> None:
    """Import the built-in instrument modules and the ``labrig.instruments`` entry points
    (once; ``force`` reloads the entry points, e.g. after installing a package)."""
    if _LOADED[0] and not force:
        return
    _LOADED[0] = True
    for name in BUILTIN_MODULES:
        importlib.import_module(name)
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        try:
            for s in _specs_from(ep.load(), ep.name):
                if (s.section, s.model) not in _SPECS:
                    register(s)
        except Exception as exc:  # noqa: BLE001 - a broken plug-in must not stop labrig
            warnings.warn(f"labrig: instrument entry point {ep.name!r} = {ep.value!r} (group "
                          f"{ENTRY_POINT_GROUP!r}) is skipped: {type(exc).__name__}: {exc}",
                          RuntimeWarning, stacklevel=2)


def _specs_from(obj: object, name: str) -> Iterable[InstrumentSpec]:
    if isinstance(obj, InstrumentSpec):
        return [obj]
    if isinstance(obj, type(importlib)):  # a module: importing it registered its specs
        return []
    if callable(obj):
        got = obj()
        if got is None:
            return []
        items = [got] if isinstance(got, InstrumentSpec) else list(got)
        if not all(isinstance(s, InstrumentSpec) for s in items):
            raise TypeError(f"entry point {name!r} returned {got!r}, not InstrumentSpec(s)")
        return items
    raise TypeError(f"entry point {name!r} is {obj!r}: expected a module, an InstrumentSpec "
                    f"or a callable returning them")


def _ordered() -> list[InstrumentSpec]:
    load()
    return sorted(_SPECS.values(), key=lambda s: (_priority(s), s.order))


def sections() -> list[str]:
    """Instrument sections in bench-file order (built-ins first)."""
    out: list[str] = []
    for s in _ordered():
        if s.section not in out:
            out.append(s.section)
    return out


def models(section: str) -> list[InstrumentSpec]:
    """The models registered for ``section``; the first is the default."""
    return [s for s in _ordered() if s.section == section]


def spec(section: str, model: str | None = None) -> InstrumentSpec:
    """The spec of ``model`` (default: the section's default model); ``ValueError`` listing the
    section's models otherwise."""
    found = models(section)
    if not found:
        raise ValueError(f"no instrument is registered for [{section}]; sections: {sections()}")
    if model is None:
        return found[0]
    for s in found:
        if s.model == model:
            return s
    raise ValueError(f"[{section}] model = {model!r} is not one of {[s.model for s in found]}")


def required_sections() -> list[str]:
    """Sections every bench file must have: those filling a protocol role, and what they
    require (any model's requirement counts)."""
    roles = set(PROTOCOL_ROLES.values())
    need = [s for s in sections() if models(s)[0].role in roles]
    i = 0
    while i < len(need):
        for m in models(need[i]):
            for r in m.requires:
                if r not in need:
                    need.append(r)
        i += 1
    return [s for s in sections() if s in need]


def build_order(chosen: Mapping[str, InstrumentSpec]) -> list[str]:
    """Sections of ``chosen`` so that every section comes after those it requires."""
    done: list[str] = []

    def visit(section: str, path: tuple[str, ...]) -> None:
        if section in done:
            return
        if section in path:
            raise ValueError(f"instrument sections require each other in a cycle: "
                             f"{' -> '.join(path + (section,))}")
        for r in chosen[section].requires:
            if r not in chosen:
                raise ValueError(f"[{section}] model {chosen[section].model!r} requires a "
                                 f"[{r}] section")
            visit(r, path + (section,))
        done.append(section)

    for section in chosen:
        visit(section, ())
    return done
