"""Design-space sweeps: maps of no-load speed, stall force, power, efficiency, ... over motor,
drive and preload, computed on Dask (``docs/sweeps.md``).

>>> from labrig import sweep
>>> spec = sweep.load_spec("data/sweeps/example.toml")            # doctest: +SKIP
>>> sweep.run_sweep(spec, "maps.h5")                               # doctest: +SKIP
>>> ds = sweep.open_dataset("maps.h5", "example")                  # doctest: +SKIP
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any

from labrig.sweep.spec import OUTPUTS, SweepSpec, load_spec, parse_spec
from labrig.sweep.task import evaluate_chunk

if TYPE_CHECKING:
    import xarray as xr

    from labrig.store.sweeps import SweepData
    from labrig.sweep.execute import SweepResult

__all__ = ["SweepSpec", "load_spec", "parse_spec", "OUTPUTS", "evaluate_chunk", "run_sweep",
           "read", "open_dataset", "names"]


def run_sweep(*args: Any, **kwargs: Any) -> SweepResult:
    """See :func:`labrig.sweep.execute.run_sweep` (imports Dask only when called)."""
    from labrig.sweep.execute import run_sweep as _run

    return _run(*args, **kwargs)


def names(path: str | os.PathLike[str]) -> list[str]:
    """Names of the sweeps in the archive at ``path``."""
    from labrig import store
    from labrig.store.sweeps import sweep_names

    with store.open(path, "r") as a:
        return sweep_names(a.h5)


def read(path: str | os.PathLike[str], name: str) -> SweepData:
    """``sweeps/<name>`` as plain data (see :func:`labrig.store.sweeps.read_sweep`)."""
    from labrig import store
    from labrig.store.sweeps import read_sweep

    with store.open(path, "r") as a:
        return read_sweep(a.h5, name)


def open_dataset(path: str | os.PathLike[str], name: str | None = None) -> xr.Dataset:
    """``sweeps/<name>`` as an ``xarray.Dataset`` (the only sweep when ``name`` is None).

    Grid sweeps: one dimension per input (its values as coordinate), outputs on the grid.
    Latin hypercube: dimension ``variant``, the inputs as coordinates along it. Every variable
    has ``attrs["units"]``; not yet computed variants are NaN (``chunk_done`` says which)."""
    from labrig import store
    from labrig.store.xr import sweep_to_xarray

    if name is None:
        found = names(path)
        if len(found) != 1:
            raise ValueError(f"{os.fspath(path)} holds sweeps {found}: name one")
        name = found[0]
    with store.open(path, "r") as a:
        return sweep_to_xarray(a.h5, name)
