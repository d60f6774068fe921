"""Executing a sweep on Dask: chunks of variants as tasks, results streamed into the archive.

By default an embedded ``LocalCluster`` (worker processes, one thread each; scheduler, workers
and dashboard on 127.0.0.1 only); ``scheduler`` connects to an existing cluster instead, and
``client`` uses a ``dask.distributed.Client`` the caller owns. Each finished chunk is written
to ``sweeps/<name>`` as it arrives (:mod:`labrig.store.sweeps`): a killed sweep resumes with its
finished chunks kept.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Iterator
from typing import TYPE_CHECKING, TextIO

import numpy as np

from labrig import errors, store
from labrig.store import sweeps
from labrig.sweep.spec import OUTPUTS, SweepSpec
from labrig.sweep.task import VariantFailed, evaluate_chunk

if TYPE_CHECKING:
    from distributed import Client, LocalCluster

__all__ = ["run_sweep", "SweepResult", "PROGRESS_MODES", "local_cluster", "scheduler_client",
           "check_scheduler_address"]

PROGRESS_MODES = ("bar", "lines", "none")

#: the sweep's steps at INFO, a worker's traceback at DEBUG (``labrig sweep --wire-log``)
log = logging.getLogger("labrig.sweep")


@dataclass(frozen=True)
class SweepResult:
    """What :func:`run_sweep` did: chunks kept from before (resume) and computed now, wall time
    (s), trajectory-seconds simulated by the computed chunks (s), the dashboard link ("" if
    none)."""

    name: str
    path: str
    n_variants: int
    n_chunks: int
    kept_chunks: int
    computed_chunks: int
    wall_s: float
    simulated_s: float
    dashboard: str

    @property
    def throughput(self) -> float:
        """Simulated trajectory-seconds per wall second."""
        return self.simulated_s / self.wall_s if self.wall_s > 0 else float("nan")


def local_cluster(n_workers: int, dashboard: bool = True,
                  log_level: int = logging.CRITICAL) -> LocalCluster:
    """A ``LocalCluster`` of ``n_workers`` worker processes (one thread each, numba kernels
    single-threaded), everything listening on 127.0.0.1; Dask's own log records below
    ``log_level`` are dropped (default: all but critical ones: a task's failure is reported
    once, by :func:`run_sweep`)."""
    from dask.distributed import LocalCluster

    # Started with SIGINT deferred: its IO-loop thread, and every thread and worker process it
    # starts (even a restarted one), inherit the blocked mask, so a Ctrl-C at the terminal (sent
    # to the whole process group) reaches this process only, which closes the cluster, instead
    # of printing each worker's KeyboardInterrupt traceback. multiprocessing's resource tracker
    # is started first: starting it unblocks SIGINT in the thread that does (the IO loop's).
    from multiprocessing import resource_tracker

    resource_tracker.ensure_running()
    cluster = None
    try:
        with _sigint_deferred():
            cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                   host="127.0.0.1",
                                   dashboard_address="127.0.0.1:0" if dashboard else None,
                                   # without a dashboard the scheduler's HTTP server still
                                   # listens: on a free port, not 8787 with a warning if taken
                                   scheduler_kwargs=None if dashboard else {
                                       "dashboard": False, "dashboard_address": "127.0.0.1:0"},
                                   silence_logs=log_level, env={"NUMBA_NUM_THREADS": "1"})
    except BaseException:
        if cluster is not None:  # Ctrl-C during the start
            cluster.close()
        raise
    return cluster


@contextlib.contextmanager
def _sigint_deferred() -> Iterator[None]:
    """SIGINT blocked in this thread (and the threads and processes it starts) inside the block;
    a Ctrl-C meanwhile is raised as KeyboardInterrupt on leaving it. Dask's client calls are
    not safe against KeyboardInterrupt while they start (its ``sync`` logs a NameError)."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _dashboard(client: Client) -> str:
    try:
        link = client.dashboard_link
    except Exception:  # no bokeh, or a scheduler without a dashboard
        return ""
    return str(link or "")


def _check(spec: SweepSpec, archive: store.Archive, resume: bool) -> None:
    """``ValueError`` if the group exists without ``resume``, or was made from another spec."""
    h5 = archive.h5
    if spec.name in sweeps.sweep_names(h5):
        sweeps.sweep_summary(h5, spec.name)   # damage at its HDF5 path, before anything is written
        g = h5[sweeps.SWEEPS_GROUP][spec.name]
        if not resume:
            raise ValueError(f"{archive.path}: sweeps/{spec.name} exists (status "
                             f"{g.attrs['status']}); pass --resume to finish it, or give the "
                             "spec another sweep.name")
        if str(g.attrs.get("spec_identity", "")) != spec.identity():
            raise ValueError(f"{archive.path}: sweeps/{spec.name} was made from a different spec "
                             f"than {spec.source}; resume needs the same spec (or another "
                             "sweep.name)")


def check_scheduler_address(address: str) -> None:
    """``ValueError`` naming ``address`` unless it is a Dask address with a host and a port."""
    from distributed.comm import get_address_host_port
    from distributed.comm.addressing import normalize_address

    try:
        _, port = get_address_host_port(normalize_address(address))
        if not 1 <= int(port) <= 65535:
            raise ValueError(f"port {port} is outside 1..65535")
    except (ValueError, TypeError) as exc:
        raise ValueError(f"--scheduler {address!r}: {exc} (an address is e.g. "
                         "tcp://127.0.0.1:8786)") from None


def scheduler_client(address: str) -> Client:
    """A ``dask.distributed`` client of the scheduler at ``address`` (``ValueError`` naming it
    when it is not an address with a port, ``ConnectionError`` when it can't be reached within
    20 s)."""
    from dask.distributed import Client

    # a malformed address is refused before a Client exists: a Client that fails to start
    # tries to close itself when collected, printing a traceback after a 40 s wait
    check_scheduler_address(address)
    try:
        return Client(address, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise ConnectionError(f"can't reach the Dask scheduler at {address}: {exc}") from None


def _connect(scheduler: str | None, workers: int | None, dashboard: bool,
             log_level: int = logging.CRITICAL) -> tuple[Client, LocalCluster | None]:
    """``(client, cluster or None)``: a client of ``scheduler``, else of a new LocalCluster."""
    from dask.distributed import Client

    if scheduler:
        return scheduler_client(scheduler), None
    cluster = local_cluster(workers or os.cpu_count() or 1, dashboard, log_level)
    client = None
    try:
        with _sigint_deferred():
            client = Client(cluster)
        return client, cluster
    except BaseException:
        if client is not None:
            client.close()
        cluster.close()
        raise


def _prepare(spec: SweepSpec, archive: store.Archive, resume: bool) -> tuple[sweeps.SweepWriter, int]:
    """The writer (new group, or reopened on resume) and the number of chunks kept."""
    h5 = archive.h5
    _check(spec, archive, resume)
    if spec.name in sweeps.sweep_names(h5):
        writer = sweeps.open_sweep_writer(h5, spec.name)
        return writer, int(writer.done_chunks().size)
    design = spec.design()
    units = {i.name: i.unit for i in spec.inputs}
    sweeps.create_sweep(
        h5, spec.name, inputs={k: (v, units[k]) for k, v in design.items()},
        outputs={o: OUTPUTS[o][0] for o in spec.outputs}, chunk=spec.chunk,
        attrs={"spec_text": spec.text, "spec_source": spec.source,
               "sampling": spec.sampling, "grid_shape": list(spec.grid_shape),
               "motor": spec.motor, "base_motor": spec.base_motor, "fixed": spec.fixed,
               "sim": spec.sim}, text_attrs={"spec_identity": spec.identity()})
    return sweeps.SweepWriter(h5[sweeps.SWEEPS_GROUP][spec.name], session=0), 0


def run_sweep(spec: SweepSpec, out: str | os.PathLike[str], *, scheduler: str | None = None,
              workers: int | None = None, resume: bool = False, client: Client | None = None,
              progress: str = "bar", stream: TextIO | None = None,
              dashboard: bool = True, log_level: int = logging.CRITICAL) -> SweepResult:
    """Run ``spec`` into the archive ``out`` (created if missing), on ``client``, else the
    cluster at ``scheduler``, else a new ``LocalCluster`` of ``workers`` processes (default: CPU
    count). ``resume``: continue ``sweeps/<name>`` keeping its finished chunks. ``progress``:
    ``bar`` (tqdm), ``lines`` (one line per chunk) or ``none``, on ``stream`` (stderr).
    ``log_level``: the embedded cluster's Dask log level (:func:`local_cluster`). A variant
    that raises on a worker ends the sweep ``failed`` (resumable) with
    :class:`labrig.errors.WorkerFailed` naming the variant and its inputs."""
    if progress not in PROGRESS_MODES:
        raise ValueError(f"progress {progress!r}; allowed: {', '.join(PROGRESS_MODES)}")
    if workers is not None and workers < 1:
        raise ValueError(f"--workers = {workers!r} must be an integer >= 1")
    stream = stream or sys.stderr
    t0 = time.perf_counter()
    path = os.fspath(out)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with store.open(path, "a") as archive:
        _check(spec, archive, resume)
        if resume and spec.name in sweeps.sweep_names(archive.h5):
            g = archive.h5[sweeps.SWEEPS_GROUP][spec.name]
            if str(g.attrs["status"]) == "complete":
                n = int(g.attrs["n_chunks"])
                print(f"sweep {spec.name}: all {n} chunks already done", file=stream)
                return SweepResult(spec.name, path, int(g.attrs["n_variants"]), n, n, 0,
                                   time.perf_counter() - t0, 0.0, "")
        own_cluster = None
        own_client = None
        link = ""
        if client is None:
            own_client, own_cluster = _connect(scheduler, workers, dashboard, log_level)
            client = own_client
        try:
            writer, kept = _prepare(spec, archive, resume)
            done = set(int(i) for i in writer.done_chunks())
            pending = [c for c in range(writer.n_chunks) if c not in done]
            # the embedded cluster's dashboard, or the scheduler's when one was named
            link = _dashboard(client) if dashboard and own_client is not None else ""
            if log.isEnabledFor(logging.INFO):
                log.info("sweep %s: %d of %d chunks to compute on %s", spec.name,
                         len(pending), writer.n_chunks, _cluster_text(client))
            if link:
                print(f"sweep {spec.name}: Dask dashboard {link}", file=stream, flush=True)
            try:
                result = _compute(spec, writer, pending, kept, client, progress, stream)
            except BaseException as exc:
                # Ctrl-C or SIGTERM: stopped, resumable; anything else: failed (also resumable)
                text = traceback.format_exc()
                if errors.worker_traceback(exc):
                    text = f"worker traceback:\n{errors.worker_traceback(exc)}\n{text}"
                writer.finish("incomplete" if errors.interrupted(exc) else "failed", text)
                raise
            writer.finish("complete")
        finally:
            if own_client is not None:
                own_client.close()
            if own_cluster is not None:
                own_cluster.close()
    return SweepResult(spec.name, path, writer.n_variants, writer.n_chunks, kept, len(pending),
                       time.perf_counter() - t0, result, link)


def _compute(spec: SweepSpec, writer: sweeps.SweepWriter, pending: list[int], kept: int,
             client: Client, progress: str, stream: TextIO) -> float:
    """Submit the pending chunks, write each as it completes; returns trajectory-seconds."""
    from dask.distributed import as_completed

    design = spec.design()
    futures = {}
    for c in pending:
        sl = writer.chunk_slice(c)
        columns = {k: np.ascontiguousarray(v[sl]) for k, v in design.items()}
        if not columns:  # no swept input: one variant
            columns = {}
        fut = client.submit(evaluate_chunk, spec.base_motor, columns, spec.fixed,
                            list(spec.outputs), spec.sim, key=f"labrig-sweep-{spec.name}-{c}-"
                            f"{writer.session}", pure=False)
        futures[fut] = c
    bar = None
    done_variants = sum(writer.chunk_slice(c).stop - writer.chunk_slice(c).start
                        for c in writer.done_chunks())
    if progress == "bar":
        from tqdm import tqdm

        bar = tqdm(total=writer.n_variants, initial=done_variants, unit="variant",
                   desc=f"sweep {spec.name}", file=stream, dynamic_ncols=True)
    sim_s = 0.0
    n_done = kept
    t0 = time.perf_counter()
    try:
        for fut in as_completed(futures):
            c = futures[fut]
            try:
                with _sigint_deferred():  # Ctrl-C lands in as_completed's plain wait, not sync
                    res = fut.result()
            except Exception as exc:
                failure = _failure(spec, writer.chunk_slice(c), c, exc)
                log.info("sweep %s: chunk %d: %s", spec.name, c, failure)
                log.debug("sweep %s: chunk %d: worker traceback:\n%s", spec.name, c,
                          failure.worker_traceback.rstrip())
                raise failure from exc
            writer.write_chunk(c, res)
            sl = writer.chunk_slice(c)
            log.info("sweep %s: chunk %d done: variants %d-%d in %.2f s on a worker",
                     spec.name, c, sl.start, sl.stop - 1, float(res["wall_s"]))
            sim_s += float(res["simulated_s"])
            n_done += 1
            done_variants += sl.stop - sl.start
            if bar is not None:
                bar.update(sl.stop - sl.start)
            elif progress == "lines":
                print(f"sweep {spec.name}: chunk {c} done ({n_done}/{writer.n_chunks} chunks, "
                      f"{done_variants}/{writer.n_variants} variants, "
                      f"{time.perf_counter() - t0:.1f} s)", file=stream, flush=True)
    finally:
        if bar is not None:
            bar.close()
        for fut in futures:
            fut.cancel()
    return sim_s


def _cluster_text(client: Client) -> str:
    """``the scheduler at ADDRESS (N workers)`` of ``client``, as far as it tells."""
    try:
        with _sigint_deferred():
            info = client.scheduler_info()
        n = len(info.get("workers", {}))
        return f"the scheduler at {info.get('address', '?')} ({n} workers)"
    except Exception:  # noqa: BLE001 - only for the log line
        return "the Dask cluster"


def _failure(spec: SweepSpec, chunk: slice, c: int, exc: Exception) -> errors.WorkerFailed:
    """One line for a chunk that raised on a worker: the variant (its index in the sweep and
    its inputs with units) and the exception; the worker's traceback kept for ``--debug``."""
    if isinstance(exc, VariantFailed):
        units = {i.name: i.unit for i in spec.inputs}
        values = ", ".join(f"{k} = {v:.6g} {units.get(k, '')}".rstrip()
                           for k, v in exc.inputs.items()) or "no swept input"
        return errors.WorkerFailed(f"sweep variant {chunk.start + exc.index} ({values}) failed "
                                   f"on a worker: {exc.error}", exc.worker_traceback)
    where = "".join(traceback.format_exception(exc))
    return errors.WorkerFailed(f"sweep chunk {c} (variants {chunk.start}-{chunk.stop - 1}) "
                               f"failed: {errors.summary_of(exc)}", where)
