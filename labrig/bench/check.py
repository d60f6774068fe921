"""``labrig bench check`` in one pass: every instrument of a bench file tried, one result each.

:func:`check_bench` opens each section's transports, builds its driver, runs the connect hygiene
and asks its identity and a live reading, section by section in build order; a fault is kept
with the section (naming the bench-file key and resource it came from) and the next section is
tried. A section whose required section failed is reported as not tried. The served bench's
control port (``[operator] control``) is checked too. Everything opened is left in its safe
state and closed.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
from dataclasses import dataclass

from labrig.bench import registry
from labrig.bench.config import BenchConfig, load_bench
from labrig.bench.registry import DriverContext
from labrig.instrument import Instrument
from labrig.transport import LoopbackTransport, Transport, default_name

__all__ = ["CheckResult", "check_bench", "fault_text"]

log = logging.getLogger("labrig.bench")


@dataclass(frozen=True)
class CheckResult:
    """One section of a bench check: ``section``, ``model``, ``resource`` (``key = value`` of each
    endpoint, ``"-"`` for a passive part), ``ok``, ``identity`` (and ``reading``) when it
    answered, else ``error`` naming the section and key."""

    section: str
    model: str
    resource: str
    ok: bool
    identity: str = ""
    reading: str = ""
    error: str = ""

    def as_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)


def fault_text(exc: BaseException) -> str:
    """One line for an exception (its message, else its type)."""
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def _resource_text(config: BenchConfig, section: str) -> str:
    eps = config.spec(section).endpoints
    if not eps:
        return "-"
    return " ".join(f"{ep.resource_key}={config[section][ep.resource_key]}" for ep in eps)


def check_bench(config: BenchConfig | str | None = None, *, sim: bool | None = None
                ) -> tuple[BenchConfig, str, list[CheckResult]]:
    """Try every instrument of ``config`` (a bench file or its path; ``sim`` as in
    :func:`labrig.bench.connect`). Returns the config, the mode (``sim``/``bench``) and one
    :class:`CheckResult` per section (then one for ``[operator] control`` if set)."""
    from labrig.bench.bench import (build_emulators, build_world, clock_kind,
                                    operator_kind)
    from labrig.clock import VirtualClock

    if not isinstance(config, BenchConfig):
        config = load_bench(config)
    simulated = config.all_simulated if sim is None else sim
    chosen = {s: config.spec(s) for s in config.models}
    order = registry.build_order(chosen)
    emulators = None
    if simulated:
        emulators = build_emulators(config, build_world(config, VirtualClock()))
    parts: dict[str, object] = {}
    results: dict[str, CheckResult] = {}
    transports: list[Transport] = []
    instruments: list[Instrument] = []
    try:
        for s in order:
            spec = chosen[s]
            resource = _resource_text(config, s)
            failed = [r for r in spec.requires if r not in parts]
            if failed:
                results[s] = CheckResult(s, spec.model, resource, False, error=(
                    f"[{s}] not tried: it needs [{', '.join(failed)}], which failed"))
                continue
            where = {ep.name: f"[{s}] {ep.resource_key} = {config[s][ep.resource_key]!r}"
                     for ep in spec.endpoints}
            stage = ", ".join(where.values()) or f"[{s}]"
            opened: dict[str, Transport] = {}
            faults: list[str] = []
            for ep in spec.endpoints:  # every endpoint tried, each fault named by its key
                try:
                    if emulators is not None:
                        t: Transport = LoopbackTransport(emulators[ep.name],
                                                         name=default_name(ep.name))
                    else:
                        t = functools.partial(ep.open, config[s])()
                except Exception as exc:  # noqa: BLE001
                    faults.append(f"cannot reach {where[ep.name]}: {fault_text(exc)}")
                    log.warning("[%s] %s: cannot reach: %s", s, ep.resource_key, exc)
                    continue
                log.info("[%s] %s: opened %r", s, t.name, t)
                opened[ep.name] = t
                transports.append(t)
            if faults:
                results[s] = CheckResult(s, spec.model, resource, False, error="; ".join(faults))
                continue
            try:
                stage = ", ".join(where.values()) or f"[{s}]"
                ctx = DriverContext(config[s], opened, {r: parts[r] for r in spec.requires},
                                    config)
                part = spec.driver(ctx)
                idents: list[str] = []
                for name, inst in spec.part_instruments(part).items():
                    stage = where.get(name, stage)
                    instruments.append(inst)
                    inst.connect()
                    inst.safe_state()
                    idents.append(inst.identify())
                stage = ", ".join(where.values()) or f"[{s}]"
                if spec.describe is not None and not idents:
                    idents.append(spec.describe(part))
                if not idents:
                    idents.append("passive part (nothing to ask)")
                reading = spec.reading(part) if spec.reading is not None else ""
                parts[s] = part
                results[s] = CheckResult(s, spec.model, resource, True, "; ".join(idents),
                                         reading)
            except Exception as exc:  # noqa: BLE001 - report it, try the next instrument
                results[s] = CheckResult(s, spec.model, resource, False,
                                         error=f"{stage}: {fault_text(exc)}")
            log.info("[%s] %s: %s", s, spec.model, "answered" if results[s].ok
                     else results[s].error)
        out = [results[s] for s in config.models]
        control = config.operator["control"]
        try:
            operator_kind(config, simulated)
            clock_kind(config, simulated)
        except ValueError as exc:
            out.append(CheckResult("operator", f"kind {config.operator['kind']}",
                                   f"control={control or '-'}", False, error=fault_text(exc)))
        else:
            if control and not simulated:
                out.append(_check_control(config, control))
        return config, "sim" if simulated else "bench", out
    finally:
        for inst in instruments:
            try:
                inst.safe_state()
            except Exception:  # noqa: BLE001 - best effort: every output off
                pass
        for t in transports:
            try:
                t.close()
            except Exception:  # noqa: BLE001
                pass


def _check_control(config: BenchConfig, control: str) -> CheckResult:
    from labrig.bench.bench import bench_clock, served_hands

    try:
        hands = served_hands(control, config.operator["control_timeout_s"], "[operator]")
    except Exception as exc:  # noqa: BLE001
        text = fault_text(exc)
        if not text.startswith("[operator]"):
            text = f"[operator] control = {control!r}: {text}"
        return CheckResult("operator", "served bench mechanics", f"control={control}", False,
                           error=text)
    try:
        ident = hands.identify()
        reading = f"preload {hands.preload_n:.3f} N, load {hands.load_n:.3f} N"
        try:   # the bench file's [bench] clock must be the one the served world keeps
            bench_clock(config, hands)
        except ConnectionError as exc:
            return CheckResult("operator", "served bench mechanics", f"control={control}",
                               False, error=fault_text(exc))
        reading += f", clock {config['bench']['clock']}"
    finally:
        hands.close()
    return CheckResult("operator", "served bench mechanics", f"control={control}", True,
                       ident, reading)
