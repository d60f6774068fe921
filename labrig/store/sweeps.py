"""The ``sweeps`` group: design-space sweep results, one group per sweep (layout:
``docs/archive-layout.md``, section ``sweeps/<name>``).

Every input and output dataset is created full size at the start (contiguous, storage allocated
early, outputs filled with NaN), so writing a finished chunk only overwrites raw data in place:
no metadata changes after creation. A chunk's output slices are written and flushed first, its
``chunks/done`` flag last (then flushed again): a writer killed with SIGKILL leaves every flagged
chunk complete, and an unflagged chunk is simply recomputed on resume.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any, TypedDict

import h5py
import numpy as np

from labrig.store.damage import reading
from labrig.store.faults import write_step
from labrig.store.jsonattr import JSONValue, check_text, from_json, to_json
from labrig.store.provenance import LABRIG_VERSION, git_commit, utc_now_iso

__all__ = ["SWEEPS_GROUP", "SweepWriter", "create_sweep", "open_sweep_writer", "read_sweep",
           "sweep_names", "sweep_summary", "SweepSummary", "InputSummary", "SWEEP_STATUSES"]

SWEEPS_GROUP = "sweeps"
INPUTS = "inputs"
OUTPUTS = "outputs"
CHUNKS = "chunks"
SWEEP_STATUSES = ("incomplete", "complete", "failed")



class SweepData(TypedDict):
    """``sweeps/<name>`` read back: its inputs and outputs (one value per variant, units in
    ``units``), the per-chunk bookkeeping (``done``, ``session``, ``wall_s``, ``simulated_s``)
    and its attributes (JSON ones decoded)."""

    name: str
    inputs: dict[str, np.ndarray]
    outputs: dict[str, np.ndarray]
    units: dict[str, str]
    chunks: dict[str, np.ndarray]
    attrs: dict[str, Any]


def _dataset(group: h5py.Group, name: str, data: np.ndarray | None, shape: tuple[int, ...],
             dtype: str, fill: object, unit: str) -> h5py.Dataset:
    """A contiguous dataset with its storage allocated at creation and its ``unit``."""
    dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
    dcpl.set_alloc_time(h5py.h5d.ALLOC_TIME_EARLY)
    dcpl.set_fill_time(h5py.h5d.FILL_TIME_ALLOC)
    ds = group.create_dataset(name, shape=shape, dtype=dtype, fillvalue=fill, dcpl=dcpl)
    if data is not None:
        ds[...] = data
    ds.attrs["unit"] = unit
    return ds


def sweep_names(h5: h5py.File) -> list[str]:
    """Names of the sweeps in an open archive file (none if it has no ``sweeps`` group)."""
    g = h5.get(SWEEPS_GROUP)
    with reading(h5, f"/{SWEEPS_GROUP}"):
        return sorted(g.keys()) if isinstance(g, h5py.Group) else []


def create_sweep(h5: h5py.File, name: str, *, inputs: Mapping[str, tuple[np.ndarray, str]],
                 outputs: Mapping[str, str], chunk: int, attrs: Mapping[str, object],
                 text_attrs: Mapping[str, str] | None = None) -> h5py.Group:
    """Create ``sweeps/<name>``: ``inputs`` name -> (values, unit), every array the same length
    ``n``; ``outputs`` name -> unit (NaN until computed); ``chunk`` variants per chunk; ``attrs``
    extra JSON-able attributes (stored as JSON text, e.g. the spec); ``text_attrs`` plain text
    attributes. Built in ``/.staging/sweeps/<name>``, then moved to ``sweeps/<name>`` in one
    step: the group is visible only with all its metadata."""
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise ValueError(f"sweep name {name!r} is not allowed: a non-empty string without '/'")
    root = h5.require_group(SWEEPS_GROUP)
    if name in root:
        raise ValueError(f"{h5.filename}: sweeps/{name} exists")
    lengths = {len(v) for v, _ in inputs.values()}
    if len(lengths) > 1:
        raise ValueError(f"sweep inputs differ in length: {sorted(lengths)}")
    n = lengths.pop() if lengths else 1
    n_chunks = -(-n // int(chunk))
    encoded = {k: to_json(v, f"sweep attribute {k}") for k, v in attrs.items()}
    from labrig.store.staging import discard, publish, stage

    g = stage(h5, SWEEPS_GROUP, name)
    try:
        _fill_sweep(g, inputs, outputs, n, int(chunk), n_chunks, encoded, text_attrs or {})
        publish(h5, g, SWEEPS_GROUP)
    except BaseException:
        discard(h5, g)
        raise
    return root[name]


def _fill_sweep(g: h5py.Group, inputs: Mapping[str, tuple[np.ndarray, str]],
                outputs: Mapping[str, str], n: int, chunk: int, n_chunks: int,
                encoded: Mapping[str, str], text_attrs: Mapping[str, str]) -> None:
    write_step(f"sweep attributes {g.name}")
    g.attrs.update({"status": "incomplete", "n_variants": n, "chunk": int(chunk),
                    "n_chunks": n_chunks, "input_names": json.dumps(list(inputs)),
                    "output_names": json.dumps(list(outputs)), "created_utc": utc_now_iso(),
                    "ended_utc": "", "labrig_version": LABRIG_VERSION,
                    "git_commit": git_commit(), "resumes": "[]", "traceback": "",
                    "json_attrs": json.dumps(list(encoded)), **encoded, **text_attrs})
    gi, go, gc = g.create_group(INPUTS), g.create_group(OUTPUTS), g.create_group(CHUNKS)
    for k, (values, unit) in inputs.items():
        write_step(f"sweep input {k}")
        _dataset(gi, k, np.asarray(values, dtype=float), (n,), "<f8", np.nan, unit)
    for k, unit in outputs.items():
        write_step(f"sweep output {k}")
        _dataset(go, k, None, (n,), "<f8", np.nan, unit)
    write_step("sweep chunk table")
    _dataset(gc, "done", None, (n_chunks,), "i1", 0, "1")
    _dataset(gc, "session", None, (n_chunks,), "<i4", -1, "1")
    _dataset(gc, "wall_s", None, (n_chunks,), "<f8", np.nan, "s")
    _dataset(gc, "simulated_s", None, (n_chunks,), "<f8", np.nan, "s")
    _dataset(gc, "finished_utc", None, (n_chunks,), "S32", b"", "")


class SweepWriter:
    """Writes finished chunks of one sweep group (see the module docstring for the order)."""

    def __init__(self, group: h5py.Group, session: int):
        self.group = group
        self.session = session
        self.n_variants = int(group.attrs["n_variants"])
        self.chunk = int(group.attrs["chunk"])
        self.n_chunks = int(group.attrs["n_chunks"])
        self.outputs = json.loads(group.attrs["output_names"])
        self._done = group[CHUNKS]["done"]

    def chunk_slice(self, index: int) -> slice:
        """Variants of chunk ``index``."""
        return slice(index * self.chunk, min((index + 1) * self.chunk, self.n_variants))

    def done_chunks(self) -> np.ndarray:
        """Indices of the chunks flagged done."""
        return np.flatnonzero(self._done[...] == 1)

    def write_chunk(self, index: int, results: Mapping[str, np.ndarray | float]) -> None:
        """Store one chunk's output arrays (plus ``wall_s``/``simulated_s`` scalars), then flag it."""
        if not 0 <= index < self.n_chunks:
            raise ValueError(f"chunk {index} is outside [0, {self.n_chunks})")
        sl = self.chunk_slice(index)
        go = self.group[OUTPUTS]
        for k in self.outputs:
            a = np.asarray(results[k], dtype=float)
            if a.shape != (sl.stop - sl.start,):
                raise ValueError(f"chunk {index}: output {k} has shape {a.shape}, expected "
                                 f"({sl.stop - sl.start},)")
            go[k][sl] = a
        gc = self.group[CHUNKS]
        gc["session"][index] = self.session
        gc["wall_s"][index] = float(results.get("wall_s", np.nan))
        gc["simulated_s"][index] = float(results.get("simulated_s", np.nan))
        gc["finished_utc"][index] = utc_now_iso().encode()
        write_step(f"sweep chunk {index} flush")
        self.group.file.flush()
        write_step(f"sweep chunk {index} done flag")
        self._done[index] = 1
        self.group.file.flush()

    def finish(self, status: str, traceback: str = "") -> None:
        if status not in SWEEP_STATUSES:
            raise ValueError(f"status {status!r}; allowed: {', '.join(SWEEP_STATUSES)}")
        check_text(traceback[-50_000:], "traceback")
        write_step(f"sweep status {status}")
        self.group.attrs["status"] = status
        self.group.attrs["ended_utc"] = utc_now_iso() if status != "incomplete" else ""
        self.group.attrs["traceback"] = traceback[-50_000:]
        self.group.file.flush()


def open_sweep_writer(h5: h5py.File, name: str) -> SweepWriter:
    """Reopen ``sweeps/<name>`` to add chunks: a new session (1 + number of earlier resumes)
    recorded in the ``resumes`` attribute; status back to ``incomplete``."""
    g = h5[SWEEPS_GROUP][name]
    with reading(g, g.name):
        resumes = json.loads(g.attrs["resumes"])
        str(g.attrs["status"])
    write_step(f"sweep resume {name}")
    done = int(np.count_nonzero(g[CHUNKS]["done"][...] == 1))
    resumes.append({"utc": utc_now_iso(), "chunks_kept": done,
                    "previous_status": str(g.attrs["status"]), "labrig_version": LABRIG_VERSION,
                    "git_commit": git_commit()})
    g.attrs["resumes"] = json.dumps(resumes)
    g.attrs["status"] = "incomplete"
    g.attrs["ended_utc"] = ""
    h5.flush()
    return SweepWriter(g, session=len(resumes))


def read_sweep(h5: h5py.File, name: str) -> SweepData:
    """One sweep as plain data: ``inputs``/``outputs`` name -> array, ``units``, ``chunks``
    (done, session, wall_s, simulated_s arrays), ``attrs`` (JSON attributes decoded)."""
    if name not in sweep_names(h5):
        raise ValueError(f"{h5.filename} has no sweep {name!r}; sweeps: "
                         f"{', '.join(sweep_names(h5)) or '(none)'}")
    with reading(h5, f"/{SWEEPS_GROUP}/{name}"):
        return _read_sweep(h5[SWEEPS_GROUP][name], name)


def _require(g: h5py.Group) -> None:
    """``TypeError`` / ``KeyError`` naming the attribute if the group's core attributes are
    missing or of the wrong type."""
    for key in ("n_variants", "chunk", "n_chunks"):
        value = g.attrs[key]
        if not isinstance(value, (int, np.integer)) or value < (0 if key == "n_variants" else 1):
            raise TypeError(f"attribute {key!r} is {value!r}, expected an integer")
    for key in ("status", "input_names", "output_names", "created_utc"):
        if not isinstance(g.attrs[key], (str, bytes)):
            raise TypeError(f"attribute {key!r} is {g.attrs[key]!r}, expected text")
    for key in ("input_names", "output_names"):
        if not isinstance(json.loads(g.attrs[key]), list):
            raise TypeError(f"attribute {key!r} is not a JSON list")


def _read_sweep(g: h5py.Group, name: str) -> SweepData:
    _require(g)
    attrs: dict[str, Any] = {}
    json_keys = set(json.loads(g.attrs.get("json_attrs", "[]"))) | {"input_names",
                                                                   "output_names", "resumes"}
    for k, v in g.attrs.items():
        attrs[k] = from_json(v) if k in json_keys else (v.item() if isinstance(v, np.generic)
                                                           else v)
    units: dict[str, str] = {}
    inputs: dict[str, np.ndarray] = {}
    for k in attrs["input_names"]:
        inputs[k] = g[INPUTS][k][...]
        units[k] = str(g[INPUTS][k].attrs["unit"])
    outputs: dict[str, np.ndarray] = {}
    for k in attrs["output_names"]:
        outputs[k] = g[OUTPUTS][k][...]
        units[k] = str(g[OUTPUTS][k].attrs["unit"])
    chunks = {k: g[CHUNKS][k][...] for k in ("done", "session", "wall_s", "simulated_s")}
    return {"name": name, "inputs": inputs, "outputs": outputs, "units": units,
            "chunks": chunks, "attrs": attrs}


class InputSummary(TypedDict):
    """One input of :func:`sweep_summary`: unit, number of distinct values, range."""

    unit: str
    n_values: int
    min: float
    max: float


class SweepSummary(TypedDict):
    """What :func:`sweep_summary` says of a sweep (``labrig show``; ``--json`` prints it)."""

    sweep: str
    status: str
    variants_done: int
    n_variants: int
    chunks_done: int
    n_chunks: int
    sampling: JSONValue
    inputs: dict[str, InputSummary]
    outputs: dict[str, str]
    created_utc: str


def sweep_summary(h5: h5py.File, name: str) -> SweepSummary:
    """What ``labrig show`` lists of ``sweeps/<name>`` (no output data read): status, variants
    and chunks done of the total, sampling, each input's unit, number of distinct values and
    range, each output's unit, creation time."""
    with reading(h5, f"/{SWEEPS_GROUP}/{name}"):
        return _sweep_summary(h5[SWEEPS_GROUP][name], name)


def _sweep_summary(g: h5py.Group, name: str) -> SweepSummary:
    _require(g)
    n, chunk = int(g.attrs["n_variants"]), int(g.attrs["chunk"])
    done = np.flatnonzero(g[CHUNKS]["done"][...] == 1)
    variants_done = int(np.sum(np.minimum((done + 1) * chunk, n) - done * chunk))
    inputs: dict[str, InputSummary] = {}
    for k in json.loads(g.attrs["input_names"]):
        values = g[INPUTS][k][...]
        inputs[k] = {"unit": str(g[INPUTS][k].attrs["unit"]),
                     "n_values": int(np.unique(values).size),
                     "min": float(np.min(values)) if values.size else float("nan"),
                     "max": float(np.max(values)) if values.size else float("nan")}
    outputs = {k: str(g[OUTPUTS][k].attrs["unit"]) for k in json.loads(g.attrs["output_names"])}
    sampling = from_json(g.attrs["sampling"]) if "sampling" in g.attrs else ""
    shape = from_json(g.attrs["grid_shape"]) if "grid_shape" in g.attrs else None
    if isinstance(sampling, str) and sampling == "grid" and isinstance(shape, list):
        sampling += " " + "x".join(str(int(d)) for d in shape if isinstance(d, (int, float)))
    return {"sweep": name, "status": str(g.attrs["status"]), "variants_done": variants_done,
            "n_variants": n, "chunks_done": int(done.size), "n_chunks": int(g.attrs["n_chunks"]),
            "sampling": sampling, "inputs": inputs, "outputs": outputs,
            "created_utc": str(g.attrs.get("created_utc", ""))}
