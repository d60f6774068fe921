"""The ``labrig`` command line: thin argument parsing over the library.

Each command group lives in ``labrig/commands/<group>.py`` with a ``register(subparsers)``
function that adds its parser and sets ``func``; add the module's name to ``COMMAND_MODULES``.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import traceback
from typing import NoReturn

from labrig import __version__, errors
from labrig.commands import plain

COMMAND_MODULES: tuple[str, ...] = (
    "labrig.commands.model",
    "labrig.commands.run",
    "labrig.commands.bench",
    "labrig.commands.campaign",
    "labrig.commands.store",
    "labrig.commands.check",
    "labrig.commands.report",
    "labrig.commands.fit",
    "labrig.commands.imports",
    "labrig.commands.sweep",
)


class _Parser(argparse.ArgumentParser):
    """Bad arguments end like every other error: one ``labrig: error: ...`` line (naming the
    subcommand and pointing at its ``--help``), exit status 2, no usage dump."""

    def error(self, message: str) -> NoReturn:
        where = self.prog[len("labrig"):].strip()
        hint = f"labrig {where} --help" if where else "labrig --help"
        self.exit(errors.EXIT_ERROR, f"labrig: error: {where + ': ' if where else ''}"
                                     f"{message} (see {hint})\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="labrig", description=plain(__doc__))
    parser.add_argument("--version", action="version", version=f"labrig {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the Python traceback of an error")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    _add_debug_everywhere(parser)
    return parser


def _add_debug_everywhere(parser: argparse.ArgumentParser) -> None:
    """Accept ``--debug`` after the (sub)command too (``labrig fit FILE --debug``), as users
    type it; ``default=SUPPRESS`` so a subcommand without it keeps ``labrig --debug ...``."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):
                if "--debug" not in child._option_string_actions:
                    child.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                                       help="show the Python traceback of an error")
                _add_debug_everywhere(child)


Terminated = errors.Terminated


def _terminate(signum: int, frame: object) -> None:
    raise Terminated(128 + signum)


def main(argv: list[str] | None = None) -> int:
    """Run the ``labrig`` command ``argv``; returns the exit status (0 ok, 2 an expected error,
    130 Ctrl-C, 143 SIGTERM) at any moment, start-up (building the parser) included. An error
    is one ``labrig: error: ...`` line on stderr; ``--debug`` adds the traceback."""
    words = sys.argv[1:] if argv is None else list(argv)
    state = {"debug": "--debug" in words, "safe": ""}
    try:
        try:
            signal.signal(signal.SIGTERM, _terminate)
        except ValueError:  # not the main thread (e.g. called from a test's worker thread)
            pass
        return _main(argv, state)
    except KeyboardInterrupt:
        if state["debug"]:
            traceback.print_exc()
        print(f"labrig: interrupted (Ctrl-C){state['safe']}", file=sys.stderr)
        return errors.EXIT_SIGINT
    except Terminated:
        if state["debug"]:
            traceback.print_exc()
        print(f"labrig: terminated (SIGTERM){state['safe']}", file=sys.stderr)
        return errors.EXIT_SIGTERM
    except Exception as exc:  # noqa: BLE001 - the one error path of the command line
        if state["debug"]:
            traceback.print_exc()
        message = errors.describe(exc)
        if message is None:
            print(f"labrig: error: unexpected {errors.summary_of(exc)}"
                  + ("" if state["debug"] else " (run with --debug for the traceback)"),
                  file=sys.stderr)
            return 1
        print(f"labrig: error: {message}", file=sys.stderr)
        return errors.EXIT_ERROR


def _main(argv: list[str] | None, state: dict) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    state["debug"] = bool(getattr(args, "debug", False))
    # commands that drive instruments went to the safe state; a sweep or a file command has none
    state["safe"] = "; every output is off" if args.command in ("run", "campaign", "bench") else ""
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
