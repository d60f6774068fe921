"""A campaign over the wire: `labrig sim serve` serves the instruments (TCP, pty) and the bench's
mechanics (a control port); the bench file it writes runs the five protocols with no one at the
bench, and gives the points `--sim` gives within the emulators' noise, on the wall clock and on
the served world's own clock (`sim serve --clock served`), whose time advances as the bench's
waits say. A terminal operator on the served bench moves the served screw when the person
confirms."""

import io
import sys
import tomllib
from importlib import resources

import numpy as np
import pytest

from labrig import store
from labrig.bench import connect
from labrig.bench.config import load_bench
from labrig.bench.operator import ServedHands, TerminalOperator
from labrig.campaign import run_campaign
from labrig.cli import main
from labrig.sim.hands import HandsEmulator
from labrig.transport import LoopbackTransport
from served_process import sim_serve

pytestmark = pytest.mark.timeout(600)

#: a short campaign: every protocol, few points, short windows (shared with the benchmark)
SHORT = tomllib.loads((resources.files("labrig.data.examples") / "rehearsal-short.toml")
                      .read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    with sim_serve(tmp_path_factory.mktemp("served"), expect="operator") as served:
        yield served


@pytest.fixture(scope="module")
def served_clock(tmp_path_factory):
    with sim_serve(tmp_path_factory.mktemp("served-clock"), expect="operator",
                   clock="served") as served:
        yield served


def _points(archive_path):
    with store.open(archive_path) as archive:
        return {r.protocol: (r.status, r.points) for r in archive.runs}


def test_the_written_bench_names_a_served_operator_on_the_control_port(served):
    resources, bench_file = served
    config = load_bench(bench_file)
    assert config["operator"]["kind"] == "served"
    assert config["operator"]["control"] == resources["operator"]
    assert resources["operator"].startswith("TCPIP0::127.0.0.1::")


def test_a_campaign_over_the_wire_gives_the_points_of_sim(served, tmp_path):
    _campaign_agrees_with_sim(served[1], tmp_path)


def test_a_campaign_on_the_served_clock_gives_the_points_of_sim(served_clock, tmp_path):
    assert load_bench(served_clock[1])["bench"]["clock"] == "served"
    _campaign_agrees_with_sim(served_clock[1], tmp_path)


def _campaign_agrees_with_sim(bench_file, tmp_path):
    wire = run_campaign(bench_file, out=tmp_path / "wire.h5", progress=False, fit=False,
                        report=False, overrides=SHORT)
    sim = run_campaign(bench_file, sim=True, out=tmp_path / "sim.h5", progress=False,
                       fit=False, report=False, overrides=SHORT)
    assert [r.status for r in wire.runs] == ["complete"] * 5, [r.error for r in wire.runs]
    assert [r.status for r in sim.runs] == ["complete"] * 5
    with store.open(tmp_path / "wire.h5") as archive:
        assert archive.runs[0].mode == "bench"  # sockets and ptys, not the loopback
    got, want = _points(tmp_path / "wire.h5"), _points(tmp_path / "sim.h5")
    assert set(got) == set(want) == set(SHORT)
    for protocol, (_, points) in got.items():
        ref = want[protocol][1]
        assert len(points) == len(ref), protocol
        # every manual step on the served bench was recorded and in tolerance, no override
        assert (points["operator_override"] == 0).all(), protocol
        if protocol == "amplitude_frequency":  # no manual step: nothing recorded
            assert points["preload_setting_target_n"].isna().all()
            continue
        read = points["preload_setting_reading_n"].to_numpy()
        target = points["preload_setting_target_n"].to_numpy()
        tol = points["preload_setting_tolerance_n"].to_numpy()
        assert np.all(np.abs(read - target) <= tol * (1 + 1e-9)), protocol
    # the same physics within the noise: the preload is set within 0.05 N (1 sigma) by the
    # operator and read with 0.05 N noise; speeds vary by ~1 mm/s per N around the peak, so a
    # point agrees within 4 sigma of its own scatter plus the preload difference's effect
    for protocol in ("preload", "mechanical", "frequency_speed"):
        w, s = got[protocol][1], want[protocol][1]
        dv = np.abs(w["velocity_m_s"].to_numpy() - s["velocity_m_s"].to_numpy())
        noise = np.hypot(w["spread_m_s"], s["spread_m_s"]).to_numpy()
        dpre = np.abs(w["preload_n"].to_numpy() - s["preload_n"].to_numpy())
        assert np.all(dv <= 4 * noise + 2e-3 * (dpre + 0.15)), (protocol, dv, noise, dpre)
    w, s = got["amplitude_frequency"][1], want["amplitude_frequency"][1]
    np.testing.assert_allclose(w["amplitude_m"], s["amplitude_m"], rtol=0.05)
    w, s = got["step_resolution"][1], want["step_resolution"][1]
    np.testing.assert_allclose(w["displacement_m"], s["displacement_m"], rtol=0.15, atol=2e-7)


def _motion(bench, waits_s):
    """Drive the motor as the protocols do (2.5 kHz, 100 Vpp, +50 V), settle 0.3 s on the bench
    clock, then the encoder's position change (m) over each bench-clock wait in ``waits_s``."""
    bench.operator.hands.set_load(0.0)
    bench.operator.hands.set_preload(4.0)
    bench.drive.apply(2500.0, 100.0, 50.0)
    try:
        bench.clock.wait(0.3)
        moves = []
        for dt in waits_s:
            x0 = bench.encoder.position_m()
            bench.clock.wait(dt)
            moves.append(bench.encoder.position_m() - x0)
        return np.array(moves)
    finally:
        bench.drive.off()


def test_the_served_world_advances_as_the_bench_clock_says(served_clock):
    from labrig.instruments.usdigital_qsb.driver import REG_TIMESTAMP, TIMESTAMP_TICK_S

    _, bench_file = served_clock
    with connect(bench_file) as bench:
        assert bench.clock.virtual and bench.mode == "bench"
        qsb = bench.parts["encoder"]
        # the encoder's own time stamps (1/512 s ticks of the served world's time, over its
        # pty) advance by a bench-clock wait of 3 s, and the bench clock reads the same
        t0, ticks0 = bench.clock.now_s(), qsb.read_register(REG_TIMESTAMP)
        bench.clock.wait(3.0)
        assert bench.clock.now_s() - t0 == pytest.approx(3.0, abs=1e-9)
        ticks = qsb.read_register(REG_TIMESTAMP) - ticks0
        assert abs(ticks * TIMESTAMP_TICK_S - 3.0) <= TIMESTAMP_TICK_S
        # steady motion over the served waits: distance = velocity x bench time (1 um counts)
        moves = _motion(bench, (0.5, 1.5))
    assert moves[0] > 2e-4                                      # it moved (> 0.2 mm)
    assert moves[1] / moves[0] == pytest.approx(3.0, rel=0.01)
    # and at the velocity the in-process simulation gives for the same drive
    with connect(bench_file, sim=True) as sim:
        sim.operator.hands.set_load(0.0)
        sim.operator.hands.set_preload(4.0)
        want = _motion(sim, (0.5, 1.5))
    np.testing.assert_allclose(moves, want, rtol=0.01)


def test_a_bench_whose_clock_is_not_the_served_worlds_is_refused(served, served_clock,
                                                                 tmp_path, capsys):
    for (_, bench_file), wrong in ((served, "served"), (served_clock, "wall")):
        text = bench_file.read_text()
        right = "wall" if wrong == "served" else "served"
        mine = tmp_path / f"{wrong}.toml"
        mine.write_text(text.replace(f'clock = "{right}"', f'clock = "{wrong}"'))
        with pytest.raises(ConnectionError, match=rf"\[bench\] clock = '{wrong}', but the world "
                           rf"served at \[operator\] control = .* set \[bench\] clock = "
                           rf"'{right}'"):
            connect(mine)
        assert main(["bench", "check", "--bench", str(mine)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("labrig: error:") and f"[bench] clock = '{wrong}'" in err


def test_a_bad_clock_value_or_a_served_clock_without_control_is_refused(served, tmp_path,
                                                                          capsys):
    text = served[1].read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('clock = "wall"', 'clock = "fast"'))
    assert main(["bench", "check", "--bench", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"labrig: error: bench file {bad}: [bench] clock = 'fast' is not one of "
                   f"['wall', 'served'] (what the protocols wait on: 'wall' (the wall clock), "
                   f"'served' (the own clock of a world served by `labrig sim serve --clock "
                   f"served`, over [operator] control))"]
    lone = tmp_path / "lone.toml"
    lone.write_text(text.replace('clock = "wall"', 'clock = "served"')
                    .replace('kind = "served"', 'kind = "terminal"')
                    .replace(f'control = "{served[0]["operator"]}"', 'control = ""'))
    with pytest.raises(ValueError, match=r"\[bench\] clock = 'served' needs \[operator\] "
                       r"control.* \(kinds: \['wall', 'served'\]\)"):
        connect(lone)
    assert main(["run", "preload", "--bench", str(lone), "--out", str(tmp_path / "x.h5")]) == 2
    assert "labrig: error:" in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()
    with pytest.raises(SystemExit) as stop:    # argparse refuses it before anything is served
        main(["sim", "serve", "--clock", "fast"])
    assert stop.value.code == 2
    assert capsys.readouterr().err.strip() == (
        "labrig: error: sim serve: argument --clock: invalid choice: 'fast' (choose from 'wall', "
        "'served') (see labrig sim serve --help)")


def test_bench_check_lists_the_control_port(served, capsys):
    _, bench_file = served
    assert main(["bench", "check", "--bench", str(bench_file), "--json"]) == 0
    import json

    report = json.loads(capsys.readouterr().out)
    sections = [i["section"] for i in report["instruments"]]
    assert sections[-1] == "operator" and report["ok"] is True
    assert report["instruments"][-1]["identity"] == "labrig,simulated bench mechanics,0,1"


def test_a_terminal_operator_moves_the_served_screw_when_the_person_confirms(served):
    _, bench_file = served
    text = bench_file.read_text().replace('kind = "served"', 'kind = "terminal"')
    mine = bench_file.with_name("terminal.toml")
    mine.write_text(text)
    bench = connect(mine)
    try:
        op = bench.operator
        assert isinstance(op, TerminalOperator) and isinstance(op.hands, ServedHands)
        op.stdin, op.stdout = io.StringIO("\n"), io.StringIO()
        # Enter: the screw goes to the asked value; the load cell over its pty reads it
        assert op.set_preload(6.0, bench.load_cell.force_n) is False
        assert op.hands.preload_n == pytest.approx(6.0)
        # a typed value sets that value; outside the tolerance, 'override' accepts it
        op.stdin = io.StringIO("3\noverride\n")
        assert op.set_preload(5.0, bench.load_cell.force_n) is True
        assert op.hands.preload_n == pytest.approx(3.0)
        op.stdin = io.StringIO("\n")
        assert op.set_load(0.3, bench.load_cell.force_n, 0.15) is False
        assert op.hands.load_n == pytest.approx(0.3)
        op.stdin = io.StringIO("\n")
        op.set_preload(4.0, bench.load_cell.force_n)
    finally:
        bench.close()


def test_the_control_port_protocol():
    class World:
        preload_n, load_n = 4.0, 0.0

        def set_preload(self, value):
            if not value > 0:
                raise ValueError(f"preload = {value!r} N is outside (0, inf) N")
            self.preload_n = value

        def set_load(self, value):
            self.load_n = value

    world = World()
    hands = ServedHands(LoopbackTransport(HandsEmulator(world)))
    assert hands.identify() == "labrig,simulated bench mechanics,0,1"
    hands.set_preload(2.5)
    hands.set_load(0.125)
    assert (hands.preload_n, hands.load_n) == (2.5, 0.125) == (world.preload_n, world.load_n)
    with pytest.raises(ValueError, match=r"\[operator\] control.*refused 'PRELOAD -1'.*outside"):
        hands.set_preload(-1)
    emu = HandsEmulator(world)
    assert emu.handle("TWIST 3").startswith("ERR unknown command 'TWIST'")
    assert emu.handle("LOAD x") == "ERR LOAD needs a force in N, got 'x'"
