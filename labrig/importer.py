"""Importing a lab's own measurements (CSV, TSV, Excel) into an archive as runs with mode
``imported`` (``labrig import``; see ``docs/import.md``).

A file becomes one run of a protocol (the *kind*): its columns are mapped to the protocol's
point columns (``--map COLUMN=FIELD``; a column named like a field maps by itself), converted to
SI (``--units COLUMN=UNIT`` or a unit in the header, ``speed [mm/s]``), and the conditions the
file does not hold are given as constants (``--set NAME=VALUE``, e.g. ``vpp_v=100`` or
``frequency_hz=2.5 kHz``). Every file is read and checked before anything is written; bad input
raises ``ValueError`` naming the file, the line and the column.

The kinds are the registered protocols that declare ``imports``
(:class:`labrig.run.protocol.ImportSpec`): which columns a file must give, which are the run's
conditions, what identifies a point and which values are allowed. This module names no protocol.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from labrig.run.protocol import ImportSpec, Protocol, import_protocols

__all__ = ["kinds", "UNITS", "BENCH_SETTINGS", "ImportRequest", "ImportedRun", "read_lab_file",
           "read_spec", "write_runs", "import_files", "convert_unit"]

MICRO = ("u", "µ", "μ")  # ASCII u, micro sign U+00B5, Greek mu U+03BC


def _with_micro(base: dict[str, float], names: dict[str, float]) -> dict[str, float]:
    out = dict(base)
    for suffix, factor in names.items():
        for m in MICRO:
            out[m + suffix] = factor
    return out


#: SI unit of a field -> accepted unit -> factor to SI (value_SI = value * factor)
UNITS: dict[str, dict[str, float]] = {
    "m": _with_micro({"m": 1.0, "mm": 1e-3, "nm": 1e-9, "pm": 1e-12}, {"m": 1e-6}),
    "m/s": _with_micro({"m/s": 1.0, "mm/s": 1e-3, "nm/s": 1e-9}, {"m/s": 1e-6}),
    "N": {"N": 1.0, "mN": 1e-3, "kN": 1e3},
    "Hz": {"Hz": 1.0, "kHz": 1e3, "MHz": 1e6},
    "V": {"V": 1.0, "mV": 1e-3, "kV": 1e3},
    "rad": {"rad": 1.0, "mrad": 1e-3, "deg": math.pi / 180.0, "°": math.pi / 180.0},
    "s": _with_micro({"s": 1.0, "ms": 1e-3}, {"s": 1e-6}),
    "1": {"1": 1.0, "": 1.0},
}


def kinds() -> dict[str, type[Protocol]]:
    """The importable protocols, kind name -> class: every registered protocol that declares
    ``imports`` (entry-point protocols included), in registration order."""
    return import_protocols()


def _choice_text(allowed: tuple[float, ...]) -> str:
    return " or ".join(f"{v:+g}" for v in allowed)

#: ``--set`` names that describe the instruments rather than a column: they go into the run's
#: bench text (read by the fit: load-cell resolution and noise, the motor preset)
BENCH_SETTINGS: dict[str, str] = {"load_cell_resolution_n": "N", "load_cell_noise_n": "N",
                                  "motor": ""}

_EXCEL = (".xlsx", ".xlsm", ".xls")
_SEPARATORS = {".csv": ",", ".tsv": "\t", ".tab": "\t", ".txt": None}
_HEADER_UNIT = re.compile(r"^(.*?)\s*[\[(]([^\[\]()]*)[\])]\s*$")
_NUMBER_UNIT = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


def convert_unit(value: float, unit: str, si_unit: str, where: str) -> float:
    """``value`` in ``unit`` converted to ``si_unit``; ``ValueError`` naming ``where`` and the
    allowed units otherwise."""
    table = UNITS.get(si_unit, {si_unit: 1.0})
    factor = table.get(unit.strip())
    if factor is None:
        allowed = ", ".join(repr(u) if u == "" else u for u in table)
        raise ValueError(f"{where}: unknown unit {unit!r} for a quantity in {si_unit}; "
                         f"allowed: {allowed}")
    return value * factor


@dataclass
class ImportRequest:
    """One file to import: ``kind`` (protocol), ``mapping`` file column -> field, ``units``
    file column -> unit, ``conditions`` name -> value (number in SI, or text such as
    ``"2.5 kHz"``), ``sheet`` (Excel; default the first), ``origin`` (where the options came
    from, for messages)."""

    path: Path
    kind: str
    mapping: dict[str, str] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)
    conditions: dict[str, Any] = field(default_factory=dict)
    sheet: str | None = None
    origin: str = "command line"


@dataclass
class ImportedRun:
    """A checked file, ready to be written: the protocol, its columns (SI units), one dict per
    point, the run's parameters, bench text and provenance."""

    protocol: str
    columns: dict[str, str]
    rows: list[dict[str, float]]
    parameters: dict[str, Any]
    bench_text: str
    source: dict[str, Any]


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _excel_letter(i: int) -> str:
    s = ""
    i += 1
    while i:
        i, r = divmod(i - 1, 26)
        s = chr(65 + r) + s
    return s


def _read_table(path: Path, sheet: str | None) -> tuple[pd.DataFrame, bool]:
    """The file's cells (objects: text or numbers) with its header; ``True`` for Excel."""
    suffix = path.suffix.lower()
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if suffix in _EXCEL:
        try:
            book = pd.ExcelFile(path)
        except Exception as exc:  # noqa: BLE001 - any reader failure is bad input
            raise ValueError(f"{path}: can't be read as an Excel workbook: {exc}") from None
        with book:
            names = [str(n) for n in book.sheet_names]
            if sheet is not None and sheet not in names:
                raise ValueError(f"{path}: no sheet {sheet!r}; sheets: {', '.join(names)}")
            df = pd.read_excel(book, sheet_name=sheet if sheet is not None else names[0],
                               dtype=object, header=0, keep_default_na=False)
        return df, True
    if suffix not in _SEPARATORS:
        raise ValueError(f"{path}: unknown file type {suffix or '(none)'!r}; allowed: "
                         f"{', '.join(list(_SEPARATORS) + list(_EXCEL))}")
    if sheet is not None:
        raise ValueError(f"{path}: --sheet applies to Excel files only")
    sep = _SEPARATORS[suffix]
    if sep is None:
        with open(path, encoding="utf-8-sig", errors="replace") as fh:
            sep = "\t" if "\t" in fh.readline() else ","
    try:
        df = pd.read_csv(path, sep=sep, dtype=str, keep_default_na=False,
                         skip_blank_lines=False, encoding="utf-8-sig")
    except (pd.errors.ParserError, UnicodeDecodeError, pd.errors.EmptyDataError) as exc:
        raise ValueError(f"{path}: can't be read as {'TSV' if sep == chr(9) else 'CSV'}: "
                         f"{str(exc).strip()}") from None
    return df, False


def _cell(value: Any) -> tuple[float | None, str]:
    """(number, problem): a finite number and ``""``, or None and what is wrong."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None, "an empty cell"
    if isinstance(value, bool):
        return None, f"{value!r} is not a number"
    if isinstance(value, (int, float)):
        x = float(value)
    else:
        text = str(value).strip()
        if not text:
            return None, "an empty cell"
        try:
            x = float(text)
        except ValueError:
            return None, f"{text!r} is not a number"
    if math.isnan(x):
        return None, "NaN (a number is needed)"
    if math.isinf(x):
        return None, f"{x} is not a finite number"
    return x, ""


def _condition(name: str, value: Any, si_unit: str, where: str) -> float:
    if isinstance(value, bool):
        raise ValueError(f"{where}: {value!r} is not a number")
    if isinstance(value, (int, float)):
        x = float(value)
        if not math.isfinite(x):
            raise ValueError(f"{where}: {value!r} is not a finite number")
        return x
    m = _NUMBER_UNIT.match(str(value))
    if not m:
        raise ValueError(f"{where}: {value!r} is not a number (optionally with a unit, "
                         f"e.g. '2.5 kHz')")
    x, unit = float(m.group(1)), m.group(2)
    return convert_unit(x, unit, si_unit, where) if unit else x


def read_lab_file(req: ImportRequest) -> ImportedRun:
    """Read and check one lab file; ``ValueError`` (file, line, column, what is allowed) on bad
    input, ``FileNotFoundError`` for a missing file."""
    path = Path(req.path)
    known = kinds()
    if req.kind not in known:
        raise ValueError(f"{path}: kind {req.kind!r} is not importable; kinds: "
                         f"{', '.join(known)}")
    proto = known[req.kind]
    kind: ImportSpec | None = proto.imports
    assert kind is not None  # kinds() holds only protocols that declare imports
    fields = dict(proto.columns)
    df, excel = _read_table(path, req.sheet)
    # header: name -> (position, unit in the header)
    header: dict[str, tuple[int, str | None]] = {}
    for pos, raw in enumerate(df.columns):
        text = str(raw).strip()
        header[text] = (pos, None)
        m = _HEADER_UNIT.match(text)
        if m and m.group(1) and m.group(1) not in header:
            header[m.group(1)] = (pos, m.group(2).strip())

    def colname(pos: int) -> str:
        name = str(df.columns[pos]).strip()
        return f"column {name!r} ({_excel_letter(pos)})" if excel else f"column {name!r}"

    field_of: dict[int, str] = {}   # file column position -> field
    for col, fld in req.mapping.items():
        where = f"{path}: {req.origin} map {col}={fld}"
        if fld not in fields:
            raise ValueError(f"{where}: unknown field {fld!r} of {req.kind}; fields: "
                             f"{', '.join(fields)}")
        if col not in header:
            raise ValueError(f"{where}: the file has no column {col!r}; columns: "
                             f"{', '.join(repr(str(c)) for c in df.columns)}")
        pos = header[col][0]
        if pos in field_of and field_of[pos] != fld:
            raise ValueError(f"{where}: column {col!r} is already mapped to {field_of[pos]}")
        if fld in field_of.values() and field_of.get(pos) != fld:
            raise ValueError(f"{where}: field {fld} is mapped from two columns")
        field_of[pos] = fld
    for name, (pos, _) in header.items():
        if name in fields and pos not in field_of and name not in field_of.values():
            field_of[pos] = name
    for col in req.units:
        if col not in header or header[col][0] not in field_of:
            raise ValueError(f"{path}: {req.origin} units {col}={req.units[col]}: no mapped "
                             f"column {col!r}; mapped columns: "
                             f"{', '.join(repr(str(df.columns[p])) for p in field_of) or '(none)'}")
    column_of = {fld: pos for pos, fld in field_of.items()}

    constants: dict[str, float] = {}
    bench: dict[str, Any] = {}
    for name, value in req.conditions.items():
        where = f"{path}: {req.origin} set {name}={value}"
        if name in BENCH_SETTINGS:
            if name == "motor":
                bench[name] = str(value)
                continue
            v = _condition(name, value, BENCH_SETTINGS[name], where)
            if v < 0:
                raise ValueError(f"{where}: must be >= 0 N")
            bench[name] = v
            continue
        if name not in fields:
            raise ValueError(f"{where}: unknown name {name!r}; allowed: the fields of "
                             f"{req.kind} ({', '.join(fields)}) and {', '.join(BENCH_SETTINGS)}")
        if name in column_of:
            raise ValueError(f"{where}: {name} is also given by the file's "
                             f"{colname(column_of[name])}; give it once")
        v = _condition(name, value, fields[name], where)
        if name in kind.nonnegative and v < 0:
            raise ValueError(f"{where}: {name} = {v:g} {fields[name]} is negative; it must "
                             f"be >= 0")
        if name in kind.choices and v not in kind.choices[name]:
            raise ValueError(f"{where}: {name} must be {_choice_text(kind.choices[name])}")
        constants[name] = v
    for name, v in kind.defaults.items():
        if name not in column_of and name not in constants:
            constants[name] = v

    missing = [f for f in kind.required if f not in column_of and f not in constants]
    if missing:
        need = ", ".join(f"{f} ({fields[f]})" for f in missing)
        raise ValueError(f"{path}: required field(s) missing for kind {req.kind}: {need}; map a "
                         f"column (--map COLUMN=FIELD) or give a constant (--set FIELD=VALUE); "
                         f"columns in the file: "
                         f"{', '.join(repr(str(c)) for c in df.columns) or '(none)'}")

    factors: dict[int, tuple[float, str]] = {}
    for pos, fld in field_of.items():
        name = str(df.columns[pos]).strip()
        unit = req.units.get(name)
        bare = next((h for h, (p, u) in header.items() if p == pos and u is not None), None)
        if unit is None and bare is not None:
            unit = req.units.get(bare)
        origin = f"{req.origin} units"
        if unit is None:
            unit, origin = header[name][1] if header[name][1] is not None else None, "header"
            if unit is None and bare is not None:
                unit = header[bare][1]
        if unit is None:
            factors[pos] = (1.0, fields[fld])
        else:
            where = (f"{path}: {colname(pos)} (field {fld}, {fields[fld]}), unit from the "
                     f"{origin}")
            factors[pos] = (convert_unit(1.0, unit, fields[fld], where), unit)

    rows: list[dict[str, float]] = []
    lines: list[int] = []
    for idx in range(len(df)):
        cells = df.iloc[idx]
        if all(_cell(c)[1] == "an empty cell" for c in cells):
            continue  # a blank line
        line = idx + 2  # line 1 is the header
        where = f"{path}, {'row' if excel else 'line'} {line}"
        row: dict[str, float] = {}
        for pos, fld in field_of.items():
            x, problem = _cell(cells.iloc[pos])
            if x is None:
                raise ValueError(f"{where}, {colname(pos)} (field {fld}): {problem}")
            x *= factors[pos][0]
            if fld in kind.nonnegative and x < 0:
                raise ValueError(f"{where}, {colname(pos)}: {fld} = {x:g} {fields[fld]} is "
                                 f"negative; it must be >= 0")
            if fld in kind.choices and x not in kind.choices[fld]:
                raise ValueError(f"{where}, {colname(pos)}: {fld} {x:g} must be "
                                 f"{_choice_text(kind.choices[fld])}")
            row[fld] = x
        row.update(constants)
        rows.append(row)
        lines.append(line)
    if not rows:
        raise ValueError(f"{path}: no data rows below the header")

    key_fields = [next((f for f in alts if f in column_of or f in constants), alts[-1])
                  for alts in kind.key]
    seen: dict[tuple[float, ...], int] = {}
    for row, line in zip(rows, lines):
        key = tuple(row.get(f, math.nan) for f in key_fields)
        if key in seen:
            what = ", ".join(f"{f} = {v:g} {fields[f]}" for f, v in zip(key_fields, key))
            cols = ", ".join(colname(column_of[f]) if f in column_of else f"--set {f}"
                             for f in key_fields)
            raise ValueError(f"{path}, {'row' if excel else 'line'} {line}: duplicated point "
                             f"({cols}): {what} is already on {'row' if excel else 'line'} "
                             f"{seen[key]}")
        seen[key] = line

    param_names = {p.name for p in proto.params}
    parameters = {k: v for k, v in constants.items() if k in param_names}
    source = {
        "file": path.name, "path": os.fspath(path), "sha256": sha256_of(path),
        "sheet": (req.sheet if req.sheet is not None else "(first)") if excel else None,
        "kind": req.kind, "format": "excel" if excel else path.suffix.lower().lstrip("."),
        "mapping": {fld: str(df.columns[pos]).strip() for pos, fld in field_of.items()},
        "units": {str(df.columns[pos]).strip(): factors[pos][1] for pos in field_of},
        "conditions": {k: req.conditions[k] for k in req.conditions},
        "constants_si": constants,
        "ignored_columns": [str(c) for p, c in enumerate(df.columns) if p not in field_of],
        "lines": [lines[0], lines[-1]], "origin": req.origin,
    }
    return ImportedRun(req.kind, fields, rows, parameters, _bench_text(path, bench), source)


def _bench_text(path: Path, bench: Mapping[str, Any]) -> str:
    """A minimal bench text for the run: what is known about the instruments (read by
    :func:`labrig.fit.data.bench_settings`)."""
    lines = [f"# labrig import of {path.name}: no bench file; instrument facts given with --set"]
    if "motor" in bench:
        lines += ["[bench]", f"motor = {bench['motor']!r}".replace("'", '"')]
    cell = {k[len("load_cell_"):]: v for k, v in bench.items() if k.startswith("load_cell_")}
    if cell:
        lines.append("[load_cell]")
        lines += [f"{k} = {v!r}" for k, v in cell.items()]
    return "\n".join(lines) + "\n"


def parse_pairs(items: Sequence[str], option: str) -> dict[str, str]:
    """``NAME=VALUE`` items of a repeatable option; ``ValueError`` naming the bad one."""
    out: dict[str, str] = {}
    for item in items or ():
        name, sep, value = item.rpartition("=") if option == "--map" else item.partition("=")
        if not sep or not name.strip() or not value.strip() and option != "--units":
            raise ValueError(f"{option} {item!r}: expected {'COLUMN=FIELD' if option == '--map' else 'COLUMN=UNIT' if option == '--units' else 'NAME=VALUE'}")
        if name.strip() in out:
            raise ValueError(f"{option} {item!r}: {name.strip()!r} given twice")
        out[name.strip()] = value.strip()
    return out


def _table(raw: Any, where: str) -> dict[str, Any]:
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise ValueError(f"{where} must be a table, got {type(raw).__name__}")
    return dict(raw)


def read_spec(spec_path: Path, defaults: ImportRequest | None = None) -> list[ImportRequest]:
    """The import requests of a TOML spec file: top-level ``kind``, ``sheet``, ``map``,
    ``units``, ``set`` apply to every ``[[file]]`` (``path`` relative to the spec file), whose
    own keys override them."""
    spec_path = Path(spec_path)
    if not spec_path.exists():
        raise FileNotFoundError(f"{spec_path}: no such spec file")
    try:
        raw = tomllib.loads(spec_path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{spec_path}: not valid TOML: {exc}") from None
    allowed = {"kind", "sheet", "map", "units", "set", "file"}
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise ValueError(f"{spec_path}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    files = raw.get("file")
    if not isinstance(files, list) or not files:
        raise ValueError(f"{spec_path}: needs at least one [[file]] table with a path")
    out = []
    for i, entry in enumerate(files, start=1):
        where = f"{spec_path}: file #{i}"
        if not isinstance(entry, dict):
            raise ValueError(f"{where} must be a table")
        bad = sorted(set(entry) - (allowed - {"file"} | {"path"}))
        if bad:
            raise ValueError(f"{where}: unknown key(s) {bad}; allowed: path, kind, sheet, map, "
                             f"units, set")
        if not isinstance(entry.get("path"), str):
            raise ValueError(f"{where}: needs path = \"FILE\"")
        kind = entry.get("kind", raw.get("kind", defaults.kind if defaults else None))
        if not isinstance(kind, str):
            raise ValueError(f"{where}: needs kind (one of {', '.join(kinds())})")
        merged = {}
        for key in ("map", "units", "set"):
            top = _table(raw.get(key), f"{spec_path}: {key}")
            own = _table(entry.get(key), f"{where}: {key}")
            merged[key] = {**top, **own}
        for key in ("map", "units"):
            for k, v in merged[key].items():
                if not isinstance(v, str):
                    raise ValueError(f"{where}: {key}.{k} must be text, got {v!r}")
        sheet = entry.get("sheet", raw.get("sheet"))
        out.append(ImportRequest(path=(spec_path.parent / entry["path"]), kind=kind,
                                 mapping=merged["map"], units=merged["units"],
                                 conditions=merged["set"],
                                 sheet=None if sheet is None else str(sheet),
                                 origin=f"spec {spec_path.name} file #{i}"))
    return out


def write_runs(archive_path: str | os.PathLike[str], runs: Sequence[ImportedRun]) -> list[str]:
    """Append the checked runs to the archive (created if missing), each ``complete`` with
    mode ``imported``; returns the run names. On a failure while writing, the runs written so
    far are removed again (and a file this call created is deleted)."""
    from labrig import store

    path = Path(archive_path)
    existed = path.exists()
    written: list[str] = []
    writers: list[Any] = []
    try:
        with store.open(path, "a") as archive:
            try:
                for r in runs:
                    w = archive.new_run(r.protocol, r.parameters, mode="imported",
                                        bench_text=r.bench_text, columns=r.columns,
                                        source=r.source, staged=True)
                    writers.append(w)
                    written.append(w.name)
                    for row in r.rows:
                        w.add_point(row)
                    summary = _summary(r)
                    if summary:
                        w.set_summary(summary)
                    w.finish("complete")
            except BaseException:
                for w in writers:
                    archive.discard_run(w)
                raise
    except BaseException:
        if not existed and path.exists():
            path.unlink()
        raise
    return written


def _summary(r: ImportedRun) -> dict[str, Any]:
    """The protocol's derived results (peak frequency, stall force, ...) of the imported points."""
    df = pd.DataFrame(r.rows, columns=list(r.columns))
    try:
        return dict(kinds()[r.protocol].from_values({}).summarize(df))
    except (ValueError, KeyError, IndexError, TypeError):
        return {}


def import_files(requests: Sequence[ImportRequest], archive_path: str | os.PathLike[str]
                 ) -> list[tuple[str, ImportedRun]]:
    """Read and check every request, then write them all (nothing is written if any is bad)."""
    target = Path(archive_path)
    checked = []
    for req in requests:
        if Path(req.path).resolve() == target.resolve():
            raise ValueError(f"{req.path}: is the output archive itself")
        checked.append(read_lab_file(req))
    if target.exists():  # refuse a bad archive before anything is written
        from labrig import store
        try:
            store.open(target, "r").close()
        except OSError as exc:
            raise ValueError(f"{target} can't be opened as a labrig archive: {exc}") from None
    names = write_runs(target, checked)
    return list(zip(names, checked))
