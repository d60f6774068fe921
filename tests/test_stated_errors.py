"""The errors the protocols state for the emulated bench equal the scatter of repeated readings.

Each sigma column of a point (``preload_sigma_n``/``load_sigma_n``: the load cell's mean of
readings; ``velocity_sigma_m_s``: the encoder line fit; ``amplitude_sigma_m``: the vibrometer
lock-in) is compared with the standard deviation of the same measurement repeated on the
simulated bench at fixed conditions: their ratio must be 1 within the sample standard
deviation's statistical error (relative 1/sqrt(2 (N-1)) for N repeats; 4 of them allowed).
"""

import math

import numpy as np
import pytest

from labrig.bench import connect
from labrig.protocols import get
from labrig.protocols._measure import encoder_velocity, force_sigma_n, mean_force
from labrig.protocols.amplitude_frequency import lockin_sigma_m_s


def _agrees(scatter, stated, n_repeats):
    allowed = 4.0 / math.sqrt(2.0 * (n_repeats - 1))
    return abs(scatter / stated - 1.0) <= allowed, (scatter, stated, scatter / stated, allowed)


@pytest.fixture
def bench():
    with connect(sim=True, seed=11) as b:
        b.operator.set_preload(4.0, b.load_cell.force_n)
        yield b


def test_load_cell_mean_error_is_its_scatter_about_the_true_force(bench):
    view = bench.for_protocols()
    means, stated = zip(*(mean_force(view, 40) for _ in range(120)))
    errors = np.array(means) - bench.world.preload_n   # about the truth: bias included
    ok, info = _agrees(float(np.sqrt(np.mean(errors ** 2))), float(np.mean(stated)), 120)
    assert ok, info


def test_encoder_velocity_error_is_the_scatter_of_repeated_windows(bench):
    view = bench.for_protocols()
    view.drive.apply(2500.0, 100.0, 50.0, 90.0)
    runs = [encoder_velocity(view, settle_s=0.02, window_s=0.2, interval_s=0.004)
            for _ in range(30)]
    view.drive.off()
    v = np.array([r.mean_m_s for r in runs])
    ok, info = _agrees(float(v.std(ddof=1)), float(np.mean([r.sigma_m_s for r in runs])), 30)
    assert ok, info


@pytest.mark.parametrize("frequency_hz", [1000.0, 2500.0])
def test_vibrometer_amplitude_error_is_the_scatter_of_repeated_records(bench, frequency_hz):
    # at 1 kHz the foot is in partial contact: its harmonics are signal, not noise
    view = bench.for_protocols()
    proto = get("amplitude_frequency").from_values({"cycles": 20, "points": 8000})
    proto.setup(view)
    points = [proto.measure(view, {"frequency_hz": frequency_hz}) for _ in range(20)]
    a = np.array([p.values["amplitude_m"] for p in points])
    s = np.array([p.values["amplitude_sigma_m"] for p in points])
    ok, info = _agrees(float(a.std(ddof=1)), float(s.mean()), 20)
    assert ok, info


@pytest.mark.parametrize("whole_cycles", [True, False])
def test_lockin_error_of_a_sine_with_harmonics_in_white_noise(whole_cycles):
    # analytic: the standard error of a sine amplitude fitted to n samples of white noise of
    # sigma is sigma sqrt(2/n), whatever harmonics ride on it
    rng = np.random.default_rng(5)
    f, n, sigma = 1000.0, 4000, 2e-5
    cycles = 20 if whole_cycles else 20.37
    t = np.arange(n) * (cycles / f / n)
    clean = 1e-3 * np.sin(2 * np.pi * f * t) + 4e-4 * np.sin(4 * np.pi * f * t + 0.3) \
        + 2e-4 * np.cos(6 * np.pi * f * t) + 1e-5
    stated = [lockin_sigma_m_s(t, clean + rng.normal(0, sigma, n), f) for _ in range(20)]
    assert np.mean(stated) == pytest.approx(sigma * math.sqrt(2.0 / n), rel=0.03)


def test_force_error_of_a_noiseless_display_is_its_rounding():
    # every reading the same on a 0.1 N display: the step is unknown, the caller states one
    # reading's error; two levels and no noise: the rounding (uniform, 0.1/sqrt(12)) stays
    assert force_sigma_n(np.full(40, 4.0)) == 0.0
    two = np.array([4.0] * 30 + [4.1] * 10)
    sem = two.std(ddof=1) / math.sqrt(40)
    assert force_sigma_n(two) > sem
    assert force_sigma_n(two) <= math.hypot(sem, 0.1 / math.sqrt(12)) + 1e-12
    # well dithered (noise 0.1 N on a 0.01 N display): the standard error of the mean
    rng = np.random.default_rng(1)
    readings = np.round((4.0 + rng.normal(0, 0.1, 400)) / 0.01) * 0.01
    assert force_sigma_n(readings) == pytest.approx(readings.std(ddof=1) / 20, rel=1e-3)
    assert math.isnan(force_sigma_n(np.array([4.0])))

