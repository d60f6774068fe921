"""The Python API: the README's example runs as written; open_bench, run, python -m labrig."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

import labrig

ROOT = Path(__file__).resolve().parents[1]


def readme_example() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## From Python and notebooks", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.mark.timeout(900)  # one short preload run, fitted with the model ladder
def test_readme_example_runs(tmp_path, monkeypatch):
    """The README's example as written, and its fit judged against the simulated motor (the
    ``paper`` preset, read from its TOML): a parameter called identified lies within 3 sigma
    of the truth; k3 and mu, when not identified, are said so and the advice names the run
    that would add the information. One preload run measures the contact-force amplitude
    (k3 times the foot gain), not k3 itself (docs/physics.md section 8)."""
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(readme_example(), "README.md", "exec"), ns)
    result, fit, ds = ns["result"], ns["fit"], ns["ds"]
    assert result.status == "complete" and result.n_points == len(result.points) > 0
    assert result.points.attrs["units"]["velocity_m_s"] == "m/s"
    assert isinstance(ns["fig"], Figure)
    assert "Fig. 18" in ns["fig"].axes[0].get_title(loc="left")
    table = fit.table()
    assert "k3_n_per_m" in table.index and table.loc["k3_n_per_m", "unit"] == "N/m"
    truth = tomllib.loads((ROOT / "data" / "motors" / "paper.toml").read_text("utf-8"))
    for name in ("k3_n_per_m", "mu", "gamma"):  # fitted, with the preset's value
        row = table.loc[name]
        assert row["role"] == "fitted"
        if row["identified"]:
            assert abs(row["value"] - truth[name]) <= 3 * row["std_error"], (name, row)
    advice = " ".join(fit.info["advice"])
    if not table.loc["k3_n_per_m", "identified"]:
        assert "not identified" in table.loc["k3_n_per_m", "verdict"]
        assert "add an amplitude_frequency run" in advice, advice
    if not table.loc["mu", "identified"]:
        assert "not identified" in table.loc["mu", "verdict"]
        assert "add a mechanical run" in advice, advice
    # the fit stays in the truth's basin (it used to end at mu's 0.05 bound and gamma's 0.21
    # with k3 near 6e10 N/m, outside k3's physical range 1e8-2e10 N/m, docs/physics.md)
    for name in ("mu", "gamma"):
        assert abs(table.loc[name, "value"] - truth[name]) < 0.2 * truth[name], name
    assert 1e8 <= table.loc["k3_n_per_m", "value"] <= 2e10
    assert isinstance(fit.plot(), Figure)
    with labrig.open_archive(tmp_path / "x.h5") as a:
        stored = a.run(result.run).points
    pd.testing.assert_frame_equal(result.points, stored)
    np.testing.assert_array_equal(ds["preload_n"].values, stored["preload_n"].to_numpy())
    assert ds["velocity_m_s"].attrs["units"] == "m/s"


def test_open_bench_safe_state_on_error(monkeypatch):
    calls = []
    with pytest.raises(RuntimeError, match="boom"):
        with labrig.open_bench(sim=True) as bench:
            monkeypatch.setattr(bench, "safe_state", lambda: calls.append("safe") or [])
            monkeypatch.setattr(bench, "close", lambda: calls.append("close"))
            raise RuntimeError("boom")
    assert calls == ["safe", "close"]


def test_bad_parameter_names_it(tmp_path):
    with labrig.open_bench(sim=True) as bench:
        with pytest.raises(ValueError, match="preload_step_n"):
            labrig.run("preload", bench, out=tmp_path / "y.h5", preload_step_n=-1)
        with pytest.raises(ValueError, match="unknown parameter"):
            labrig.run("preload", bench, out=tmp_path / "y.h5", nonsense=1)
        with pytest.raises(ValueError, match="protocol"):
            labrig.run(42, bench, out=tmp_path / "y.h5")
    assert not (tmp_path / "y.h5").exists()


def test_python_dash_m_labrig():
    out = subprocess.run([sys.executable, "-m", "labrig", "list"], capture_output=True,
                         text=True, timeout=120, check=True).stdout
    assert "preload" in out and "preload_step_n" in out
