"""Archive round trips, layout as documented, resume, fits, bad input and the CLI."""

from __future__ import annotations

import dataclasses
import json
import math

import h5py
import numpy as np
import pandas as pd
import pytest

import labrig
from labrig import store
from labrig.cli import main as cli_main

COLUMNS = {"f_hz": "Hz", "v_m_s": "m/s", "force_n": "N"}
CHANNELS = {"u_v": "V", "i_a": "A"}


def _values(i: int) -> dict[str, float]:
    return {"f_hz": 1000.0 + 10 * i, "v_m_s": 1e-3 * i, "force_n": 0.5 - 0.01 * i}


def _trace(i: int, n: int) -> dict[str, np.ndarray]:
    k = np.arange(n)
    return {"u_v": np.sin(0.01 * k) * (i + 1), "i_a": 1e-3 * k + i}


@pytest.fixture
def path(tmp_path):
    return tmp_path / "exp.h5"


def _write_example(path, n_points=6):
    """One sim run with traces of growing then shrinking length, one bench run without."""
    lengths = [50, 50, 80, 30, 50, 50][:n_points]
    with store.open(path, "a") as archive:
        w = archive.new_run("frequency_sweep", {"f_start_hz": 1000.0, "steps": n_points,
                                                "channels": ["u", "i"]},
                            mode="sim", bench_text="[bench]\nname = 'sim'\n",
                            identities={"scope": "KEYSIGHT,DSOX,1,1.0", "amp": "HVA,2"},
                            motor_truth={"m1_kg": 0.01, "k1_n_per_m": 2e6},
                            columns=COLUMNS, trace_channels=CHANNELS)
        for i, n in enumerate(lengths):
            if i == 1:
                assert w.add_point(_values(i)) == i            # a point without a trace
            else:
                assert w.add_point(_values(i), trace=_trace(i, n), trace_dt_s=1e-6 * (i + 1),
                                   trace_t0_s=-1e-4 * i) == i
        w.finish("complete")
        b = archive.new_run("stall", {}, mode="bench", columns={"force_n": "N"})
        b.add_point({"force_n": 1.5})
        b.finish("aborted", traceback="Traceback...\nKeyboardInterrupt\n")
    return lengths


def test_round_trip_points_units_traces_attributes(path):
    lengths = _write_example(path)
    with store.open(path) as archive:
        assert [r.name for r in archive] == ["run-0001", "run-0002"]
        run = archive.run("run-0001")
        assert run.protocol == "frequency_sweep"
        assert run.parameters == {"f_start_hz": 1000.0, "steps": 6, "channels": ["u", "i"]}
        assert run.status == "complete" and run.mode == "sim"
        assert run.bench_text == "[bench]\nname = 'sim'\n"
        assert run.identities == {"scope": "KEYSIGHT,DSOX,1,1.0", "amp": "HVA,2"}
        assert run.motor_truth == {"m1_kg": 0.01, "k1_n_per_m": 2e6}
        assert run.labrig_version == labrig.__version__
        assert run.git_commit == "unknown" or len(run.git_commit) == 40
        assert run.started.tzinfo is not None and run.ended >= run.started
        assert run.traceback == ""
        df = run.points
        assert isinstance(df, pd.DataFrame) and len(df) == run.n_points == 6
        for c, unit in COLUMNS.items():
            assert df.attrs["units"][c] == unit
            np.testing.assert_array_equal(df[c], [_values(i)[c] for i in range(6)])
        assert list(df["trace_index"]) == [0, -1, 1, 2, 3, 4]
        assert run.n_traces == 5 and run.trace_channels == CHANNELS
        for i, n in enumerate(lengths):
            if i == 1:
                with pytest.raises(ValueError, match="no trace"):
                    run.trace(i)
                continue
            tr = run.trace(i)
            assert tr.point == i and tr.n_samples == n and tr.units == CHANNELS
            assert tr.dt_s == pytest.approx(1e-6 * (i + 1)) and tr.t0_s == -1e-4 * i
            np.testing.assert_allclose(tr.t_s, -1e-4 * i + 1e-6 * (i + 1) * np.arange(n))
            for ch, expected in _trace(i, n).items():
                np.testing.assert_array_equal(tr.data[ch], expected)
        bench = archive.run("run-0002")
        assert bench.status == "aborted" and bench.mode == "bench"
        assert bench.motor_truth is None and "KeyboardInterrupt" in bench.traceback
        assert list(bench.points["force_n"]) == [1.5]
        with pytest.raises(ValueError, match="run-0001, run-0002"):
            archive.run("run-0099")


def test_layout_readable_with_plain_h5py(path):
    """What docs/archive-layout.md promises a reader without labrig."""
    lengths = _write_example(path)
    with h5py.File(path, "r") as f:
        assert f.attrs["format"] == "labrig-archive" and f.attrs["format_version"] == 1
        g = f["runs/run-0001"]
        assert g.attrs["status"] == "complete" and g.attrs["mode"] == "sim"
        assert json.loads(g.attrs["parameters"])["steps"] == 6
        assert json.loads(g.attrs["identities"])["amp"] == "HVA,2"
        pts = g["points"][:]
        assert json.loads(g["points"].attrs["units"])["v_m_s"] == "m/s"
        np.testing.assert_array_equal(pts["f_hz"], [_values(i)["f_hz"] for i in range(6)])
        row = pts[3]                      # point 3 -> trace row 2, 30 samples
        ti, n = int(row["trace_index"]), int(row["trace_n_samples"])
        assert (ti, n) == (2, lengths[3])
        u = g["traces/u_v"][ti, :n]
        np.testing.assert_array_equal(u, _trace(3, n)["u_v"])
        assert g["traces/u_v"].attrs["unit"] == "V"
        assert g["traces/u_v"].chunks[0] == 1
        assert np.isnan(g["traces/u_v"][ti, n:]).all()   # padding of a shorter trace
        t = row["trace_t0_s"] + row["trace_dt_s"] * np.arange(n)
        np.testing.assert_allclose(t, -3e-4 + 4e-6 * np.arange(n))
        assert json.loads(g["traces"].attrs["channels"]) == CHANNELS


def test_auto_compression_follows_the_data(path):
    n = 4000
    smooth = np.sin(np.linspace(0, 20, n))
    quantized = np.round(smooth * 2047) / 409.6        # 12-bit ADC codes times a scale
    noise = np.random.default_rng(1).standard_normal(n)
    with store.open(path, "a") as archive:
        w = archive.new_run("p", {}, mode="sim", columns={},
                            trace_channels={"noise": "V", "adc": "V", "const": "V"})
        for _ in range(3):
            w.add_point({}, trace={"noise": noise, "adc": quantized, "const": np.zeros(n)},
                        trace_dt_s=1e-6)
        for comp in ("gzip", "lzf", "none"):
            x = archive.new_run("p", {}, mode="sim", columns={}, trace_channels={"u": "V"},
                                trace_compression=comp)
            x.add_point({}, trace={"u": noise}, trace_dt_s=1e-6)
    with h5py.File(path, "r") as f:
        tg = f["runs/run-0001/traces"]
        assert tg["noise"].compression is None
        assert tg["adc"].compression == "gzip" and tg["adc"].shuffle
        assert tg["const"].compression == "gzip"
        assert [f[f"runs/run-000{k}/traces/u"].compression for k in (2, 3, 4)] == \
            ["gzip", "lzf", None]
    with store.open(path) as archive:
        for name, expected in (("run-0001", noise), ("run-0002", noise),
                               ("run-0003", noise), ("run-0004", noise)):
            ch = "noise" if name == "run-0001" else "u"
            np.testing.assert_array_equal(archive.run(name).trace(0).data[ch], expected)
        np.testing.assert_array_equal(archive.run("run-0001").trace(2).data["adc"], quantized)


def test_many_points_cross_chunk_boundaries(path):
    n = 1000                               # several chunks of the points table
    with store.open(path, "a") as archive:
        w = archive.new_run("p", {}, mode="sim", columns={"x_m": "m"})
        for i in range(n):
            w.add_point({"x_m": i * 0.25})
    with store.open(path) as archive:
        run = archive.run("run-0001")
        np.testing.assert_array_equal(run.points["x_m"], 0.25 * np.arange(n))
        assert run.status == "incomplete" and run.ended is None


def test_missing_columns_are_nan_and_numpy_values_accepted(path):
    with store.open(path, "a") as archive:
        w = archive.new_run("p", {"a": np.float64(2.5), "arr": np.arange(3)}, mode="sim",
                            columns=COLUMNS)
        w.add_point({"f_hz": np.float32(3.0)})
    with store.open(path) as archive:
        run = archive.run("run-0001")
        assert run.parameters == {"a": 2.5, "arr": [0, 1, 2]}
        row = run.points.iloc[0]
        assert row["f_hz"] == 3.0 and math.isnan(row["v_m_s"]) and math.isnan(row["force_n"])


def test_motor_truth_from_a_dataclass(path):
    from labrig.physics.params import MotorParams
    truth = MotorParams()
    with store.open(path, "a") as archive:
        archive.new_run("p", {}, mode="sim", columns={}, motor_truth=truth).finish("complete")
    with store.open(path) as archive:
        assert archive.run("run-0001").motor_truth == dataclasses.asdict(truth)


def test_resume_appends_points(path):
    with store.open(path, "a") as archive:
        w = archive.new_run("sweep", {"steps": 8}, mode="sim", columns=COLUMNS,
                            trace_channels=CHANNELS)
        for i in range(3):
            w.add_point(_values(i), trace=_trace(i, 20), trace_dt_s=1e-5)
    # the writer's process ends without finish(): the run stays incomplete
    with store.open(path, "a") as archive:
        (run,) = archive.incomplete_runs()
        assert run.name == "run-0001" and run.parameters == {"steps": 8} and run.n_points == 3
        w = archive.resume(run.name)
        assert w.n_points == 3
        for i in range(3, 8):
            assert w.add_point(_values(i), trace=_trace(i, 20), trace_dt_s=1e-5) == i
        w.finish("complete")
        assert archive.incomplete_runs() == []
        with pytest.raises(ValueError, match="only incomplete, aborted, failed runs"):
            archive.resume("run-0001")
    with store.open(path) as archive:
        run = archive.run("run-0001")
        np.testing.assert_array_equal(run.points["v_m_s"], [1e-3 * i for i in range(8)])
        assert list(run.points["trace_index"]) == list(range(8))
        np.testing.assert_array_equal(run.trace(6).data["i_a"], _trace(6, 20)["i_a"])
        assert len(run.resumes) == 1 and run.resumes[0]["n_points"] == 3


def test_resume_an_aborted_run(path):
    with store.open(path, "a") as archive:
        w = archive.new_run("sweep", {}, mode="bench", columns={"x_m": "m"})
        w.add_point({"x_m": 0.0})
        w.finish("aborted", traceback="Traceback\nKeyboardInterrupt")
        w = archive.resume("run-0001")
        assert archive.run("run-0001").status == "incomplete"
        assert archive.run("run-0001").ended is None and archive.run("run-0001").traceback == ""
        w.add_point({"x_m": 1.0})
        w.finish("complete")
    with store.open(path) as archive:
        run = archive.run("run-0001")
        assert run.status == "complete" and list(run.points["x_m"]) == [0.0, 1.0]
        (entry,) = run.resumes
        assert entry["previous_status"] == "aborted" and entry["n_points"] == 1
        assert entry["previous_traceback_tail"].endswith("KeyboardInterrupt")


def test_half_written_rows_are_ignored_and_dropped_on_resume(path):
    """A crash can leave a points row allocated but not written (trace_index = fill value -2)
    and a trace row no point refers to."""
    with store.open(path, "a") as archive:
        w = archive.new_run("p", {}, mode="sim", columns={"x_m": "m"}, trace_channels={"u": "V"})
        for i in range(4):
            w.add_point({"x_m": float(i)}, trace={"u": np.full(10, float(i))}, trace_dt_s=1.0)
    with h5py.File(path, "a") as f:         # what the killed writer may leave behind
        f["runs/run-0001/traces/u"].resize((5, 10))
        f["runs/run-0001/points"].resize((5,))
    with store.open(path, "a") as archive:
        run = archive.run("run-0001")
        assert run.n_points == 4 and len(run.points) == 4 and run.n_traces == 4
        w = archive.resume("run-0001")
        w.add_point({"x_m": 4.0}, trace={"u": np.full(10, 4.0)}, trace_dt_s=1.0)
        w.finish("complete")
    with h5py.File(path, "r") as f:
        assert f["runs/run-0001/points"].shape == (5,)
        assert f["runs/run-0001/traces/u"].shape == (5, 10)
        np.testing.assert_array_equal(f["runs/run-0001/traces/u"][4], np.full(10, 4.0))


def test_fits_round_trip(path):
    _write_example(path)
    cov = np.array([[1.0, 0.1], [0.1, 2.0]])
    with store.open(path, "a") as archive:
        archive.write_fit("fit-a", {"k2_n_per_m": 2.1e7, "cost": np.float64(0.5),
                                    "names": ["k2", "mu"], "covariance": cov},
                          runs_used=["run-0001"], model_version="1.2")
        with pytest.raises(ValueError, match="exists"):
            archive.write_fit("fit-a", {}, runs_used=[], model_version="1.2")
        with pytest.raises(ValueError, match="run-0007"):
            archive.write_fit("fit-b", {}, runs_used=["run-0007"], model_version="1.2")
        archive.write_fit("fit-b", {"mu": 0.3}, runs_used=["run-0001", "run-0002"],
                          model_version="1.3")
    with store.open(path) as archive:
        fits = archive.fits()
    assert [f["name"] for f in fits] == ["fit-a", "fit-b"]
    a = fits[0]
    assert a["runs_used"] == ["run-0001"] and a["model_version"] == "1.2"
    assert a["result"]["k2_n_per_m"] == 2.1e7 and a["result"]["cost"] == 0.5
    assert a["result"]["names"] == ["k2", "mu"]
    np.testing.assert_array_equal(a["result"]["covariance"], cov)
    assert fits[1]["result"] == {"mu": 0.3}


@pytest.mark.parametrize("kwargs, match", [
    (dict(mode="hardware"), "mode 'hardware' is not allowed; allowed: sim, bench, imported"),
    (dict(mode="bench", motor_truth={"m1_kg": 1.0}), "motor_truth is only allowed"),
    (dict(columns={"trace_index": "1"}), "columns name 'trace_index' is not allowed"),
    (dict(columns={"a/b": "m"}), "columns name 'a/b'"),
    (dict(columns={"x": 3}), r"columns\['x'\] unit must be a string"),
    (dict(trace_channels={}), "at least one channel"),
    (dict(trace_compression="zstd"), "allowed: auto, none, gzip, lzf"),
    (dict(protocol=""), "protocol must be a non-empty string"),
    (dict(parameters={"f": object()}), "parameters must be JSON-serialisable"),
    (dict(bench_text="x" * 70_000), "bench_text is 70000 bytes"),
])
def test_new_run_rejects_bad_input(path, kwargs, match):
    args = dict(protocol="p", parameters={}, mode="sim", columns={"x": "m"})
    args.update(kwargs)
    with store.open(path, "a") as archive:
        with pytest.raises(ValueError, match=match):
            archive.new_run(args.pop("protocol"), args.pop("parameters"), **args)


def test_add_point_and_finish_reject_bad_input(path):
    with store.open(path, "a") as archive:
        w = archive.new_run("p", {}, mode="sim", columns={"x_m": "m", "y_m": "m"},
                            trace_channels={"u": "V", "i": "A"})
        bad = [
            (dict(values={"z_m": 1.0}), "unknown column 'z_m'; allowed: x_m, y_m"),
            (dict(values={"x_m": "1.0"}), "column 'x_m' must be a number"),
            (dict(values={"x_m": None}), "column 'x_m' must be a number"),
            (dict(values={}, trace={"u": np.ones(3)}, trace_dt_s=1.0), "missing: \\['i'\\]"),
            (dict(values={}, trace={"u": np.ones(3), "i": np.ones(3), "v": np.ones(3)},
                  trace_dt_s=1.0), "unknown: \\['v'\\]"),
            (dict(values={}, trace={"u": np.ones(3), "i": np.ones(4)}, trace_dt_s=1.0),
             "same length"),
            (dict(values={}, trace={"u": np.ones((2, 3)), "i": np.ones(3)}, trace_dt_s=1.0),
             "1-D"),
            (dict(values={}, trace={"u": np.ones(3), "i": np.ones(3)}), "trace_dt_s"),
            (dict(values={}, trace={"u": np.ones(3), "i": np.ones(3)}, trace_dt_s=0.0),
             "> 0 s"),
            (dict(values={}, trace={"u": np.ones(3), "i": np.ones(3)}, trace_dt_s=1.0,
                  trace_t0_s=math.inf), "trace_t0_s"),
            (dict(values={}, trace_dt_s=1.0), "without a trace"),
        ]
        for kwargs, match in bad:
            with pytest.raises(ValueError, match=match):
                w.add_point(**kwargs)
        assert w.n_points == 0
        for status in ("incomplete", "done"):
            with pytest.raises(ValueError, match="allowed: complete, aborted, failed"):
                w.finish(status)
        w.finish("failed", traceback="x" * 100_000)
        with pytest.raises(RuntimeError, match="finished"):
            w.add_point({"x_m": 1.0})
        plain = archive.new_run("p", {}, mode="sim", columns={"x_m": "m"})
        with pytest.raises(ValueError, match="without trace_channels"):
            plain.add_point({}, trace={"u": np.ones(3)}, trace_dt_s=1.0)
    with store.open(path) as archive:
        run = archive.run("run-0001")
        assert run.n_points == 0 and run.status == "failed"
        assert len(run.traceback.encode()) <= 60_000 and run.traceback.endswith("x")
        with pytest.raises(ValueError, match="integer in 0..-1"):
            run.trace(0)


def test_open_rejects_bad_files_and_modes(path, tmp_path):
    with pytest.raises(ValueError, match="allowed: r, a"):
        store.open(path, "w")
    with pytest.raises(FileNotFoundError):
        store.open(tmp_path / "missing.h5")
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1
    with pytest.raises(ValueError, match="not a labrig archive"):
        store.open(other, "a")
    _write_example(path)
    with store.open(path) as archive:
        with pytest.raises(ValueError, match="mode='a'"):
            archive.new_run("p", {}, mode="sim", columns={})
    archive = store.open(path, "a")
    with archive:
        pass
    assert not archive.h5.id.valid            # the context manager closed the file


def test_cli_show_and_export(path, tmp_path, capsys):
    _write_example(path)
    assert cli_main(["show", str(path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].endswith("2 run(s), 0 fit(s), 0 sweep(s)")
    header, first, second = out[1].split(), out[2].split(), out[3].split()
    assert header == ["run", "protocol", "status", "mode", "points", "traces", "started_utc",
                      "checksum"]
    assert first[:6] == ["run-0001", "frequency_sweep", "complete", "sim", "6", "5"]
    assert first[-1] == second[-1] == "ok"
    assert second[:6] == ["run-0002", "stall", "aborted", "bench", "1", "0"]
    assert cli_main(["show", str(path), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert [r["points"] for r in shown["runs"]] == [6, 1]

    out_dir = tmp_path / "csv"
    assert cli_main(["export", str(path), "--csv", str(out_dir)]) == 0
    df = pd.read_csv(out_dir / "run-0001.csv", index_col="point")
    np.testing.assert_allclose(df["v_m_s"], [1e-3 * i for i in range(6)])
    assert list(df["trace_index"]) == [0, -1, 1, 2, 3, 4]
    meta = json.loads((out_dir / "run-0001.json").read_text())
    assert meta["protocol"] == "frequency_sweep" and meta["status"] == "complete"
    assert meta["parameters"]["steps"] == 6 and meta["units"]["force_n"] == "N"
    assert meta["motor_truth"] == {"m1_kg": 0.01, "k1_n_per_m": 2e6}
    assert meta["trace_channels"] == CHANNELS
    assert (out_dir / "run-0002.csv").exists()
    assert cli_main(["export", str(path), "--csv", str(out_dir), "--run", "run-0099"]) == 2
    assert "run-0099" in capsys.readouterr().err


def _write_sweep(path, name, done_chunks):
    """A 5-variant sweep (chunks of 2: 2 + 2 + 1 variants) with ``done_chunks`` written."""
    from labrig.store import sweeps as SW

    with store.open(path, "a") as archive:
        f = archive.h5
        SW.create_sweep(f, name, inputs={"preload_n": (np.array([1.0, 1, 2, 2, 3]), "N"),
                                         "mu": (np.array([0.2, 0.3, 0.2, 0.3, 0.2]), "1")},
                        outputs={"stall_force_n": "N", "no_load_speed_m_s": "m/s"}, chunk=2,
                        attrs={"sampling": "latin_hypercube"})
        w = SW.SweepWriter(f["sweeps"][name], session=0)
        for c in done_chunks:
            k = w.chunk_slice(c).stop - w.chunk_slice(c).start
            w.write_chunk(c, {"stall_force_n": np.ones(k), "no_load_speed_m_s": np.ones(k)})
        w.finish("complete" if len(done_chunks) == 3 else "incomplete")


def test_cli_show_lists_sweeps_beside_runs(path, tmp_path, capsys):
    only = tmp_path / "maps.h5"
    _write_sweep(only, "partial", done_chunks=[0, 2])
    _write_sweep(only, "whole", done_chunks=[0, 1, 2])
    assert cli_main(["show", str(only)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"{only}: 0 run(s), 0 fit(s), 2 sweep(s)"
    assert out[1].startswith("sweep partial: incomplete, 3/5 variants done (2/3 chunks), latin_hypercube")
    assert out[2] == "  inputs:  preload_n [N] 3 values 1..3, mu [1] 2 values 0.2..0.3"
    assert out[3] == "  outputs: stall_force_n [N], no_load_speed_m_s [m/s]"
    assert out[4].startswith("sweep whole: complete, 5/5 variants done (3/3 chunks)")
    assert cli_main(["show", str(only), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    partial = shown["sweeps"][0]
    assert (partial["sweep"], partial["status"], partial["variants_done"],
            partial["n_variants"]) == ("partial", "incomplete", 3, 5)
    assert partial["inputs"]["preload_n"] == {"unit": "N", "n_values": 3, "min": 1.0, "max": 3.0}
    assert partial["outputs"] == {"stall_force_n": "N", "no_load_speed_m_s": "m/s"}

    _write_example(path)  # runs and a sweep in one archive: both listed
    _write_sweep(path, "beside", done_chunks=[1])
    assert cli_main(["show", str(path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].endswith("2 run(s), 0 fit(s), 1 sweep(s)")
    assert out[2].startswith("run-0001") and out[3].startswith("run-0002")
    assert out[4].startswith("sweep beside: incomplete, 2/5 variants done (1/3 chunks)")
