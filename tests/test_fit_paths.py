"""Model fitting from data of other paths than the fit's own forward model: finer time steps
and a mover starting at rest, the full simulated bench through the real protocols, and a lab's
CSV files through ``labrig import``."""

import json

import pytest

from labrig import store
from labrig.cli import main
from labrig.fit import fit_archive
from labrig.fit.synthetic import write_synthetic_campaign

from fit_shared import CHECKED, NOMINAL, PAPER, campaign_spec, check_recovery
from fit_truths import TRUTHS


def _motor_file(path, motor, **changes):
    """A motor TOML file: ``motor`` with ``changes``."""
    lines = [f"{k} = {float(v)!r}" for k, v in motor.replace(**changes).to_dict().items()
             if isinstance(v, (int, float)) and not isinstance(v, bool)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_different_path_finer_steps_mover_from_rest(tmp_path):
    """Data from another route: foot amplitude by a sine fit to a time-domain trace, velocities
    from a mover starting at rest with twice as fine time steps and 400 settling cycles."""
    truth = PAPER.replace(**TRUTHS["stiff"])
    path = tmp_path / "reference.h5"
    write_synthetic_campaign(path, truth, campaign_spec(truth, path="reference"), seed=5)
    result = fit_archive(path, motor=NOMINAL)
    assert result.parameters["k3_n_per_m"].identified
    # every checked parameter identified within 2 sigma, or not identified because a term the
    # ladder left out, freed as well, would leave it undetermined (the verdict says which)
    n = check_recovery(result)
    missing = [p for p in CHECKED if not result.parameters[p].identified]
    assert n + len(missing) == len(CHECKED) and n >= len(CHECKED) - 1
    assert all("free as well" in result.parameters[p].verdict for p in missing), missing
    assert not result.parameters["viscous_n_s_per_m"].identified


def test_full_simulated_bench_campaign(tmp_path):
    """Data through the real protocols, drivers and emulators on the simulated bench."""
    from labrig import campaign

    path = tmp_path / "campaign.h5"
    res = campaign.run_campaign(None, sim=True, out=path, seed=3, progress=False, fit=False,
                                report=False)
    assert all(r.status == "complete" for r in res.runs)
    with store.open(path) as a:
        truth = a.runs[0].motor_truth
    # the nominal motor: the simulated one with the fitted parameters off (never the truth)
    nominal = _motor_file(tmp_path / "nominal.toml", PAPER.replace(
        **{k: v for k, v in truth.items() if k in PAPER.to_dict()}),
        k3_n_per_m=1.2e9, mu=0.25, gamma=2.5, force_gain_n_per_v=0.065)
    result = fit_archive(path, motor=str(nominal))
    assert result.info["start"]["mu"] == 0.25 != result.parameters["mu"].truth
    with store.open(path) as a:
        assert {a.run(r).protocol for r in result.runs_used} == {
            "amplitude_frequency", "preload", "mechanical"}
    physical = ("k3_n_per_m", "mu", "gamma", "force_gain_n_per_v")
    # the emulated vibrometer reads the amplitude ~1 % low (below), which reaches k3 through
    # the k3-force gain lock: judged by the criterion, identified within 3 sigma
    for name in physical:
        p = result.parameters[name]
        assert p.identified, (name, p.verdict)
        assert abs(p.value - p.truth) < 3.0 * p.std_error, (name, p.value, p.truth, p.std_error)
        assert abs(p.value - p.truth) < 0.10 * abs(p.truth), (name, p.value, p.truth)
    # the emulated vibrometer path reads the amplitude ~1 % low at 5 kHz against the linear
    # two-mass model (an instrument effect the fit does not model): with a 0.1 % statistical
    # error the foot gain is off by a few sigma, but well within 1 %
    foot = result.parameters["foot_gain_m_per_v"]
    assert foot.value == pytest.approx(foot.truth, rel=0.01)
    assert not result.parameters["viscous_n_s_per_m"].identified


@pytest.mark.parametrize("name", ["issue-case", "stiff"])
def test_import_path_recovers_with_the_same_eps_verdict(fits, name, tmp_path, capsys):
    """Export to CSV, rewrite the files as a lab would (own column names, kHz, um, nm, mm/s,
    mN, conditions left out), `labrig import`, `labrig fit --motor paper`: k3 and mu recovered
    as by the direct fit, the eps_c verdict unchanged."""
    import pandas as pd

    path, truth, runs, direct = fits[name]
    assert main(["export", str(path), "--csv", str(tmp_path / "csv")]) == 0
    amp, pre, mech = (pd.read_csv(tmp_path / "csv" / f"{r}.csv") for r in runs)
    lab = tmp_path / "lab"
    lab.mkdir()
    pd.DataFrame({"f [kHz]": amp.frequency_hz / 1e3, "A [um]": amp.amplitude_m * 1e6,
                  "dA [nm]": amp.amplitude_sigma_m * 1e9}).to_csv(lab / "amp.csv", index=False)
    pd.DataFrame({"F0 set": pre.preload_target_n, "F0 [N]": pre.preload_n,
                  "dir": pre.direction.astype(int), "v [mm/s]": pre.velocity_m_s * 1e3,
                  "dv [mm/s]": pre.velocity_sigma_m_s * 1e3}).to_csv(lab / "pre.csv",
                                                                      index=False)
    pd.DataFrame({"W set": mech.load_target_n, "F [mN]": mech.load_n * 1e3,
                  "dF [mN]": mech.load_sigma_n * 1e3, "v [mm/s]": mech.velocity_m_s * 1e3,
                  "dv [mm/s]": mech.velocity_sigma_m_s * 1e3}).to_csv(lab / "mech.csv",
                                                                       index=False)
    out = tmp_path / "lab.h5"
    drive = ["--set", "vpp_v=100", "--set", "offset_v=50 V", "--set",
             "load_cell_resolution_n=0.1", "--set", "load_cell_noise_n=30 mN"]
    assert main(["import", str(lab / "amp.csv"), "--kind", "amplitude_frequency", "--out",
                 str(out), "--map", "f=frequency_hz", "--map", "A=amplitude_m", "--map",
                 "dA=amplitude_sigma_m", "--set", f"preload_n={amp.preload_n[0]}", *drive]) == 0
    assert main(["import", str(lab / "pre.csv"), "--kind", "preload", "--out", str(out),
                 "--map", "F0 set=preload_target_n", "--map", "F0=preload_n", "--map",
                 "dir=direction", "--map", "v=velocity_m_s", "--map", "dv=velocity_sigma_m_s",
                 "--set", "frequency_hz=2.5 kHz", *drive]) == 0
    assert main(["import", str(lab / "mech.csv"), "--kind", "mechanical", "--out", str(out),
                 "--map", "W set=load_target_n", "--map", "F=load_n", "--map", "dF=load_sigma_n",
                 "--map", "v=velocity_m_s", "--map", "dv=velocity_sigma_m_s", "--set",
                 "frequency_hz=2.5 kHz", "--set", f"preload_n={mech.preload_n[0]}",
                 *drive]) == 0
    capsys.readouterr()
    assert main(["fit", str(out), "--motor", NOMINAL, "--json", "--no-write"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["info"]["start"]["k3_n_per_m"] == PAPER.k3_n_per_m
    for n in ("k3_n_per_m", "mu"):
        p, d = result["parameters"][n], direct.parameters[n]
        true = getattr(truth, n)
        assert p["truth"] is None                     # imported: no simulation truth stored
        assert abs(p["value"] - true) < 2 * p["std_error"], (n, p["value"], true)
        if p["identified"]:
            assert abs(p["value"] - true) < 0.1 * true, (n, p["value"], true)
        assert p["identified"] == d.identified
        assert p["value"] == pytest.approx(d.value, rel=0.02)
    eps = result["parameters"]["viscous_n_s_per_m"]
    assert eps["identified"] is direct.parameters["viscous_n_s_per_m"].identified is False
