"""``labrig fit``: fit the motor model to an archive's runs and store the result."""

from __future__ import annotations

import argparse
import json
import math
import sys

from labrig.commands.progress_option import add_progress_arguments, add_wire_log_argument
from labrig.commands.numbers import number
from labrig.fit.parameters import term_names
from labrig.runner.protocol import fit_protocols

DESCRIPTION = (
    "Fit the motor model (contact stiffness k3, foot gain, friction coefficient mu, damping "
    "and the terms a real bench adds) to an archive's runs and store the result in the file's "
    "fits group. Prints a table of value +- sigma, unit and identifiability verdict per "
    "parameter (beside the simulated truth for simulated runs) and the reduced chi-squared; "
    "--json prints the result as JSON instead. Bad input (no suitable runs, a run that is not "
    "complete or of a protocol the fit does not use) exits 2 with one error line. A fit that "
    "fails (no degrees of freedom, most points left out, reduced chi2 far from 1) prints its "
    "table and the reason, stores nothing and exits 3; --allow-poor keeps it. -v logs each "
    "pass.")

#: exit status of a fit that failed (bad input exits 2)
EXIT_FIT_FAILED = 3


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``fit`` to the ``labrig`` parser."""
    p = subparsers.add_parser("fit", help="fit the motor model to an archive's runs",
                              description=DESCRIPTION)
    p.add_argument("file", help="archive (HDF5) with the runs")
    p.add_argument("--runs", nargs="+", metavar="RUN",
                   help="run names to fit (default: every complete run of the protocols "
                        f"{', '.join(fit_protocols())})")
    p.add_argument("--motor", metavar="NAME|FILE",
                   help="motor preset or TOML file with the known parameters (default: the "
                        "bench file's [bench] motor, else paper)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--no-write", action="store_true",
                   help="do not store the result in the archive")
    p.add_argument("--name", help="name of the stored fit (default fit-NNNN)")
    p.add_argument("--allow-poor", action="store_true",
                   help="keep (store, exit 0) a fit that failed: no degrees of freedom, most "
                        "points left out, or a reduced chi2 far from 1")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="address of a Dask scheduler whose workers evaluate the global stage's "
                        "candidates and multi-start (default: this process)")
    p.add_argument("--contact-margin", type=number, metavar="FRACTION",
                   help="also leave out velocity points whose preload is more than FRACTION "
                        "below the contact-force amplitude dF (default: every point the model "
                        "computes steadily is used, contact loss included)")
    p.add_argument("--no-ladder", action="store_true",
                   help="fit the base model only (k3, foot gain, mu, gamma, eps_c), without "
                        "the model ladder over the terms a real bench adds")
    p.add_argument("--terms", metavar="NAME,...",
                   help="the terms the model ladder may add, comma-separated (default all: "
                        f"{', '.join(term_names())})")
    add_progress_arguments(p, "the fit's stages (scan, starts, local passes, ...)")
    add_wire_log_argument(p, "the fit's stages, passes and warnings")
    # the fit's warnings are part of its printed table: on stderr only with -v or --log-level
    p.set_defaults(func=run_fit, quiet_loggers=("labrig.fit",))


def run_fit(args: argparse.Namespace) -> int:
    """``labrig fit``; with ``--json`` every exit prints one JSON object on stdout (an error:
    ``{"error": MESSAGE, "exit_status": 2}``, the message also on stderr as usual)."""
    try:
        return _run_fit(args)
    except Exception as exc:
        if getattr(args, "json", False):
            from labrig import errors

            message = errors.describe(exc)
            print(json.dumps({"error": message or f"unexpected {errors.summary_of(exc)}",
                              "exit_status": errors.EXIT_ERROR if message else 1}))
        raise


def _run_fit(args: argparse.Namespace) -> int:
    from labrig.fit import FitFailedError, FitOptions, fit_archive
    from labrig.sweep.execute import scheduler_client

    from labrig.store.fits import check_fit_name

    if args.name is not None:  # the name is checked before the fit it names
        try:
            check_fit_name(args.name)
        except ValueError as exc:
            raise ValueError(f"--name: {exc}") from None
    changes: dict = {}
    if args.contact_margin is not None:
        if not (math.isfinite(args.contact_margin) and args.contact_margin >= 0):
            raise ValueError(f"--contact-margin = {args.contact_margin!r} is outside the allowed "
                             "range [0, inf)")
        changes["contact_margin"] = args.contact_margin
    if args.no_ladder:
        changes["ladder"] = False
    if args.terms is not None:
        terms = tuple(t.strip() for t in args.terms.split(",") if t.strip())
        bad = sorted(set(terms) - set(term_names()))
        if bad or not terms:
            raise ValueError(f"--terms {args.terms!r}: unknown term(s) {bad}; allowed: "
                             f"{', '.join(term_names())}")
        changes["terms"] = terms
    options = FitOptions(**changes) if changes else None
    # bad input and an unreachable scheduler end the command before anything is logged
    client = scheduler_client(args.scheduler) if args.scheduler is not None else None
    from labrig import wirelog

    try:
        with wirelog.record_option(getattr(args, "wire_log", None)):
            result = fit_archive(args.file, runs=args.runs, motor=args.motor, options=options,
                                 write=not args.no_write, name=args.name,
                                 allow_poor=args.allow_poor, client=client,
                                 progress=args.progress)
    except FitFailedError as exc:
        if args.json:
            print(json.dumps({**exc.result.to_dict(), "stored": False,
                              "exit_status": EXIT_FIT_FAILED}, indent=2, allow_nan=False))
        else:
            print(exc.result.format_table())
        print(f"labrig: error: {exc} (not stored; --allow-poor keeps it)", file=sys.stderr)
        return EXIT_FIT_FAILED
    finally:
        if client is not None:
            client.close()
    if args.json:
        print(json.dumps({**result.to_dict(), "stored": "fit_name" in result.info,
                          "exit_status": 0}, indent=2, allow_nan=False))
        return 0
    print(result.format_table())
    info = result.info
    print(f"fit time {info['wall_time_s']:.1f} s, {info['simulator_runs']} simulator runs; "
          f"{info['n_amplitude_used']} amplitude and {info['n_velocity_used']} velocity points "
          f"used, {info['n_left_out']} left out")
    if "fit_name" in info:
        print(f"stored as fits/{info['fit_name']} in {args.file}")
    return 0
