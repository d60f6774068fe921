"""One error path: every expected failure of every command is one ``labrig: error: ...`` line
naming the file or the instrument, exit status 2, no traceback (``--debug`` shows it), and
nothing already in the file is lost; Ctrl-C exits 130 and SIGTERM 143 after the safe state."""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from labrig import store
from labrig.bench.config import load_bench
from labrig.cli import main
from sweep_process import start_sweep, stop_after_first_chunk


def _archive(path: Path) -> Path:
    """A small archive with one complete preload run (no bench needed)."""
    with store.open(path, "a") as archive:
        w = archive.new_run("preload", {"preload_start_n": 1.0}, mode="sim",
                            bench_text=load_bench().text,
                            columns={"preload_n": "N", "velocity_m_s": "m/s"})
        w.add_point({"preload_n": 1.0, "velocity_m_s": 1e-3})
        w.finish("complete")
    return path


def _make(kind: str, tmp: Path) -> Path:
    """A bad archive path of class ``kind``."""
    path = tmp / f"{kind}.h5"
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "text":
        path.write_text("time,speed\n0,1\n")
    elif kind == "truncated":
        data = _archive(tmp / "whole.h5").read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif kind == "plain_hdf5":
        with h5py.File(path, "w") as f:
            f["x"] = [1, 2, 3]
    elif kind == "directory":
        path.mkdir()
    elif kind == "missing":
        pass
    else:
        raise AssertionError(kind)
    return path


@contextlib.contextmanager
def locked(path: Path):
    """Hold the file's lock as another writer (HDF5 uses flock, per open file)."""
    fd = os.open(path, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    try:
        yield path
    finally:
        os.close(fd)


@contextlib.contextmanager
def read_only(*paths: Path):
    """Make ``paths`` unwritable (chattr +i as root, who ignores the mode bits)."""
    if os.geteuid() == 0:
        if shutil.which("chattr") is None:
            pytest.skip("root without chattr: cannot make a file read-only")
        done = []
        try:
            for p in paths:
                if subprocess.run(["chattr", "+i", str(p)], capture_output=True).returncode:
                    pytest.skip("chattr +i not supported here")
                done.append(p)
            yield
        finally:
            for p in done:
                subprocess.run(["chattr", "-i", str(p)], capture_output=True)
    else:
        modes = {p: p.stat().st_mode for p in paths}
        for p in paths:
            p.chmod(0o555 if p.is_dir() else 0o444)
        try:
            yield
        finally:
            for p, m in modes.items():
                p.chmod(m)


def _check_error(capsys, code: int, *names: str) -> str:
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("labrig: error: "), err
    assert "Traceback" not in err, err
    for name in names:
        assert name in err, (name, err)
    return err


SWEEP_SPEC = Path(__file__).resolve().parents[1] / "data" / "sweeps" / "example.toml"
FAST = ["--set", "preload_step_n=5", "--set", "window_s=0.02", "--set", "settle_s=0.01"]


def _readers(path: Path, tmp: Path) -> dict[str, list[str]]:
    p = str(path)
    return {
        "show": ["show", p],
        "export": ["export", p, "--csv", str(tmp / "csv")],
        "fit": ["fit", p],
        "fit --no-write": ["fit", p, "--no-write"],
        "report": ["report", p, "--out", str(tmp / "rep")],
        "run --resume": ["run", "--resume", p, "--quiet"],
    }


def _writers(path: Path, tmp: Path) -> dict[str, list[str]]:
    csv = tmp / "speeds.csv"
    if tmp.is_dir():
        csv.write_text("f [kHz],A [um]\n1.0,0.0012\n2.0,0.0010\n")
    p = str(path)
    return {
        "run": ["run", "preload", "--sim", "--out", p, "--quiet", *FAST],
        "campaign": ["campaign", "--sim", "--out", p, "--quiet"],
        "import": ["import", str(csv), "--kind", "amplitude_frequency", "--out", p,
                   "--map", "f=frequency_hz", "--map", "A=amplitude_m", "--set", "vpp_v=100",
                   "--set", "offset_v=50", "--set", "preload_n=4"],
        "sweep": ["sweep", str(SWEEP_SPEC), "--out", p, "--progress", "none", "--no-dashboard"],
    }


READ_CLASSES = ["missing", "empty", "text", "truncated", "plain_hdf5", "directory"]
WRITE_CLASSES = ["text", "truncated", "plain_hdf5", "directory"]
EXPECT = {"missing": "no archive", "empty": "not an HDF5 file", "text": "not an HDF5 file",
          "truncated": "not a readable HDF5 file", "plain_hdf5": "not a labrig archive",
          "directory": "is a directory"}


@pytest.mark.parametrize("kind", READ_CLASSES)
@pytest.mark.parametrize("command", list(_readers(Path("x"), Path("t"))))
def test_reading_a_bad_file_is_one_error_line(command, kind, tmp_path, capsys):
    path = _make(kind, tmp_path)
    before = path.read_bytes() if path.is_file() else None
    code = main(_readers(path, tmp_path)[command])
    _check_error(capsys, code, str(path), EXPECT[kind])
    if before is not None:
        assert path.read_bytes() == before  # nothing lost


@pytest.mark.parametrize("kind", WRITE_CLASSES)
@pytest.mark.parametrize("command", list(_writers(Path("x"), Path("t"))))
def test_writing_onto_a_bad_file_is_one_error_line(command, kind, tmp_path, capsys):
    path = _make(kind, tmp_path)
    before = path.read_bytes() if path.is_file() else None
    code = main(_writers(path, tmp_path)[command])
    _check_error(capsys, code, str(path), EXPECT[kind])
    if before is not None:
        assert path.read_bytes() == before


@pytest.mark.parametrize("command", ["run", "campaign", "import", "sweep"])
def test_writing_where_no_file_can_be_created(command, tmp_path, capsys):
    target = Path("/sys/a.h5")
    code = main(_writers(target, tmp_path)[command])
    _check_error(capsys, code, "/sys/a.h5", "cannot create")


@pytest.mark.parametrize("command", ["show", "export", "fit", "report", "run --resume", "run",
                                     "campaign", "import", "sweep"])
def test_a_locked_archive_names_the_other_writer(command, tmp_path, capsys):
    path = _archive(tmp_path / "busy.h5")
    before = path.read_bytes()
    argv = {**_readers(path, tmp_path), **_writers(path, tmp_path)}[command]
    with locked(path):
        code = main(argv)
    _check_error(capsys, code, str(path), "locked by another process")
    assert path.read_bytes() == before


def test_read_only_archive_readers_work_writers_say_so(tmp_path, capsys):
    folder = tmp_path / "ro"
    folder.mkdir()
    path = _archive(folder / "done.h5")
    before = path.read_bytes()
    with read_only(path, folder):
        assert main(["show", str(path)]) == 0
        assert "1 run(s)" in capsys.readouterr().out
        err = _check_error(capsys, main(["fit", str(path)]), str(path), "read-only", "--no-write")
        err = _check_error(capsys, main(["report", str(path)]), "done-report", "--out")
        _check_error(capsys, main(["export", str(path), "--csv", str(folder / "csv")]),
                     str(folder / "csv"))
        for command in ("run", "campaign", "import", "sweep"):
            _check_error(capsys, main(_writers(path, tmp_path)[command]), str(path),
                         "read-only")
        _check_error(capsys, main(["run", "--resume", str(path), "--quiet"]), str(path))
        _check_error(capsys, main(_writers(folder / "new.h5", tmp_path)["run"]),
                     str(folder / "new.h5"), "cannot create")
    assert path.read_bytes() == before
    assert "Traceback" not in err


# -- bad arguments and spec files of sweep, show and export (a stranger following the README) --

def _spec(tmp: Path, old: str, new: str) -> Path:
    """The example sweep spec with one edit (a typo)."""
    text = SWEEP_SPEC.read_text()
    assert old in text
    path = tmp / "typo.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def _sweep(spec: Path | str, out: Path, *extra: str) -> list[str]:
    return ["sweep", str(spec), "--out", str(out), "--progress", "none", "--no-dashboard", *extra]


BAD_ARGUMENTS = {
    # case: (argv from (tmp, out archive, archive with one run), names the message must hold)
    "sweep: no spec file": (lambda t, o, a: _sweep(t / "nosuch.toml", o),
                            ["sweep spec", "nosuch.toml", "does not exist"]),
    "sweep: spec is a directory": (lambda t, o, a: _sweep(t, o),
                                   ["sweep spec", str(Path("x")), "is a directory", "TOML file"]),
    "sweep: spec not TOML": (lambda t, o, a: _sweep(_write(t / "s.toml", "a,b\n1,2\n"), o),
                             ["s.toml", "not valid TOML", "line 1"]),
    "sweep: spec binary": (lambda t, o, a: _sweep(_write(t / "s.toml", b"\x89HDF\r\n\xff"), o),
                           ["s.toml", "not UTF-8 text"]),
    "sweep: spec is an HDF5 file": (lambda t, o, a: _sweep(a, o), ["one.h5", "not UTF-8 text"]),
    "sweep: typo'd key": (lambda t, o, a: _sweep(_spec(t, "\nchunk = ", "\nchunck = "), o),
                          ["typo.toml", "sweep.chunck", "allowed: chunk,"]),
    "sweep: typo'd table": (lambda t, o, a: _sweep(_spec(t, "[fixed]", "[fixd]"), o),
                            ["typo.toml", "'fixd'", "allowed: [sweep], [fixed], [inputs]"]),
    "sweep: typo'd input kind": (lambda t, o, a: _sweep(_spec(t, "log_grid = [", "log_gird = ["), o),
                                 ["typo.toml", "inputs.k3_n_per_m.log_gird",
                                  "allowed: grid, log_grid, values"]),
    "sweep: typo'd input name": (lambda t, o, a: _sweep(_spec(t, "\nmu = {", "\nmew = {"), o),
                                 ["typo.toml", "unknown parameter 'mew'", "allowed:"]),
    "sweep: typo'd output": (lambda t, o, a: _sweep(_spec(t, '"efficiency"', '"eficiency"'), o),
                             ["typo.toml", "unknown output 'eficiency'", "efficiency"]),
    "sweep: --workers -1": (lambda t, o, a: _sweep(SWEEP_SPEC, o, "--workers", "-1"),
                            ["--workers = -1", "integer >= 1"]),
    "sweep: --workers 0": (lambda t, o, a: _sweep(SWEEP_SPEC, o, "--workers", "0"),
                           ["--workers = 0", "integer >= 1"]),
    "sweep: --workers two": (lambda t, o, a: _sweep(SWEEP_SPEC, o, "--workers", "two"),
                             ["--workers", "'two' is not an integer", "labrig sweep --help"]),
    "sweep: --workers with --scheduler": (
        lambda t, o, a: _sweep(SWEEP_SPEC, o, "--workers", "2", "--scheduler", "tcp://h:1"),
        ["--workers", "--scheduler"]),
    "sweep: --resume, no archive": (lambda t, o, a: _sweep(SWEEP_SPEC, o, "--resume"),
                                    ["--resume", "no archive at", "out.h5", "without --resume"]),
    "sweep: --resume, no such sweep": (lambda t, o, a: _sweep(SWEEP_SPEC, a, "--resume"),
                                       ["--resume", "one.h5", "no sweep 'example'",
                                        "without --resume"]),
    "export: --csv is a file": (lambda t, o, a: ["export", str(a), "--csv",
                                                 str(_write(t / "f.csv", "x\n"))],
                                ["--csv", "f.csv", "is a file", "directory"]),
    "export: --run not in the file": (lambda t, o, a: ["export", str(a), "--csv", str(t / "c"),
                                                       "--run", "run-0009"],
                                      ["run-0009", "one.h5", "runs: run-0001"]),
    "show: no file argument": (lambda t, o, a: ["show"], ["show", "required", "file"]),
}


def _write(path: Path, data: str | bytes) -> Path:
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    return path


@pytest.mark.parametrize("case", list(BAD_ARGUMENTS))
def test_bad_sweep_show_export_arguments_are_one_error_line(case, tmp_path, capsys):
    argv_of, names = BAD_ARGUMENTS[case]
    out = tmp_path / "out.h5"
    one = _archive(tmp_path / "one.h5")
    before = one.read_bytes()
    argv = argv_of(tmp_path, out, one)
    names = [str(tmp_path) if n == str(Path("x")) else n for n in names]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own refusals exit from parse_args
        code = exc.code
    captured = capsys.readouterr()
    err = captured.err
    assert code == 2, err
    assert err.startswith("labrig: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err, err
    for name in names:
        assert name in err, (name, err)
    assert captured.out == ""  # refused before the sweep's first line
    assert not out.exists()  # nothing created
    assert one.read_bytes() == before


def test_debug_shows_the_traceback(tmp_path, capsys):
    path = _make("text", tmp_path)
    assert main(["--debug", "show", str(path)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and "labrig: error: " in err


# -- instruments -------------------------------------------------------------------------------

def _bench_pointing_at(tmp_path: Path, visa: str, serial: str) -> Path:
    text = load_bench().text
    for key, value in (('resource = "sim"', f'resource = "{visa}"'),
                       ('controller = "sim"', f'controller = "{serial}"'),
                       ('scope = "sim"', f'scope = "{visa}"'),
                       ('port = "sim"', f'port = "{serial}"'),
                       ('kind = "simulated"', 'kind = "terminal"')):  # a person at a real bench
        text = text.replace(key, value)
    path = tmp_path / "lab.toml"
    path.write_text(text)
    return path


@contextlib.contextmanager
def garbage_server():
    """A TCP server that answers every line with bytes no instrument sends."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    stop = threading.Event()

    def serve() -> None:
        srv.settimeout(0.2)
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except OSError:
                continue
            conn.settimeout(0.2)
            with conn:
                while not stop.is_set():
                    try:
                        data = conn.recv(4096)
                    except socket.timeout:
                        continue
                    except OSError:
                        break
                    if not data:
                        break
                    try:
                        conn.sendall(b"\xff\xfe garbage \x01\n" * data.count(b"\n"))
                    except OSError:  # the driver hung up on the garbage: as it should
                        break

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield srv.getsockname()[1]
    finally:
        stop.set()
        thread.join(timeout=5)
        srv.close()


INSTRUMENT_COMMANDS = {
    "bench check": lambda b, t: ["bench", "check", "--bench", str(b)],
    "run": lambda b, t: ["run", "preload", "--bench", str(b), "--out", str(t / "o.h5"), "--quiet"],
    "campaign": lambda b, t: ["campaign", "--bench", str(b), "--out", str(t / "o.h5"), "--quiet"],
}


@pytest.mark.parametrize("command", list(INSTRUMENT_COMMANDS))
def test_unreachable_instrument_is_named(command, tmp_path, capsys):
    bench = _bench_pointing_at(tmp_path, "TCPIP0::127.0.0.1::1::SOCKET", "/dev/no-such-port")
    code = main(INSTRUMENT_COMMANDS[command](bench, tmp_path))
    _check_error(capsys, code, "[generator]", "cannot reach")
    assert not (tmp_path / "o.h5").exists()


@pytest.mark.timeout(120)
@pytest.mark.parametrize("command", list(INSTRUMENT_COMMANDS))
def test_misbehaving_instrument_is_named(command, tmp_path, capsys):
    with garbage_server() as port:
        # serial instruments on pyserial's loopback: they echo every command back
        bench = _bench_pointing_at(tmp_path, f"TCPIP0::127.0.0.1::{port}::SOCKET", "loop://")
        code = main(INSTRUMENT_COMMANDS[command](bench, tmp_path))
    _check_error(capsys, code, "generator")
    assert not (tmp_path / "o.h5").exists()


def test_bench_file_limits_and_other_commands(tmp_path, capsys):
    text = load_bench().text.replace("voltage_max_v = 120.0", "voltage_max_v = 500.0")
    bad = tmp_path / "wide.toml"
    bad.write_text(text)
    out = tmp_path / "o.h5"
    _check_error(capsys, main(["run", "preload", "--bench", str(bad), "--out", str(out)]),
                 "[stacks]", "[amplifier]")
    _check_error(capsys, main(["bench", "check", "--bench", str(tmp_path / "nope.toml")]),
                 "nope.toml")
    _check_error(capsys, main(["model", "summary", "--preset", "no-such-motor",
                               "--no-time-domain"]), "no-such-motor")
    assert not out.exists()
    assert main(["bench", "models"]) == 0
    assert "[generator]" in capsys.readouterr().out


# -- drive levels before the run exists ----------------------------------------------------------

def test_drive_outside_the_stack_limits_is_refused_before_the_run_exists(tmp_path, capsys):
    out = tmp_path / "o.h5"
    code = main(["run", "preload", "--sim", "--out", str(out), "--quiet",
                 "--set", "vpp_v=140", "--set", "offset_v=60"])
    _check_error(capsys, code, "vpp_v = 140", "offset_v = 60", "[-10, 130] V",
                 "allowed stack range [-20, 120] V")
    assert not out.exists()  # a refused run writes nothing


def test_campaign_checks_every_protocol_before_the_first_run(tmp_path, capsys):
    text = load_bench().text.replace("voltage_max_v = 120.0", "voltage_max_v = 90.0")
    narrow = tmp_path / "narrow.toml"
    narrow.write_text(text)
    out = tmp_path / "c.h5"
    code = main(["campaign", "--bench", str(narrow), "--out", str(out), "--quiet"])
    _check_error(capsys, code, "amplitude_frequency", "[0, 100] V")
    assert not out.exists()


def test_engine_refuses_levels_before_new_run(tmp_path):
    from labrig.bench import connect
    from labrig.protocols import get
    from labrig.runner.engine import RunEngine

    proto = get("frequency_speed").from_values({"vpp_v": 140.0, "offset_v": 60.0})
    with connect(seed=1) as bench, store.open(tmp_path / "e.h5", "a") as archive:
        with pytest.raises(ValueError, match="frequency_speed: parameters vpp_v = 140"):
            RunEngine(bench, archive, progress=False).run(proto)
        assert len(archive) == 0


# -- signals (subprocesses: the real handlers) -----------------------------------------------------

CHILD = textwrap.dedent("""
    import sys
    from labrig.runner import engine
    _emit = engine.RunEngine._emit
    def emit(self, event):
        _emit(self, event)
        if event.kind == "point":
            print("point", event.index, flush=True)
    engine.RunEngine._emit = emit
    from labrig.cli import main
    sys.exit(main(sys.argv[1:]))
""")



def _start_long_run(path, **popen) -> subprocess.Popen:
    """A many-point preload run on --sim (CHILD prints "point N" as each is measured)."""
    return subprocess.Popen([sys.executable, "-c", CHILD, "run", "preload", "--sim", "--quiet",
                             "--out", str(path), "--set", "preload_step_n=0.1",
                             "--set", "window_s=0.05", "--set", "settle_s=0.01"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def _points_seen(proc: subprocess.Popen, n: int, timeout_s: float = 180) -> int:
    """Read ``proc``'s output until ``n`` more points are measured (or it ends, or the
    timeout); returns how many were."""
    deadline = time.monotonic() + timeout_s
    got = 0
    while got < n and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        got += line.startswith("point")
    return got

@pytest.mark.timeout(240)
@pytest.mark.parametrize("sig, status, reason", [(signal.SIGINT, 130, "interrupted (Ctrl-C)"),
                                                 (signal.SIGTERM, 143, "terminated (SIGTERM)")])
def test_ctrl_c_and_sigterm_exit_130_and_143_after_the_safe_state(sig, status, reason, tmp_path):
    path = tmp_path / "sig.h5"
    proc = _start_long_run(path)
    assert _points_seen(proc, 2) == 2
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == status, err
    assert f"aborted: {reason}" in err and "Traceback" not in err
    with store.open(path, "r") as archive:
        (run,) = archive.runs
        assert run.status == "aborted"
        assert run.n_points >= 2
        assert "safe state problems" not in run.traceback


@pytest.mark.timeout(240)
def test_a_run_started_with_ctrl_c_ignored_keeps_running_and_sigterm_still_stops_it(tmp_path):
    """``labrig run ... &`` from a shell without job control starts with SIGINT ignored; the
    run keeps it ignored, as the sweep and Unix programs do, and SIGTERM still ends it after
    the safe state (exit 143)."""
    path = tmp_path / "ign.h5"
    proc = _start_long_run(path, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    for sent in (signal.SIGINT, signal.SIGTERM):
        assert _points_seen(proc, 2) == 2, (sent, proc.poll())
        proc.send_signal(sent)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "aborted: terminated (SIGTERM)" in err and "Traceback" not in err
    with store.open(path, "r") as archive:
        (run,) = archive.runs
        assert run.status == "aborted" and run.n_points >= 4


SLOW_SWEEP = """
[sweep]
name = "slow"
outputs = ["no_load_speed_m_s"]
chunk = 1
# about a second of simulation per chunk on an idle machine, so that Ctrl-C after the first
# chunk lands before the last (400 cycles let all 16 finish within the signal's delivery)
settle_cycles = 40000
measure_cycles = 30
steps_per_cycle = 200

[fixed]
mover_mass_kg = 0.05

[inputs]
preload_n = { values = [3.0, 4.0, 5.0, 6.0] }
mu = { values = [0.25, 0.3, 0.35, 0.4] }
"""


def test_a_process_the_suite_starts_is_stopped_by_ctrl_c():
    """The signal tests send SIGINT as a terminal does. A shell without job control (``make
    test &``, a CI runner's script) starts pytest with SIGINT ignored, which every process
    started from it inherits: a ``labrig sweep`` then ran to the end (issue 18's lost Ctrl-C)
    unless tests/conftest.py restores the handler. Python stopped by SIGINT dies of it."""
    done = subprocess.run([sys.executable, "-c",
                           "import os, signal; os.kill(os.getpid(), signal.SIGINT)"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == -signal.SIGINT, (done.returncode, done.stderr)
    assert "KeyboardInterrupt" in done.stderr


@pytest.mark.timeout(240)
def test_ctrl_c_in_the_middle_of_a_sweep_exit_130_incomplete_no_traceback(tmp_path):
    """Ctrl-C at a terminal signals the whole process group (the Dask workers too): one line
    per outcome, no worker's KeyboardInterrupt traceback, the sweep left resumable."""
    spec = tmp_path / "slow.toml"
    spec.write_text(SLOW_SWEEP)
    out = tmp_path / "slow.h5"
    code, err = stop_after_first_chunk(start_sweep(spec, out), signal.SIGINT)  # as a terminal
    assert code == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert err.strip().splitlines()[-1] == "labrig: interrupted (Ctrl-C)", err
    assert f"--out {out} --resume continues" in err
    with h5py.File(out, "r") as f:
        g = f["sweeps/slow"]
        assert g.attrs["status"] == "incomplete"
        assert 1 <= int(g["chunks/done"][...].sum()) < 16


# -- a sweep variant that raises on a Dask worker ---------------------------------------------

#: three variants, one per chunk; the third's supply rails cross (V- = 200 V above V+ = 150 V),
#: which only the variant's own power calculation, on the worker, finds. The resonance needs no
#: time-domain simulation: the two good chunks take well under a second each.
RAILS_CROSS = """
[sweep]
name = "rails"
motor = "paper"
outputs = ["resonance_hz"]
chunk = 1

[fixed]
supply_max_v = 150.0

[inputs]
supply_min_v = { values = [0.0, 100.0, 200.0] }
"""
RAILS_LINE = ("labrig: error: sweep variant 2 (supply_min_v = 200 V) failed on a worker: "
              "ValueError: supply_max_v = 150.0 V must be above supply_min_v = 200.0 V")


@pytest.mark.timeout(240)
def test_a_variant_failing_on_a_worker_is_one_line_exit_2_the_rest_kept(tmp_path):
    """Through the command line in a process of its own (an embedded LocalCluster of worker
    processes): the variant, its inputs with units and the worker's exception on one line,
    exit 2, no traceback (not even the worker's own log of it); the sweep is stored ``failed``
    with the two finished chunks and the worker's traceback."""
    spec = _write(tmp_path / "rails.toml", RAILS_CROSS)
    out = tmp_path / "rails.h5"
    proc = subprocess.run([sys.executable, "-m", "labrig", "sweep", str(spec), "--out", str(out),
                           "--workers", "1", "--no-dashboard", "--progress", "none"],
                          capture_output=True, text=True, timeout=200,
                          cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().splitlines() == [RAILS_LINE], proc.stderr
    with h5py.File(out, "r") as f:
        g = f["sweeps/rails"]
        assert g.attrs["status"] == "failed"
        assert list(g["chunks/done"][...]) == [1, 1, 0]
        error = str(g.attrs["traceback"])
        assert "worker traceback:" in error and "in input_powers_w" in error
    # the finished variants hold the first longitudinal mode, the same for every rail
    import labrig.sweep as sweep
    from labrig.physics import longitudinal
    from labrig.physics.params import load_motor

    res = sweep.read(out, "rails")["outputs"]["resonance_hz"]
    first_mode = float(longitudinal.modes(load_motor("paper"))[0][0])
    assert res[:2] == pytest.approx([first_mode] * 2, rel=1e-12) and np.isnan(res[2])


@pytest.mark.timeout(240)
def test_debug_adds_the_worker_traceback_and_any_exception_type_is_named(tmp_path, capfd):
    """In-process, on a real LocalCluster: ``--debug`` prints the client's traceback and the
    worker's (where the variant raised), the last line still the one error line; and an
    exception of any type on a worker (here a TypeError from a malformed ``sim`` setting that
    only the library API can pass) is named in the one line, not reported as a bug."""
    import dataclasses

    from labrig import errors
    from labrig.sweep.execute import local_cluster, run_sweep
    from labrig.sweep.spec import parse_spec
    from dask.distributed import Client

    spec = _write(tmp_path / "rails.toml", RAILS_CROSS)
    wire = tmp_path / "wire.log"
    code = main(["sweep", str(spec), "--out", str(tmp_path / "a.h5"), "--workers", "1",
                 "--no-dashboard", "--progress", "none", "--debug", "--wire-log", str(wire)])
    err = capfd.readouterr().err
    assert code == 2, err
    assert err.strip().splitlines()[-1] == RAILS_LINE
    client_part, worker_part = err.split("\nworker traceback:\n")
    assert "Traceback" in client_part and "WorkerFailed" in client_part
    assert "in input_powers_w" in worker_part and "raise ValueError" in worker_part
    # the wire log: the two chunks done, the failed variant and its worker's traceback
    log = wire.read_text()
    assert "INFO  labrig.sweep sweep rails: chunk 0 done: variants 0-0" in log
    assert "INFO  labrig.sweep sweep rails: chunk 1 done: variants 1-1" in log
    assert f"INFO  labrig.sweep sweep rails: chunk 2: {RAILS_LINE[len('labrig: error: '):]}" in log
    assert "DEBUG labrig.sweep sweep rails: chunk 2: worker traceback:" in log

    bad = dataclasses.replace(parse_spec(RAILS_CROSS.replace("[0.0, 100.0, 200.0]", "[0.0]")),
                              sim={"steps_per_cycle": [400]}, outputs=("no_load_speed_m_s",))
    cluster = local_cluster(1, dashboard=False)
    try:
        with Client(cluster) as client:
            with pytest.raises(errors.WorkerFailed) as caught:
                run_sweep(bad, tmp_path / "b.h5", client=client, progress="none")
    finally:
        cluster.close()
    line = errors.describe(caught.value)
    assert line.startswith("sweep variant 0 (supply_min_v = 0 V) failed on a worker: "
                           "TypeError: int() argument must be"), line
    assert "\n" not in line and "in _sim_kwargs" in caught.value.worker_traceback
