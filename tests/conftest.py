"""Fixtures shared by several test modules, and the session's SIGINT disposition."""

from __future__ import annotations

import signal

import pytest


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
