"""The served world's ticker: `sim serve` integrates the physics in short steps as the wall clock
runs (SimWorld.catch_up), and that gives the motion integrating it at once gives."""

from __future__ import annotations

import math
import threading
from fractions import Fraction

import numpy as np
import pytest

from labrig.bench import build_world
from labrig.bench.config import load_bench
from labrig.bench.serve import WorldTicker
from labrig.clock import VirtualClock
from labrig.sim.interface import GeneratorOutput


def _driven_world():
    clock = VirtualClock()
    world = build_world(load_bench(None), clock)
    for ch, phase in ((1, 0.0), (2, 90.0)):
        world.set_generator_output(ch, GeneratorOutput(on=True, frequency_hz=2000.0,
                                                       amplitude_vpp=5.0, phase_deg=phase))
    return world, clock


def test_catch_up_steps_towards_the_clock_and_matches_one_long_integration():
    stepped, c1 = _driven_world()
    whole, c2 = _driven_world()
    c1.wait(0.2)
    c2.wait(0.2)
    t0 = stepped._t
    stepped.catch_up(0.05)
    assert stepped._t == pytest.approx(t0 + 0.05)            # at most max_s of the way
    while stepped._t < c1.now_s() - 1e-12:
        stepped.catch_up(0.05)
    assert stepped._t == pytest.approx(c1.now_s())
    x_stepped, x_whole = stepped.mover_position_m(), whole.mover_position_m()
    assert abs(x_whole) > 1e-5                               # the motor moved (> 10 um)
    np.testing.assert_allclose(x_stepped, x_whole, rtol=1e-3)
    with pytest.raises(ValueError, match="max_s = 0"):
        stepped.catch_up(0)


def test_the_ticker_keeps_a_world_near_the_clock_and_stops():
    world, clock = _driven_world()
    lock = threading.RLock()
    clock.wait(0.1)
    ticker = WorldTicker(world, lock, interval_s=0.001, max_step_s=0.05).start()
    try:
        done = threading.Event()

        def watch():
            while world._t < clock.now_s() - 1e-12:
                done.wait(0.001)
            done.set()

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        assert done.wait(60)                   # caught up with the clock, no read needed
    finally:
        ticker.stop()
    assert not ticker._thread.is_alive()


# -- the served clock: the control port's TIME?/WAIT/UNTIL on the world's own virtual clock ------

def _served_clock(world, clock):
    from labrig.bench.operator import ServedHands
    from labrig.clock import ServedClock
    from labrig.sim.hands import HandsEmulator
    from labrig.transport import LoopbackTransport

    emulator = HandsEmulator(world, clock)
    sent = []
    hands = ServedHands(LoopbackTransport(emulator))

    def ask(command):
        sent.append(command.split()[0])
        return hands.ask(command)

    return ServedClock(ask), emulator, sent


def test_a_served_clock_advances_the_world_in_steps_and_the_physics_follows():
    from labrig.clock import SERVED_STEP_S

    world, clock = _driven_world()
    served, _, sent = _served_clock(world, clock)
    assert served.now_s() == 0.0
    served.wait(0.35)                       # four WAITs of 0.0875 s (<= SERVED_STEP_S each)
    assert sent.count("WAIT") == 4 == -(-0.35 // SERVED_STEP_S)
    assert clock.now_s() == pytest.approx(0.35, abs=1e-12) and served.now_s() == clock.now_s()
    assert world._t == clock.now_s()        # integrated before each reply, not at the next read
    served.wait_until(1.0)                  # UNTIL in steps, landing exactly on 1.0 s
    assert clock.now_s() == 1.0 and sent.count("UNTIL") == 7
    served.wait_until(0.5)                  # already past: no change
    assert clock.now_s() == 1.0
    served.wait(0)
    assert clock.now_s() == 1.0
    # the motion over the served waits is the motion of the same waits in-process
    whole, c2 = _driven_world()
    c2.wait(1.0)
    # (stepping changes only where the integrator's steps fall: ~1e-8 relative)
    np.testing.assert_allclose(world.mover_position_m(), whole.mover_position_m(), rtol=1e-6)
    with pytest.raises(ValueError, match=r"wait time = -1 s is outside"):
        served.wait(-1)


def test_an_acquisition_moves_the_served_clock_the_bench_reads():
    world, clock = _driven_world()
    served, _, _ = _served_clock(world, clock)
    served.wait(0.2)
    world.acquire(1e-5, 1000)               # a scope capture of 10 ms in the serving process
    assert served.now_s() == pytest.approx(0.21, abs=1e-12)


def test_the_control_port_refuses_bad_waits_and_a_wall_clock_world():
    from labrig.clock import RealClock
    from labrig.sim.hands import HandsEmulator

    world, clock = _driven_world()
    _, emulator, _ = _served_clock(world, clock)
    assert emulator.handle("CLOCK?") == "served"
    assert emulator.handle("WAIT 0.2") == "ERR WAIT 0.2: outside the allowed range [0, 0.1] s"
    assert emulator.handle("WAIT -1").startswith("ERR WAIT -1: outside")
    assert emulator.handle("WAIT x") == "ERR WAIT needs a time in s, got 'x'"
    assert emulator.handle("UNTIL nan") == "ERR UNTIL nan: not a finite time"
    assert clock.now_s() == 0.0
    wall = HandsEmulator(world, RealClock())
    assert wall.handle("CLOCK?") == "wall"
    assert wall.handle("WAIT 0.01").startswith("ERR WAIT: this world runs on the wall clock")
    assert float(wall.handle("TIME?")) >= 0
    assert HandsEmulator(world).handle("TIME?").startswith("ERR unknown command 'TIME?'")


def test_a_served_clock_splits_any_wait_into_allowed_steps_that_add_up():
    from labrig.clock import SERVED_STEP_S, ServedClock

    for seconds in (1e-9, 0.1, 0.3, 0.30000000000000004, 0.7, 2.5, 1 / 3, 9.999999999999998):
        sent = []
        ServedClock(lambda c: sent.append(float(c.split()[1])) or "0").wait(seconds)
        fewest = math.ceil(Fraction(seconds) / Fraction(SERVED_STEP_S))   # exact arithmetic
        assert max(sent) <= SERVED_STEP_S and len(sent) - fewest in (0, 1), (seconds, sent)
        assert sum(sent) == pytest.approx(seconds, rel=1e-12)
    # a served world whose time does not move towards the target: an error, not a hang
    with pytest.raises(ConnectionError, match=r"UNTIL 5 left the time at 1.0 s"):
        ServedClock(lambda c: "1.0").wait_until(5.0)
