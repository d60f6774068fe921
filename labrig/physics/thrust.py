"""Cycle-averaged thrust of the friction drive (paper Eqs. 11-16, docs/physics.md §3-4).

Over one drive cycle ``theta = wt`` the tip moves laterally at ``W sin(theta)``, ``W = w x_P``,
and presses on the mover with the unilateral normal force ``N = max(F0 + dF sin(theta), 0)``
(Eq. 12 with the contact-force amplitude ``dF = k3 |Y1|``). The friction on a mover at constant
velocity ``v`` is (Eq. 11) ``mu N sgn(s) + eps_c s [N > 0]`` with slip ``s = W sin(theta) - v``;
the average over the cycle (Eqs. 14-15) is the thrust ``F_e(v)``. Derivation of the branches
(``theta_P = arcsin(v / W)``, positive slip on ``(theta_P, pi - theta_P)``):

* full contact, ``F0 >= dF``, ``|v| <= W`` (the corrected Eq. 16 of notes section 4):
  ``F_e = (2 mu / pi)(dF cos theta_P - F0 theta_P) - eps_c v``;
* full contact, ``|v| > W``: the tip never overtakes the mover, ``F_e = -sgn(v) mu F0 - eps_c v``;
* partial contact, ``F0 < dF``: contact only on ``(-alpha, pi + alpha)``, ``alpha = arcsin(F0/dF)``.
  The mean normal force is then *not* F0 but
  ``N_bar = [F0 (pi + 2 alpha) + 2 dF cos(alpha)] / (2 pi)`` (clipping removes the tensile part),
  and the viscous part averages to ``V_c = eps_c [2 W cos(alpha) - (pi + 2 alpha) v] / (2 pi)``
  (the tip's mean velocity over the contact arc is not zero). With these:

  - ``-W sin(alpha) <= v <= W`` (notes section 4):
    ``F_e = mu [F0 (pi - 4 theta_P - 2 alpha) + dF (4 cos theta_P - 2 cos alpha)] / (2 pi) + V_c``;
  - ``v < -W sin(alpha)``: the slip is positive over the whole contact arc (this includes
    ``v < -W``), ``F_e = +mu N_bar + V_c`` -- the notes' formula does not hold there;
  - ``v > W``: ``F_e = -mu N_bar + V_c``.

Domain: the cycle average is a predictor of the time domain only for a heavy mover, a rigid
tangential contact and a drive away from the longitudinal modes
(:func:`labrig.physics.closed_form_domain.closed_form_domain`, docs/physics-numerics.md); the
default ``paper`` motor's compliant contact is outside it.

The law is not odd in ``v`` (the normal force is largest while the tip moves forward), so
negative velocities use the branches above, not a mirror image. A negative ``dF`` means a
contact force in antiphase with the tip velocity (reverse drive); substituting
``theta -> theta + pi`` gives ``F_e(v; -dF) = -F_e(-v; dF)``. The paper's printed Eq. 16 is kept
as :func:`thrust_paper_eq16_literal` for comparison only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.integrate import quad
from scipy.optimize import brentq

from labrig.physics.kinematics import StackDrive, tip_motion
from labrig.physics.longitudinal import (foot_response, frequency_response,
                                         normal_penetration_phasor_m)
from labrig.physics.params import MotorParams

__all__ = [
    "thrust_n", "thrust_paper_eq16_literal", "thrust_quadrature_n", "no_load_speed_m_s",
    "stall_force_n", "mean_normal_force_n", "MotorOperatingPoint", "operating_point",
    "thrust_curve", "no_load_speed", "stall_force", "PHASE_TOLERANCE_RAD",
]

#: contact phase (rad) off 0 / pi beyond which :class:`MotorOperatingPoint` leaves the closed
#: form for the exact-phase quadrature
PHASE_TOLERANCE_RAD = math.radians(5.0)


def _check(omega_rad_s: float, x_p_m: float, preload_n: float, delta_f_n: float, mu: float,
           eps_c_n_s_per_m: float) -> None:
    vals = {"omega_rad_s": (omega_rad_s, "(0, inf) rad/s", lambda x: x > 0),
            "x_p_m": (x_p_m, "[0, inf) m", lambda x: x >= 0),
            "preload_n": (preload_n, "[0, inf) N", lambda x: x >= 0),
            "delta_f_n": (delta_f_n, "(-inf, inf) N", lambda x: True),
            "mu": (mu, "[0, inf)", lambda x: x >= 0),
            "eps_c_n_s_per_m": (eps_c_n_s_per_m, "[0, inf) N s/m", lambda x: x >= 0)}
    for name, (value, rng, ok) in vals.items():
        try:
            fv = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number, got {value!r}") from None
        if not math.isfinite(fv) or not ok(fv):
            raise ValueError(f"{name} = {value!r} is outside the allowed range {rng}")


def mean_normal_force_n(preload_n: float, delta_f_n: float) -> float:
    """Cycle mean of the clipped normal force ``max(F0 + dF sin(theta), 0)`` (N): ``F0`` in full
    contact, ``[F0 (pi + 2 alpha) + 2 |dF| cos(alpha)] / (2 pi)`` when the contact opens."""
    f0, df = float(preload_n), abs(float(delta_f_n))
    if f0 >= df:
        return f0
    a = math.asin(f0 / df)
    return (f0 * (math.pi + 2 * a) + 2 * df * math.cos(a)) / (2 * math.pi)


def _thrust_forward(v: np.ndarray, w: float, f0: float, df: float, mu: float, eps: float
                    ) -> np.ndarray:
    """Thrust for ``df >= 0`` (contact force in phase with the tip velocity)."""
    if f0 == 0.0 and df == 0.0:
        return np.zeros_like(v)
    sgn = np.sign(v)
    if w == 0.0:  # tip at rest: pure sliding (zero at v = 0, where slip is zero throughout)
        nbar = mean_normal_force_n(f0, df)
        visc = -eps * v * (1.0 if f0 >= df else (math.pi + 2 * math.asin(f0 / df)) / (2 * math.pi))
        return -sgn * mu * nbar + visc
    theta_p = np.arcsin(np.clip(v / w, -1.0, 1.0))
    inside = np.abs(v) <= w
    if f0 >= df:
        return np.where(inside, (2 * mu / math.pi) * (df * np.cos(theta_p) - f0 * theta_p),
                        -sgn * mu * f0) - eps * v
    alpha = math.asin(f0 / df)
    nbar = mean_normal_force_n(f0, df)
    visc = eps * (2 * w * math.cos(alpha) - (math.pi + 2 * alpha) * v) / (2 * math.pi)
    middle = mu * (f0 * (math.pi - 4 * theta_p - 2 * alpha)
                   + df * (4 * np.cos(theta_p) - 2 * math.cos(alpha))) / (2 * math.pi)
    coul = np.where(v < -w * math.sin(alpha), mu * nbar, np.where(v > w, -mu * nbar, middle))
    return coul + visc


def thrust_n(v_m_s, *, omega_rad_s: float, x_p_m: float, preload_n: float, delta_f_n: float,
             mu: float, eps_c_n_s_per_m: float):
    """Cycle-averaged thrust ``F_e(v)`` (N) on a mover at constant velocity ``v_m_s`` (m/s): the
    corrected Eq. 16 in full and partial contact, plus the ``|v| > w x_P`` branches (module
    docstring). Vectorised over ``v_m_s``; a scalar in gives a float out. ``delta_f_n`` < 0 means
    a contact force in antiphase with the tip velocity (reverse drive)."""
    _check(omega_rad_s, x_p_m, preload_n, delta_f_n, mu, eps_c_n_s_per_m)
    v = np.asarray(v_m_s, dtype=float)
    w = float(omega_rad_s) * float(x_p_m)
    args = (w, float(preload_n), abs(float(delta_f_n)), float(mu), float(eps_c_n_s_per_m))
    out = _thrust_forward(v, *args) if delta_f_n >= 0 else -_thrust_forward(-v, *args)
    return float(out) if out.ndim == 0 else out


def thrust_paper_eq16_literal(v_m_s, *, omega_rad_s: float, x_p_m: float, delta_f_n: float,
                              mu: float, eps_c_n_s_per_m: float, x_q_m: float | None = None,
                              preload_n: float | None = None):
    """The paper's Eq. 16 as printed, for comparison only (notes section 4):
    ``F_e = eps_c w x_P / pi - eps_c v + 2 mu k_c y_Q / (pi w x_Q) (sqrt(w^2 x_P^2 - v^2)
    - w x_P arcsin(v / (w x_P)))`` with ``k_c y_Q = delta_f_n`` and ``x_Q = x_q_m`` (default
    ``x_P``). It has no preload term (``preload_n`` is accepted and ignored), so its no-load
    speed is ``0.674 w x_P`` whatever the preload. Defined only for ``|v| <= w x_P`` (NaN beyond)."""
    _check(omega_rad_s, x_p_m, 0.0 if preload_n is None else preload_n, delta_f_n, mu,
           eps_c_n_s_per_m)
    v = np.asarray(v_m_s, dtype=float)
    w = float(omega_rad_s) * float(x_p_m)
    wq = float(omega_rad_s) * float(x_p_m if x_q_m is None else x_q_m)
    with np.errstate(invalid="ignore", divide="ignore"):
        inside = np.abs(v) <= w
        vc = np.where(inside, v, np.nan)
        out = (eps_c_n_s_per_m * w / math.pi - eps_c_n_s_per_m * vc
               + 2 * mu * delta_f_n / (math.pi * wq)
               * (np.sqrt(w ** 2 - vc ** 2) - w * np.arcsin(vc / w)))
    return float(out) if out.ndim == 0 else out


def thrust_quadrature_n(v_m_s, *, omega_rad_s: float, x_p_m: float, preload_n: float,
                        delta_f_n: float, mu: float, eps_c_n_s_per_m: float,
                        contact_phase_rad: float = 0.0):
    """Numerical cycle average (N) of ``mu max(N, 0) sgn(s) + eps_c s [N > 0]``,
    ``N = F0 + dF sin(theta + contact_phase_rad)``, ``s = w x_P sin(theta) - v``: adaptive
    quadrature between the slip zeros and contact boundaries. The independent reference for
    :func:`thrust_n`; also handles a contact force at any phase to the tip velocity."""
    _check(omega_rad_s, x_p_m, preload_n, delta_f_n, mu, eps_c_n_s_per_m)
    w = float(omega_rad_s) * float(x_p_m)
    f0, df, phi = float(preload_n), float(delta_f_n), float(contact_phase_rad)

    def one(v: float) -> float:
        def integrand(th: float) -> float:
            s = w * math.sin(th) - v
            n = f0 + df * math.sin(th + phi)
            if n <= 0.0:
                return 0.0
            return mu * n * (s > 0) - mu * n * (s < 0) + eps_c_n_s_per_m * s

        cuts = [0.0, 2 * math.pi]
        if w > 0 and abs(v) <= w:
            tp = math.asin(v / w)
            cuts += [tp, math.pi - tp]
        if df != 0.0 and abs(f0 / df) <= 1.0:
            a = math.asin(-f0 / df)
            cuts += [a - phi, math.pi - a - phi]
        pts = sorted({round(c % (2 * math.pi), 15) for c in cuts[2:]} | {0.0, 2 * math.pi})
        total = 0.0
        for lo, hi in zip(pts[:-1], pts[1:]):
            if hi > lo:
                total += quad(integrand, lo, hi, epsabs=1e-13, epsrel=1e-12, limit=200)[0]
        return total / (2 * math.pi)

    v = np.asarray(v_m_s, dtype=float)
    out = np.vectorize(one, otypes=[float])(v)
    return float(out) if out.ndim == 0 else out


def stall_force_n(*, omega_rad_s: float, x_p_m: float, preload_n: float, delta_f_n: float,
                  mu: float, eps_c_n_s_per_m: float) -> float:
    """Thrust at zero velocity (N); ``2 mu dF / pi`` in full contact."""
    return thrust_n(0.0, omega_rad_s=omega_rad_s, x_p_m=x_p_m, preload_n=preload_n,
                    delta_f_n=delta_f_n, mu=mu, eps_c_n_s_per_m=eps_c_n_s_per_m)


def no_load_speed_m_s(*, omega_rad_s: float, x_p_m: float, preload_n: float, delta_f_n: float,
                      mu: float, eps_c_n_s_per_m: float, model: str = "corrected") -> float:
    """Mover velocity (m/s) where the thrust is zero (brentq; the thrust is non-increasing in v).
    ``model`` is ``"corrected"`` (:func:`thrust_n`) or ``"paper_literal"``
    (:func:`thrust_paper_eq16_literal`). In full contact it solves ``dF cos(theta0) = F0 theta0``,
    ``v0 = w x_P sin(theta0)``. Returns 0.0 if no velocity makes the thrust change sign."""
    kw = dict(omega_rad_s=omega_rad_s, x_p_m=x_p_m, preload_n=preload_n, delta_f_n=delta_f_n,
              mu=mu, eps_c_n_s_per_m=eps_c_n_s_per_m)
    if model == "corrected":
        fun = lambda v: thrust_n(v, **kw)  # noqa: E731
    elif model == "paper_literal":
        fun = lambda v: thrust_paper_eq16_literal(v, **kw)  # noqa: E731
    else:
        raise ValueError(f"model = {model!r} is not one of 'corrected', 'paper_literal'")
    w = float(omega_rad_s) * float(x_p_m)
    f_at_0 = fun(0.0)
    if f_at_0 == 0.0 or w == 0.0 and model == "paper_literal":
        return 0.0
    direction = 1.0 if f_at_0 > 0 else -1.0
    if model == "paper_literal":  # defined on |v| <= w x_P only, where it changes sign
        return float(brentq(fun, 0.0, direction * w, xtol=1e-15, rtol=1e-13))
    hi = w if w > 0 else 1e-3
    for _ in range(60):  # expand until the thrust changes sign
        if direction * fun(direction * hi) < 0:
            return float(brentq(fun, 0.0, direction * hi, xtol=1e-15, rtol=1e-13))
        hi *= 2.0
    return 0.0


# --- convenience on (params, drive, preload) ---------------------------------------------------

@dataclass(frozen=True)
class MotorOperatingPoint:
    """Everything the closed-form thrust needs, derived from a motor and its drive.

    ``delta_f_n`` is signed: ``|k3 + i w c3| |Y1|`` (the contact-force phasor, contact damping
    included) if the contact force's AC part is within 90 degrees of the tip's lateral velocity
    (forward), negative otherwise. ``contact_phase_rad`` is that phase (contact force minus
    lateral velocity). The closed form assumes it is 0 or pi; where it is further than
    ``PHASE_TOLERANCE_RAD`` from both (near a longitudinal mode), :meth:`thrust_n`,
    :meth:`no_load_speed_m_s` and :meth:`stall_force_n` use the quadrature with the exact phase
    (:meth:`thrust_quadrature_n`); ``closed_form_exact`` says which.
    """

    omega_rad_s: float
    x_p_m: float
    preload_n: float
    delta_f_n: float
    mu: float
    eps_c_n_s_per_m: float
    contact_phase_rad: float = 0.0

    def kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :func:`thrust_n` and friends."""
        return dict(omega_rad_s=self.omega_rad_s, x_p_m=self.x_p_m, preload_n=self.preload_n,
                    delta_f_n=self.delta_f_n, mu=self.mu, eps_c_n_s_per_m=self.eps_c_n_s_per_m)

    @property
    def tip_speed_m_s(self) -> float:
        """Peak lateral tip speed ``w x_P`` (m/s)."""
        return self.omega_rad_s * self.x_p_m

    @property
    def closed_form_exact(self) -> bool:
        """True when the contact phase is within ``PHASE_TOLERANCE_RAD`` of 0 or pi."""
        return abs(math.sin(self.contact_phase_rad)) <= math.sin(PHASE_TOLERANCE_RAD)

    def thrust_n(self, v_m_s):
        """Cycle-averaged thrust (N) at ``v_m_s`` (m/s): closed form, or the exact-phase
        quadrature where the phase is off 0 / pi (see the class)."""
        if self.closed_form_exact:
            return thrust_n(v_m_s, **self.kwargs())
        return self.thrust_quadrature_n(v_m_s)

    def thrust_quadrature_n(self, v_m_s):
        kw = self.kwargs()
        kw["delta_f_n"] = abs(kw["delta_f_n"])
        return thrust_quadrature_n(v_m_s, contact_phase_rad=self.contact_phase_rad, **kw)

    def no_load_speed_m_s(self) -> float:
        """Velocity (m/s) of zero thrust (closed form, or root of the exact-phase quadrature)."""
        if self.closed_form_exact:
            return no_load_speed_m_s(**self.kwargs())
        f0 = float(self.thrust_n(0.0))
        w = self.tip_speed_m_s
        if f0 == 0.0 or w == 0.0:
            return 0.0
        d = 1.0 if f0 > 0 else -1.0
        if d * float(self.thrust_n(d * w)) >= 0:
            return 0.0
        return float(brentq(lambda v: float(self.thrust_n(v)), 0.0, d * w, xtol=1e-12))

    def stall_force_n(self) -> float:
        """Thrust at zero velocity (N)."""
        if self.closed_form_exact:
            return stall_force_n(**self.kwargs())
        return float(self.thrust_n(0.0))


def operating_point(params: MotorParams, drive: StackDrive, preload_n: float
                    ) -> MotorOperatingPoint:
    """``omega``, ``x_P`` (kinematics, Eq. 1), the signed contact-force amplitude
    ``dF = |k3 + i w c3| |Y1|`` and its phase to the tip velocity (damped longitudinal model,
    Eqs. 5-8; the contact force's AC part is ``(k3 + i w c3) Y1``, Eq. 12 with contact
    damping; with a tilted stator ``Y1`` is the normal penetration
    :func:`~labrig.physics.longitudinal.normal_penetration_phasor_m` and ``x_P`` the amplitude
    of the tip's motion along the mover, ``x_tip - sin(tilt) y1``), with the motor's mu and
    eps_c."""
    tm = tip_motion(params, drive)
    kc = params.k3_n_per_m + 1j * drive.omega_rad_s * params.contact_damping_n_s_per_m
    x_p, x_phase = tm.lateral_amplitude_m, tm.lateral_phase_rad
    if params.tilt_rad:  # the normal penetration y1 + sin(tilt) x_tip (longitudinal.py)
        y1 = normal_penetration_phasor_m(params, drive) * kc
        # the tip's motion along the mover, x_tip - sin(tilt) y1
        foot_m, foot_rad = foot_response(params, drive)
        xt = (x_p * np.exp(1j * x_phase)
              - math.sin(params.tilt_rad) * foot_m * np.exp(1j * foot_rad))
        x_p, x_phase = abs(xt), float(np.angle(xt))
    else:
        y1 = complex(frequency_response(params, drive.frequency_hz, 1.0)[0]) \
            * tm.force_amplitude_n * np.exp(1j * tm.force_phase_rad) * kc
    df = abs(y1)
    if df > 0 and x_p > 0:
        d = float(np.angle(y1)) - (x_phase + math.pi / 2)
        phase = math.atan2(math.sin(d), math.cos(d))
    else:
        phase = 0.0
    c = math.cos(phase)
    signed = df if c > 1e-12 else (-df if c < -1e-12 else 0.0)
    op = MotorOperatingPoint(drive.omega_rad_s, x_p, float(preload_n), signed,
                             params.mu, params.viscous_n_s_per_m, phase)
    _check(op.omega_rad_s, op.x_p_m, op.preload_n, op.delta_f_n, op.mu, op.eps_c_n_s_per_m)
    return op


def thrust_curve(params: MotorParams, drive: StackDrive, preload_n: float, v_m_s):
    """Closed-form thrust (N) at mover velocities ``v_m_s`` (m/s) for a motor, drive and preload."""
    return operating_point(params, drive, preload_n).thrust_n(v_m_s)


def no_load_speed(params: MotorParams, drive: StackDrive, preload_n: float) -> float:
    """Closed-form no-load speed (m/s)."""
    return operating_point(params, drive, preload_n).no_load_speed_m_s()


def stall_force(params: MotorParams, drive: StackDrive, preload_n: float) -> float:
    """Closed-form stall force (N), thrust at zero velocity."""
    return operating_point(params, drive, preload_n).stall_force_n()
