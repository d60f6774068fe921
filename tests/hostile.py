"""Helpers of the hostile-input suite: a small archive with every kind of part, ways to damage
it, and the command line run in-process with its outcome classified."""

from __future__ import annotations

import contextlib
import io
import shutil
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from labrig import store
from labrig.cli import main
from labrig.store import sweeps as SW

PRELOAD_COLUMNS = {"preload_target_n": "N", "preload_n": "N", "preload_sigma_n": "N",
                   "direction": "1", "velocity_m_s": "m/s", "velocity_sigma_m_s": "m/s",
                   "spread_m_s": "m/s", "frequency_hz": "Hz", "vpp_v": "V", "offset_v": "V",
                   "operator_override": "1"}
LAB_CSV = ("preload_n,velocity_m_s,velocity_sigma_m_s,frequency_hz,vpp_v,offset_v\n"
           + "".join(f"{1 + i},{0.01 - 0.001 * i},1e-4,2500,100,50\n" for i in range(6)))
SWEEP_ATTRS = {"sampling": "grid", "grid_shape": [4], "motor": "paper", "base_motor": {},
               "fixed": {}, "sim": {}, "spec_text": "", "spec_source": "test"}

#: parts of the base archive: the complete run, the incomplete run, the imported run, the
#: fit, the sweep (``file``: the file as a whole)
COMPLETE, INCOMPLETE, IMPORTED = "/runs/run-0001", "/runs/run-0002", "/runs/run-0003"
FIT, SWEEP = "/fits/fit-0001", "/sweeps/sw"


def preload_row(i: int) -> dict[str, float]:
    return {"preload_n": 1.0 + i, "preload_target_n": 1.0 + i, "velocity_m_s": 0.01 - 1e-3 * i,
            "velocity_sigma_m_s": 1e-4, "frequency_hz": 2500.0, "vpp_v": 100.0,
            "offset_v": 50.0, "direction": 1.0}


def write_complete_run(archive: store.Archive, n: int = 8) -> None:
    w = archive.new_run("preload", {}, mode="bench", columns=PRELOAD_COLUMNS,
                        trace_channels={"v": "m/s"})
    for i in range(n):
        w.add_point(preload_row(i), trace={"v": np.sin(np.arange(64) * 0.1 * (i + 1))},
                    trace_dt_s=1e-6)
    w.set_summary({"best_preload_n": 1.0})
    w.add_wire_log("2026-01-01T00:00:00.000000Z INFO labrig.run start\n")
    w.finish("complete")


def write_fit(archive: store.Archive, name: str = "fit-0001") -> None:
    archive.write_fit(name, {"chi2": 1.0, "correlation": np.eye(2),
                             "residuals": {"run-0001": [{"kind": "velocity", "data": 1.0,
                                                         "used": True}, {"kind": "velocity"}]}},
                      ["run-0001"], "v1", array_attrs={"correlation": {"names": ["a", "b"]}})


def write_sweep(h5: h5py.File, name: str = "sw") -> None:
    SW.create_sweep(h5, name, inputs={"k_n_per_m": (np.linspace(1, 2, 4), "N/m")},
                    outputs={"v_m_s": "m/s"}, chunk=2, attrs=SWEEP_ATTRS)
    g = h5[SW.SWEEPS_GROUP][name]
    w = SW.SweepWriter(g, session=0)
    w.write_chunk(0, {"v_m_s": np.array([1.0, 2.0]), "wall_s": 0.1, "simulated_s": 1.0})


def build_base(path: Path, work: Path) -> Path:
    """The base archive (complete, incomplete and imported run, a fit, a sweep); returns the
    lab CSV file it imported."""
    with store.open(path, "a") as a:
        write_complete_run(a)
        w = a.new_run("preload", {}, mode="bench", columns=PRELOAD_COLUMNS)
        for i in range(3):
            w.add_point(preload_row(i))
        write_fit(a)
        write_sweep(a.h5)
    csv = work / "lab.csv"
    csv.write_text(LAB_CSV)
    rc, _, err, _ = run_cli(["import", str(csv), "--kind", "preload", "--out", str(path)])
    assert rc == 0, err
    return csv


# --- damage ------------------------------------------------------------------------------
def _h5(fn: Callable[[h5py.File], None]) -> Callable[[Path], None]:
    def damage(path: Path) -> None:
        with h5py.File(path, "r+") as f:
            fn(f)
    return damage


def _truncate(fraction: float) -> Callable[[Path], None]:
    def damage(path: Path) -> None:
        with open(path, "r+b") as fh:
            fh.truncate(int(path.stat().st_size * fraction))
    return damage


def _flip_points(run: str) -> Callable[[Path], None]:
    def damage(path: Path) -> None:
        with h5py.File(path, "r") as f:
            offset = f[f"{run}/points"].id.get_chunk_info(0).byte_offset
        with open(path, "r+b") as fh:
            fh.seek(offset + 9)
            b = fh.read(1)
            fh.seek(offset + 9)
            fh.write(bytes([b[0] ^ 0x40]))
    return damage


def _set(obj: str, key: str, value: object) -> Callable[[Path], None]:
    def fn(f: h5py.File) -> None:
        f[obj].attrs[key] = value
    return _h5(fn)


def _del_attr(obj: str, key: str) -> Callable[[Path], None]:
    def fn(f: h5py.File) -> None:
        del f[obj].attrs[key]
    return _h5(fn)


def _del(obj: str) -> Callable[[Path], None]:
    def fn(f: h5py.File) -> None:
        del f[obj]
    return _h5(fn)


def _replace(obj: str, data: object) -> Callable[[Path], None]:
    def fn(f: h5py.File) -> None:
        del f[obj]
        f[obj] = data
    return _h5(fn)


def _no_trace_index(f: h5py.File) -> None:
    old = f[f"{COMPLETE}/points"][()]
    names = [n for n in old.dtype.names if n != "trace_index"]
    new = np.zeros(old.shape, dtype=[(n, old.dtype[n]) for n in names])
    for n in names:
        new[n] = old[n]
    units = f[f"{COMPLETE}/points"].attrs["units"]
    del f[f"{COMPLETE}/points"]
    f[f"{COMPLETE}/points"] = new
    f[f"{COMPLETE}/points"].attrs["units"] = units


def _zero_checksum(f: h5py.File) -> None:
    ds = f[f"{COMPLETE}/points"]
    rows = ds[()]
    rows["row_checksum"][2] = 0
    ds[...] = rows


@dataclass(frozen=True)
class Damage:
    """One way to damage the base archive: ``part`` it hits, ``fatal``: the part's data can't
    be read (every command reading it must fail), else only ``check`` / ``show`` must see it."""

    name: str
    part: str
    apply: Callable[[Path], None]
    fatal: bool = True


DAMAGES = [
    Damage("truncated to 60 %", "file", _truncate(0.6)),
    Damage("truncated to 20 %", "file", _truncate(0.2)),
    Damage("truncated to 1 KiB", "file", lambda p: _truncate(1024 / p.stat().st_size)(p)),
    Damage("format attribute missing", "file", _del_attr("/", "format")),
    Damage("format attribute an integer", "file", _set("/", "format", 7)),
    Damage("runs group missing", "file", _del("/runs")),
    Damage("runs is a dataset", "file", _replace("/runs", np.arange(3))),
    Damage("flipped byte in points", COMPLETE, _flip_points(COMPLETE)),
    Damage("flipped byte in incomplete points", INCOMPLETE, _flip_points(INCOMPLETE), False),
    Damage("status an integer", COMPLETE, _set(COMPLETE, "status", 3)),
    Damage("status not allowed", COMPLETE, _set(COMPLETE, "status", "done")),
    Damage("status missing", COMPLETE, _del_attr(COMPLETE, "status")),
    Damage("mode an integer", COMPLETE, _set(COMPLETE, "mode", 1), False),
    Damage("parameters not JSON", COMPLETE, _set(COMPLETE, "parameters", "{bad")),
    Damage("started_utc an integer", COMPLETE, _set(COMPLETE, "started_utc", 5), False),
    Damage("ended_utc empty in a complete run", COMPLETE, _set(COMPLETE, "ended_utc", ""),
           False),
    Damage("points missing", COMPLETE, _del(f"{COMPLETE}/points")),
    Damage("points not compound", COMPLETE, _replace(f"{COMPLETE}/points", np.arange(8.0))),
    Damage("points without trace_index", COMPLETE, _h5(_no_trace_index)),
    Damage("points units missing", COMPLETE, _del_attr(f"{COMPLETE}/points", "units")),
    Damage("points units not JSON", COMPLETE, _set(f"{COMPLETE}/points", "units", "{'a")),
    Damage("row_checksum zeroed", COMPLETE, _h5(_zero_checksum)),
    Damage("traces missing", COMPLETE, _del(f"{COMPLETE}/traces/v"), False),
    Damage("run is a dataset", COMPLETE, _replace(COMPLETE, np.arange(2))),
    Damage("incomplete run: status an integer", INCOMPLETE, _set(INCOMPLETE, "status", 0)),
    Damage("incomplete run: points missing", INCOMPLETE, _del(f"{INCOMPLETE}/points")),
    Damage("imported run: source not JSON", IMPORTED, _set(IMPORTED, "source", "{")),
    Damage("fit: result missing", FIT, _del_attr(FIT, "result")),
    Damage("fit: result not JSON", FIT, _set(FIT, "result", "{bad")),
    Damage("fit: array missing", FIT, _del(f"{FIT}/correlation")),
    Damage("fit: table columns missing", FIT, _del_attr(f"{FIT}/residuals/run-0001", "columns")),
    Damage("fit: runs_used an integer", FIT, _set(FIT, "runs_used", 4)),
    Damage("sweep: n_variants missing", SWEEP, _del_attr(SWEEP, "n_variants")),
    Damage("sweep: status an integer", SWEEP, _set(SWEEP, "status", 2), False),
    Damage("sweep: input missing", SWEEP, _del(f"{SWEEP}/inputs/k_n_per_m")),
    Damage("sweep: complete with a chunk not done", SWEEP, _set(SWEEP, "status", "complete"),
           False),
]


# --- the command line, in-process ---------------------------------------------------------
def run_cli(argv: list[str]) -> tuple[int, str, str, bool]:
    """``(exit status, stdout, stderr, escaped)``: ``escaped`` if an exception left ``main``."""
    out, err = io.StringIO(), io.StringIO()
    escaped = False
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as exc:
            rc = exc.code if isinstance(exc.code, int) else 2
        except BaseException:  # noqa: BLE001 - counted as a traceback
            import traceback

            traceback.print_exc(file=err)
            rc, escaped = 1, True
    return rc, out.getvalue(), err.getvalue(), escaped


@dataclass
class Tally:
    """The suite's counts: tried / clean / traceback / wrong success / lost."""

    counts: Counter = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)

    def add(self, outcome: str, what: str) -> None:
        self.counts["tried"] += 1
        self.counts[outcome] += 1
        if outcome != "clean":
            self.failures.append(f"{outcome}: {what}")

    def line(self, title: str) -> str:
        c = self.counts
        return (f"{title}: tried {c['tried']}, clean {c['clean']}, traceback {c['traceback']}, "
                f"wrong success {c['wrong success']}, lost {c['lost']}")

    def assert_clean(self) -> None:
        bad = {k: v for k, v in self.counts.items() if k not in ("tried", "clean") and v}
        assert not bad, "\n".join(self.failures[:40])


def error_outcome(rc: int, err: str, escaped: bool) -> str | None:
    """``traceback`` for a traceback, an unexpected error (exit 1), or an error that is not one
    ``labrig: error:`` line; None for a clean exit."""
    lines = [ln for ln in err.splitlines() if ln.startswith("labrig: error:")]
    if escaped or "Traceback" in err or rc == 1 or "unexpected" in err:
        return "traceback"
    if rc not in (0, 2, 3, 130, 143):
        return "traceback"
    if rc == 2 and len(lines) != 1:
        return "traceback"
    return None


def copy(src: Path, dst: Path) -> Path:
    shutil.copyfile(src, dst)
    return dst


def intact_points(path: Path, parts: list[str]) -> dict[str, bytes]:
    """Raw bytes of the points of ``parts`` (runs), read with plain h5py (skipping unreadable)."""
    out = {}
    try:
        with h5py.File(path, "r") as f:
            for p in parts:
                try:
                    out[p] = f[f"{p}/points"][()].tobytes()
                except (KeyError, OSError, TypeError, ValueError):
                    pass
    except OSError:
        pass
    return out


#: the writers :func:`run_flow` runs
FLOWS = ("run", "fit", "import", "sweep")


def run_flow(flow: str, path: Path, csv: Path) -> None:
    """One writer of ``path``: a measured run (points with traces, summary, wire log, finish),
    a fit, ``labrig import`` of the lab file, or a sweep (created, two chunks, finished)."""
    if flow == "import":
        rc, _, err, escaped = run_cli(["import", str(csv), "--kind", "preload", "--out",
                                       str(path)])
        if rc == 130 or "KeyboardInterrupt" in err:
            raise KeyboardInterrupt
        assert rc == 0 and not escaped, err
        return
    with store.open(path, "a") as a:
        if flow == "run":
            write_complete_run(a, n=4)
        elif flow == "fit":
            write_fit(a, "fit-0002")
        else:
            write_sweep(a.h5, "sw2")
            g = a.h5["sweeps/sw2"]
            w = SW.SweepWriter(g, session=0)
            w.write_chunk(1, {"v_m_s": np.array([3.0, 4.0]), "wall_s": 0.1,
                              "simulated_s": 1.0})
            w.finish("complete")
