"""Per-file and per-test wall and CPU seconds of a test run recorded with
``LABRIG_TEST_TIMES=DIR`` (tests/conftest.py: one JSON line per test in ``DIR/<worker>.jsonl``),
as the Markdown tables of docs/research/test-time.md.

Usage: .venv/bin/python tools/test_times.py DIR [--files N] [--tests N]
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path


def read_rows(directory: Path) -> list[dict]:
    """Every recorded test, with the worker (``gw0``, ``main``) that ran it."""
    rows = []
    for path in sorted(directory.glob("*.jsonl")):
        for line in path.read_text().splitlines():
            rows.append({**json.loads(line), "worker": path.stem})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("directory", type=Path)
    ap.add_argument("--files", type=int, default=30, help="longest files shown")
    ap.add_argument("--tests", type=int, default=25, help="longest tests shown")
    args = ap.parse_args()
    rows = read_rows(args.directory)
    print("| worker | tests | wall s | CPU s |\n|---|---:|---:|---:|")
    for w in sorted({r["worker"] for r in rows}):
        mine = [r for r in rows if r["worker"] == w]
        print(f"| {w} | {len(mine)} | {sum(r['wall_s'] for r in mine):.0f} | "
              f"{sum(r['cpu_s'] for r in mine):.0f} |")
    files: dict[str, list] = defaultdict(lambda: [0, 0.0, 0.0])
    for r in rows:
        f = files[r["test"].split("::")[0]]
        f[0] += 1
        f[1] += r["wall_s"]
        f[2] += r["cpu_s"]
    print("\n| file | tests | wall s | CPU s |\n|---|---:|---:|---:|")
    for name, (n, wall, cpu) in sorted(files.items(), key=lambda kv: -kv[1][2])[:args.files]:
        print(f"| {name} | {n} | {wall:.1f} | {cpu:.1f} |")
    print("\n| test | wall s | CPU s |\n|---|---:|---:|")
    for r in sorted(rows, key=lambda r: -r["cpu_s"])[:args.tests]:
        print(f"| {r['test']} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} |")


if __name__ == "__main__":
    main()
