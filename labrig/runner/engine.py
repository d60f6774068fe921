"""The run engine: runs a protocol on a bench, safely, and tells its subscribers what happened.

- Hardware first: on Ctrl-C, SIGTERM or any exception every instrument goes to its safe state
  (generator outputs off, voltages zero) *before* anything else; then the run is marked
  ``aborted`` (Ctrl-C, SIGTERM) or ``failed`` (exception) with the traceback in the archive.
- Each event is emitted once, to every subscriber in subscription order (as Bluesky's
  ``RunEngine.subscribe``). With an archive the first subscriber is its
  :class:`~labrig.runner.recorder.ArchiveRecorder`, which writes and flushes each point before the
  other subscribers (progress bar, live view, a test) see it: a checkpoint after every point.
- Resume lives in :meth:`RunEngine.resume`: it continues an interrupted run from its first point
  not recorded, with its stored parameters (:func:`labrig.bench.resume.resume_run` connects the
  bench the run was taken on and calls it).
- The completed points are kept in a :class:`PointTable` (columns grown by doubling, O(1) per
  point); protocols get it in ``next_point`` and a DataFrame, built once, in ``summarize``.

Event contract (:class:`~labrig.runner.events.RunEvent`, delivered to ``callback(event)``):

``started``
    once per run, before ``setup``: ``run`` (archive name), ``protocol``, ``index`` (points
    already recorded: 0, or the count kept when resuming), ``total`` (planned points or None),
    ``start`` (:class:`RunStart`: parameters, columns, trace channels, bench metadata,
    ``resumed``).
``point``
    once per measured point, in order: ``index`` (the point's row), ``values`` (column -> value,
    the column's unit), ``point`` (the :class:`~labrig.runner.protocol.Point`, with its trace);
    the session's first point also ``snapshot``, the instruments' settings read back
    (:func:`labrig.runner.snapshot.take_snapshot`).
``finished``
    once, after the bench is in its safe state: ``index`` (points in the run), ``status``
    (``complete``, ``aborted``, ``failed``), ``summary``, ``error`` (traceback text or "").

Every event carries ``bench_time_s`` (the bench clock, s) and ``utc_s`` (wall time, s since the
Unix epoch). A subscriber's exception stops the run like a protocol's would (a KeyboardInterrupt
raised in one aborts it).
"""

from __future__ import annotations

import dataclasses
import logging
import signal
import sys
import time
import traceback as tb
from types import FrameType
from typing import TYPE_CHECKING, Callable, NoReturn, TextIO, Union, cast

from labrig.roles import BenchView, ProtocolBench, RunBench
from labrig.runner.events import (Observer, OperatorAborted, RunAborted, RunEvent, RunResult,
                                  RunStart, Summary)
from labrig.runner.manual import OPERATOR_COLUMNS, RecordingOperator, count_overrides
from labrig.runner.protocol import Point, PointTable, Protocol, protocol_class
from labrig.runner.recorder import ArchiveRecorder
from labrig.runner.snapshot import take_snapshot
from labrig.runner.storage import RunArchive, StoredRun

if TYPE_CHECKING:
    from tqdm.auto import tqdm as Tqdm

__all__ = ["RunEngine", "RunEvent", "RunStart", "RunResult", "RunAborted", "PointTable",
           "ProgressBar", "Observer", "last_interrupted_run", "protocol_total", "RESUMABLE"]

#: archive run statuses :meth:`RunEngine.resume` continues
RESUMABLE = ("incomplete", "aborted", "failed")

log = logging.getLogger("labrig.run")   # steps at INFO; a protocol's on labrig.protocols.<name>


class ProgressBar:
    """Progress of one run through ``tqdm.auto`` (a widget in Jupyter, a text bar on a
    terminal): points done of planned, elapsed time, ETA; the final status when the run ends.
    Silent on a stream that is not a terminal (``stream``: default ``sys.stderr``)."""

    BAR_FORMAT = ("{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} "
                  "[{elapsed}, ETA {remaining}]{postfix}")

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream
        self._bar: Tqdm[NoReturn] | None = None

    def __call__(self, event: RunEvent) -> None:
        from tqdm.auto import tqdm

        if event.kind == "started":
            if self._bar is not None:
                self._bar.close()
            self._bar = tqdm(total=event.total, initial=event.index, desc=event.protocol,
                             unit="point", file=self.stream or sys.stderr, disable=None,
                             bar_format=self.BAR_FORMAT, dynamic_ncols=True, leave=True)
        elif self._bar is None:
            return
        elif event.kind == "point":
            self._bar.update(1)
        elif event.kind == "finished":
            self._bar.set_postfix_str(event.status, refresh=False)
            self._bar.close()
            self._bar = None


_Handler = Union[Callable[[int, FrameType | None], object], int, signal.Handlers, None]


class _SignalGuard:
    """Turn SIGTERM into :class:`RunAborted` (and keep SIGINT as KeyboardInterrupt, unless the
    process was started with it ignored) while a run is in progress; restore the previous
    handlers afterwards."""

    def __enter__(self) -> _SignalGuard:
        self._old: dict[int, _Handler] = {}
        try:
            self._old[signal.SIGTERM] = signal.signal(signal.SIGTERM, self._on_term)
            # a process started with SIGINT ignored (``labrig run ... &`` from a shell without
            # job control, nohup) keeps ignoring it, as Unix programs do; SIGTERM still stops it
            if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
                self._old[signal.SIGINT] = signal.signal(signal.SIGINT,
                                                         signal.default_int_handler)
        except ValueError:  # not the main thread: signals stay as they are
            pass
        return self

    @staticmethod
    def _on_term(signum: int, frame: FrameType | None) -> None:
        raise RunAborted("SIGTERM")

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)


def last_interrupted_run(archive: RunArchive) -> StoredRun:
    """The newest run of ``archive`` with status incomplete, aborted or failed; ``ValueError``
    naming the file if there is none."""
    pending = [r for r in archive.runs if r.status in RESUMABLE]
    if not pending:
        raise ValueError(f"{archive.path}: no interrupted run to resume")
    return pending[-1]


class RunEngine:
    """Runs protocols on one bench; with ``archive`` (a :mod:`labrig.store` Archive opened
    ``'a'``) every run is recorded there. ``observers`` and, with ``progress``, a
    :class:`ProgressBar` are subscribed after the archive's recorder."""

    def __init__(self, bench: RunBench, archive: RunArchive | None = None, *,
                 observers: list[Observer] | None = None, progress: bool = True) -> None:
        self.bench = bench
        self.archive = archive
        self._subscribers: dict[int, Observer] = {}
        self._token = 0
        self._memory_runs = 0
        if archive is not None:
            self.subscribe(ArchiveRecorder(archive))
        for observer in observers or []:
            self.subscribe(observer)
        if progress:
            self.subscribe(ProgressBar())

    @property
    def observers(self) -> list[Observer]:
        """The subscribers, in the order they are called."""
        return list(self._subscribers.values())

    def subscribe(self, callback: Observer) -> int:
        """Call ``callback(event)`` for every :class:`RunEvent` from now on (after the
        subscribers already there); returns a token for :meth:`unsubscribe`."""
        self._token += 1
        self._subscribers[self._token] = callback
        return self._token

    def unsubscribe(self, token: int) -> None:
        """Stop calling the subscriber ``token`` (no-op if unknown)."""
        self._subscribers.pop(token, None)

    def _emit(self, event: RunEvent) -> None:
        for callback in list(self._subscribers.values()):
            callback(event)

    def _next_name(self) -> str:
        if self.archive is not None:
            return str(self.archive.next_run_name())
        self._memory_runs += 1
        return f"run-{self._memory_runs:04d}"

    def run(self, protocol: Protocol, *, resume: str | None = None) -> RunResult:
        """Run ``protocol`` (already validated) as a new run; ``resume`` = a run name is
        :meth:`resume` of that run (which must be of the same protocol)."""
        if resume is not None:
            return self.resume(resume, protocol=protocol.name)
        return self._execute(protocol, self._next_name(),
                             PointTable(run_columns(protocol)), resumed=False)

    def resume(self, run: str | None = None, *, protocol: str | None = None) -> RunResult:
        """Continue the interrupted archive run ``run`` (default: the newest one, see
        :func:`last_interrupted_run`) from its first point not recorded, with its stored
        parameters. ``protocol``: the protocol it must be. ``ValueError`` for a complete run,
        a run of another protocol, or an engine without an archive."""
        if self.archive is None:
            raise ValueError("resume needs an archive: RunEngine(bench, archive)")
        stored = self.archive.run(run) if run is not None else last_interrupted_run(self.archive)
        if protocol is not None and stored.protocol != protocol:
            raise ValueError(f"run {stored.name} is a {stored.protocol!r} run, not {protocol!r}")
        if stored.status not in RESUMABLE:
            raise ValueError(f"run {stored.name} is already {stored.status}; nothing to resume")
        proto = protocol_class(stored.protocol).from_values(stored.parameters)
        done = PointTable.from_frame(stored.points, run_columns(proto))
        return self._execute(proto, stored.name, done, resumed=True)

    def _execute(self, protocol: Protocol, name: str, done: PointTable, *,
                 resumed: bool) -> RunResult:
        bench = self.bench
        protocol.check_bench(bench)  # drive levels vs bench limits: a refused run writes nothing
        clock = bench.clock
        total = protocol_total(protocol)
        index = len(done)
        start = RunStart(parameters=dict(protocol.values), columns=run_columns(protocol),
                         trace_channels=(None if protocol.trace_channels is None
                                         else dict(protocol.trace_channels)),
                         mode=bench.mode, bench_text=bench.config.text,
                         identities=bench.identities(), motor_truth=bench.motor_truth(),
                         resumed=resumed, plot=protocol.plot, sources=dict(protocol.sources))
        self._emit(RunEvent("started", name, protocol.name, index, total,
                            bench_time_s=clock.now_s(), utc_s=time.time(), start=start))
        log.info("%s %s: %s at point %d (%s points planned)", name, protocol.name,
                 "resumed" if resumed else "started", index, total)
        plog = logging.getLogger(f"labrig.protocols.{protocol.name}")
        status, error = "complete", ""
        summary: Summary = {}
        view = bench.for_protocols()  # protocols see the six roles, not the world or drivers
        operator = RecordingOperator(getattr(view, "operator", None))  # recorded and checked
        view = recorded_view(view, operator)
        with _SignalGuard():
            try:
                plog.info("%s: setup", name)
                protocol.setup(view)
                first = index
                while (step := protocol.next_point(index, done)) is not None:
                    plog.info("%s: point %d: %s", name, index, step)
                    point: Point = protocol.measure(view, step)
                    point = with_operator_values(point, operator)
                    plog.info("%s: point %d measured: %s", name, index, point.values)
                    snapshot = take_snapshot(bench, index) if index == first else None
                    self._emit(RunEvent("point", name, protocol.name, index, total,
                                        point.values, bench_time_s=clock.now_s(),
                                        utc_s=time.time(), point=point, snapshot=snapshot))
                    done.append(point.values)
                    index += 1
                plog.info("%s: teardown", name)
                protocol.teardown(view)
            except (KeyboardInterrupt, RunAborted, OperatorAborted):
                status, error = "aborted", tb.format_exc()
            except Exception:  # noqa: BLE001 - any failure: hardware first, then record it
                status, error = "failed", tb.format_exc()
            finally:
                problems = bench.safe_state()
            if status == "complete":
                try:
                    frame = done.frame()
                    summary = {**protocol.summarize(frame), **count_overrides(frame)}
                except Exception:  # noqa: BLE001 - a summary bug must not lose the run
                    error = tb.format_exc()
            if problems:
                error += "\nsafe state problems:\n" + "\n".join(problems)
            log.info("%s %s: %s after %d points", name, protocol.name, status, index)
            self._emit(RunEvent("finished", name, protocol.name, index, total, status=status,
                                bench_time_s=clock.now_s(), utc_s=time.time(),
                                summary=summary, error=error))
        return RunResult(name, status, index, summary, error)


def recorded_view(view: ProtocolBench, operator: RecordingOperator) -> ProtocolBench:
    """``view`` (what the bench gives protocols) with ``operator`` in place of its operator: a
    :class:`~labrig.roles.BenchView` stays one; anything else is wrapped in a
    :class:`RecordedView`."""
    if isinstance(view, BenchView):
        return BenchView(drive=view.drive, encoder=view.encoder, load_cell=view.load_cell,
                         vibrometer=view.vibrometer, operator=operator, clock=view.clock)
    # every role but the operator is view's
    return cast(ProtocolBench, RecordedView(view, operator))


class RecordedView:
    """The bench a protocol gets, with the operator replaced by the engine's
    :class:`~labrig.runner.manual.RecordingOperator`; every other role is the bench's. Read-only."""

    __slots__ = ("_view", "operator")

    def __init__(self, view: ProtocolBench, operator: RecordingOperator) -> None:
        object.__setattr__(self, "_view", view)
        object.__setattr__(self, "operator", operator)

    def __getattr__(self, name: str) -> object:
        return getattr(object.__getattribute__(self, "_view"), name)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"the bench a protocol gets is read-only ({name!r})")

    def __repr__(self) -> str:
        return f"RecordedView({object.__getattribute__(self, '_view')!r})"


def run_columns(protocol: Protocol) -> dict[str, str]:
    """A run's point columns (name -> unit): the protocol's, then the operator's record
    (:data:`labrig.runner.manual.OPERATOR_COLUMNS`)."""
    return {**protocol.columns, **OPERATOR_COLUMNS}


def with_operator_values(point: Point, operator: RecordingOperator) -> Point:
    """``point`` with the manual settings in effect (the engine's record overrides any value a
    protocol put in those columns)."""
    return dataclasses.replace(point, values={**point.values, **operator.point_values()})


def protocol_total(protocol: Protocol) -> int | None:
    """Planned number of points, when the protocol knows it (``planned_points``)."""
    planned = getattr(protocol, "planned_points", None)
    return int(planned()) if callable(planned) else None
