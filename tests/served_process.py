"""`labrig sim serve --write-bench` as a subprocess for tests: the resources it prints and the
bench file it writes."""

from __future__ import annotations

import contextlib
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

from labrig.bench.serve import read_served_resources


@contextlib.contextmanager
def sim_serve(directory: Path, expect: str,
              clock: str = "wall") -> Iterator[tuple[dict[str, str], Path]]:
    """Start `labrig sim serve --clock CLOCK --write-bench DIRECTORY/served.toml`; yield
    ``(resources, bench file)`` once it prints ``serving`` (``resources``: name -> resource,
    which must hold ``expect``, within 120 s); terminated on leaving."""
    bench_file = directory / "served.toml"
    proc = subprocess.Popen([sys.executable, "-m", "labrig.cli", "sim", "serve", "--clock", clock,
                             "--write-bench", str(bench_file)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        resources = read_served_resources(proc.stdout)
        assert expect in resources, (proc.stderr.read() if proc.poll() is not None
                                     else resources)
        yield resources, bench_file
    finally:
        proc.terminate()
        proc.wait(timeout=30)
