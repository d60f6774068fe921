"""Model fitting: the motor model fitted to an archive's runs (docs/physics.md §8).

>>> from labrig.fit import fit_archive
>>> result = fit_archive("campaign.h5")          # doctest: +SKIP
>>> print(result.format_table())                  # doctest: +SKIP

Identifies the contact stiffness ``k3``, the friction coefficient ``mu`` and the viscous
coefficient ``eps_c`` with two nuisances, the force amplitude (through the foot amplitude gain)
and the lateral flexure factor ``gamma``; every other motor parameter is known (a motor preset).
See :mod:`labrig.fit.procedure` for the procedure and :mod:`labrig.fit.model` for the models.
"""

from __future__ import annotations

import os
from typing import Any

from labrig.fit import progress as fit_progress
from labrig.fit.data import FitData, LoadCellSpec, load_fit_data
from labrig.fit.procedure import MODEL_VERSION, FitOptions, fit_data
from labrig.fit.progress import FitProgress
from labrig.fit.result import FitResult, ParameterEstimate

__all__ = ["fit_archive", "fit_data", "FitFailedError", "load_fit_data", "write_fit_result", "FitData",
           "FitOptions", "FitResult", "ParameterEstimate", "LoadCellSpec", "MODEL_VERSION",
           "FitProgress"]


def write_fit_result(path: str | os.PathLike[str], result: FitResult, name: str | None = None
                     ) -> str:
    """Store ``result`` in the archive's ``fits`` group (``fit-0001``, ... unless ``name``),
    naming the runs used and the model version. Returns the fit's name."""
    from labrig import store

    with store.open(path, "a") as archive:
        if name is None:
            taken = {f["name"] for f in archive.fits()}
            k = 1
            while f"fit-{k:04d}" in taken:
                k += 1
            name = f"fit-{k:04d}"
        stored, array_attrs = result.to_store()
        archive.write_fit(name, stored, list(result.runs_used), result.model_version,
                          array_attrs=array_attrs)
    return name


class FitFailedError(RuntimeError):
    """The fit failed (``result.failures`` says why); ``result`` is the failed fit, not stored
    unless ``allow_poor``."""

    def __init__(self, result: FitResult):
        self.result = result
        super().__init__("fit failed: " + "; ".join(result.failures))


def fit_archive(path: str | os.PathLike[str], runs: list[str] | None = None,
                motor: str | None = None, *, options: FitOptions | None = None,
                write: bool = False, name: str | None = None, allow_poor: bool = False,
                client: Any = None, progress: bool | str | FitProgress = True) -> FitResult:
    """Fit the runs of the archive at ``path``.

    ``runs``: run names (default every ``complete`` run of a protocol with a ``fit_role``);
    ``motor``: preset name or TOML path of the known motor (default the bench file's
    ``[bench] motor``, else ``paper``); ``write``: store the result in the archive
    (``fits/<name>``, default ``fit-NNNN``; the name is put in ``result.info["fit_name"]``).
    A failed fit (no degrees of freedom, most points left out, reduced chi-squared far from 1)
    raises :class:`FitFailedError` and is not stored, unless ``allow_poor`` (then it is
    returned, and stored with ``write``, with ``result.failures`` set). ``client``: a Dask
    client for the global search. ``progress``: the stages' display (:mod:`labrig.fit.progress`):
    True or ``"bar"`` (a tqdm bar with an ETA on a terminal or in a notebook, silent
    otherwise), ``"lines"`` (one line per stage on stderr), False or ``"none"``, or a
    :class:`~labrig.fit.progress.FitProgress`; the stages are logged on ``labrig.fit`` at INFO
    in any case. ``ValueError`` for a file without suitable runs, a named run that is not
    complete or of another protocol.
    """
    from labrig import store

    with store.open(path, "r") as archive:
        pass  # readable, an archive
    if write:  # before the fit's minutes, not after
        store.check_writable(path, "; labrig fit stores its result in the archive (--no-write "
                                   "fits without storing it)")
    fit_progress.progress_mode(progress)  # a bad value before anything is read
    with store.open(path, "r") as archive:
        data = load_fit_data(archive, runs=runs, motor=motor)
    with fit_progress.display(progress):  # bad input (above) shows no display
        fit_progress.plan(options or FitOptions())
        result = fit_data(data, options, client=client)
    if result.failed and not allow_poor:
        raise FitFailedError(result)
    if write:
        result.info["fit_name"] = write_fit_result(path, result, name)
    return result
