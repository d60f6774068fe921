"""What a run tells its subscribers, and how a run is stopped.

:class:`RunEvent` (with :class:`RunStart`) is what the run engine emits, :class:`RunResult` how a
run ended; :class:`RunAborted` (SIGTERM) and :class:`OperatorAborted` (a manual step that could
not be done) stop a run as ``aborted``. The operator, the recorder, the bench and the engine
import them from here; this module imports only the :class:`~labrig.runner.protocol.Point` type
(and, for typing, the store's settings-snapshot shape).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

from labrig.plotspec import PlotSpec
from labrig.runner.protocol import Point

if TYPE_CHECKING:  # pragma: no cover
    from labrig.store.snapshot import SettingsSnapshot

__all__ = ["RunEvent", "RunStart", "RunResult", "Observer", "RunAborted", "OperatorAborted",
           "Summary"]

#: a run's derived results (name -> number, text or a list of them), stored with the run
Summary = dict[str, object]


class RunAborted(Exception):
    """The run was stopped by SIGTERM (Ctrl-C raises KeyboardInterrupt)."""


class OperatorAborted(Exception):
    """A manual step could not be done (the operator's input ended, a simulated operator could
    not reach the target, or a reading outside the tolerance was not overridden): the run stops
    as ``aborted`` (safe state first, completed points kept)."""


@dataclass(frozen=True)
class RunStart:
    """What a ``started`` event says about the run: the protocol's validated ``parameters``,
    ``columns`` (name -> unit) and ``trace_channels`` (name -> unit, or None); the bench's
    ``mode`` (``sim``/``bench``), bench-file text, instrument ``identities`` and simulated
    ``motor_truth`` (parameter -> SI value, None on hardware); ``resumed``: the run continues a
    stored one; ``plot`` and ``sources``: the protocol's declared figure
    (:class:`labrig.plotspec.PlotSpec` or None) and column -> instrument."""

    parameters: dict[str, object]
    columns: dict[str, str]
    trace_channels: dict[str, str] | None
    mode: str
    bench_text: str
    identities: dict[str, str]
    motor_truth: dict[str, float] | None
    resumed: bool = False
    plot: PlotSpec | None = None
    sources: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class RunEvent:
    """Something that happened in a run: ``kind`` is ``started``, ``point`` or ``finished``
    (see :mod:`labrig.runner.engine` for what each carries)."""

    kind: str
    run: str
    protocol: str
    index: int = 0
    total: int | None = None
    values: dict[str, float] = field(default_factory=dict)
    status: str = ""
    bench_time_s: float = 0.0
    utc_s: float = 0.0
    point: Point | None = None
    start: RunStart | None = None
    summary: Summary = field(default_factory=dict)
    error: str = ""
    #: a session's first point: the instruments' settings read back (labrig.runner.snapshot)
    snapshot: SettingsSnapshot | None = None


#: a subscriber of the run engine: called with every event
Observer = Callable[[RunEvent], None]


@dataclass
class RunResult:
    """How a run ended: archive run name, status, number of points, summary, error text."""

    run: str
    status: str
    n_points: int
    summary: Summary
    error: str = ""
