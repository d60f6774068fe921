"""Reading the fit's input from an archive: run selection, columns, load-cell errors, motor."""

import math

import numpy as np
import pytest

from labrig import store
from labrig.fit.data import LoadCellSpec, bench_settings, load_fit_data
from labrig.fit.model import Parametrisation, amplitude_model_m, contact_force_amplitude_n
from labrig.physics import longitudinal
from labrig.physics.kinematics import StackDrive
from labrig.physics.params import load_motor


#: the column layouts of the synthetic campaign's runs (labrig.fit.synthetic)
AMPLITUDE_COLUMNS = {"frequency_hz": "Hz", "amplitude_m": "m", "amplitude_sigma_m": "m",
                     "phase_rad": "rad", "velocity_amplitude_m_s": "m/s", "signal_level": "1",
                     "overrange": "1", "vpp_v": "V", "offset_v": "V", "preload_n": "N"}
PRELOAD_COLUMNS = {"preload_target_n": "N", "preload_n": "N", "direction": "1",
                   "velocity_m_s": "m/s", "spread_m_s": "m/s", "velocity_sigma_m_s": "m/s",
                   "frequency_hz": "Hz", "vpp_v": "V", "offset_v": "V"}
MECHANICAL_COLUMNS = {"load_target_n": "N", "load_n": "N", "load_sigma_n": "N",
                      "velocity_m_s": "m/s", "spread_m_s": "m/s", "velocity_sigma_m_s": "m/s",
                      "preload_n": "N", "frequency_hz": "Hz", "vpp_v": "V", "offset_v": "V"}

BENCH = '[bench]\nmotor = "table1"\nsteps_per_cycle = 500\n[load_cell]\nresolution_n = 0.2\n' \
        'noise_n = 0.04\n'
DRIVE = {"frequency_hz": 2500.0, "vpp_v": 100.0, "offset_v": 50.0}


def _write(path, runs, bench_text=BENCH):
    with store.open(path, "a") as a:
        for protocol, columns, rows, status in runs:
            w = a.new_run(protocol, DRIVE, mode="sim", bench_text=bench_text,
                          motor_truth={"mu": 0.3}, columns=columns)
            for row in rows:
                w.add_point(row)
            w.finish(status)
    return path


def _amp_rows():
    return [{"frequency_hz": f, "amplitude_m": 2e-9, "amplitude_sigma_m": 4e-11,
             "overrange": 1.0 if f == 900 else 0.0, "vpp_v": 100.0, "offset_v": 50.0,
             "preload_n": 8.0} for f in (900.0, 2000.0, 3000.0)]


def _mech_rows():
    return [{"load_target_n": x, "load_n": x, "load_sigma_n": 0.01, "velocity_m_s": 3e-3 - x,
             "velocity_sigma_m_s": 3e-5, "preload_n": 4.0, **DRIVE} for x in (0.0, 0.1, 0.2)]


def _pre_rows():
    return [{"preload_target_n": f, "preload_n": f, "direction": d, "velocity_m_s": d * 1e-3,
             "velocity_sigma_m_s": 3e-5, **DRIVE} for f in (4.0, 6.0) for d in (1, -1)]


def test_columns_groups_and_errors(tmp_path):
    path = _write(tmp_path / "a.h5", [("amplitude_frequency", AMPLITUDE_COLUMNS, _amp_rows(),
                                       "complete"),
                                      ("preload", PRELOAD_COLUMNS, _pre_rows(), "complete"),
                                      ("mechanical", MECHANICAL_COLUMNS, _mech_rows(),
                                       "complete")])
    with store.open(path) as a:
        d = load_fit_data(a)
    assert d.runs_used == ("run-0001", "run-0002", "run-0003")
    # the overrange amplitude point is dropped with its reason
    assert list(d.amplitude["frequency_hz"]) == [2000.0, 3000.0]
    assert d.dropped == [{"run": "run-0001", "point": 0, "reason": "vibrometer overrange"}]
    v = d.velocity
    assert list(v["direction"]) == [1, -1, 1, -1, 1, 1, 1]
    # one reading per preload point; the mechanical run shares its single preload reading
    groups = v["preload_group"].tolist()
    assert len(set(groups[:4])) == 4 and len(set(groups[4:])) == 1
    cell = math.sqrt(0.2 ** 2 / 12 + 0.04 ** 2)        # from the bench text
    assert v["sigma_preload_n"].tolist() == pytest.approx([cell] * 7)
    assert v["sigma_load_n"].tolist() == pytest.approx(
        [0.0] * 4 + [math.hypot(0.01, 0.2 / math.sqrt(12))] * 3)
    assert d.load_cell == LoadCellSpec(0.2, 0.04)
    assert d.steps_per_cycle == 500
    # the motor from the bench text's [bench] motor
    assert d.motor == load_motor("table1")
    assert "table1" in d.motor_source
    assert d.truth == {"mu": 0.3}


def test_motor_override_and_default(tmp_path):
    path = _write(tmp_path / "b.h5", [("preload", PRELOAD_COLUMNS, _pre_rows(), "complete")],
                  bench_text="")
    with store.open(path) as a:
        assert load_fit_data(a).motor == load_motor("paper")
        assert load_fit_data(a, motor="section5").motor == load_motor("section5")
        with pytest.raises(ValueError, match="unknown motor preset 'nonesuch'"):
            load_fit_data(a, motor="nonesuch")


def test_missing_column_and_sigma(tmp_path):
    rows = [{k: v for k, v in r.items() if k != "velocity_sigma_m_s"} for r in _pre_rows()]
    path = _write(tmp_path / "c.h5", [("preload", PRELOAD_COLUMNS, rows, "complete")])
    with store.open(path) as a:
        with pytest.raises(ValueError, match="velocity_sigma_m_s"):
            load_fit_data(a)
    cols = {k: u for k, u in MECHANICAL_COLUMNS.items() if k != "load_n"}
    rows = [{k: v for k, v in r.items() if k != "load_n"} for r in _mech_rows()]
    path = _write(tmp_path / "d.h5", [("mechanical", cols, rows, "complete")])
    with store.open(path) as a:
        with pytest.raises(ValueError, match=r"run-0001 \(mechanical\) has no column\(s\) "
                                             r"\['load_n'\]"):
            load_fit_data(a)


def test_incomplete_runs_skipped_by_default(tmp_path):
    path = _write(tmp_path / "e.h5", [("preload", PRELOAD_COLUMNS, _pre_rows(), "failed"),
                                      ("preload", PRELOAD_COLUMNS, _pre_rows(), "complete")])
    with store.open(path) as a:
        assert load_fit_data(a).runs_used == ("run-0002",)
        with pytest.raises(ValueError, match="status 'failed'"):
            load_fit_data(a, runs=["run-0001", "run-0002"])
        with pytest.raises(ValueError, match="named twice"):
            load_fit_data(a, runs=["run-0002", "run-0002"])


def test_bench_settings_defaults():
    assert bench_settings("") == {"motor": None, "steps_per_cycle": 400, "resolution_n": 0.1,
                                  "noise_n": 0.03}
    assert bench_settings("not toml [[")["motor"] is None


def test_amplitude_model_and_parametrisation_against_physics():
    """The fit's amplitude model is |Y1| of the two-mass model at the drive's force amplitude;
    the foot-gain parametrisation maps back to the motor's force gain."""
    p = load_motor("paper")
    import pandas as pd
    t = pd.DataFrame({"frequency_hz": [800.0, 2500.0], "vpp_v": [100.0, 60.0]})
    expect = [longitudinal.foot_response(p, StackDrive.symmetric(f, v, 50.0))[0]
              for f, v in zip(t["frequency_hz"], t["vpp_v"])]
    assert amplitude_model_m(p, t) == pytest.approx(expect, rel=1e-12)
    df = contact_force_amplitude_n(p, [2500.0], [100.0])[0]
    dF = longitudinal.contact_force_amplitude_n(p, StackDrive.symmetric(2500, 100, 50))
    w = 2 * np.pi * 2500.0
    assert df == pytest.approx(dF * math.hypot(1.0, w * p.contact_damping_n_s_per_m
                                               / p.k3_n_per_m), rel=1e-12)
    par = Parametrisation.at(p, 2500.0)
    u = par.u_of(par.start)
    assert np.allclose(u[[0, 1, 2, 4]], 0.0)
    assert par.motor(u) == p
    step = np.zeros(par.n)
    step[par.index("k3_n_per_m")] = 0.1
    v = par.values(u + step)
    # raising k3 at a fixed foot gain raises the force gain by the same factor, nearly
    assert v["force_gain_n_per_v"] / p.force_gain_n_per_v == pytest.approx(math.exp(0.1),
                                                                           rel=2e-3)


def test_parameter_table_drives_bounds_names_and_report_fields():
    """Each fit parameter is declared once: bounds, coordinates, report rows and the fields a
    report turns back into a motor all come from labrig.fit.parameters.PARAMETERS."""
    from labrig.fit.procedure import FitOptions
    from labrig.fit.parameters import PARAMETERS, FitParameter, motor_fields, reported_names
    from labrig.report.source import FITTED_FIELDS

    p = load_motor("paper")
    par = Parametrisation.at(p, 2500.0)
    assert par.names == tuple(q.name for q in PARAMETERS)
    lo, hi = par.bounds()
    j = par.index("k3_n_per_m")
    # k3 1e8-1e11 N/m absolute, gamma a decade either side of the nominal 2.1
    assert p.k3_n_per_m * math.exp(lo[j]) == pytest.approx(1e8)
    assert p.k3_n_per_m * math.exp(hi[j]) == pytest.approx(1e11)
    g = par.index("gamma")
    assert p.gamma * math.exp(lo[g]) == pytest.approx(0.21)
    assert reported_names()[:3] == ("k3_n_per_m", "mu", "viscous_n_s_per_m")
    assert set(FITTED_FIELDS) == set(motor_fields()) == {
        "k3_n_per_m", "mu", "viscous_n_s_per_m", "gamma", "force_gain_n_per_v",
        # the terms a real bench adds (held at the nominal motor's values unless kept)
        "rail_friction_n", "rail_friction_per_preload", "contact_stiffness_exponent",
        "tangential_stiffness_n_per_m", "stack_mismatch", "tilt_rad"}
    with pytest.raises(ValueError, match="transform 'sqrt'"):
        FitParameter("x", "1", "sqrt", (0.1, 1.0), "nuisance", 0.1, 0.01)
    with pytest.raises(ValueError, match="FitOptions.parameters must hold"):
        FitOptions(parameters=PARAMETERS[:2])
