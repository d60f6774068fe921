"""Reference integration of the time-domain model of :mod:`labrig.physics.simulate` with scipy's
adaptive ``solve_ivp``: the independent check of the compiled kernel, shared by the tests and
``benchmarks/bench_simulate.py`` (which imports it by path). Not part of the package."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from labrig.physics import longitudinal
from labrig.physics.kinematics import StackDrive, tip_motion
from labrig.physics.params import MotorParams
from labrig.physics.simulate import SimState, initial_state

# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReferenceResult:
    """Output of :func:`solve_ivp_reference` (one trajectory): samples at ``t_s`` (s) of ``y1``
    (m), ``normal_force_n`` (N), ``mover_x_m`` (m), ``mover_v_m_s`` (m/s); ``nfev`` right-hand side
    calls; ``mean_velocity_m_s`` = net displacement / duration."""

    t_s: np.ndarray
    y1_m: np.ndarray
    normal_force_n: np.ndarray
    mover_x_m: np.ndarray
    mover_v_m_s: np.ndarray
    nfev: int
    mean_velocity_m_s: float


def solve_ivp_reference(params: MotorParams, drive: StackDrive, preload_n: float, load_n: float,
                        duration_s: float, slip_velocity_m_s: float = 1e-5, *,
                        state: SimState | None = None, method: str = "RK45",
                        rtol: float = 1e-8, atol: float | None = None,
                        n_samples: int = 2001) -> ReferenceResult:
    """The model of this module for ``scipy.integrate.solve_ivp`` (default RK45), one trajectory,
    with regularised friction instead of exact stick (notes section 3):
    ``mu F_c tanh(slip / v_s) + eps_c slip`` with ``v_s = slip_velocity_m_s``.

    Rigid tangential contact (``k_x = inf``): state ``(y1, y2, y1', y2', x_m, v_m)``, slip
    ``v_tip - v_m``. Compliant: the tangential force ``F_t`` is a state,
    ``F_t' = k_x (v_tip - v_m - u)`` with the slip ``u`` solving
    ``mu F_c tanh(u / v_s) + eps_c u = F_t`` (Newton); separated contact relaxes the spring at the
    rate ``k_x / eps_c``, which is stiff: use ``method="LSODA"`` or ``"Radau"`` there.
    Rail friction is regularised the same way. A tilt (``tilt_rad``) enters as in the kernel:
    normal penetration ``y1 + sin(tilt) x_tip``, tip velocity along the mover
    ``v_tip - sin(tilt) y1'``. Starts from ``state`` (batch 1) or
    :func:`initial_state`.
    """
    from scipy.integrate import solve_ivp

    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s = {duration_s!r} is outside the allowed range (0, inf) s")
    if not slip_velocity_m_s > 0:
        raise ValueError(f"slip_velocity_m_s = {slip_velocity_m_s!r} is outside the allowed "
                         "range (0, inf) m/s")
    if state is None:
        state = initial_state(params, drive, preload_n, load_n)
    if state.batch != 1:
        raise ValueError(f"solve_ivp_reference needs a state of batch 1, got {state.batch}")
    p = params
    tm = tip_motion(p, drive)
    w = drive.omega_rad_s
    c = longitudinal.damping_matrix(p, include_contact=False)
    m1, m2, k1, k2, k3, c3 = p.m1_kg, p.m2_kg, p.k1_n_per_m, p.k2_n_per_m, p.k3_n_per_m, \
        p.contact_damping_n_s_per_m
    mu, eps, mass, rail, vs = p.mu, p.viscous_n_s_per_m, p.mover_mass_kg, p.rail_friction_n, \
        slip_velocity_m_s
    f0, fl = float(preload_n), float(load_n)
    rigid = math.isinf(p.tangential_stiffness_n_per_m)
    kx = p.tangential_stiffness_n_per_m
    X, phx, F, phf = tm.lateral_amplitude_m, tm.lateral_phase_rad, tm.force_amplitude_n, \
        tm.force_phase_rad

    st = math.sin(p.tilt_rad)  # tilt: normal penetration y1 + st x_tip, tangential x_tip - st y1

    def contact(y1, v1, t):
        yn = y1 + st * X * math.sin(w * t + phx)
        pen = f0 + k3 * yn
        return max(0.0, pen + c3 * (v1 + st * w * X * math.cos(w * t + phx))) if pen > 0 else 0.0

    def slip_of(ft, fc):
        """Solve mu fc tanh(u/vs) + eps u = ft for u (monotone; Newton with bisection guard)."""
        if fc == 0.0:  # separated: the spring relaxes through the viscous term (stiff)
            return ft / max(eps, 1e-6)
        if abs(ft) >= mu * fc and eps > 0:
            u = (ft - math.copysign(mu * fc, ft)) / eps
        else:
            u = vs * math.atanh(max(-1 + 1e-15, min(1 - 1e-15, ft / (mu * fc)))) if mu > 0 else \
                (ft / eps if eps > 0 else 0.0)
        for _ in range(50):
            th = math.tanh(u / vs)
            g = mu * fc * th + eps * u - ft
            dg = mu * fc * (1 - th * th) / vs + eps
            if dg <= 0:
                break
            step = g / dg
            u -= step
            if abs(step) <= 1e-14 * (abs(u) + vs):
                break
        return u

    def rhs(t, s):
        y1, y2, v1, v2 = s[0], s[1], s[2], s[3]
        fc = contact(y1, v1, t)
        fac = F * math.sin(w * t + phf)
        vtip = w * X * math.cos(w * t + phx) - st * v1
        if rigid:
            vm = s[5]
            slip = vtip - vm
            ft = (mu * fc * math.tanh(slip / vs) + eps * slip) if fc > 0 else 0.0
            dft = None
        else:
            ft, vm = s[4], s[6]
            u = slip_of(ft, fc)
            dft = kx * (vtip - vm - u)
        acc1 = (fac - k1 * (y1 - y2) - (c[0, 0] * v1 + c[0, 1] * v2) - (fc - f0)) / m1
        acc2 = (-fac - k2 * y2 + k1 * (y1 - y2) - (c[1, 0] * v1 + c[1, 1] * v2)) / m2
        am = (ft - fl - rail * math.tanh(vm / vs)) / mass
        if rigid:
            return [v1, v2, acc1, acc2, vm, am]
        return [v1, v2, acc1, acc2, dft, vm, am]

    s0 = [state.y1[0], state.y2[0], state.v1[0], state.v2[0]]
    if rigid:
        s0 += [state.mover_x_m[0], state.mover_v_m_s[0]]
        scale = [1e-9, 1e-9, 1e-5, 1e-5, 1e-9, 1e-6]
    else:
        s0 += [state.tangential_force_n[0], state.mover_x_m[0], state.mover_v_m_s[0]]
        scale = [1e-9, 1e-9, 1e-5, 1e-5, 1e-6, 1e-9, 1e-6]
    atol_arr: Any
    if atol is None:
        atol_arr = np.array(scale) * 1e-4
    else:
        atol_arr = atol
    t0 = state.t_s
    t_eval = np.linspace(t0, t0 + duration_s, int(n_samples))
    sol = solve_ivp(rhs, (t0, t0 + duration_s), s0, method=method, t_eval=t_eval, rtol=rtol,
                    atol=atol_arr)
    if not sol.success:
        raise RuntimeError(f"solve_ivp failed: {sol.message}")
    y1 = sol.y[0]
    fc = np.array([contact(a, b, t) for a, b, t in zip(sol.y[0], sol.y[2], sol.t)])
    xm = sol.y[-2]
    vm = sol.y[-1]
    return ReferenceResult(sol.t, y1, fc, xm, vm, int(sol.nfev),
                           float((xm[-1] - xm[0]) / duration_s))
