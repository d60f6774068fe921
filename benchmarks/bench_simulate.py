"""Benchmark of the time-domain simulator (labrig.physics.simulate) against scipy solve_ivp.

Measured in the same run:
1. numba compile time of the kernel (cold, in a subprocess with an empty cache) and the first
   call with the on-disk cache;
2. wall time per simulated second per trajectory, labrig's fixed-step kernel vs solve_ivp RK45 on
   the same equations (rigid tangential contact, 1 kg mover, 4 N, one load; 20 ms each from the
   same settled state, extrapolated), and their mean-velocity difference over that span;
3. the wall time of a 20-load time-domain thrust-velocity curve (paper preset, warm kernel);
4. what convergence costs: the hammering regime (paper, 1 N) per simulated second with the
   impact sub-steps against the same kernel without them (one step per coarse step, the
   accuracy before issue 11), and ``steady_state`` with its per-trajectory stationarity
   settling on the 8-preload Fig. 18 batch against a fixed 100 + 200 cycles;
5. the error estimate of ``steady_state(..., error_tolerance=0.01)`` on the same Fig. 18 batch
   against the plain call (goal <= 2.5x), and the reference check's run time (event-driven
   LSODA reference, tests/test_reference_solver.py) against the kernel's step ladder;
6. multi-motor batches (the fit's global search): 64 motors (k3 log-spaced 1e8..1e11 N/m, mu
   0.1..0.6) x 36 preloads, 80 cycles at 2.5 kHz, one ``advance_many`` call against 64
   ``advance`` calls (results identical, checked), the same with 3 preloads per motor (where a
   single-motor batch is below ``PARALLEL_MIN_BATCH`` and runs serially), the big batch at
   ``step_factor=1.0``, and the fit's use: ``VelocityGroups.velocities_many`` over a 36-point
   table against ``velocities`` per motor.

Goals: >= 100x faster than solve_ivp with < 0.5 % velocity difference; curve < 1 s.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from labrig.physics import load_motor, thrust
from labrig.physics import simulate as S
from labrig.physics.kinematics import StackDrive

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
from reference import solve_ivp_reference  # noqa: E402  (tests/reference.py, shared)

PRELOAD_N = 4.0
SPAN_S = 0.02

_COLD = """
import time
from labrig.physics import load_motor, simulate as S
from labrig.physics.kinematics import StackDrive
p, d = load_motor("paper"), StackDrive.symmetric()
for batch in (1, 8):  # serial kernel, then the parallel one
    st = S.initial_state(p, d, 4.0, [0.0] * batch, 0.0)
    t = time.perf_counter()
    S.advance(p, d, st, 1e-5, preload_n=4.0)
    print(time.perf_counter() - t)
"""


def _first_calls_s(cache_dir: str | None) -> tuple[float, float]:
    """First-call times (s) of the serial and the parallel kernel in a fresh process."""
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    out = subprocess.run([sys.executable, "-c", _COLD], env=env, capture_output=True, text=True,
                         check=True)
    serial, parallel = (float(x) for x in out.stdout.strip().splitlines()[-2:])
    return serial, parallel


def _best_of(fun, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fun()
        best = min(best, time.perf_counter() - t)
    return best


def main(span_s: float = SPAN_S, n_loads: int = 20) -> dict[str, float]:
    paper = load_motor("paper")
    drive = StackDrive.symmetric()
    rigid = paper.replace(tangential_stiffness_n_per_m=math.inf, mover_mass_kg=1.0)
    res: dict[str, float] = {}

    # 1. compile
    with tempfile.TemporaryDirectory() as tmp:
        res["compile_serial_s"], res["compile_parallel_s"] = _first_calls_s(tmp)
    res["cached_serial_s"], res["cached_parallel_s"] = _first_calls_s(None)
    # warm this process (both kernels)
    for batch in (1, 8):
        S.advance(paper, drive, S.initial_state(paper, drive, PRELOAD_N, np.zeros(batch)), 1e-5,
                  preload_n=PRELOAD_N)
    print("== bench_simulate: time-domain simulator (labrig.physics.simulate)")
    print(f"numba compile, empty cache: serial kernel {res['compile_serial_s']:.2f} s, parallel "
          f"kernel {res['compile_parallel_s']:.2f} s; first call from the disk cache: "
          f"{res['cached_serial_s']:.2f} s / {res['cached_parallel_s']:.2f} s")

    # 2. labrig vs solve_ivp RK45, same equations, same settled start
    load = 0.3 * thrust.stall_force(rigid, drive, PRELOAD_N)
    st = S.initial_state(rigid, drive, PRELOAD_N, load)
    st, _ = S.advance(rigid, drive, st, 150 / drive.frequency_hz, preload_n=PRELOAD_N,
                      load_n=load)
    st = dataclasses.replace(st, t_s=0.0, mover_x_m=np.zeros(1))
    out = {}

    def run_lab():
        out["lab"], _ = S.advance(rigid, drive, st, span_s, preload_n=PRELOAD_N, load_n=load)
    t_lab = _best_of(run_lab, 5)
    t = time.perf_counter()
    ref = solve_ivp_reference(rigid, drive, PRELOAD_N, load, span_s, state=st, method="RK45")
    t_ref = time.perf_counter() - t
    v_lab = float(out["lab"].mover_x_m[0]) / span_s
    v_ref = ref.mean_velocity_m_s
    res["labrig_s_per_sim_s"] = t_lab / span_s
    res["solve_ivp_rk45_s_per_sim_s"] = t_ref / span_s
    res["speedup"] = t_ref / t_lab
    res["velocity_diff_percent"] = 100.0 * (v_lab - v_ref) / abs(v_ref)
    # batched throughput (the way steady_state runs)
    batch = 20
    stb = S.initial_state(rigid, drive, PRELOAD_N, np.full(batch, load))
    t_b = _best_of(lambda: S.advance(rigid, drive, stb, span_s, preload_n=PRELOAD_N,
                                     load_n=load), 3)
    res["labrig_batched_s_per_sim_s_per_traj"] = t_b / span_s / batch
    print(f"rigid contact, 1 kg mover, {PRELOAD_N} N preload, load {load:.3f} N, "
          f"{span_s * 1e3:.0f} ms span, {S.steps_per_cycle_for(rigid, drive)} steps/cycle")
    print(f"  labrig fixed step : {res['labrig_s_per_sim_s']:.4f} s per simulated s "
          f"(batch 1); {res['labrig_batched_s_per_sim_s_per_traj']:.4f} s per simulated s per "
          f"trajectory in a batch of {batch}")
    print(f"  solve_ivp RK45    : {res['solve_ivp_rk45_s_per_sim_s']:.2f} s per simulated s "
          f"({ref.nfev} rhs calls)")
    print(f"  speed-up          : {res['speedup']:.0f}x  (goal >= 100x)  "
          f"{'OK' if res['speedup'] >= 100 else 'MISSED'}")
    print(f"  mean velocity     : labrig {v_lab * 1e3:.5f} mm/s, solve_ivp {v_ref * 1e3:.5f} mm/s,"
          f" difference {res['velocity_diff_percent']:+.3f} %  (goal < 0.5 %)  "
          f"{'OK' if abs(res['velocity_diff_percent']) < 0.5 else 'MISSED'}")

    # 3. 20-load thrust-velocity curve, paper preset
    stall = thrust.stall_force(paper, drive, PRELOAD_N)
    loads = np.linspace(0.0, 1.1 * stall, n_loads)
    box = {}

    def curve():
        box["ss"] = S.thrust_velocity_curve(paper, drive, PRELOAD_N, loads)
    t_curve = _best_of(curve, 3)
    ss = box["ss"]
    res["curve_s"] = t_curve
    steps = (ss.settle_cycles + ss.measure_cycles) * ss.steps_per_cycle * n_loads
    res["curve_ns_per_step"] = t_curve / steps * 1e9
    print(f"{n_loads}-load thrust-velocity curve (paper preset, {PRELOAD_N} N, "
          f"{ss.settle_cycles}+{ss.measure_cycles} cycles x {ss.steps_per_cycle} steps): "
          f"{t_curve:.3f} s  (goal < 1 s)  {'OK' if t_curve < 1 else 'MISSED'}; "
          f"{res['curve_ns_per_step']:.1f} ns per trajectory step")

    # 4. convergence cost
    pre1 = 1.0
    st1 = S.initial_state(paper, drive, pre1)
    st1, _ = S.advance(paper, drive, st1, 0.5, preload_n=pre1)  # on the hammering attractor
    span = 0.1
    t_sub = _best_of(lambda: S.advance(paper, drive, st1, span, preload_n=pre1), 3)
    saved = S.IMPACT_STEPS_PER_CONTACT_PERIOD
    try:
        S.IMPACT_STEPS_PER_CONTACT_PERIOD = 1  # n_sub = 1: no impact sub-steps
        t_plain = _best_of(lambda: S.advance(paper, drive, st1, span, preload_n=pre1), 3)
    finally:
        S.IMPACT_STEPS_PER_CONTACT_PERIOD = saved
    res["hammering_s_per_sim_s"] = t_sub / span
    res["hammering_plain_s_per_sim_s"] = t_plain / span
    res["hammering_vs_solve_ivp_rk45_full_contact"] = res["solve_ivp_rk45_s_per_sim_s"] / (
        t_sub / span)
    print(f"hammering (paper, {pre1} N): {res['hammering_s_per_sim_s']:.4f} s per simulated s "
          f"with impact sub-steps, {res['hammering_plain_s_per_sim_s']:.4f} s without "
          f"({t_sub / t_plain:.1f}x); still {res['hammering_vs_solve_ivp_rk45_full_contact']:.0f}x"
          f" faster than solve_ivp RK45 in full contact (goal >= 100x) "
          f"{'OK' if res['hammering_vs_solve_ivp_rk45_full_contact'] >= 100 else 'MISSED'}")
    preloads = np.array([1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0, 12.0])
    box2 = {}

    def adaptive():
        box2["ss"] = S.speed_vs_preload(paper, drive, preloads)
    t_ad = _best_of(adaptive, 1)
    t_fix = _best_of(lambda: S.speed_vs_preload(paper, drive, preloads, settle_cycles=100), 3)
    res["fig18_adaptive_s"], res["fig18_fixed_s"] = t_ad, t_fix
    ss8 = box2["ss"]
    print(f"Fig. 18 batch (8 preloads): stationarity settling {t_ad:.2f} s (settled after "
          f"{', '.join(str(int(c)) for c in ss8.settled_cycles)} cycles) vs fixed 100 + 200 "
          f"cycles {t_fix:.2f} s ({t_ad / t_fix:.1f}x)")
    res.update(error_estimate_cost(paper, drive, preloads, t_ad))
    res.update(reference_check_cost())
    res.update(multi_motor())
    return res


def error_estimate_cost(params, drive, preloads, baseline_s: float) -> dict[str, float]:
    """Fig. 18 batch with ``error_tolerance=0.01`` (Richardson over a step pair, settling drift,
    refinement where needed) against the plain call timed just before (``baseline_s``)."""
    box: dict = {}

    def estimated():
        box["ss"] = S.speed_vs_preload(params, drive, preloads, error_tolerance=0.01)
    t_err = _best_of(estimated, 1)
    ss = box["ss"]
    ratio = t_err / baseline_s
    print(f"Fig. 18 batch with error estimate (error_tolerance 0.01): {t_err:.2f} s, "
          f"{ratio:.2f}x the plain call (goal <= 2.5x) {'OK' if ratio <= 2.5 else 'MISSED'}; "
          f"criterion met at {int(np.sum(ss.error_met))}/{len(preloads)} preloads, steps per "
          f"cycle {', '.join(str(int(n)) for n in ss.steps_per_cycle_each)}")
    return {"fig18_error_estimate_s": t_err, "error_estimate_ratio": ratio}


def reference_check_cost(cycles: int = 4) -> dict[str, float]:
    """The reference check of tests/test_reference_solver.py at one point per regime: the
    event-driven LSODA reference over ``cycles`` cycles against the kernel's step ladder over the
    same window (the baseline)."""
    from reference import hybrid_reference, kernel_window

    paper, bench = load_motor("paper"), load_motor("bench")
    d = StackDrive.symmetric()
    t_ref = t_kernel = 0.0
    for p, pre in ((paper, 1.0), (paper, 3.0), (paper, 8.0), (bench, 4.0)):
        st = S.advance(p, d, S.initial_state(p, d, pre), 200 / d.frequency_hz, preload_n=pre)[0]
        spc = S.steps_per_cycle_for(p, d)
        spc += spc % 2
        t0 = time.perf_counter()
        imp = S.IMPACT_STEPS_PER_CONTACT_PERIOD
        for k in (0.5, 1, 2):  # the ladder 2h, h, h/2 (the last where the contact switches)
            kernel_window(p, d, st, pre, 0.0, cycles, int(spc * k), int(imp * k))
        t1 = time.perf_counter()
        hybrid_reference(p, d, pre, 0.0, state=st, settle_cycles=0, measure_cycles=cycles,
                         windows=1)
        t2 = time.perf_counter()
        t_kernel += t1 - t0
        t_ref += t2 - t1
    print(f"reference check (4 points x {cycles} cycles): LSODA reference {t_ref:.2f} s, kernel "
          f"step ladder {t_kernel:.3f} s ({t_ref / t_kernel:.0f}x); 16 points ~ {4 * t_ref:.0f} s "
          f"(tests/test_reference_solver.py, goal < 90 s in all)")
    return {"reference_check_s": t_ref, "reference_vs_kernel_ratio": t_ref / t_kernel}


def multi_motor(n_motors: int = 64, n_preloads: int = 36, cycles: int = 80,
                repeats: int = 3) -> dict[str, float]:
    """Case 5: one multi-motor kernel call per segment against one call per motor."""
    paper = load_motor("paper")
    drive = StackDrive.symmetric()
    motors = [paper.replace(k3_n_per_m=float(k3), mu=float(mu)) for k3, mu in
              zip(np.logspace(8, 11, n_motors), np.linspace(0.1, 0.6, n_motors))]
    duration = cycles / drive.frequency_hz
    res: dict[str, float] = {}
    print(f"multi-motor batch: {n_motors} motors (k3 1e8..1e11 N/m log-spaced, mu 0.1..0.6), "
          f"{cycles} cycles at {drive.frequency_hz:.0f} Hz, "
          f"{S.steps_per_cycle_for(motors[0], drive)}..{S.steps_per_cycle_for(motors[-1], drive)}"
          " steps per cycle")
    for n_pre in (n_preloads, 3):
        pre = np.linspace(0.5, 12.0, n_pre)  # contact loss below ~3.8 N, full contact above
        ps = [p for p in motors for _ in pre]
        pre_all = np.tile(pre, n_motors)
        st = S.initial_state_many(ps, drive, pre_all, 0.0, 0.005)
        singles = [S.SimState(0.0, *(a[j * n_pre:(j + 1) * n_pre] for a in st.arrays()))
                   for j in range(n_motors)]
        box: dict[str, np.ndarray] = {}

        def many(factor: float = S.STEP_FACTOR) -> None:
            new, _ = S.advance_many(ps, drive, st, duration, preload_n=pre_all,
                                    step_factor=factor)
            box["many"] = new.mover_x_m

        def one_by_one() -> None:
            box["single"] = np.concatenate([
                S.advance(p, drive, s1, duration, preload_n=pre)[0].mover_x_m
                for p, s1 in zip(motors, singles)])
        many()  # warm
        wall = {"many": math.inf, "single": math.inf}
        cpu = dict(wall)
        for _ in range(repeats):  # interleaved, so that a busy spell hits both
            for name, fun in (("many", many), ("single", one_by_one)):
                c = time.process_time()
                wall[name] = min(wall[name], _best_of(fun, 1))
                cpu[name] = min(cpu[name], time.process_time() - c)
        same = np.array_equal(box["many"], box["single"])
        key = f"multi_motor_{n_motors}x{n_pre}"
        res[f"{key}_s"], res[f"{key}_single_calls_s"] = wall["many"], wall["single"]
        res[f"{key}_ratio"] = wall["single"] / wall["many"]
        print(f"  {n_motors} x {n_pre} preloads: one advance_many call {wall['many']:.3f} s, "
              f"{n_motors} advance calls {wall['single']:.3f} s: "
              f"{wall['single'] / wall['many']:.2f}x (CPU time of all threads {cpu['many']:.2f}"
              f" s / {cpu['single']:.2f} s); results {'identical' if same else 'DIFFER'}")
        if n_pre == n_preloads:
            c = time.process_time()
            t_coarse = _best_of(lambda: many(1.0), repeats)
            cpu_coarse = (time.process_time() - c) / repeats
            res[f"{key}_step_factor_1_s"] = t_coarse
            print(f"  {n_motors} x {n_pre} preloads at step_factor 1.0: {t_coarse:.3f} s "
                  f"({wall['many'] / t_coarse:.2f}x faster than 0.3; CPU time "
                  f"{cpu_coarse:.2f} s a call)")
    res.update(_fit_groups(motors, repeats))
    return res


def _fit_groups(motors: list, repeats: int) -> dict[str, float]:
    """The fit's use: a 36-point velocity table in 6 drive groups (2.5 / 3 kHz, forward and
    reverse, two Vpp), 30 + 10 cycles per evaluation; ``velocities_many`` for all motors
    against ``velocities`` per motor."""
    import pandas as pd

    from labrig.fit.model import SimSettings, VelocityGroups
    keys = [(2500.0, 100.0, 1), (2500.0, 100.0, -1), (2500.0, 80.0, 1), (3000.0, 100.0, 1),
            (3000.0, 100.0, -1), (3000.0, 80.0, 1)]
    pre = np.linspace(1.0, 10.0, 6)
    table = pd.DataFrame([dict(frequency_hz=f, vpp_v=v, offset_v=v / 2, direction=d,
                               window_cycles=10, preload_n=p, load_n=0.0, velocity_m_s=0.008 * d)
                          for f, v, d in keys for p in pre])
    groups = VelocityGroups(table)
    settings = SimSettings(tuple(30 for _ in range(len(groups))), None, 400)
    box: dict[str, list] = {}

    def many() -> None:
        box["many"] = groups.velocities_many(motors, settings)

    def one_by_one() -> None:
        box["single"] = [groups.velocities(p, settings)[0] for p in motors]
    many()
    wall = {"many": math.inf, "single": math.inf}
    cpu = dict(wall)
    for _ in range(repeats):
        for name, fun in (("many", many), ("single", one_by_one)):
            c = time.process_time()
            wall[name] = min(wall[name], _best_of(fun, 1))
            cpu[name] = min(cpu[name], time.process_time() - c)
    same = all(np.array_equal(a, b) for a, b in zip(box["many"], box["single"]))
    print(f"  fit table (36 points, 6 drive groups, 30 + 10 cycles), {len(motors)} motors: "
          f"velocities_many {wall['many']:.3f} s ({len(groups)} batched runs), velocities per "
          f"motor {wall['single']:.3f} s ({len(groups) * len(motors)} runs): "
          f"{wall['single'] / wall['many']:.2f}x (CPU time {cpu['many']:.2f} s / "
          f"{cpu['single']:.2f} s); results {'identical' if same else 'DIFFER'}")
    return {"fit_groups_many_s": wall["many"], "fit_groups_single_s": wall["single"],
            "fit_groups_ratio": wall["single"] / wall["many"]}


if __name__ == "__main__":
    if sys.argv[1:] == ["multimotor"]:
        multi_motor()
    else:
        main()
