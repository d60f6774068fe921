"""Sweep outputs under named power conventions and with error estimates (issue 22 item 4):
input powers against hand-computed values, the efficiencies as power over them, the
``<output>_error`` companions against the simulator's own estimate."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labrig.physics import load_motor
from labrig.physics import simulate as S
from labrig.physics.kinematics import StackDrive
from labrig.sweep.spec import OUTPUTS, parse_spec
from labrig.sweep.task import evaluate_chunk, evaluate_variant, input_powers_w

SPEC = """
[sweep]
name = "conv"
motor = "paper"
outputs = ["no_load_speed_m_s", "efficiency", "efficiency_supply", "input_power_supply_w",
           "input_power_dielectric_w"]
settle_cycles = 40
measure_cycles = 30
steps_per_cycle = 200
{extra}

[fixed]
mover_mass_kg = 0.05
preload_n = 4.0
{fixed}
"""


def test_input_powers_by_hand():
    """Paper drive (2 stacks, 100 Vpp, 2.5 kHz, 0.5 uF): reactive 2 C Vpp^2 f = 25 W; rails
    -20/+150 V: 2 C Vpp 170 V f = 42.5 W; tan 0.02: 2 (1/2) w C 50^2 0.02 = 0.3927 W."""
    p = input_powers_w(StackDrive.symmetric(), 0.5e-6, -20.0, 150.0, 0.02)
    assert p["reactive"] == pytest.approx(25.0)
    assert p["supply"] == pytest.approx(42.5)
    assert p["dielectric"] == pytest.approx(2 * 0.5 * 2 * math.pi * 2500 * 0.5e-6 * 2500 * 0.02)
    with pytest.raises(ValueError, match="supply_max_v"):
        input_powers_w(StackDrive.symmetric(), 0.5e-6, 150.0, -20.0, 0.02)


def test_efficiencies_are_the_power_over_each_convention():
    motor = load_motor("paper").replace(mover_mass_kg=0.05)
    drive = StackDrive.symmetric()
    names = ["max_power_w", "efficiency", "efficiency_reactive", "efficiency_supply",
             "efficiency_dielectric"]
    sim = {"settle_cycles": 40, "measure_cycles": 30, "steps_per_cycle": 200, "loads": 4}
    out, _ = evaluate_variant(motor, drive, 4.0, 0.5e-6, names, sim,
                              {"supply_min_v": 0.0, "supply_max_v": 100.0, "loss_tangent": 0.01})
    assert out["max_power_w"] > 0
    # rails at exactly the swing: the supply convention is the reactive one
    assert out["efficiency_supply"] == pytest.approx(out["efficiency_reactive"])
    assert out["efficiency"] == out["efficiency_reactive"] == out["max_power_w"] / 25.0
    assert out["efficiency_dielectric"] == pytest.approx(
        out["max_power_w"] / (2 * 0.5 * 2 * math.pi * 2500 * 0.5e-6 * 2500 * 0.01))


def test_spec_names_its_conventions_and_error_companions():
    spec = parse_spec(SPEC.format(extra="error_tolerance = 0.02", fixed='loss_tangent = 0.03'))
    assert spec.outputs[5:] == ("no_load_speed_m_s_error", "efficiency_error",
                                "efficiency_supply_error")  # input powers have no estimate
    assert OUTPUTS["no_load_speed_m_s_error"][0] == "m/s"
    assert "reactive" in OUTPUTS["efficiency"][1] and "rails" in OUTPUTS["input_power_supply_w"][1]
    assert spec.fixed["loss_tangent"] == 0.03 and spec.sim["error_tolerance"] == 0.02
    # a spec without the new settings keeps its identity's shape (no new keys)
    plain = parse_spec(SPEC.format(extra="", fixed=""))
    assert "error_tolerance" not in plain.sim and "loss_tangent" not in plain.fixed


@pytest.mark.parametrize("extra, fixed, needle", [
    ("error_tolerance = 0", "", "sweep.error_tolerance"),
    ("", "", "needs sweep.error_tolerance"),
    ("", "supply_min_v = 200.0", "supply_max_v"),
])
def test_bad_convention_settings_name_the_field(extra, fixed, needle):
    text = SPEC.format(extra=extra, fixed=fixed)
    if needle == "needs sweep.error_tolerance":
        text = text.replace('"no_load_speed_m_s",', '"no_load_speed_m_s", "stall_force_n_error",')
    with pytest.raises(ValueError, match=needle):
        parse_spec(text)


def test_error_outputs_are_the_simulators_estimate():
    spec = parse_spec(SPEC.format(extra="error_tolerance = 0.02", fixed=""))
    res = evaluate_chunk(spec.base_motor, {}, spec.fixed, list(spec.outputs), spec.sim)
    motor = load_motor("paper").replace(mover_mass_kg=0.05)
    ss = S.steady_state(motor, StackDrive.symmetric(), 4.0, 0.0, settle_cycles=40,
                        measure_cycles=30, steps_per_cycle=200, error_tolerance=0.02)
    assert res["no_load_speed_m_s"][0] == ss.mean_velocity_m_s[0]
    assert res["no_load_speed_m_s_error"][0] == ss.error_m_s[0] > 0
    assert np.isfinite(res["efficiency_error"][0]) and res["efficiency_error"][0] >= 0
    assert res["input_power_supply_w"][0] == pytest.approx(42.5)
