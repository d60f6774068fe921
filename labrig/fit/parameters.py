"""The fit parameters, each declared once (docs/physics.md §8; SI units).

:data:`PARAMETERS` is the one table the fit derives everything about a parameter from: the
coordinate vector and its transform, the bounds of the local fit and of the global search, the
optimiser's scaling and finite-difference step, the rows of the report, the identifiability
verdict, the stored-fit fields a report turns back into a motor, and the truth lookup of a
simulated run. Adding a parameter is adding a row (``docs/extending.md``).

Coordinates ``u`` (what the optimiser moves) are zero at the nominal (start) value:
``u = ln(value / nominal)`` for ``transform="log"``, ``u = value / scale`` for ``"linear"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["FitParameter", "PARAMETERS", "DERIVED", "fit_names", "term_names", "reported_names",
           "parameter", "motor_fields"]


@dataclass(frozen=True)
class FitParameter:
    """One fit parameter.

    ``name``: key in results (a :class:`~labrig.physics.params.MotorParams` field unless
    ``motor_field`` is None); ``unit``: SI unit; ``transform``: ``log`` or ``linear``
    coordinate; ``bounds``: physical range the value may take (``term`` rows: the tolerance a
    real bench can have, ``docs/physics.md``, terms a real bench adds); ``bounds_relative``: the bounds
    are factors on the nominal value (``(0.1, 10)``: a decade either side) rather than absolute;
    ``role``: ``interest`` or ``nuisance`` (fitted in every model), ``term`` (a term a real
    bench adds: held at the nominal motor's value in the base model and freed by one step of
    the model ladder, :mod:`labrig.fit.ladder`, kept only when the data demand it), ``held``
    (a physical quantity the model holds at the motor's value and the bench does not measure:
    never fitted nor a ladder step, but the fitted parameters' errors are widened as if it were
    free, :func:`labrig.fit.ladder.held_term_covariances`), or ``derived`` (in
    :data:`DERIVED`); ``scale``: typical
    step of the coordinate (log: fraction; linear: in the unit), which is also the optimiser's
    ``x_scale``; ``fd_step``: forward-difference step of the coordinate; ``max_rel_error``:
    identified only while ``sigma <= max_rel_error |value|`` (and no ``|correlation| > 0.99``);
    ``search``: searched by the global stage (``term`` rows never are); ``motor_field``: the motor field the value sets
    (None: mapped by :class:`~labrig.fit.model.Parametrisation`, e.g. the foot gain);
    ``doc``: one line with the paper equation."""

    name: str
    unit: str
    transform: str
    bounds: tuple[float, float]
    role: str
    scale: float
    fd_step: float
    max_rel_error: float = 1.0
    bounds_relative: bool = False
    search: bool = True
    motor_field: str | None = None
    doc: str = ""

    def __post_init__(self) -> None:
        if self.transform not in ("log", "linear"):
            raise ValueError(f"FitParameter {self.name}: transform {self.transform!r} is not "
                             "'log' or 'linear'")
        if self.role not in ("interest", "nuisance", "derived", "term", "held"):
            raise ValueError(f"FitParameter {self.name}: role {self.role!r} is not 'interest', "
                             "'nuisance', 'derived', 'term' or 'held'")
        lo, hi = self.bounds
        if not lo < hi or (self.transform == "log" and lo <= 0):
            raise ValueError(f"FitParameter {self.name}: bounds {self.bounds} must be lo < hi "
                             "(lo > 0 for a log transform)")
        if not (self.scale > 0 and self.fd_step > 0 and self.max_rel_error > 0):
            raise ValueError(f"FitParameter {self.name}: scale, fd_step and max_rel_error must "
                             "be > 0")

    def physical_bounds(self, nominal: float) -> tuple[float, float]:
        """``(lo, hi)`` in the parameter's unit around the ``nominal`` value."""
        lo, hi = self.bounds
        if self.bounds_relative:
            lo, hi = sorted((lo * nominal, hi * nominal))
        return float(lo), float(hi)

    def to_u(self, value: float, nominal: float) -> float:
        """Coordinate of ``value`` (``ln(value / nominal)`` or ``value / scale``)."""
        if self.transform == "log":
            return math.log(value / nominal)
        return value / self.scale

    def from_u(self, u: float, nominal: float) -> float:
        """Value (unit) at the coordinate ``u``."""
        if self.transform == "log":
            return nominal * math.exp(u)
        return self.scale * u

    def d_value_d_u(self, value: float) -> float:
        """``d value / d u`` at ``value``."""
        return value if self.transform == "log" else self.scale


#: the fitted parameters, in coordinate order
PARAMETERS: tuple[FitParameter, ...] = (
    # k3 reaches the data only through the mode shift (Fig. 19) and the contact-force amplitude
    # (Figs. 18, 20): 8 % at 1 sigma is a firm identification of a contact stiffness. Bounds:
    # k3 = E_c A_c / h_c of the friction layer spans ~1e8-2e10 N/m; the upper bound is 1e11
    # (docs/physics.md, bounds of the fit parameters)
    FitParameter("k3_n_per_m", "N/m", "log", (1e8, 1e11), "interest", 0.1, 0.01,
                 max_rel_error=0.08, motor_field="k3_n_per_m",
                 doc="normal contact stiffness (Eq. 5)"),
    FitParameter("foot_gain_m_per_v", "m/V", "log", (0.1, 10.0), "nuisance", 0.1, 0.01,
                 max_rel_error=0.05, bounds_relative=True, search=False,
                 doc="foot amplitude per volt at the reference frequency, g_F |H1(f_ref; k3)| "
                     "(Eqs. 5-8); set by the amplitude curve, profiled in the global stage"),
    FitParameter("mu", "1", "log", (0.05, 0.8), "interest", 0.1, 0.01, max_rel_error=0.05,
                 motor_field="mu", doc="Coulomb friction coefficient (Eq. 11)"),
    FitParameter("viscous_n_s_per_m", "N s/m", "linear", (0.0, 100.0), "interest", 1.0, 0.25,
                 search=False, motor_field="viscous_n_s_per_m",
                 doc="viscous friction coefficient eps_c (Eq. 11; may be ~0)"),
    FitParameter("gamma", "1", "log", (0.1, 10.0), "nuisance", 0.1, 0.01, max_rel_error=0.05,
                 bounds_relative=True, motor_field="gamma",
                 doc="lateral flexure factor: x_P = sqrt(2) gamma d V (Eq. 1)"),
    # terms a real bench adds (docs/physics.md, terms a real bench adds): held at the nominal
    # motor's value in the base model, each freed by one ladder step (labrig.fit.ladder)
    FitParameter("rail_friction_n", "N", "linear", (0.0, 1.0), "term", 0.05, 0.2,
                 max_rel_error=0.25, search=False, motor_field="rail_friction_n",
                 doc="constant rail friction F_r0 of the mover's guide (seals, grease)"),
    FitParameter("rail_friction_per_preload", "1", "linear", (0.0, 0.2), "term", 0.005, 0.2,
                 max_rel_error=0.25, search=False, motor_field="rail_friction_per_preload",
                 doc="rail friction per newton of preload mu_r of a preloaded guide, "
                     "F_r = F_r0 + mu_r F0"),
    FitParameter("contact_stiffness_exponent", "1", "linear", (0.0, 0.5), "term", 0.05, 0.2,
                 max_rel_error=0.25, search=False, motor_field="contact_stiffness_exponent",
                 doc="preload exponent n of the contact stiffness, k3(F0) = k3 (F0/F_ref)^n "
                     "(Hertz: 1/3)"),
    FitParameter("tangential_stiffness_n_per_m", "N/m", "log", (0.1, 10.0), "term", 0.1, 0.02,
                 max_rel_error=0.25, bounds_relative=True, search=False,
                 motor_field="tangential_stiffness_n_per_m",
                 doc="tangential contact stiffness k_x (elastic stick, Mindlin)"),
    FitParameter("stack_mismatch", "1", "linear", (-0.2, 0.2), "term", 0.02, 0.25,
                 max_rel_error=0.25, search=False, motor_field="stack_mismatch",
                 doc="relative gain difference e of the two stacks, d (1 +- e) (assembly error)"),
    FitParameter("tilt_rad", "rad", "linear", (-0.03, 0.03), "term", 0.002, 0.25,
                 max_rel_error=0.25, search=False, motor_field="tilt_rad",
                 doc="tilt of the stator axis against the mover's normal (assembly error)"),
    # held at the motor's value, never fitted (no physical basis as a free term), but not known
    # either: the fitted parameters' errors are widened as if it were free (labrig.fit.ladder);
    # bounds 0.3-1 x the lumped value (issue 17's box: 3-10 g for the paper's 10 g)
    FitParameter("m1_kg", "kg", "log", (0.3, 1.0), "held", 0.1, 0.05, bounds_relative=True,
                 search=False, motor_field="m1_kg",
                 doc="effective drive-end mass m1 (Eq. 5): the foot, the stack end and the "
                     "part of the stack that moves with them; not measured"),
)

#: derived parameters (reported, not fitted): g_F = foot_gain / |H1(f_ref; k3)|
DERIVED: tuple[FitParameter, ...] = (
    FitParameter("force_gain_n_per_v", "N/V", "log", (0.1, 10.0), "derived", 0.1, 0.01,
                 max_rel_error=0.05, bounds_relative=True, search=False,
                 motor_field="force_gain_n_per_v",
                 doc="force amplitude per volt, F_a = g_F V (Eq. 7)"),
)


def term_names(table: tuple[FitParameter, ...] = PARAMETERS) -> tuple[str, ...]:
    """Names of the ``term`` rows (the model ladder's steps), in order."""
    return tuple(p.name for p in table if p.role == "term")


def fit_names(table: tuple[FitParameter, ...] = PARAMETERS) -> tuple[str, ...]:
    """Names of the fitted coordinates, in order."""
    return tuple(p.name for p in table)


def reported_names(table: tuple[FitParameter, ...] = PARAMETERS) -> tuple[str, ...]:
    """Report rows: interest parameters, derived, nuisances, then terms."""
    interest = [p.name for p in table if p.role == "interest"]
    return tuple(interest + [p.name for p in DERIVED]
                 + [p.name for p in table if p.role == "nuisance"]
                 + [p.name for p in table if p.role == "term"])


def parameter(name: str, table: tuple[FitParameter, ...] = PARAMETERS) -> FitParameter:
    """The row of ``name`` (fitted or derived); ``ValueError`` listing the names otherwise."""
    for p in table + DERIVED:
        if p.name == name:
            return p
    raise ValueError(f"no fit parameter {name!r}; allowed: {[p.name for p in table + DERIVED]}")


def motor_fields(table: tuple[FitParameter, ...] = PARAMETERS) -> tuple[str, ...]:
    """Motor fields a stored fit sets (what a report turns back into a motor; not the ``held``
    rows, which keep the motor's value)."""
    return tuple(p.motor_field for p in table + DERIVED if p.motor_field and p.role != "held")
