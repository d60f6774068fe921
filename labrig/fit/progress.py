"""Progress of a fit: each stage (global scan, multi-start, local passes, ladder steps, ...)
is logged on ``labrig.fit`` at INFO and shown by the active display, a ``tqdm.auto`` bar with
an ETA (a widget in Jupyter, a text bar on a terminal, silent on a stream that is not a
terminal), one line per stage, or nothing.

The fit's code marks a stage boundary with one call; a new name is a new stage, nothing to
declare::

    progress.stage("scan", "33 candidates")

The bar counts weighted stages: :func:`plan` names the stages a fit expects (from its
options), ``STAGE_WEIGHTS`` gives each its share of the fit's time (1 for a name not listed).
A planned stage that never comes (the passes settled early) leaves the total when a later
stage starts; an unplanned one adds its weight. A display is set up around a fit with
:func:`display` (``labrig fit --progress``, ``fit_archive(progress=...)``).
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any, TextIO

__all__ = ["stage", "plan", "display", "progress_mode", "FitProgress", "PROGRESS_MODES",
           "STAGE_WEIGHTS", "EXPECTED_PASSES"]

log = logging.getLogger("labrig.fit")

#: the displays: ``bar`` (tqdm), ``lines`` (one line per stage) or ``none``
PROGRESS_MODES = ("bar", "lines", "none")
#: share of a typical fit's wall time per stage (bar units; a stage not listed weighs 1)
STAGE_WEIGHTS: dict[str, float] = {"scan": 5.0, "starts": 12.0, "local pass": 5.0,
                                   "ladder": 8.0}
#: local passes a fit is expected to take (up to ``FitOptions.max_passes``; most settle in 2-3)
EXPECTED_PASSES = 3

#: a stage listener: ``(name, detail)``, called at the start of each stage
Listener = Callable[[str, str], None]

_current: ContextVar[FitProgress | None] = ContextVar("labrig_fit_progress", default=None)


def stage(name: str, detail: str = "") -> None:
    """The fit enters stage ``name`` (``detail``: what it does, e.g. ``"33 candidates"``):
    logged at INFO (the record's ``fit_stage`` attribute is ``name``) and shown by the active
    display, if any."""
    log.info("%s%s", name, f": {detail}" if detail else "", extra={"fit_stage": name})
    current = _current.get()
    if current is not None:
        current.enter(name, detail)


def plan(options: Any) -> None:
    """Tell the active display which stages a fit with ``options``
    (:class:`labrig.fit.FitOptions`) expects: the global scan and its starts (with
    ``global_search``), ``EXPECTED_PASSES`` local passes (at most ``max_passes``)."""
    current = _current.get()
    if current is None:
        return
    names = ["scan", "starts"] if getattr(options, "global_search", True) else []
    names += ["local pass"] * min(EXPECTED_PASSES, int(getattr(options, "max_passes", 4)))
    current.expect(names)


def progress_mode(progress: bool | str | FitProgress | None) -> str:
    """A ``progress`` argument as one of ``PROGRESS_MODES``: True is ``bar``, False and None
    ``none``; another value is a ValueError naming the allowed ones."""
    if isinstance(progress, FitProgress):
        return progress.mode
    if progress is True:
        return "bar"
    if progress is False or progress is None:
        return "none"
    if progress not in PROGRESS_MODES:
        raise ValueError(f"progress = {progress!r}; allowed: True, False, "
                         f"{', '.join(repr(m) for m in PROGRESS_MODES)}")
    return str(progress)


class FitProgress:
    """The display of one fit: ``mode`` ``bar``, ``lines`` or ``none`` on ``stream`` (default
    ``sys.stderr``); ``listeners`` are called with each stage's name and detail whatever the
    mode (e.g. the live page's). Within a stage the bar moves on every ``TICK_S`` at the pace
    of the stages done so far (at most ``INSIDE_STAGE`` of the stage's weight), so its elapsed
    time and ETA stay current during a long stage."""

    BAR_FORMAT = ("{desc}: {percentage:3.0f}%|{bar}| [{elapsed}, ETA {remaining}]")
    #: seconds between two refreshes of the bar within a stage
    TICK_S = 0.5
    #: share of its weight a stage in progress may show before it ends
    INSIDE_STAGE = 0.9

    def __init__(self, mode: str = "bar", stream: TextIO | None = None,
                 listeners: Sequence[Listener] = ()) -> None:
        self.mode = progress_mode(mode)
        self.stream = stream
        self.listeners = list(listeners)
        self.planned: list[str] = []
        self.total = 0.0
        self.done = 0.0
        #: (name, detail, start in s since the display began) of each stage so far
        self.stages: list[tuple[str, str, float]] = []
        self._t0 = time.monotonic()
        self._done_at = 0.0  # when the last stage ended (s since the display began)
        self._open = False  # a stage in progress, its weight not yet counted as done
        self._bar: Any = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None

    @property
    def current(self) -> str:
        """The name of the stage in progress ("" before the first)."""
        return self.stages[-1][0] if self.stages else ""

    def expect(self, names: Sequence[str]) -> None:
        """Add planned stages (in order) to the total."""
        with self._lock:
            self.planned += list(names)
            self.total += sum(_weight(n) for n in names)
            self._show()

    def enter(self, name: str, detail: str = "") -> None:
        """Stage ``name`` starts: the previous one is done; planned stages before the first
        planned ``name`` were skipped; an unplanned ``name`` adds its weight."""
        with self._lock:
            self._complete_current()
            if name in self.planned:
                k = self.planned.index(name)
                self.total -= sum(_weight(n) for n in self.planned[:k])
                del self.planned[:k + 1]
            else:
                self.total += _weight(name)
            now = time.monotonic() - self._t0
            self.stages.append((name, detail, now))
            self._open = True
            text = f"{name}: {detail}" if detail else name
            if self.mode == "lines":
                print(f"labrig fit: {text} ({now:.1f} s)", file=self.stream or sys.stderr,
                      flush=True)
            elif self.mode == "bar":
                self._ensure_bar().set_description_str(f"fit: {text}", refresh=False)
                self._show()
        for listener in self.listeners:
            listener(name, detail)

    def close(self, status: str = "done") -> None:
        """The fit ended (``status``: ``done`` or why not): the bar full at what was done."""
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()
        with self._lock:
            self._complete_current()
            self.total = self.done
            elapsed = time.monotonic() - self._t0
            if self.mode == "lines":
                print(f"labrig fit: {status} ({elapsed:.1f} s)", file=self.stream or sys.stderr,
                      flush=True)
            if self._bar is not None:
                self._bar.set_description_str(f"fit: {status}", refresh=False)
                self._show()
                self._bar.close()
                self._bar = None

    def _complete_current(self) -> None:
        if self._open:
            self.done += _weight(self.current)
            self._done_at = time.monotonic() - self._t0
        self._open = False

    def _show(self) -> None:
        """Bring the bar to what is done, plus the estimated part of the stage in progress."""
        bar = self._bar
        if bar is None:
            return
        n = self.done
        if self._open and self.done > 0 and self._done_at > 0:
            pace = self.done / self._done_at  # weight per second so far
            since = time.monotonic() - self._t0 - self.stages[-1][2]
            n += min(self.INSIDE_STAGE * _weight(self.current), pace * since)
        bar.total = max(self.total, n)
        bar.n = n
        bar.refresh()

    def _tick(self) -> None:
        while not self._stop.wait(self.TICK_S):
            with self._lock:
                self._show()

    def _ensure_bar(self) -> Any:
        if self._bar is None:
            from tqdm.auto import tqdm

            self._bar = tqdm(total=self.total, desc="fit", file=self.stream or sys.stderr,
                             disable=None, bar_format=self.BAR_FORMAT, dynamic_ncols=True,
                             leave=True, smoothing=0)
            if not self._bar.disable:
                self._ticker = threading.Thread(target=self._tick, name="labrig-fit-progress",
                                                daemon=True)
                self._ticker.start()
        return self._bar


def _weight(name: str) -> float:
    return STAGE_WEIGHTS.get(name, 1.0)


@contextmanager
def display(progress: bool | str | FitProgress | None = "bar", stream: TextIO | None = None,
            listeners: Sequence[Listener] = ()) -> Iterator[FitProgress]:
    """The display of the fit run in the ``with`` block: a :class:`FitProgress` of mode
    ``progress`` (True ``bar``, False ``none``), or ``progress`` itself when it is one; closed
    at the block's end, as ``interrupted`` or ``stopped`` when the block raises."""
    current = (progress if isinstance(progress, FitProgress)
               else FitProgress(progress_mode(progress), stream, listeners))
    token = _current.set(current)
    status = "done"
    try:
        yield current
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    except BaseException:
        status = "stopped"
        raise
    finally:
        _current.reset(token)
        current.close(status)
