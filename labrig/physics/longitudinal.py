"""Longitudinal two-mass model of the stator (paper Eqs. 5-10, docs/physics.md §2).

    M y'' + C y' + K y = F_y(t) [1, -1],   M = diag(m1, m2),
    K = [[k1 + k3, -k1], [-k1, k1 + k2]]

``y1`` is the drive foot (positive towards the mover: compresses the contact spring k3), ``y2``
the counterweight; ``k2`` is read as the counterweight's mounting stiffness (never defined in the
paper). Departures from the paper, as the notes fix them:

* the paper has no damping term although it calls the foot a damped mass: labrig adds modal
  damping (ratio ``damping_ratio`` on both modes) and optionally the normal contact damping;
* one lumped force ``F_y`` (see :mod:`labrig.physics.kinematics`) replaces the inconsistent
  prefactors of Eqs. 3 and 7; Eq. 9's rho, rho' are typos for gamma, gamma';
* Eq. 8's ``|Delta|`` is used *signed*: its sign carries the phase of the contact force;
* Eq. 10 is ``Delta' = k1 k2 + k1 k3 + k2 k3`` (the determinant of K).

Complex amplitudes follow ``y(t) = Im(Y e^{iwt})`` for a force ``Im(F e^{iwt})``. Only the AC
part is modelled here; the DC bias is absorbed in the preload (mean contact force).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import eigh
from scipy.optimize import minimize_scalar

from labrig.physics.kinematics import StackDrive, tip_motion
from labrig.physics.params import MotorParams

__all__ = [
    "mass_matrix", "stiffness_matrix", "damping_matrix", "modes", "frequency_response",
    "foot_amplitude_closed_form", "static_offsets", "contact_force_amplitude_n", "foot_response",
    "time_response", "tilt_response", "normal_penetration_phasor_m", "amplitude_change_percent",
    "resonance_peak_hz",
]

_LOAD = np.array([1.0, -1.0])


def mass_matrix(p: MotorParams) -> np.ndarray:
    """``M = diag(m1, m2)`` (kg), Eq. 5."""
    return np.diag([p.m1_kg, p.m2_kg]).astype(float)


def stiffness_matrix(p: MotorParams) -> np.ndarray:
    """``K = [[k1 + k3, -k1], [-k1, k1 + k2]]`` (N/m), Eq. 5."""
    k1, k2, k3 = p.k1_n_per_m, p.k2_n_per_m, p.k3_n_per_m
    return np.array([[k1 + k3, -k1], [-k1, k1 + k2]], dtype=float)


def _undamped_modes(p: MotorParams) -> tuple[np.ndarray, np.ndarray]:
    """Angular frequencies (rad/s, ascending) and mass-normalised shapes (columns)."""
    w2, phi = eigh(stiffness_matrix(p), mass_matrix(p))
    return np.sqrt(np.clip(w2, 0.0, None)), phi


def damping_matrix(p: MotorParams, include_contact: bool = True) -> np.ndarray:
    """Damping matrix (N s/m): modal ratio ``damping_ratio`` on both undamped modes,
    ``C = M Phi diag(2 zeta w_n) Phi^T M`` (Phi mass-normalised), plus
    ``contact_damping_n_s_per_m`` at [0, 0] when ``include_contact`` (the time-domain simulator
    passes False and applies contact damping inside the unilateral contact force). Not in the
    paper (notes section 2)."""
    wn, phi = _undamped_modes(p)
    m = mass_matrix(p)
    c = m @ phi @ np.diag(2.0 * p.damping_ratio * wn) @ phi.T @ m
    if include_contact:
        c[0, 0] += p.contact_damping_n_s_per_m
    return c


def modes(p: MotorParams) -> tuple[np.ndarray, np.ndarray]:
    """Undamped natural frequencies (Hz, ascending, shape (2,)) and mode shapes
    (``shapes[:, j]`` is mode j as (y1, y2), scaled so its largest component is +1)."""
    wn, phi = _undamped_modes(p)
    shapes = phi.copy()
    for j in range(2):
        k = int(np.argmax(np.abs(shapes[:, j])))
        shapes[:, j] /= shapes[k, j]
    return wn / (2.0 * math.pi), shapes


def frequency_response(p: MotorParams, freq_hz, force_amplitude_n: float = 1.0,
                       include_contact: bool = True) -> np.ndarray:
    """Steady-state complex amplitudes of ``(y1, y2)`` (m) for the force ``F_a [1, -1] e^{iwt}``:
    ``(K - w^2 M + i w C) Y = F_a [1, -1]`` (Eqs. 5-8 with damping). Vectorised: the result has
    shape ``np.shape(freq_hz) + (2,)``, e.g. (n, 2) for n frequencies."""
    f = np.asarray(freq_hz, dtype=float)
    if np.any(~np.isfinite(f)) or np.any(f < 0):
        raise ValueError("frequency_response freq_hz must be finite and in [0, inf) Hz")
    w = 2.0 * math.pi * f.reshape(-1)
    m, k, c = mass_matrix(p), stiffness_matrix(p), damping_matrix(p, include_contact)
    a = k[None] - (w ** 2)[:, None, None] * m[None] + 1j * w[:, None, None] * c[None]
    b = np.broadcast_to(force_amplitude_n * _LOAD.astype(complex), (w.size, 2))[..., None]
    y = np.linalg.solve(a, b)[..., 0]
    return y.reshape(f.shape + (2,))


def foot_amplitude_closed_form(p: MotorParams, freq_hz, force_amplitude_n: float = 1.0
                               ) -> tuple[np.ndarray, np.ndarray]:
    """Undamped closed form (Eqs. 7-8 as the notes correct them): ``A1 = F_a (k2 - w^2 m2)/Delta``,
    ``A2 = F_a (w^2 m1 - k3)/Delta`` with the *signed*
    ``Delta = (k1 + k3 - w^2 m1)(k1 + k2 - w^2 m2) - k1^2``. Returns signed ``(A1, A2)`` (m)."""
    w2 = (2.0 * math.pi * np.asarray(freq_hz, dtype=float)) ** 2
    k1, k2, k3 = p.k1_n_per_m, p.k2_n_per_m, p.k3_n_per_m
    delta = (k1 + k3 - w2 * p.m1_kg) * (k1 + k2 - w2 * p.m2_kg) - k1 ** 2
    return (force_amplitude_n * (k2 - w2 * p.m2_kg) / delta,
            force_amplitude_n * (w2 * p.m1_kg - k3) / delta)


def static_offsets(p: MotorParams, force_dc_n: float) -> tuple[float, float]:
    """Static offsets ``(B1, B2) = F [k2, -k3] / Delta'`` (m) under a DC force ``F [1, -1]``,
    ``Delta' = k1 k2 + k1 k3 + k2 k3`` (Eqs. 9-10, corrected)."""
    k1, k2, k3 = p.k1_n_per_m, p.k2_n_per_m, p.k3_n_per_m
    dprime = k1 * k2 + k1 * k3 + k2 * k3
    return force_dc_n * k2 / dprime, -force_dc_n * k3 / dprime


def tilt_response(p: MotorParams, drive: StackDrive) -> tuple[np.ndarray, complex]:
    """Full-contact response to a tilted stator axis (``tilt_rad``): ``(dY, P)``, the complex
    amplitudes ``(dY1, dY2)`` (m) the tilt adds to foot and counterweight, and the tilt's own
    normal penetration ``P = sin(tilt) X e^{i phi_x}`` (m, from the lateral tip motion). The
    normal penetration is ``Y1 + dY1 + P`` (``Y1`` the response to the force); the contact
    force ``(k3 + i w c3)(y1 + P)`` drives the foot, so ``(K - w^2 M + i w C) dY =
    -(k3 + i w c3) P [1, 0]``. Zeros without tilt."""
    if p.tilt_rad == 0.0:
        return np.zeros(2, dtype=complex), 0j
    tm = tip_motion(p, drive)
    pen = (math.sin(p.tilt_rad) * tm.lateral_amplitude_m
           * complex(np.exp(1j * tm.lateral_phase_rad)))
    w = drive.omega_rad_s
    a = stiffness_matrix(p) - w ** 2 * mass_matrix(p) + 1j * w * damping_matrix(p, True)
    rhs = np.array([-(p.k3_n_per_m + 1j * w * p.contact_damping_n_s_per_m) * pen, 0.0])
    return np.linalg.solve(a, rhs), pen


def _foot_phasor(p: MotorParams, drive: StackDrive) -> complex:
    tm = tip_motion(p, drive)
    y = frequency_response(p, drive.frequency_hz, 1.0)
    y1 = complex(y[0]) * tm.force_amplitude_n * np.exp(1j * tm.force_phase_rad)
    return y1 + complex(tilt_response(p, drive)[0][0]) if p.tilt_rad else y1


def normal_penetration_phasor_m(p: MotorParams, drive: StackDrive) -> complex:
    """Complex amplitude (m) of the full-contact normal penetration ``y1 + sin(tilt) x_tip``
    (``Y1`` without tilt); the contact force's AC part is ``(k3 + i w c3)`` times it (Eq. 12)."""
    y1 = _foot_phasor(p, drive)
    return y1 + tilt_response(p, drive)[1] if p.tilt_rad else y1


def contact_force_amplitude_n(p: MotorParams, drive: StackDrive) -> float:
    """Contact-force amplitude ``Delta F = k3 |Y1|`` (N) at the drive (notes section 3), ``Y1``
    from the damped linear response to the drive's force amplitude; with tilt, ``k3`` times
    the amplitude of the normal penetration (:func:`normal_penetration_phasor_m`)."""
    return p.k3_n_per_m * abs(normal_penetration_phasor_m(p, drive))


def foot_response(p: MotorParams, drive: StackDrive) -> tuple[float, float]:
    """``(amplitude_m, phase_rad)`` of the foot, ``y1(t) = A sin(wt + phase)``; the phase includes
    the force's own phase from the drive (and the tilt's share, :func:`tilt_response`)."""
    y1 = _foot_phasor(p, drive)
    return abs(y1), float(np.angle(y1))


def time_response(p: MotorParams, drive: StackDrive, t_s) -> tuple[np.ndarray, np.ndarray]:
    """Linear steady state ``(y1(t), y2(t))`` (m), AC part only (static offsets left out)."""
    tm = tip_motion(p, drive)
    y = frequency_response(p, drive.frequency_hz, 1.0) * tm.force_amplitude_n \
        * np.exp(1j * tm.force_phase_rad)
    if p.tilt_rad:
        y = y + tilt_response(p, drive)[0]
    e = np.exp(1j * drive.omega_rad_s * np.asarray(t_s, dtype=float))
    return np.imag(y[0] * e), np.imag(y[1] * e)


def amplitude_change_percent(p: MotorParams, f_lo: float = 2200.0, f_hi: float = 3500.0,
                             n: int = 1301) -> float:
    """``(max - min) / mean * 100`` of ``|Y1|`` over ``[f_lo, f_hi]`` Hz (the paper's 'amplitude
    changes at a rate of 1-3 %', Fig. 10). Independent of the force amplitude (linear model)."""
    if not 0 < f_lo < f_hi:
        raise ValueError(f"amplitude_change_percent needs 0 < f_lo < f_hi, got {f_lo!r}, {f_hi!r}")
    a = np.abs(frequency_response(p, np.linspace(f_lo, f_hi, int(n)))[:, 0])
    return float((a.max() - a.min()) / a.mean() * 100.0)


def resonance_peak_hz(p: MotorParams, f_lo: float = 100.0, f_hi: float = 5000.0) -> float:
    """Frequency (Hz) of the largest ``|Y1|`` in ``[f_lo, f_hi]``: log grid, then a bounded
    refinement around the grid maximum (a band edge if the maximum lies there)."""
    if not 0 < f_lo < f_hi:
        raise ValueError(f"resonance_peak_hz needs 0 < f_lo < f_hi, got {f_lo!r}, {f_hi!r}")
    f = np.geomspace(f_lo, f_hi, 4001)
    a = np.abs(frequency_response(p, f)[:, 0])
    i = int(np.argmax(a))
    if i in (0, f.size - 1):
        return float(f[i])
    res = minimize_scalar(lambda x: -abs(frequency_response(p, x)[0]), bounds=(f[i - 1], f[i + 1]),
                          method="bounded", options={"xatol": 1e-6 * f[i]})
    return float(res.x)
