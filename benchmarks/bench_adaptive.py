"""An adaptive campaign against today's fixed grids of the same runs, over truths from the
physical box (issue 21, benchmark; results in docs/adaptive.md).

The runs are those that together can reach sigma(k3)/k3 <= 3 % and sigma(mu)/mu <= 3 %
(:data:`RUNS`: amplitude_frequency, preload, mechanical, in the campaign's order). Each truth
is a motor TOML (``base = "paper"`` with k3 and mu changed; and the ``bench`` preset)
simulated by the embedded bench (``--sim``, the virtual clock); both designs are fitted from
the nominal ``paper`` by the adaptive loop's estimator (:mod:`labrig.adaptive.estimator`: k3,
mu, gamma and the force gain, the rest held at the nominal's values), so the comparison is of
the designs:

* adaptive: the adaptive runs in one archive, each fitting the earlier runs' points with its
  own, the targets given (default k3=3%,mu=3%), until a run ends with them reached (the later
  runs are not made);
* fixed: today's grids (30 frequencies; 24 preload points, 1-12 N both directions; the
  mechanical loads to the stall), fitted on every point up to each checkpoint in the
  campaign's order (:data:`CHECKPOINTS`: the amplitude run whole, then preload 6, 8, ..., 24,
  mechanical 4, 8, all) to find the first that reaches the targets.

Bench time is the bench-time model's (:mod:`labrig.adaptive.loop`, defaults: a preload change
60 s, a load change 20 s, a frequency change 2 s, each point its settle and window plus 1 s).
Printed per truth: points and modelled bench time to reach the targets (or not reached), the
final k3 and mu with sigma and dev/sigma against the truth, each adaptive run's stop, and the
CPU time of each decision (the loop's fit, the reachability and the criterion;
``time.process_time``, every thread). Goals: 2x fewer points and 2x less bench time than the
grids at the same recovery (|dev| <= 2 sigma); under 1 s per decision.

Usage: ``python benchmarks/bench_adaptive.py [--quick] [--truth NAME]... [--adaptive-only]
[--target k3=3%,mu=3%]`` (``--quick``: 2 truths, one from the box and ``bench``; ``--truth``:
only the named truths of :data:`TRUTHS`, e.g. ``--truth bench``; ``--adaptive-only``: no
fixed grids, for the decision times).
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from labrig import store
from labrig.adaptive.cli import AdaptiveRunEngine, make_protocol
from labrig.adaptive.estimator import LoopModel, no_observations
from labrig.adaptive.loop import bench_cost_s
from labrig.adaptive.options import AdaptiveOptions, parse_targets
from labrig.adaptive.protocols import adaptive_class, run_observations
from labrig.bench.bench import connect
from labrig.bench.config import load_bench
from labrig.physics.params import load_motor

#: (name, motor TOML body) over the box k3 3e8-5e9 N/m, mu 0.1-0.6, and the bench preset
TRUTHS = [
    ("k3=3e9 mu=0.4", 'base = "paper"\nk3_n_per_m = 3.0e9\nmu = 0.4\n'),
    ("k3=3e8 mu=0.15", 'base = "paper"\nk3_n_per_m = 3.0e8\nmu = 0.15\n'),
    ("k3=8e8 mu=0.5", 'base = "paper"\nk3_n_per_m = 8.0e8\nmu = 0.5\n'),
    ("k3=1.5e9 mu=0.1", 'base = "paper"\nk3_n_per_m = 1.5e9\nmu = 0.1\n'),
    ("k3=5e9 mu=0.6", 'base = "paper"\nk3_n_per_m = 5.0e9\nmu = 0.6\n'),
    ("bench", 'base = "bench"\n'),
]
#: the runs of the campaign that together can reach k3 and mu, in the campaign's order
RUNS = ("amplitude_frequency", "preload", "mechanical")
#: the fixed design is fitted on every point up to each of these points of a run (the last:
#: the whole run)
CHECKPOINTS = {"preload": tuple(range(6, 25, 2)), "mechanical": (4, 8, 1000)}


def timed(name: str):
    """The adaptive protocol ``name`` with the CPU time of each decision recorded."""
    base = adaptive_class(name)

    class Timed(base):  # type: ignore[misc, valid-type]
        def next_point(self, index, done):
            t, w = time.process_time(), time.perf_counter()
            try:
                return super().next_point(index, done)
            finally:
                if index >= self._opts().coarse_points:
                    self.__dict__.setdefault("_times", []).append(time.process_time() - t)
                    self.__dict__.setdefault("_walls", []).append(time.perf_counter() - w)

    return Timed


def bench_file(folder: Path, body: str) -> Path:
    (folder / "truth.toml").write_text(body)
    text = load_bench().text.replace('motor = "paper"', f'motor = "{folder / "truth.toml"}"')
    path = folder / "bench.toml"
    path.write_text(text)
    return path


def modelled_s(name: str, parameters: dict, points) -> float:
    """The bench-time model's time (s) of a run's points in their order (as the loop's
    ``cost_model_s``): each point's measurement, plus the setting's change when it moved."""
    cls = adaptive_class(name)
    known = {p.name for p in cls.params}
    proto = cls.from_values({k: v for k, v in parameters.items() if k in known})
    keys = points[str(proto.spec.target)].to_numpy(float)
    total, current = 0.0, None
    for k in keys:
        total += float(bench_cost_s(np.array([k]), current, proto._measure_s(np.array([k])),
                                    proto._change_s())[0])
        current = float(k)
    return total


def fixed_grids(bench: Path, out: Path, goals: dict[str, float]) -> tuple:
    """Today's grids of :data:`RUNS` (amplitude 30 frequencies, preload 24 points, mechanical
    its loads to the stall), measured in the campaign's order and fitted, from the nominal, on
    every point up to a checkpoint (:data:`CHECKPOINTS`) until the targets are reached:
    (points, modelled bench s, estimate, reached) at the first checkpoint reaching them, or
    at the last."""
    from labrig.runner.engine import RunEngine
    from labrig.runner.protocol import protocol_class

    with store.locked(out) as archive, connect(bench, sim=True) as b:
        for name in RUNS:
            RunEngine(b, archive, progress=False).run(protocol_class(name).from_values({}))
    with store.open(out, "r") as a:
        runs = [(r.protocol, dict(r.parameters), r.points) for r in a.runs]
    opts = AdaptiveOptions.from_values(dict(adaptive_class("preload").from_values({}).values))
    model = LoopModel(load_motor("paper"), steps_per_cycle=opts.steps_per_cycle,
                      settle_cycles=125, with_load=True)  # settle_s 0.05 s at 2.5 kHz
    before = no_observations()
    n0, t0 = 0, 0.0
    row: tuple = (0, 0.0, None, False)
    for name, params, pts in runs:
        for n in CHECKPOINTS.get(name, ()):
            if n > len(pts) and n != CHECKPOINTS[name][-1]:
                continue
            p = pts.iloc[:n]
            got = run_observations(name, params, p)
            assert got is not None
            est = model.fit(got[0].concat(before), None)
            reached = all(est.sigma_rel[q] <= g for q, g in goals.items())
            row = (n0 + len(p), t0 + modelled_s(name, params, p), est, reached)
            if reached:
                return row
        got = run_observations(name, params, pts)
        assert got is not None
        before = before.concat(got[0])
        n0 += len(pts)
        t0 += modelled_s(name, params, pts)
    return row


def adaptive(bench: Path, out: Path, target: str):
    """The adaptive runs of :data:`RUNS` in one archive, each fitting the earlier ones' points
    with its own, until one ends with the targets reached: (the last run's result, points and
    modelled bench s of all, decision CPU and wall times per protocol, stop reasons)."""
    values = {"adaptive": True, "adaptive_target": target, "adaptive_motor": "paper"}
    results, n, t = [], 0, 0.0
    times: dict[str, list[float]] = {}
    walls: dict[str, list[float]] = {}
    with store.locked(out) as archive, connect(bench, sim=True) as b:
        engine = AdaptiveRunEngine(b, archive, progress=False)
        for name in RUNS:
            proto = make_protocol(name, {}, values)
            proto = timed(name)(values=proto.values)
            results.append(engine.run(proto))
            times[name] = proto.__dict__.get("_times", [])
            walls[name] = proto.__dict__.get("_walls", [])
            if str(results[-1].summary.get("adaptive_stop", "")).startswith("targets reached"):
                break
    with store.open(out, "r") as a:
        for r in a.runs:
            n += len(r.points)
            t += float(r.points["bench_time_model_s"].iloc[-1])
    stops = [f"{name}: {r.summary.get('adaptive_stop', '')} ({r.n_points} points)"
             for name, r in zip(RUNS, results)]
    return results[-1], n, t, times, walls, stops


def _dev(value: float, sigma: float, truth: float) -> float:
    return (value - truth) / sigma if sigma > 0 else math.nan


def _row(name, design, n, t, reached, values, sigmas, truth, note=""):
    cells = []
    for q in ("k3_n_per_m", "mu"):
        v, sg = values[q], sigmas[q]
        cells.append(f"{v:>10.4g} {100 * sg / v:>7.2f} {_dev(v, sg, getattr(truth, q)):>+6.2f}")
    print(f"{name:<17} {design:<9} {n:>6} {t:>8.0f} {reached:>7} {cells[0]} {cells[1]} {note}")


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    quick = "--quick" in argv
    grids = "--adaptive-only" not in argv
    target = argv[argv.index("--target") + 1] if "--target" in argv else "k3=3%,mu=3%"
    goals = parse_targets(target)
    truths = [TRUTHS[0], TRUTHS[-1]] if quick else TRUTHS
    named = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--truth"]
    if named:
        unknown = sorted(set(named) - {n for n, _ in TRUTHS})
        if unknown:
            raise SystemExit(f"--truth {unknown}: truths are {[n for n, _ in TRUTHS]}")
        truths = [t for t in TRUTHS if t[0] in named]
    print(f"adaptive {' + '.join(RUNS)} vs their fixed grids, targets {target} (relative 1 "
          "sigma), "
          f"{len(truths)} truths{' (--quick)' if quick else ''}; bench time from the model; "
          "both fitted from paper by the loop's estimator (k3, mu, gamma, force gain)")
    print(f"{'truth':<17} {'design':<9} {'points':>6} {'bench s':>8} {'reached':>7} "
          f"{'k3':>10} {'s(k3)%':>7} {'dev':>6} {'mu':>7} {'s(mu)%':>7} {'dev':>6}")
    ratios_n, ratios_t = [], []
    decisions: dict[str, list[float]] = {}
    decision_walls: list[float] = []
    recovered = {"adaptive": [], "fixed": []}
    for name, body in truths:
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp)
            bench = bench_file(folder, body)
            truth = load_motor(folder / "truth.toml")
            res, n_a, t_a, times, walls, stops = adaptive(bench, folder / "adaptive.h5",
                                                          target)
            grid = fixed_grids(bench, folder / "grid.h5", goals) if grids else None
        for k, v in times.items():
            decisions.setdefault(k, []).extend(v)
        decision_walls.extend(x for v in walls.values() for x in v)
        every = [x for v in times.values() for x in v]
        s = res.summary
        ok = str(s.get("adaptive_stop", "")).startswith("targets reached")
        vals = {q: float(s.get(f"adaptive_{q}", math.nan)) for q in ("k3_n_per_m", "mu")}
        sigs = {q: float(s.get(f"adaptive_sigma_{q}", math.nan)) for q in ("k3_n_per_m", "mu")}
        dec = (f"decision CPU s mean {np.mean(every):.2f} max {np.max(every):.2f}"
               if every else "")
        _row(name, "adaptive", n_a, t_a, str(ok), vals, sigs, truth, dec)
        if grid is not None:
            n_g, t_g, est, reached = grid
            sig_g = {q: est.sigma_rel[q] * est.values[q] for q in ("k3_n_per_m", "mu")}
            _row("", "fixed", n_g, t_g, str(bool(reached)), est.values, sig_g, truth,
                 "" if reached else f"(all {n_g} points)")
        for line in stops:
            print(f"{'':<17} stop {line}")
        if res.status != "complete" or res.error:
            print(f"{'':<17} [{res.status}: {(res.error.strip().splitlines() or [''])[-1]}]")
        sys.stdout.flush()
        if grid is not None and ok and grid[3]:
            ratios_n.append(n_g / n_a)
            ratios_t.append(t_g / t_a)
            for design, v, sg in (("adaptive", vals, sigs), ("fixed", est.values, sig_g)):
                recovered[design].append(all(abs(_dev(v[q], sg[q], getattr(truth, q))) <= 2
                                             for q in ("k3_n_per_m", "mu")))
    if ratios_n:
        print(f"where both reached the targets ({len(ratios_n)} of {len(truths)}): "
              f"fixed/adaptive points x{np.median(ratios_n):.2f}, bench time "
              f"x{np.median(ratios_t):.2f} (median; goal >= 2); k3 and mu within 2 sigma: "
              f"adaptive {sum(recovered['adaptive'])} of {len(ratios_n)}, fixed "
              f"{sum(recovered['fixed'])} of {len(ratios_n)}")
    elif grids:
        print("no truth where both designs reached the targets")
    every = [x for v in decisions.values() for x in v]
    if every:
        print(f"decision CPU time per point over all runs: mean {np.mean(every):.2f} s, "
              f"median {np.median(every):.2f} s, max {np.max(every):.2f} s "
              f"({len(every)} decisions; goal < 1 s); wall time mean "
              f"{np.mean(decision_walls):.2f} s, max {np.max(decision_walls):.2f} s")
        for k, v in decisions.items():
            if v:
                print(f"  {k}: mean {np.mean(v):.2f} s, median {np.median(v):.2f} s, max "
                      f"{np.max(v):.2f} s ({len(v)} decisions)")


if __name__ == "__main__":
    main()
