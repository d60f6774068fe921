"""The fit's start: the foot gain from the amplitude points in full contact, and only where that
gain keeps them in full contact (an amplitude run in contact loss measures the foot hammering,
far above the full-contact response; a gain scaled onto it would leave those very points out)."""

from __future__ import annotations

import dataclasses

import pytest

from labrig import store
from labrig.fit import FitOptions, load_fit_data
from labrig.fit.procedure import _start
from labrig.fit.model import Parametrisation
from labrig.fit.problem import amplitude_selection
from labrig.fit.synthetic import SyntheticCampaign, write_synthetic_campaign
from labrig.physics.params import load_motor

PAPER = load_motor("paper")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = tmp_path_factory.mktemp("start") / "campaign.h5"
    spec = SyntheticCampaign(preload_targets_n=(5.0,), directions=(1,), n_loads=2,
                             measure_cycles=20)
    write_synthetic_campaign(path, PAPER, spec, seed=2)
    with store.open(path) as a:
        return load_fit_data(a, motor="paper")


def _scaled(data, factor: float):
    amp = data.amplitude.copy()
    amp["amplitude_m"] *= factor
    amp["sigma_m"] *= factor
    return dataclasses.replace(data, amplitude=amp)


def test_start_gain_scales_with_amplitudes_in_full_contact(data):
    ref = 2500.0
    a0 = _start(data, FitOptions(), ref).start["foot_gain_m_per_v"]
    par = _start(_scaled(data, 1.2), FitOptions(), ref)
    # the amplitude model is linear in the gain: 1.2 x the data, 1.2 x the gain ...
    assert par.start["foot_gain_m_per_v"] == pytest.approx(1.2 * a0, rel=1e-9)
    # ... and at it every amplitude point (8 N preload) is still in full contact
    rows, _ = amplitude_selection(par.motor(par.u_of(par.start)), data)
    assert rows.size == len(data.amplitude)


def test_start_gain_not_scaled_onto_points_it_would_separate(data):
    """30 x the full-contact amplitude (as a hammering foot gives): the gain that would fit it
    puts every point into contact loss (dF = 30 x 3.8 N > 8 N), so the nominal gain stays."""
    ref = 2500.0
    nominal = Parametrisation.at(PAPER, ref).start["foot_gain_m_per_v"]
    par = _start(_scaled(data, 30.0), FitOptions(), ref)
    assert par.start["foot_gain_m_per_v"] == nominal
