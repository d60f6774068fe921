"""Adaptive preload runs against today's fixed grid, over truths from the physical box
(issue 21, benchmark).

Each truth is a motor TOML (``base = "paper"`` with k3 and mu changed; and the ``bench``
preset) simulated by the embedded bench (``--sim``, the virtual clock); both designs are fitted
from the nominal ``paper`` by the adaptive loop's estimator (:mod:`labrig.adaptive.estimator`:
k3 and mu, the rest held at the nominal's values), so the comparison is of the designs:

* adaptive: :class:`labrig.adaptive.AdaptivePreload`, targets sigma(k3)/k3 <= 3 % and
  sigma(mu)/mu <= 3 %, at most 24 points;
* fixed: today's preload grid (1-12 N in 1 N steps, both directions: 24 points), fitted on its
  first 6, 12, 18 and 24 points (the grid's order) to find where it reaches the targets.

Bench time is the bench-time model's (:mod:`labrig.adaptive.loop`, defaults: a preload change
60 s, a point 1.25 s). Printed per truth: points and modelled bench time to reach the targets
(or not reached), the final k3 and mu with sigma and dev/sigma, and the decision's wall time
per point (the loop's fit and the criterion). Goals: 2x fewer points and 2x less bench time
than the grid at the same recovery (|dev| <= 2 sigma); under 1 s per decision.

Usage: ``python benchmarks/bench_adaptive.py [--quick]`` (``--quick``: 2 truths, ``bench``
and one from the box; the full set of 6 takes about an hour on a loaded 2-core machine).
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
from labrig.adaptive.estimator import LoopModel, Observations, Settings
from labrig.adaptive.options import AdaptiveOptions
from labrig.adaptive.protocols import adaptive_class
from labrig.bench.bench import connect
from labrig.bench.config import load_bench, section_defaults
from labrig.physics.params import load_motor

TARGETS = {"k3_n_per_m": 0.03, "mu": 0.03}
#: (name, motor TOML body) over the box k3 3e8-5e9 N/m, mu 0.1-0.6, and the bench preset
TRUTHS = [
    ("bench", 'base = "bench"\n'),
    ("k3=3e9 mu=0.4", 'base = "paper"\nk3_n_per_m = 3.0e9\nmu = 0.4\n'),
    ("k3=3e8 mu=0.15", 'base = "paper"\nk3_n_per_m = 3.0e8\nmu = 0.15\n'),
    ("k3=8e8 mu=0.5", 'base = "paper"\nk3_n_per_m = 8.0e8\nmu = 0.5\n'),
    ("k3=1.5e9 mu=0.1", 'base = "paper"\nk3_n_per_m = 1.5e9\nmu = 0.1\n'),
    ("k3=5e9 mu=0.6", 'base = "paper"\nk3_n_per_m = 5.0e9\nmu = 0.6\n'),
]
PREFIXES = (6, 12, 18, 24)


AdaptivePreload = adaptive_class("preload")


class TimedPreload(AdaptivePreload):  # type: ignore[misc, valid-type]
    """The adaptive preload protocol with the CPU time of each decision recorded."""

    def next_point(self, index, done):
        t = time.process_time()
        try:
            return super().next_point(index, done)
        finally:
            if index >= self._opts().coarse_points:
                self.__dict__.setdefault("_times", []).append(time.process_time() - t)


def bench_file(folder: Path, body: str) -> Path:
    (folder / "truth.toml").write_text(body)
    text = load_bench().text.replace('motor = "paper"', f'motor = "{folder / "truth.toml"}"')
    path = folder / "bench.toml"
    path.write_text(text)
    return path


def fixed_grid(bench: Path, out: Path) -> tuple[list, float]:
    """Today's 24-point grid; per prefix: (n, modelled bench s, estimate)."""
    from labrig.runner.engine import RunEngine
    from labrig.protocols.preload import PreloadSpeed

    with store.locked(out) as archive, connect(bench, sim=True) as b:
        RunEngine(b, archive, progress=False).run(PreloadSpeed.from_values({}))
    with store.open(out, "r") as a:
        pts = a.runs[-1].points
    opts = AdaptiveOptions.from_values(dict(AdaptivePreload.from_values({}).values))
    model = LoopModel(load_motor("paper"), steps_per_cycle=opts.steps_per_cycle,
                      settle_cycles=125)
    rounding = float(section_defaults("load_cell")["resolution_n"]) / math.sqrt(12)
    rows = []
    t0 = time.perf_counter()
    for n in PREFIXES:
        p = pts.iloc[:n]
        k = len(p)
        target = p["preload_target_n"].to_numpy(float)
        s = Settings(target, np.zeros(k), p["direction"].to_numpy(float), np.full(k, 2500.0),
                     np.full(k, 100.0), np.full(k, 50.0), np.full(k, 500))
        obs = Observations(s, p["velocity_m_s"].to_numpy(), p["velocity_sigma_m_s"].to_numpy(),
                           np.hypot(p["preload_sigma_n"].to_numpy(), rounding), np.zeros(k),
                           p["preload_n"].to_numpy(float) - target, np.zeros(k))
        est = model.fit(obs, None)
        changes = int(np.unique(p["preload_target_n"]).size)
        bench_s = changes * opts.preload_change_s + k * (0.05 + 0.2 + opts.overhead_s)
        rows.append((n, bench_s, est))
    return rows, (time.perf_counter() - t0) / len(PREFIXES)


def adaptive(bench: Path, out: Path):
    proto = make_protocol("preload", {}, {"adaptive": True, "adaptive_target": "k3=3%,mu=3%",
                                          "adaptive_max_points": 24, "adaptive_motor": "paper"})
    proto = TimedPreload(values=proto.values)
    with store.locked(out) as archive, connect(bench, sim=True) as b:
        res = AdaptiveRunEngine(b, archive, progress=False).run(proto)
    with store.open(out, "r") as a:
        pts = a.runs[-1].points
    return res, pts, proto.__dict__.get("_times", [])


def _dev(value: float, sigma: float, truth: float) -> float:
    return (value - truth) / sigma if sigma > 0 else math.nan


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    quick = "--quick" in argv
    truths = TRUTHS[:2] if quick else TRUTHS
    print(f"adaptive vs fixed preload grid, targets sigma/value <= 3 % (k3, mu), "
          f"{len(truths)} truths{' (--quick)' if quick else ''}; bench time from the model")
    head = (f"{'truth':<17} {'design':<9} {'points':>6} {'bench s':>8} {'reached':>7} "
            f"{'k3':>10} {'s(k3)%':>7} {'dev':>6} {'mu':>7} {'s(mu)%':>7} {'dev':>6} "
            f"{'s/decision':>10}")
    print(head)
    ratios_n, ratios_t = [], []
    for name, body in truths:
        with tempfile.TemporaryDirectory() as tmp:
            folder = Path(tmp)
            bench = bench_file(folder, body)
            truth = load_motor(folder / "truth.toml")
            res, pts, times = adaptive(bench, folder / "adaptive.h5")
            grid, grid_fit_s = fixed_grid(bench, folder / "grid.h5")
        s = res.summary
        ok = str(s.get("adaptive_stop", "")).startswith("targets reached")
        n_a = len(pts)
        t_a = float(pts["bench_time_model_s"].iloc[-1])
        vals = {}
        for q in ("k3_n_per_m", "mu"):
            v, sg = float(s.get(f"adaptive_{q}", math.nan)), float(s.get(f"adaptive_sigma_{q}",
                                                                            math.nan))
            vals[q] = (v, sg, _dev(v, sg, getattr(truth, q)))
        dec = f"{np.mean(times):.2f}" if times else ""
        print(f"{name:<17} {'adaptive':<9} {n_a:>6} {t_a:>8.0f} {str(ok):>7} "
              f"{vals['k3_n_per_m'][0]:>10.4g} {100 * vals['k3_n_per_m'][1] / vals['k3_n_per_m'][0]:>7.2f} "
              f"{vals['k3_n_per_m'][2]:>+6.2f} {vals['mu'][0]:>7.4g} "
              f"{100 * vals['mu'][1] / vals['mu'][0]:>7.2f} {vals['mu'][2]:>+6.2f} {dec:>10}")
        reached = [r for r in grid if all(r[2].sigma_rel[q] <= g for q, g in TARGETS.items())]
        n_g, t_g, est = reached[0] if reached else grid[-1]
        sg = est.sigma_rel
        print(f"{'':<17} {'fixed':<9} {n_g:>6} {t_g:>8.0f} {str(bool(reached)):>7} "
              f"{est.values['k3_n_per_m']:>10.4g} {100 * sg['k3_n_per_m']:>7.2f} "
              f"{_dev(est.values['k3_n_per_m'], sg['k3_n_per_m'] * est.values['k3_n_per_m'], truth.k3_n_per_m):>+6.2f} "
              f"{est.values['mu']:>7.4g} {100 * sg['mu']:>7.2f} "
              f"{_dev(est.values['mu'], sg['mu'] * est.values['mu'], truth.mu):>+6.2f} "
              f"{grid_fit_s:>10.2f}")
        print(f"{'':<17} stop: {s.get('adaptive_stop', '')}"
              + ("" if res.status == "complete" and not res.error else
                 f" [{res.status}: {(res.error.strip().splitlines() or [''])[-1]}]"), flush=True)
        if ok and reached:
            ratios_n.append(n_g / n_a)
            ratios_t.append(t_g / t_a)
    if ratios_n:
        print(f"where both reached the targets: fixed/adaptive points x{np.median(ratios_n):.2f}, "
              f"bench time x{np.median(ratios_t):.2f} (median; goal >= 2)")
    else:
        print("no truth where both designs reached the targets")


if __name__ == "__main__":
    main()
