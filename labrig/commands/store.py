"""``labrig show`` and ``labrig export``: look into an archive file without writing Python.

``labrig show FILE`` lists the runs (protocol, status, mode, point and trace counts, UTC start),
fits and sweeps (status, variants done of the total, inputs and outputs with their units).
``labrig show FILE RUN --snapshot`` (or just ``RUN``) prints the run's settings snapshot, every
instrument's settings as read back at the run's first point (instrument, setting, value,
unit); ``labrig show FILE RUN --diff OTHER`` prints the settings that differ between the two
runs and those only one has.
``labrig export FILE --csv DIR`` writes ``DIR/<run>.csv`` (the points table, one row per point)
and ``DIR/<run>.json`` (the run's attributes, column units and trace channels).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Callable, TypedDict, TypeVar

from labrig import store
from labrig.errors import ArchiveDamaged
from labrig.store.snapshot import SettingsSnapshot
from labrig.store.sweeps import SweepSummary, sweep_names, sweep_summary


SHOW_DESCRIPTION = (
    "List an archive's runs (protocol, status, mode, point and trace counts, UTC start, "
    "checksum state), fits and sweeps (status, variants done of the total, inputs and outputs "
    "with their units), and any part that is damaged or was left half-built by a stopped "
    "writer; with a RUN, --snapshot prints its instruments' settings as read back at its first "
    "point and --diff OTHER the settings that differ between the two runs; --json prints the "
    "listing as JSON. Exit 2 if a part is damaged (labrig check "
    "--repair moves it to lost+found).")
EXPORT_DESCRIPTION = (
    "Export an archive's runs (every run, or those named with --run): DIR/<run>.csv holds the "
    "points table, one row per point, and DIR/<run>.json the run's attributes, column units "
    "and trace channels.")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``show`` and ``export`` to the ``labrig`` parser."""
    s = subparsers.add_parser("show", help="list an archive's runs, fits and sweeps, or a run's "
                              "settings",
                              description=SHOW_DESCRIPTION)
    s.add_argument("file", type=Path, help="archive (.h5) file")
    s.add_argument("run", nargs="?", metavar="RUN",
                   help="a run (run-0001): print its settings snapshot (--snapshot) or compare "
                        "it with another run (--diff)")
    what = s.add_mutually_exclusive_group()
    what.add_argument("--snapshot", action="store_true",
                      help="the run's instrument settings as read back at its first point "
                           "(the default with RUN)")
    what.add_argument("--diff", metavar="OTHER",
                      help="the settings that differ between RUN and the run OTHER, and those "
                           "only one of them has")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s.set_defaults(func=run_show)

    e = subparsers.add_parser("export", help="export runs' points to CSV and attributes to JSON",
                              description=EXPORT_DESCRIPTION)
    e.add_argument("file", type=Path, help="archive (.h5) file")
    e.add_argument("--csv", required=True, type=Path, metavar="DIR",
                   help="output directory (created if missing)")
    e.add_argument("--run", action="append", metavar="NAME",
                   help="export only this run (repeatable; default: every run)")
    e.set_defaults(func=run_export)


T = TypeVar("T")


class RunRow(TypedDict):
    """One run in ``labrig show`` (``--json``: ``runs``)."""

    run: str
    protocol: str
    status: str
    mode: str
    points: int
    traces: int
    started_utc: object
    checksum: str


class FitRow(TypedDict):
    """One fit in ``labrig show`` (``--json``: ``fits``)."""

    name: str
    model_version: str
    runs_used: list[str]
    created_utc: str


class Listing(TypedDict):
    """``labrig show FILE --json`` (besides ``file``): runs, fits, sweeps, the damaged parts
    (HDF5 path, detail) and the half-built ones (HDF5 paths)."""

    runs: list[RunRow]
    fits: list[FitRow]
    sweeps: list[SweepSummary]
    damaged: list[dict[str, str]]
    half_built: list[str]


def _summary(run: store.Run) -> RunRow:
    return {"run": run.name, "protocol": run.protocol, "status": run.status, "mode": run.mode,
            "points": run.n_points, "traces": run.n_traces,
            "started_utc": run.attrs.get("started_utc", ""), "checksum": run.verify().state}


def _open(path: Path) -> store.Archive:
    try:
        return store.open(path, "r")
    except BlockingIOError as exc:
        raise ValueError(exc.strerror or str(exc)) from None
    except OSError as exc:
        if isinstance(exc, FileNotFoundError):
            raise
        raise ValueError(f"{path} can't be read as HDF5: {exc}") from None


def _listing(archive: store.Archive) -> Listing:
    """Runs, fits, sweeps, and the parts that are damaged or half-built (not raised: listed)."""
    from labrig.store.fits import read_fit

    damaged: list[dict[str, str]] = []

    def attempt(fn: Callable[..., T], *a: object) -> T | None:
        try:
            return fn(*a)
        except ArchiveDamaged as exc:
            damaged.append({"path": exc.h5path, "detail": exc.detail})
            return None

    rows: list[RunRow] = []
    for run in attempt(lambda: archive.runs) or []:
        row = attempt(_summary, run)
        if row is not None:
            rows.append(row)
    fits: list[FitRow] = []
    fits_group = archive.h5["fits"]
    for name in attempt(lambda: list(fits_group.keys())) or []:
        f = attempt(read_fit, fits_group, name)
        if f is not None:
            used = f["runs_used"]   # read_fit: the text attributes as str, runs_used a list
            fits.append({"name": str(f["name"]), "model_version": str(f["model_version"]),
                         "runs_used": [str(r) for r in used] if isinstance(used, list) else [],
                         "created_utc": str(f["created_utc"])})
    fits.sort(key=lambda f: (f["created_utc"], f["name"]))
    sweeps = [sw for sw in (attempt(sweep_summary, archive.h5, n)
                            for n in attempt(sweep_names, archive.h5) or []) if sw is not None]
    from labrig.store.check import check_open

    seen = {d["path"] for d in damaged}
    damaged += [{"path": f.path, "detail": f.detail} for f in check_open(archive).findings
                if f.kind == "damaged" and f.path not in seen]
    half_built = attempt(archive.half_built) or []
    return {"runs": rows, "fits": fits, "sweeps": sweeps, "damaged": damaged,
            "half_built": half_built}


def run_show(args: argparse.Namespace) -> int:
    if args.run is not None or args.snapshot or args.diff is not None:
        return _show_run(args)
    with _open(args.file) as archive:
        listing = _listing(archive)
    rows, fits, sweeps = listing["runs"], listing["fits"], listing["sweeps"]
    damaged, half_built = listing["damaged"], listing["half_built"]
    if args.json:
        print(json.dumps({"file": str(args.file), **listing}, indent=2))
    else:
        print(f"{args.file}: {len(rows)} run(s), {len(fits)} fit(s), {len(sweeps)} sweep(s)")
        if rows:
            table: list[Mapping[str, object]] = [r for r in rows]
            keys = list(table[0])
            width = {k: max(len(k), *(len(str(r[k])) for r in table)) for k in keys}
            print("  ".join(k.ljust(width[k]) for k in keys).rstrip())
            for r in table:
                print("  ".join(str(r[k]).ljust(width[k]) for k in keys).rstrip())
        for f in fits:
            print(f"fit {f['name']}: model {f['model_version']}, runs "
                  f"{', '.join(f['runs_used'])}, {f['created_utc']}")
        for sw in sweeps:
            print(_sweep_lines(sw))
        for path in half_built:
            print(f"half-built {path}: left by a writer that was stopped (not read; `labrig "
                  f"check --repair` moves it to lost+found)")
        for d in damaged:
            print(f"damaged {d['path']}: {d['detail']}")
    if damaged:
        print(f"labrig: error: {args.file}: {len(damaged)} damaged part(s), first "
              f"{damaged[0]['path']}: {damaged[0]['detail']} (`labrig check --repair "
              f"{args.file}` moves them to lost+found)", file=sys.stderr)
        return 2
    return 0


#: a table cell longer than this is cut, ending in "..." (--json prints it whole)
MAX_CELL = 60


def _cell(text: str) -> str:
    return text if len(text) <= MAX_CELL else text[:MAX_CELL - 3] + "..."


def _table(rows: list[dict[str, str]], keys: list[str], headers: list[str]) -> list[str]:
    """Rows as aligned text lines under ``headers`` (long cells cut to :data:`MAX_CELL`)."""
    rows = [{k: _cell(r[k]) for k in keys} for r in rows]
    width = [max(len(h), *(len(r[k]) for r in rows)) for k, h in zip(keys, headers)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(headers, width)).rstrip()]
    lines += ["  ".join(r[k].ljust(w) for k, w in zip(keys, width)).rstrip() for r in rows]
    return lines


def _snapshots(archive: store.Archive, name: str) -> tuple[store.Run, list[SettingsSnapshot]]:
    run = archive.run(name)   # ValueError naming the run and the runs there
    return run, run.settings_snapshots


def _session_line(run: store.Run, snap: SettingsSnapshot) -> str:
    n_settings = sum(len(e.get("settings", {})) for e in snap["instruments"].values())
    n_failed = sum("error" in i for e in snap["instruments"].values()
                   for i in e.get("settings", {}).values())
    where = "its first point" if snap.get("session", 1) == 1 else "the first point of resume " \
        f"{snap.get('session', 1) - 1}"
    return (f"{run.name} ({run.protocol}, {run.mode}): settings read back at {where} (point "
            f"{snap.get('point', 0)}), {snap.get('taken_utc', '')}; "
            f"{len(snap['instruments'])} instrument(s), {n_settings} setting(s)"
            + (f", {n_failed} not read" if n_failed else "")
            + (f"; {snap['error']}" if snap.get("error") else ""))


def _show_run(args: argparse.Namespace) -> int:
    """``show FILE RUN [--snapshot | --diff OTHER]``."""
    from labrig.store import snapshot

    with _open(args.file) as archive:
        if args.run is None:
            flag = "--snapshot" if args.snapshot else f"--diff {args.diff}"
            raise ValueError(f"show {flag} needs the run: labrig show {args.file} RUN {flag} "
                             f"(runs: {', '.join(archive.run_names) or '(none)'})")
        run, snaps = _snapshots(archive, args.run)
        if args.diff is not None:
            other, others = _snapshots(archive, args.diff)
            missing = [r.name for r, s in ((run, snaps), (other, others)) if not s]
            if missing:
                print(f"{args.file}: {' and '.join(missing)}: {snapshot.NO_SNAPSHOT}; no settings to "
                      "compare")
                return 0
            rows = snapshot.diff(snaps[0], others[0])
            if args.json:
                print(json.dumps({"file": str(args.file), "a": run.name, "b": other.name,
                                  "differences": rows}, indent=2))
                return 0
            counts = {k: sum(r["kind"] == k for r in rows) for k in ("differs", "only a",
                                                                    "only b")}
            print(f"{args.file}: {run.name} vs {other.name}: {counts['differs']} setting(s) "
                  f"differ, {counts['only a']} only in {run.name}, {counts['only b']} only in "
                  f"{other.name}")
            if rows:
                shown = [{**r, "a": r["a"] or "-", "b": r["b"] or "-"} for r in rows]
                for line in _table(shown, ["instrument", "setting", "a", "b", "unit"],
                                   ["instrument", "setting", run.name, other.name, "unit"]):
                    print(line)
            return 0
        if not snaps:
            print(f"{args.file} {run.name}: {snapshot.NO_SNAPSHOT}")
            return 0
        if args.json:
            print(json.dumps({"file": str(args.file), "run": run.name, "snapshots": snaps},
                             indent=2))
            return 0
        for i, snap in enumerate(snaps):
            if i:
                print()
            print(_session_line(run, snap))
            rows = snapshot.rows(snap)
            if rows:
                for line in _table(rows, ["instrument", "setting", "value", "unit"],
                                   ["instrument", "setting", "value", "unit"]):
                    print(line)
    return 0


def _sweep_lines(sw: SweepSummary) -> str:
    """``sweep NAME: status, done/total variants ...`` then its inputs and outputs with units."""
    inputs = [f"{k} [{i['unit']}] {i['n_values']} value{'s' * (i['n_values'] != 1)}"
              + (f" {i['min']:g}..{i['max']:g}" if i["n_values"] > 1 else f" {i['min']:g}")
              for k, i in sw["inputs"].items()]
    outputs = [f"{k} [{u}]" for k, u in sw["outputs"].items()]
    return (f"sweep {sw['sweep']}: {sw['status']}, {sw['variants_done']}/{sw['n_variants']} "
            f"variants done ({sw['chunks_done']}/{sw['n_chunks']} chunks), {sw['sampling']}, "
            f"{sw['created_utc']}\n  inputs:  {', '.join(inputs) or '(none: one variant)'}"
            f"\n  outputs: {', '.join(outputs)}")


def run_export(args: argparse.Namespace) -> int:
    with _open(args.file) as archive:
        runs = [archive.run(n) for n in args.run] if args.run else archive.runs
        if args.csv.exists() and not args.csv.is_dir():
            raise ValueError(f"--csv {args.csv} is a file; give a directory (created if "
                             "missing)")
        args.csv.mkdir(parents=True, exist_ok=True)
        for run in runs:
            df = run.points
            csv_path = args.csv / f"{run.name}.csv"
            df.to_csv(csv_path, index_label="point")
            meta = {"file": str(args.file), "run": run.name, **run.attrs,
                    "n_points": run.n_points, "n_traces": run.n_traces,
                    "units": df.attrs["units"], "trace_channels": run.trace_channels,
                    "points_csv": csv_path.name}
            json_path = args.csv / f"{run.name}.json"
            json_path.write_text(json.dumps(meta, indent=2) + "\n")
            print(f"{run.name}: {run.n_points} points -> {csv_path}, {json_path}")
    return 0
