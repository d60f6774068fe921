"""``labrig campaign``: every campaign protocol, the fit and the report, with one progress display.

The campaign's protocols are those whose class sets ``campaign_order`` (see ``labrig list``), run
in that order on one bench into one archive.
"""

from __future__ import annotations

import argparse
import datetime as _dt
from pathlib import Path

from labrig.commands.numbers import integer
from labrig.commands.progress_option import add_progress_arguments, add_wire_log_argument
from labrig.runner.protocol import campaign_protocols

DESCRIPTION = (
    "Run every campaign protocol in order on one bench into one archive, fit the motor model "
    "to the runs and write the report, with one progress display. The bench is the embedded "
    "simulated one unless --bench names a bench file; --sim replaces every instrument by its "
    "emulator. The fit's warnings are in its printed table. A run that does not complete ends "
    "the campaign with its points kept (exit status 2, 130 after Ctrl-C, 143 after SIGTERM).")


def register(sub: argparse._SubParsersAction) -> None:
    order = ", ".join(c.name for c in campaign_protocols())
    p = sub.add_parser("campaign", help="run the campaign's protocols, fit the model, write the "
                       "report", description=f"{DESCRIPTION} Protocols, in order: {order}.")
    p.add_argument("--bench", help="bench file (default: the embedded simulated bench)")
    p.add_argument("--sim", action="store_true", help="use emulators for every instrument")
    p.add_argument("--out", help="archive file (default: data/runs/campaign-<UTC time>.h5)")
    p.add_argument("--seed", type=integer, help="simulation noise seed")
    add_progress_arguments(p, "the runs' points, then the fit's stages")
    add_wire_log_argument(p, "every byte to and from each instrument and every step (each "
                          "run's archive group keeps its part, dataset wire_log)")
    from labrig.commands.run import add_live_argument

    add_live_argument(p)
    from labrig.adaptive.cli import add_adaptive_arguments

    add_adaptive_arguments(p)
    # the fit's warnings are part of the printed fit table: on stderr only with -v/--log-level
    p.set_defaults(func=campaign_command, quiet_loggers=("labrig.fit",))


def campaign_command(args: argparse.Namespace) -> int:
    from labrig.adaptive.cli import adaptive_values, bench_motor
    from labrig.campaign import run_campaign

    adaptive = adaptive_values(args, bench_motor(args.bench) if args.adaptive else None)
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    out = Path(args.out) if args.out else Path("data") / "runs" / f"campaign-{stamp}.h5"
    from labrig import wirelog
    from labrig.live import live_view

    with wirelog.record_option(getattr(args, "wire_log", None)), \
            live_view(args.live, title="labrig campaign") as view:
        result = run_campaign(args.bench, sim=True if args.sim else None, out=out,
                              seed=args.seed, progress=args.progress, adaptive=adaptive,
                              extra_observers=[view.observer] if view is not None else [])
    print(f"archive {result.archive}")
    for run in result.runs:
        extra = ", ".join(f"{k} = {v:.4g}" for k, v in run.summary.items()
                          if isinstance(v, float))
        print(f"  {run.run}  {run.status:<9} {run.n_points:>3} points  {extra}")
        for key in ("adaptive_stop", "adaptive_prior_runs"):  # an adaptive run's end
            if run.summary.get(key):
                print(f"      {key} = {run.summary[key]}")
    if result.fit is not None:
        print()
        print(result.fit.format_table())
    elif result.fit_error:
        print(f"fit: {result.fit_error.strip()}")
    if result.report is not None:
        print(f"\nreport {result.report}")
    w = result.wall_s
    parts = ", ".join(f"{k} {v:.1f} s" for k, v in w.items() if k != "total")
    print(f"\ncampaign wall time {w['total']:.1f} s ({parts})")
    from labrig.commands.run import report_run_end

    for run in result.runs:
        if run.status != "complete":
            return report_run_end(run, result.archive)
    return 0
