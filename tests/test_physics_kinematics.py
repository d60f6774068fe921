"""Drive kinematics (Eqs. 1-2): phasors against a hand-built time-domain evaluation of Eq. 1."""

import math

import numpy as np
import pytest

from labrig.physics.kinematics import StackDrive, ellipse, tip_motion
from labrig.physics.params import MotorParams, load_motor


def _by_hand(p, drive, n=4000):
    """Eq. 1 and the lumped force, evaluated sample by sample from the stack voltages (stack i
    moving ``d (1 +- e)`` per volt and pushing with that share, ``e = stack_mismatch``)."""
    t = np.arange(n) / (n * drive.frequency_hz)
    w = 2 * math.pi * drive.frequency_hz
    u1 = drive.offset1_v + drive.amplitude1_v * np.sin(w * t + math.radians(drive.phase1_deg))
    u2 = drive.offset2_v + drive.amplitude2_v * np.sin(w * t + math.radians(drive.phase2_deg))
    s1, s2 = (1 + p.stack_mismatch) * u1, (1 - p.stack_mismatch) * u2
    d1, d2 = p.stack_gain_m_per_v * s1, p.stack_gain_m_per_v * s2
    x0 = p.gamma * (d1 - d2)
    y0 = p.gamma_y * (d1 + d2)
    f = p.force_gain_n_per_v * (s1 + s2) / math.sqrt(2)
    # AC parts only, and the lateral velocity by spectral differentiation
    x0, y0, f = x0 - x0.mean(), y0 - y0.mean(), f - f.mean()
    k = np.fft.fftfreq(n, d=t[1] - t[0])
    v = np.real(np.fft.ifft(2j * math.pi * k * np.fft.fft(x0)))
    return t, x0, y0, f, v


@pytest.mark.parametrize("seed", range(5))
def test_tip_motion_matches_eq1_for_any_phases(seed):
    rng = np.random.default_rng(seed)
    p = load_motor("paper").replace(gamma=float(rng.uniform(0.5, 3)),
                                    gamma_y=float(rng.uniform(0.5, 3)),
                                    stack_mismatch=float(rng.uniform(-0.5, 0.5)) if seed else 0.0)
    drive = StackDrive(frequency_hz=float(rng.uniform(100, 5000)),
                       amplitude1_v=float(rng.uniform(0, 60)), amplitude2_v=float(rng.uniform(0, 60)),
                       offset1_v=float(rng.uniform(0, 60)), offset2_v=float(rng.uniform(0, 60)),
                       phase1_deg=float(rng.uniform(-180, 180)),
                       phase2_deg=float(rng.uniform(-180, 180)))
    t, x0, y0, f, v = _by_hand(p, drive)
    tm = tip_motion(p, drive)
    np.testing.assert_allclose(tm.lateral_position_m(t), x0, atol=1e-12 * max(1, np.abs(x0).max()) + 1e-18)
    np.testing.assert_allclose(tm.vertical_free_position_m(t), y0, atol=1e-18 + 1e-12 * np.abs(y0).max())
    np.testing.assert_allclose(tm.force_n(t), f, atol=1e-12 * max(1.0, np.abs(f).max()))
    np.testing.assert_allclose(tm.lateral_velocity_m_s(t), v, atol=1e-9 * max(1e-9, np.abs(v).max()))


def test_symmetric_drive_amplitudes():
    p = load_motor("paper")
    vpp = 100.0
    tm = tip_motion(p, StackDrive.symmetric(vpp=vpp))
    v_amp = vpp / 2
    assert tm.lateral_amplitude_m == pytest.approx(math.sqrt(2) * p.gamma * p.stack_gain_m_per_v * v_amp)
    assert tm.vertical_free_amplitude_m == pytest.approx(math.sqrt(2) * p.gamma_y * p.stack_gain_m_per_v * v_amp)
    assert tm.force_amplitude_n == pytest.approx(p.force_gain_n_per_v * v_amp)


@pytest.mark.parametrize("e", [0.0, 0.1, 0.25, -0.3, 0.5])
def test_stack_mismatch_turns_the_force_against_the_tip_velocity(e):
    """Unequal stacks, symmetric 90-degree drive: the force leads the lateral velocity by
    2 atan((1 - e)/(1 + e)) - 90 degrees and both amplitudes grow by sqrt(1 + e^2)."""
    p = load_motor("paper")
    drive = StackDrive.symmetric(vpp=100.0)
    tm, tm0 = tip_motion(p.replace(stack_mismatch=e), drive), tip_motion(p, drive)
    assert math.degrees(tm.velocity_force_phase_rad) == pytest.approx(
        math.degrees(2 * math.atan((1 - e) / (1 + e))) - 90.0, abs=1e-9)
    assert tm.force_amplitude_n == pytest.approx(tm0.force_amplitude_n * math.sqrt(1 + e * e))
    assert tm.lateral_amplitude_m == pytest.approx(tm0.lateral_amplitude_m * math.sqrt(1 + e * e))
    assert tm.drive_direction == 1


@pytest.mark.parametrize("phase, direction", [(90, 1), (-90, -1), (0, 0), (180, 0), (60, 1), (-120, -1)])
def test_drive_direction(phase, direction):
    """Mean power of force times lateral velocity over a cycle (sign of the net drive, from the
    hand-built signals) agrees with drive_direction."""
    p = load_motor("paper")
    drive = StackDrive.symmetric(phase_deg=phase)
    t, x0, y0, f, v = _by_hand(p, drive)
    corr = np.mean(f * v) / (np.sqrt(np.mean(f ** 2) * np.mean(v ** 2)) + 1e-300)
    tm = tip_motion(p, drive)
    assert tm.drive_direction == direction
    if direction == 0:  # no mean power, relative to the scale of force times tip speed
        scale = p.force_gain_n_per_v * 50.0 * drive.omega_rad_s * p.gamma * p.stack_gain_m_per_v * 50.0
        assert abs(np.mean(f * v)) < 1e-9 * scale
    else:
        assert np.sign(corr) == direction
    if phase == 90:
        assert corr == pytest.approx(1.0)  # exactly in phase: forward
    if phase == -90:
        assert corr == pytest.approx(-1.0)


def test_ellipse_satisfies_eq2():
    p = load_motor("paper")
    drive = StackDrive.symmetric(vpp=80.0)
    a = p.stack_gain_m_per_v * 40.0
    x, y = ellipse(p, drive, n=100)
    assert x.shape == y.shape == (100,)
    lhs = x ** 2 / (2 * p.gamma ** 2 * a ** 2) + y ** 2 / (2 * p.gamma_y ** 2 * a ** 2)
    np.testing.assert_allclose(lhs, 1.0, rtol=1e-12)


def test_line_trajectory_at_zero_phase():
    p = load_motor("paper")
    x, y = ellipse(p, StackDrive.symmetric(phase_deg=0.0))
    assert np.abs(x).max() == 0.0 and np.abs(y).max() > 0


def test_stack_drive_validation_and_helpers():
    with pytest.raises(ValueError, match="frequency_hz"):
        StackDrive(frequency_hz=0.0)
    with pytest.raises(ValueError, match=r"amplitude2_v.*\[0, inf\)"):
        StackDrive(amplitude2_v=-1.0)
    d = StackDrive.symmetric(frequency_hz=1000.0, vpp=60.0, offset_v=30.0, phase_deg=-90.0)
    assert (d.amplitude1_v, d.amplitude2_v, d.phase1_deg, d.phase2_deg) == (30.0, 30.0, 0.0, -90.0)
    assert d.omega_rad_s == pytest.approx(2 * math.pi * 1000.0)
    off = d.off()
    assert off.amplitude1_v == off.amplitude2_v == 0.0 and off.offset1_v == 30.0
    tm = tip_motion(load_motor("paper"), off)
    assert tm.lateral_amplitude_m == tm.force_amplitude_n == 0.0 and tm.drive_direction == 0


def test_motor_params_validation_names_field_and_range():
    with pytest.raises(ValueError, match=r"m1_kg.*\(0"):
        MotorParams(m1_kg=-0.01)
    with pytest.raises(ValueError, match=r"MotorParams\.mu.*\[0, 2\]"):
        MotorParams(mu=3.0)
