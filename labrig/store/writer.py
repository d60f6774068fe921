"""Writing one run: creating its group, appending flushed points, finishing or resuming it."""

from __future__ import annotations

import json
import math
import time
import zlib
from collections.abc import Mapping
from typing import TYPE_CHECKING, SupportsFloat

import h5py
import numpy as np

from labrig.plotspec import PlotSpec
from labrig.store import layout
from labrig.store.checksum import has_checksum, rows_checksum
from labrig.store.faults import write_step
from labrig.store.h5append import RowAppender, TableAppender
from labrig.store.jsonattr import JSONValue, check_text, from_json, to_json
from labrig.store.provenance import LABRIG_VERSION, git_commit, utc_now_iso

if TYPE_CHECKING:  # pragma: no cover
    from labrig.store.snapshot import SettingsSnapshot


def points_dtype(columns: list[str], with_traces: bool) -> np.dtype:
    """Row type of ``points``: one float64 per column, the float64 ``timestamp_s`` (Unix time,
    s), the int64 ``trace_index`` and, in runs
    with traces, the trace's time base."""
    fields = ([(c, "<f8") for c in columns]
              + [(layout.TIMESTAMP, "<f8"), (layout.TRACE_INDEX, "<i8")])
    if with_traces:
        fields += [(layout.TRACE_T0, "<f8"), (layout.TRACE_DT, "<f8"), (layout.TRACE_N, "<i8")]
    return np.dtype(fields + [(layout.ROW_CHECKSUM, "<u8")])


def _check_name(name: object, field: str, reserved: tuple[str, ...]) -> str:
    if not isinstance(name, str) or not name or "/" in name or name in (".", "..") \
            or name in reserved:
        raise ValueError(f"{field} {name!r} is not allowed: names are non-empty strings without "
                         f"'/', other than {', '.join(repr(r) for r in reserved) or 'none'}")
    return name


def _check_units(mapping: object, field: str, reserved: tuple[str, ...]) -> dict[str, str]:
    if not isinstance(mapping, Mapping):
        raise ValueError(f"{field} must be a dict name -> unit, got {type(mapping).__name__}")
    out = {}
    for name, unit in mapping.items():
        _check_name(name, f"{field} name", reserved)
        if not isinstance(unit, str):
            raise ValueError(f"{field}[{name!r}] unit must be a string such as 'm' or '1', "
                             f"got {unit!r}")
        out[name] = unit
    return out


def probe_ratio(samples: np.ndarray) -> float:
    """Compressed/raw size of ``samples`` under byte shuffle + zlib level 1 (what HDF5's
    shuffle + gzip-1 filters do)."""
    raw = np.ascontiguousarray(samples, dtype="<f8").view(np.uint8)
    shuffled = raw.reshape(-1, 8).T.tobytes()
    return len(zlib.compress(shuffled, layout.GZIP_LEVEL)) / max(1, raw.nbytes)


def create_run(runs: h5py.Group, name: str, protocol: str, parameters: Mapping[str, object], *,
               mode: str, bench_text: str, identities: Mapping[str, object] | None,
               motor_truth: object, columns: Mapping[str, str],
               trace_channels: Mapping[str, str] | None, trace_compression: str,
               source: Mapping[str, object] | None = None) -> h5py.Group:
    """Validate everything, then create the run's group, attributes and empty ``points``."""
    if not isinstance(protocol, str) or not protocol:
        raise ValueError(f"protocol must be a non-empty string, got {protocol!r}")
    if not isinstance(parameters, Mapping):
        raise ValueError(f"parameters must be a dict, got {type(parameters).__name__}")
    if mode not in layout.MODES:
        raise ValueError(f"mode {mode!r} is not allowed; allowed: {', '.join(layout.MODES)}")
    if not isinstance(bench_text, str):
        raise ValueError(f"bench_text must be a string, got {type(bench_text).__name__}")
    check_text(bench_text, "bench_text")
    if identities is not None and not isinstance(identities, Mapping):
        raise ValueError(f"identities must be a dict instrument -> identity, got "
                         f"{type(identities).__name__}")
    if mode != "sim" and motor_truth is not None:
        raise ValueError(f"motor_truth is only allowed with mode='sim' (a {mode} run has no "
                         f"known truth)")
    if source is not None and not isinstance(source, Mapping):
        raise ValueError(f"source must be a dict (provenance of imported points), got "
                         f"{type(source).__name__}")
    if trace_compression not in layout.TRACE_COMPRESSIONS:
        raise ValueError(f"trace_compression {trace_compression!r} is not allowed; allowed: "
                         f"{', '.join(layout.TRACE_COMPRESSIONS)}")
    cols = _check_units(columns, "columns", layout.LINK_FIELDS)
    chans = None if trace_channels is None else _check_units(trace_channels, "trace_channels",
                                                              ())
    if chans is not None and not chans:
        raise ValueError("trace_channels must name at least one channel, or be None")
    attrs = {
        "protocol": protocol,
        "parameters": to_json(dict(parameters), "parameters"),
        "labrig_version": LABRIG_VERSION,
        "git_commit": git_commit(),
        "started_utc": utc_now_iso(),
        "ended_utc": "",
        "status": "incomplete",
        "mode": mode,
        "bench_text": bench_text,
        "identities": to_json(dict(identities or {}), "identities"),
        "motor_truth": to_json(motor_truth, "motor_truth"),
        "traceback": "",
        "resumes": "[]",
    }
    if source is not None:
        attrs["source"] = to_json(dict(source), "source")
    write_step(f"create run {name}")
    group = runs.create_group(name)
    group.attrs.update(attrs)
    dtype = points_dtype(list(cols), chans is not None)
    fill_values: list[float | int] = [math.nan] * len(cols) + [math.nan, layout.UNWRITTEN]
    units = {**cols, layout.TIMESTAMP: "s", layout.TRACE_INDEX: ""}
    if chans is not None:
        fill_values += [math.nan, math.nan, 0]
        units.update({layout.TRACE_T0: "s", layout.TRACE_DT: "s", layout.TRACE_N: ""})
    fill_values.append(0)
    units[layout.ROW_CHECKSUM] = ""
    fill = np.array(tuple(fill_values), dtype=dtype)
    chunk_rows = max(64, layout.TABLE_CHUNK_BYTES // dtype.itemsize)
    pts = group.create_dataset(layout.POINTS, shape=(0,), maxshape=(None,), dtype=dtype,
                               chunks=(chunk_rows,), fillvalue=fill)
    pts.attrs["units"] = json.dumps(units)
    if chans is not None:
        tg = group.create_group(layout.TRACES_GROUP)
        tg.attrs["channels"] = json.dumps(chans)
        tg.attrs["compression"] = trace_compression
    return group


class RunWriter:
    """Appends points to one run and sets its final status; get one from
    ``Archive.new_run`` or ``Archive.resume``.

    Each :meth:`add_point` is flushed to the file before it returns, so a killed process
    leaves every acknowledged point readable.
    """

    def __init__(self, group: h5py.Group, *, resume: bool = False,
                 publish_to: str | None = None):
        """``publish_to``: the group (``runs``) a staged run is moved to when it finishes."""
        self._group = group
        self._publish_to = publish_to
        self._file = group.file
        self.name: str = group.name.rsplit("/", 1)[-1]
        #: the figure the run's protocol declares (``Protocol.plot``): the NeXus default plot
        #: written on :meth:`finish` (None: the second column against the first)
        self.plot: PlotSpec | None = None
        if resume:
            _repair_column_upgrade(group)
        pts = group[layout.POINTS]
        units = json.loads(pts.attrs["units"])
        self._column_order = [c for c in pts.dtype.names if c not in layout.LINK_FIELDS]
        self.columns: dict[str, str] = {c: units[c] for c in self._column_order}
        self._col_index = {c: i for i, c in enumerate(self._column_order)}
        self._nan_row = [math.nan] * len(self._column_order)
        self._has_timestamp = layout.TIMESTAMP in pts.dtype.names   # not in older archives
        self._checked = has_checksum(pts)   # not in older archives
        self._points = TableAppender(pts, layout.ROW_CHECKSUM if self._checked else None)
        tg = group.get(layout.TRACES_GROUP)
        self._tg = tg
        self.trace_channels: dict[str, str] | None = (
            None if tg is None else json.loads(tg.attrs["channels"]))
        self._channels: dict[str, RowAppender] = {}
        if tg is not None and self.trace_channels is not None:
            for ch in self.trace_channels:
                if ch in tg:
                    self._channels[ch] = RowAppender(tg[ch])
        self.finished = False
        if resume:
            self._prepare_resume()
        tix = self._trace_index()
        self.n_points: int = int(tix.size)
        self.n_traces: int = int((tix >= 0).sum())

    def _trace_index(self) -> np.ndarray:
        return self._points.dataset.fields(layout.TRACE_INDEX)[()]

    # --- resume -------------------------------------------------------------------------
    def _prepare_resume(self) -> None:
        """Drop rows a crash left half-written, set the status back to ``incomplete`` and
        record the resume (with the previous status and traceback tail) in ``resumes``."""
        status = self._group.attrs["status"]
        if status not in layout.RESUMABLE_STATUSES:
            raise ValueError(f"run {self.name} has status {status!r}; only "
                             f"{', '.join(layout.RESUMABLE_STATUSES)} runs can be resumed")
        tix = self._trace_index()
        bad = np.flatnonzero(tix == layout.UNWRITTEN)
        n_points = int(bad[0]) if bad.size else int(tix.size)
        write_step(f"resume {self.name}")
        self._points.truncate(n_points)
        n_traces = int((tix[:n_points] >= 0).sum())
        for app in self._channels.values():
            app.truncate(n_traces)
        resumes = _resumes(self._group)
        previous_tb = str(self._group.attrs.get("traceback", ""))
        resumes.append({"utc": utc_now_iso(), "n_points": n_points, "previous_status": status,
                        "previous_traceback_tail": previous_tb[-layout.RESUME_TRACEBACK_CHARS:],
                        "labrig_version": LABRIG_VERSION, "git_commit": git_commit()})
        self._group.attrs["resumes"] = to_json(resumes, "resumes")
        self._group.attrs["status"] = "incomplete"
        self._group.attrs["ended_utc"] = ""
        self._group.attrs["traceback"] = ""
        self._file.flush()

    def add_columns(self, columns: Mapping[str, str]) -> None:
        """Add point columns (name -> unit) the run was created without, e.g. a column a newer
        protocol version records (``operator_override``) when resuming a run an older labrig
        wrote. Earlier points get NaN in the new columns ("not recorded", never a made-up
        value); the names are listed in the last ``resumes`` entry as ``added_columns``.

        HDF5 cannot add a field to a compound dataset, so ``points`` is copied into a new one
        (``points.new``), flushed, then swapped in by renaming (``points`` -> ``points.old``,
        ``points.new`` -> ``points``) and the old one deleted. A crash inside the swap leaves
        ``points.old``, which the next resume puts back (the new copy is dropped)."""
        self._check_open()
        cols = _check_units(columns, "columns", layout.LINK_FIELDS)
        new = {c: u for c, u in cols.items() if c not in self.columns}
        if not new:
            return
        old_ds = self._points.dataset
        old_dtype = np.dtype(old_ds.dtype)
        names = list(old_dtype.names or ())
        value_fields = [(c, old_dtype.fields[c][0].str) for c in self._column_order]
        link_fields = [(c, old_dtype.fields[c][0].str) for c in names if c in layout.LINK_FIELDS]
        dtype = np.dtype(value_fields + [(c, "<f8") for c in new] + link_fields)
        fill_old = self._points._fill
        fill = np.zeros((), dtype=dtype)
        for c in names:
            fill[c] = fill_old[c]
        for c in new:
            fill[c] = math.nan
        n = int(old_ds.shape[0])
        data = np.empty(n, dtype=dtype)
        data[...] = fill
        if n:
            rows = old_ds[()]
            for c in names:
                if c != layout.ROW_CHECKSUM:
                    data[c] = rows[c]
            if layout.ROW_CHECKSUM in names:
                data[layout.ROW_CHECKSUM] = rows_checksum(data)
        write_step(f"add columns to {self.name}")
        tmp_name, old_name = layout.POINTS + ".new", layout.POINTS + ".old"
        if tmp_name in self._group:
            del self._group[tmp_name]
        chunk_rows = int(old_ds.chunks[0]) if old_ds.chunks else max(
            64, layout.TABLE_CHUNK_BYTES // dtype.itemsize)
        ds = self._group.create_dataset(tmp_name, shape=(n,), maxshape=(None,), dtype=dtype,
                                        chunks=(chunk_rows,), fillvalue=fill)
        if n:
            ds[...] = data
        for key, value in old_ds.attrs.items():
            ds.attrs[key] = value
        units = json.loads(old_ds.attrs["units"])
        units.update(new)
        ds.attrs["units"] = json.dumps(units)
        self._file.flush()
        self._group.move(layout.POINTS, old_name)
        self._group.move(tmp_name, layout.POINTS)
        self._file.flush()
        del self._group[old_name]
        resumes = _resumes(self._group)
        if resumes and isinstance(last := resumes[-1], dict):
            added = last.get("added_columns", [])
            last["added_columns"] = [*(added if isinstance(added, list) else []), *new]
            self._group.attrs["resumes"] = to_json(resumes, "resumes")
        self._file.flush()
        self._column_order += list(new)
        self.columns.update(new)
        self._col_index = {c: i for i, c in enumerate(self._column_order)}
        self._nan_row = [math.nan] * len(self._column_order)
        self._points = TableAppender(self._group[layout.POINTS],
                                     layout.ROW_CHECKSUM if self._checked else None)

    # --- points -------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self.finished:
            raise RuntimeError(f"run {self.name} is finished; resume it to add points")
        if not self._file.id.valid:
            raise RuntimeError(f"the archive holding run {self.name} is closed")

    def _scalar_row(self, values: Mapping[str, object]) -> list[float]:
        if not isinstance(values, Mapping):
            raise ValueError(f"values must be a dict column -> number, got "
                             f"{type(values).__name__}")
        row = list(self._nan_row)
        for key, v in values.items():
            i = self._col_index.get(key)
            if i is None:
                raise ValueError(f"unknown column {key!r}; allowed: "
                                 f"{', '.join(self._column_order) or '(none)'}")
            if isinstance(v, (str, bytes)) or not isinstance(v, SupportsFloat):
                raise ValueError(f"value of column {key!r} must be a number, got {v!r}")
            try:
                row[i] = float(v)
            except (TypeError, ValueError):
                raise ValueError(f"value of column {key!r} must be a number, got {v!r}") from None
        return row

    def _check_trace(self, trace: Mapping[str, object], dt_s: object, t0_s: object
                     ) -> tuple[dict[str, np.ndarray], float, float]:
        if self.trace_channels is None:
            raise ValueError(f"run {self.name} was created without trace_channels; "
                             f"it takes no traces")
        if not isinstance(trace, Mapping):
            raise ValueError(f"trace must be a dict channel -> 1-D array, got "
                             f"{type(trace).__name__}")
        missing = [c for c in self.trace_channels if c not in trace]
        unknown = [c for c in trace if c not in self.trace_channels]
        if missing or unknown:
            raise ValueError(f"trace channels must be exactly "
                             f"{', '.join(self.trace_channels)}; "
                             f"unknown: {unknown or 'none'}, missing: {missing or 'none'}")
        arrays: dict[str, np.ndarray] = {}
        n = None
        for ch in self.trace_channels:
            try:
                a = np.ascontiguousarray(trace[ch], dtype="<f8")
            except (TypeError, ValueError):
                raise ValueError(f"trace[{ch!r}] must be a 1-D array of numbers") from None
            if a.ndim != 1 or a.size == 0:
                raise ValueError(f"trace[{ch!r}] must be a non-empty 1-D array, got shape "
                                 f"{a.shape}")
            if n is not None and a.size != n:
                raise ValueError(f"trace[{ch!r}] has {a.size} samples; every channel of one "
                                 f"trace must have the same length ({n})")
            n = a.size
            arrays[ch] = a.reshape(1, -1)
        dt = _finite(dt_s, "trace_dt_s", "a finite number > 0 s")
        if dt <= 0:
            raise ValueError(f"trace_dt_s must be a finite number > 0 s, got {dt_s!r}")
        t0 = _finite(t0_s, "trace_t0_s", "a finite number of seconds")
        return arrays, dt, t0

    def _channel_appender(self, ch: str, first: np.ndarray) -> RowAppender:
        app = self._channels.get(ch)
        if app is not None:
            return app
        choice = self._tg.attrs["compression"]
        if choice == "auto":
            choice = "gzip" if probe_ratio(first) <= layout.AUTO_COMPRESS_MAX_RATIO else "none"
        kw: dict[str, object] = {}
        if choice == "gzip":
            kw = dict(compression="gzip", compression_opts=layout.GZIP_LEVEL, shuffle=True)
        elif choice == "lzf":
            kw = dict(compression="lzf", shuffle=True)
        n = first.shape[1]
        ds = self._tg.create_dataset(ch, shape=(self.n_traces, n), maxshape=(None, None),
                                     dtype="<f8", chunks=(1, n), fillvalue=math.nan, **kw)
        ds.attrs["unit"] = (self.trace_channels or {})[ch]
        app = self._channels[ch] = RowAppender(ds)
        return app

    def add_point(self, values: Mapping[str, float], trace: Mapping[str, np.ndarray] | None = None,
                  trace_dt_s: float | None = None, trace_t0_s: float = 0.0,
                  timestamp_s: float | None = None) -> int:
        """Append one point (and its trace), flush the file, return the point's index.

        ``timestamp_s``: when the point was recorded, Unix time in s (default: now).

        ``values``: column -> number, in the run's column units; missing columns are NaN.
        ``trace``: channel -> 1-D samples (every channel, same length), sampled every
        ``trace_dt_s`` seconds from ``trace_t0_s`` seconds.
        """
        self._check_open()
        row = self._scalar_row(values)
        write_step(f"point {self.n_points} of {self.name}")
        if self._has_timestamp:
            row.append(time.time() if timestamp_s is None else
                       _finite(timestamp_s, "timestamp_s", "a finite Unix time in s"))
        if trace is not None:
            arrays, dt, t0 = self._check_trace(trace, trace_dt_s, trace_t0_s)
            n_samples = 0
            for ch, a in arrays.items():
                self._channel_appender(ch, a).append(a)
                n_samples = a.shape[1]
            row += [self.n_traces, t0, dt, n_samples]
            # the trace (its chunks and their index) must be on disk before the points row
            # can be: one H5Fflush writes its metadata in no particular order, so a writer
            # killed inside the flush below could otherwise leave the points row (extent and
            # chunk) without the trace's chunk index, a point whose trace reads NaN
            self._file.flush()
        else:
            if trace_dt_s is not None:
                raise ValueError("trace_dt_s was given without a trace")
            row.append(layout.NO_TRACE)
            if self.trace_channels is not None:
                row += [math.nan, math.nan, 0]
        if self._checked:
            row.append(0)   # the row's checksum, set by the appender
        index = self._points.append(tuple(row))   # the point's row commits the point
        self._file.flush()
        self.n_points = index + 1
        if trace is not None:
            self.n_traces += 1
        return index

    # --- end ----------------------------------------------------------------------------
    def set_summary(self, summary: Mapping[str, object]) -> None:
        """Store the protocol's derived results (e.g. the stall force) as the run's ``summary``
        attribute (JSON), and flush."""
        self._check_open()
        text = to_json(dict(summary), "summary")
        write_step(f"summary of {self.name}")
        self._group.attrs["summary"] = text
        self._file.flush()

    def add_settings_snapshot(self, snapshot: SettingsSnapshot) -> str:
        """Store this session's settings snapshot (:mod:`labrig.store.snapshot`) and flush;
        returns the attribute's name (``settings_snapshot``, then ``settings_snapshot.2``...)."""
        self._check_open()
        from labrig.store.snapshot import write

        return write(self._group, snapshot)

    def add_wire_log(self, text: str) -> None:
        """Append ``text`` (wire-log lines) to the run's ``wire_log`` dataset (created on first
        use; a resumed run's log continues the earlier one), and flush."""
        self._check_open()
        if not isinstance(text, str):
            raise ValueError(f"wire log must be text, got {type(text).__name__}")
        write_step(f"wire log of {self.name}")
        old = self._group.get(layout.WIRE_LOG)
        sessions = 1
        if old is not None:
            text = old.asstr()[()] + text
            sessions = int(old.attrs.get("sessions", 1)) + 1
            del self._group[layout.WIRE_LOG]
        ds = self._group.create_dataset(layout.WIRE_LOG, data=text,
                                        dtype=h5py.string_dtype("utf-8"))
        ds.attrs["format"] = "labrig-wire-log"
        ds.attrs["line_format"] = "<UTC time>Z <LEVEL> <logger> <message>"
        ds.attrs["n_lines"] = text.count("\n")
        ds.attrs["sessions"] = sessions
        ds.attrs["written_utc"] = utc_now_iso()
        self._file.flush()

    def finish(self, status: str, traceback: str | None = None) -> None:
        """Set the run's final ``status`` (complete, aborted or failed), end time and
        traceback text (kept to its last 60,000 bytes), and flush."""
        self._check_open()
        if status not in layout.FINAL_STATUSES:
            raise ValueError(f"status {status!r} is not allowed; allowed: "
                             f"{', '.join(layout.FINAL_STATUSES)}")
        tb = traceback or ""
        if not isinstance(tb, str):
            raise ValueError(f"traceback must be text, got {type(tb).__name__}")
        raw = tb.encode("utf-8")
        if len(raw) > layout.MAX_TEXT_ATTR_BYTES:
            tb = "[...truncated]\n" + raw[-(layout.MAX_TEXT_ATTR_BYTES - 100):].decode(
                "utf-8", errors="ignore")
        write_step(f"finish {self.name}")
        self._group.attrs["ended_utc"] = utc_now_iso()
        self._group.attrs["traceback"] = tb
        self._group.attrs["status"] = status
        from labrig.store.nexus import write_nexus   # NeXus view of the finished run

        write_nexus(self._group, self.plot)
        self._file.flush()
        if self._publish_to is not None:
            from labrig.store.staging import publish

            publish(self._file, self._group, self._publish_to)
            self._publish_to = None
        self.finished = True

    def __repr__(self) -> str:
        return f"RunWriter({self.name!r}, n_points={self.n_points})"


def _resumes(group: h5py.Group) -> list[JSONValue]:
    """The run's ``resumes`` attribute decoded (``[]`` if absent or not a list)."""
    raw = group.attrs.get("resumes", "[]")
    value = from_json(raw.decode("utf-8") if isinstance(raw, bytes) else str(raw))
    return value if isinstance(value, list) else []


def _finite(value: object, field: str, allowed: str) -> float:
    try:
        if isinstance(value, (str, bytes)) or not isinstance(value, SupportsFloat):
            raise TypeError
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{field} must be {allowed}, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{field} must be {allowed}, got {value!r}")
    return x


def _repair_column_upgrade(group: h5py.Group) -> None:
    """Undo a :meth:`RunWriter.add_columns` a crash interrupted: put ``points.old`` back as
    ``points`` if the swap did not finish, and drop a leftover ``points.new``."""
    old_name, tmp_name = layout.POINTS + ".old", layout.POINTS + ".new"
    if layout.POINTS not in group and old_name in group:
        group.move(old_name, layout.POINTS)
    for name in (old_name, tmp_name):
        if name in group and layout.POINTS in group:
            del group[name]
