"""Recovery table of the fit over a Latin-hypercube set of simulated truths (issue 17 item 5).

Truths: a scrambled Latin hypercube (``scipy.stats.qmc``, seed 17) over the physical box k3
3e8-5e9 N/m (log), mu 0.1-0.6 (log), gamma 1-3, force gain +-30 % of paper's 0.076 N/V, rail
friction 0-0.5 N and drive-end mass m1 3-10 g (contact loss included), plus the ``bench``
preset. Each is a synthetic campaign (amplitude, preload, mechanical; the typical campaign of
tests/test_fit.py) fitted from the nominal ``paper`` motor with the full model ladder, in the
same run and on the same machine. Printed per truth: the truth, fitted value +- sigma, dev/sigma
and the verdict for k3 and mu, the terms the ladder kept, and the fit's wall and CPU seconds.

Goals: every truth's k3 and mu within 2 sigma, or called not identified; no parameter called
identified with its value more than 3 sigma from the truth; no truth above 60 s of CPU.
Usage: ``python benchmarks/bench_fit_recovery.py [N] [NAME ...]`` (N truths from the hypercube,
default 12; NAMEs: only those truths, e.g. ``lhs-03 bench``). Judged per truth: k3, mu and every
other fitted parameter with a truth (gamma, the force gain, the terms the ladder kept); a row
that breaks a goal is marked ``!``.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time

import numpy as np
from scipy.stats import qmc

from labrig import store
from labrig.fit import FitOptions, fit_archive, fit_data, load_fit_data
from labrig.fit.synthetic import SyntheticCampaign, write_synthetic_campaign
from labrig.physics import longitudinal
from labrig.physics.kinematics import StackDrive
from labrig.physics.params import load_motor

GOAL_CPU_S = 60.0
BOX = {  # name: (low, high, log scale)
    "k3_n_per_m": (3e8, 5e9, True), "mu": (0.1, 0.6, True), "gamma": (1.0, 3.0, False),
    "force_gain_n_per_v": (0.076 * 0.7, 0.076 * 1.3, False),
    "rail_friction_n": (0.0, 0.5, False), "m1_kg": (0.003, 0.010, False),
}


def truths(n: int) -> list[tuple[str, dict]]:
    """``n`` Latin-hypercube truths over :data:`BOX`, then the ``bench`` preset."""
    sample = qmc.LatinHypercube(d=len(BOX), seed=17).random(n)
    out = []
    for k, s in enumerate(sample):
        t = {}
        for (name, (lo, hi, log)), x in zip(BOX.items(), s):
            t[name] = float(math.exp(math.log(lo) + x * math.log(hi / lo)) if log
                            else lo + x * (hi - lo))
        out.append((f"lhs-{k:02d}", t))
    bench = load_motor("bench")
    out.append(("bench", {f: getattr(bench, f) for f in BOX}))
    return out


def _spec(truth) -> SyntheticCampaign:
    df = longitudinal.contact_force_amplitude_n(truth, StackDrive.symmetric(2500, 100, 50))
    return SyntheticCampaign(mechanical_preload_n=round(max(1.2 * df, 2.0), 1),
                             measure_cycles=100)


def _rows(r) -> list[tuple[str, object]]:
    """The parameters to judge: k3 and mu always, and every other fitted parameter with a truth
    (gamma, the force gain, the terms the ladder kept)."""
    out = [(n, r.parameters[n]) for n in ("k3_n_per_m", "mu")]
    out += [(n, p) for n, p in r.parameters.items() if n not in ("k3_n_per_m", "mu")
            and p.role in ("fitted", "derived") and p.truth is not None
            and n != "foot_gain_m_per_v"]
    return out


def main(n: int = 12, only: tuple[str, ...] = ()) -> None:
    paper = load_motor("paper")
    rows, bad = [], 0
    print(f"{'truth':<8} {'parameter':<26} {'truth':>10} {'fitted':>11} {'± sigma':>9} "
          f"{'dev/σ':>7}  {'verdict':<15} {'χ²/ν':>6} {'terms kept':<28} {'wall s':>6} "
          f"{'cpu s':>6}")
    with tempfile.TemporaryDirectory() as tmp:
        # compile the kernels before the first timed fit (numba's cache may be cold)
        warm = os.path.join(tmp, "warm.h5")
        write_synthetic_campaign(warm, paper, _spec(paper), seed=11)
        with store.open(warm) as a:
            fit_data(load_fit_data(a, motor="paper"), FitOptions(
                max_passes=1, max_nfev=1, search_points=2, search_starts=1,
                search_refine_nfev=1))
        for name, changes in truths(n):
            if only and name not in only:
                continue
            truth = paper.replace(**changes)
            path = os.path.join(tmp, f"{name}.h5")
            write_synthetic_campaign(path, truth, _spec(truth), seed=11)
            t0, c0 = time.perf_counter(), time.process_time()
            r = fit_archive(path, motor="paper", write=False, allow_poor=True)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            kept = ",".join(r.info.get("terms_kept", [])) or "-"
            for pname, p in _rows(r):
                dev = p.deviation_sigma
                worst = p.identified and (dev is None or abs(dev) > 3.0)
                miss = pname in ("k3_n_per_m", "mu") and p.identified and not (
                    dev is not None and abs(dev) <= 2.0)
                bad += bool(worst or miss)
                verdict = ("identified" if p.identified else "not identified") + (
                    " !" if worst or miss else "")
                print(f"{name:<8} {pname:<26} {p.truth:>10.4g} {p.value:>11.4g} "
                      f"{p.std_error:>9.3g} {'' if dev is None else f'{dev:+.2f}':>7}  "
                      f"{verdict:<15} {r.reduced_chi2:>6.2f} {kept:<28} {wall:>6.1f} "
                      f"{cpu:>6.1f}", flush=True)
            rows.append((name, cpu))
    over = [nm for nm, cpu in rows if cpu > GOAL_CPU_S]
    print(f"recovery: {bad} violations (marked !) of 'k3 and mu within 2 sigma or not "
          f"identified; no parameter identified beyond 3 sigma' over {len(rows)} truths (goal "
          f"0); CPU per fit max {max(c for _, c in rows):.1f} s (goal <= {GOAL_CPU_S:g} s; "
          f"over: {over or 'none'})")


if __name__ == "__main__":
    args = sys.argv[1:]
    main(int(args[0]) if args and args[0].isdigit() else 12,
         tuple(a for a in args if not a.isdigit()))
