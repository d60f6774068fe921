"""Model fitting: the archive's fits group, identifiability from the amplitude curve alone,
the fit's failure verdicts, bad input and the ``labrig fit`` command (the truths' fits:
tests/fit_shared.py)."""

import json
import logging
import math

import numpy as np
import pytest

from labrig import store
from labrig.cli import main
from labrig.fit import FitFailedError, FitOptions, FitResult, fit_archive, load_fit_data, \
    write_fit_result
from labrig.fit.verdicts import POOR_FIT_P, chi2_low_note, fit_failures, misfit_reason
from labrig.fit.synthetic import SyntheticCampaign, write_synthetic_campaign
from labrig.physics import longitudinal
from labrig.physics.kinematics import StackDrive

from fit_shared import NOMINAL, PAPER, check_recovery


def test_fit_written_to_archive_with_runs_and_model_version(fits):
    path, _, runs, result = fits["stiff"]
    with store.open(path) as archive:
        stored = archive.fits()
    assert [f["name"] for f in stored] == [result.info["fit_name"]]
    f = stored[0]
    assert f["runs_used"] == runs == result.runs_used
    assert "time-domain" in f["model_version"] and "labrig" in f["model_version"]
    assert f["result"]["values"]["k3_n_per_m"] == pytest.approx(result.values["k3_n_per_m"])
    assert set(f["result"]["residuals"]) == set(runs)
    # plain JSON (no NaN / inf)
    json.dumps(result.to_dict(), allow_nan=False)


def test_residuals_per_run_and_left_out_points(fits):
    _, truth, runs, result = fits["stiff"]
    amp, pre, mech = (result.residuals[r] for r in runs)
    assert len(amp) == 30 and len(pre) == 24 and len(mech) == 12
    df = longitudinal.contact_force_amplitude_n(truth, StackDrive.symmetric(2500, 100, 50))
    below = [row for row in pre if row["preload_n"] < 0.9 * df]
    assert below  # the campaign has points in contact loss (separated contact)
    for row in pre:
        # every point counts, contact loss included; the model's own unsteadiness over the
        # point's window is part of its error
        assert row["used"] and row["reason"] == ""
        assert row["model_unsteadiness_m_s"] >= 0.0
    used = [r for rows in result.residuals.values() for r in rows if r.get("used")]
    assert len(used) == result.n_data
    assert all(r["sigma"] > 0 and math.isfinite(r["normalized"]) for r in used)
    # the effective sigma of a velocity point includes the preload reading's error
    v = [r for r in pre if r["used"] and r["preload_n"] < 7]
    assert all(r["sigma"] > 3e-5 for r in v)


@pytest.fixture(scope="module")
def amp_archive(tmp_path_factory):
    path = tmp_path_factory.mktemp("amp") / "amp.h5"
    write_synthetic_campaign(path, PAPER, SyntheticCampaign(measure_cycles=40), seed=2)
    return path


def test_amplitude_alone_gives_only_the_ratio(amp_archive):
    """Without velocity data only F_a / k3 is measured (foot mode far above the band): the foot
    gain is identified, k3 and the force gain are not (notes section 8)."""
    result = fit_archive(amp_archive, runs=["run-0001"])
    assert result.parameters["foot_gain_m_per_v"].identified
    assert check_recovery(result, ("foot_gain_m_per_v",)) == 1
    for name in ("k3_n_per_m", "force_gain_n_per_v", "mu", "gamma"):
        assert not result.parameters[name].identified, name
    assert result.info["n_velocity_used"] == 0


def test_not_identified_is_logged(amp_archive, caplog):
    with caplog.at_level(logging.WARNING, logger="labrig.fit"):
        result = fit_archive(amp_archive, runs=["run-0001"])
    logged = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(m.startswith("k3_n_per_m") and "not identified" in m for m in logged)
    verdicts = [w for w in result.warnings if " is not identified" in w]
    assert verdicts and set(verdicts) <= set(logged)
    assert any("no velocity data" in w for w in result.warnings)


def test_poor_fit_exits_non_zero_and_allow_poor_keeps_it(amp_archive, capsys):
    """The 'paper' motor's amplitude curve fitted with the 'table1' motor's known parameters
    (its foot mode at 2.85 kHz lies inside the band): chi2 far above its degrees of freedom."""
    with pytest.raises(FitFailedError, match="reduced chi2 .* far above 1") as info:
        fit_archive(amp_archive, runs=["run-0001"], motor="table1", write=True)
    assert info.value.result.failed and info.value.result.reduced_chi2 > 10
    # a chi-squared that rejects the model identifies nothing, whatever the errors say
    fitted = [p for p in info.value.result.parameters.values() if p.role == "fitted"]
    assert fitted and not any(p.identified for p in fitted)
    assert all("the model does not describe the data" in p.verdict for p in fitted)
    with store.open(amp_archive) as a:
        n_before = len(a.fits())
    args = ["fit", str(amp_archive), "--runs", "run-0001", "--motor", "table1"]
    assert main(args) == 3
    captured = capsys.readouterr()
    assert "labrig: error: fit failed: reduced chi2" in captured.err
    assert "--allow-poor" in captured.err
    assert "reduced chi2" in captured.out                     # the table is still shown
    with store.open(amp_archive) as a:
        assert len(a.fits()) == n_before                      # nothing stored
    assert main(args + ["--allow-poor", "--name", "poor"]) == 0
    with store.open(amp_archive) as a:
        stored = {f["name"]: f for f in a.fits()}
    assert stored["poor"]["result"]["failures"]
    assert any(w.startswith("fit failed") for w in stored["poor"]["result"]["warnings"])


def test_misfit_reason_at_the_two_sided_threshold():
    """No parameter is identified exactly where the chi-squared failure starts: above the
    chi-squared distribution's upper 0.05 % point for the degrees of freedom, not below it."""
    from scipy.stats import chi2

    edge = chi2.isf(POOR_FIT_P / 2, 60)  # 60 dof: about 107.6
    assert misfit_reason(edge * 0.99, 60) == ""
    assert "the model does not describe the data" in misfit_reason(edge * 1.01, 60)
    assert fit_failures(edge * 1.01, 60, 64, 4, 66, 2) and not fit_failures(edge * 0.99, 60,
                                                                             64, 4, 66, 2)
    assert misfit_reason(10.0, 60) == "" and misfit_reason(5.0, 0) == ""  # low chi2, no dof


def test_fit_failures_reasons():
    assert fit_failures(3.0, 0, 4, 4, 4, 0)[0].startswith("4 data points for 4 parameters")
    assert fit_failures(60.0, 60, 64, 4, 66, 2) == []
    # chi2 far below 1 is a warning (the stated errors are too large), not a failure
    assert fit_failures(10.0, 60, 64, 4, 66, 2) == []
    assert "overstated" in chi2_low_note(10.0, 60) and chi2_low_note(60.0, 60) == ""
    assert "far above 1" in fit_failures(200.0, 60, 64, 4, 66, 2)[0]
    assert "40 of 66 points left out" in fit_failures(20.0, 22, 26, 4, 66, 40)[0]
    assert "contact loss" not in fit_failures(20.0, 22, 26, 4, 66, 40)[0]
    hinted = fit_failures(20.0, 22, 26, 4, 66, 40, n_contact_loss=22)[0]
    assert "40 of 66 points left out" in hinted and "22 velocity points are in contact loss" in hinted
    assert "--contact-margin" in hinted and "without it" in hinted


def test_large_fit_stored_with_arrays_as_datasets(fits, tmp_path):
    """A 210-point campaign's fit: residuals, correlations and covariance go in datasets (the
    JSON attribute alone was 95 kB against the 60 kB limit)."""
    import h5py

    path, _, runs, result = fits["stiff"]
    big = dict(result.residuals)
    rows = [dict(r) for run in runs for r in result.residuals[run]]
    big[runs[0]] = rows * 4                                   # 4 x 66 = 264 points
    large = FitResult(**{**{f: getattr(result, f) for f in result.__dataclass_fields__},
                         "residuals": big})
    name = write_fit_result(path, large, name="large")
    with store.open(path) as a:
        stored = {f["name"]: f for f in a.fits()}["large"]["result"]
    assert len(stored["residuals"][runs[0]]) == 264
    assert stored["residuals"][runs[0]][:len(rows)] == json.loads(json.dumps(
        result.to_dict()["residuals"][runs[0]] + result.to_dict()["residuals"][runs[1]]
        + result.to_dict()["residuals"][runs[2]]))
    assert np.allclose(stored["correlation"], result.correlation, equal_nan=True)
    assert stored["covariance"].shape == (len(result.names),) * 2
    with h5py.File(path, "r") as f:
        g = f["fits"][name]
        assert g["correlation"].attrs["unit"] == "1"
        assert g[f"residuals/{runs[1]}/preload_n"].attrs["unit"] == "N"
        assert g[f"residuals/{runs[1]}/data"].attrs["unit"] == "m/s"
        assert g[f"residuals/{runs[0]}/data"].attrs["unit"] == "m"
        assert len(g.attrs["result"]) < 60_000


# ---- bad input -------------------------------------------------------------------------------
def _archive_with(tmp_path, runs):
    path = tmp_path / "bad.h5"
    with store.open(path, "a") as a:
        for protocol, status, columns in runs:
            w = a.new_run(protocol, {"frequency_hz": 2500.0, "vpp_v": 100.0, "offset_v": 50.0},
                          mode="sim", columns=columns)
            w.add_point({c: 1.0 for c in columns})
            w.finish(status)
    return path


def test_file_without_suitable_runs(tmp_path):
    path = _archive_with(tmp_path, [("step_resolution", "complete", {"cycles": "1"}),
                                    ("preload", "aborted", {"preload_n": "N",
                                                            "velocity_m_s": "m/s"})])
    with pytest.raises(ValueError, match="no complete run"):
        fit_archive(path)


def test_named_aborted_run_rejected(tmp_path):
    path = _archive_with(tmp_path, [("preload", "aborted", {"preload_n": "N",
                                                            "velocity_m_s": "m/s"})])
    with pytest.raises(ValueError, match=r"run-0001 has status 'aborted'"):
        fit_archive(path, runs=["run-0001"])


def test_named_run_of_another_protocol_rejected(tmp_path):
    path = _archive_with(tmp_path, [("step_resolution", "complete", {"cycles": "1"})])
    with pytest.raises(ValueError, match=r"run-0001 has protocol 'step_resolution'"):
        fit_archive(path, runs=["run-0001"])


def test_unknown_run_name_rejected(tmp_path):
    path = _archive_with(tmp_path, [("step_resolution", "complete", {"cycles": "1"})])
    with pytest.raises(ValueError, match="no run 'run-0009'"):
        fit_archive(path, runs=["run-0009"])


def test_cli_bad_input_exit_code_2(tmp_path, capsys):
    path = _archive_with(tmp_path, [("step_resolution", "complete", {"cycles": "1"})])
    assert main(["fit", str(path)]) == 2
    err = capsys.readouterr().err
    assert "no complete run" in err
    assert main(["fit", str(tmp_path / "missing.h5")]) == 2
    assert main(["fit", str(path), "--runs", "run-0001"]) == 2
    assert "protocol 'step_resolution'" in capsys.readouterr().err


def test_fit_options_validated():
    with pytest.raises(ValueError, match="FitOptions.measure_cycles"):
        FitOptions(measure_cycles=0)
    with pytest.raises(ValueError, match="FitOptions.viscous"):
        FitOptions(viscous="maybe")
    with pytest.raises(ValueError, match="FitOptions.fixed"):
        FitOptions(fixed=("k4",))


# ---- command line ----------------------------------------------------------------------------
def test_cli_table_and_json(fits, capsys):
    path, _, _, first = fits["soft-slippery"]
    assert main(["fit", str(path), "--motor", NOMINAL, "--json", "--name", "again"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["names"] == first.names
    assert data["parameters"]["viscous_n_s_per_m"]["identified"] is False
    assert data["values"]["mu"] == pytest.approx(first.values["mu"], rel=1e-6)
    with store.open(path) as a:
        assert "again" in [f["name"] for f in a.fits()]
    assert main(["fit", str(path), "--motor", NOMINAL, "--no-write"]) == 0
    out = capsys.readouterr().out
    for word in ("k3_n_per_m", "NOT identified", "truth", "reduced chi2", "dev/σ"):
        assert word in out
    with store.open(path) as a:
        assert len(a.fits()) == 2          # --no-write stored nothing


def test_the_secant_check_holds_a_singular_coordinate(amp_archive):
    """The amplitude points say nothing on mu (the foot's linear response has no friction):
    freed beside k3 and the foot gain, mu is a singular direction, its covariances NaN
    (statistics.covariance). The secant check moves k3 and the foot gain with mu held
    instead of evaluating the model at a NaN mu (lhs-05 of the recovery bench crashed there:
    'MotorParams.gamma = nan')."""
    from labrig.fit.model import Parametrisation, SimSettings, VelocityGroups
    from labrig.fit.problem import Problem
    from labrig.fit.statistics import secant_widened, statistics

    with store.open(amp_archive) as a:
        data = load_fit_data(a, runs=["run-0001"], motor="paper")
    assert len(data.velocity) == 0 and len(data.amplitude) > 0
    par = Parametrisation.at(data.motor, 2500.0)
    names = list(par.names)
    free = np.isin(names, ["k3_n_per_m", "foot_gain_m_per_v", "mu"])
    u = par.u_of(par.start)
    groups = VelocityGroups(data.velocity)
    problem = Problem(par, data, groups, np.arange(len(data.amplitude)), np.zeros(0, int), u,
                      np.flatnonzero(free), SimSettings((), 40, data.steps_per_cycle))
    x = problem.x0
    st = statistics(par, problem, x, free)
    i_mu = list(np.flatnonzero(free)).index(names.index("mu"))
    cov = st["cov_cond"][np.ix_(np.flatnonzero(free), np.flatnonzero(free))]
    assert np.isinf(cov[i_mu, i_mu]) and np.isnan(cov[0, i_mu])  # mu: singular
    out, factors = secant_widened(problem, x, free, st)
    assert np.all(np.isfinite(factors)) and np.all(factors >= 1.0)
    assert np.isinf(out["cov_cond"][names.index("mu"), names.index("mu")])
