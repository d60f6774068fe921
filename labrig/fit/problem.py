"""One optimisation pass of the local fit: data selection, residuals and Jacobian.

The selection (which points the model describes at the current parameters) is made per pass by
:func:`amplitude_selection` and :func:`velocity_selection` and revisited by
:mod:`labrig.fit.passes` as the estimate moves.

Errors in variables (effective variance): preload and load are load-cell readings
(``sigma_F = sqrt(res^2/12 + noise^2)``). The slopes ``dv/dF0`` and ``dv/dF_L`` of the
time-domain model (central differences of +-2 reading sigmas at the pass's start) put them into
the velocity residuals' covariance ``C = diag(sigma_v^2 + (dv/dF_L sigma_L)^2) + (dv/dF0
sigma_F)(dv/dF0 sigma_F)^T`` within a preload group (a mechanical run sets its preload once, so
its points share one reading error; a preload run reads each point), and the residuals are
whitened by its Cholesky factor. (Orthogonal distance regression with latent true preloads and
loads was measured worse -- rms deviation/sigma 1.1-1.3 against 0.75-0.81 -- and removed.)
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from scipy.linalg import solve_triangular

from labrig.fit.data import FitData
from labrig.fit.model import (Parametrisation, SimSettings, VelocityGroups, _by_preload,
                              amplitude_model_m, contact_force_amplitude_n)
from labrig.physics.params import MotorParams

__all__ = ["Problem", "amplitude_selection", "amplitude_contact_force_n", "velocity_selection"]

log = logging.getLogger("labrig.fit")


def amplitude_contact_force_n(p: MotorParams, data: FitData) -> np.ndarray:
    """Contact-force amplitude (N) at ``p`` of each amplitude point (at its frequency, Vpp and
    preload)."""
    t = data.amplitude
    if len(t) == 0:
        return np.zeros(0)
    return _by_preload(p, t, lambda q, rows: contact_force_amplitude_n(
        q, rows["frequency_hz"].to_numpy(float), rows["vpp_v"].to_numpy(float)))


def amplitude_selection(p: MotorParams, data: FitData, df: np.ndarray | None = None
                        ) -> tuple[np.ndarray, dict[int, str]]:
    """Rows of the amplitude table in full contact at ``p`` (preload above the contact-force
    amplitude at the point's frequency; points without a preload are kept); ``df``: those
    amplitudes (N, :func:`amplitude_contact_force_n`) if at hand."""
    t = data.amplitude
    if len(t) == 0:
        return np.zeros(0, dtype=int), {}
    if df is None:
        df = amplitude_contact_force_n(p, data)
    pre = t["preload_n"].to_numpy(float)
    bad = np.isfinite(pre) & (df >= pre)
    reasons = {int(i): f"contact opens: model contact-force amplitude {df[i]:.3g} N >= preload "
               f"{pre[i]:.3g} N" for i in np.flatnonzero(bad)}
    return np.flatnonzero(~bad), reasons


def velocity_selection(p: MotorParams, data: FitData, groups: VelocityGroups,
                       contact_margin: float | None) -> tuple[np.ndarray, dict[int, str]]:
    """Velocity rows the fit uses at ``p``: every row (contact loss included: the model
    computes it), except, only when ``contact_margin`` is given (``--contact-margin``), rows
    whose preload is more than that fraction below the contact-force amplitude ``dF = k3
    |Y1|``. Returns (rows, reasons for the rest). A row whose model trajectory is not steady
    stays in, with the model's own unsteadiness as an error (:class:`Problem`'s
    ``model_sigma``), so that no candidate can improve its chi-squared by leaving out the
    points it misses."""
    n = len(data.velocity)
    if n == 0:
        return np.zeros(0, dtype=int), {}
    reasons: dict[int, str] = {}
    if contact_margin is not None:
        ratio = groups.contact_ratio(p)
        pre = groups.preload_n
        reasons.update({int(i): (f"separated contact: preload {pre[i]:.3g} N is "
                                 f"{100 * (1 - ratio[i]):.1f} % below the model's contact-force "
                                 f"amplitude {pre[i] / ratio[i]:.3g} N (left out by "
                                 "--contact-margin)")
                        for i in np.flatnonzero(ratio < 1.0 - contact_margin)})
    return np.array([i for i in range(n) if i not in reasons], dtype=int), reasons


#: a velocity difference of a Jacobian step counts in the statistics' errors only above this
#: many standard errors of the difference of two trajectories of the point's unsteadiness
#: (``model_sigma``)
FD_NOISE_SIGMAS = 2.0


class Problem:
    """Residuals and Jacobian over ``x = u[idx]`` for one pass (selection held fixed).

    ``u`` holds every coordinate of ``par`` (those not in ``idx`` stay at ``u_base``).
    ``model_sigma``: the model's own error (m/s) per table row, in quadrature with the data's;
    ``unsteadiness``: take it instead from the trajectories at ``u_base`` (the two halves of
    each window, :func:`labrig.fit.model.steady_velocity_halves`), computed in the same run as
    the slopes and the model at the start."""

    def __init__(self, par: Parametrisation, data: FitData, groups: VelocityGroups,
                 amp_rows: np.ndarray, used: np.ndarray, u_base: np.ndarray, idx: np.ndarray,
                 settings: SimSettings, model_sigma: np.ndarray | None = None,
                 unsteadiness: bool = False):
        self.par, self.data, self.groups, self.settings = par, data, groups, settings
        self.u_base, self.idx = np.asarray(u_base, float).copy(), np.asarray(idx, int)
        self.amp = data.amplitude.iloc[amp_rows]
        self.amp_data = self.amp["amplitude_m"].to_numpy(float)
        self.amp_sigma = self.amp["sigma_m"].to_numpy(float)
        vt = data.velocity
        self.used = np.asarray(used, int)
        self.v_data = vt["velocity_m_s"].to_numpy(float)[self.used]
        self.data_sigma = vt["sigma_m_s"].to_numpy(float)[self.used]
        #: the model's own unsteadiness (m/s) per used row, in quadrature with the data's
        self.model_sigma = (np.zeros(self.used.size) if model_sigma is None
                            else np.nan_to_num(np.asarray(model_sigma, float)[self.used]))
        self.v_sigma = np.sqrt(self.data_sigma ** 2 + self.model_sigma ** 2)
        self.pre = groups.preload_n[self.used].copy()
        self.load = groups.load_n[self.used].copy()
        self.f_sigma = vt["sigma_preload_n"].to_numpy(float)[self.used]
        self.l_sigma = vt["sigma_load_n"].to_numpy(float)[self.used]
        self.n_amp, self.n_vel = len(self.amp), self.used.size
        self._cache: tuple[bytes, np.ndarray, np.ndarray] | None = None
        self.chol: np.ndarray | None = None
        self.slopes = (np.zeros(self.n_vel), np.zeros(self.n_vel))
        self.x0 = self.u_base[self.idx].copy()
        if self.n_vel:
            self._effective_covariance(unsteadiness)

    def _effective_covariance(self, unsteadiness: bool = False) -> None:
        """Slopes ``dv/dF0``, ``dv/dF_L`` (central, +-2 reading sigmas) at the pass's start and
        the Cholesky factor of the velocity covariance (module docstring); the model at the
        start (and with ``unsteadiness`` its unsteadiness) from the same batched run."""
        vt = self.data.velocity
        pre_t, lo_t = self.groups.preload_n.copy(), self.groups.load_n.copy()
        sp_t = vt["sigma_preload_n"].to_numpy(float)
        sl_t = vt["sigma_load_n"].to_numpy(float)
        hp, hl = 2.0 * sp_t, 2.0 * sl_t
        lo_p = np.maximum(pre_t - hp, 0.0)
        variants: list[tuple[Any, ...]] = [(pre_t, lo_t, self.used), (lo_p, lo_t, self.used),
                                           (pre_t + hp, lo_t, self.used)]
        loaded = self.used[self.l_sigma > 0]
        if loaded.size:
            variants += [(pre_t, lo_t - hl, loaded), (pre_t, lo_t + hl, loaded)]
        p0 = self.par.motor(self.u_base)
        outs, unsteady = self.groups.velocities_unsteady(p0, self.settings, variants)
        if unsteadiness:
            self.model_sigma = np.nan_to_num(unsteady[0][self.used])
            self.v_sigma = np.sqrt(self.data_sigma ** 2 + self.model_sigma ** 2)
        # the model at the start, for the optimiser's first evaluation
        self._cache = (self.x0.tobytes(), amplitude_model_m(p0, self.amp), outs[0][self.used])
        dvdf = ((outs[2] - outs[1]) / (pre_t + hp - lo_p))[self.used]
        dvdl = np.zeros(self.n_vel)
        if loaded.size:
            pos = np.flatnonzero(self.l_sigma > 0)
            dvdl[pos] = ((outs[4] - outs[3]) / (2 * hl))[loaded]
        cov = np.diag(self.v_sigma ** 2 + (dvdl * self.l_sigma) ** 2)
        grp = vt["preload_group"].to_numpy()[self.used]
        g = dvdf * self.f_sigma
        cov += np.where(grp[:, None] == grp[None, :], np.outer(g, g), 0.0)
        self.chol = np.linalg.cholesky(cov)
        self.slopes = (dvdf, dvdl)
        self.eff_sigma = np.sqrt(np.diag(cov))

    def _whiten(self, r: np.ndarray) -> np.ndarray:
        """Velocity residuals in units of their (correlated) standard errors."""
        if self.chol is not None:
            return solve_triangular(self.chol, r, lower=True)
        return r / self.v_sigma

    def split(self, x) -> np.ndarray:
        """All coordinates ``u`` at the free values ``x``."""
        u = self.u_base.copy()
        u[self.idx] = np.asarray(x, float)
        return u

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.par.bounds()
        return lo[self.idx], hi[self.idx]

    def x_scale(self) -> np.ndarray:
        return self.par.x_scale(self.idx)

    def velocity(self, u) -> np.ndarray:
        """Model velocities (m/s) of the used rows at their readings."""
        if self.n_vel == 0:
            return np.zeros(0)
        v = self.groups.velocities(self.par.motor(u), self.settings, rows=self.used)[0]
        return v[self.used]

    def models(self, x) -> tuple[np.ndarray, np.ndarray]:
        key = np.asarray(x, float).tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1], self._cache[2]
        u = self.split(x)
        a = amplitude_model_m(self.par.motor(u), self.amp)
        v = self.velocity(u)
        self._cache = (key, a, v)
        return a, v

    def residual(self, x) -> np.ndarray:
        a, v = self.models(x)
        r = np.concatenate([(self.amp_data - a) / self.amp_sigma, self._whiten(self.v_data - v)])
        if log.isEnabledFor(logging.DEBUG):
            log.debug("u = %s  chi2 %.4g", np.array2string(self.split(x), precision=4), r @ r)
        return r

    def chi2(self, x) -> float:
        """Chi-squared at the free values ``x``."""
        r = self.residual(x)
        return float(r @ r)

    def chi2_parts(self, x) -> dict[str, float]:
        r = self.residual(x)
        a = self.n_amp
        return {"amplitude": float(r[:a] @ r[:a]), "velocity": float(r[a:] @ r[a:])}

    def near_boundary(self, x, band_sigma: float) -> np.ndarray:
        """Positions (within the used rows) whose preload lies within ``band_sigma`` reading
        sigmas of the contact boundary at ``x``."""
        if self.n_vel == 0 or band_sigma <= 0:
            return np.zeros(0, dtype=int)
        u = self.split(x)
        vt = self.data.velocity.iloc[self.used]
        df = _by_preload(self.par.motor(u), vt, lambda q, rows: contact_force_amplitude_n(
            q, rows["frequency_hz"].to_numpy(float), rows["vpp_v"].to_numpy(float)))
        return np.flatnonzero(np.abs(self.pre - df) < band_sigma * self.f_sigma)

    def jacobian(self, x, phys=None, central: bool = False) -> np.ndarray:
        """``d residual / d u[phys]``: the first of :meth:`jacobians`."""
        return self.jacobians(x, phys, central)[0]

    def jacobians(self, x, phys=None, central: bool = False
                  ) -> tuple[np.ndarray, np.ndarray]:
        """``d residual / d u[phys]`` (``phys`` default: the free coordinates); forward
        differences with each row's ``fd_step`` (central if ``central``); amplitude columns
        from the cheap linear model by central differences. Returns (the Jacobian,
        the same with each velocity difference within the trajectories' own unsteadiness set
        to 0, :data:`FD_NOISE_SIGMAS`), from the same simulations."""
        x = np.asarray(x, float)
        phys = self.idx if phys is None else np.asarray(phys, int)
        u = self.split(x)
        _, v0 = self.models(x)
        lo_b, hi_b = self.par.bounds()
        steps = self.par.fd_steps()
        jac = np.zeros((self.n_amp + self.n_vel, phys.size))
        jac_f = jac.copy()
        a_sl = slice(0, self.n_amp)
        v_sl = slice(self.n_amp, self.n_amp + self.n_vel)
        columns = []  # (column, up, down or None, denominator)
        for c, j in enumerate(phys):
            h = steps[j] if u[j] + steps[j] <= hi_b[j] else -steps[j]
            up = u.copy()
            up[j] += h
            dn, denom = None, h
            if central and lo_b[j] <= u[j] - h <= hi_b[j]:
                dn = u.copy()
                dn[j] -= h
                denom = 2 * h
            columns.append((c, up, dn, denom))
            if self.n_amp:
                ua, da = u.copy(), u.copy()
                ua[j] += 1e-6
                da[j] -= 1e-6
                jac[a_sl, c] = -(amplitude_model_m(self.par.motor(ua), self.amp)
                                 - amplitude_model_m(self.par.motor(da), self.amp)) / (
                    2e-6 * self.amp_sigma)
        if self.n_vel and columns:
            # every difference step's motor in one batched run per drive group
            us = [q for _, up, dn, _ in columns for q in ((up,) if dn is None else (up, dn))]
            vs = iter(v[self.used] for v in self.groups.velocities_many(
                [self.par.motor(q) for q in us], self.settings, rows=self.used))
            # floored (the statistics' errors): a difference within the trajectories' own
            # unsteadiness (hammering, contact loss) is not a slope; its entry is 0, so it adds
            # no information and the errors widen. The optimiser, the ladder's screens and the
            # probes take every difference: they need a direction, not an error
            floor = FD_NOISE_SIGMAS * np.sqrt(2.0) * self.model_sigma
            for c, _, dn, denom in columns:
                vu = next(vs)
                vd = v0 if dn is None else next(vs)
                diff = vu - vd
                jac[v_sl, c] = -self._whiten(diff / denom)
                jac_f[v_sl, c] = -self._whiten(np.where(np.abs(diff) > floor, diff, 0.0) / denom)
        jac_f[a_sl] = jac[a_sl]
        return jac, jac_f
