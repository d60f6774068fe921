"""The full campaign: every protocol with a ``campaign_order`` on one bench into one archive,
then fit and report.

The protocols come from the registry (:func:`labrig.run.protocol.campaign_protocols`), lowest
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
from typing import Any, TextIO

from labrig.run.engine import RunEngine, RunEvent, RunResult, protocol_total
from labrig.run.protocol import campaign_protocols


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
        self._bar: Any = None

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
            bar.set_description_str(desc)
        elif event.kind == "point":
            self.done += 1
            bar.update(1)
        elif event.kind == "finished":
            # a protocol that stopped early (e.g. at the stall) leaves its planned rest undone
            self.total -= self.planned.get(event.protocol, event.index) - event.index
            bar.total = self.total
            bar.refresh()
            if k == len(self.protocols) or event.status != "complete":
                bar.close()


@dataclass
class CampaignResult:
    """What a campaign produced: archive path, the runs, the fit (or why none), the report."""

    archive: Path
    runs: list[RunResult]
    fit: Any = None
    fit_error: str = ""
    report: Path | None = None
    wall_s: dict[str, float] = field(default_factory=dict)


def run_campaign(bench_file: str | Path | None = None, *, sim: bool | None = None,
                 out: str | Path, seed: int | None = None, progress: bool = True,
                 fit: bool = True, report: bool = True,
                 overrides: dict[str, dict[str, Any]] | None = None,
                 extra_observers: list[Any] | None = None) -> CampaignResult:
    """Run the campaign's protocols, fit the model to the archive and write the report beside
    it.

    ``overrides`` maps a protocol name to parameter values (validated before anything starts);
    ``extra_observers``: more run engine subscribers (e.g. the live view's); one with a ``plan``
    attribute (a dict) gets the planned points per protocol.
    """
    from labrig import store
    from labrig.bench import connect

    t_start = time.monotonic()
    overrides = overrides or {}
    classes = campaign_protocols()
    names = tuple(c.name for c in classes)
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise ValueError(f"campaign: unknown protocol(s) {unknown}; protocols: {list(names)}")
    protocols = [cls.from_values(overrides.get(cls.name)) for cls in classes]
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
    observers: list[Any] = [CampaignProgress(names, planned)] if progress else []
    for obs in extra_observers or []:
        owner = getattr(obs, "__self__", obs)
        if isinstance(getattr(owner, "plan", None), dict):
            owner.plan.update(planned)
        observers.append(obs)
    results: list[RunResult] = []
    try:
        engine = RunEngine(bench, archive, observers=observers, progress=False)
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
        try:
            from labrig.fit import fit_archive
            result.fit = fit_archive(out, write=True)
        except (ImportError, ValueError, RuntimeError) as exc:
            result.fit_error = str(exc)
        wall["fit"] = time.monotonic() - t
    if report and not any(r.status == "aborted" for r in results):
        t = time.monotonic()
        try:
            from labrig.report import write_report
            result.report = write_report(out, out.with_name(out.stem + "-report"))
        except (ImportError, ValueError) as exc:
            result.fit_error += f"\nreport: {exc}"
        wall["report"] = time.monotonic() - t
    wall["total"] = time.monotonic() - t_start
    return result
