"""What the run engine and its recorder need of an archive (:class:`labrig.store.Archive` is
one): typing Protocols, so a point can be followed from ``measure`` to the archive without
importing the store's code (only, for typing, its settings-snapshot shape).

Units are those of the columns (``columns``: name -> SI unit); times in s.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from labrig.plotspec import PlotSpec
    from labrig.store.snapshot import SettingsSnapshot

__all__ = ["RunArchive", "RunRecord", "StoredRun"]


class RunRecord(Protocol):
    """One run being written (:class:`labrig.store.RunWriter`): every point on disk before
    :meth:`add_point` returns."""

    name: str
    columns: dict[str, str]
    #: the figure the run's protocol declares (the NeXus default plot), or None
    plot: PlotSpec | None

    def add_columns(self, columns: Mapping[str, str]) -> None:
        """Add point columns (name -> unit); earlier points get NaN."""
        ...

    def add_point(self, values: Mapping[str, float], trace: Mapping[str, np.ndarray] | None = None,
                  trace_dt_s: float | None = None, trace_t0_s: float = 0.0,
                  timestamp_s: float | None = None) -> int:
        """Append and flush one point (values in the columns' units, an optional trace sampled
        every ``trace_dt_s`` s from ``trace_t0_s`` s; ``timestamp_s``: Unix time, s)."""
        ...

    def set_summary(self, summary: Mapping[str, object]) -> None:
        """Store the run's derived results."""
        ...

    def add_wire_log(self, text: str) -> None:
        """Store the run's wire log (``--wire-log``)."""
        ...

    def add_settings_snapshot(self, snapshot: SettingsSnapshot) -> str:
        """Store this session's settings snapshot; returns the attribute's name."""
        ...

    def finish(self, status: str, traceback: str | None = None) -> None:
        """Set the final status (``complete``, ``aborted``, ``failed``) and the error text."""
        ...


class StoredRun(Protocol):
    """A run as read back (:class:`labrig.store.Run`): what resuming it needs."""

    @property
    def name(self) -> str: ...

    @property
    def protocol(self) -> str: ...

    @property
    def status(self) -> str: ...

    @property
    def parameters(self) -> dict[str, object]: ...

    @property
    def bench_text(self) -> str: ...

    @property
    def points(self) -> pd.DataFrame: ...


class RunArchive(Protocol):
    """An archive opened for writing (:class:`labrig.store.Archive`, mode ``'a'``)."""

    @property
    def path(self) -> str: ...

    @property
    def runs(self) -> Sequence[StoredRun]: ...

    def run(self, name: str) -> StoredRun:
        """The stored run ``name``."""
        ...

    def next_run_name(self) -> str:
        """The name the next new run gets (``run-0001``, ...)."""
        ...

    def new_run(self, protocol: str, parameters: Mapping[str, object], *, mode: str,
                bench_text: str, identities: Mapping[str, str],
                motor_truth: Mapping[str, float] | None, columns: Mapping[str, str],
                trace_channels: Mapping[str, str] | None) -> RunRecord:
        """Create the next run, status ``incomplete``."""
        ...

    def resume(self, run_name: str) -> RunRecord:
        """Reopen the interrupted run ``run_name`` for appending."""
        ...
