"""The simulated bench with ``motor = "bench"`` through the drivers and emulators (issue 11
item 3): its campaign measures the paper's Fig. 18 and Fig. 20 targets, and ``labrig fit``
recovers the bench motor from it (the model's targets: tests/test_targets_bench.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from labrig.cli import main
from labrig.physics import load_motor, longitudinal
from labrig.physics.kinematics import StackDrive

BENCH = load_motor("bench")
DRIVE = StackDrive.symmetric(2500.0, 100.0, 50.0, 90.0)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """The Fig. 19, 18 and 20 protocols, through the drivers and emulators of the embedded
    bench with ``motor = "bench"`` (preload 4 N, the paper's)."""
    import dataclasses

    from labrig import store
    from labrig.bench import connect
    from labrig.bench.config import load_bench
    from labrig.protocols import get
    from labrig.runner.engine import RunEngine

    config = load_bench(None)
    sections = {k: dict(v) for k, v in config.sections.items()}
    sections["bench"]["motor"] = "bench"
    bench = connect(dataclasses.replace(config, sections=sections), seed=5)
    path = tmp_path_factory.mktemp("bench-motor") / "bench.h5"
    try:
        with store.open(path, "a") as archive:
            engine = RunEngine(bench, archive, progress=False)
            for name in ("amplitude_frequency", "preload", "mechanical"):
                result = engine.run(get(name).from_values({}))
                assert result.status == "complete", result.error
    finally:
        bench.close()
    return path


def test_the_simulated_bench_with_the_bench_motor_measures_the_targets(campaign):
    """Fig. 18 and Fig. 20 as the model says; Fig. 19 at 4 N is in contact loss (dF = 6.05 N):
    sub-micrometre and far from flat, unlike the full-contact response of the targets."""
    from labrig import store

    with store.open(campaign, "r") as archive:
        runs = {r.protocol: r for r in archive.runs}
        pts = runs["preload"].points
        fwd = pts[pts["direction"] > 0]
        pre, v = fwd["preload_n"].to_numpy(), fwd["velocity_m_s"].to_numpy()
        assert 2.0e-3 <= v.max() <= 3.0e-3 and 3.5 <= pre[np.argmax(v)] <= 4.5
        assert np.all(v[pre < 2.5] < 0.5 * v.max())
        assert np.all(np.abs(v[pre >= 9.9]) < 0.05 * v.max())
        assert 0.4 <= runs["mechanical"].summary["stall_force_n"] <= 0.6
        amp = runs["amplitude_frequency"].points
    band = amp[(amp["frequency_hz"] >= 2200) & (amp["frequency_hz"] <= 3500)]["amplitude_m"]
    full = np.abs(longitudinal.foot_response(BENCH, DRIVE)[0])
    assert band.min() > 30 * full  # the foot leaves the mover: ~0.2 um, not ~3 nm
    assert (band.max() - band.min()) / band.mean() > 0.1


@pytest.mark.timeout(2400)  # ~120 s of CPU; on a shared machine at load 15, over 20 minutes
def test_fit_of_the_bench_motor_uses_its_contact_loss_points(campaign, tmp_path, capsys):
    """``labrig fit`` from an off-truth nominal motor (k3 1.2e9 N/m, mu 0.3, gamma 1.4; the
    fixed fields as `bench`) uses every velocity point: by default the contact-loss points
    count (here all but the >= 6 N ones). k3, mu and gamma are identified, each within 3 sigma
    of the truth (k3 1.98e9 +- 2.4e7 N/m). The amplitude run at 4 N is in contact loss (the foot
    hammers: 0.2 um): the start's foot gain is not scaled onto it (it would put every point
    into contact loss; scaled, the fit ended at k3 "not identified", sigma ~8e9)."""
    nominal = tmp_path / "nominal.toml"
    nominal.write_text('base = "bench"\nk3_n_per_m = 1.2e9\nmu = 0.3\ngamma = 1.4\n')
    code = main(["fit", str(campaign), "--motor", str(nominal), "--json", "--no-write",
                 "--allow-poor", "--progress", "none", "--no-ladder"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    est = out["parameters"]
    for name in ("k3_n_per_m", "mu", "gamma"):
        truth = getattr(BENCH, name)
        assert est[name]["identified"], est[name]
        assert abs(est[name]["value"] - truth) <= 3 * est[name]["std_error"], est[name]
    n_velocity = 24 + 13  # the preload and mechanical runs' points
    assert out["info"]["n_velocity_used"] == n_velocity


def test_contact_margin_must_be_non_negative(campaign, capsys):
    import logging

    handlers = list(logging.getLogger("labrig.fit").handlers)
    assert main(["fit", str(campaign), "--contact-margin", "-1", "--no-write"]) == 2
    assert "--contact-margin = -1.0 is outside the allowed range [0, inf)" in capsys.readouterr().err
    assert logging.getLogger("labrig.fit").handlers == handlers  # no log handler left behind
