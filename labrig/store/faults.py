"""Test hook: fail at the Nth write step of the archive (hostile-input tests).

Every writer of the store calls :func:`write_step` before each step that changes the file (a
group created, a point appended, a flush, a move). With the environment variable
``LABRIG_FAULT_AT_WRITE=N`` (or ``N:kill``) the Nth step raises ``KeyboardInterrupt`` (or the
process kills itself with SIGKILL), as a signal arriving at that moment would. In-process tests
set :data:`hook` instead (called with the step's label). Off by default: one counter increment.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable

ENV = "LABRIG_FAULT_AT_WRITE"

#: called with each step's label when set (tests); raising from it fails that step
hook: Callable[[str], None] | None = None
_state: dict[str, int | str | None] = {"count": 0, "at": None, "how": None}


def _parse() -> None:
    text = os.environ.get(ENV, "")
    n, _, how = text.partition(":")
    _state["at"] = int(n) if n.strip().isdigit() else -1
    _state["how"] = how.strip() or "interrupt"


def write_step(label: str) -> None:
    """One write step named ``label``; fails it when the hook or ``LABRIG_FAULT_AT_WRITE``
    says so."""
    if hook is not None:
        hook(label)
    if _state["at"] is None:
        _parse()
    count = int(_state["count"] or 0) + 1
    _state["count"] = count
    if count == _state["at"]:
        if _state["how"] == "kill":
            os.kill(os.getpid(), signal.SIGKILL)
        raise KeyboardInterrupt(f"fault injected at write step {count} ({label})")
