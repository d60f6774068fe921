"""Bench files: which instruments a bench has, where they are, and the passive parts' data.

A bench file is TOML (``data/benches/sim.toml`` is the embedded default, everything emulated;
``example-lab.toml`` shows a real bench). ``[bench]`` and ``[operator]`` are declared in
:data:`CORE_SCHEMA`; every other section belongs to an instrument model of the registry
(:mod:`labrig.bench.registry`), which declares its keys beside its driver; ``model = "..."``
in a section selects one (default: the section's first model). An unknown section or key, a
missing instrument, a wrong type, a value out of range or sections that contradict each other
raise ``ValueError`` naming the file, the section and the key. A resource ``"sim"`` means that
instrument's emulator. A relative motor path in ``[bench] motor`` is relative to the bench
file's folder.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping, TypedDict, cast

from labrig.bench import registry
from labrig.bench.registry import REQUIRED, BenchValue, Key, SectionValues
from labrig.clock import CLOCK_KINDS

__all__ = ["REQUIRED", "CORE_SCHEMA", "BenchSection", "OperatorSection", "BenchConfig",
           "default_bench_path", "load_bench",
           "parse_bench", "schema", "section_defaults"]

NUMBER = (int, float)
#: largest ``[bench] seed`` (one 32-bit word)
MAX_SEED = 2**32 - 1
#: largest ``[bench] steps_per_cycle`` (also the sweep spec's limit)
MAX_STEPS_PER_CYCLE = 100_000
#: the values of ``[operator] kind``
OPERATOR_KINDS = ("auto", "terminal", "simulated", "served")

#: the sections that are not instruments: section -> key -> Key
CORE_SCHEMA: dict[str, dict[str, Key]] = {
    "bench": {
        "name": Key(str, "bench", "human name of the bench"),
        "motor": Key(str, "paper", "simulation: motor preset or TOML path (relative to the "
                     "bench file's folder)"),
        # numpy's generators take any non-negative int; 2**32 - 1 keeps it one 32-bit word
        "seed": Key(int, 0, "simulation: noise seed", lo=0, hi=MAX_SEED),
        # 400 resolves the stick-slip cycle (docs/physics.md); 100000 is 250 times finer and
        # still ~1 s of simulation per cycle: beyond it a run only hangs
        "steps_per_cycle": Key(int, 400, "simulation: time steps per drive cycle", lo=1,
                               hi=MAX_STEPS_PER_CYCLE),
        "clock": Key(str, "wall", "what the protocols wait on: 'wall' (the wall clock), "
                     "'served' (the own clock of a world served by `labrig sim serve --clock "
                     "served`, over [operator] control)", choices=CLOCK_KINDS),
    },
    "operator": {
        "kind": Key(str, "auto", "who does the manual steps: 'terminal' (a person prompted at "
                    "the terminal), 'simulated' (a simulated person on a simulated bench), "
                    "'served' (a simulated person on the served bench of [operator] control), "
                    "'auto' (simulated on a simulated bench, served with [operator] control, "
                    "terminal otherwise)", choices=OPERATOR_KINDS),
        "control": Key(str, "", "the control port of a bench served by `labrig sim serve` "
                       "(preload screw, load weights; a VISA TCPIP SOCKET resource); '' for none"),
        "control_timeout_s": Key(NUMBER, 2.0, "I/O timeout of the control port", "s", lo=0.01,
                                 hi=600.0),
        # a hand adjustment off by more than 10 N misses every preload a protocol allows
        # (at most 20 N) by more than half
        "setting_error_n": Key(NUMBER, 0.05, "simulation: 1-sigma error of one adjustment",
                               "N", lo=0, hi=10.0),
    },
}
_FIRST, _LAST = ("bench",), ("operator",)


class BenchSection(TypedDict):
    """``[bench]`` parsed (:data:`CORE_SCHEMA`)."""

    name: str
    motor: str
    seed: int
    steps_per_cycle: int
    clock: str


class OperatorSection(TypedDict):
    """``[operator]`` parsed (:data:`CORE_SCHEMA`); times in s, forces in N."""

    kind: str
    control: str
    control_timeout_s: float
    setting_error_n: float


@dataclass(frozen=True)
class BenchConfig:
    """A parsed bench file: ``sections[section][key]`` with defaults filled in, the model each
    instrument section selected (``models[section]``), the text and where it came from."""

    sections: dict[str, dict[str, BenchValue]]
    text: str
    source: str
    models: dict[str, str] = field(default_factory=dict)

    def __getitem__(self, section: str) -> dict[str, BenchValue]:
        return self.sections[section]

    @property
    def bench(self) -> BenchSection:
        """``[bench]``, typed (its keys and types are :data:`CORE_SCHEMA`'s, checked)."""
        return cast(BenchSection, self.sections["bench"])

    @property
    def operator(self) -> OperatorSection:
        """``[operator]``, typed (its keys and types are :data:`CORE_SCHEMA`'s, checked)."""
        return cast(OperatorSection, self.sections["operator"])

    def spec(self, section: str) -> registry.InstrumentSpec:
        """The registered model of an instrument section."""
        return registry.spec(section, self.models.get(section))

    def resources(self) -> list[tuple[str, str, str]]:
        """``(section, key, resource)`` of every endpoint of every instrument."""
        return [(s, ep.resource_key, str(self.sections[s][ep.resource_key]))
                for s in self.models for ep in self.spec(s).endpoints]

    @property
    def all_simulated(self) -> bool:
        """True when every instrument's resource is ``"sim"``."""
        return all(value == "sim" for _, _, value in self.resources())


def schema(section: str, model: str | None = None) -> dict[str, Key]:
    """The keys of a section (of ``model``, default the section's default model)."""
    if section in CORE_SCHEMA:
        return dict(CORE_SCHEMA[section])
    return dict(registry.spec(section, model).keys)


def section_defaults(section: str, model: str | None = None) -> dict[str, Any]:
    """The defaults of a section's keys (REQUIRED keys left out): the one place they are written.

    Values are :data:`BenchValue`\\ s (typed ``Any`` for the fit's dataclass defaults; typed
    reads: :func:`labrig.bench.registry.number` and its siblings)."""
    return {k: v for k, key in schema(section, model).items()
            if (v := key.default_value) is not None}


def default_bench_path() -> Path:
    """The embedded default bench file (everything emulated)."""
    return Path(str(resources.files("labrig.data") / "benches" / "sim.toml"))


def load_bench(path: str | Path | None = None) -> BenchConfig:
    """Read and validate a bench file (default: the embedded ``sim.toml``)."""
    p = Path(path) if path is not None else default_bench_path()
    if not p.is_file():
        raise FileNotFoundError(f"bench file {p} does not exist")
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"bench file {p} is not UTF-8 text: a TOML file is expected") from None
    return parse_bench(text, str(p), base_dir=p.parent)


def parse_bench(text: str, source: str = "<bench>", *,
                base_dir: str | Path | None = None) -> BenchConfig:
    """Validate bench-file text against the core schema and the registered instruments.

    ``base_dir``: the folder a relative ``[bench] motor`` path is taken from (default: as given).
    """
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"bench file {source}: not valid TOML: {exc}") from None
    instrument_sections = registry.sections()
    order = [*_FIRST, *instrument_sections, *_LAST]
    unknown = sorted(set(raw) - set(order))
    if unknown:
        raise ValueError(f"bench file {source}: unknown section(s) {unknown}; "
                         f"allowed: {sorted(order)}")
    missing = [s for s in registry.required_sections() if s not in raw]
    if missing:
        raise ValueError(f"bench file {source}: missing instrument section(s) {missing}")
    sections: dict[str, dict[str, BenchValue]] = {}
    models: dict[str, str] = {}
    for name in order:
        if name not in CORE_SCHEMA and name not in raw:
            continue  # an optional instrument this bench does not have
        given = dict(raw.get(name, {})) if isinstance(raw.get(name, {}), dict) else None
        if given is None:
            raise ValueError(f"bench file {source}: [{name}] must be a table")
        if name in CORE_SCHEMA:
            keys = CORE_SCHEMA[name]
            allowed = sorted(keys)
        else:
            model = given.pop("model", None)
            if model is not None and not isinstance(model, str):
                raise ValueError(f"bench file {source}: [{name}] model = {model!r} must be a "
                                 f"string")
            try:
                chosen = registry.spec(name, model)
            except ValueError as exc:
                raise ValueError(f"bench file {source}: {exc}") from None
            models[name] = chosen.model
            keys = dict(chosen.keys)
            allowed = sorted([*keys, "model"])
        bad = sorted(set(given) - set(keys))
        if bad:
            raise ValueError(f"bench file {source}: unknown key(s) {bad} in [{name}]; "
                             f"allowed: {allowed}")
        values: dict[str, BenchValue] = {}
        for key, decl in keys.items():
            if key in given:
                values[key] = decl.check(given[key], f"bench file {source}: [{name}] {key}")
            elif (default := decl.default_value) is None:
                raise ValueError(f"bench file {source}: [{name}] is missing {key!r} "
                                 f"({decl.doc})")
            else:
                values[key] = default
        sections[name] = values
    motor = str(sections["bench"]["motor"])
    if base_dir is not None and _is_path(motor) and not Path(motor).is_absolute():
        sections["bench"]["motor"] = str(Path(base_dir) / motor)
    problems = _cross_check(sections, models)
    if problems:
        raise ValueError(f"bench file {source}: " + "; ".join(problems))
    return BenchConfig(sections, text, source, models)


def _is_path(motor: str) -> bool:
    return motor.endswith(".toml") or "/" in motor or "\\" in motor


def _cross_check(sections: Mapping[str, SectionValues], models: Mapping[str, str]) -> list[str]:
    problems: list[str] = []
    for section, model in models.items():
        spec = registry.spec(section, model)
        missing = [r for r in spec.requires if r not in sections]
        if missing:
            problems.append(f"[{section}] model {model!r} needs section(s) {missing}")
        elif spec.check is not None:
            problems.extend(spec.check(sections[section], sections))
    return problems
