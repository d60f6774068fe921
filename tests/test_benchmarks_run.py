"""The quick benchmarks still run against today's API (`make bench` stopped once at
bench_engine.py when the engine started handing protocols the bench's role view). Only that
they finish is checked here: their speed goals are `make bench`'s business, not a test's."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("name", ["bench_engine.py", "bench_wirelog.py"])
def test_benchmark_runs_to_the_end(name):
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / name)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "goal" in done.stdout or "ratio" in done.stdout, done.stdout[-2000:]
