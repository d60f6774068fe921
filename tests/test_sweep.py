"""Design-space sweeps: spec validation, the pure chunk task against direct simulator calls, a
real Dask LocalCluster (worker processes) end to end, resume after SIGKILL, report maps."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from labrig import cli, sweep
from labrig.physics import longitudinal
from labrig.physics import simulate as S
from labrig.physics.kinematics import StackDrive
from labrig.physics.params import MotorParams, load_motor
from labrig.sweep.spec import load_spec, parse_spec
from labrig.sweep.task import stall_and_power
from sweep_process import start_sweep, stop_after_first_chunk, wait_for_chunks

ROOT = Path(__file__).resolve().parent.parent

# A light mover settles in a few cycles: small, fast sweeps.
TINY = """
[sweep]
name = "tiny"
motor = "paper"
outputs = ["no_load_speed_m_s", "stall_force_n", "max_power_w", "efficiency",
           "contact_fraction", "step_per_cycle_m", "resonance_hz"]
chunk = 3
settle_cycles = 40
measure_cycles = 30
steps_per_cycle = 200

[fixed]
mover_mass_kg = 0.05
vpp_v = 100.0
preload_n = 4.0

[inputs]
preload_n = { values = [3.0, 5.0] }
mu = { values = [0.25, 0.35] }
k3_n_per_m = { log_grid = [1e9, 4e9, 2] }
"""


def write(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def slow_tiny(name: str) -> str:
    """TINY as 8 chunks of one variant each, slow enough (400 settle cycles) to stop a sweep
    of one worker mid-way; its sweep name ``name``."""
    return (TINY.replace("chunk = 3", "chunk = 1").replace("settle_cycles = 40",
                                                           "settle_cycles = 400")
            .replace('name = "tiny"', f'name = "{name}"'))


# ------------------------------------------------------------------------------------------
# spec validation: clear errors, before any work
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("edit, needle", [
    (("mu = {", "mew = {"), "unknown parameter 'mew'"),
    (("values = [3.0, 5.0]", "values = []"), "inputs.preload_n.values is an empty range"),
    (("log_grid = [1e9, 4e9, 2]", "log_grid = [1e9, 4e9, 0]"), "empty range"),
    (("mover_mass_kg = 0.05", "mover_mass_kg = -0.05"), "fixed.mover_mass_kg = -0.05 is outside"),
    (("mu = { values = [0.25, 0.35] }", "m2_kg = { values = [1.0, -2.0] }"),
     "inputs.m2_kg.values[1] = -2.0 is outside the allowed range (0, 100] kg"),
    (('outputs = ["no_load_speed_m_s",', 'outputs = ["speed",'), "unknown output 'speed'"),
    (("chunk = 3", "chunk = 0"), "sweep.chunk = 0 must be an integer in [1, 100000]"),
    (('motor = "paper"', 'motor = "nosuch"'), "unknown motor preset 'nosuch'"),
    (("[fixed]", "[fixed]\nfrequency_hz = -5.0"), "fixed.frequency_hz = -5.0 is outside"),
])
def test_bad_spec_rejected_naming_file_and_field(tmp_path, edit, needle):
    path = write(tmp_path, TINY.replace(*edit))
    with pytest.raises(ValueError) as exc:
        load_spec(path)
    assert str(path) in str(exc.value) and needle in str(exc.value)


def test_lhs_spec_kinds_and_empty_range(tmp_path):
    text = TINY.replace('chunk = 3', 'chunk = 3\nsampling = "latin_hypercube"\nn_samples = 7')
    with pytest.raises(ValueError, match="inputs.preload_n.values is not allowed with sampling "
                                         "= 'latin_hypercube'; allowed: range, log_range"):
        parse_spec(text, "lhs.toml")
    lhs = text.split("[inputs]")[0] + ('[inputs]\npreload_n = { range = [2.0, 6.0] }\n'
                                       'k3_n_per_m = { log_range = [1e8, 1e10] }\n')
    spec = parse_spec(lhs, "lhs.toml")
    d = spec.design()
    assert spec.n_variants == 7 and d["preload_n"].shape == (7,)
    assert np.all((d["preload_n"] >= 2) & (d["preload_n"] <= 6))
    # Latin hypercube: one sample in each of the 7 equal strata of every input
    assert sorted(np.floor((d["preload_n"] - 2) / 4 * 7).astype(int)) == list(range(7))
    assert sorted(np.floor(np.log10(d["k3_n_per_m"] / 1e8) / 2 * 7).astype(int)) == list(range(7))
    with pytest.raises(ValueError, match=r"inputs.preload_n.range = \[6.0, 2.0\] is an empty"):
        parse_spec(lhs.replace("[2.0, 6.0]", "[6.0, 2.0]"), "lhs.toml")


def test_cli_bad_spec_exit_2_no_traceback_no_archive(tmp_path, capsys):
    path = write(tmp_path, TINY.replace("mover_mass_kg = 0.05", "mover_mass_kg = -1.0"))
    out = tmp_path / "out.h5"
    assert cli.main(["sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("labrig: error: sweep spec ") and "mover_mass_kg" in err
    assert "Traceback" not in err
    assert not out.exists()  # rejected before any work


def test_example_spec_parses():
    spec = load_spec(ROOT / "data" / "sweeps" / "example.toml")
    assert spec.n_variants == 10 * 3 * 3 and spec.chunk == 12
    d = spec.design()
    np.testing.assert_allclose(np.unique(d["k3_n_per_m"]), [2e8, 2e8 * 10 ** 0.5, 2e9])
    np.testing.assert_allclose(np.unique(d["preload_n"]), np.arange(3.0, 12.5, 1.0))
    assert spec.fixed["frequency_hz"] == 2500.0 and spec.base_motor == load_motor("paper").to_dict()


def test_grid_design_is_cartesian_product_last_fastest(tmp_path):
    spec = load_spec(write(tmp_path, TINY))
    d = spec.design()
    assert spec.grid_shape == (2, 2, 2) and spec.n_chunks == 3
    assert list(d["preload_n"]) == [3.0] * 4 + [5.0] * 4
    assert list(d["k3_n_per_m"]) == [1e9, 4e9] * 4


# ------------------------------------------------------------------------------------------
# definitions
# ------------------------------------------------------------------------------------------
def test_stall_and_power_on_a_linear_curve():
    v0, fs = 4e-3, 0.5
    f = np.array([0.0, 0.1, 0.2, 0.3, 0.45, 0.6])
    stall, power = stall_and_power(f, v0 * (1 - f / fs))
    assert stall == pytest.approx(fs, rel=1e-12)
    assert power == pytest.approx(v0 * fs / 4, rel=1e-12)  # parabola exact for a linear v(F)
    assert stall_and_power(f, -np.ones_like(f))[0] == 0.0  # no forward motion: no thrust


# ------------------------------------------------------------------------------------------
# Dask end to end
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def client(cluster):
    from dask.distributed import Client

    cl = Client(cluster)
    yield cl
    cl.close()


@pytest.fixture(scope="module")
def tiny_archive(tmp_path_factory, cluster):
    tmp = tmp_path_factory.mktemp("sweep")
    spec = load_spec(write(tmp, TINY))
    out = tmp / "tiny.h5"
    # through --scheduler: a client of its own to the existing cluster
    r = sweep.run_sweep(spec, out, scheduler=cluster.scheduler_address, progress="none")
    return spec, out, r


def test_sweep_equals_direct_simulator_calls(tiny_archive):
    spec, out, r = tiny_archive
    assert (r.n_variants, r.n_chunks, r.computed_chunks, r.kept_chunks) == (8, 3, 3, 0)
    assert r.simulated_s > 0
    ds = sweep.open_dataset(out, "tiny")
    base = load_motor("paper").replace(mover_mass_kg=0.05)
    drive = StackDrive.symmetric(2500.0, 100.0, 50.0)
    kw = dict(settle_cycles=40, measure_cycles=30, steps_per_cycle=200)
    for pre in (3.0, 5.0):
        for mu in (0.25, 0.35):
            for k3 in (1e9, 4e9):
                p = base.replace(mu=mu, k3_n_per_m=k3)
                got = ds.sel(preload_n=pre, mu=mu, k3_n_per_m=k3)
                direct = S.steady_state(p, drive, pre, 0.0, **kw)
                v0 = float(direct.mean_velocity_m_s[0])
                assert float(got.no_load_speed_m_s) == pytest.approx(v0, rel=1e-12)
                assert float(got.contact_fraction) == pytest.approx(
                    float(direct.contact_fraction[0]), rel=1e-12)
                assert float(got.step_per_cycle_m) == pytest.approx(v0 / 2500.0, rel=1e-12)
                assert float(got.resonance_hz) == pytest.approx(
                    float(longitudinal.modes(p)[0][0]), rel=1e-12)
                stall = float(got.stall_force_n)
                assert 0 < stall < mu * pre
                # the steady speed at the reported stall load is ~0 (vs the no-load speed)
                at_stall = S.steady_state(p, drive, pre, stall, **kw).mean_velocity_m_s[0]
                assert abs(at_stall) < 0.03 * v0
                # max power: at least the best of a direct 9-load curve, and not much above
                loads = np.linspace(0, stall, 9)
                curve = S.thrust_velocity_curve(p, drive, pre, loads, **kw).mean_velocity_m_s
                best = float(np.max(loads * curve))
                assert best * 0.99 <= float(got.max_power_w) <= best * 1.05
                p_in = 2 * 0.5e-6 * 100.0 ** 2 * 2500.0  # two stacks, C Vpp^2 f each
                assert float(got.efficiency) == pytest.approx(float(got.max_power_w) / p_in,
                                                              rel=1e-12)


def test_archive_layout_plain_h5py(tiny_archive):
    _, out, _ = tiny_archive
    with h5py.File(out, "r") as f:
        g = f["sweeps/tiny"]
        assert g.attrs["status"] == "complete" and g.attrs["n_variants"] == 8
        assert json.loads(g.attrs["input_names"]) == ["preload_n", "mu", "k3_n_per_m"]
        assert g["inputs/preload_n"].attrs["unit"] == "N"
        assert g["inputs/k3_n_per_m"].attrs["unit"] == "N/m"
        assert g["outputs/no_load_speed_m_s"].attrs["unit"] == "m/s"
        assert g["outputs/max_power_w"].attrs["unit"] == "W"
        assert g["outputs/efficiency"].attrs["unit"] == "1"
        assert list(g["chunks/done"][...]) == [1, 1, 1]
        assert list(g["chunks/session"][...]) == [0, 0, 0]
        assert "[inputs]" in g.attrs["spec_text"]


def test_existing_sweep_needs_resume_and_same_spec(tiny_archive, tmp_path, capsys):
    spec, out, _ = tiny_archive
    with pytest.raises(ValueError, match="sweeps/tiny exists .*pass --resume"):
        sweep.run_sweep(spec, out, progress="none")
    other = parse_spec(TINY.replace("measure_cycles = 30", "measure_cycles = 31"), "other.toml")
    with pytest.raises(ValueError, match="made from a different spec"):
        sweep.run_sweep(other, out, resume=True, progress="none")
    r = sweep.run_sweep(spec, out, resume=True, progress="none")  # complete: nothing to do
    assert (r.computed_chunks, r.kept_chunks) == (0, 3)


def test_report_maps(tiny_archive, tmp_path):
    from labrig.report import write_report

    _, out, _ = tiny_archive
    index = write_report(out, tmp_path / "rep", map_x="k3_n_per_m", map_y="preload_n")
    html = index.read_text()
    for o in ("no_load_speed_m_s", "stall_force_n", "efficiency", "resonance_hz"):
        png = tmp_path / "rep" / f"sweep-tiny-{o}.png"
        assert png.stat().st_size > 1000 and png.name in html
    assert "other inputs at mu = 0.35" in html  # the third input is sliced at its middle
    with pytest.raises(ValueError, match="--map-x 'nope' is not an input of sweep 'tiny'"):
        write_report(out, tmp_path / "rep2", map_x="nope")


def test_resume_after_sigkill_keeps_finished_chunks(tmp_path, client):
    # 8 chunks of one variant each, one worker: slow enough to kill mid-way
    path = write(tmp_path, slow_tiny("killed"))
    out = tmp_path / "killed.h5"
    proc = start_sweep(path, out)
    try:
        lines = wait_for_chunks(proc, 2)
        assert len(lines) == 2, f"sweep did not report 2 chunks: {lines}"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep process and its cluster
        proc.wait(timeout=30)
    spec = load_spec(path)
    killed = sweep.read(out, "killed")
    done = np.flatnonzero(killed["chunks"]["done"] == 1)
    assert 2 <= done.size < 8 and killed["attrs"]["status"] == "incomplete"
    before = {k: v[done] for k, v in killed["outputs"].items()}
    finished_before = h5py.File(out, "r")["sweeps/killed/chunks/finished_utc"][...][done]

    r = sweep.run_sweep(spec, out, resume=True, client=client, progress="none")
    assert (r.kept_chunks, r.computed_chunks) == (done.size, 8 - done.size)
    resumed = sweep.read(out, "killed")
    assert resumed["attrs"]["status"] == "complete"
    session = resumed["chunks"]["session"]
    assert list(np.flatnonzero(session == 0)) == list(done)  # kept, not recomputed
    assert np.all(session[np.setdiff1d(np.arange(8), done)] == 1)
    with h5py.File(out, "r") as f:
        assert list(f["sweeps/killed/chunks/finished_utc"][...][done]) == list(finished_before)
    assert resumed["attrs"]["resumes"][0]["chunks_kept"] == done.size
    for k, v in before.items():
        np.testing.assert_array_equal(resumed["outputs"][k][done], v)

    fresh = tmp_path / "fresh.h5"
    sweep.run_sweep(spec, fresh, client=client, progress="none")
    uninterrupted = sweep.read(fresh, "killed")
    for k, v in uninterrupted["outputs"].items():
        np.testing.assert_array_equal(resumed["outputs"][k], v)
        assert np.all(np.isfinite(v))


@pytest.mark.timeout(240)
def test_ctrl_c_on_a_named_scheduler_stops_the_sweep_not_the_cluster(tmp_path, cluster, client):
    """``--scheduler ADDRESS``: Ctrl-C stops this sweep (exit 130, ``incomplete``, finished
    chunks kept, its queued tasks cancelled) and leaves the running cluster, which is not the
    sweep's to close, serving; ``--resume`` on it finishes the sweep."""
    path = write(tmp_path, slow_tiny("external"))
    out = tmp_path / "external.h5"
    address = cluster.scheduler_address
    # to the sweep's own process group, not the cluster's
    code, err = stop_after_first_chunk(start_sweep(path, out, scheduler=address), signal.SIGINT)
    assert code == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines()[-1] == "labrig: interrupted (Ctrl-C)", err
    stopped = sweep.read(out, "external")
    assert stopped["attrs"]["status"] == "incomplete"
    done = np.flatnonzero(stopped["chunks"]["done"] == 1)
    assert 1 <= done.size < 8
    # the cluster still serves, with none of the stopped sweep's tasks left on it
    assert len(client.scheduler_info()["workers"]) == 2
    assert client.submit(sum, [1, 2], pure=False).result(timeout=30) == 3
    deadline = time.monotonic() + 30
    while any("labrig-sweep-external" in str(k) for k in client.who_has()):
        assert time.monotonic() < deadline, "the stopped sweep's tasks stayed on the cluster"
        time.sleep(0.2)
    resumed = subprocess.run(
        [sys.executable, "-m", "labrig", "sweep", str(path), "--out", str(out), "--scheduler",
         address, "--resume", "--progress", "none", "--no-dashboard"],
        capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert resumed.returncode == 0, resumed.stderr
    final = sweep.read(out, "external")
    assert final["attrs"]["status"] == "complete"
    assert list(np.flatnonzero(final["chunks"]["session"] == 0)) == list(done)
    assert np.all(np.isfinite(final["outputs"]["no_load_speed_m_s"]))


@pytest.mark.timeout(240)
def test_sigterm_marks_incomplete_exit_143_and_resume_matches_uninterrupted(tmp_path, client):
    """SIGTERM (to the sweep process alone, as ``kill PID`` sends it) stops a sweep as Ctrl-C
    does: status ``incomplete``, exit 143, finished chunks kept, ``--resume`` finishes it."""
    path = write(tmp_path, slow_tiny("termed"))
    out = tmp_path / "termed.h5"

    def first_chunk_stored():  # the first chunk is stored and flagged before the signal
        with h5py.File(out, "r", locking=False) as f:
            assert int(f["sweeps/termed/chunks/done"][...].sum()) >= 1

    code, err = stop_after_first_chunk(start_sweep(path, out), signal.SIGTERM, group=False,
                                       before=first_chunk_stored)
    assert code == 143, err
    assert "Traceback" not in err, err
    assert "labrig: terminated (SIGTERM)" in err
    assert f"--out {out} --resume continues" in err
    stopped = sweep.read(out, "termed")
    assert stopped["attrs"]["status"] == "incomplete"
    assert stopped["attrs"]["traceback"].rstrip().endswith("Terminated: 143")
    done = np.flatnonzero(stopped["chunks"]["done"] == 1)
    assert 1 <= done.size < 8
    for k, v in stopped["outputs"].items():  # flagged chunks complete, the others untouched
        assert np.all(np.isfinite(v[done])) and np.all(np.isnan(np.delete(v, done)))

    spec = load_spec(path)
    r = sweep.run_sweep(spec, out, resume=True, client=client, progress="none")
    assert (r.kept_chunks, r.computed_chunks) == (done.size, 8 - done.size)
    resumed = sweep.read(out, "termed")
    assert resumed["attrs"]["status"] == "complete"
    assert resumed["attrs"]["resumes"][0]["previous_status"] == "incomplete"
    assert list(np.flatnonzero(resumed["chunks"]["session"] == 0)) == list(done)
    fresh = tmp_path / "fresh.h5"
    sweep.run_sweep(spec, fresh, client=client, progress="none")
    uninterrupted = sweep.read(fresh, "termed")
    for k, v in uninterrupted["outputs"].items():
        np.testing.assert_array_equal(resumed["outputs"][k], v)
        assert np.all(np.isfinite(v))


def test_evaluate_chunk_is_plain_data():
    """The task gets plain dicts and arrays; a MotorParams dict round trip is all it needs."""
    base = MotorParams().to_dict()
    res = sweep.evaluate_chunk(base, {"m1_kg": np.array([0.01, 0.02])},
                               {"frequency_hz": 2500.0, "vpp_v": 100.0, "offset_v": 50.0,
                                "phase_deg": 90.0, "preload_n": 4.0,
                                "stack_capacitance_f": 5e-7}, ["resonance_hz"], {})
    expect = [longitudinal.modes(MotorParams(m1_kg=m))[0][0] for m in (0.01, 0.02)]
    np.testing.assert_allclose(res["resonance_hz"], expect, rtol=1e-12)
    assert res["simulated_s"] == 0.0
