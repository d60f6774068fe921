"""Benchmark of the HDF5 archive's point-by-point, flushed writes.

Workloads (each point flushed before the next, as a run does):
  * traced: 2,000 points of 6 scalars + one 20,000-sample float64 trace (sine + noise),
    vs a raw binary write of the same bytes (open, write, flush per point) and vs naive h5py
    (one resizable dataset per column and one for the trace; resize + write + flush per point);
  * scalar: 20,000 points of 6 scalars only, vs the same two baselines.
Goals: traced labrig within 3x of raw per point and faster than naive h5py; scalar labrig
>= 10,000 points/s; the points checksum (each row's ``row_checksum``, computed as the row is
appended) costs <= 10 % of the traced-point write time, measured against the same writer with
that computation switched off (interleaved runs); ``labrig check`` of a 120 MB archive (1e6
points of 12 columns) in < 3 s, shown against reading the file's bytes and CRC-ing them (the
least a verification can do). Also shown (no goal): the trace compression options on noisy and
on quantized (ADC-like, compressible) traces, with the file size relative to the raw bytes.
Each case is timed ``repeats`` times in a fresh file; the best time is reported.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable

import h5py
import numpy as np

from labrig import store
from labrig.store.provenance import git_commit

N_SCALARS = 6
COLUMNS = {f"c{k}": "V" for k in range(N_SCALARS)}


def noisy_trace(n: int, seed: int = 0) -> np.ndarray:
    """A 1 kHz sine sampled at 1 MHz plus 1 % white noise: noisy float64, as measured."""
    rng = np.random.default_rng(seed)
    t_s = np.arange(n) * 1e-6
    return np.sin(2 * np.pi * 1e3 * t_s) + 0.01 * rng.standard_normal(n)


def quantized_trace(n: int, seed: int = 0) -> np.ndarray:
    """The same signal through a 12-bit, +-5 V ADC (what a scope returns): compressible."""
    return np.round(noisy_trace(n, seed) * 2047) * (10 / 4096)


def raw_write(path: str, n_points: int, trace: np.ndarray | None) -> None:
    scalars = np.arange(N_SCALARS, dtype="<f8")
    with open(path, "wb") as f:
        for _ in range(n_points):
            f.write(scalars.tobytes())
            if trace is not None:
                f.write(trace.tobytes())
            f.flush()


def naive_h5py(path: str, n_points: int, trace: np.ndarray | None) -> None:
    with h5py.File(path, "w") as f:
        cols = [f.create_dataset(c, (0,), maxshape=(None,), dtype="f8") for c in COLUMNS]
        tr = None
        if trace is not None:
            tr = f.create_dataset("trace", (0, trace.size), maxshape=(None, trace.size),
                                  dtype="f8", chunks=(1, trace.size))
        for i in range(n_points):
            for k, ds in enumerate(cols):
                ds.resize((i + 1,))
                ds[i] = float(k)
            if tr is not None:
                tr.resize((i + 1, trace.size))
                tr[i] = trace
            f.flush()


def labrig_write(path: str, n_points: int, trace: np.ndarray | None,
                 compression: str = "auto") -> None:
    values = {c: float(k) for k, c in enumerate(COLUMNS)}
    with store.open(path, "a") as archive:
        w = archive.new_run("bench", {"n_points": n_points}, mode="sim", columns=COLUMNS,
                            trace_channels=None if trace is None else {"u": "V"},
                            trace_compression=compression)
        tr = None if trace is None else {"u": trace}
        dt = None if trace is None else 1e-6
        for _ in range(n_points):
            w.add_point(values, trace=tr, trace_dt_s=dt)
        w.finish("complete")


def without_checksum(fn: Callable[[str], None]) -> Callable[[str], None]:
    """``fn`` with the per-row checksum computation switched off (the baseline: the appender
    is told there is no checksum field, so the field is written as 0)."""
    from labrig.store import h5append

    def call(path: str) -> None:
        real = h5append.TableAppender.__init__

        def init(self, dataset, checksum_field=None):  # type: ignore[no-untyped-def]
            real(self, dataset, None)
        h5append.TableAppender.__init__ = init  # type: ignore[method-assign]
        try:
            fn(path)
        finally:
            h5append.TableAppender.__init__ = real  # type: ignore[method-assign]
    return call


def big_archive(path: str, n_points: int) -> None:
    """An archive with one complete run of ``n_points`` rows of 12 float64 columns (120 bytes a
    row with timestamp, trace_index and row_checksum), written in bulk with the store's row
    checksums."""
    from labrig.store import layout as L
    from labrig.store.checksum import rows_checksum

    columns = {f"c{k}": "V" for k in range(12)}
    with store.open(path, "a") as archive:
        w = archive.new_run("bench", {}, mode="sim", columns=columns)
        ds = archive.h5[f"runs/{w.name}/points"]
        rng = np.random.default_rng(1)
        block = 100_000
        ds.resize((n_points,))
        for i in range(0, n_points, block):
            rows = np.zeros(min(block, n_points - i), dtype=ds.dtype)
            for c in columns:
                rows[c] = rng.standard_normal(rows.size)
            rows[L.TIMESTAMP] = 1.7e9 + np.arange(i, i + rows.size)
            rows[L.TRACE_INDEX] = L.NO_TRACE
            rows[L.ROW_CHECKSUM] = rows_checksum(rows)
            ds[i:i + rows.size] = rows
        w._points = type(w._points)(ds)   # the writer's view of the bulk-written table
        w.finish("complete")


def read_and_crc(path: str) -> None:
    import zlib

    crc = 0
    with open(path, "rb") as f:
        while chunk := f.read(1 << 24):
            crc = zlib.crc32(chunk, crc)


def checksum_pair(fn: Callable[[str], None], directory: str, repeats: int
                  ) -> tuple[float, float]:
    """Best wall times of ``fn`` with and without the row checksum, the two runs alternated
    (so drifts of the machine's load hit both)."""
    on, off = float("inf"), float("inf")
    for r in range(max(repeats, 3)):
        for label, f in (("on", fn), ("off", without_checksum(fn))):
            path = os.path.join(directory, f"pair-{label}-{r}.h5")
            t0 = time.perf_counter()
            f(path)
            t = time.perf_counter() - t0
            os.unlink(path)
            if label == "on":
                on = min(on, t)
            else:
                off = min(off, t)
    return on, off


def best_time(fn: Callable[[str], None], directory: str, repeats: int) -> tuple[float, int]:
    """Best wall time over ``repeats`` fresh files, and the file's size in bytes."""
    best, size = float("inf"), 0
    for r in range(repeats):
        path = os.path.join(directory, f"bench-{r}.bin")
        t0 = time.perf_counter()
        fn(path)
        best = min(best, time.perf_counter() - t0)
        size = os.path.getsize(path)
        os.unlink(path)
    return best, size


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--points", type=int, default=2000, help="traced points (default 2000)")
    p.add_argument("--scalar-points", type=int, default=20000, help="scalar-only points")
    p.add_argument("--samples", type=int, default=20000, help="samples per trace")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--check-points", type=int, default=1_000_000,
                   help="points of the archive `labrig check` verifies (default 1e6: 120 MB)")
    a = p.parse_args([] if argv is None else argv)
    n, ns = a.points, a.scalar_points
    git_commit()             # looked up once per process (cached), not per run: keep it out
    noisy, quant = noisy_trace(a.samples), quantized_trace(a.samples)
    res: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="bench_store-") as d:
        def run(label: str, fn: Callable[[str], None], count: int, per_raw: bool = False,
                n_raw: int = n) -> float:
            t, size = best_time(fn, d, a.repeats)
            raw_bytes = n_raw * (N_SCALARS + a.samples) * 8
            extra = f"  file/raw bytes {size / raw_bytes:.2f}" if per_raw else ""
            print(f"  {label:44s} {t / count * 1e3:8.3f} ms/point{extra}")
            return t / count

        print(f"traced: {n} points x ({N_SCALARS} scalars + {a.samples}-sample float64 trace)")
        res["raw_ms"] = 1e3 * run("raw binary write+flush", lambda f: raw_write(f, n, noisy), n)
        res["naive_ms"] = 1e3 * run("naive h5py", lambda f: naive_h5py(f, n, noisy), n)
        res["labrig_ms"] = 1e3 * run("labrig (default 'auto': none on noisy data)",
                                     lambda f: labrig_write(f, n, noisy), n, per_raw=True)
        with_c, without_c = checksum_pair(lambda f: labrig_write(f, n, noisy), d, a.repeats)
        print(f"  {'labrig, checksum on / off (interleaved)':44s} {with_c / n * 1e3:8.3f} / "
              f"{without_c / n * 1e3:.3f} ms/point")
        res["checksum_on_ms"], res["checksum_off_ms"] = with_c / n * 1e3, without_c / n * 1e3
        m = max(1, n // 4)       # informational cases: fewer points
        print(f"  compression options ({m} points each, no goal):")
        cases = [("lzf", "noisy", noisy), ("gzip", "noisy", noisy), ("auto", "quantized", quant),
                 ("lzf", "quantized", quant), ("none", "quantized", quant)]
        for comp, kind, data in cases:
            res[f"labrig_{comp}_{kind}_ms"] = 1e3 * run(
                f"labrig trace_compression={comp!r}, {kind}",
                lambda f, c=comp, x=data: labrig_write(f, m, x, c), m,
                per_raw=True, n_raw=m)
        print(f"scalar: {ns} points x {N_SCALARS} scalars")
        res["scalar_raw_ms"] = 1e3 * run("raw binary write+flush",
                                         lambda f: raw_write(f, ns, None), ns)
        res["scalar_naive_ms"] = 1e3 * run("naive h5py", lambda f: naive_h5py(f, ns, None), ns)
        res["scalar_labrig_ms"] = 1e3 * run("labrig", lambda f: labrig_write(f, ns, None), ns)
        with_c, without_c = checksum_pair(lambda f: labrig_write(f, ns, None), d, a.repeats)
        print(f"  {'labrig, checksum on / off (interleaved)':44s} {with_c / ns * 1e3:8.3f} / "
              f"{without_c / ns * 1e3:.3f} ms/point")
        res["scalar_checksum_on_ms"] = with_c / ns * 1e3
        res["scalar_checksum_off_ms"] = without_c / ns * 1e3
        from labrig.store.check import check_archive

        big = os.path.join(d, "big.h5")
        big_archive(big, a.check_points)
        size_mb = os.path.getsize(big) / 1e6
        print(f"check: one run of {a.check_points} points, {size_mb:.0f} MB")
        t_raw = min(_timed(lambda: read_and_crc(big)) for _ in range(a.repeats))
        t_check, report = float("inf"), None
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            report = check_archive(big)
            t_check = min(t_check, time.perf_counter() - t0)
        assert report is not None and not report.problems, report
        print(f"  {'read the file + crc32 (baseline)':44s} {t_raw:8.3f} s")
        print(f"  {'labrig check':44s} {t_check:8.3f} s")
        res["check_s"], res["check_raw_s"], res["check_mb"] = t_check, t_raw, size_mb
    res["ratio_vs_raw"] = res["labrig_ms"] / res["raw_ms"]
    res["ratio_vs_naive"] = res["labrig_ms"] / res["naive_ms"]
    res["scalar_points_per_s"] = 1e3 / res["scalar_labrig_ms"]
    res["checksum_share"] = 1 - res["checksum_off_ms"] / res["checksum_on_ms"]
    res["scalar_checksum_share"] = 1 - res["scalar_checksum_off_ms"] / res["scalar_checksum_on_ms"]
    ok = lambda b: "ok" if b else "MISSED"  # noqa: E731
    print(f"checksum share of the traced-point write = {res['checksum_share']:+.1%}   goal <= "
          f"10 %  {ok(res['checksum_share'] <= 0.10)}  (scalar points, no goal: "
          f"{res['scalar_checksum_share']:+.1%})")
    print(f"labrig check, {res['check_mb']:.0f} MB = {res['check_s']:.2f} s   goal < 3 s   "
          f"{ok(res['check_s'] < 3)}  (x{res['check_s'] / res['check_raw_s']:.1f} reading the "
          f"file and its crc32)")
    print(f"labrig / raw   (traced) = {res['ratio_vs_raw']:.2f}   goal <= 3   "
          f"{ok(res['ratio_vs_raw'] <= 3)}")
    print(f"labrig / naive (traced) = {res['ratio_vs_naive']:.2f}   goal < 1    "
          f"{ok(res['ratio_vs_naive'] < 1)}")
    print(f"labrig scalar points/s  = {res['scalar_points_per_s']:.0f}  goal >= 10000 "
          f"{ok(res['scalar_points_per_s'] >= 10000)}  "
          f"(x{res['scalar_labrig_ms'] / res['scalar_raw_ms']:.1f} raw, "
          f"x{res['scalar_labrig_ms'] / res['scalar_naive_ms']:.2f} naive)")
    return res


def _timed(fn: Callable[[], None]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


if __name__ == "__main__":
    import sys
    main(sys.argv[1:])
