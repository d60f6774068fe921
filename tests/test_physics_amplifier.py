"""HV amplifier stage: gain, roll-off, current limit C w V and clipping, by hand."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from labrig.physics.amplifier import AmplifierSpec, amplifier_output, stack_drive, stack_voltage

WIDE = dict(bandwidth_hz=1e12, output_min_v=-1e6, output_max_v=1e6)


def test_gain_and_first_order_rolloff():
    spec = AmplifierSpec(gain_v_per_v=20.0, bandwidth_hz=20e3, current_limit_a=100.0)
    amp, off, lag = stack_voltage(spec, 2.5, 2.5, 10e3)
    assert amp == pytest.approx(20 * 2.5 / math.sqrt(1 + 0.5 ** 2))
    assert off == pytest.approx(50.0)  # DC passes at full gain
    assert lag == pytest.approx(math.atan(0.5))


def test_current_limit_matches_c_omega_v():
    # docs/instruments.md: 100 Vpp at 3.5 kHz into 1.5 uF draws about 1.6 A
    c, f, v = 1.5e-6, 3500.0, 50.0
    i_peak = c * 2 * math.pi * f * v
    assert i_peak == pytest.approx(1.65, abs=0.01)
    spec = AmplifierSpec(gain_v_per_v=20.0, current_limit_a=1.0, load_capacitance_f=c, **WIDE)
    out = amplifier_output(spec, v / 20.0, 0.0, f)
    assert out.current_limited and not out.clipped
    assert out.amplitude_v == pytest.approx(1.0 / (c * 2 * math.pi * f))  # 30.3 V
    assert out.amplitude_v == pytest.approx(v * 1.0 / i_peak)
    assert out.peak_current_a == pytest.approx(1.0)
    assert out.unlimited_amplitude_v == pytest.approx(v)
    # below the limit nothing changes
    low = amplifier_output(spec, v / 20.0, 0.0, 1000.0)
    assert not low.current_limited and low.amplitude_v == pytest.approx(v)


def test_clipping_reports_fundamental_and_mean():
    spec = AmplifierSpec(gain_v_per_v=10.0, output_min_v=-20.0, output_max_v=150.0,
                         current_limit_a=100.0, bandwidth_hz=1e12)
    out = amplifier_output(spec, 3.0, 13.0, 1000.0)  # 130 V +- 30 V: tops clipped at 150 V
    assert out.clipped_high and not out.clipped_low and out.clipped
    g = lambda t: min(130.0 + 30.0 * math.sin(t), 150.0)  # noqa: E731
    t_hit = math.asin(20.0 / 30.0)
    pts = [t_hit, math.pi - t_hit]
    mean = quad(g, 0, 2 * math.pi, points=pts)[0] / (2 * math.pi)
    fund = quad(lambda t: g(t) * math.sin(t), 0, 2 * math.pi, points=pts)[0] / math.pi
    assert out.offset_v == pytest.approx(mean, rel=1e-6)
    assert out.amplitude_v == pytest.approx(fund, rel=1e-6)
    assert out.amplitude_v < 30.0 and out.offset_v < 130.0


def test_stack_drive_keeps_phase_difference():
    spec = AmplifierSpec()
    d = stack_drive(spec, 2500.0, 2.5, 2.5, phase_deg=90.0)
    assert d.phase2_deg - d.phase1_deg == pytest.approx(90.0)
    assert d.amplitude1_v == d.amplitude2_v == pytest.approx(stack_voltage(spec, 2.5, 2.5, 2500.0)[0])
    assert d.offset1_v == pytest.approx(50.0)


@pytest.mark.parametrize("field, value", [("gain_v_per_v", 0.0), ("current_limit_a", -1.0),
                                          ("bandwidth_hz", 0.0), ("load_capacitance_f", 0.0)])
def test_spec_validation(field, value):
    with pytest.raises(ValueError, match=f"{field}.*\\(0, inf\\)"):
        AmplifierSpec(**{field: value})


def test_range_and_input_validation():
    with pytest.raises(ValueError, match="output_max_v"):
        AmplifierSpec(output_min_v=10.0, output_max_v=5.0)
    with pytest.raises(ValueError, match="gen_amplitude_v"):
        stack_voltage(AmplifierSpec(), -1.0, 0.0, 1000.0)
    with pytest.raises(ValueError, match="frequency_hz"):
        stack_voltage(AmplifierSpec(), 1.0, 0.0, 0.0)
    assert np.isfinite(stack_voltage(AmplifierSpec(), 0.0, 0.0, 1.0)).all()
