"""Compiled fixed-step kernel of the time-domain motor model (see :mod:`labrig.physics.simulate`).

One call integrates every trajectory of a batch (a serial loop over the batch for small
batches, numba ``prange`` threads from ``PARALLEL_MIN_BATCH`` on). The trajectories share the
drive frequency and the start time only: each has its own motor (a row of the parameter table
``params[b, P_*]``), preload, load, step ``dt[b]``, step count ``n_steps[b]`` and impact
sub-stepping ``n_sub[b]``, ``hold[b]``; its result depends on its own inputs only, never on
the rest of the batch or its order. State arrays are updated in place. All quantities SI.

Adding a motor parameter: append a column constant (``P_NEW = 20``) and raise ``N_PARAMS`` by
one, read ``par[b, P_NEW]`` into a local at the top of :func:`_trajectory` and use it, and fill
the column in ``simulate._kernel_row`` (the one place that builds a row from a ``MotorParams``
and a drive); no signature changes. Editing this file invalidates the numba cache (keyed on its
modification time), so the next call recompiles.

Per step (time ``t_i -> t_i + dt``):

1. longitudinal two-mass model (paper Eq. 5 with damping, notes section 2), velocity Verlet
   (kick-drift-kick; the second force evaluation takes the damping at the half-step velocity:
   a first-order symplectic Euler, whose velocities lag the positions by half a step, left
   the impact regime unconverged even with sub-steps), ``y`` measured from the static equilibrium under the mean preload ``F0``,
   positive compressing the contact::

       m1 y1'' =  F_ac(t) - k1 (y1 - y2) - (C y')_1 - (F_c - F0)
       m2 y2'' = -F_ac(t) - k2 y2 + k1 (y1 - y2) - (C y')_2

   with the unilateral contact force (Eq. 12, notes section 3)
   ``F_c = max(0, F0 + k3 y_n + c3 y_n')`` while ``F0 + k3 y_n > 0``, else 0, with the normal
   penetration ``y_n = y1 + sin(tilt) x_tip`` (stator axis tilted against the mover's normal;
   ``y_n = y1`` without tilt);
2. tangential contact: spring of compliance ``c_x`` between the prescribed tip (moving by
   ``x_tip - sin(tilt) y1`` along the mover) and the contact point, Coulomb friction
   ``mu F_c`` (Eq. 11) with exact stick by return mapping, viscous ``eps_c * slip`` in slip;
   the implicit (backward Euler) solution of the stick/slip step, with the friction limit from
   the new normal force and the tip velocity taken as its mean over the step,
   ``v_tip = (x_tip(t_i + dt) - x_tip(t_i)) / dt`` (the tip displacement is then exact: this
   converges much faster with a compliant contact than the end-of-step velocity);
3. mover: ``M v' = F_t - F_L - rail``, rail Coulomb friction applied implicitly (it can stop the
   mover but never reverses it); ``x_m += dt v_m`` with the new velocity.

Impacts (contact changes): a step whose contact state (``F_c > 0``) differs at its two ends is
discarded and redone as ``n_sub`` sub-steps of ``dt / n_sub``, and so are the next ``hold``
steps after any sub-step saw a change (the per-trajectory counter ``timer`` is state, so
segments resume exactly). With ``n_sub`` chosen from the contact mode (``simulate``), the
impacts are resolved while steady full contact runs at the coarse step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import config as numba_config
from numba import get_num_threads, njit, prange, set_num_threads

#: re-seed the incremental sine/cosine recurrence from the exact angle every this many steps
_RESEED = 2048

# columns of the per-trajectory parameter table ``params[b, P_*]`` of :func:`integrate` (SI)
P_X_AMP = 0  # tip lateral amplitude x_P (m)
P_PHI_X = 1  # its phase (rad)
P_F_AMP = 2  # lumped longitudinal force amplitude F (N)
P_PHI_F = 3  # its phase (rad)
P_M1 = 4  # drive-foot mass m1 (kg)
P_M2 = 5  # counterweight mass m2 (kg)
P_K1 = 6  # stack + flexure stiffness k1 (N/m)
P_K2 = 7  # counterweight mounting k2 (N/m)
P_K3 = 8  # normal contact stiffness k3 (N/m)
P_C11 = 9  # damping matrix C, contact excluded (N s/m)
P_C12 = 10
P_C21 = 11
P_C22 = 12
P_C3 = 13  # normal contact damping c3 (N s/m)
P_MU = 14  # Coulomb friction coefficient mu
P_EPS = 15  # viscous slip coefficient eps_c (N s/m)
P_CX = 16  # tangential contact compliance c_x (m/N, 0 = rigid)
P_MOVER_MASS = 17  # mover mass M (kg)
P_F_RAIL = 18  # rail Coulomb friction (N)
P_S_TILT = 19  # sin(tilt) of the stator axis against the mover's normal (0 = no tilt)
#: number of columns of the parameter table
N_PARAMS = 20


@njit(cache=True)
def _contact(f0, k3, c3, a1, u1):
    """Unilateral contact force (N): ``max(0, F0 + k3 y1 + c3 y1')`` while ``F0 + k3 y1 > 0``
    (``y1``, ``y1'``: the normal penetration and its rate, the tilt term included)."""
    pen = f0 + k3 * a1
    if pen <= 0.0:
        return 0.0
    fc = pen + c3 * u1
    return fc if fc > 0.0 else 0.0


@njit(cache=True)
def _longitudinal(h, s, c, s_new, c_new, a1, a2, u1, u2, fc, f_amp, cpf, spf, inv_m1, inv_m2,
                  k1, k2, k3, c11, c12, c21, c22, c3, f0, tx, tv):
    """Longitudinal part of a step of ``h`` seconds from drive angle (s, c) to (s_new, c_new):
    velocity Verlet (kick-drift-kick), damping and contact damping at the half-step velocity
    in the second force evaluation; returns the new ``(a1, a2, u1, u2, fc)``. ``tx``, ``tv``:
    the tilt's normal penetration ``sin(tilt) x_tip`` (m) and its rate (m/s) at the new angle,
    both 0.0 without tilt."""
    fac = f_amp * (s * cpf + c * spf)
    spring = k1 * (a1 - a2)
    acc1 = (fac - spring - (c11 * u1 + c12 * u2) - (fc - f0)) * inv_m1
    acc2 = (-fac - k2 * a2 + spring - (c21 * u1 + c22 * u2)) * inv_m2
    hh = 0.5 * h
    u1 += hh * acc1
    u2 += hh * acc2
    a1 += h * u1
    a2 += h * u2
    fac = f_amp * (s_new * cpf + c_new * spf)
    spring = k1 * (a1 - a2)
    if tx == 0.0 and tv == 0.0:
        fc = _contact(f0, k3, c3, a1, u1)
    else:
        fc = _contact(f0, k3, c3, a1 + tx, u1 + tv)
    acc1 = (fac - spring - (c11 * u1 + c12 * u2) - (fc - f0)) * inv_m1
    acc2 = (-fac - k2 * a2 + spring - (c21 * u1 + c22 * u2)) * inv_m2
    u1 += hh * acc1
    u2 += hh * acc2
    if tx == 0.0 and tv == 0.0:
        return a1, a2, u1, u2, _contact(f0, k3, c3, a1, u1)
    return a1, a2, u1, u2, _contact(f0, k3, c3, a1 + tx, u1 + tv)


@njit(cache=True)
def _tangential(h, dx_tip, f_t, x_m, v_m, fc, mu, eps, cx, h_m, inv_stick, inv_slip, cx_h,
                inv_h, dv_rail, fl):
    """Tangential contact and mover over a step of ``h`` seconds with the tip displacement
    ``dx_tip`` (m) and the new normal force ``fc``; returns the new ``(f_t, x_m, v_m)``.
    ``h_m = h / M``, ``inv_stick = 1 / (c_x + h h_m)``, ``inv_slip = 1 / (1 + eps (c_x / h +
    h_m))``, ``cx_h = c_x / h``, ``inv_h = 1 / h``, ``dv_rail = h_m F_rail``."""
    if fc > 0.0:
        # stick trial [c_x F_t + h (v_tip - v_m) + h^2 F_L / M] / (c_x + h^2 / M), written
        # about F_L so that a mover at rest under a held load stays exactly at rest
        trial = fl + (cx * (f_t - fl) + dx_tip - h * v_m) * inv_stick
        lim = mu * fc
        if abs(trial) <= lim:
            f_t = trial
        else:
            sg = 1.0 if trial > 0.0 else -1.0
            f_t = (sg * lim + eps * (dx_tip * inv_h + cx_h * f_t - v_m + h_m * fl)) * inv_slip
    else:
        f_t = 0.0
    v_m = v_m + h_m * (f_t - fl)
    if dv_rail > 0.0:
        if v_m > dv_rail:
            v_m -= dv_rail
        elif v_m < -dv_rail:
            v_m += dv_rail
        else:
            v_m = 0.0
    x_m += h * v_m
    return f_t, x_m, v_m


@njit(cache=True)
def _step_constants(h, mover_mass, cx, eps, f_rail
                    ) -> tuple[float, float, float, float, float, float]:
    """``(h_m, inv_stick, inv_slip, cx_h, inv_h, dv_rail)`` of :func:`_tangential` for step
    ``h``."""
    h_m = h / mover_mass
    return (h_m, 1.0 / (cx + h * h_m), 1.0 / (1.0 + eps * (cx / h + h_m)), cx / h, 1.0 / h,
            h_m * f_rail)


@njit(cache=True)
def _trajectory(b, theta0, omega, dts, steps, subs, holds, par, preload, load,
                y1, y2, v1, v2, ft, xm, vm, timer,
                stride, rec_y1, rec_v1, rec_fc, rec_ft, rec_xm, rec_vm,
                acc_fc, acc_contact):
    """Advance trajectory ``b`` of the batch (see :func:`integrate`)."""
    n_steps = steps[b]
    if n_steps == 0:  # nothing to do (and dt may be 0)
        acc_fc[b] = 0.0
        acc_contact[b] = 0.0
        return
    dt = dts[b]
    n_sub = subs[b]
    hold = holds[b]
    x_amp = par[b, P_X_AMP]
    phi_x = par[b, P_PHI_X]
    f_amp = par[b, P_F_AMP]
    phi_f = par[b, P_PHI_F]
    m1 = par[b, P_M1]
    m2 = par[b, P_M2]
    k1 = par[b, P_K1]
    k2 = par[b, P_K2]
    k3 = par[b, P_K3]
    c11 = par[b, P_C11]
    c12 = par[b, P_C12]
    c21 = par[b, P_C21]
    c22 = par[b, P_C22]
    c3 = par[b, P_C3]
    mu = par[b, P_MU]
    eps = par[b, P_EPS]
    cx = par[b, P_CX]
    mover_mass = par[b, P_MOVER_MASS]
    f_rail = par[b, P_F_RAIL]
    s_tilt = par[b, P_S_TILT]
    wdt = omega * dt
    cd = math.cos(wdt)
    sd = math.sin(wdt)
    cpx = math.cos(phi_x)
    spx = math.sin(phi_x)
    cpf = math.cos(phi_f)
    spf = math.sin(phi_f)
    inv_m1 = 1.0 / m1
    inv_m2 = 1.0 / m2
    # tilt: normal penetration sin(tilt) x_tip and its rate (amplitudes, m and m/s)
    tilt = s_tilt != 0.0
    tx_amp = s_tilt * x_amp
    tv_amp = s_tilt * x_amp * omega
    tx = 0.0
    tv = 0.0
    h = dt / n_sub
    coarse = _step_constants(dt, mover_mass, cx, eps, f_rail)
    fine_c = _step_constants(h, mover_mass, cx, eps, f_rail)
    cds = math.cos(wdt / n_sub)
    sds = math.sin(wdt / n_sub)
    inv_sub = 1.0 / n_sub
    f0 = preload[b]
    fl = load[b]
    a1 = y1[b]
    a2 = y2[b]
    u1 = v1[b]
    u2 = v2[b]
    f_t = ft[b]
    x_m = xm[b]
    v_m = vm[b]
    tm = timer[b]
    s_fc = 0.0
    n_c = 0.0
    # sine / cosine of the drive angle at the current time
    s = math.sin(theta0)
    c = math.cos(theta0)
    # contact force of the current state
    if tilt:
        tx = tx_amp * (s * cpx + c * spx)
        tv = tv_amp * (c * cpx - s * spx)
    pen = f0 + k3 * (a1 + tx)
    fc = 0.0
    if pen > 0.0:
        fc = pen + c3 * (u1 + tv)
        if fc < 0.0:
            fc = 0.0
    since_reseed = 0
    since_rec = 0
    for i in range(n_steps):
        # --- drive angle at t_{i+1}
        since_reseed += 1
        if since_reseed == _RESEED:
            since_reseed = 0
            th = theta0 + wdt * (i + 1)
            s_new = math.sin(th)
            c_new = math.cos(th)
        else:
            s_new = s * cd + c * sd
            c_new = c * cd - s * sd
        fine = tm > 0 and n_sub > 1
        if not fine:
            if tilt:
                tx = tx_amp * (s_new * cpx + c_new * spx)
                tv = tv_amp * (c_new * cpx - s_new * spx)
            b1, b2, w1, w2, fc_new = _longitudinal(dt, s, c, s_new, c_new, a1, a2, u1, u2, fc,
                                                   f_amp, cpf, spf, inv_m1, inv_m2, k1, k2, k3,
                                                   c11, c12, c21, c22, c3, f0, tx, tv)
            if n_sub == 1 or (fc_new > 0.0) == (fc > 0.0):
                dx_tip = x_amp * ((s_new - s) * cpx + (c_new - c) * spx)
                if tilt:  # tangential share of the foot's normal motion
                    dx_tip -= s_tilt * (b1 - a1)
                a1, a2, u1, u2, fc = b1, b2, w1, w2, fc_new
                f_t, x_m, v_m = _tangential(dt, dx_tip, f_t, x_m, v_m, fc, mu, eps, cx,
                                            *coarse, fl)
                if fc > 0.0:
                    n_c += 1.0
                    s_fc += fc
            else:
                fine = True
        if fine:
            changed = False
            ss = s
            cc = c
            for j in range(n_sub):
                if j == n_sub - 1:
                    sn = s_new
                    cn = c_new
                else:
                    sn = ss * cds + cc * sds
                    cn = cc * cds - ss * sds
                was = fc > 0.0
                if tilt:
                    tx = tx_amp * (sn * cpx + cn * spx)
                    tv = tv_amp * (cn * cpx - sn * spx)
                a_old = a1
                a1, a2, u1, u2, fc = _longitudinal(h, ss, cc, sn, cn, a1, a2, u1, u2, fc,
                                                   f_amp, cpf, spf, inv_m1, inv_m2, k1, k2, k3,
                                                   c11, c12, c21, c22, c3, f0, tx, tv)
                dx_tip = x_amp * ((sn - ss) * cpx + (cn - cc) * spx)
                if tilt:
                    dx_tip -= s_tilt * (a1 - a_old)
                f_t, x_m, v_m = _tangential(h, dx_tip, f_t, x_m, v_m, fc, mu, eps, cx, *fine_c,
                                            fl)
                if (fc > 0.0) != was:
                    changed = True
                if fc > 0.0:
                    n_c += inv_sub
                    s_fc += fc * inv_sub
                ss = sn
                cc = cn
            if changed:
                tm = hold
            elif tm > 0:
                tm -= 1
        s = s_new
        c = c_new
        since_rec += 1
        if since_rec == stride:
            since_rec = 0
            rec = (i + 1) // stride - 1
            rec_y1[b, rec] = a1
            rec_v1[b, rec] = u1
            rec_fc[b, rec] = fc
            rec_ft[b, rec] = f_t
            rec_xm[b, rec] = x_m
            rec_vm[b, rec] = v_m
    y1[b] = a1
    y2[b] = a2
    v1[b] = u1
    v2[b] = u2
    ft[b] = f_t
    xm[b] = x_m
    vm[b] = v_m
    timer[b] = tm
    acc_fc[b] = s_fc
    acc_contact[b] = n_c


@njit(cache=True, parallel=True)
def _integrate_parallel(theta0, omega, dts, steps, subs, holds, par, preload, load,
                        y1, y2, v1, v2, ft, xm, vm, timer,
                        stride, rec_y1, rec_v1, rec_fc, rec_ft, rec_xm, rec_vm,
                        acc_fc, acc_contact, order, lane_start):
    # one prange iteration per lane (= per thread): lane t runs order[lane_start[t]:
    # lane_start[t + 1]] in turn
    for t in prange(lane_start.shape[0] - 1):
        for j in range(lane_start[t], lane_start[t + 1]):
            _trajectory(order[j], theta0, omega, dts, steps, subs, holds, par, preload, load,
                        y1, y2, v1, v2, ft, xm, vm, timer,
                        stride, rec_y1, rec_v1, rec_fc, rec_ft, rec_xm, rec_vm,
                        acc_fc, acc_contact)


@njit(cache=True)
def _integrate_serial(theta0, omega, dts, steps, subs, holds, par, preload, load,
                      y1, y2, v1, v2, ft, xm, vm, timer,
                      stride, rec_y1, rec_v1, rec_fc, rec_ft, rec_xm, rec_vm,
                      acc_fc, acc_contact):
    for b in range(preload.shape[0]):
        _trajectory(b, theta0, omega, dts, steps, subs, holds, par, preload, load,
                    y1, y2, v1, v2, ft, xm, vm, timer,
                    stride, rec_y1, rec_v1, rec_fc, rec_ft, rec_xm, rec_vm,
                    acc_fc, acc_contact)


#: smallest batch run on parallel threads (thread start-up costs more than it saves below it)
PARALLEL_MIN_BATCH = 4


@njit(cache=True)
def lanes(cost, n_lanes):
    """Split a batch into ``n_lanes`` lanes of about equal total ``cost`` (one lane per thread
    of :func:`_integrate_parallel`; numba hands each thread one contiguous chunk of a
    ``prange``, so without lanes a batch sorted by cost loads one thread with the expensive
    trajectories): sorted by cost (descending) and dealt out in a snake (0, 1, .., n-1, n-1,
    .., 0). Returns ``(order, lane_start)`` (int64): lane ``t`` runs ``order[lane_start[t]:
    lane_start[t + 1]]``. Results do not depend on the lanes."""
    batch = cost.shape[0]
    n = max(1, min(n_lanes, batch))
    ranked = np.argsort(-cost, kind="mergesort")
    lane = np.empty(batch, dtype=np.int64)
    lane_start = np.zeros(n + 1, dtype=np.int64)
    for r in range(batch):
        k = r % (2 * n)
        lane[r] = k if k < n else 2 * n - 1 - k
        lane_start[lane[r] + 1] += 1
    for t in range(n):
        lane_start[t + 1] += lane_start[t]
    order = np.empty(batch, dtype=np.int64)
    fill = lane_start[:-1].copy()
    for r in range(batch):
        order[fill[lane[r]]] = ranked[r]
        fill[lane[r]] += 1
    return order, lane_start


def integrate(theta0, omega, dt, n_steps, n_sub, hold, params, preload, load,
              y1, y2, v1, v2, ft, xm, vm, timer,
              stride, rec_y1, rec_v1, rec_fc, rec_ft, rec_xm, rec_vm,
              acc_fc, acc_contact) -> None:
    """Advance trajectory ``b`` by ``n_steps[b]`` steps of ``dt[b]`` seconds, for every ``b``
    of the batch (state arrays in place).

    ``theta0 = omega * t0`` (rad) is the drive angle at the start (shared: one drive, one start
    time); trajectory ``b``'s tip lateral position is ``x_amp sin(theta + phi_x)`` and its
    longitudinal force ``f_amp sin(theta + phi_f)`` (``params[b, P_X_AMP]``, ...).
    ``params`` (float, ``(batch, N_PARAMS)``) holds each trajectory's motor, one column per
    ``P_*`` constant; ``dt`` (float), ``n_steps``, ``n_sub`` (>= 1) and ``hold`` (int64) have
    shape (batch,). ``n_sub[b]`` sub-steps resolve a step with a contact change and the
    ``hold[b]`` steps after one; ``timer`` (int64, batch) counts those steps down. When
    ``stride > 0`` (every ``n_steps[b]`` equal, else ``ValueError``) the state after every
    ``stride``-th step goes to the ``rec_*`` arrays (shape ``(batch, n_steps // stride)``).
    ``acc_fc`` / ``acc_contact`` (float, batch) receive the sum over steps of the normal force
    (N) and of the fraction of each step in contact. Trajectories run in parallel threads
    (numba ``prange``, :func:`lanes` balanced by their step counts) when the batch has at least
    ``PARALLEL_MIN_BATCH`` of them.
    """
    batch = preload.shape[0]
    if params.shape != (batch, N_PARAMS):
        raise ValueError(f"params has shape {params.shape}, expected ({batch}, {N_PARAMS})")
    for name, a in (("dt", dt), ("n_steps", n_steps), ("n_sub", n_sub), ("hold", hold),
                    ("load", load), ("timer", timer)):
        if a.shape != (batch,):
            raise ValueError(f"{name} has shape {a.shape}, the batch has {batch}")
    if stride > 0 and batch and np.any(n_steps != n_steps[0]):
        raise ValueError("recording (stride > 0) needs the same n_steps for every trajectory")
    args = (theta0, omega, dt, n_steps, n_sub, hold, params, preload, load,
            y1, y2, v1, v2, ft, xm, vm, timer,
            stride, rec_y1, rec_v1, rec_fc, rec_ft, rec_xm, rec_vm,
            acc_fc, acc_contact)
    if batch >= PARALLEL_MIN_BATCH:
        _integrate_parallel(*args, *lanes(n_steps.astype(np.float64), get_num_threads()))
    else:
        _integrate_serial(*args)


def set_kernel_threads(threads: int) -> None:
    """Run this thread's kernels on ``threads`` numba threads (at least 1, at most the process's
    ``NUMBA_NUM_THREADS``; numba's setting is per calling thread)."""
    limit = int(getattr(numba_config, "NUMBA_NUM_THREADS", 1))
    set_num_threads(max(1, min(int(threads), limit)))


def single_threaded(fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` with this thread's kernels on one numba thread: a Dask task's
    wrapper, so parallelism comes from the workers side by side and not from each worker's
    threads as well (a worker's ``NUMBA_NUM_THREADS`` environment arrives after numba is
    imported by the spawned process's main module, so it cannot be relied on). The thread's
    setting is restored after the call."""
    before = get_num_threads()
    set_kernel_threads(1)
    try:
        return fn(*args, **kwargs)
    finally:
        set_num_threads(before)


def empty_records(batch: int, n_rec: int) -> tuple[np.ndarray, ...]:
    """Six ``(batch, n_rec)`` float arrays for :func:`integrate`'s ``rec_*`` arguments."""
    return tuple(np.empty((batch, n_rec)) for _ in range(6))
