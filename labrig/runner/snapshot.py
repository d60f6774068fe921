"""Taking a run's settings snapshot from a connected bench (stored by
:mod:`labrig.store.snapshot`).

The engine takes it once per session, when the session's first point has been measured and
before that point is recorded: the instruments then hold what the protocol set for the run
(Bluesky reads a device's configuration for its first event the same way). Every remote
instrument's declared settings are read back (:meth:`labrig.instrument.Instrument.read_settings`)
with its bench section, model, identity and resource. Nothing here raises an ``Exception``: a
setting that cannot be read is stored as its error text, and the run goes on.
"""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

from labrig.store.provenance import utc_now_iso

if TYPE_CHECKING:  # pragma: no cover
    from labrig.roles import RunBench
    from labrig.store.snapshot import InstrumentSettings, SettingsSnapshot

__all__ = ["take_snapshot"]

log = logging.getLogger("labrig.run")


def _where(bench: RunBench) -> dict[str, tuple[str, str]]:
    """Endpoint name -> (bench-file section, model) from the bench's config (a
    :class:`labrig.bench.config.BenchConfig`: its ``models`` and ``spec``)."""
    config = getattr(bench, "config")
    out = {}
    for section, model in config.models.items():
        for ep in config.spec(section).endpoints:
            out[ep.name] = (section, model)
    return out


def take_snapshot(bench: RunBench, point: int) -> SettingsSnapshot:
    """The settings of every instrument of ``bench`` now, for the session whose first point is
    ``point``: ``{point, taken_utc, bench_time_s, read_s, instruments: {name: {section, model,
    instrument, identity, resource, settings}}}`` (``error`` if the bench could not be asked:
    a bench without ``instruments()``, as :class:`labrig.bench.Bench` has, gets none)."""
    started = time.monotonic()
    snap: SettingsSnapshot = {"point": int(point), "taken_utc": utc_now_iso()}
    try:
        snap["bench_time_s"] = float(bench.clock.now_s())
    except Exception:  # noqa: BLE001 - a bench without a clock still gets its snapshot
        snap["bench_time_s"] = None
    try:
        instruments = dict(getattr(bench, "instruments")())
    except Exception as exc:  # noqa: BLE001 - never abort a run for its snapshot
        return {**snap, "instruments": {}, "error": f"instruments not listed: {exc}"}
    try:
        where = _where(bench)
    except Exception:  # noqa: BLE001
        where = {}
    try:
        identities = dict(bench.identities())
    except Exception:  # noqa: BLE001
        identities = {}
    out: dict[str, InstrumentSettings] = {}
    for name, inst in instruments.items():
        section, model = where.get(name, ("", ""))
        transport = getattr(inst, "transport", None)
        entry: InstrumentSettings = {
            "section": section, "model": model,
            "instrument": str(getattr(inst, "model", type(inst).__name__)),
            "identity": str(identities.get(name, "")),
            "resource": str(getattr(transport, "resource", "")),
        }
        read = getattr(inst, "read_settings", None)
        try:
            entry["settings"] = dict(read()) if callable(read) else {}
        except Exception as exc:  # noqa: BLE001 - read_settings does not raise; a driver may
            entry["settings"] = {}
            entry["error"] = f"settings not read: {exc}"
        out[name] = entry
    snap["instruments"] = out
    snap["read_s"] = round(time.monotonic() - started, 6)   # wall time of the read-back
    settings = [i for e in out.values() for i in e.get("settings", {}).values()]
    failed = sum("error" in i for i in settings)
    log.info("settings snapshot at point %d: %d settings of %d instruments read back in %.3f s "
             "(%d not read)", point, len(settings), len(out), snap["read_s"], failed)
    return snap
