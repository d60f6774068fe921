"""Model fitting: recovery of known motors from noisy synthetic campaigns, identifiability and
the statistics, over the six truths of tests/fit_truths.py (their fits: tests/fit_shared.py).

The synthetic data (labrig.fit.synthetic) come from the physics: the two-mass amplitude model
with 2 % noise, time-domain steady velocities at the *true* preloads and loads with 0.03 mm/s
noise, load-cell readings with 0.1 N display resolution and 0.03 N noise, a 0.05 N preload
setting error. That is the fit's own forward model, so these tests check recovery under noise,
identifiability and the statistics; tests/test_fit_paths.py fits data from other paths,
tests/test_fit_archive.py the archive's fits group and the ``labrig fit`` command.
"""

import numpy as np
import pytest

from labrig.physics import longitudinal
from labrig.physics.kinematics import StackDrive

from fit_shared import NOMINAL, PAPER, check_recovery
from fit_truths import TRUTHS


@pytest.mark.parametrize("name", list(TRUTHS))
def test_recovered_from_the_nominal_motor(fits, name):
    _, truth, _, result = fits[name]
    # the fit started at the nominal motor, not at the truth
    assert result.info["start"]["k3_n_per_m"] == PAPER.k3_n_per_m != truth.k3_n_per_m
    assert result.info["start"]["mu"] == PAPER.mu
    assert result.motor_source == f"--motor {NOMINAL}"
    for n in ("k3_n_per_m", "mu"):
        p = result.parameters[n]
        assert p.truth == getattr(truth, n)
        # within 2 sigma always; within 10 % (and so precise and right) where identified
        assert abs(p.value - p.truth) < 2.0 * p.std_error, (n, p.value, p.truth, p.std_error)
    check_recovery(result)
    assert not result.failed


def test_most_truths_identify_k3_and_mu(fits):
    """k3 is identified for most truths; mu too, or it is not identified only because the
    campaign cannot tell it from a term the ladder left out (its error with that term free,
    e.g. the tangential stiffness, is over 5 %), and the verdict names the term."""
    both = [n for n, (_, _, _, r) in fits.items()
            if r.parameters["k3_n_per_m"].identified and (
                r.parameters["mu"].identified
                or "the data cannot tell them apart" in r.parameters["mu"].verdict)]
    assert len(both) >= 5, both
    assert "issue-case" in both


@pytest.mark.parametrize("name", list(TRUTHS))
def test_viscous_coefficient_reported_not_identified(fits, name):
    _, _, _, result = fits[name]
    eps = result.parameters["viscous_n_s_per_m"]
    assert not eps.identified
    assert eps.std_error > abs(eps.value)          # 1-sigma exceeds 0.001 N s/m
    assert "not identified" in eps.verdict
    assert any(w.startswith("viscous_n_s_per_m") for w in result.warnings)


@pytest.mark.parametrize("name", list(TRUTHS))
def test_chi_squared_consistent_with_the_noise(fits, name):
    _, _, _, result = fits[name]
    # ~60 degrees of freedom: chi2/dof outside [0.45, 1.8] has probability < 1e-3
    assert result.dof == result.n_data - result.n_free > 40
    assert 0.45 < result.reduced_chi2 < 1.8
    assert result.covariance_scaled == (result.reduced_chi2 > 1)


def test_global_stage_decides_contact_loss_from_the_parameters(fits):
    """At the nominal motor every preload of the issue case counts as contact open; the global
    stage moves k3 and the points come back."""
    _, truth, runs, result = fits["issue-case"]
    search = [q for q in result.info["passes"] if q["pass"] == "global search"]
    assert search and search[0]["best_cost"] < search[0]["nominal_cost"]
    pre = result.residuals[runs[1]]
    used = [r for r in pre if r["used"]]
    assert len(used) >= 16
    df = longitudinal.contact_force_amplitude_n(truth, StackDrive.symmetric(2500, 100, 50))
    assert all(r["used"] for r in pre if r["preload_n"] > 1.1 * df)
    # the model averages over the measured window (100 cycles here)
    assert {r["window_cycles"] for r in pre} == {100}


def test_force_amplitude_locked_to_k3_by_the_amplitude_curve(fits):
    # the amplitude curve fixes |A1| = g_F V |H1| ~ g_F V / k3 to ~0.4 %, the velocity data fix
    # dF = k3 |A1| to a few %: in (k3, g_F) the errors are locked together, in (k3, foot gain)
    # not (notes section 8 saw k3-F_a +0.999 from full-contact data; the contact-loss points
    # the fit now uses carry k3 beyond dF, so the lock is a little looser)
    _, _, _, result = fits["stiff"]
    assert result.correlation_of("k3_n_per_m", "force_gain_n_per_v") > 0.85
    assert abs(result.correlation_of("k3_n_per_m", "foot_gain_m_per_v")) < 0.5
    rel = {n: result.parameters[n].std_error / result.parameters[n].value
           for n in ("k3_n_per_m", "force_gain_n_per_v", "foot_gain_m_per_v")}
    # the stated errors include the widening by a held term (each one's error is the largest
    # with one left-out term free as well), which loosens the foot gain more than k3
    assert rel["foot_gain_m_per_v"] < rel["k3_n_per_m"]
    base = {n: result.parameters[n].std_error_all_free / result.parameters[n].value
            for n in ("k3_n_per_m", "force_gain_n_per_v")}
    assert base["force_gain_n_per_v"] == pytest.approx(base["k3_n_per_m"], rel=0.2)


def test_correlation_matrix_is_a_correlation_matrix(fits):
    _, _, _, result = fits["stiffer-grippy"]
    c = np.asarray(result.correlation, float)
    n = len(result.names)
    assert c.shape == (n, n)
    finite = np.isfinite(c)
    assert np.allclose(np.diag(c), 1.0)
    assert np.allclose(c[finite], c.T[finite])
    assert np.all(np.abs(c[finite]) <= 1.0 + 1e-9)
