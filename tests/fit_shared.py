"""The fits of tests/fit_truths.py's truths shared by the fit test modules (test_fit.py,
test_fit_paths.py, test_fit_archive.py), and the checks they have in common.

Each truth's synthetic campaign (seed 5) is simulated and fitted from the nominal motor once per
test session: by whichever pytest-xdist worker needs it first, while the others wait on its
lock and load the stored result. Each module works on its own copy of the archive, so one
module's fits written to it are not another's."""

from __future__ import annotations

import fcntl
import os
import pickle
import shutil
from pathlib import Path

from labrig.fit import fit_archive
from labrig.fit.synthetic import SyntheticCampaign, write_synthetic_campaign
from labrig.physics import longitudinal
from labrig.physics.kinematics import StackDrive
from labrig.physics.params import load_motor

from fit_truths import TRUTHS

PAPER = load_motor("paper")
NOMINAL = "paper"
CHECKED = ("k3_n_per_m", "mu", "gamma", "force_gain_n_per_v", "foot_gain_m_per_v")


def campaign_spec(truth, **kw):
    """The typical campaign; the mechanical run 20 % above the truth's contact-force amplitude
    (as a lab places it from its preload curve), 100-cycle (40 ms) velocity windows."""
    df = longitudinal.contact_force_amplitude_n(truth, StackDrive.symmetric(2500, 100, 50))
    return SyntheticCampaign(mechanical_preload_n=round(1.2 * df, 1), measure_cycles=100, **kw)


def check_recovery(result, names=CHECKED):
    """Each identified parameter within 2 standard errors and 10 % of the truth; returns how
    many were identified."""
    checked = 0
    for name in names:
        p = result.parameters[name]
        assert p.truth is not None, name
        if not p.identified:
            continue
        checked += 1
        assert abs(p.value - p.truth) < 2.0 * p.std_error, (name, p.value, p.truth, p.std_error)
        assert abs(p.value - p.truth) < 0.10 * abs(p.truth), (name, p.value, p.truth)
    return checked


def _session_dir(tmp_path_factory) -> Path:
    """A directory of the whole test session: under xdist each worker's base temporary
    directory is ``<session>/popen-gwN``."""
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    d = root / "truth-fits"
    d.mkdir(exist_ok=True)
    return d


def _fitted(name, tmp_path_factory) -> tuple[Path, Path]:
    """The session's archive of truth ``name`` with its fit written, and the pickled
    (run names, result); computed here unless another process already did."""
    d = _session_dir(tmp_path_factory)
    archive, done = d / f"{name}.h5", d / f"{name}.pickle"
    with open(d / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)           # released on close, or if the process dies
        if not done.exists():
            archive.unlink(missing_ok=True)        # left by a process killed mid-fit
            truth = PAPER.replace(**TRUTHS[name])
            runs = write_synthetic_campaign(archive, truth, campaign_spec(truth), seed=5)
            result = fit_archive(archive, motor=NOMINAL, write=True)
            part = done.with_suffix(".part")
            part.write_bytes(pickle.dumps((runs, result)))
            part.replace(done)
    return archive, done


class Fits:
    """``fits[name]``: (archive path, truth, run names, result) of truth ``name``, fitted on
    first use in the session; the archive is this module's copy (made on its first use)."""

    def __init__(self, tmp_path_factory):
        self.factory = tmp_path_factory
        self._got: dict = {}

    def __getitem__(self, name):
        if name not in self._got:
            archive, done = _fitted(name, self.factory)
            runs, result = pickle.loads(done.read_bytes())
            copy = self.factory.mktemp("fit") / archive.name
            shutil.copyfile(archive, copy)
            self._got[name] = (copy, PAPER.replace(**TRUTHS[name]), runs, result)
        return self._got[name]

    def items(self):
        return [(n, self[n]) for n in TRUTHS]
