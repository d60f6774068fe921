"""Adaptive preload runs against today's fixed grid, over truths from the physical box
(issue 21, benchmark; results in docs/adaptive.md).

Each truth is a motor TOML (``base = "paper"`` with k3 and mu changed; and the ``bench``
preset) simulated by the embedded bench (``--sim``, the virtual clock); both designs are fitted
from the nominal ``paper`` by the adaptive loop's estimator (:mod:`labrig.adaptive.estimator`:
k3, mu, gamma and the force gain, the rest held at the nominal's values), so the comparison is
of the designs:

* adaptive: the adaptive preload protocol, the targets given (default sigma(k3)/k3 <= 3 % and
  sigma(mu)/mu <= 3 %), at most 24 points;
* fixed: today's preload grid (1-12 N in 1 N steps, both directions: 24 points), fitted on its
  first 6, 8, ..., 24 points (the grid's order) to find where it reaches the targets.

Bench time is the bench-time model's (:mod:`labrig.adaptive.loop`, defaults: a preload change
60 s, a point 1.25 s). Printed per truth: points and modelled bench time to reach the targets
(or not reached), the final k3 and mu with sigma and dev/sigma, and the CPU time of each
decision (the loop's fit, the reachability and the criterion). Goals: 2x fewer points and 2x
less bench time than the grid at the same recovery (|dev| <= 2 sigma); under 1 s per decision.

Usage: ``python benchmarks/bench_adaptive.py [--quick] [--target k3=3%,mu=3%]``
(``--quick``: 2 truths, ``bench`` and one from the box; the 6 take ~20 min on the loaded
2-core machine).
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
    ("bench", 'base = "bench"\n'),
    ("k3=3e9 mu=0.4", 'base = "paper"\nk3_n_per_m = 3.0e9\nmu = 0.4\n'),
    ("k3=3e8 mu=0.15", 'base = "paper"\nk3_n_per_m = 3.0e8\nmu = 0.15\n'),
    ("k3=8e8 mu=0.5", 'base = "paper"\nk3_n_per_m = 8.0e8\nmu = 0.5\n'),
    ("k3=1.5e9 mu=0.1", 'base = "paper"\nk3_n_per_m = 1.5e9\nmu = 0.1\n'),
    ("k3=5e9 mu=0.6", 'base = "paper"\nk3_n_per_m = 5.0e9\nmu = 0.6\n'),
]
PREFIXES = tuple(range(6, 25, 2))
#: the runs of the campaign that together can reach k3 and mu, in the campaign's order
RUNS = ("amplitude_frequency", "preload")


def timed(name: str):
    """The adaptive protocol ``name`` with the CPU time of each decision recorded."""
    base = adaptive_class(name)

    class Timed(base):  # type: ignore[misc, valid-type]
        def next_point(self, index, done):
            t = time.process_time()
            try:
                return super().next_point(index, done)
            finally:
                if index >= self._opts().coarse_points:
                    self.__dict__.setdefault("_times", []).append(time.process_time() - t)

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


def fixed_grids(bench: Path, out: Path) -> list:
    """Today's grids of :data:`RUNS` (amplitude 30 frequencies, preload 24 points), the last
    run fitted on its first 6, 8, ..., 24 points (the grid's order) with the earlier runs' all;
    per prefix: (points, modelled bench s, estimate)."""
    from labrig.runner.engine import RunEngine
    from labrig.runner.protocol import protocol_class

    with store.locked(out) as archive, connect(bench, sim=True) as b:
        for name in RUNS:
            RunEngine(b, archive, progress=False).run(protocol_class(name).from_values({}))
    with store.open(out, "r") as a:
        runs = [(r.protocol, dict(r.parameters), r.points) for r in a.runs]
    opts = AdaptiveOptions.from_values(dict(adaptive_class("preload").from_values({}).values))
    model = LoopModel(load_motor("paper"), steps_per_cycle=opts.steps_per_cycle,
                      settle_cycles=125)  # settle_s 0.05 s at 2.5 kHz
    first = no_observations()
    n0, t0 = 0, 0.0
    for name, params, pts in runs[:-1]:
        got = run_observations(name, params, pts)
        assert got is not None
        first = first.concat(got[0])
        n0 += len(pts)
        t0 += modelled_s(name, params, pts)
    name, params, pts = runs[-1]
    rows = []
    for n in PREFIXES:
        p = pts.iloc[:n]
        got = run_observations(name, params, p)
        assert got is not None
        est = model.fit(got[0].concat(first), None)
        rows.append((n0 + len(p), t0 + modelled_s(name, params, p), est))
    return rows


def adaptive(bench: Path, out: Path, target: str):
    """The adaptive runs of :data:`RUNS` in one archive (each fits the earlier ones' points
    with its own): (the last run's result, points and modelled bench s of all, decision
    CPU times, stop reasons)."""
    values = {"adaptive": True, "adaptive_target": target, "adaptive_motor": "paper"}
    results, n, t, times = [], 0, 0.0, []
    with store.locked(out) as archive, connect(bench, sim=True) as b:
        engine = AdaptiveRunEngine(b, archive, progress=False)
        for name in RUNS:
            proto = make_protocol(name, {}, values)
            proto = timed(name)(values=proto.values)
            results.append(engine.run(proto))
            times += proto.__dict__.get("_times", [])
    with store.open(out, "r") as a:
        for r in a.runs:
            n += len(r.points)
            t += float(r.points["bench_time_model_s"].iloc[-1])
    stops = [f"{name}: {r.summary.get('adaptive_stop', '')} ({r.n_points} points)"
             for name, r in zip(RUNS, results)]
    return results[-1], n, t, times, stops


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
    target = argv[argv.index("--target") + 1] if "--target" in argv else "k3=3%,mu=3%"
    goals = parse_targets(target)
    truths = TRUTHS[:2] if quick else TRUTHS
    print(f"adaptive {' + '.join(RUNS)} vs their fixed grids, targets {target} (relative 1 "
          "sigma), "
          f"{len(truths)} truths{' (--quick)' if quick else ''}; bench time from the model; "
          "both fitted from paper by the loop's estimator (k3, mu, gamma, force gain)")
    print(f"{'truth':<17} {'design':<9} {'points':>6} {'bench s':>8} {'reached':>7} "
          f"{'k3':>10} {'s(k3)%':>7} {'dev':>6} {'mu':>7} {'s(mu)%':>7} {'dev':>6}")
    ratios_n, ratios_t, decisions = [], [], []
    recovered = {"adaptive": [], "fixed": []}
    for name, body in truths:
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp)
            bench = bench_file(folder, body)
            truth = load_motor(folder / "truth.toml")
            res, n_a, t_a, times, stops = adaptive(bench, folder / "adaptive.h5", target)
            grid = fixed_grids(bench, folder / "grid.h5")
        decisions += times
        s = res.summary
        ok = str(s.get("adaptive_stop", "")).startswith("targets reached")
        vals = {q: float(s.get(f"adaptive_{q}", math.nan)) for q in ("k3_n_per_m", "mu")}
        sigs = {q: float(s.get(f"adaptive_sigma_{q}", math.nan)) for q in ("k3_n_per_m", "mu")}
        dec = (f"decision CPU s mean {np.mean(times):.2f} max {np.max(times):.2f}"
               if times else "")
        _row(name, "adaptive", n_a, t_a, str(ok), vals, sigs, truth, dec)
        reached = [r for r in grid if all(r[2].sigma_rel[q] <= g for q, g in goals.items())]
        n_g, t_g, est = reached[0] if reached else grid[-1]
        sig_g = {q: est.sigma_rel[q] * est.values[q] for q in ("k3_n_per_m", "mu")}
        _row("", "fixed", n_g, t_g, str(bool(reached)), est.values, sig_g, truth,
             "" if reached else f"(all {n_g} points)")
        for line in stops:
            print(f"{'':<17} stop {line}")
        if res.status != "complete" or res.error:
            print(f"{'':<17} [{res.status}: {(res.error.strip().splitlines() or [''])[-1]}]")
        sys.stdout.flush()
        if ok and reached:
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
    else:
        print("no truth where both designs reached the targets")
    if decisions:
        print(f"decision CPU time per point over all runs: mean {np.mean(decisions):.2f} s, "
              f"median {np.median(decisions):.2f} s, max {np.max(decisions):.2f} s "
              f"({len(decisions)} decisions; goal < 1 s)")


if __name__ == "__main__":
    main()
