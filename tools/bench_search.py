"""Search for the `bench` motor preset (issue 11 item 3): a grid over the physics the notes
allow to differ from `paper` (contact-force amplitude via the force gain, friction coefficient,
rail friction, contact damping, foot mass, lateral stroke, assembly errors), each candidate scored against the paper's measurements
(Fig. 18: fastest ~2.5 mm/s near 4 N, slower below 2.5 N, ~0 above 10 N; Fig. 20: stall
~0.5 N at 4 N) with the converged simulator. The grids: data/sweeps/bench-search*.toml (any
motor field may be an input, e.g. tilt_rad in bench-search-tilt.toml); bench-search-foot.toml
found `bench` (docs/research/bench-preset.md).

Usage: .venv/bin/python tools/bench_search.py [--spec SPEC] [--out docs/research/bench-search.csv]
(SPEC in the `labrig sweep` format; its [inputs] are explicit `values` lists.)
"""

from __future__ import annotations

import argparse
import csv
import itertools
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from labrig.physics import load_motor
from labrig.physics.kinematics import StackDrive
from labrig.physics.simulate import speed_vs_preload, thrust_velocity_curve

ROOT = Path(__file__).resolve().parent.parent
PRELOADS_N = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0])


def stall_n(params, drive, preload_n: float = 4.0) -> float:
    """Hung-weight stall (N): zero crossing of the time-domain velocity over loads."""
    loads = np.linspace(0.0, 1.2, 25)
    v = thrust_velocity_curve(params, drive, preload_n, loads, max_settle_cycles=4000
                              ).mean_velocity_m_s
    cross = np.flatnonzero((v[:-1] > 0) & (v[1:] <= 0))
    if not cross.size:
        return float("nan") if v[0] <= 0 else float(loads[-1])
    i = int(cross[0])
    return float(loads[i] + (loads[i + 1] - loads[i]) * v[i] / (v[i] - v[i + 1]))


def score(v_mm_s: np.ndarray, stall: float) -> float:
    """Squared misfit to the measured targets (dimensionless)."""
    i4 = int(np.flatnonzero(PRELOADS_N == 4.0)[0])
    best = int(np.argmax(v_mm_s))
    low = v_mm_s[PRELOADS_N < 2.5]
    high = v_mm_s[PRELOADS_N >= 10.0]
    s = ((v_mm_s[best] - 2.5) / 0.25) ** 2 + ((PRELOADS_N[best] - 4.0) / 0.5) ** 2
    s += ((stall - 0.5) / 0.05) ** 2 if np.isfinite(stall) else 100.0
    s += float(np.sum(np.clip(low - 0.8 * v_mm_s[i4], 0, None) ** 2)) / 0.1
    s += float(np.sum(high ** 2)) / 0.1
    return float(s)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spec", type=Path, default=ROOT / "data" / "sweeps" / "bench-search.toml")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    spec = tomllib.loads(args.spec.read_text())  # the `labrig sweep` format (docs/sweeps.md)
    base = load_motor(spec["sweep"].get("motor", "paper"))
    fixed = spec.get("fixed", {})
    drive = StackDrive.symmetric(fixed.get("frequency_hz", 2500.0), fixed.get("vpp_v", 100.0),
                                 fixed.get("offset_v", 50.0), fixed.get("phase_deg", 90.0))
    inputs = dict(spec["inputs"])
    preloads = np.asarray(inputs.pop("preload_n")["values"], dtype=float)
    if not np.array_equal(preloads, PRELOADS_N):
        raise ValueError(f"{args.spec}: preload_n must be {PRELOADS_N.tolist()}")
    grid = {k: v["values"] for k, v in inputs.items()}
    names = sorted(grid)
    rows = []
    t0 = time.perf_counter()
    for values in itertools.product(*(grid[n] for n in names)):
        p = base.replace(**dict(zip(names, values)))
        ss = speed_vs_preload(p, drive, PRELOADS_N, max_settle_cycles=4000)
        v = ss.mean_velocity_m_s * 1e3
        st = stall_n(p, drive)
        row = dict(zip(names, values)) | {f"v_{f:g}n_mm_s": float(x) for f, x in zip(PRELOADS_N, v)}
        row |= {"stall_4n_n": st, "score": score(v, st)}
        # the measurement's spread (standard error of the mean, window to window) and how many
        # preloads did not pass the stationarity test within the cap
        row |= {f"se_{f:g}n_mm_s": float(x) * 1e3 for f, x in zip(PRELOADS_N,
                                                                   ss.standard_error_m_s)}
        row |= {"unsettled": int(np.sum(~ss.settled))}
        rows.append(row)
        print(" ".join(f"{k}={row[k]:.4g}" for k in row), flush=True)
    rows.sort(key=lambda r: r["score"])
    print(f"{len(rows)} candidates in {time.perf_counter() - t0:.0f} s; best:", rows[0])
    if args.out:
        with args.out.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
