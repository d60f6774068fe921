"""The hand-made lab data set in data/examples/ (German-locale CSV files written the way a lab
writes them, not by labrig): imported and fitted from the nominal ``paper`` motor in one go, as
the README's recipe does. The fit either describes the data (reduced chi2 inside the two-sided
0.1 % band) or says where it cannot (velocity residuals by run and preload or load range, the
region that misses most, and the terms the ladder tried), with exit status 3."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib import resources

import pytest
from scipy.stats import chi2 as chi2_dist

EXAMPLES = resources.files("labrig.data") / "examples"


def _labrig(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "labrig", *args], capture_output=True,
                          text=True, timeout=900)


@pytest.mark.timeout(1200)
def test_the_shipped_lab_files_import_and_fit_in_one_go(tmp_path):
    out = tmp_path / "lab.h5"
    done = _labrig("import", "--spec", str(EXAMPLES / "import.toml"), "--out", str(out))
    assert done.returncode == 0, done.stderr
    assert "separator ';' (detected), decimal ',' (detected)" in done.stdout
    fit = _labrig("fit", str(out), "--motor", "paper", "--json", "--progress", "none")
    result = json.loads(fit.stdout)
    assert result["runs_used"] == ["run-0001", "run-0002"]
    assert result["info"]["ladder"][0]["term"] == "base"
    dof = result["dof"]
    lo, hi = chi2_dist.ppf(0.0005, dof), chi2_dist.ppf(0.9995, dof)
    if fit.returncode == 0:
        assert lo <= result["chi2"] <= hi, result["chi2"]
        return
    # it cannot describe them: it says where, and what it tried
    assert fit.returncode == 3, fit.stderr
    assert result["chi2"] > hi and result["stored"] is False
    ranges = result["info"]["residuals_by_range"]
    assert {r["run"] for r in ranges} == {"run-0001", "run-0002"}
    assert sum(r["n"] for r in ranges) == result["info"]["n_velocity_used"]
    # velocity carries it all (no amplitude run); the shares are of the diagonal residuals, so
    # with the mechanical run's shared preload reading they need not sum to the whitened chi2
    assert result["info"]["chi2_parts"]["amplitude"] == 0.0
    assert all(r["chi2_share"] >= 0 for r in ranges)
    worst = max(ranges, key=lambda r: r["chi2"])
    advice = result["info"]["advice"]
    assert any(f"misses most in {worst['run']}" in a and worst["range"] in a for a in advice)
    assert any("amplitude_frequency" in a for a in advice)  # no amplitude run was imported
    assert "labrig: error: fit failed" in fit.stderr
