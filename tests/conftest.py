"""Fixtures shared by several test modules."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def cluster():
    """A real ``dask.distributed`` LocalCluster of two worker processes on 127.0.0.1 (one per
    test module that asks for it)."""
    from labrig.sweep.run import local_cluster

    c = local_cluster(2, dashboard=False)
    yield c
    c.close()
