"""The ``fits`` group: fit results with the runs and model version they came from.

A fit ``fits/<name>`` keeps its scalars in attributes (``result``: JSON of everything that is
not an array or a table) and its arrays in datasets, so a fit of any size can be stored:

* a top-level numpy array of the result becomes a dataset of that name (e.g. ``correlation``,
  ``covariance``), with its ``unit`` and, when given, ``names`` (JSON: the row / column labels)
  as attributes;
* a top-level *table group* -- a mapping of names to lists of row dicts, like the fit's
  ``residuals`` (per run, one dict per point) -- becomes a group ``<key>/<name>/`` with one
  dataset per column (numbers float64 with NaN for a missing value, booleans as bool, text as
  UTF-8 strings), each with a ``unit`` attribute.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import TypeGuard

import h5py
import numpy as np

from labrig.store.damage import reading
from labrig.store.faults import write_step
from labrig.store.jsonattr import from_json, to_json
from labrig.store.provenance import LABRIG_VERSION, git_commit, utc_now_iso
from labrig.store import layout

_STR = h5py.string_dtype("utf-8")

#: one cell of a stored table
Cell = str | bool | int | float | None


#: a table group of a fit result: table name -> rows (column -> cell)
TableGroup = Mapping[str, Sequence[Mapping[str, object]]]


def _is_table_group(v: object) -> TypeGuard[TableGroup]:
    return (isinstance(v, Mapping) and bool(v) and all(isinstance(k, str) for k in v)
            and all(isinstance(rows, list) and all(isinstance(r, Mapping) for r in rows)
                    for rows in v.values()))


def column_unit(column: str, kind_unit: str) -> str:
    """SI unit of a residual-table column from its name (``data``, ``model``, ``sigma`` take
    the unit of the run's kind of data, ``kind_unit``)."""
    if column in ("data", "model", "sigma"):
        return kind_unit
    for suffix, unit in (("_m_s_per_n", "m/s/N"), ("_m_s", "m/s"), ("_hz", "Hz"), ("_n", "N"),
                         ("_m", "m"), ("_cycles", "cycles")):
        if column.endswith(suffix):
            return unit
    return "1"


def _write_table(group: h5py.Group, rows: Sequence[Mapping[str, object]]) -> None:
    columns: list[str] = []
    for r in rows:
        columns += [str(k) for k in r if str(k) not in columns]
    kinds = {r.get("kind") for r in rows}
    kind_unit = "m" if "amplitude" in kinds else "m/s" if "velocity" in kinds else "1"
    group.attrs["n_rows"] = len(rows)
    group.attrs["columns"] = json.dumps(columns)
    for c in columns:
        vals = [r.get(c) for r in rows]
        present = [v for v in vals if v is not None]
        if present and all(isinstance(v, (bool, np.bool_)) for v in present):
            data = np.array([bool(v) if v is not None else False for v in vals], dtype=bool)
        elif present and all(isinstance(v, (int, float, np.number)) for v in present):
            data = np.array([float(v) if isinstance(v, (int, float, np.number)) else math.nan
                             for v in vals], dtype=float)
        else:
            data = np.array(["" if v is None else str(v) for v in vals], dtype=object)
            ds = group.create_dataset(c, data=data, dtype=_STR)
            ds.attrs["unit"] = ""
            continue
        ds = group.create_dataset(c, data=data)
        ds.attrs["unit"] = column_unit(c, kind_unit)
        if all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in present):
            ds.attrs["integer"] = True
    present_mask = {c: [c in r for r in rows] for c in columns}
    partial = [c for c, m in present_mask.items() if not all(m)]
    if partial:  # columns some rows do not have: keep which, so reading gives the same dicts
        group.attrs["partial_columns"] = json.dumps(partial)
        for c in partial:
            group[c].attrs["present"] = np.array(present_mask[c], dtype=bool)


def _read_table(group: h5py.Group) -> list[dict[str, Cell]]:
    columns = json.loads(group.attrs["columns"])
    n = int(group.attrs["n_rows"])
    cols: dict[str, tuple[list[Cell], np.ndarray | None]] = {}
    for c in columns:
        ds = group[c]
        raw = ds[()]
        if ds.dtype.kind in ("O", "S"):
            vals: list[Cell] = [v.decode("utf-8") if isinstance(v, bytes) else str(v) for v in raw]
        elif ds.dtype == bool:
            vals = [bool(v) for v in raw]
        elif ds.attrs.get("integer", False):
            vals = [None if not math.isfinite(v) else int(v) for v in raw]
        else:
            vals = [None if not math.isfinite(v) else float(v) for v in raw]
        present = ds.attrs.get("present")
        cols[c] = (vals, None if present is None else np.asarray(present, bool))
    out = []
    for i in range(n):
        row = {}
        for c, (vals, present) in cols.items():
            if present is None or present[i]:
                row[c] = vals[i]
        out.append(row)
    return out


def check_fit_name(name: object) -> str:
    """``name`` if it can name a fit (``ValueError`` naming what is allowed otherwise)."""
    if not isinstance(name, str) or not name or "/" in name or name in (".", "..") \
            or name.startswith(".") or not name.isprintable():
        raise ValueError(f"fit name {name!r} is not allowed: a non-empty printable name "
                         "without '/' that does not start with '.'")
    return name


def write_fit(fits: h5py.Group, name: str, result: Mapping[str, object], runs_used: list[str],
              model_version: str, *, known_runs: list[str], overwrite: bool = False,
              array_attrs: Mapping[str, Mapping[str, object]] | None = None) -> None:
    """Store ``result``: top-level numpy arrays become datasets, top-level table groups (name
    -> list of row dicts) groups of column datasets, the rest one JSON attribute (module
    docstring). ``array_attrs``: extra attributes per array key (``unit``, ``names``)."""
    check_fit_name(name)
    if not isinstance(result, Mapping):
        raise ValueError(f"result must be a dict, got {type(result).__name__}")
    if not isinstance(model_version, str) or not model_version:
        raise ValueError(f"model_version must be a non-empty string, got {model_version!r}")
    if isinstance(runs_used, str) or not all(isinstance(r, str) for r in runs_used):
        raise ValueError(f"runs_used must be a list of run names, got {runs_used!r}")
    unknown = [r for r in runs_used if r not in known_runs]
    if unknown:
        raise ValueError(f"runs_used names unknown runs {unknown}; allowed: "
                         f"{', '.join(known_runs) or '(no runs)'}")
    if name in fits and not overwrite:
        raise ValueError(f"fit {name!r} exists; pass overwrite=True to replace it")
    arrays = {k: v for k, v in result.items() if isinstance(v, np.ndarray) and v.ndim >= 1}
    tables = {k: v for k, v in result.items() if k not in arrays and _is_table_group(v)}
    for k in list(arrays) + list(tables):
        if not isinstance(k, str) or not k or "/" in k:
            raise ValueError(f"result key {k!r} of an array or table must be a string without "
                             "'/'")
    for k, t in tables.items():
        bad = [n for n in t if not n or "/" in n]
        if bad:
            raise ValueError(f"result[{k!r}] has table names {bad}: non-empty, without '/'")
    rest = {k: v for k, v in result.items() if k not in arrays and k not in tables}
    attrs = {
        "result": to_json(rest, "result"),
        "array_keys": json.dumps(list(arrays)),
        "table_keys": json.dumps(list(tables)),
        "runs_used": json.dumps(list(runs_used)),
        "model_version": model_version,
        "created_utc": utc_now_iso(),
        "labrig_version": LABRIG_VERSION,
        "git_commit": git_commit(),
    }
    from labrig.store.staging import discard, publish, stage

    h5 = fits.file
    group = stage(h5, layout.FITS_GROUP, name)
    try:
        _fill_fit(group, attrs, arrays, tables, array_attrs)
        if name in fits:   # overwrite: the old fit goes only when the new one is complete
            write_step(f"replace fit {name}")
            del fits[name]
        publish(h5, group, layout.FITS_GROUP)
    except BaseException:
        discard(h5, group)
        raise


def _fill_fit(group: h5py.Group, attrs: Mapping[str, object], arrays: Mapping[str, np.ndarray],
              tables: Mapping[str, TableGroup],
              array_attrs: Mapping[str, Mapping[str, object]] | None) -> None:
    write_step(f"fit attributes {group.name}")
    group.attrs.update(attrs)
    for k, v in arrays.items():
        write_step(f"fit array {k}")
        ds = group.create_dataset(k, data=v)
        extra = dict((array_attrs or {}).get(k, {}))
        ds.attrs["unit"] = str(extra.pop("unit", "1"))
        for a, val in extra.items():
            ds.attrs[a] = val if isinstance(val, (str, int, float)) else json.dumps(val)
    for k, t in tables.items():
        tg = group.create_group(k)
        tg.attrs["names"] = json.dumps(list(t))
        for table_name, rows in t.items():
            write_step(f"fit table {k}/{table_name}")
            _write_table(tg.create_group(table_name), rows)


def read_fits(fits: h5py.Group) -> list[dict[str, object]]:
    """Every fit as a dict (name, model_version, runs_used, created_utc, labrig_version,
    git_commit, result), oldest first; arrays as numpy arrays, tables as lists of row dicts."""
    with reading(fits, fits.name):
        names = list(fits.keys())
    out = [read_fit(fits, name) for name in names]
    out.sort(key=lambda d: (d["created_utc"], d["name"]))
    return out


def read_fit(fits: h5py.Group, name: str) -> dict[str, object]:
    """The fit ``fits/<name>`` as a dict (:func:`read_fits`); damage at its path raises
    :class:`labrig.errors.ArchiveDamaged`."""
    with reading(fits, f"{fits.name}/{name}"):
        group = fits[name]
        a = group.attrs
        decoded = from_json(a["result"]) or {}
        if not isinstance(decoded, dict):
            raise TypeError("attribute 'result' is not a JSON object")
        result: dict[str, object] = dict(decoded)
        for k in json.loads(a["array_keys"]):
            result[k] = group[k][()]
        for k in json.loads(a.get("table_keys", "[]")):
            tg = group[k]
            result[k] = {n: _read_table(tg[n]) for n in json.loads(tg.attrs["names"])}
        text = {k: _str(a[k]) for k in ("model_version", "created_utc", "labrig_version",
                                        "git_commit")}
        runs_used = json.loads(a["runs_used"])
        if not isinstance(runs_used, list):
            raise TypeError("attribute 'runs_used' is not a JSON list")
        return {"name": name, **text, "runs_used": runs_used, "result": result}


def _str(value: object) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if not isinstance(value, str):
        raise TypeError(f"{type(value).__name__} {value!r} where text belongs")
    return value
