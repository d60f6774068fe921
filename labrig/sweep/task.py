"""The pure task of a sweep: one chunk of variants in, one array per output out.

:func:`evaluate_chunk` gets plain data only (the base motor as ``MotorParams.to_dict()``, the
chunk's input columns as float arrays, the fixed drive values) and calls the public simulator
functions (:func:`labrig.physics.simulate.steady_state`, :mod:`labrig.physics.longitudinal`),
so it runs the same on a Dask worker, in a test or in a notebook. Definitions: ``docs/sweeps.md``.
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from labrig.physics import longitudinal
from labrig.physics import simulate
from labrig.physics.amplifier import AmplifierSpec
from labrig.physics.kinematics import StackDrive
from labrig.physics.params import MotorParams

__all__ = ["evaluate_chunk", "VariantFailed", "evaluate_variant", "variant_setup", "stall_and_power",
           "input_power_w", "input_powers_w", "LOAD_OUTPUTS", "NO_LOAD_OUTPUTS",
           "POWER_CONVENTIONS", "DEFAULT_LOSS_TANGENT"]

#: input-power conventions (docs/sweeps.md): output suffix -> meaning
POWER_CONVENTIONS = {
    "reactive": "sum C Vpp^2 f (linear amplifier with rails at 0 and Vpp, no recovery)",
    "supply": "sum C Vpp (V+ - V-) f (linear amplifier's draw from its rails V-, V+)",
    "dielectric": "sum (1/2) w C (Vpp/2)^2 tan(delta) (stack dielectric loss only)",
}
#: loss tangent of the stacks' dielectric when the spec gives none (PZT stacks: 0.01-0.03)
DEFAULT_LOSS_TANGENT = 0.02
#: outputs that need the thrust-velocity curve (loads > 0)
LOAD_OUTPUTS = ("stall_force_n", "max_power_w", "efficiency", "efficiency_reactive",
                "efficiency_supply", "efficiency_dielectric")
#: outputs that need the zero-load steady state
NO_LOAD_OUTPUTS = ("no_load_speed_m_s", "contact_fraction", "step_per_cycle_m")


class VariantFailed(Exception):
    """Variant ``index`` of a chunk (0 = the chunk's first; ``inputs``: its swept values, SI)
    raised ``error`` (``Type: message``) at ``worker_traceback``. Plain data only, so it reaches
    the client from any worker whatever the original exception was."""

    def __init__(self, index: int, inputs: dict[str, float], error: str,
                 worker_traceback: str = "") -> None:
        super().__init__(index, inputs, error, worker_traceback)
        self.index, self.inputs, self.error = index, inputs, error
        self.worker_traceback = worker_traceback

    def __str__(self) -> str:
        values = ", ".join(f"{k} = {v:.6g}" for k, v in self.inputs.items()) or "no swept input"
        return f"variant {self.index} of the chunk ({values}) failed: {self.error}"


def variant_setup(base_motor: Mapping[str, float], values: Mapping[str, float]
                  ) -> tuple[MotorParams, StackDrive, float, float]:
    """``(motor, drive, preload_n, stack_capacitance_f)`` of one variant: ``values`` holds the
    drive inputs (frequency_hz, vpp_v, offset_v, phase_deg, preload_n, stack_capacitance_f) and
    any MotorParams fields overriding ``base_motor``."""
    motor_keys = set(base_motor)
    motor = MotorParams.from_dict({**base_motor,
                                   **{k: v for k, v in values.items() if k in motor_keys}})
    drive = StackDrive.symmetric(frequency_hz=float(values["frequency_hz"]),
                                 vpp=float(values["vpp_v"]), offset_v=float(values["offset_v"]),
                                 phase_deg=float(values["phase_deg"]))
    return motor, drive, float(values["preload_n"]), float(values["stack_capacitance_f"])


def input_power_w(drive: StackDrive, capacitance_f: float) -> float:
    """Electrical input power (W) of the two stacks, each a capacitor ``C`` charged and
    discharged by its full swing every cycle with no energy recovery: ``sum C Vpp^2 f``."""
    vpp = 2.0 * np.array([drive.amplitude1_v, drive.amplitude2_v])
    return float(np.sum(capacitance_f * vpp ** 2 * drive.frequency_hz))


def input_powers_w(drive: StackDrive, capacitance_f: float, supply_min_v: float,
                   supply_max_v: float, loss_tangent: float) -> dict[str, float]:
    """Input power (W) of the two stacks (capacitors ``C``) under each of
    :data:`POWER_CONVENTIONS`: ``reactive`` (:func:`input_power_w`), ``supply`` (each cycle a
    linear amplifier draws the charge ``C Vpp`` from its ``V+`` rail while charging and sinks
    it into its ``V-`` rail while discharging: ``C Vpp (V+ - V-) f`` per stack) and
    ``dielectric`` (``(1/2) w C V0^2 tan(delta)`` per stack, ``V0 = Vpp / 2``)."""
    if not supply_max_v > supply_min_v:
        raise ValueError(f"supply_max_v = {supply_max_v!r} V must be above supply_min_v = "
                         f"{supply_min_v!r} V")
    vpp = 2.0 * np.array([drive.amplitude1_v, drive.amplitude2_v])
    f = drive.frequency_hz
    return {
        "reactive": input_power_w(drive, capacitance_f),
        "supply": float(np.sum(capacitance_f * vpp * (supply_max_v - supply_min_v) * f)),
        "dielectric": float(np.sum(0.5 * drive.omega_rad_s * capacitance_f * (vpp / 2) ** 2
                                   * loss_tangent)),
    }


def _sim_kwargs(sim: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, object] = {"steps_per_cycle": int(sim.get("steps_per_cycle") or 400),
                           "measure_cycles": int(sim.get("measure_cycles") or 200)}
    if sim.get("settle_cycles") is not None:
        out["settle_cycles"] = int(sim["settle_cycles"])
    if sim.get("error_tolerance") is not None:
        out["error_tolerance"] = float(sim["error_tolerance"])
    return out


def _sim_seconds(r: simulate.SteadyState) -> float:
    """Trajectory-seconds simulated by one steady_state call."""
    return float(r.preload_n.shape[0] * (r.settle_cycles + r.measure_cycles) / r.frequency_hz)


def stall_and_power(loads_n: np.ndarray, speeds_m_s: np.ndarray) -> tuple[float, float]:
    """``(stall_force_n, max_power_w)`` from a sampled thrust-velocity curve (loads ascending,
    the first 0): stall is the first downward zero crossing of the speed, linearly interpolated
    (0 when the speed at zero load is <= 0, NaN when it never crosses); max power is the largest
    ``F v``, refined by a parabola through the maximum and its two neighbours, never below 0."""
    f = np.asarray(loads_n, dtype=float)
    v = np.asarray(speeds_m_s, dtype=float)
    if v[0] <= 0:
        stall = 0.0
    else:
        idx = np.flatnonzero((v[:-1] > 0) & (v[1:] <= 0))
        if idx.size == 0:
            stall = math.nan
        else:
            i = int(idx[0])
            stall = float(f[i] + v[i] * (f[i + 1] - f[i]) / (v[i] - v[i + 1]))
    p = f * v
    j = int(np.argmax(p))
    best = float(p[j])
    if 0 < j < f.size - 1:
        x, y = f[j - 1:j + 2], p[j - 1:j + 2]
        a, b, c = np.polyfit(x, y, 2)
        if a < 0:
            xv = -b / (2 * a)
            if x[0] <= xv <= x[2]:
                best = max(best, float(c - b * b / (4 * a)))
    return stall, max(best, 0.0)


def evaluate_variant(motor: MotorParams, drive: StackDrive, preload_n: float,
                     capacitance_f: float, outputs: Sequence[str],
                     sim: Mapping[str, int | float | None],
                     electrical: Mapping[str, float] | None = None
                     ) -> tuple[dict[str, float], float]:
    """Outputs of one variant (SI, see ``docs/sweeps.md``) and the trajectory-seconds simulated.

    Zero load: one :func:`steady_state` call of batch 1. Loads (stall, power, efficiency): the
    mean friction force cannot exceed ``mu F0``, so ``sim["loads"] - 1`` loads evenly over
    ``(0, mu F0]`` bracket the stall in one batch; ``sim["refine_loads"]`` more loads inside the
    bracket are a second batch. A variant not moving forward at zero load (speed <= 2 standard
    errors of its per-cycle mean) has stall force and power 0.

    ``electrical``: ``supply_min_v``, ``supply_max_v`` (V) and ``loss_tangent`` of the power
    conventions (defaults: the ``AmplifierSpec`` rails, :data:`DEFAULT_LOSS_TANGENT`). With
    ``sim["error_tolerance"]`` every steady state carries its error estimate and the
    ``<output>_error`` outputs are filled (docs/sweeps.md)."""
    kw = _sim_kwargs(sim)
    out: dict[str, float] = {}
    sim_s = 0.0
    want = {o[:-len("_error")] if o.endswith("_error") else o for o in outputs}
    el = dict(electrical or {})
    amp = AmplifierSpec()
    powers = input_powers_w(drive, capacitance_f, float(el.get("supply_min_v", amp.output_min_v)),
                            float(el.get("supply_max_v", amp.output_max_v)),
                            float(el.get("loss_tangent", DEFAULT_LOSS_TANGENT)))
    for name, value in powers.items():
        out[f"input_power_{name}_w"] = value
    if "resonance_hz" in want:
        out["resonance_hz"] = float(longitudinal.modes(motor)[0][0])
    if not want & (set(LOAD_OUTPUTS) | set(NO_LOAD_OUTPUTS)):
        return {k: out[k] for k in outputs}, sim_s
    r0 = simulate.steady_state(motor, drive, preload_n, 0.0, **kw)
    sim_s += _sim_seconds(r0)
    v0 = float(r0.mean_velocity_m_s[0])
    e0 = _error(r0)[0]
    out["no_load_speed_m_s"] = v0
    out["no_load_speed_m_s_error"] = e0
    out["contact_fraction"] = float(r0.contact_fraction[0])
    out["step_per_cycle_m"] = v0 / drive.frequency_hz
    out["step_per_cycle_m_error"] = e0 / drive.frequency_hz
    if want & set(LOAD_OUTPUTS):
        f_top = motor.mu * preload_n
        # moving forward: the no-load speed is positive by more than 2 standard errors of its
        # per-cycle mean (a mover that only rocks in elastic stick has |v0| << its spread)
        stderr = float(r0.spread_m_s[0]) / math.sqrt(r0.measure_cycles)
        if v0 <= 2.0 * stderr or f_top <= 0:
            stall, power = 0.0, 0.0
            stall_err = power_err = 0.0
        else:
            n = int(sim.get("loads") or 6)
            loads = f_top * np.arange(1, n) / (n - 1)
            r1 = simulate.steady_state(motor, drive, preload_n, loads, **kw)
            sim_s += _sim_seconds(r1)
            f = np.concatenate([[0.0], loads])
            v = np.concatenate([[v0], r1.mean_velocity_m_s])
            e = np.concatenate([[e0], _error(r1)])
            m = int(sim.get("refine_loads") or 0)
            idx = np.flatnonzero((v[:-1] > 0) & (v[1:] <= 0))
            if m > 0 and idx.size:
                i = int(idx[0])
                extra = f[i] + (f[i + 1] - f[i]) * np.arange(1, m + 1) / (m + 1)
                r2 = simulate.steady_state(motor, drive, preload_n, extra, **kw)
                sim_s += _sim_seconds(r2)
                f = np.concatenate([f, extra])
                v = np.concatenate([v, r2.mean_velocity_m_s])
                e = np.concatenate([e, _error(r2)])
                order = np.argsort(f, kind="stable")
                f, v, e = f[order], v[order], e[order]
            stall, power = stall_and_power(f, v)
            stall_err, power_err = _stall_and_power_errors(f, v, e)
        out["stall_force_n"] = stall
        out["stall_force_n_error"] = stall_err
        out["max_power_w"] = power
        out["max_power_w_error"] = power_err
        for name, p_in in powers.items():
            out[f"efficiency_{name}"] = power / p_in if p_in > 0 else math.nan
            out[f"efficiency_{name}_error"] = power_err / p_in if p_in > 0 else math.nan
        out["efficiency"] = out["efficiency_reactive"]
        out["efficiency_error"] = out["efficiency_reactive_error"]
    return {k: out[k] for k in outputs}, sim_s


def _error(r: simulate.SteadyState) -> np.ndarray:
    """Per-trajectory error estimate (m/s) of a steady state, NaN without one."""
    if r.error_m_s is None:
        return np.full(r.preload_n.shape[0], math.nan)
    return np.asarray(r.error_m_s, dtype=float)


def _stall_and_power_errors(f: np.ndarray, v: np.ndarray, e: np.ndarray) -> tuple[float, float]:
    """Errors of :func:`stall_and_power` from the speed errors ``e`` (m/s): the stall's is the
    larger speed error of its bracket over the curve's slope there (N), the power's the load
    times the speed error at the best sample (W); NaN where undefined."""
    idx = np.flatnonzero((v[:-1] > 0) & (v[1:] <= 0))
    stall_err = math.nan
    if v[0] <= 0:
        stall_err = 0.0
    elif idx.size:
        i = int(idx[0])
        slope = (v[i] - v[i + 1]) / (f[i + 1] - f[i])
        stall_err = float(max(e[i], e[i + 1]) / slope) if slope > 0 else math.nan
    j = int(np.argmax(f * v))
    return stall_err, float(f[j] * e[j])


def evaluate_chunk(base_motor: Mapping[str, float], columns: Mapping[str, np.ndarray],
                   fixed: Mapping[str, float], outputs: Sequence[str],
                   sim: Mapping[str, int | float | None],
                   numba_threads: int | None = 1) -> dict[str, np.ndarray | float]:
    """Evaluate every variant of a chunk: ``columns`` maps each swept input to an array (same
    length), ``fixed`` gives the rest. Returns ``{output: float64 array}`` plus
    ``"simulated_s"`` (trajectory-seconds) and ``"wall_s"``. ``numba_threads``: kernel threads
    in this process (1: parallelism comes from running chunks side by side). A variant that
    raises ends the chunk with :class:`VariantFailed` naming it."""
    t0 = time.perf_counter()
    if numba_threads is not None:
        simulate.set_kernel_threads(numba_threads)
    lengths = {len(np.asarray(c)) for c in columns.values()}
    if len(lengths) > 1:
        raise ValueError(f"evaluate_chunk: input columns differ in length: {sorted(lengths)}")
    n = lengths.pop() if lengths else 1
    res = {o: np.full(n, np.nan) for o in outputs}
    sim_s = 0.0
    for i in range(n):
        swept = {k: float(np.asarray(c)[i]) for k, c in columns.items()}
        values = {**fixed, **swept}
        try:
            motor, drive, preload, cap = variant_setup(base_motor, values)
            electrical: dict[str, float] = {
                k: values[k] for k in ("supply_min_v", "supply_max_v", "loss_tangent")
                if k in values}
            one, s = evaluate_variant(motor, drive, preload, cap, outputs, sim, electrical)
        except Exception as exc:
            text = " ".join(str(exc).split())
            raise VariantFailed(i, swept, f"{type(exc).__name__}: {text}" if text
                                else type(exc).__name__, traceback.format_exc()) from exc
        sim_s += s
        for k, v in one.items():
            res[k][i] = v
    return {**res, "simulated_s": sim_s, "wall_s": time.perf_counter() - t0}
