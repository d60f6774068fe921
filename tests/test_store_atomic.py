"""Atomic archive writes, checksums, ``labrig check``, the lock before the bench, outputs that
cannot hold an archive, and errors at start-up (issue 18)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import zlib
from pathlib import Path

import h5py
import numpy as np
import pytest

import tests.hostile as H
from labrig import cli, store
from labrig.store import faults

ROOT = Path(__file__).resolve().parent.parent


def _kill_at(label_part: str, script: str, path: Path, tmp_path: Path
             ) -> subprocess.CompletedProcess:
    """Run ``script`` (``{path}``: the archive) on a copy of ``path`` to find the first write
    step whose label contains ``label_part``, then on ``path`` with SIGKILL at that step."""
    counter, probe_path = tmp_path / "steps.txt", tmp_path / "probe.h5"
    if path.exists():
        H.copy(path, probe_path)
    probe = ("import labrig.store.faults as F\nsteps = []\nF.hook = steps.append\n"
             + script.format(path=str(probe_path))
             + f"\nopen({str(counter)!r}, 'w').write('\\n'.join(steps))\n")
    subprocess.run([sys.executable, "-c", probe], check=True, cwd=ROOT, capture_output=True,
                   timeout=120)
    steps = counter.read_text().splitlines()
    n = next(i for i, s in enumerate(steps, 1) if label_part in s)
    return subprocess.run([sys.executable, "-c", script.format(path=str(path))], cwd=ROOT,
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, faults.ENV: f"{n}:kill"})


def test_killed_write_fit_leaves_fits_readable(tmp_path):
    """SIGKILL inside write_fit, just before the built fit is moved to its place (the file then
    holds it in /.staging): show, check and the fits list still work; the half-built fit is
    listed, and --repair moves it to lost+found with a note."""
    path = tmp_path / "a.h5"
    with store.open(path, "a") as a:
        H.write_complete_run(a)
        H.write_fit(a)
    script = ("from labrig import store\nimport tests.hostile as H\n"
              "with store.open({path!r}, 'a') as a:\n    H.write_fit(a, 'fit-0002')\n")
    proc = _kill_at("publish /fits/fit-0002", script, path, tmp_path)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    with store.open(path) as a:
        assert [f["name"] for f in a.fits()] == ["fit-0001"]
        assert a.half_built() == ["/.staging/fits/fit-0002"]
    rc, out, err, _ = H.run_cli(["show", str(path)])
    assert rc == 0 and "half-built /.staging/fits/fit-0002" in out, err
    rc, out, err, _ = H.run_cli(["check", str(path)])
    assert rc == 2 and "half-built  /.staging/fits/fit-0002" in out
    assert err.count("\n") == 1 and err.startswith("labrig: error:")
    rc, out, err, _ = H.run_cli(["check", "--repair", str(path)])
    assert rc == 0, err
    with h5py.File(path, "r") as f:
        moved = f["lost+found/.staging~fits~fit-0002"]
        assert moved.attrs["lost_original_path"] == "/.staging/fits/fit-0002"
        assert "half-built" in moved.attrs["lost_reason"]
        assert "model_version" in moved.attrs   # the half-built data is kept, not deleted
    # the name is free again: the next fit of that name is stored whole
    with store.open(path, "a") as a:
        H.write_fit(a, "fit-0002")
        assert [f["name"] for f in a.fits()] == ["fit-0001", "fit-0002"]
    assert H.run_cli(["check", str(path)])[0] == 0


def test_killed_import_leaves_no_incomplete_run(tmp_path):
    """SIGKILL at the 200th of 500 imported points: no `incomplete` imported run appears (the
    run is built out of sight), --resume says there is nothing to resume, a new import works."""
    path = tmp_path / "a.h5"
    csv = tmp_path / "lab.csv"
    csv.write_text("preload_n,velocity_m_s,velocity_sigma_m_s,frequency_hz,vpp_v,offset_v\n"
                   + "".join(f"{1 + i * 0.01},0.01,1e-4,2500,100,50\n" for i in range(500)))
    with store.open(path, "a") as a:
        H.write_complete_run(a)
    script = ("from labrig.cli import main\n"
              f"main(['import', {str(csv)!r}, '--kind', 'preload', '--out', " "{path!r}])\n")
    proc = _kill_at("point 200 of run-0002", script, path, tmp_path)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    with store.open(path) as a:
        assert a.run_names == ["run-0001"]
        assert a.half_built() == ["/.staging/runs/run-0002"]
    rc, _, err, _ = H.run_cli(["run", "--resume", str(path)])
    assert rc == 2 and "no interrupted run to resume" in err
    rc, _, err, _ = H.run_cli(["import", str(csv), "--kind", "preload", "--out", str(path)])
    assert rc == 0, err
    with store.open(path) as a:
        assert a.run_names == ["run-0001", "run-0002"]
        assert a.run("run-0002").n_points == 500 and a.run("run-0002").status == "complete"
        assert a.half_built() == []   # the leftover was moved aside by the new import
        assert "lost+found" in a.h5


def _checksum_by_hand(row: bytes) -> int:
    """The layout's row checksum, from its definition in docs/archive-layout.md."""
    words = [int.from_bytes(row[i:i + 8], "little") for i in range(0, len(row) - 8, 8)]
    weights = [((j + 1) * 0x9E3779B97F4A7C15 % 2**64) | 1 for j in range(len(words))]
    return sum(w * x for w, x in zip(weights, words)) % 2**64


def test_row_checksums_match_the_layout_and_catch_a_flipped_byte(tmp_path):
    path = tmp_path / "a.h5"
    with store.open(path, "a") as a:
        H.write_complete_run(a, n=5)
    with h5py.File(path, "r") as f:
        rows = f["runs/run-0001/points"][()]
        assert rows.dtype.names[-1] == "row_checksum"
        for row in rows:
            assert int(row["row_checksum"]) == _checksum_by_hand(row.tobytes())
    with store.open(path) as a:
        run = a.run("run-0001")
        assert run.verify().state == "ok" and "row_checksum" not in run.points.columns
    H._flip_points("/runs/run-0001")(path)
    for command in (["show", str(path)], ["check", str(path)], ["export", str(path), "--csv",
                                                                 str(tmp_path / "c")]):
        rc, _, err, _ = H.run_cli(command)
        assert rc == 2 and "/runs/run-0001/points" in err and "row_checksum" in err, (command,
                                                                                       err)


def test_archive_without_checksums_still_reads(tmp_path):
    """An archive written before row checksums: read and resumed as before; `check` says
    "no checksum", not damage."""
    path = tmp_path / "old.h5"
    with store.open(path, "a") as a:
        H.write_complete_run(a, n=3)
    with h5py.File(path, "r+") as f:   # the points table as an older labrig wrote it
        old = f["runs/run-0001/points"]
        names = [n for n in old.dtype.names if n != "row_checksum"]
        dtype = np.dtype([(n, old.dtype[n]) for n in names])
        rows, units = old[()], old.attrs["units"]
        del f["runs/run-0001/points"]
        new = f["runs/run-0001"].create_dataset("points", shape=(3,), maxshape=(None,),
                                                chunks=(64,), dtype=dtype)
        for n in names:
            new[n] = rows[n]
        new.attrs["units"] = units
        f["runs/run-0001"].attrs["status"] = "aborted"
    with store.open(path) as a:
        assert a.run("run-0001").points["preload_n"].tolist() == [1.0, 2.0, 3.0]
    rc, out, _, _ = H.run_cli(["check", str(path)])
    assert rc == 0 and "no checksum /runs/run-0001/points" in out
    with store.open(path, "a") as a:
        w = a.resume("run-0001")
        w.add_point(H.preload_row(3))
        w.finish("complete")
    with store.open(path) as a:
        run = a.run("run-0001")
        assert run.verify().state == "no checksum" and run.n_points == 4


def test_killed_point_then_resume_verifies(tmp_path):
    """SIGKILL while a point is being appended, then resume: the checksum is rebuilt."""
    path = tmp_path / "a.h5"
    script = ("from labrig import store\nimport tests.hostile as H\n"
              "with store.open({path!r}, 'a') as a:\n"
              "    w = a.new_run('preload', {{}}, mode='bench', columns=H.PRELOAD_COLUMNS)\n"
              "    for i in range(6):\n        w.add_point(H.preload_row(i))\n")
    proc = _kill_at("point 4 of", script, path, tmp_path)
    assert proc.returncode == -signal.SIGKILL
    rc, out, _, _ = H.run_cli(["check", str(path)])
    assert rc == 0 and "incomplete  /runs/run-0001: 4 points" in out
    with store.open(path, "a") as a:
        w = a.resume("run-0001")
        w.add_point(H.preload_row(9))
        w.finish("complete")
    with store.open(path) as a:
        run = a.run("run-0001")
        assert run.verify().state == "ok" and run.points["preload_n"].tolist()[-1] == 10.0


# --- the lock before the bench ------------------------------------------------------------
@pytest.fixture
def locked_archive(tmp_path):
    """An archive held open for writing (its HDF5 lock) by another process."""
    path = tmp_path / "held.h5"
    with store.open(path, "a") as a:
        H.write_complete_run(a, n=2)
        a.new_run("preload", {}, mode="sim", columns=H.PRELOAD_COLUMNS).add_point(
            H.preload_row(0))   # an interrupted run, for --resume
    holder = subprocess.Popen([sys.executable, "-c", "import h5py, sys, time\n"
                               "f = h5py.File(sys.argv[1], 'a')\nprint('held', flush=True)\n"
                               "time.sleep(120)\n", str(path)], stdout=subprocess.PIPE,
                              text=True)
    assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
    try:
        yield path
    finally:
        holder.kill()
        holder.wait()


class _ObservedConnect:
    """Calls the real ``connect`` and records it; ``stop`` raises Ctrl-C right after (the
    positive control: a run that gets that far has connected)."""

    def __init__(self, real, stop: bool = False):
        self.real, self.stop, self.calls = real, stop, 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        bench = self.real(*args, **kwargs)
        if self.stop:
            bench.close()
            raise KeyboardInterrupt
        return bench


@pytest.mark.parametrize("command", ["run", "campaign", "resume"])
def test_second_writer_never_touches_the_bench(command, locked_archive, tmp_path, monkeypatch):
    import labrig.bench
    import labrig.bench.bench

    path = locked_archive
    observed = _ObservedConnect(labrig.bench.bench.connect)
    monkeypatch.setattr(labrig.bench, "connect", observed)
    monkeypatch.setattr(labrig.bench.bench, "connect", observed)
    log = tmp_path / "wire.log"
    argv = {"run": ["run", "preload", "--sim", "--out", str(path)],
            "campaign": ["campaign", "--sim", "--out", str(path)],
            "resume": ["run", "--resume", str(path), "--sim"]}[command]
    rc, _, err, _ = H.run_cli(argv + ["--quiet", "--wire-log", str(log)])
    assert rc == 2 and "locked" in err, err
    assert observed.calls == 0
    wire = log.read_text() if log.exists() else ""
    assert "labrig.wire." not in wire


def test_api_run_refused_before_the_engine_touches_the_bench(locked_archive, tmp_path):
    import labrig
    from labrig import wirelog
    from labrig.errors import ArchiveLocked

    log = tmp_path / "wire.log"
    with labrig.open_bench(sim=True) as bench:
        with wirelog.record(log):
            with pytest.raises(ArchiveLocked):
                labrig.run("preload", bench, out=locked_archive, progress=False)
    wire = log.read_text() if log.exists() else ""
    assert "labrig.wire." not in wire


def test_connect_observation_sees_a_run_that_is_not_locked_out(tmp_path, monkeypatch):
    """Positive control of the test above: unlocked, the run connects (bytes on the wire)."""
    import labrig.bench

    observed = _ObservedConnect(labrig.bench.connect, stop=True)
    monkeypatch.setattr(labrig.bench, "connect", observed)
    log = tmp_path / "wire.log"
    out = tmp_path / "free.h5"
    rc, _, err, _ = H.run_cli(["run", "preload", "--sim", "--out", str(out), "--quiet",
                               "--wire-log", str(log)])
    assert rc == 130 and observed.calls == 1, err
    assert "labrig.wire." in log.read_text()
    assert not out.exists()   # the archive it created holds nothing: removed again


# --- outputs that cannot hold an archive, names before work, start-up -------------------
@pytest.mark.parametrize("out", ["/dev/null", "/dev/full", "/proc/version", "fifo"])
def test_outputs_that_cannot_hold_an_archive(out, tmp_path):
    if out == "fifo":
        out = str(tmp_path / "fifo")
        os.mkfifo(out)
    rc, stdout, err, _ = H.run_cli(["run", "preload", "--sim", "--out", out, "--quiet"])
    assert rc == 2 and "complete" not in stdout
    assert err.count("\n") == 1 and err.startswith(f"labrig: error: {out} ")
    assert "regular" in err or "kernel interface" in err


def test_fit_name_is_checked_before_the_fit(tmp_path):
    path = tmp_path / "a.h5"
    with store.open(path, "a") as a:
        H.write_complete_run(a)
    rc, out, err, _ = H.run_cli(["fit", str(path), "--name", "a/b", "-v"])
    assert rc == 2 and "--name: fit name 'a/b' is not allowed" in err
    assert "labrig fit:" not in err and out == ""   # no pass of the fit was logged


def test_ctrl_c_while_the_parser_is_built(monkeypatch):
    real = cli.build_parser

    def interrupted_build():
        signal.raise_signal(signal.SIGINT)   # a real SIGINT, delivered inside start-up
        return real()

    monkeypatch.setattr(cli, "build_parser", interrupted_build)
    rc, _, err, escaped = H.run_cli(["show", "x.h5"])
    assert (rc, escaped) == (130, False)
    assert err == "labrig: interrupted (Ctrl-C)\n"


def test_multiline_os_errors_become_one_line():
    from labrig.errors import describe

    exc = OSError("Unable to synchronously create file (unable to open file: name = "
                  "'/x', errno = 28)\n  extra line")
    assert describe(exc) == ("Unable to synchronously create file (unable to open file: name "
                             "= '/x', errno = 28) extra line")


def test_json_listing_names_half_built_and_damage(tmp_path):
    path = tmp_path / "a.h5"
    with store.open(path, "a") as a:
        H.write_complete_run(a)
        g = a.h5.require_group("/.staging/runs").create_group("run-0002")
        g.attrs["protocol"] = "preload"
    H._set("/runs/run-0001", "status", np.int64(4))(path)
    rc, out, err, _ = H.run_cli(["show", str(path), "--json"])
    listing = json.loads(out)
    assert rc == 2 and listing["half_built"] == ["/.staging/runs/run-0002"]
    assert listing["damaged"][0]["path"] == "/runs/run-0001.attrs['status']"
    assert "damaged archive" not in out and err.startswith("labrig: error:")


def test_resume_refuses_points_that_fail_their_checksum(tmp_path):
    from labrig.errors import ArchiveDamaged

    path = tmp_path / "a.h5"
    with store.open(path, "a") as a:
        w = a.new_run("preload", {}, mode="bench", columns=H.PRELOAD_COLUMNS)
        for i in range(3):
            w.add_point(H.preload_row(i))
    H._flip_points("/runs/run-0001")(path)
    with store.open(path, "a") as a:
        with pytest.raises(ArchiveDamaged, match=r"/runs/run-0001/points: 1 of 3 rows"):
            a.resume("run-0001")
        assert a.run("run-0001").status == "incomplete"   # nothing was changed
