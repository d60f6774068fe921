"""Benchmark of design-space sweeps on Dask (labrig.sweep) against direct calls, same run.

Workload: a Latin-hypercube sweep of N_VARIANTS variants (preload, mu, k3; light mover, fixed
short settling so every variant costs the same: 6 trajectories of 20 cycles; the numbers are
not converged, this measures the machinery), all seven outputs, chunks of CHUNK variants.
Throughput = simulated trajectory-seconds per wall second.

1. direct: the same chunk task (:func:`labrig.sweep.evaluate_chunk`, i.e. the public simulator
   calls) in this process, chunk after chunk, single-threaded kernel, no Dask, no archive;
2. Dask, 1 worker process: :func:`labrig.sweep.run_sweep` on a warm LocalCluster, archive
   writes included (cluster start-up reported separately);
3. Dask, 2 worker processes, likewise.

Goals: Dask overhead (1 - throughput_1 / throughput_direct) <= 10 % at >= 1,000 variants;
2 workers >= 1.7x one. Memory (RSS) per worker after the sweep is reported. Each of the three
is timed ROUNDS times, interleaved, best kept (the machine is shared: the 2-worker ratio can
only reach 2x when both cores are free; the load average is printed). "Workers busy" (sum of the
tasks' wall times over workers x sweep wall time) tells Dask starving its workers (low) from
workers starved of CPU by other jobs (high, yet slow).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from labrig import sweep
from labrig.sweep.execute import local_cluster

N_VARIANTS = 1000
CHUNK = 25
ROUNDS = 2

SPEC = f"""
[sweep]
name = "bench"
motor = "paper"
sampling = "latin_hypercube"
n_samples = {N_VARIANTS}
seed = 1
chunk = {CHUNK}
settle_cycles = 10
measure_cycles = 10
loads = 4
refine_loads = 2

[fixed]
mover_mass_kg = 0.05

[inputs]
preload_n = {{ range = [3.0, 8.0] }}
mu = {{ range = [0.2, 0.4] }}
k3_n_per_m = {{ log_range = [1e9, 4e9] }}
"""


def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 1e6


def _direct(spec: sweep.SweepSpec) -> tuple[float, float, dict[str, np.ndarray]]:
    """(wall s, trajectory-seconds, outputs) of the chunks run in this process."""
    design = spec.design()
    outs: dict[str, list[np.ndarray]] = {o: [] for o in spec.outputs}
    sim_s = 0.0
    t = time.perf_counter()
    for c in range(spec.n_chunks):
        sl = slice(c * spec.chunk, (c + 1) * spec.chunk)
        r = sweep.evaluate_chunk(spec.base_motor, {k: v[sl] for k, v in design.items()},
                                 spec.fixed, list(spec.outputs), spec.sim)
        sim_s += r["simulated_s"]
        for o in spec.outputs:
            outs[o].append(r[o])
    return time.perf_counter() - t, sim_s, {o: np.concatenate(v) for o, v in outs.items()}


def _warm(client: object, n_workers: int, tmp: Path) -> None:
    """Load the numba kernels on every worker (one tiny sweep)."""
    warm = sweep.parse_spec(SPEC.replace(f"n_samples = {N_VARIANTS}", f"n_samples = {2 * n_workers}")
                            .replace(f"chunk = {CHUNK}", "chunk = 1")
                            .replace('name = "bench"', 'name = "warm"'), "warm")
    sweep.run_sweep(warm, tmp / f"warm{n_workers}.h5", client=client, progress="none")


def main(rounds: int = ROUNDS) -> dict[str, float]:
    from dask.distributed import Client

    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    spec = sweep.parse_spec(SPEC, "bench_sweep.SPEC")
    print(f"== bench_sweep: {spec.n_variants} variants ({spec.sampling}, chunks of {spec.chunk}, "
          f"{len(spec.outputs)} outputs); best of {rounds} interleaved rounds")
    warm = sweep.parse_spec(SPEC.replace(f"n_samples = {N_VARIANTS}", "n_samples = 2"), "w")
    _direct(warm)
    res: dict[str, float] = {}
    best = {"direct": np.inf, 1: np.inf, 2: np.inf}
    sim: dict[object, float] = {}
    same = {1: True, 2: True}
    rss: dict[int, dict[str, float]] = {}
    startup: dict[int, float] = {}
    busy: dict[int, float] = {}  # sum of task wall times / (workers x sweep wall time)
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        clusters = {}
        try:
            for n in (1, 2):
                t = time.perf_counter()
                cluster = local_cluster(n, dashboard=False)
                clusters[n] = (cluster, Client(cluster))
                startup[n] = time.perf_counter() - t
                _warm(clusters[n][1], n, tmp)
            for k in range(rounds):
                wall_d, sim["direct"], out_d = _direct(spec)
                best["direct"] = min(best["direct"], wall_d)
                for n in (1, 2):
                    client = clusters[n][1]
                    path = tmp / f"dask{n}-{k}.h5"
                    r = sweep.run_sweep(spec, path, client=client, progress="none")
                    best[n] = min(best[n], r.wall_s)
                    sim[n] = r.simulated_s
                    stored = sweep.read(path, "bench")
                    data = stored["outputs"]
                    busy[n] = max(busy.get(n, 0.0), float(np.sum(stored["chunks"]["wall_s"]))
                                  / (n * r.wall_s))
                    same[n] = same[n] and all(np.array_equal(data[o], out_d[o], equal_nan=True)
                                              for o in spec.outputs)
                    rss[n] = client.run(_rss_mb)
        finally:
            for cluster, client in clusters.values():
                client.close()
                cluster.close()
    thr_d = sim["direct"] / best["direct"]
    res.update(direct_wall_s=best["direct"], direct_throughput=thr_d, direct_rss_mb=_rss_mb())
    print(f"direct (in-process, no Dask):  {best['direct']:6.2f} s wall, {sim['direct']:7.1f} "
          f"trajectory-s, {thr_d:6.2f} trajectory-s per wall s, RSS {res['direct_rss_mb']:.0f} MB")
    for n in (1, 2):
        thr = sim[n] / best[n]
        per = list(rss[n].values())
        res[f"dask{n}_wall_s"] = best[n]
        res[f"dask{n}_throughput"] = thr
        res[f"dask{n}_rss_mb_max"] = max(per)
        res[f"dask{n}_startup_s"] = startup[n]
        res[f"dask{n}_busy_fraction"] = busy[n]
        print(f"Dask, {n} worker(s):           {best[n]:6.2f} s wall, {sim[n]:7.1f} trajectory-s, "
              f"{thr:6.2f} trajectory-s per wall s (x{thr / thr_d:.3f} of direct); cluster start "
              f"{startup[n]:.1f} s; workers busy {100 * busy[n]:.0f} % of the wall time; "
              f"RSS per worker {np.mean(per):.0f} MB (max {max(per):.0f}); "
              f"results {'identical to' if same[n] else 'DIFFERENT from'} direct")
    overhead = 100.0 * (1.0 - res["dask1_throughput"] / thr_d)
    scale = res["dask2_throughput"] / res["dask1_throughput"]
    res["dask1_overhead_percent"] = overhead
    res["dask2_over_dask1"] = scale
    print(f"Dask overhead, 1 worker vs direct: {overhead:+.1f} % (goal <= 10 %): "
          f"{'met' if overhead <= 10 else 'NOT met'}")
    print(f"2 workers / 1 worker: x{scale:.2f} (goal >= 1.7, {os.cpu_count()} CPUs, shared with "
          f"other jobs: load average {os.getloadavg()[0]:.1f}): "
          f"{'met' if scale >= 1.7 else 'NOT met'}")
    return res


if __name__ == "__main__":
    main()
