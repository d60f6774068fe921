"""Hostile-input suite: damaged archives under every command that reads one, and a fault
(Ctrl-C, SIGKILL) at every write step of the archive, the fit store, the importer and sweeps,
each followed by ``labrig check``. Each test prints its counts (tried / clean / traceback /
wrong success / lost) and requires all but "tried" and "clean" to be 0."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

import tests.hostile as H
from labrig import store
from labrig.store import faults

RUNS = [H.COMPLETE, H.INCOMPLETE, H.IMPORTED]
ALL = {"file", *RUNS, H.FIT, H.SWEEP}
#: damages ``labrig report`` (seconds per call: it draws every figure) is tried on, one or two
#: per kind of part
REPORT_SAMPLE = {"truncated to 60 %", "format attribute an integer", "flipped byte in points",
                 "status an integer", "points not compound", "fit: table columns missing",
                 "sweep: n_variants missing", "imported run: source not JSON"}


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    work = tmp_path_factory.mktemp("hostile")
    path = work / "base.h5"
    csv = H.build_base(path, work)
    return path, csv


def _commands(f: Path, work: Path, csv: Path) -> dict[str, tuple[list[str], set[str], bool]]:
    """command -> (argv, parts it reads, run it only when the damage is fatal to those parts:
    a command that would otherwise run for long, fitting or driving the bench)."""
    return {
        "show": (["show", str(f)], ALL, False),
        "check": (["check", str(f)], ALL, False),
        "export": (["export", str(f), "--csv", str(work / "csv")], {"file", *RUNS}, False),
        "report": (["report", str(f), "--out", str(work / "report")],
                   {"file", *RUNS, H.FIT, H.SWEEP}, True),
        "fit": (["fit", str(f), "--runs", "run-0001", "--no-write"], {"file", H.COMPLETE},
                True),
        "run --resume": (["run", "--resume", str(f), "--quiet"], {"file", H.INCOMPLETE}, True),
        "import": (["import", str(csv), "--kind", "preload", "--out", str(f)], {"file"}, False),
    }


@pytest.mark.timeout(900)   # about a minute alone; more on a shared machine
def test_damaged_archive_matrix(base, tmp_path):
    path, csv = base
    tally, repair = H.Tally(), H.Tally()
    seconds: dict[str, float] = {}
    for k, damage in enumerate(H.DAMAGES):
        damaged = tmp_path / f"d{k}.h5"
        for command, (argv, reads, only_fatal) in _commands(damaged, tmp_path, csv).items():
            if only_fatal and not (damage.fatal and damage.part in reads):
                continue
            if command == "report" and damage.name not in REPORT_SAMPLE:
                continue
            H.copy(path, damaged)
            damage.apply(damaged)
            intact = [r for r in RUNS if r != damage.part and damage.part != "file"]
            before = H.intact_points(damaged, intact)
            t0 = time.perf_counter()
            rc, _, err, escaped = H.run_cli(argv)
            seconds[command] = seconds.get(command, 0.0) + time.perf_counter() - t0
            what = f"{command} on '{damage.name}': exit {rc}: {err.strip()[-300:]}"
            outcome = H.error_outcome(rc, err, escaped)
            if outcome is None and rc == 0 and damage.part in reads \
                    and (damage.fatal or command in ("show", "check")):
                outcome = "wrong success"
            if outcome is None and H.intact_points(damaged, intact) != before:
                outcome = "lost"
            tally.add(outcome or "clean", what)
        # repair: the damaged part goes to lost+found (never deleted), then check is clean
        H.copy(path, damaged)
        damage.apply(damaged)
        rc, _, err, escaped = H.run_cli(["check", "--repair", str(damaged)])
        outcome = H.error_outcome(rc, err, escaped)
        if outcome is None and damage.part != "file":
            rc2, _, err2, _ = H.run_cli(["check", str(damaged)])
            with h5py.File(damaged, "r") as f:
                kept = damage.part in f or any(
                    str(g.attrs.get("lost_original_path", "")) == damage.part
                    for g in f.get("lost+found", {}).values())
            if rc != 0 or rc2 != 0:
                outcome = "wrong success"   # repair claimed to finish, check still fails
                err = err + err2
            elif not kept and damage.part != H.SWEEP + "/inputs":
                outcome = "lost"
        repair.add(outcome or "clean", f"check --repair on '{damage.name}': {err.strip()[-300:]}")
    print("\n" + tally.line("damaged archives x commands"))
    print(repair.line("damaged archives, check --repair"))
    print("seconds per command: " + ", ".join(f"{c} {t:.1f}" for c, t in seconds.items()))
    tally.assert_clean()
    repair.assert_clean()


# --- faults at every write step -----------------------------------------------------------
def _count_steps(flow: str, path: Path, csv: Path) -> int:
    labels: list[str] = []
    faults.hook = labels.append
    try:
        H.run_flow(flow, path, csv)
    finally:
        faults.hook = None
    return len(labels)


def _after_fault(path: Path, base_points: dict[str, bytes], tally: H.Tally, what: str) -> None:
    """``labrig check`` after a fault: no damage, only half-built parts (which --repair moves);
    every earlier run's points as before."""
    rc, out, err, escaped = H.run_cli(["check", str(path), "--json"])
    outcome = H.error_outcome(rc, err, escaped)
    if outcome is None:
        findings = json.loads(out)["findings"] if out.strip().startswith("{") else []
        kinds = {f["kind"] for f in findings}
        if "damaged" in kinds:
            outcome = "wrong success"   # the writer left damage, not a clean stop
        elif rc != 0:
            rc, _, err, escaped = H.run_cli(["check", "--repair", str(path)])
            outcome = H.error_outcome(rc, err, escaped) or ("wrong success" if rc else None)
    if outcome is None and H.intact_points(path, list(base_points)) != base_points:
        outcome = "lost"
    tally.add(outcome or "clean", f"{what}: {err.strip()[-300:]}")


@pytest.mark.timeout(900)   # about a minute alone; more on a shared machine
def test_ctrl_c_at_every_write_step(base, tmp_path):
    path, csv = base
    tally = H.Tally()
    base_points = H.intact_points(path, RUNS)
    for flow in H.FLOWS:
        n = _count_steps(flow, H.copy(path, tmp_path / "count.h5"), csv)
        assert n >= 3, flow
        for step in range(1, n + 1):
            target = H.copy(path, tmp_path / f"{flow}-{step}.h5")
            seen = [0]

            def hook(label: str, step: int = step) -> None:
                seen[0] += 1
                if seen[0] == step:
                    raise KeyboardInterrupt(label)

            faults.hook = hook
            interrupted = False
            try:
                H.run_flow(flow, target, csv)
            except KeyboardInterrupt:
                interrupted = True
            finally:
                faults.hook = None
            if not interrupted:
                tally.add("wrong success", f"{flow} step {step}: the fault never fired")
                continue
            _after_fault(target, base_points, tally, f"Ctrl-C in {flow} at step {step}")
            target.unlink()
    print("\n" + tally.line("Ctrl-C at every write step"))
    tally.assert_clean()


_KILL_SCRIPT = """
import sys
sys.path.insert(0, {root!r})
from pathlib import Path
from tests.hostile import run_flow
run_flow({flow!r}, Path({path!r}), Path({csv!r}))
"""


@pytest.mark.timeout(900)   # about a minute alone; more on a shared machine
def test_sigkill_at_write_steps(base, tmp_path):
    """SIGKILL (``LABRIG_FAULT_AT_WRITE=N:kill``) at every third write step of the importer
    and the fit store and every fifth of a run and a sweep (a process each), then ``labrig
    check``; the Ctrl-C test covers every step."""
    path, csv = base
    tally = H.Tally()
    base_points = H.intact_points(path, RUNS)
    root = str(Path(__file__).resolve().parent.parent)
    for flow in ("import", "fit", "run", "sweep"):
        n = _count_steps(flow, H.copy(path, tmp_path / "count.h5"), csv)
        steps = range(1, n + 1, 3 if flow in ("import", "fit") else 5)
        for step in steps:
            target = H.copy(path, tmp_path / f"kill-{flow}-{step}.h5")
            env = {**os.environ, faults.ENV: f"{step}:kill"}
            script = _KILL_SCRIPT.format(root=root, flow=flow, path=str(target), csv=str(csv))
            proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                                  text=True, timeout=120)
            if proc.returncode != -9:
                tally.add("wrong success", f"{flow} step {step}: exit {proc.returncode} "
                                           f"{proc.stderr[-300:]}")
                continue
            _after_fault(target, base_points, tally, f"SIGKILL in {flow} at step {step}")
            target.unlink()
    print("\n" + tally.line("SIGKILL at write steps"))
    tally.assert_clean()
