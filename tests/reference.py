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


# ----------------------------------------------------------------------------------------------
# event-driven hybrid reference: exact contact changes and exact stick/slip (issue 22 item 2)
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class HybridResult:
    """Output of :func:`hybrid_reference` (one trajectory): ``mean_velocity_m_s`` over the
    ``measure_cycles`` cycles after ``settle_cycles``; ``window_means_m_s`` the means of
    ``windows`` equal parts of the measurement; ``standard_error_m_s`` their spread / sqrt(n);
    ``events``: mode changes (contact, stick/slip, rail stick) in the whole run; ``nfev``
    right-hand-side calls; ``final`` the state vector at the end."""

    mean_velocity_m_s: float
    window_means_m_s: np.ndarray
    standard_error_m_s: float
    events: int
    nfev: int
    final: np.ndarray


def hybrid_reference(params: MotorParams, drive: StackDrive, preload_n: float, load_n: float,
                     *, state: SimState | None = None, settle_cycles: int = 20,
                     measure_cycles: int = 40, windows: int = 4, rtol: float = 1e-9,
                     method: str = "LSODA") -> HybridResult:
    """The equations of :mod:`labrig.physics.simulate` integrated by ``scipy.integrate.solve_ivp``
    (LSODA or Radau) between events, with no regularisation:

    * contact closed while ``min(F0 + k3 y_n, F0 + k3 y_n + c3 y_n') > 0`` (event on it), the
      contact force then ``F0 + k3 y_n + c3 y_n'``; open: tangential force 0;
    * stick: ``F_t' = k_x (v_tip - v_m)`` until ``|F_t| = mu F_c`` (event); slip of sign
      ``s``: ``F_t = s mu F_c + eps u`` with the slip velocity ``u = v_tip - v_m - s mu F_c' /
      k_x`` (the spring's rate, the ``eps u'`` term of time scale ``eps / k_x`` left out) until
      ``s u = 0`` (event) -> stick;
    * mover ``M v_m' = F_t - F_L - F_rail sgn(v_m)``; with rail friction the mover sticks at
      ``v_m = 0`` (event) while ``|F_t - F_L| <= F_rail`` (event).

    ``method``: LSODA (a segment whose event LSODA's dense output cannot bracket is redone by
    Radau) or Radau. Compliant tangential contact only (finite ``k_x``). Starts from ``state`` (batch 1, at a
    whole drive cycle) or :func:`initial_state`, at its time."""
    from scipy.integrate import solve_ivp

    p = params
    kx = p.tangential_stiffness_n_per_m
    if not math.isfinite(kx):
        raise ValueError("hybrid_reference needs a finite tangential_stiffness_n_per_m")
    if state is None:
        state = initial_state(p, drive, preload_n, load_n)
    if state.batch != 1:
        raise ValueError(f"hybrid_reference needs a state of batch 1, got {state.batch}")
    tm = tip_motion(p, drive)
    w = drive.omega_rad_s
    c = longitudinal.damping_matrix(p, include_contact=False)
    c11, c12, c21, c22 = float(c[0, 0]), float(c[0, 1]), float(c[1, 0]), float(c[1, 1])
    m1, m2, k1, k2, k3, c3 = (p.m1_kg, p.m2_kg, p.k1_n_per_m, p.k2_n_per_m, p.k3_n_per_m,
                              p.contact_damping_n_s_per_m)
    mu, eps, mass, rail = p.mu, p.viscous_n_s_per_m, p.mover_mass_kg, p.rail_friction_n
    f0, fl = float(preload_n), float(load_n)
    X, phx, F, phf = (tm.lateral_amplitude_m, tm.lateral_phase_rad, tm.force_amplitude_n,
                      tm.force_phase_rad)
    st = math.sin(p.tilt_rad)
    sin, cos = math.sin, math.cos

    def normal(t, y1, v1):
        """(penetration force F0 + k3 y_n, raw contact force, its rate's parts)."""
        yn = y1 + st * X * sin(w * t + phx)
        vn = v1 + st * w * X * cos(w * t + phx)
        pen = f0 + k3 * yn
        return pen, pen + c3 * vn, vn

    def longi(t, y, fc):
        y1, y2, v1, v2 = y[0], y[1], y[2], y[3]
        fac = F * sin(w * t + phf)
        a1 = (fac - k1 * (y1 - y2) - (c11 * v1 + c12 * v2) - (fc - f0)) / m1
        a2 = (-fac - k2 * y2 + k1 * (y1 - y2) - (c21 * v1 + c22 * v2)) / m2
        return a1, a2

    def forces(t, y, mode):
        """(F_c, a1, a2, v_tip, F_t, u) in ``mode = (closed, tang, mover)``; ``tang`` 0 stick,
        +-1 slip; ``mover`` 0 moving, 1 stuck at rest."""
        closed, tang, _ = mode
        pen, raw, vn = normal(t, y[0], y[2])
        fc = raw if closed else 0.0
        a1, a2 = longi(t, y, fc)
        vtip = w * X * cos(w * t + phx) - st * y[2]
        u = 0.0
        if not closed:
            ft = 0.0
        elif tang == 0:
            ft = y[4]
        else:
            an = a1 - st * w * w * X * sin(w * t + phx)
            dfc = k3 * vn + c3 * an
            u = vtip - y[6] - tang * mu * dfc / kx
            ft = tang * mu * fc + eps * u
        return fc, a1, a2, vtip, ft, u

    def rhs(t, y, mode):
        closed, tang, stuck = mode
        fc, a1, a2, vtip, ft, u = forces(t, y, mode)
        dft = kx * (vtip - y[6]) if (closed and tang == 0) else 0.0
        if stuck:
            am = 0.0
        else:
            v = y[6] if y[6] != 0.0 else ft - fl  # just unstuck: moves the way the force pushes
            sg = 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)
            am = (ft - fl - rail * sg) / mass
        return [y[2], y[3], a1, a2, dft, y[6], am]

    def choose(t, y, prev, fired=""):
        """Mode after the event ``fired`` ("" at the start: from the state alone; ``y``
        adjusted in place)."""
        pen, raw, _ = normal(t, y[0], y[2])
        closed = (not prev[0]) if fired == "contact" else (pen > 0 and raw > 0)
        fc = max(raw, 0.0)
        tang = 0
        if not closed:
            y[4] = 0.0
        elif fired == "stick" or (fired == "" and abs(y[4]) > mu * fc):
            tang = 1 if y[4] > 0 else -1
            y[4] = tang * mu * fc
        elif fired == "slip":
            y[4] = prev[1] * mu * fc
        elif prev[0] and prev[1] != 0 and fired != "contact":
            tang = prev[1]
        stuck = prev[2]
        if fired == "rest":
            y[6] = 0.0
            ft = forces(t, y, (closed, tang, 1))[4]
            stuck = 1 if abs(ft - fl) <= rail else 0
        elif fired == "unstick":
            stuck = 0
        elif fired == "" and rail > 0 and y[6] == 0.0:
            ft = forces(t, y, (closed, tang, 1))[4]
            stuck = 1 if abs(ft - fl) <= rail else 0
        return (closed, tang, stuck)

    def make_events(mode, t_now):
        closed, tang, stuck = mode
        evs = []
        names.clear()

        def contact_ev(t, y):
            pen, raw, _ = normal(t, y[0], y[2])
            return min(pen, raw)
        contact_ev.terminal = True  # type: ignore[attr-defined]
        contact_ev.direction = -1.0 if closed else 1.0  # type: ignore[attr-defined]
        evs.append(contact_ev)
        names.append("contact")
        if closed and tang == 0:
            def stick_ev(t, y):
                pen, raw, _ = normal(t, y[0], y[2])
                return mu * raw - abs(y[4])
            stick_ev.terminal = True  # type: ignore[attr-defined]
            stick_ev.direction = -1.0  # type: ignore[attr-defined]
            evs.append(stick_ev)
            names.append("stick")
        elif closed:
            def slip_ev(t, y):
                return tang * forces(t, y, mode)[5]
            slip_ev.terminal = True  # type: ignore[attr-defined]
            slip_ev.direction = -1.0  # type: ignore[attr-defined]
            evs.append(slip_ev)
            names.append("slip")
        if rail > 0:
            if stuck:
                def unstick_ev(t, y):
                    return rail - abs(forces(t, y, mode)[4] - fl)
                unstick_ev.terminal = True  # type: ignore[attr-defined]
                unstick_ev.direction = -1.0  # type: ignore[attr-defined]
                evs.append(unstick_ev)
                names.append("unstick")
            else:
                def rest_ev(t, y):
                    return y[6]
                rest_ev.terminal = True  # type: ignore[attr-defined]
                v0 = y_now[6] if y_now[6] != 0.0 else forces(t_now, y_now, mode)[4] - fl
                rest_ev.direction = -1.0 if v0 > 0 else 1.0  # type: ignore[attr-defined]
                evs.append(rest_ev)
                names.append("rest")
        return evs

    names: list[str] = []
    period = 1.0 / drive.frequency_hz
    # events are found by a sign change between steps: a step never spans a tenth of the
    # foot's contact period nor a twentieth of the drive period
    contact_period = 2 * math.pi * math.sqrt(m1 / (k1 + k3))
    max_step = min(period / 20, contact_period / 10)
    fallbacks = 0
    t = float(state.t_s)
    y_now = np.array([state.y1[0], state.y2[0], state.v1[0], state.v2[0],
                      state.tangential_force_n[0], state.mover_x_m[0], state.mover_v_m_s[0]])
    scale = np.array([1e-9, 1e-9, 1e-5, 1e-5, 1e-6, 1e-9, 1e-6])
    mode = choose(t, y_now, (False, 0, 0))
    total = int(settle_cycles) + int(measure_cycles)
    marks = [t + settle_cycles * period + k * measure_cycles * period / windows
             for k in range(windows + 1)]
    x_marks: list[float] = []
    events = nfev = 0
    mark_i = 0
    t_end = t + total * period
    stalls = 0
    while mark_i <= windows:
        target = marks[mark_i]
        if t >= target - 1e-15 * period:
            x_marks.append(float(y_now[5]))
            mark_i += 1
            continue
        m = mode
        span = (t, min(target, t_end))
        try:
            sol = solve_ivp(lambda tt, yy: rhs(tt, yy, m), span, y_now, method=method,
                            rtol=rtol, atol=scale * rtol * 10, events=make_events(m, t),
                            max_step=max_step)
        except ValueError:  # LSODA's dense output missed an event's bracket: this segment again
            fallbacks += 1
            sol = solve_ivp(lambda tt, yy: rhs(tt, yy, m), span, y_now, method="Radau",
                            rtol=rtol, atol=scale * rtol * 10, events=make_events(m, t),
                            max_step=max_step)
        nfev += int(sol.nfev)
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed: {sol.message}")
        t_new = float(sol.t[-1])
        y_now = np.array(sol.y[:, -1], dtype=float)
        if sol.status == 1:  # an event: change mode
            events += 1
            if m[2] == 0 and rail > 0 and abs(y_now[6]) < 1e-12:
                y_now[6] = 0.0
            stalls = stalls + 1 if t_new - t < 1e-12 * period else 0
            if stalls > 50:
                raise RuntimeError(f"hybrid_reference: mode chatter at t = {t_new!r} s")
            fired = names[next(i for i, te in enumerate(sol.t_events) if len(te))]
            mode = choose(t_new, y_now, m, fired)
        t = t_new
    xs = np.array(x_marks)
    span = measure_cycles * period
    wm = np.diff(xs) / (span / windows)
    return HybridResult(float((xs[-1] - xs[0]) / span), wm,
                        float(wm.std(ddof=1) / math.sqrt(windows)) if windows > 1 else 0.0,
                        events, nfev, y_now)


def kernel_window(params: MotorParams, drive: StackDrive, state: SimState, preload_n: float,
                  load_n: float, cycles: int, steps_per_cycle: int, impact_steps: int
                  ) -> tuple[float, float]:
    """``(mean mover velocity m/s, contact fraction)`` of the kernel over ``cycles`` drive cycles
    from ``state`` (at a whole cycle) at exactly ``steps_per_cycle`` steps per cycle and
    ``impact_steps`` steps per contact period in impacts: one step of the ladder of
    ``steady_state(..., error_tolerance=...)``."""
    from labrig.physics import simulate as S

    arrays = state.arrays() + [state.timer()]
    x0 = float(arrays[5][0])
    period = 1.0 / drive.frequency_hz
    n = cycles * steps_per_cycle
    _, _, acc_n = S._run(params, drive, arrays, 0.0, n, period / steps_per_cycle,
                         np.array([preload_n]), np.array([load_n]), 0, impact_steps)
    return (float(arrays[5][0]) - x0) / (cycles * period), float(acc_n[0]) / n
