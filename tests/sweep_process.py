"""A `labrig sweep` run in a subprocess of its own session (so a signal can reach its whole
process group, Dask workers included), read until it reports finished chunks; shared by the
signal tests of tests/test_sweep.py and tests/test_errors.py."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def start_sweep(spec: Path, out: Path, scheduler: str | None = None) -> subprocess.Popen:
    """``labrig sweep SPEC --out OUT`` on one embedded worker (or on the running cluster of
    ``scheduler``, ``--scheduler ADDRESS``), progress as lines on stderr (a pipe)."""
    where = ["--scheduler", scheduler] if scheduler else ["--workers", "1"]
    return subprocess.Popen(
        [sys.executable, "-m", "labrig", "sweep", str(spec), "--out", str(out), *where,
         "--progress", "lines", "--no-dashboard"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
        cwd=ROOT)


def wait_for_chunks(proc: subprocess.Popen, n: int, timeout_s: float = 120.0) -> list[str]:
    """The sweep's first ``n`` "chunk ... done" progress lines, fewer if its stderr ends or
    ``timeout_s`` passes first."""
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    while len(lines) < n and time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        if "chunk" in line and "done" in line:
            lines.append(line)
    return lines


def stop_after_first_chunk(proc: subprocess.Popen, sig: int, *, group: bool = True,
                           before: Callable[[], None] | None = None) -> tuple[int, str]:
    """Once the sweep reports its first finished chunk, run ``before`` (if given), then send
    ``sig`` to its process group (``group``: as a terminal sends Ctrl-C, the Dask workers too)
    or to the sweep process alone; returns ``(exit status, stderr)``. A sweep that outlives
    this (a failed check, no exit within 60 s) is killed with its group."""
    try:
        assert wait_for_chunks(proc, 1), "the sweep ended before reporting a chunk"
        if before is not None:
            before()
        if group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        err = proc.stderr.read()
        return proc.wait(timeout=60), err
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
