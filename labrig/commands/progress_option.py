"""The progress option of long commands: ``--progress {bar,lines,none}`` with ``--quiet`` as
``--progress none`` (the last one given wins)."""

from __future__ import annotations

import argparse

__all__ = ["add_progress_arguments", "PROGRESS_CHOICES"]

PROGRESS_CHOICES = ("bar", "lines", "none")


def add_progress_arguments(p: argparse.ArgumentParser, what: str = "progress",
                           default: str = "bar") -> None:
    """Add ``--progress`` (``args.progress``, default ``default``) and ``--quiet`` to ``p``;
    ``what``: what the display shows, for the help text."""
    p.add_argument("--progress", choices=PROGRESS_CHOICES, default=default,
                   help=f"{what} on stderr: bar (tqdm, with an ETA; silent when stderr is not "
                        f"a terminal), lines (one line per step) or none (default {default})")
    p.add_argument("--quiet", dest="progress", action="store_const", const="none",
                   help="no progress display (--progress none)")
