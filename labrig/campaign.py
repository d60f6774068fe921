"""The full campaign: every protocol with a ``campaign_order`` on one bench into one archive,
then fit and report.

The protocols come from the registry (:func:`labrig.runner.protocol.campaign_protocols`), lowest
``campaign_order`` first: for the paper's tests amplitude-frequency (Fig. 19), preload
(Fig. 18), mechanical (Fig. 20), frequency-speed (Fig. 13), step resolution. Each is an ordinary
protocol run, so an interrupted campaign leaves complete runs and one resumable run.
"""

from __future__ import annotations

import contextlib
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn, Protocol, TextIO, runtime_checkable

from labrig.runner.engine import RunEngine, protocol_total
from labrig.runner.events import Observer, RunEvent, RunResult
from labrig.runner.protocol import campaign_protocols

if TYPE_CHECKING:
    from tqdm.auto import tqdm as Tqdm

    from labrig.fit.result import FitResult

#: the campaign's stages after its runs, as told to a ``stage(name, detail)`` observer
STAGES = ("fitting", "report", "done")


@runtime_checkable
class StageListener(Protocol):
    """An observer that is told the campaign's stages after its runs (:data:`STAGES`)."""

    def stage(self, name: str, detail: str) -> None: ...


class ProgressLines:
    """Progress as one line per event on ``stream`` (default ``sys.stderr``): a run started,
    each point (k of planned, elapsed, ETA), its end; with ``protocols`` and ``planned`` (a
    campaign's) the campaign's count too."""

    def __init__(self, stream: TextIO | None = None, protocols: tuple[str, ...] = (),
                 planned: dict[str, int] | None = None) -> None:
        self.stream = stream
        self.protocols = tuple(protocols)
        self.planned = dict(planned or {})
        self.total = sum(self.planned.values())
        self.done = 0
        self._t0 = time.monotonic()
        self._first = 0

    def _say(self, text: str) -> None:
        print(text, file=self.stream or sys.stderr, flush=True)

    def __call__(self, event: RunEvent) -> None:
        where = f"{event.protocol} {event.run}"
        if event.protocol in self.protocols:
            k = self.protocols.index(event.protocol) + 1
            where = f"campaign {k}/{len(self.protocols)} {where}"
        if event.kind == "started":
            self.total += _measured_in_run(event) - self.planned.get(event.protocol, 0)
            self.planned[event.protocol] = _measured_in_run(event)
            self._t0, self._first = time.monotonic(), event.index
            self._say(f"{where}: started at point {event.index} of {event.total or '?'}")
        elif event.kind == "point":
            self.done += 1
            n = event.index + 1
            elapsed = time.monotonic() - self._t0
            eta = ""
            if event.total:  # from this session's points (a resumed run starts past 0)
                eta = f", ETA {elapsed / max(1, n - self._first) * (event.total - n):.0f} s"
            extra = f"; campaign {self.done}/{self.total} points" if self.protocols else ""
            self._say(f"{where}: point {n}/{event.total or '?'} ({elapsed:.1f} s{eta}){extra}")
        elif event.kind == "finished":
            self.total -= self.planned.get(event.protocol, 0) - (event.index - self._first)
            if event.status != "complete":  # the campaign stops: the later protocols are not run
                self.total = self.done
            extra = f"; campaign {self.done}/{self.total} points" if self.protocols else ""
            self._say(f"{where}: {event.status}, {event.index} points{extra}")


def _measured_in_run(event: RunEvent) -> int:
    """Points a ``started`` run will measure: its total less those already in the archive (a
    resumed run), 1 when the protocol does not know its total."""
    return max(0, int(event.total) - int(event.index)) if event.total else 1


class CampaignProgress:
    """One progress bar for the whole campaign through ``tqdm.auto`` (a widget in Jupyter, a
    text bar on a terminal): protocol k of n, points done of planned, elapsed time, ETA.
    Silent on a stream that is not a terminal (``stream``: default ``sys.stderr``)."""

    BAR_FORMAT = ("{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} points "
                  "[{elapsed}, ETA {remaining}]")

    def __init__(self, protocols: tuple[str, ...], planned: dict[str, int],
                 stream: TextIO | None = None) -> None:
        self.stream = stream
        self.protocols, self.planned = tuple(protocols), dict(planned)
        self.total = sum(self.planned.values())
        self.done = 0
        self._first = 0  # the current run's first point index (past 0 when resumed)
        self._bar: Tqdm[NoReturn] | None = None

    def __call__(self, event: RunEvent) -> None:
        from tqdm.auto import tqdm

        k = self.protocols.index(event.protocol) + 1 if event.protocol in self.protocols else 0
        desc = f"campaign {k}/{len(self.protocols)} {event.protocol}"
        if self._bar is None:
            self._bar = tqdm(total=self.total, desc=desc, unit="point",
                             file=self.stream or sys.stderr, disable=None,
                             bar_format=self.BAR_FORMAT, dynamic_ncols=True, leave=True)
        bar = self._bar
        if event.kind == "started":
            # a resumed run measures only what its archive lacks
            self.total += _measured_in_run(event) - self.planned.get(event.protocol, 0)
            self.planned[event.protocol] = _measured_in_run(event)
            self._first = event.index
            bar.total = self.total
            bar.set_description_str(desc)
        elif event.kind == "point":
            self.done += 1
            bar.update(1)
        elif event.kind == "finished":
            # a protocol that stopped early (e.g. at the stall) leaves its planned rest undone;
            # one that did not complete ends the campaign, whose later protocols are not run
            self.total -= self.planned.get(event.protocol, 0) - (event.index - self._first)
            if event.status != "complete":
                self.total = self.done
            bar.total = self.total
            bar.refresh()
            if k == len(self.protocols) or event.status != "complete":
                bar.close()


@dataclass
class CampaignResult:
    """What a campaign produced: archive path, the runs, the fit (or why none), the report."""

    archive: Path
    runs: list[RunResult]
    fit: FitResult | None = None
    fit_error: str = ""
    report: Path | None = None
    wall_s: dict[str, float] = field(default_factory=dict)


def run_campaign(bench_file: str | Path | None = None, *, sim: bool | None = None,
                 out: str | Path, seed: int | None = None, progress: bool | str = True,
                 fit: bool = True, report: bool = True,
                 overrides: dict[str, dict[str, object]] | None = None,
                 extra_observers: list[Observer] | None = None,
                 adaptive: dict[str, object] | None = None) -> CampaignResult:
    """Run the campaign's protocols, fit the model to the archive and write the report beside
    it.

    ``progress``: True or ``"bar"`` (one tqdm bar for the runs, then the fit's, with ETAs;
    silent when stderr is not a terminal), ``"lines"`` (a line per point and per fit stage on
    stderr), False or ``"none"``. ``overrides`` maps a protocol name to parameter values
    (validated before anything starts); ``extra_observers``: more run engine subscribers (e.g.
    the live view's); ``adaptive``: the ``adaptive_*`` values (:mod:`labrig.adaptive`) that make
    the protocols with an adaptive variant (amplitude_frequency, preload, mechanical) choose
    their points from the fit of their own and the earlier runs' points; one with a ``plan``
    attribute (a dict) gets the planned points per
    protocol, one with a ``stage(name, detail)`` method the campaign's stages after the runs
    (:data:`STAGES`: ``fitting``, its detail the fit's own stage, then ``report``, ``done``).
    """
    from labrig import store
    from labrig.bench import connect
    from labrig.fit.progress import progress_mode

    mode = progress_mode(progress)  # before anything starts
    t_start = time.monotonic()
    overrides = overrides or {}
    classes = campaign_protocols()
    names = tuple(c.name for c in classes)
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise ValueError(f"campaign: unknown protocol(s) {unknown}; protocols: {list(names)}")
    from labrig.adaptive.cli import make_protocol
    from labrig.adaptive.protocols import ADAPTIVE_PROTOCOLS

    protocols = [make_protocol(cls.name, overrides.get(cls.name) or {},
                               adaptive if cls.name in ADAPTIVE_PROTOCOLS else None)
                 for cls in classes]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    store.check_writable(out)
    held = contextlib.ExitStack()   # on leaving: the bench closed, then the lock released
    try:
        archive = held.enter_context(store.locked(out))  # the lock before any instrument
        bench = connect(bench_file, sim=sim, seed=seed)
        held.callback(bench.close)
        for proto in protocols:  # every drive level against the bench's limits, nothing written
            proto.check_bench(bench)
    except BaseException:
        held.close()
        raise
    wall: dict[str, float] = {"connect": time.monotonic() - t_start}
    planned = {p.name: protocol_total(p) or 1 for p in protocols}
    observers: list[Observer] = []
    if mode == "bar":
        observers.append(CampaignProgress(names, planned))
    elif mode == "lines":
        observers.append(ProgressLines(None, names, planned))
    staged: list[StageListener] = []  # observers told the campaign's stages
    for obs in extra_observers or []:
        owner: object = getattr(obs, "__self__", obs)
        plan = getattr(owner, "plan", None)
        if isinstance(plan, dict):
            plan.update(planned)
        if isinstance(owner, StageListener):
            staged.append(owner)
        observers.append(obs)
    results: list[RunResult] = []
    try:
        engine_class = RunEngine
        if adaptive:  # the adaptive runs fit the earlier runs' points with their own
            from labrig.adaptive.cli import AdaptiveRunEngine
            engine_class = AdaptiveRunEngine
        engine = engine_class(bench, archive, observers=observers, progress=False)
        for proto in protocols:
            t = time.monotonic()
            results.append(engine.run(proto))
            wall[proto.name] = time.monotonic() - t
            if results[-1].status != "complete":
                break
    finally:
        held.close()
    result = CampaignResult(out, results, wall_s=wall)
    if fit and all(r.status == "complete" for r in results):
        t = time.monotonic()
        _tell_stage(staged, "fitting", mode)
        try:
            from labrig.fit import FitProgress, fit_archive

            listeners = [lambda name, detail: _tell_stage(
                staged, "fitting", "none", f"{name}: {detail}" if detail else name)]
            result.fit = fit_archive(out, write=True, progress=FitProgress(mode, None, listeners))
        except (ImportError, ValueError, RuntimeError) as exc:
            result.fit_error = str(exc)
        wall["fit"] = time.monotonic() - t
    if report and not any(r.status == "aborted" for r in results):
        t = time.monotonic()
        _tell_stage(staged, "report", mode)
        try:
            from labrig.report import write_report
            result.report = write_report(out, out.with_name(out.stem + "-report"))
            if adaptive:
                from labrig.adaptive.report import write_adaptive_figures
                write_adaptive_figures(out, out.with_name(out.stem + "-report"))
        except (ImportError, ValueError) as exc:
            result.fit_error += f"\nreport: {exc}"
        wall["report"] = time.monotonic() - t
    wall["total"] = time.monotonic() - t_start
    if results and all(r.status == "complete" for r in results):
        failed = f"; {result.fit_error.strip().splitlines()[0]}" if result.fit_error else ""
        _tell_stage(staged, "done", mode, f"{wall['total']:.1f} s{failed}")
    return result


def _tell_stage(staged: list[StageListener], name: str, mode: str, detail: str = "") -> None:
    """Campaign stage ``name`` starts: each of ``staged`` is told, a line said in ``lines``
    mode."""
    if mode == "lines":
        print(f"campaign: {name}" + (f": {detail}" if detail else ""), file=sys.stderr,
              flush=True)
    for owner in staged:
        owner.stage(name, detail)
