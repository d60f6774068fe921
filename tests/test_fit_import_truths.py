"""Known motors recovered through ``labrig import``: a simulated campaign's points written out
as a lab writes its files (German-locale CSV: ';', decimal commas, a units row, a comment
line; in mm/s, um and N), imported with the README's options and fitted from the nominal
``paper`` motor through the command line. One truth has 3 % velocity scatter on top of the
encoder's. Each parameter is within 2 sigma of its truth or called not identified, and none is
called identified more than 3 sigma from it."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from labrig import store
from labrig.fit.synthetic import SyntheticCampaign, write_synthetic_campaign
from labrig.physics import longitudinal
from labrig.physics.kinematics import StackDrive
from labrig.physics.params import load_motor

PAPER = load_motor("paper")


def _labrig(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "labrig", *args], capture_output=True,
                          text=True, timeout=1200)


def _german(x: float, digits: int = 5) -> str:
    return f"{x:.{digits}g}".replace(".", ",")


def _write_csv(path, header: list[str], units: list[str], rows: list[list[float]]) -> None:
    lines = ["# Messung vom 12.12.2026, Prüfstand 2", ";".join(header),
             ";".join(f"[{u}]" for u in units)]
    lines += [";".join(_german(v) for v in row) for row in rows]
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode("cp1252"))


def _lab_files(tmp_path, truth, rel_scatter: float, seed: int):
    """Simulate the campaign, then write its three runs as lab CSV files (velocities in mm/s
    with ``rel_scatter`` of extra relative scatter, stated in the sigma column)."""
    df = longitudinal.contact_force_amplitude_n(truth, StackDrive.symmetric(2500, 100, 50))
    spec = SyntheticCampaign(mechanical_preload_n=round(1.2 * df, 1), measure_cycles=100,
                             preload_targets_n=(2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0))
    sim = tmp_path / "sim.h5"
    names = write_synthetic_campaign(sim, truth, spec, seed=seed)
    rng = np.random.default_rng(seed + 100)
    with store.open(sim, "r") as archive:
        amp, pre, mech = (archive.run(n).points for n in names)
        mech_preload = float(mech["preload_n"].iloc[0])
        amp_preload = float(amp["preload_n"].iloc[0])

    def noisy(v, s):
        extra = rel_scatter * np.abs(v)
        return v + rng.normal(0.0, 1.0, v.size) * extra, np.hypot(s, extra)

    _write_csv(tmp_path / "amplitude.csv", ["f", "A", "dA"], ["kHz", "um", "um"],
               [[f / 1e3, a * 1e6, s * 1e6] for f, a, s in
                zip(amp["frequency_hz"], amp["amplitude_m"], amp["amplitude_sigma_m"])])
    v, s = noisy(pre["velocity_m_s"].to_numpy(), pre["velocity_sigma_m_s"].to_numpy())
    _write_csv(tmp_path / "preload.csv", ["F_soll", "F0", "Richtung", "v", "dv"],
               ["N", "N", "-", "mm/s", "mm/s"],
               [[a, b, c, d * 1e3, e * 1e3] for a, b, c, d, e in
                zip(pre["preload_target_n"], pre["preload_n"], pre["direction"], v, s)])
    v, s = noisy(mech["velocity_m_s"].to_numpy(), mech["velocity_sigma_m_s"].to_numpy())
    _write_csv(tmp_path / "load.csv", ["FL_soll", "FL", "v", "dv"], ["N", "N", "mm/s", "mm/s"],
               [[t, a, b * 1e3, c * 1e3] for t, a, b, c in
                zip(mech["load_target_n"], mech["load_n"], v, s)])
    return amp_preload, mech_preload


@pytest.mark.timeout(1200)
@pytest.mark.parametrize("name, changes, rel_scatter", [
    ("soft-slippery", dict(k3_n_per_m=3e8, mu=0.15, gamma=2.5, force_gain_n_per_v=0.085), 0.0),
    ("stiff-scatter", dict(k3_n_per_m=3e9, mu=0.22, gamma=2.4, force_gain_n_per_v=0.070), 0.03),
])
def test_a_known_motor_is_recovered_through_labrig_import(tmp_path, name, changes, rel_scatter):
    truth = PAPER.replace(**changes)
    amp_preload, mech_preload = _lab_files(tmp_path, truth, rel_scatter, seed=21)
    lab = tmp_path / "lab.h5"
    common = ["--out", str(lab), "--set", "vpp_v=100", "--set", "offset_v=50",
              "--set", "load_cell_resolution_n=0.1", "--set", "load_cell_noise_n=0.03"]
    drive = ["--set", "frequency_hz=2.5 kHz"]
    for args in (
            ["amplitude.csv", "--kind", "amplitude_frequency", "--map", "f=frequency_hz",
             "--map", "A=amplitude_m", "--map", "dA=amplitude_sigma_m", "--set",
             f"preload_n={amp_preload}"],
            ["preload.csv", "--kind", "preload", "--map", "F_soll=preload_target_n", "--map",
             "F0=preload_n", "--map", "Richtung=direction", "--map", "v=velocity_m_s",
             "--map", "dv=velocity_sigma_m_s", *drive],
            ["load.csv", "--kind", "mechanical", "--map", "FL_soll=load_target_n",
             "--map", "FL=load_n", "--map",
             "v=velocity_m_s", "--map", "dv=velocity_sigma_m_s", "--set",
             f"preload_n={mech_preload}", *drive]):
        done = _labrig("import", str(tmp_path / args[0]), *args[1:], *common)
        assert done.returncode == 0, done.stderr
        assert "separator ';' (detected), decimal ',' (detected)" in done.stdout
    fit = _labrig("fit", str(lab), "--motor", "paper", "--json", "--allow-poor",
                  "--progress", "none")
    assert fit.returncode == 0, fit.stderr
    result = json.loads(fit.stdout)
    assert result["info"]["start"]["k3_n_per_m"] == PAPER.k3_n_per_m  # never the truth
    assert len(result["runs_used"]) == 3
    for pname in ("k3_n_per_m", "mu"):
        p = result["parameters"][pname]
        true = getattr(truth, pname)
        dev = abs(p["value"] - true) / p["std_error"] if p["std_error"] else np.inf
        if p["identified"]:
            assert dev <= 2.0, (name, pname, p["value"], true, p["std_error"])
        else:
            assert "not identified" in p["verdict"]
