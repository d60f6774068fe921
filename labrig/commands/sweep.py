"""``labrig sweep``: a design-space sweep on Dask into an archive's ``sweeps/<name>`` group."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import h5py
import numpy as np

from labrig import errors, store
from labrig.commands.numbers import integer
from labrig.commands.progress_option import add_progress_arguments, add_wire_log_argument
from labrig.store import sweeps

DESCRIPTION = (
    "Sweep a motor design space (speed, stall force, power, efficiency, contact fraction, ... "
    "over motor parameters, drive and preload) on Dask: the spec (TOML, see "
    "data/sweeps/example.toml and docs/sweeps.md) is checked, its size refused above "
    "--max-variants, before any work; chunks of variants run on an embedded LocalCluster of "
    "worker processes (127.0.0.1 only) or on the cluster at --scheduler, each finished chunk "
    "written to sweeps/<name> as it arrives. Ctrl-C or SIGTERM leaves the sweep incomplete "
    "and --resume continues it; a variant that raises on a worker ends the sweep failed with "
    "one line naming the variant and its inputs (--debug adds the worker's traceback).")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="sweep a motor design space on Dask into an archive",
                       description=DESCRIPTION)
    p.add_argument("spec", type=Path, help="sweep spec (TOML, see data/sweeps/example.toml)")
    p.add_argument("--out", type=Path, required=True, metavar="FILE",
                   help="archive (.h5) to write sweeps/<name> into (created if missing)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="address of an existing Dask scheduler (default: an embedded LocalCluster "
                   "on 127.0.0.1)")
    p.add_argument("--workers", type=integer, metavar="N",
                   help="worker processes of the embedded LocalCluster (default: CPU count)")
    p.add_argument("--resume", action="store_true",
                   help="continue an unfinished sweep of the same spec, keeping finished chunks")
    p.add_argument("--max-variants", type=integer, metavar="N", default=None,
                   help="refuse a sweep of more than N variants before any work (default: "
                   "1000000); a sweep needing more than half the memory is always refused")
    add_progress_arguments(p, "the chunks done", default=None,
                           default_text="bar on a terminal, else lines")
    add_wire_log_argument(p, "the sweep's steps (the cluster, each chunk done on a worker, a "
                          "worker's traceback)")
    p.add_argument("--no-dashboard", action="store_true",
                   help="don't start the Dask dashboard of the embedded cluster")
    p.set_defaults(func=sweep_command)


def sweep_command(args: argparse.Namespace) -> int:
    from labrig.sweep.execute import run_sweep
    from labrig.sweep.spec import load_spec

    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers = {args.workers} must be an integer >= 1")
    if args.scheduler and args.workers is not None:
        raise ValueError("--workers sizes the embedded cluster; it can't be combined with "
                         "--scheduler")
    if args.scheduler is not None:
        from labrig.sweep.execute import check_scheduler_address

        check_scheduler_address(args.scheduler)
    from labrig.sweep.spec import DEFAULT_MAX_VARIANTS

    max_variants = DEFAULT_MAX_VARIANTS if args.max_variants is None else args.max_variants
    if max_variants < 1:
        raise ValueError(f"--max-variants = {max_variants} must be an integer >= 1")
    spec = load_spec(args.spec, max_variants)  # every spec error before any work starts
    if args.out.exists():  # a directory, not HDF5, read-only, ...: before anything is printed
        store.check_writable(args.out)
    if args.resume:
        _check_resumable(args.out, spec.name)
    progress = args.progress or ("bar" if sys.stderr.isatty() else "lines")
    print(f"sweep {spec.name}: {spec.n_variants} variants in {spec.n_chunks} chunks of "
          f"{spec.chunk} ({spec.sampling}; inputs {', '.join(spec.input_names) or 'none'}) "
          f"-> {args.out}:sweeps/{spec.name}", flush=True)
    from labrig import wirelog

    try:
        with wirelog.record_option(getattr(args, "wire_log", None)):
            r = run_sweep(spec, args.out, scheduler=args.scheduler, workers=args.workers,
                          resume=args.resume, progress=progress,
                          dashboard=not args.no_dashboard, log_level=_dask_log_level(args))
    except BaseException as exc:
        if errors.interrupted(exc):
            _say_kept(args, spec.name)
        raise
    print(f"sweep {r.name}: complete, {r.n_variants} variants; {r.computed_chunks} chunks "
          f"computed, {r.kept_chunks} kept; {r.wall_s:.1f} s wall, {r.simulated_s:.1f} "
          f"trajectory-seconds simulated ({r.throughput:.2f} per wall second)", flush=True)
    return 0


def _dask_log_level(args: argparse.Namespace) -> int:
    """Dask's own log level in the embedded cluster: DEBUG with ``--log-level DEBUG`` (or
    ``-vv``), ERROR with ``--debug`` (a worker's own report of a failed task), else none (a
    failure is reported once, by the sweep)."""
    import logging

    if getattr(args, "log_level", None) == "DEBUG" or (getattr(args, "verbose", 0) or 0) > 1:
        return logging.DEBUG
    return logging.ERROR if getattr(args, "debug", False) else logging.CRITICAL


def _check_resumable(out: Path, name: str) -> None:
    """``--resume`` needs ``sweeps/<name>`` in ``out``: else a ValueError saying what is there."""
    if not out.exists():
        raise ValueError(f"--resume: no archive at {out}, so no sweep {name!r} to resume; "
                         "run without --resume to start it")
    with store.open(out, "r") as archive:
        names = sweeps.sweep_names(archive.h5)
    if name not in names:
        others = (f"; or resume one of {', '.join(names)} with the spec that made it" if names
                  else "")
        raise ValueError(f"--resume: {out} has no sweep {name!r} to resume; run without "
                         f"--resume to start it{others}")


def _say_kept(args: argparse.Namespace, name: str) -> None:
    """After Ctrl-C or SIGTERM: the chunks kept and the command that continues (stderr)."""
    try:
        with h5py.File(args.out, "r") as f:
            g = f[f"sweeps/{name}"]
            done = int(np.count_nonzero(g["chunks/done"][...] == 1))
            total, status = int(g.attrs["n_chunks"]), str(g.attrs["status"])
    except (OSError, KeyError):  # stopped before the sweep group existed
        return
    again = shlex.join(["labrig", "sweep", str(args.spec), "--out", str(args.out), "--resume"])
    print(f"sweep {name}: {status}, {done}/{total} chunks kept in {args.out} ({again} "
          "continues)", file=sys.stderr, flush=True)
