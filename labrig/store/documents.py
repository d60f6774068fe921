"""Runs as Bluesky event-model documents (start, descriptor, event, stop), live or from an
archive, so Bluesky callbacks (LiveTable, LivePlot, a Tiled or databroker writer) consume them.

>>> from bluesky.callbacks import LiveTable                                # doctest: +SKIP
>>> engine.subscribe(DocumentEmitter(LiveTable(["preload_n", "velocity_m_s"])))  # live
>>> with labrig.open_archive("x.h5") as a:                                 # from an archive
...     for name, doc in documents(a.run("run-0001")):
...         callback(name, doc)

Every document is built with ``event_model.compose_run`` (which validates it against
event-model's schemas). One ``primary`` stream; one event per point, its data the point's
columns (SI, ``units`` in the descriptor's data keys), its time the point's ``timestamp_s``.
An archived run's settings snapshot (:mod:`labrig.store.snapshot`) is the descriptor's
``configuration`` (one object per instrument, as Bluesky's ``read_configuration``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Mapping
from typing import TYPE_CHECKING, Literal, Protocol, SupportsFloat, TypedDict

from labrig.plotspec import PlotSpec, spec_for
from labrig.store import layout
from labrig.store.jsonattr import JSONScalar

if TYPE_CHECKING:
    from event_model import ComposeDescriptorBundle

    from labrig.store.run import Run
    from labrig.store.snapshot import SettingsSnapshot

Callback = Callable[[str, dict[str, object]], object]

class _EventStart(Protocol):
    @property
    def columns(self) -> Mapping[str, str]: ...

    @property
    def plot(self) -> PlotSpec | None: ...


class EngineEvent(Protocol):
    """What :class:`DocumentEmitter` reads of a run engine's event
    (:class:`labrig.runner.events.RunEvent`; also its ``snapshot`` and ``utc_s`` if it has
    them)."""

    @property
    def kind(self) -> str: ...

    @property
    def run(self) -> str: ...

    @property
    def protocol(self) -> str: ...

    @property
    def values(self) -> Mapping[str, float]: ...

    @property
    def status(self) -> str: ...

    @property
    def start(self) -> _EventStart | None: ...


#: labrig run status -> event-model stop ``exit_status``
EXIT_STATUS: dict[str, Literal["success", "abort", "fail"]] = {
    "complete": "success", "aborted": "abort", "failed": "fail", "incomplete": "fail"}


def _number(x: object) -> float | None:
    if not isinstance(x, (SupportsFloat, str)):
        return None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


class _Composer:
    """One run's documents, from its metadata, then point by point."""

    def __init__(self, protocol: str, run: str, columns: Mapping[str, str], *,
                 start_time: float, metadata: Mapping[str, object] | None = None,
                 plot: PlotSpec | None = None) -> None:
        import event_model

        cols = list(columns)
        spec = spec_for(plot, protocol, cols)
        md: dict[str, object] = {"plan_name": protocol, "plan_type": "labrig_protocol",
                              "plan_args": {}, "labrig_run": run,
                              "scan_id": int(run.rsplit("-", 1)[-1])
                              if run.rsplit("-", 1)[-1].isdigit() else 0,
                              **(metadata or {})}
        if spec is not None:
            md["hints"] = {"dimensions": [[[spec.x], "primary"]]}
            md["motors"] = [spec.x]
        self.columns = cols
        self.start_time = start_time
        self.bundle = event_model.compose_run(metadata=md, time=start_time)
        self.data_keys = {c: {"source": f"labrig:{run}/points/{c}", "dtype": "number",
                              "shape": [], "units": u} for c, u in columns.items()}
        self.hints = {"labrig": {"fields": [spec.y]}} if spec is not None else {}
        self.desc: ComposeDescriptorBundle | None = None

    def start(self) -> tuple[str, dict[str, object]]:
        return "start", dict(self.bundle.start_doc)

    def descriptor(self, configuration: Mapping[str, InstrumentConfiguration] | None = None
                   ) -> tuple[str, dict[str, object]]:
        """The ``primary`` descriptor, with the instruments' ``configuration`` if given
        (:func:`configuration`); composed once, before the first event."""
        extra: dict[str, object] = {}
        if configuration:
            extra = {"configuration": dict(configuration),
                     "object_keys": {k: list(v["data_keys"]) for k, v in configuration.items()}}
        self.desc = self.bundle.compose_descriptor(name="primary", data_keys=self.data_keys,
                                                   hints=self.hints, time=self.start_time,
                                                   **extra)
        return "descriptor", dict(self.desc.descriptor_doc)

    def event(self, values: Mapping[str, object], t: float) -> tuple[str, dict[str, object]]:
        data = {c: _number(values.get(c)) for c in self.columns}
        data = {c: (math.nan if v is None else v) for c, v in data.items()}
        if self.desc is None:
            raise RuntimeError("an event before the run's descriptor")
        doc = self.desc.compose_event(data=data, timestamps={c: t for c in self.columns},
                                      time=t)
        return "event", dict(doc)

    def stop(self, status: str, reason: str, t: float) -> tuple[str, dict[str, object]]:
        exit_status = EXIT_STATUS.get(status, "fail")
        doc = self.bundle.compose_stop(exit_status=exit_status,
                                       reason=reason, time=t)
        return "stop", dict(doc)


_DTYPES = ((bool, "boolean"), (int, "integer"), (float, "number"), (str, "string"))


class InstrumentConfiguration(TypedDict):
    """One instrument in a descriptor's ``configuration`` (event-model): setting key -> value,
    -> read time (Unix s), -> data key (dtype, units, source)."""

    data: dict[str, JSONScalar]
    timestamps: dict[str, float]
    data_keys: dict[str, dict[str, object]]


def configuration(run: str, snapshot: SettingsSnapshot | None
                  ) -> dict[str, InstrumentConfiguration]:
    """A settings snapshot as a descriptor's ``configuration``: per instrument ``data``,
    ``timestamps`` (when it was read) and ``data_keys`` (dtype, units, source); keys are the
    settings' names with ``[1].`` as ``1_`` (``ch1_frequency_hz``); a failed read is its error
    text."""
    if not snapshot:
        return {}
    from labrig.store.provenance import parse_iso

    taken = parse_iso(str(snapshot.get("taken_utc", "")))
    t = taken.timestamp() if taken is not None else time.time()
    out: dict[str, InstrumentConfiguration] = {}
    for inst, entry in (snapshot.get("instruments") or {}).items():
        data: dict[str, JSONScalar] = {}
        keys: dict[str, dict[str, object]] = {}
        for name, item in entry.get("settings", {}).items():
            key = name.replace("].", "_").replace("[", "").replace(".", "_")
            value = item.get("value") if "error" not in item else f"error: {item['error']}"
            dtype = next((d for typ, d in _DTYPES if isinstance(value, typ)), "string")
            data[key] = value if dtype != "string" else str(value)
            keys[key] = {"source": f"labrig:{run}/{layout.SETTINGS_SNAPSHOT}/{inst}/{name}",
                         "dtype": dtype, "shape": [], "units": item.get("unit", ""),
                         "object_name": inst}
        out[inst] = {"data": data, "timestamps": {k: t for k in data}, "data_keys": keys}
    return out


def documents(run: Run, metadata: Mapping[str, object] | None = None
              ) -> Iterator[tuple[str, dict[str, object]]]:
    """The documents of an archived run (a :class:`labrig.store.Run`): start, descriptor, one
    event per point, and a stop unless the run is still ``incomplete``. The hints name the
    columns of the run's stored figure (:attr:`labrig.store.Run.plot`, the NeXus default plot
    of a finished run), else its first two."""
    started = run.started.timestamp()
    md = {"labrig_status": run.status, "mode": run.mode, "plan_args": run.parameters,
          **(metadata or {})}
    units = run.units
    comp = _Composer(run.protocol, run.name, {c: units.get(c, "") for c in run.columns},
                     start_time=started, metadata=md, plot=run.plot)
    yield comp.start()
    yield comp.descriptor(configuration(run.name, run.settings_snapshot))
    df = run.points
    stamps = df[layout.TIMESTAMP].to_numpy(float) if layout.TIMESTAMP in df.columns else None
    last = started
    for i, row in enumerate(df.to_dict("records")):
        t = float(stamps[i]) if stamps is not None and math.isfinite(stamps[i]) else last
        last = t
        yield comp.event({str(k): v for k, v in row.items()}, t)
    if run.status != "incomplete":
        ended = run.ended
        yield comp.stop(run.status, run.traceback.strip().splitlines()[-1]
                        if run.traceback.strip() else "",
                        ended.timestamp() if ended is not None else last)


def emit(run: Run, callback: Callback) -> int:
    """Feed an archived run's documents to ``callback(name, doc)``; returns how many."""
    n = 0
    for name, doc in documents(run):
        callback(name, doc)
        n += 1
    return n


class DocumentEmitter:
    """A :class:`~labrig.runner.events.RunEngine` subscriber that sends each run's documents to
    ``callback(name, doc)`` as the run goes (columns, units and the figure's hints from the
    ``started`` event's :class:`~labrig.runner.events.RunStart`); the descriptor comes with the
    first point, carrying the session's settings snapshot."""

    def __init__(self, callback: Callback, metadata: Mapping[str, object] | None = None) -> None:
        self.callback = callback
        self.metadata = dict(metadata or {})
        self._comp: _Composer | None = None

    def __call__(self, event: EngineEvent) -> None:
        if event.kind == "started":
            start = event.start
            columns = dict(start.columns) if start is not None else {}
            self._comp = _Composer(event.protocol, event.run, columns, start_time=time.time(),
                                   metadata=self.metadata,
                                   plot=start.plot if start is not None else None)
            self.callback(*self._comp.start())
        elif event.kind == "point" and self._comp is not None:
            if self._comp.desc is None:   # at the first point: with the settings snapshot
                snapshot = getattr(event, "snapshot", None)
                self.callback(*self._comp.descriptor(configuration(event.run, snapshot)))
            t = getattr(event, "utc_s", None) or time.time()   # = the archive's timestamp_s
            self.callback(*self._comp.event(event.values, float(t)))
        elif event.kind == "finished" and self._comp is not None:
            if self._comp.desc is None:
                self.callback(*self._comp.descriptor())
            self.callback(*self._comp.stop(event.status, "", time.time()))
            self._comp = None
