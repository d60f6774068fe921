"""The command-line face of adaptive runs: ``--adaptive``, ``--target``, ``--budget``,
``--max-points`` on ``labrig run`` and ``labrig campaign``, and resuming an adaptive run.

The commands call :func:`add_adaptive_arguments` and :func:`adaptive_values`; ``labrig run
--resume`` goes through :func:`resume_run`, which resumes an adaptive run with its adaptive
protocol (:class:`AdaptiveRunEngine`) and any other run as :func:`labrig.bench.resume.resume_run`
does.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from labrig.adaptive.options import format_targets, parse_duration_s, parse_targets
from labrig.adaptive.protocols import (ADAPTIVE_PROTOCOLS, adaptive_class, adaptive_spec,
                                       is_adaptive, run_observations)
from labrig.runner.engine import (RunEngine, RunResult, last_interrupted_run, run_columns)
from labrig.bench.resume import resume_run as plain_resume_run
from labrig.runner.protocol import PointTable, Protocol, protocol_class

__all__ = ["add_adaptive_arguments", "adaptive_values", "make_protocol", "AdaptiveRunEngine",
           "resume_run", "print_sequence"]


def add_adaptive_arguments(p: argparse.ArgumentParser) -> None:
    """The adaptive options of ``labrig run`` and ``labrig campaign``."""
    names = ", ".join(sorted(ADAPTIVE_PROTOCOLS))
    p.add_argument("--adaptive", action="store_true",
                   help=f"choose each next point from the fit ({names}; docs/adaptive.md)")
    p.add_argument("--target", metavar="NAME=P%,...",
                   help="with --adaptive: stop when every relative 1-sigma goal is met "
                        "(default k3=3%%,mu=3%%)")
    p.add_argument("--budget", metavar="TIME",
                   help="with --adaptive: bench-time budget per run (30min, 1.5h, 600 s)")
    p.add_argument("--max-points", type=int, metavar="N",
                   help="with --adaptive: at most N points per run")


def adaptive_values(args: argparse.Namespace, motor: str | None = None
                    ) -> dict[str, Any] | None:
    """The ``adaptive_*`` protocol values from the command line (None without
    ``--adaptive``); ``motor``: the nominal motor (default the bench file's, as ``labrig
    fit``). ``ValueError`` naming the option for a bad value or an option without
    ``--adaptive``."""
    given = [f"--{n.replace('_', '-')}" for n in ("target", "budget", "max_points")
             if getattr(args, n, None) is not None]
    if not getattr(args, "adaptive", False):
        if given:
            raise ValueError(f"{', '.join(given)} need --adaptive")
        return None
    values: dict[str, Any] = {"adaptive": True}
    if args.target is not None:
        values["adaptive_target"] = format_targets(parse_targets(args.target))
    if args.budget is not None:
        values["adaptive_budget_s"] = parse_duration_s(args.budget)
    if args.max_points is not None:
        if args.max_points < 1:
            raise ValueError(f"--max-points {args.max_points}: must be a whole number >= 1")
        values["adaptive_max_points"] = int(args.max_points)
    if motor is not None:
        values["adaptive_motor"] = motor
    return values


def bench_motor(bench_file: str | Path | None) -> str:
    """The ``[bench] motor`` of a bench file (default: the embedded simulated bench's)."""
    from labrig.bench.config import load_bench

    return str(load_bench(bench_file)["bench"].get("motor") or "paper")


def make_protocol(name: str, values: dict[str, Any], adaptive: dict[str, Any] | None
                  ) -> Protocol:
    """The protocol ``name`` with ``values`` (validated), its adaptive variant when
    ``adaptive`` is given (the command's ``--set`` values win over the adaptive options)."""
    if adaptive is None:
        return protocol_class(name).from_values(values)
    return adaptive_class(name).from_values({**adaptive, **values})


class AdaptiveRunEngine(RunEngine):
    """A :class:`~labrig.runner.engine.RunEngine` that resumes an adaptive run with its adaptive
    protocol (the stored run says ``adaptive = true``)."""

    def _execute(self, protocol: Protocol, name: str, done: PointTable, *,
                 resumed: bool) -> RunResult:
        """As the base engine's, an adaptive protocol first given the points of the archive's
        earlier complete runs of adaptive-capable protocols (fitted with its own)."""
        if self.archive is not None and hasattr(protocol, "set_prior"):
            set_prior_runs(protocol, self.archive, name)
        return super()._execute(protocol, name, done, resumed=resumed)

    def resume(self, run: str | None = None, *, protocol: str | None = None) -> RunResult:
        if self.archive is None:
            return super().resume(run, protocol=protocol)
        stored = (self.archive.run(run) if run is not None
                  else last_interrupted_run(self.archive))
        if not is_adaptive(stored.parameters):
            return super().resume(stored.name, protocol=protocol)
        if protocol is not None and stored.protocol != protocol:
            raise ValueError(f"run {stored.name} is a {stored.protocol!r} run, not {protocol!r}")
        proto = adaptive_class(stored.protocol).from_values(stored.parameters)
        done = PointTable.from_frame(stored.points, run_columns(proto))
        return self._execute(proto, stored.name, done, resumed=True)


def set_prior_runs(protocol: Any, archive: Any, name: str) -> list[str]:
    """Give the adaptive ``protocol`` (run ``name``) the points of every complete run of
    ``archive`` before ``name`` whose protocol has an adaptive declaration (grid or
    adaptive): the same earlier runs when the run is resumed. Returns their labels."""
    from labrig.adaptive.estimator import no_observations

    prior = no_observations()
    labels: list[str] = []
    settle = None
    for stored in archive.runs:
        if stored.name >= name or stored.status != "complete":
            continue
        got = run_observations(stored.protocol, stored.parameters, stored.points)
        if got is None:
            continue
        prior = prior.concat(got[0])
        if settle is None and got[1] is not None:
            settle = got[1]
        labels.append(f"{stored.name} ({stored.protocol}, {len(got[0])} points)")
    protocol.set_prior(prior, labels, settle)
    return labels


def resume_run(path: str | os.PathLike[str], *, bench_file: str | Path | None = None,
               sim: bool | None = None, seed: int | None = None, progress: bool = True,
               protocol: str | None = None, observers: list | None = None) -> RunResult:
    """:func:`labrig.bench.resume.resume_run`, an adaptive run resumed with its adaptive
    protocol (the same sequence of choices as without the interruption)."""
    from labrig import store
    from labrig.bench.bench import connect
    from labrig.bench.config import load_bench, parse_bench

    with store.open(path, "r") as archive:
        stored = last_interrupted_run(archive)
        adaptive = is_adaptive(stored.parameters)
        if adaptive:
            if protocol is not None and stored.protocol != protocol:
                raise ValueError(f"{path}: the interrupted run is {stored.protocol!r}, "
                                 f"not {protocol!r}")
            adaptive_class(stored.protocol).from_values(stored.parameters)
        name, bench_text = stored.name, stored.bench_text
    if not adaptive:
        return plain_resume_run(path, bench_file=bench_file, sim=sim, seed=seed,
                                progress=progress, protocol=protocol, observers=observers)
    config = (load_bench(bench_file) if bench_file is not None
              else parse_bench(bench_text or "", f"{path} (stored bench file)"))
    store.check_writable(path)
    with store.open(path, "a") as archive:
        bench = connect(config, sim=sim, seed=seed)
        try:
            engine = AdaptiveRunEngine(bench, archive, observers=observers, progress=progress)
            return engine.resume(name)
        finally:
            bench.close()


def print_sequence(path: str | os.PathLike[str], run: str) -> None:
    """For an adaptive run: print its points in the order chosen and write the sigma figure
    beside the archive (``<archive>-<run>-adaptive.png``); nothing for another run."""
    from labrig import store
    from labrig.adaptive.report import draw_sigma_figure, sequence_lines

    with store.open(path, "r") as archive:
        stored = archive.run(run)
        if not is_adaptive(stored.parameters) or not len(stored.points):
            return
        points, protocol = stored.points, stored.protocol
    spec = adaptive_spec(protocol_class(protocol))
    key = str(spec.target) if spec is not None else ""
    print("points in the order chosen (sigma before each point; bench time after it):")
    for line in sequence_lines(points, key):
        print(f"  {line}")
    out = Path(path)
    figure = draw_sigma_figure(points, out.with_name(f"{out.stem}-{run}-adaptive.png"),
                               f"{run} {protocol} (adaptive)")
    print(f"figure {figure}")
