"""``labrig bench check`` and ``labrig sim serve``: reach every instrument, or serve emulators."""

from __future__ import annotations

import argparse
import signal
import sys
import threading


def __getattr__(name: str) -> object:
    # moved to labrig.bench.serve (imported lazily: it pulls in the bench)
    if name in ("served_bench_text", "HANDS"):
        from labrig.bench import serve

        return getattr(serve, name)
    raise AttributeError(name)

from labrig.clock import CLOCK_KINDS
from labrig.commands.numbers import integer
from labrig.commands.progress_option import add_wire_log_argument


BENCH_DESCRIPTION = (
    "Bench files and their instruments: labrig bench check reaches every instrument a bench "
    "file names, labrig bench models lists the instrument models a bench file may name "
    "(docs/real-bench.md, docs/instruments.md).")
CHECK_DESCRIPTION = (
    "Connect to every instrument of the bench file (the embedded simulated bench by default; "
    "--sim: their emulators) and print one line each: its section, model, resource, identity "
    "and a reading, or the fault. Every output is left off. Exit 0 if all answered, 2 if any "
    "failed (each named in the one error line).")
MODELS_DESCRIPTION = (
    "List the instrument models a bench file may name, section by section (built-in and from "
    "the labrig.instruments entry points), with each model's role, transport and keys (their "
    "defaults, units and meaning).")
SIM_DESCRIPTION = (
    "The simulated bench: labrig sim serve serves its emulators to outside programs "
    "(docs/served-bench.md).")
SERVE_DESCRIPTION = (
    "Serve every emulator of the bench file until stopped: the SCPI instruments on TCP sockets "
    "(127.0.0.1 unless --host), the generator and the scope also over HiSLIP (the bench file "
    "uses HiSLIP unless --lan socket), the serial ones on pseudo-terminals, and the bench's "
    "mechanics (preload screw, load weights) and the world's clock on a control port (--clock "
    "served: a clock of its own, which the bench's waits advance at once, instead of the wall "
    "clock); --write-bench writes a bench file whose "
    "resources point at them, for labrig run --bench. Each port bounds its input lines and "
    "the replies a client leaves unread (logged on stderr). Exit 130 after Ctrl-C, 143 after "
    "SIGTERM.")


def register(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser("bench", help="bench files and instruments: check, models",
                       description=BENCH_DESCRIPTION)
    bsub = b.add_subparsers(dest="bench_command", metavar="SUBCOMMAND", required=True)
    check = bsub.add_parser("check", help="reach every instrument of a bench file, one line each",
                            description=CHECK_DESCRIPTION)
    check.add_argument("--bench", help="bench file (default: the embedded simulated bench)")
    check.add_argument("--sim", action="store_true", help="use emulators for every instrument")
    check.add_argument("--json", action="store_true",
                       help="print the results as JSON (one object per instrument)")
    add_wire_log_argument(check, "every byte to and from each instrument")
    # each failure is in the printed table and the error line: on stderr only with -v/--log-level
    check.set_defaults(func=check_command, quiet_loggers=("labrig.bench",))
    listing = bsub.add_parser("models", help="list the instrument models a bench file may name",
                              description=MODELS_DESCRIPTION)
    listing.set_defaults(func=models_command)

    s = sub.add_parser("sim", help="the simulated bench: serve its emulators",
                       description=SIM_DESCRIPTION)
    ssub = s.add_subparsers(dest="sim_command", metavar="SUBCOMMAND", required=True)
    serve = ssub.add_parser("serve", help="serve every emulator (TCP, HiSLIP, pseudo-terminals) "
                            "until stopped",
                            description=SERVE_DESCRIPTION)
    serve.add_argument("--bench", help="bench file (default: the embedded simulated bench)")
    serve.add_argument("--write-bench", metavar="FILE",
                       help="also write a bench file whose resources point at the served emulators")
    serve.add_argument("--lan", choices=("hislip", "socket"), default="hislip",
                       help="what the written bench file uses for the instruments served both "
                       "ways: their HiSLIP port (default, as a lab reaches a LAN generator or "
                       "scope) or their raw socket")
    serve.add_argument("--clock", choices=CLOCK_KINDS, default="wall",
                       help="the served world's time: 'wall' (default: it runs with the wall "
                       "clock, waits take real time) or 'served' (its own clock, which the "
                       "bench's waits advance at once over the control port, as --sim does; "
                       "the written bench file says [bench] clock = \"served\")")
    serve.add_argument("--host", default="127.0.0.1",
                       help="address the TCP instruments listen on (default 127.0.0.1: this "
                       "machine only; 0.0.0.0: every interface)")
    serve.add_argument("--max-clients", type=integer, default=8, metavar="N",
                       help="clients at once per TCP instrument (default 8); one more is "
                       "refused at once with a message")
    serve.set_defaults(func=serve_command)


def check_command(args: argparse.Namespace) -> int:
    from labrig import wirelog

    with wirelog.record_option(getattr(args, "wire_log", None)):
        return _check(args)


def _check(args: argparse.Namespace) -> int:
    import json

    from labrig.bench.check import check_bench

    config, mode, results = check_bench(args.bench, sim=True if args.sim else None)
    failed = [r for r in results if not r.ok]
    if args.json:
        print(json.dumps({"bench": config.bench["name"], "source": config.source,
                          "mode": mode, "ok": not failed,
                          "instruments": [r.as_dict() for r in results]}, indent=2))
    else:
        print(f"bench: {config.bench['name']} ({mode}, {config.source})")
        width = max(len(r.section) for r in results) + 2
        for r in results:
            answer = (r.identity + (f" | {r.reading}" if r.reading else "") if r.ok
                      else f"FAILED: {r.error}")
            print(f"  {'[' + r.section + ']':<{width}} {r.model:<22} {r.resource}  {answer}")
    if failed:
        print(f"labrig: error: bench check: {len(failed)} of {len(results)} instruments "
              f"failed: " + "; ".join(r.error for r in failed), file=sys.stderr)
        return 2
    return 0


def models_command(args: argparse.Namespace) -> int:
    from labrig.bench import registry

    for section in registry.sections():
        required = "required" if section in registry.required_sections() else "optional"
        print(f"[{section}] ({required})")
        for i, spec in enumerate(registry.models(section)):
            default = " (default)" if i == 0 else ""
            print(f"  model = \"{spec.model}\"{default}: {spec.title}; role {spec.role}, "
                  f"transport {spec.transport}")
            for key, decl in spec.keys.items():
                value = "REQUIRED" if decl.required else repr(decl.default)
                unit = f" {decl.unit}" if decl.unit else ""
                print(f"    {key} = {value}{unit}  {decl.doc}")
    return 0


def serve_command(args: argparse.Namespace) -> int:
    from labrig.bench.config import load_bench
    from labrig.bench.serve import serve_bench, served_bench_text

    from labrig.clock import RealClock, VirtualClock

    config = load_bench(args.bench)
    clock = VirtualClock() if args.clock == "served" else RealClock()
    group = serve_bench(config, clock, host=args.host, max_clients=args.max_clients)
    stop = threading.Event()
    received: list[int] = []

    def on_signal(signum: int, frame: object) -> None:
        received.append(signum)
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):  # an ignored SIGINT (started with `&`) stays so
        if signal.getsignal(sig) is not signal.SIG_IGN:
            signal.signal(sig, on_signal)
    try:
        for name in group:
            print(f"{name} {group[name]}")
        if args.write_bench:
            with open(args.write_bench, "w") as fh:
                fh.write(served_bench_text(config, group, lan=args.lan, clock=args.clock))
            print(f"bench file {args.write_bench}")
        print("serving; Ctrl-C to stop", flush=True)
        stop.wait()
    finally:
        group.stop()
    print("stopped", file=sys.stderr)
    from labrig.errors import EXIT_SIGINT, EXIT_SIGTERM

    # stopped by a signal, as every labrig command: 130 (Ctrl-C), 143 (SIGTERM)
    return EXIT_SIGTERM if received and received[0] == signal.SIGTERM else EXIT_SIGINT
