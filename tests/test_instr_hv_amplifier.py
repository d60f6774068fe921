"""HV amplifier settings and the PiezoDrive chain: stack-volt limits enforced in software (nothing
written) and in the generator (VOLT:LIM), exact arm transcript, behaviour on the emulator."""

from __future__ import annotations

import math

import pytest

from transcript import expected_protocol

from labrig.instrument import InstrumentError
from labrig.instruments.hv_amplifier import HVAmplifier, HVAmplifierSettings, PiezoDrive
from labrig.instruments.keysight_33500b import Keysight33500B, Keysight33500BEmulator
from labrig.transport import LoopbackTransport

OK = (b"SYST:ERR?", b'+0,"No error"')
BENCH = dict(gain_v_per_v=20.0, output_min_v=-20.0, output_max_v=150.0, current_limit_a=1.0,
             bandwidth_hz=20e3, load_capacitance_f=1.5e-6)


def w(command: bytes):
    return [(command, None), OK]


def amp(**changes) -> HVAmplifierSettings:
    return HVAmplifierSettings(**{**BENCH, **changes})


class FakeWorld:
    def __init__(self):
        self.calls = []

    def set_generator_output(self, channel, out):
        self.calls.append(("out", channel, out))

    def phase_sync(self):
        self.calls.append(("phase_sync",))

    def trigger_burst(self):
        self.calls.append(("trigger_burst",))


def on_emulator(stack_min_v=0.0, stack_max_v=120.0, **amp_changes):
    world = FakeWorld()
    emu = Keysight33500BEmulator(world)
    gen = Keysight33500B(LoopbackTransport(emu))
    return PiezoDrive(gen, amp(**amp_changes), stack_min_v, stack_max_v), gen, emu, world


# -- settings and the passive amplifier ---------------------------------------------------------

def test_settings_from_bench_mapping_and_validation():
    assert HVAmplifierSettings.from_mapping(BENCH) == amp()
    with pytest.raises(ValueError, match="missing keys \\['bandwidth_hz'\\]"):
        HVAmplifierSettings.from_mapping({k: v for k, v in BENCH.items() if k != "bandwidth_hz"})
    with pytest.raises(ValueError, match="unknown keys \\['gain'\\]"):
        HVAmplifierSettings.from_mapping({**BENCH, "gain": 3})
    with pytest.raises(ValueError, match="gain_v_per_v"):
        amp(gain_v_per_v=0)
    with pytest.raises(ValueError, match="load_capacitance_f"):
        amp(load_capacitance_f=-1e-6)
    with pytest.raises(ValueError, match="output_max_v"):
        amp(output_min_v=100, output_max_v=50)
    with pytest.raises(ValueError, match="current_limit_a"):
        amp(current_limit_a=math.nan)


def test_passive_amplifier_gain_both_ways():
    a = HVAmplifier(BENCH)
    assert a.stack_v(2.5) == 50.0 and a.generator_v(100.0) == 5.0
    assert "passive" in a.identify() and "20 V/V" in a.identify()
    assert a.safe_state() is None  # nothing to command


# -- windows -------------------------------------------------------------------------------------

def test_window_is_stack_range_within_amplifier_and_generator_ranges():
    with expected_protocol(Keysight33500B, []) as gen:  # constructing writes nothing
        d = PiezoDrive(gen, amp(), 0.0, 120.0)
        assert d.stack_window_v == (0.0, 120.0) and d.generator_window_v == (0.0, 6.0)
        d = PiezoDrive(gen, amp(), -50.0, 200.0)        # amplifier output -20..150 V
        assert d.stack_window_v == (-20.0, 150.0)
        d = PiezoDrive(gen, amp(gain_v_per_v=10.0), 0.0, 150.0)  # generator 10 V max high-Z
        assert d.stack_window_v == (0.0, 100.0) and d.generator_window_v == (0.0, 10.0)
        d = PiezoDrive(gen, BENCH, -10.0, 100.0)  # a mapping is accepted
        assert d.generator_window_v == (-0.5, 5.0)


def test_impossible_windows_are_refused():
    with expected_protocol(Keysight33500B, []) as gen:
        with pytest.raises(ValueError, match="no usable window"):
            PiezoDrive(gen, amp(), 200.0, 300.0)
        with pytest.raises(ValueError, match="stack_max_v"):
            PiezoDrive(gen, amp(), 100.0, 0.0)
        with pytest.raises(ValueError, match="generator_load_ohm"):
            PiezoDrive(gen, amp(), 0.0, 100.0, generator_load_ohm=0.1)


# -- software refusal: no byte is written --------------------------------------------------------

@pytest.mark.parametrize("vpp,offset_v,extremes", [
    (100.0, 80.0, "[30, 130]"),     # above 120 V
    (100.0, 40.0, "[-10, 90]"),     # below 0 V
    (130.0, 60.0, "[-5, 125]"),     # both
])
def test_apply_refuses_out_of_window_levels_before_writing(vpp, offset_v, extremes):
    with expected_protocol(Keysight33500B, []) as gen:
        d = PiezoDrive(gen, amp(), 0.0, 120.0)
        with pytest.raises(ValueError) as exc:
            d.apply(3500.0, vpp, offset_v)
    text = str(exc.value)
    assert "vpp" in text and "offset_v" in text and "[0, 120]" in text and extremes in text


@pytest.mark.parametrize("kwargs,field", [
    (dict(frequency_hz=50e6, vpp=100.0, offset_v=50.0), "frequency_hz"),
    (dict(frequency_hz=3500.0, vpp=100.0, offset_v=50.0, phase_deg=500.0), "phase_deg"),
    (dict(frequency_hz=3500.0, vpp=math.nan, offset_v=50.0), "vpp"),
    (dict(frequency_hz=3500.0, vpp=0.01, offset_v=50.0), "vpp"),  # below 2 mVpp x 20
    (dict(frequency_hz=3500.0, vpp=100.0, offset_v="50"), "offset_v"),
])
def test_apply_refuses_bad_arguments_before_writing(kwargs, field):
    with expected_protocol(Keysight33500B, []) as gen:
        with pytest.raises(ValueError, match=field):
            PiezoDrive(gen, amp(), 0.0, 120.0).apply(**kwargs)


def test_burst_needs_applied_levels_and_a_whole_cycle_count():
    with expected_protocol(Keysight33500B, []) as gen:
        d = PiezoDrive(gen, amp(), 0.0, 120.0)
        with pytest.raises(RuntimeError, match="apply"):
            d.burst(10)
        with pytest.raises(ValueError, match="n_cycles"):
            d.burst(1.5)


# -- exact transcripts ---------------------------------------------------------------------------

def arm_pairs(low: bytes, high: bytes, rest: bytes, low_reply: bytes, high_reply: bytes,
              state_reply: bytes = b"1"):
    pairs = [*w(b"OUTP1 OFF"), *w(b"OUTP2 OFF")]
    for n in (1, 2):
        pairs += [*w(b"SOUR%d:VOLT:LIM:STAT OFF" % n), *w(b"OUTP%d:LOAD INF" % n),
                  *w(b"SOUR%d:VOLT:UNIT VPP;:SOUR%d:VOLT MIN" % (n, n)),
                  *w(b"SOUR%d:VOLT:OFFS " % n + rest),
                  *w(b"SOUR%d:VOLT:LIM:LOW " % n + low), *w(b"SOUR%d:VOLT:LIM:HIGH " % n + high),
                  *w(b"SOUR%d:VOLT:LIM:STAT ON" % n)]
    for n in (1, 2):
        pairs += [(b"SOUR%d:VOLT:LIM:LOW?" % n, low_reply),
                  (b"SOUR%d:VOLT:LIM:HIGH?" % n, high_reply),
                  (b"SOUR%d:VOLT:LIM:STAT?" % n, state_reply)]
    return pairs


def quadrature_pairs(freq: bytes, vpp: bytes, offset: bytes, phase: bytes):
    pairs = []
    for n in (1, 2):
        pairs += [*w(b"SOUR%d:FUNC SIN" % n), *w(b"SOUR%d:FREQ " % n + freq),
                  *w(b"SOUR%d:VOLT:UNIT VPP;:SOUR%d:VOLT MIN" % (n, n)),
                  *w(b"SOUR%d:VOLT:OFFS " % n + offset),
                  *w(b"SOUR%d:VOLT:UNIT VPP;:SOUR%d:VOLT " % (n, n) + vpp)]
    pairs += [*w(b"SOUR1:FREQ:COUP:MODE RAT"), *w(b"SOUR1:FREQ:COUP:RAT 1"),
              *w(b"SOUR1:FREQ:COUP ON"), *w(b"UNIT:ANGL DEG;:SOUR1:PHAS 0"),
              *w(b"UNIT:ANGL DEG;:SOUR2:PHAS " + phase), *w(b"OUTP1 ON"), *w(b"OUTP2 ON"),
              *w(b"PHAS:SYNC")]
    return pairs


def test_arm_sets_generator_limits_from_stack_limits_over_gain():
    # stack 0..120 V with 20 V/V: generator limits 0..6 V; rest offset 2 mV above the low limit
    pairs = arm_pairs(b"0", b"6", b"0.002", b"+0.000000000000000E+00", b"+6.000000000000000E+00")
    with expected_protocol(Keysight33500B, pairs) as gen:
        d = PiezoDrive(gen, amp(), 0.0, 120.0)
        d.arm()
    assert d.armed


def test_arm_fails_when_limits_do_not_read_back():
    pairs = arm_pairs(b"-1", b"5", b"0", b"-1.000000000000000E+00", b"+5.000000000000000E+00",
                      state_reply=b"0")
    pairs = pairs[:-3]  # the driver stops after channel 1's read-back
    with expected_protocol(Keysight33500B, pairs) as gen:
        d = PiezoDrive(gen, amp(), -20.0, 100.0)
        with pytest.raises(InstrumentError, match="channel 1.*VOLT:LIM.*enabled False"):
            d.arm()
    assert not d.armed


def test_apply_paper_drive_transcript():
    # the paper's 100 Vpp on +50 V at 3.5 kHz, 90 degrees: 5 Vpp on 2.5 V at the generator
    pairs = arm_pairs(b"0", b"6", b"0.002", b"+0.000000000000000E+00",
                      b"+6.000000000000000E+00")
    # the first apply of a session leaves burst mode, whatever an earlier session left
    pairs += [*w(b"SOUR1:BURS:STAT OFF"), *w(b"SOUR2:BURS:STAT OFF")]
    pairs += quadrature_pairs(b"3500", b"5", b"2.5", b"90")
    with expected_protocol(Keysight33500B, pairs) as gen:
        d = PiezoDrive(gen, amp(), 0.0, 120.0)
        d.apply(3500.0, 100.0, 50.0)
    assert d.applied == (3500.0, 100.0, 50.0, 90.0)


def test_off_is_generator_safe_state_at_rest_offset():
    pairs = [*w(b"OUTP1 OFF"), *w(b"OUTP2 OFF"),
             *w(b"SOUR1:VOLT:UNIT VPP;:SOUR1:VOLT MIN"), *w(b"SOUR1:VOLT:OFFS 1.002"),
             *w(b"SOUR2:VOLT:UNIT VPP;:SOUR2:VOLT MIN"), *w(b"SOUR2:VOLT:OFFS 1.002")]
    with expected_protocol(Keysight33500B, pairs) as gen:
        # stack 20..120 V: 0 V is outside the window, the nearest rest is 1 V + 2 mV
        PiezoDrive(gen, amp(), 20.0, 120.0).off()


# -- on the emulator -----------------------------------------------------------------------------

def test_paper_drive_on_emulator_gives_stack_levels_times_gain():
    d, gen, emu, world = on_emulator()
    d.apply(3500.0, 100.0, 50.0, 90.0)
    a = d.amplifier
    for n, phase in ((1, 0.0), (2, 90.0)):
        s = emu.signal(n)
        assert s.on and s.frequency_hz == 3500.0 and s.phase_deg == phase
        assert a.stack_v(s.amplitude_vpp) == pytest.approx(100.0)
        assert a.stack_v(s.offset_v) == pytest.approx(50.0)
        assert gen.ch[n].voltage_limit_enabled
        assert (gen.ch[n].voltage_limit_low_v, gen.ch[n].voltage_limit_high_v) == (0.0, 6.0)
        assert gen.ch[n].load_ohm == math.inf
    assert world.calls[-1] == ("phase_sync",)


def test_generator_refuses_stray_commands_beyond_the_stack_limits():
    d, gen, emu, world = on_emulator()
    d.apply(3500.0, 100.0, 50.0)
    with pytest.raises(InstrumentError, match="-222"):
        gen.ch[1].offset_v = 4.0          # 4 V +- 2.5 V -> 130 V at the stack
    with pytest.raises(InstrumentError, match="-222"):
        gen.ch[2].amplitude_vpp = 6.0     # 2.5 V +- 3 V -> -10..110 V
    with pytest.raises(InstrumentError, match="-222"):
        gen.ch[1].voltage_limit_high_v = 4.0  # present levels reach 5 V
    gain = d.gain_v_per_v
    for call in world.calls:
        if call[0] == "out" and call[2].on:
            out = call[2]
            assert gain * (out.offset_v - out.amplitude_vpp / 2) >= -1e-9
            assert gain * (out.offset_v + out.amplitude_vpp / 2) <= 120.0 + 1e-9


def test_burst_then_continuous_on_emulator():
    d, gen, emu, world = on_emulator()
    d.apply(2000.0, 80.0, 45.0, 90.0)
    d.burst(10)
    assert world.calls[-1] == ("trigger_burst",)
    s1, s2 = emu.signal(1), emu.signal(2)
    assert s1.burst_enabled and s2.burst_enabled and s1.burst_cycles == s2.burst_cycles == 10
    assert (s1.phase_deg, s2.phase_deg) == (0.0, 90.0)  # burst start phases
    d.apply(2000.0, 80.0, 45.0, 90.0)  # back to continuous drive
    assert not emu.signal(1).burst_enabled and not emu.signal(2).burst_enabled


def test_off_and_safe_state_on_emulator():
    d, gen, emu, world = on_emulator(stack_min_v=-10.0)
    d.apply(3500.0, 100.0, 50.0)
    d.safe_state()
    for n in (1, 2):
        s = emu.signal(n)
        assert not s.on and s.amplitude_vpp == 0.002 and s.offset_v == 0.0
    assert d.applied is None
