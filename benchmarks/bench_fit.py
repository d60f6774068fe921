"""Benchmark of the model fit on a typical campaign (30 amplitude, 24 preload, 12 mechanical
points; synthetic, paper motor, 2 % amplitude noise, 0.03 mm/s velocity noise, 0.1 N load cell).

Measured (issue 17's goals; wall and CPU seconds, since on a shared machine the wall time says
more about the other users than about the fit):
  * the fit from the nominal 'paper' motor with the full model ladder beside the same fit
    without the ladder (the fit from the nominal before the ladder: the baseline, in the same
    run), and the local fit started at the truth (no global stage, 100-cycle windows: the
    procedure before issue 9); goals: the full-ladder fit at most 2x the baseline and under
    20 s on 2 cores;
  * the full-ladder fit with a Dask client (``--scheduler``) on 1 and on 2 local worker
    processes (one numba thread each; the global stage and every large simulation batch of the
    local passes, the ladder and the statistics run on the workers), 1 and 2 back to back
    (``--rounds N``: N such pairs), with the load average; goal: 2 workers at least 1.6x
    faster than 1. Beside it a load-free model of the same (each task run here and timed,
    scheduled onto 1 or 2 workers; ``--no-model`` leaves it out). ``--dask-only``: this part
    alone; ``--fit-only``: the fits above alone;
  * the recovery rate over the six truths of tests/test_fit.py (k3 and mu identified within
    2 sigma and 10 %), each fitted from the nominal motor;
  * the cost of one model evaluation of the velocity points: the batched time-domain run the
    fit uses (mover started at the measured velocity), ``simulate.steady_state`` (mover started
    at the closed-form velocity) and the closed form alone (corrected Eq. 16, Python root finding
    per point) -- the baseline the ratio is taken against;
  * the alternative "closed form times a time-domain correction ratio" scheme: iterate
    ``theta <- argmin sum((v - v_cf(theta) r)^2 / s^2)`` with ``r = v_td / v_cf`` frozen at the
    previous ``theta``; its estimate against the truth and the direct fit, and its time.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
import time

import numpy as np
from scipy.optimize import least_squares

from labrig import store
from labrig.fit import FitOptions, fit_data, load_fit_data
from labrig.fit.model import Parametrisation, SimSettings, VelocityGroups
from labrig.fit.synthetic import SyntheticCampaign, write_synthetic_campaign
from labrig.physics import simulate
from labrig.physics.params import load_motor

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
from fit_truths import TRUTHS  # noqa: E402  (tests/fit_truths.py, shared with test_fit)

GOAL_FIT_S = 20.0
GOAL_LADDER_RATIO = 2.0
GOAL_DASK_SPEEDUP = 1.6


def _timed(fun, repeats=3):
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        out = fun()
        best = min(best, time.perf_counter() - t)
    return best, out


def ratio_scheme(data, par: Parametrisation, rows, settings, u0, iterations=5):
    """Closed form times a frozen correction ratio, iterated; returns the estimates per
    iteration and the time."""
    groups = VelocityGroups(data.velocity)
    v_data = data.velocity["velocity_m_s"].to_numpy(float)[rows]
    sig = data.velocity["sigma_m_s"].to_numpy(float)[rows]
    free = [0, 2, 4]                                  # k3, mu, gamma (foot gain, eps_c held)

    def closed(u):
        p = par.motor(u)
        out = np.empty(rows.size)
        for g, (drive, idx) in enumerate(zip(groups.drives, groups.index)):
            sel = np.isin(rows, idx)
            out[sel] = simulate.closed_form_velocity_m_s(p, drive, groups.preload_n[rows[sel]],
                                                         groups.load_n[rows[sel]])
        return out

    u = u0.copy()
    history = []
    t = time.perf_counter()
    for _ in range(iterations):
        v_td = groups.velocities(par.motor(u), settings, rows=rows)[0][rows]
        v_cf = closed(u)
        ratio = np.where(np.abs(v_cf) > 1e-6, v_td / np.where(v_cf == 0, 1, v_cf), 1.0)

        def fun(x, ratio=ratio):
            uu = u.copy()
            uu[free] = x
            return (v_data - closed(uu) * ratio) / sig

        res = least_squares(fun, u[free], x_scale=0.1, diff_step=1e-3, max_nfev=20)
        u = u.copy()
        u[free] = res.x
        history.append(par.values(u))
    return history, time.perf_counter() - t


def _recovered(result, name: str) -> str:
    """``ok`` (identified, within 2 sigma and 10 %), ``not identified`` (within 2 sigma) or
    ``WRONG``."""
    p = result.parameters[name]
    within = abs(p.value - p.truth) < 2 * p.std_error
    if p.identified:
        return "ok" if within and abs(p.value - p.truth) < 0.1 * abs(p.truth) else "WRONG"
    return "not identified" if within else "WRONG (not identified, > 2 sigma)"


def recovery(tmp: str) -> None:
    """Recovery rate over the truths, each fitted from the nominal 'paper' motor."""
    from labrig.physics import longitudinal
    from labrig.physics.kinematics import StackDrive

    nominal = load_motor("paper")
    both = 0
    times = []
    for name, changes in TRUTHS.items():
        truth = nominal.replace(**changes)
        df = longitudinal.contact_force_amplitude_n(truth, StackDrive.symmetric(2500, 100, 50))
        path = os.path.join(tmp, f"{name}.h5")
        write_synthetic_campaign(path, truth, SyntheticCampaign(
            mechanical_preload_n=round(1.2 * df, 1), measure_cycles=100), seed=5)
        with store.open(path) as a:
            data = load_fit_data(a, motor="paper")
        t = time.perf_counter()
        result = fit_data(data)
        times.append(time.perf_counter() - t)
        verdicts = {n: _recovered(result, n) for n in ("k3_n_per_m", "mu")}
        both += all(v == "ok" for v in verdicts.values())
        print(f"  {name:<18} fit {times[-1]:5.1f} s  k3 {verdicts['k3_n_per_m']:<15} "
              f"mu {verdicts['mu']:<15} reduced chi2 {result.reduced_chi2:.2f}"
              + (" FAILED" if result.failed else ""))
    print(f"recovery: {both} of {len(TRUTHS)} truths identify k3 and mu within 2 sigma and "
          f"10 % (goal >= 5); mean fit time {np.mean(times):.1f} s")


def _load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def dask_speedup(data, rounds: int = 1) -> None:
    """The full-ladder fit with a Dask client on 1 and on 2 local worker processes, one after
    the other (``rounds`` pairs); the ratio of the best wall times, and the CPU seconds of this
    process (the client and the LocalCluster's scheduler) and of each worker (their compute,
    and their background threads over the wall time: ~2-4 % of a core each)."""

    from dask.distributed import Client

    from labrig.sweep.execute import local_cluster

    times: dict[int, list[float]] = {1: [], 2: []}
    cpu: dict[int, list[tuple[float, list[float]]]] = {1: [], 2: []}
    values = {}
    for k in range(rounds):
        for n in (1, 2):
            cluster = local_cluster(n, dashboard=False)
            try:
                with Client(cluster) as client:
                    fit_data(data, FitOptions(max_passes=1, max_nfev=1, search_points=2,
                                              search_starts=1, search_refine_nfev=1,
                                              ladder=False),
                             client=client)  # warm the workers' kernels
                    before = _load()
                    w0 = client.run(time.process_time)
                    t, c = time.perf_counter(), time.process_time()
                    values[n] = fit_data(data, client=client).values
                    times[n].append(time.perf_counter() - t)
                    here = time.process_time() - c
                    w1 = client.run(time.process_time)
                    cpu[n].append((here, sorted((w1[a] - w0[a] for a in w0), reverse=True)))
            finally:
                cluster.close()
            here, workers = cpu[n][-1]
            print(f"  round {k + 1}, {n} worker{'s' if n > 1 else ''}: {times[n][-1]:.2f} s wall; "
                  f"CPU here {here:.2f} s, workers " + " + ".join(f"{w:.2f}" for w in workers)
                  + f" s ({before} at the start, {_load()} at the end)")
    ratio = min(times[1]) / min(times[2])
    same = "identical" if values[1] == values[2] else "DIFFERENT"
    print(f"--scheduler, full-ladder fit: 1 worker {min(times[1]):.2f} s, 2 workers "
          f"{min(times[2]):.2f} s wall (best of {rounds}): {ratio:.2f}x (goal >= "
          f"{GOAL_DASK_SPEEDUP:g}x); parameters {same} on 1 and 2 workers")


class _Done:
    def __init__(self, value):
        self.value = value

    def result(self):
        return self.value


class TimedTasks:
    """A stand-in for a Dask client with ``n`` workers that runs each task at once in this
    process and times it (thread CPU seconds): ``phases`` holds, per ``gather``, the CPU
    seconds of the tasks it waited for."""

    def __init__(self, n: int):
        self.n = n
        self.phases: list[list[float]] = []
        self._pending: list[float] = []

    def ncores(self) -> dict[int, int]:
        return {k: 1 for k in range(self.n)}

    def submit(self, fn, *args, pure=True, key=None, **kwargs):
        t = time.thread_time()
        out = fn(*args, **kwargs)
        self._pending.append(time.thread_time() - t)
        return _Done(out)

    def gather(self, futures):
        self.phases.append(self._pending)
        self._pending = []

        def unwrap(f):
            return [unwrap(g) for g in f] if isinstance(f, list) else f.result()
        return unwrap(futures)


def _makespan(tasks: list[float], n: int) -> float:
    """Seconds until ``n`` workers finish ``tasks`` (CPU seconds) taken in order by the first
    free worker."""
    free = [0.0] * n
    for t in tasks:
        k = free.index(min(free))
        free[k] += t
    return max(free)


def dask_model(data) -> None:
    """A load-free model of the fit on 1 and 2 workers: each task of the fit's chunk plan for
    ``n`` workers run here (one numba thread) and timed, each ``gather``'s tasks scheduled onto
    ``n`` workers, plus this process's own CPU seconds between them; Dask's round trips (a few
    ms each on an idle machine) are not in it."""
    import numba

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        model = {}
        for n in (1, 2):
            tasks = TimedTasks(n)
            c = time.thread_time()
            fit_data(data, client=tasks)
            total = time.thread_time() - c
            own = total - sum(sum(ph) for ph in tasks.phases)
            model[n] = own + sum(_makespan(ph, n) for ph in tasks.phases)
            print(f"  model, {n} worker{'s' if n > 1 else ''}: {model[n]:.2f} s ({own:.2f} s "
                  f"here, {sum(len(ph) for ph in tasks.phases)} tasks in {len(tasks.phases)} "
                  f"round trips; {_load()})")
    finally:
        numba.set_num_threads(threads)
    print(f"  load-free model: 1 worker {model[1]:.2f} s, 2 workers {model[2]:.2f} s: "
          f"{model[1] / model[2]:.2f}x")


def main(argv: list[str] | None = None) -> None:
    """``argv``: the options (None: none, as benchmarks/run_all.py calls it)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dask-only", action="store_true",
                    help="only the fit with a Dask client on 1 and 2 local workers")
    ap.add_argument("--rounds", type=int, default=1,
                    help="pairs of (1 worker, 2 workers) fits in the Dask part")
    ap.add_argument("--fit-only", action="store_true",
                    help="only the typical campaign's fits (baseline and full ladder), without "
                         "the Dask part, the recovery rate and the model costs")
    ap.add_argument("--no-model", action="store_true",
                    help="without the Dask part's load-free model (two more fits here)")
    args = ap.parse_args(argv or [])
    logging.getLogger("labrig.fit").setLevel(logging.ERROR)
    truth = load_motor("paper").replace(**TRUTHS["stiff"])
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "campaign.h5")
        t = time.perf_counter()
        write_synthetic_campaign(path, truth, SyntheticCampaign(), seed=5)
        t_gen = time.perf_counter() - t
        with store.open(path) as a:
            data = load_fit_data(a, motor="paper")
        if args.dask_only:
            print(f"typical campaign: {len(data.amplitude)} amplitude + {len(data.velocity)} "
                  f"velocity points; {_load()}")
            dask_speedup(data, args.rounds)
            if not args.no_model:
                dask_model(data)
            return
        # today's local fit (before the global stage): started at the truth, 100-cycle windows
        truth_file = os.path.join(tmp, "truth.toml")
        with open(truth_file, "w") as fh:
            fh.write("".join(f"{k} = {float(v)!r}\n" for k, v in truth.to_dict().items()))
        with store.open(path) as a:
            data_truth = load_fit_data(a, motor=truth_file)
        print(f"typical campaign: {len(data.amplitude)} amplitude + {len(data.velocity)} velocity "
              f"points (synthetic, generated in {t_gen:.1f} s); truth {TRUTHS['stiff']}")
        fit_data(data, FitOptions(max_passes=1, max_nfev=1, search_points=2, search_starts=1,
                                  search_refine_nfev=1))  # warm the compiled kernel

        def timed_fit(d, opts=None, client=None):
            t, c = time.perf_counter(), time.process_time()
            r = fit_data(d, opts, client=client)
            return r, time.perf_counter() - t, time.process_time() - c

        local, t_local, c_local = timed_fit(data_truth, FitOptions(global_search=False,
                                                                   measure_cycles=100))
        base, t_base, c_base = timed_fit(data, FitOptions(ladder=False))
        result, t_fit, c_fit = timed_fit(data)
        info = result.info
        search = next(q for q in info["passes"] if q["pass"] == "global search")
        print(f"local fit from the truth (no global stage, 100-cycle windows): {t_local:.2f} s "
              f"wall, {c_local:.2f} s CPU, reduced chi2 {local.reduced_chi2:.2f}")
        print(f"baseline: fit from the nominal 'paper' motor without the ladder: {t_base:.2f} s "
              f"wall, {c_base:.2f} s CPU, reduced chi2 {base.reduced_chi2:.2f}")
        print(f"fit from the nominal with the full ladder: {t_fit:.2f} s wall, {c_fit:.2f} s "
              f"CPU; ratio to the baseline {t_fit / t_base:.2f} wall, {c_fit / c_base:.2f} CPU "
              f"(goal <= {GOAL_LADDER_RATIO:g}); "
              f"{'under' if min(t_fit, c_fit) < GOAL_FIT_S else 'OVER'} the {GOAL_FIT_S:.0f} s "
              f"goal (CPU; wall under load is CPU x the machine's load); terms kept "
              f"{info['terms_kept'] or 'none'}; {search['candidates']} scan candidates + "
              f"{search['starts']} starts; {info['simulator_runs']} simulator runs, "
              f"{info['simulated_trajectories']} trajectories; {_load()} at the end")
        if args.fit_only:
            return
        dask_speedup(data, args.rounds)
        if not args.no_model:
            dask_model(data)
        for n in result.names:
            est = result.parameters[n]
            print(f"  {n:<20} {est.value:.5g} ± {est.std_error:.3g}  truth {est.truth:.5g}  "
                  f"{'identified' if est.identified else 'NOT identified'}")
        recovery(tmp)

    # ---- cost of one evaluation of the velocity model
    par = Parametrisation.at(truth, info["reference_frequency_hz"])
    groups = VelocityGroups(data.velocity)
    p = par.motor(par.u_of(par.start))
    settings = SimSettings(groups.settle_cycles(p), 100, data.steps_per_cycle)
    n_vel = len(data.velocity)
    t_cf, _ = _timed(lambda: [simulate.closed_form_velocity_m_s(p, d, groups.preload_n[i],
                                                                groups.load_n[i])
                              for d, i in zip(groups.drives, groups.index)])
    t_td, v_td = _timed(lambda: groups.velocities(p, settings)[0])
    t_ss, v_ss = _timed(lambda: groups.steady_states(p, settings)[0])
    contact = groups.contact_ratio(p) >= 1.0
    print(f"one evaluation of {n_vel} velocity points: closed form {1e3 * t_cf:.1f} ms "
          f"(baseline), fit's time-domain run {1e3 * t_td:.1f} ms (ratio {t_td / t_cf:.2f}), "
          f"simulate.steady_state {1e3 * t_ss:.1f} ms (ratio {t_ss / t_cf:.2f}); "
          f"max |fit run - steady_state| over the {int(contact.sum())} points in full contact "
          f"= {1e6 * np.nanmax(np.abs(v_td - v_ss)[contact]):.2f} um/s")

    # ---- the correction-ratio scheme
    used = [r for rr in result.residuals.values() for r in rr if r.get("kind") == "velocity"]
    rows = np.array([k for k, r in enumerate(used) if r["used"]], dtype=int)
    history, t_ratio = ratio_scheme(data, par, rows, settings, par.u_of(par.start))
    print(f"closed form x correction ratio, {len(history)} iterations in {t_ratio:.1f} s:")
    for k, h in enumerate(history, 1):
        dev = {n: 100 * (h[n] / getattr(truth, n) - 1) for n in ("k3_n_per_m", "mu", "gamma")}
        print(f"  iteration {k}: " + ", ".join(f"{n} {dev[n]:+.1f} %" for n in dev))
    direct = {n: 100 * (result.values[n] / getattr(truth, n) - 1)
              for n in ("k3_n_per_m", "mu", "gamma")}
    print("  direct time-domain fit: " + ", ".join(f"{n} {d:+.1f} %" for n, d in direct.items())
          + " (deviations from the truth)")


if __name__ == "__main__":
    main(sys.argv[1:])
