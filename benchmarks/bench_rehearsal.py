"""The rehearsal over the wire against the in-process simulation, measured in the same run.

1. Campaign wall time: the campaign's five protocols (their default parameters, fit and report
   off: the same work in every case) on the bench `labrig sim serve --clock served` serves (its
   written bench file: generator and scope over HiSLIP, serial instruments on pseudo-terminals,
   the served operator and the served world's clock on the control port), beside the same
   campaign with ``--sim`` (in-process emulators, a virtual clock) and, for reference, on a
   bench served on the wall clock (``sim serve``, whose protocol waits pass for real). The
   serving processes are started once, before the timing. After one untimed round of each with
   the reduced campaign :data:`CAMPAIGN` (imports, compilation, first connections), they take
   turns, ``campaign_repeats`` times each; the median counts (``reduced=True`` times the
   reduced campaign instead). Goal: served time <= 2 x --sim time. The time spent in
   bench-clock waits is printed beside: sleeping on the wall clock, or on the served clock the
   round trips that advance the served world and its physics.
2. Query round trips: pyvisa-py ``resource.query("SOUR1:FREQ?")`` to the served generator over
   HiSLIP and over its raw socket (the same emulator in the same serving process), and the same
   through labrig's ``VisaTransport``; batches of 100 taking turns, 500 queries per method.
   Goal: HiSLIP query time <= 1.5 x raw-socket query time.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from contextlib import ExitStack
from importlib import resources
from pathlib import Path

import pyvisa

from labrig.bench.serve import read_served_resources
from labrig.campaign import run_campaign
from labrig.clock import RealClock, ServedClock
from labrig.transport.visa import VisaTransport

#: the reduced campaign: every protocol, few points, short windows (also tests/test_served_bench.py)
CAMPAIGN = tomllib.loads((resources.files("labrig.data.examples") / "rehearsal-short.toml")
                         .read_text(encoding="utf-8"))
QUERY = "SOUR1:FREQ?"


def _serve(bench_file: Path, clock: str) -> tuple[subprocess.Popen, dict[str, str]]:
    proc = subprocess.Popen([sys.executable, "-m", "labrig.cli", "sim", "serve",
                             "--clock", clock, "--write-bench", str(bench_file)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    resources = read_served_resources(proc.stdout)
    if "generator.hislip" not in resources:
        proc.terminate()
        raise RuntimeError(f"labrig sim serve did not start: {resources}")
    return proc, resources


#: the bench clocks' waiting methods, timed during a campaign
_WAITS = ((RealClock, "wait"), (ServedClock, "wait"), (ServedClock, "wait_until"))


def _campaign_s(bench_file: Path, out: Path, sim: bool,
                overrides: dict | None = None) -> tuple[float, float]:
    """(wall time, time spent in bench-clock waits) of one campaign (s)."""
    out.unlink(missing_ok=True)
    waited = [0.0]
    originals = {(cls, name): getattr(cls, name) for cls, name in _WAITS}

    def timed(method):
        def wait(self, seconds: float) -> None:
            t = time.perf_counter()
            try:
                method(self, seconds)
            finally:
                waited[0] += time.perf_counter() - t
        return wait

    for (cls, name), method in originals.items():
        setattr(cls, name, timed(method))
    try:
        t0 = time.perf_counter()
        result = run_campaign(bench_file, sim=sim, out=out, progress=False, fit=False,
                              report=False, overrides=overrides)
        dt = time.perf_counter() - t0
    finally:
        for (cls, name), method in originals.items():
            setattr(cls, name, method)
    bad = [(r.run, r.status, r.error) for r in result.runs if r.status != "complete"]
    if bad:
        raise RuntimeError(f"campaign ({'--sim' if sim else bench_file.name}) did not "
                           f"complete: {bad}")
    return dt, waited[0]


def main(campaign_repeats: int = 2, reduced: bool = False, query_batches: int = 5,
         query_batch: int = 100, wall: bool = True) -> dict:
    """Run both measurements and print them; ``wall=False`` leaves out the wall-clock served
    bench (the reference, ~3 x the others' time)."""
    with tempfile.TemporaryDirectory() as tmp, ExitStack() as serving:
        served = {"served clock": Path(tmp) / "served-clock.toml"}
        if wall:
            served["wall clock"] = Path(tmp) / "served-wall.toml"
        res: dict[str, str] = {}
        for name, bench_file in served.items():
            proc, got = _serve(bench_file, "served" if name == "served clock" else "wall")
            serving.callback(proc.wait, timeout=30)
            serving.callback(proc.terminate)
            res = res or got
        cases = {**{f"served ({k})": (f, False) for k, f in served.items()},
                 "--sim": (served["served clock"], True)}
        times: dict[str, list[float]] = {k: [] for k in cases}
        waits: dict[str, list[float]] = {k: [] for k in cases}
        for i in range(campaign_repeats + 1):
            for name, (bench_file, sim) in cases.items():
                spec = CAMPAIGN if reduced or not i else {}   # round 0: warm-up
                dt, waited = _campaign_s(bench_file, Path(tmp) / "run.h5", sim, spec)
                if i:
                    times[name].append(dt)
                    waits[name].append(waited)
        camp = {k: statistics.median(v) for k, v in times.items()}
        wait = {k: statistics.median(v) for k, v in waits.items()}

        rm = pyvisa.ResourceManager("@py")
        opened = {"pyvisa-py HiSLIP": rm.open_resource(res["generator.hislip"]),
                  "pyvisa-py raw socket": rm.open_resource(res["generator"])}
        for r in opened.values():
            r.read_termination = r.write_termination = "\n"
            r.timeout = 5000
        labrig = {"labrig VisaTransport HiSLIP": VisaTransport(res["generator.hislip"],
                                                               backend="@py"),
                  "labrig VisaTransport raw socket": VisaTransport(res["generator"],
                                                                   backend="@py")}
        calls = {**{k: r.query for k, r in opened.items()},
                 **{k: t.query for k, t in labrig.items()}}
        want = calls["pyvisa-py raw socket"](QUERY)
        for name, q in calls.items():
            got = q(QUERY)
            if got != want:
                raise RuntimeError(f"{name}: {QUERY} -> {got!r}, raw socket {want!r}")
        batches: dict[str, list[float]] = {k: [] for k in calls}
        for _ in range(query_batches):
            for name, q in calls.items():
                t0 = time.perf_counter()
                for _ in range(query_batch):
                    q(QUERY)
                batches[name].append((time.perf_counter() - t0) / query_batch)
        for r in opened.values():
            r.close()
        for t in labrig.values():
            t.close()

    print(f"{'reduced' if reduced else 'default'} campaign (5 protocols, fit and report off), "
          f"wall time, median of {campaign_repeats} each:")
    for k, v in times.items():
        print(f"  {k:<22}{camp[k]:>8.2f} s   ({', '.join(f'{x:.2f}' for x in v)}); in "
              f"bench-clock waits {wait[k]:.2f} s")
    c_ratio = camp["served (served clock)"] / camp["--sim"]
    print(f"served (served clock) / --sim: {c_ratio:.2f}  (goal <= 2: "
          f"{'met' if c_ratio <= 2 else 'NOT met'})")
    w_ratio = float("nan")
    if wall:
        w_ratio = camp["served (wall clock)"] / camp["--sim"]
        busy = (camp["served (wall clock)"] - wait["served (wall clock)"]) / camp["--sim"]
        print(f"served (wall clock) / --sim: {w_ratio:.2f}; without its real-time waits: "
              f"{busy:.2f}")

    med = {k: statistics.median(v) for k, v in batches.items()}
    n = query_batches * query_batch
    print(f"\n{QUERY!r} round trips to the served generator, N = {n} per method "
          f"(median batch of {query_batch}):")
    for k, v in med.items():
        print(f"  {k:<34}{v * 1e6:>9.1f} us   {1 / v:>8.0f} /s")
    q_ratio = med["pyvisa-py HiSLIP"] / med["pyvisa-py raw socket"]
    l_ratio = med["labrig VisaTransport HiSLIP"] / med["labrig VisaTransport raw socket"]
    print(f"HiSLIP / raw socket query time: pyvisa-py {q_ratio:.2f}, labrig VisaTransport "
          f"{l_ratio:.2f}  (goal <= 1.5: {'met' if max(q_ratio, l_ratio) <= 1.5 else 'NOT met'})")
    return {"campaign_served_s": camp["served (served clock)"], "campaign_sim_s": camp["--sim"],
            "campaign_ratio": c_ratio, "campaign_ratio_wall_clock": w_ratio,
            "hislip_query_ratio": q_ratio,
            "hislip_transport_query_ratio": l_ratio}


if __name__ == "__main__":
    main()
