"""Reading one run: attributes, the ``points`` table and its traces, its stored bench file
text (``bench_text``; parsed by :func:`labrig.bench.stored.stored_bench`) and its stored
figure."""

from __future__ import annotations

import datetime as _dt
import json
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import h5py
import numpy as np
import pandas as pd

from labrig.store import layout
from labrig.store.checksum import Verdict, verify
from labrig.store.damage import fail, guarded
from labrig.store.jsonattr import from_json, object_from_json
from labrig.store.provenance import parse_iso

if TYPE_CHECKING:
    import xarray as xr

    from labrig.plotspec import PlotSpec
    from labrig.store.snapshot import SettingsSnapshot


@dataclass(frozen=True)
class Trace:
    """One point's raw trace: samples of every channel on a shared time base.

    ``t_s[k] = t0_s + k * dt_s`` (seconds); ``data[channel]`` holds the samples in
    ``units[channel]``.
    """

    point: int
    index: int
    t0_s: float
    dt_s: float
    t_s: np.ndarray = field(repr=False)
    data: dict[str, np.ndarray] = field(repr=False)
    units: dict[str, str]

    @property
    def n_samples(self) -> int:
        return int(self.t_s.size)


#: run attributes that are text (JSON text included)
_TEXT_ATTRS = ("protocol", "parameters", "labrig_version", "git_commit", "started_utc",
               "ended_utc", "status", "mode", "bench_text", "identities", "motor_truth",
               "traceback", "resumes", "source", "summary")


def _text(value: object) -> str:
    return value.decode("utf-8") if isinstance(value, bytes) else str(value)


class Run:
    """A read view of one run group; valid while its archive is open."""

    def __init__(self, group: h5py.Group):
        self._group = group
        self._path: str = group.name
        self.name: str = group.name.rsplit("/", 1)[-1]

    # --- attributes ---------------------------------------------------------------------
    @property
    @guarded
    def attrs(self) -> dict[str, object]:
        """Every attribute, JSON ones decoded (parameters, identities, motor_truth, resumes)."""
        out: dict[str, object] = {}
        for k, v in self._group.attrs.items():
            if k in _TEXT_ATTRS and not isinstance(v, (str, bytes)):
                raise fail(self._group, f"{self._path}.attrs[{k!r}]",
                           f"{type(v).__name__} {v!r}, expected text")
            v = _text(v) if isinstance(v, (str, bytes)) else v
            if isinstance(v, np.generic):
                v = v.item()
            elif isinstance(v, np.ndarray):
                v = v.tolist()
            out[k] = from_json(v) if k in ("parameters", "identities", "motor_truth",
                                           "resumes", "source") \
                or k.startswith(layout.SETTINGS_SNAPSHOT) else v
        return out

    @guarded
    def _attr(self, key: str, default: str = "") -> str:
        value = self._group.attrs.get(key, default)
        if not isinstance(value, (str, bytes)):
            raise fail(self._group, f"{self._path}.attrs[{key!r}]",
                       f"{type(value).__name__} {value!r}, expected text")
        return _text(value)

    @property
    @guarded
    def protocol(self) -> str:
        return self._attr("protocol")

    @property
    @guarded
    def parameters(self) -> dict[str, object]:
        return object_from_json(self._attr("parameters"), "parameters")

    @property
    @guarded
    def status(self) -> str:
        """One of complete, aborted, failed, incomplete (still being written, or crashed)."""
        status = self._attr("status")
        if status not in layout.STATUSES:
            raise fail(self._group, f"{self._path}.attrs['status']",
                       f"{status!r}; allowed: {', '.join(layout.STATUSES)}")
        return status

    @property
    @guarded
    def mode(self) -> str:
        """``sim``, ``bench`` or ``imported``."""
        mode = self._attr("mode")
        if mode not in layout.MODES:
            raise fail(self._group, f"{self._path}.attrs['mode']",
                       f"{mode!r}; allowed: {', '.join(layout.MODES)}")
        return mode

    @property
    @guarded
    def started(self) -> _dt.datetime:
        """UTC start time (aware datetime)."""
        started = parse_iso(self._attr("started_utc"))
        if started is None:
            raise ValueError(f"run {self.name} has no started_utc")
        return started

    @property
    @guarded
    def ended(self) -> _dt.datetime | None:
        """UTC end time, ``None`` while the run is incomplete."""
        return parse_iso(self._attr("ended_utc"))

    @property
    @guarded
    def labrig_version(self) -> str:
        return self._attr("labrig_version")

    @property
    @guarded
    def git_commit(self) -> str:
        return self._attr("git_commit")

    @property
    @guarded
    def bench_text(self) -> str:
        return self._attr("bench_text")

    @property
    @guarded
    def plot(self) -> PlotSpec | None:
        """The run's stored figure (a :class:`labrig.plotspec.PlotSpec` of the NeXus default
        plot a finished run holds: title, x and y columns), None without one."""
        from labrig.plotspec import PlotSpec

        nx = self._group.get("plot")
        if not isinstance(nx, h5py.Group) or "signal" not in nx.attrs:
            return None
        axes = nx.attrs.get("axes")
        x = axes[0] if isinstance(axes, (list, np.ndarray)) and len(axes) else axes
        y, title = _text(nx.attrs["signal"]), _text(nx.attrs.get("title", ""))
        x = _text(x) if x is not None else ""
        return PlotSpec(title, x, y, x, y) if x else None

    @property
    @guarded
    def identities(self) -> dict[str, object]:
        return object_from_json(self._attr("identities"), "identities")

    @property
    @guarded
    def motor_truth(self) -> dict[str, object] | None:
        """The simulated motor's parameters (sim runs), ``None`` for bench runs."""
        text = self._attr("motor_truth")
        return object_from_json(text, "motor_truth") if from_json(text) is not None else None

    @property
    @guarded
    def source(self) -> dict[str, object] | None:
        """Provenance of an imported run (file name, SHA-256, mapping, units, conditions);
        ``None`` for measured runs."""
        text = self._attr("source", "null")
        return object_from_json(text, "source") if from_json(text) is not None else None

    @property
    @guarded
    def settings_snapshots(self) -> list[SettingsSnapshot]:
        """The instruments' settings as read back, one snapshot per session of the run (the
        first: the session that created it; :mod:`labrig.store.snapshot`); ``[]`` for a run
        without (imported, recorded by an older labrig, or stopped before its first point)."""
        from labrig.store.snapshot import read

        return read(self._group, self._path)

    @property
    def settings_snapshot(self) -> SettingsSnapshot | None:
        """The first of :attr:`settings_snapshots`, ``None`` if the run has none."""
        snaps = self.settings_snapshots
        return snaps[0] if snaps else None

    @property
    @guarded
    def traceback(self) -> str:
        return self._attr("traceback")

    @property
    @guarded
    def wire_log(self) -> str:
        """The run's wire and step log (``--wire-log``), ``""`` if none was recorded."""
        ds = self._group.get(layout.WIRE_LOG)
        return "" if ds is None else str(ds.asstr()[()])

    @property
    @guarded
    def summary(self) -> dict[str, object]:
        """The protocol's derived results of a complete run (``{}`` if none)."""
        return object_from_json(self._attr("summary", "{}"), "summary")

    @property
    @guarded
    def resumes(self) -> list[dict[str, object]]:
        """One entry (utc, n_points, previous_status, previous_traceback_tail, labrig_version,
        git_commit) per resume."""
        value = from_json(self._attr("resumes", "[]"))
        if value is None:
            return []
        if not isinstance(value, list) or not all(isinstance(r, dict) for r in value):
            raise ValueError(f"resumes is {value!r}, not a JSON list of objects")
        out: list[dict[str, object]] = [dict(r) for r in value if isinstance(r, dict)]
        return out

    # --- points -------------------------------------------------------------------------
    @property
    @guarded
    def units(self) -> dict[str, str]:
        """Unit of each column of :attr:`points` (``trace_index`` is unitless)."""
        units = json.loads(self._points_ds().attrs["units"])
        if not isinstance(units, dict):
            raise fail(self._group, f"{self._path}/{layout.POINTS}.attrs['units']",
                       "not a JSON object column -> unit")
        return units

    @property
    @guarded
    def columns(self) -> list[str]:
        """The scalar columns, in table order (without ``trace_index`` and the trace time base)."""
        return [c for c in self._points_ds().dtype.names if c not in layout.LINK_FIELDS]

    @guarded
    def _points_ds(self) -> h5py.Dataset:
        """The ``points`` table, checked to be a 1-D compound dataset with ``trace_index``."""
        ds = self._group.get(layout.POINTS)
        where = f"{self._path}/{layout.POINTS}"
        if not isinstance(ds, h5py.Dataset):
            raise fail(self._group, where, "missing" if ds is None else "not a dataset")
        names = ds.dtype.names
        if names is None or ds.ndim != 1:
            raise fail(self._group, where, f"a {ds.ndim}-D {ds.dtype} dataset, expected the "
                       "1-D compound points table")
        if (layout.TRACE_INDEX not in names
                or ds.dtype.fields[layout.TRACE_INDEX][0].kind not in "iu"):
            raise fail(self._group, where, f"no integer field {layout.TRACE_INDEX!r}")
        return ds

    @guarded
    def verify(self) -> Verdict:
        """The points checked against their stored checksum (:mod:`labrig.store.checksum`)."""
        return verify(self._points_ds(), finished=self.status in layout.FINAL_STATUSES)

    @guarded
    def _table(self) -> np.ndarray:
        ds = self._points_ds()
        verdict = self.verify()
        if verdict.damaged:
            raise fail(self._group, f"{self._path}/{layout.POINTS}", verdict.detail)
        arr = ds[()]
        bad = np.flatnonzero(arr[layout.TRACE_INDEX] == layout.UNWRITTEN)
        return arr[: bad[0]] if bad.size else arr

    @guarded
    def _trace_index(self) -> np.ndarray:
        tix = self._points_ds().fields(layout.TRACE_INDEX)[()]
        bad = np.flatnonzero(tix == layout.UNWRITTEN)
        return tix[: bad[0]] if bad.size else tix

    @property
    @guarded
    def n_points(self) -> int:
        """Points written (a row a crash left half-written is not counted)."""
        return int(self._trace_index().size)

    @property
    @guarded
    def points(self) -> pd.DataFrame:
        """One row per point; ``df.attrs["units"]`` maps each column to its unit."""
        df = pd.DataFrame(self._table())
        if layout.ROW_CHECKSUM in df.columns:   # the store's own check, not data
            df = df.drop(columns=layout.ROW_CHECKSUM)
        df.attrs["units"] = {c: u for c, u in self.units.items() if c != layout.ROW_CHECKSUM}
        return df

    # --- traces -------------------------------------------------------------------------
    @property
    @guarded
    def trace_channels(self) -> dict[str, str]:
        """Channel -> unit of the run's traces (empty if the run records none)."""
        tg = self._group.get(layout.TRACES_GROUP)
        return {} if tg is None else json.loads(tg.attrs["channels"])

    @property
    @guarded
    def n_traces(self) -> int:
        return int((self._trace_index() >= 0).sum())

    def trace(self, point: int) -> Trace:
        """The trace recorded with point ``point`` (a row of :attr:`points`)."""
        n = self.n_points
        if isinstance(point, bool) or not isinstance(point, (int, np.integer)) \
                or not 0 <= point < n:
            raise ValueError(f"point must be an integer in 0..{n - 1} for run {self.name}, "
                             f"got {point!r}")
        if int(self._trace_index()[int(point)]) < 0:
            raise ValueError(f"point {point} of run {self.name} has no trace")
        return self._trace(int(point))

    @guarded
    def _trace(self, point: int) -> Trace:
        row = self._points_ds()[point]
        tix = int(row[layout.TRACE_INDEX])
        ns = int(row[layout.TRACE_N])
        t0, dt = float(row[layout.TRACE_T0]), float(row[layout.TRACE_DT])
        tg = self._group[layout.TRACES_GROUP]
        channels = self.trace_channels
        data = {ch: tg[ch][tix, :ns] for ch in channels}
        return Trace(point=point, index=tix, t0_s=t0, dt_s=dt,
                     t_s=t0 + dt * np.arange(ns), data=data, units=dict(channels))

    def to_xarray(self) -> xr.Dataset:
        """The run as an ``xarray.Dataset``: one variable per column (``units`` attribute),
        traces with their time coordinate (:func:`labrig.store.xr.run_to_xarray`)."""
        from labrig.store.xr import run_to_xarray

        return run_to_xarray(self)

    def __repr__(self) -> str:
        return (f"Run({self.name!r}, protocol={self.protocol!r}, status={self.status!r}, "
                f"n_points={self.n_points})")
