"""Fixtures shared by several test modules, the session's SIGINT disposition, the order the
modules run in, and the per-test time record (``LABRIG_TEST_TIMES``)."""

from __future__ import annotations

import signal

import pytest

#: the modules that take the most CPU time (docs/research/test-time.md), longest first: run first,
#: so that the two xdist workers of ``make test`` (``--dist loadfile --no-loadscope-reorder``)
#: finish together instead of one starting a long module at the end; the rest follow in file order
LONGEST_FIRST = ("test_targets_bench.py", "test_fit_examples.py", "test_fit.py",
                 "test_fit_paths.py", "test_fit_import_truths.py", "test_cli_model.py",
                 "test_targets_bench_campaign.py", "test_api.py", "test_cli_properties.py",
                 "test_fit_ladder.py", "test_fit_archive.py", "test_sweep.py", "test_errors.py",
                 "test_fit_dask.py", "test_adaptive_campaign_cli.py", "test_hostile_archive.py",
                 "test_adaptive_run.py", "test_fit_progress.py", "test_reference_solver.py")


def pytest_collection_modifyitems(items):
    """Modules in ``LONGEST_FIRST`` order, then the others; tests keep their order within a
    module (xdist hands out whole modules in this order)."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


def pytest_configure(config):
    """Ctrl-C as a terminal sends it: a shell without job control (``make test &``, a CI
    runner's script) starts pytest with SIGINT ignored, and an ignored signal stays ignored in
    every process started from it (Python then installs no KeyboardInterrupt handler): the
    tests that send SIGINT to ``labrig`` (issue 18's lost Ctrl-C) would test nothing. The
    default handler here is reset to the default action in each child's ``exec``."""
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="module")
def cluster():
    """A real ``dask.distributed`` LocalCluster of two worker processes on 127.0.0.1 (one per
    test module that asks for it)."""
    from labrig.sweep.execute import local_cluster

    c = local_cluster(2, dashboard=False)
    yield c
    c.close()


def _cpu_seconds() -> float:
    """CPU time of this process plus its waited-for children (a CLI run, a cluster worker)."""
    import resource
    import time

    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


_FAILED = pytest.StashKey[bool]()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Note a failed or erroring setup, call or teardown for ``LABRIG_TEST_TIMES``."""
    report = (yield).get_result()
    if report.failed:
        item.stash[_FAILED] = True


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """With ``LABRIG_TEST_TIMES=<dir>``, append each test's wall and CPU seconds (setup, call
    and teardown, so a module fixture counts in its first test and its teardown in the last)
    as one JSON line to ``<dir>/<worker>.jsonl``; docs/research/test-time.md is made from it."""
    import os

    out = os.environ.get("LABRIG_TEST_TIMES")
    if not out:
        yield
        return
    import json
    import time

    wall0, cpu0 = time.perf_counter(), _cpu_seconds()
    yield
    row = {"test": item.nodeid, "wall_s": time.perf_counter() - wall0,
           "cpu_s": _cpu_seconds() - cpu0, "failed": item.stash.get(_FAILED, False)}
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, f"{worker}.jsonl"), "a") as f:
        f.write(json.dumps(row) + "\n")


@pytest.fixture(scope="module")
def fits(tmp_path_factory):
    """``fits[name]``: (archive path, truth, run names, result) of a truth of
    tests/fit_truths.py, fitted once per session (tests/fit_shared.py)."""
    from fit_shared import Fits

    return Fits(tmp_path_factory)
