"""Protocol base: typed parameters with units and ranges, and the set-up / sweep / tidy-up shape.

A protocol declares its parameters (:class:`Param`: default, unit, allowed range, meaning), the
columns of its points table (name -> unit) and, if it records traces, their channels. The run
engine (:mod:`labrig.runner.engine`) validates the parameters before any output is switched on, then
calls :meth:`Protocol.setup`, asks :meth:`Protocol.next_point` for each step (given the points
recorded so far as a :class:`PointTable`, so a run resumes from the first point not recorded),
hands each step to :meth:`Protocol.measure`, and finally calls :meth:`Protocol.teardown` and
:meth:`Protocol.summarize` (with the points as a DataFrame).

Protocols use only the bench's interface, :class:`labrig.roles.ProtocolBench` (drive, vibrometer,
load cell, encoder, operator, clock), and never ``time.sleep``: they wait on ``bench.clock``.

The protocol class is the one registry of an experiment: besides its steps it declares its
``title`` and paper ``figure``, its place in the campaign (``campaign_order``), what data it gives
the fit (``fit_role``), its report figure and model curve (``report_figure``) and what a lab's
file must hold to be imported as one of its runs (``imports``). Campaign, report, fit, importer
and CLI read these from the registered protocols (:func:`register_protocol`,
:func:`registered_protocols`; other packages register through the entry-point group
``labrig.protocols``) and keep no list of names.
"""

from __future__ import annotations

import importlib
import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Mapping, TypeVar

import numpy as np
import pandas as pd

from labrig.plotspec import ModelCurves, PlotSpec, load_function
from labrig.roles import ProtocolBench


@dataclass(frozen=True)
class Param:
    """One protocol parameter: ``default`` (SI), ``unit``, allowed ``[lo, hi]`` or ``choices``.

    A number is always finite (``inf``, ``nan`` refused whatever ``lo``/``hi``); a boolean or a
    list is never a number."""

    name: str
    default: object
    unit: str
    doc: str
    lo: float = -math.inf
    hi: float = math.inf
    choices: tuple[object, ...] = ()
    kind: type = float
    #: what a ``str`` parameter accepts, as ``labrig list`` says it (checked by the protocol)
    allowed: str = ""

    def validate(self, value: object, owner: str) -> object:
        """Return ``value`` converted to the parameter's type, or raise ``ValueError`` naming the
        parameter and its allowed range."""
        label = f"{owner} parameter {self.name!r}"
        if self.choices:
            if value not in self.choices:
                raise ValueError(f"{label} = {value!r} is not one of {list(self.choices)}")
            return value
        if self.kind is bool:
            if isinstance(value, str):
                value = {"true": True, "1": True, "false": False, "0": False}.get(value.lower(), value)
            if not isinstance(value, bool):
                raise ValueError(f"{label} = {value!r} must be true or false")
            return value
        allowed = self.allowed_values()
        must = f"must be {'' if allowed.startswith('any') else 'a '}{allowed} {self.unit}".rstrip()
        if self.kind is not str and isinstance(value, (bool, list, tuple, dict)):
            raise ValueError(f"{label} = {value!r} {must}")  # true is not 1, [0.3] not 0.3
        try:
            v = self.kind(value)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"{label} = {value!r} {must}") from None
        if self.kind is str:
            return v
        if self.kind is int and isinstance(value, float) and value != v:
            raise ValueError(f"{label} = {value!r} must be a whole number")
        if isinstance(v, float) and not math.isfinite(v) or not self.lo <= v <= self.hi:
            raise ValueError(f"{label} = {value!r} is outside the allowed range "
                             f"[{self._fmt(self.lo)}, {self._fmt(self.hi)}] {self.unit}".rstrip())
        return v

    def allowed_values(self) -> str:
        """What the parameter accepts, as ``--set NAME=VALUE`` takes it: ``a|b`` (choices),
        ``true|false``, a whole number or a number in ``[lo, hi]`` (``>= lo``, ``<= hi`` or
        ``any number`` when a bound is infinite), ``text`` (and its ``allowed`` note)."""
        if self.choices:
            return "|".join(str(c) for c in self.choices)
        if self.kind is bool:
            return "true|false"
        if self.kind is str:
            return f"text: {self.allowed}" if self.allowed else "text"
        what, fmt = "whole number" if self.kind is int else "number", self._fmt
        lo, hi = math.isfinite(self.lo), math.isfinite(self.hi)
        if lo and hi:
            return f"{what} in [{fmt(self.lo)}, {fmt(self.hi)}]"
        if lo or hi:
            return f"{what} {'>=' if lo else '<='} {fmt(self.lo if lo else self.hi)}"
        return f"any {what}"

    def _fmt(self, bound: float) -> str:
        return str(int(bound)) if self.kind is int and math.isfinite(bound) else f"{bound:g}"

    def describe(self) -> str:
        """One line for ``labrig list``: name, default as ``--set`` takes it, unit, allowed
        values, meaning."""
        default = (str(self.default).lower() if isinstance(self.default, bool)
                   else repr(self.default))
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.name} = {default}{unit}  ({self.allowed_values()}) {self.doc}"


@dataclass
class Point:
    """What one step measured: scalar ``values`` (the protocol's columns) and an optional trace."""

    values: dict[str, float]
    trace: dict[str, np.ndarray] | None = None
    trace_dt_s: float | None = None
    trace_t0_s: float = 0.0


#: what a protocol's points give the fit (``Protocol.fit_role``): foot amplitude vs frequency, or
#: mover velocity at a preload and load (``load_n`` column, else no load)
FIT_ROLES: tuple[str, ...] = ("amplitude", "velocity")


@dataclass(frozen=True)
class FitInformation:
    """What a protocol's run adds to a fit (``Protocol.adds_to_fit``), read by the fit's advice
    when no such run is in the data: ``informs``, the fit parameters its points help identify
    (names of :data:`labrig.fit.parameters.PARAMETERS`); ``why``, one clause saying how (``"the
    foot amplitude separates k3 from the foot (force) gain"``); ``how``, an optional note on
    taking the run (``"hung weights"``)."""

    informs: tuple[str, ...]
    why: str
    how: str = ""


@dataclass(frozen=True)
class AdaptiveSpec:
    """A protocol's adaptive declaration (``Protocol.adaptive``, read by :mod:`labrig.adaptive`,
    docs/adaptive.md). ``setting``: the step key of the setting the loop chooses, a model input
    (``preload_n`` or ``load_n``, N; ``frequency_hz``, Hz); ``target``: the column recording
    that setting's target; ``allowed``: the protocol's method giving the values its range
    allows (ascending);
    ``directions``: the protocol's method giving the directions measured at each (None: one,
    the sign of ``phase_deg``); ``change_cost``: the adaptive option (s) of the bench-time
    model that a change of the setting costs; ``max_points``: the default point limit. What
    a protocol's runs inform is its ``adds_to_fit`` (:class:`FitInformation`),
    which the loop names when a target is not reachable from another protocol's points.
    ``observable``: what a point measures, ``"velocity"`` (``velocity_m_s`` at a force
    setting) or ``"amplitude"`` (``amplitude_m`` at a drive frequency, ``setting``
    ``frequency_hz``, Hz)."""

    setting: str | None = None
    target: str | None = None
    allowed: str | None = None
    directions: str | None = None
    change_cost: str = ""
    max_points: int = 24
    observable: str = "velocity"


@dataclass(frozen=True)
class ReportFigure:
    """A protocol's figure in the report: ``label`` (e.g. ``"Fig. 18: no-load speed vs
    preload"``), ``draw`` the drawer ``draw(run, view, model_label, flags, path) -> path`` and
    ``model`` the model curve ``model(motor, run, sim_config) -> ModelView`` (None: no model
    curve). ``draw`` and ``model`` are callables or ``"package.module:function"`` names, loaded
    when the report is drawn (so a protocol imports neither matplotlib nor the physics)."""

    label: str
    draw: str | Callable[..., object]
    model: str | Callable[..., object] | None = None

    def drawer(self) -> Callable[..., Any]:
        """The drawing function."""
        return load_function(self.draw, f"report figure {self.label!r}: draw")

    def model_curve(self) -> Callable[..., Any] | None:
        """The model-curve function, or None."""
        if self.model is None:
            return None
        return load_function(self.model, f"report figure {self.label!r}: model")


@dataclass(frozen=True)
class ImportSpec:
    """What ``labrig import`` needs of a lab's file to make it a run of the protocol.

    ``measured``: point columns the file must give (a column, or one constant with ``--set``);
    ``conditions``: the columns setting the run's conditions (drive, preload), required in the
    same way (a constant that is also a protocol parameter becomes a run parameter); ``key``:
    the column(s) identifying a point, each a tuple of alternatives (the first the file gives is
    used; a second row with the same key is refused as a duplicated point); ``defaults``: values
    of columns the file gives neither way; ``nonnegative``: columns a negative value is refused
    in; ``choices``: columns restricted to a few values. All names are the protocol's columns.
    """

    measured: tuple[str, ...]
    conditions: tuple[str, ...] = ()
    key: tuple[tuple[str, ...], ...] = ()
    defaults: Mapping[str, float] = field(default_factory=dict)
    nonnegative: tuple[str, ...] = ()
    choices: Mapping[str, tuple[float, ...]] = field(default_factory=dict)

    @property
    def required(self) -> tuple[str, ...]:
        """Every column the file must give: ``measured`` then ``conditions``."""
        return self.measured + tuple(c for c in self.conditions if c not in self.measured)

    def names(self) -> set[str]:
        """Every column the declaration names."""
        return ({*self.measured, *self.conditions, *self.defaults, *self.nonnegative,
                 *self.choices} | {c for alts in self.key for c in alts})


class PointTable:
    """The points recorded so far, column by column (float64, in the columns' units).

    ``len(table)``; ``table[column]`` a read-only float64 array of the rows so far (a view,
    O(1)); ``table.frame()`` a DataFrame copy (O(n)). Appending is amortised O(1): each column
    doubles its capacity when full. Values of columns the table does not know are ignored;
    missing ones are NaN.
    """

    def __init__(self, columns: list[str] | tuple[str, ...] | Mapping[str, str],
                 capacity: int = 64) -> None:
        self.columns: list[str] = list(columns)
        self._n = 0
        self._data = {c: np.full(max(capacity, 1), np.nan) for c in self.columns}

    @classmethod
    def from_frame(cls, frame: pd.DataFrame, columns: list[str] | Mapping[str, str]
                   ) -> PointTable:
        """A table holding ``frame``'s rows (e.g. a stored run's points being resumed)."""
        table = cls(columns, capacity=max(64, 2 * len(frame)))
        n = len(frame)
        for c in table.columns:
            if c in frame.columns:
                table._data[c][:n] = frame[c].to_numpy(dtype=float)
        table._n = n
        return table

    def append(self, values: Mapping[str, float | None]) -> None:
        """Add one row (column -> number)."""
        n = self._n
        if n == len(next(iter(self._data.values()), ())):
            for c, a in self._data.items():
                grown = np.full(2 * a.size, np.nan)
                grown[:n] = a[:n]
                self._data[c] = grown
        for c, a in self._data.items():
            v = values.get(c)
            if v is not None:
                a[n] = float(v)
        self._n = n + 1

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, column: str) -> np.ndarray:
        try:
            view = self._data[column][:self._n]
        except KeyError:
            raise KeyError(f"no column {column!r}; columns: {self.columns}") from None
        view.flags.writeable = False
        return view

    def __contains__(self, column: object) -> bool:
        return column in self._data

    def frame(self) -> pd.DataFrame:
        """The rows as a DataFrame (a copy), one column per table column."""
        return pd.DataFrame({c: a[:self._n].copy() for c, a in self._data.items()},
                            columns=self.columns)

    def __repr__(self) -> str:
        return f"PointTable({self._n} rows, columns {self.columns})"


@dataclass
class Protocol:
    """Base class; subclasses set the class variables and implement the four steps.

    Declarations read by the rest of labrig: ``name`` (the archive's ``protocol`` attribute),
    ``title``, ``figure`` (the paper's figure), ``params``, ``columns`` (name -> unit),
    ``trace_channels`` (name -> unit, or None), ``campaign_order`` (the campaign runs the
    protocols with an order, lowest first; None: not in the campaign), ``fit_role`` (one of
    :data:`FIT_ROLES`, or None: the fit does not use it), ``report_figure``
    (:class:`ReportFigure`, or None: no figure in the report), ``imports`` (:class:`ImportSpec`,
    or None: ``labrig import`` does not offer it), ``plot`` (:class:`labrig.plotspec.PlotSpec`:
    the figure's title, axes and columns for the report, live view, NeXus and documents; None:
    second column against first), ``sources`` (column -> the instrument that delivers it, as
    the live view groups the latest readings; a column not listed is derived), ``synthetic``
    (``"package.module:function"`` writing the points of a synthetic run with a known motor,
    ``writer(truth, spec, rng) -> (parameters, rows)``; None: not in the synthetic campaign),
    ``model_curves`` (:class:`labrig.plotspec.ModelCurves`: its tables and figure in
    ``labrig model curves``; None: none), ``adds_to_fit`` (:class:`FitInformation`: what its run
    adds to a fit, the advice when the fit lacks it; None: nothing to advise; needs a
    ``fit_role``), ``adaptive`` (:class:`AdaptiveSpec`: the setting ``--adaptive`` chooses and
    its bench-time cost; None: the protocol has no adaptive variant).
    """

    name: ClassVar[str] = "protocol"
    title: ClassVar[str] = ""
    figure: ClassVar[str] = ""
    params: ClassVar[tuple[Param, ...]] = ()
    columns: ClassVar[dict[str, str]] = {}
    trace_channels: ClassVar[dict[str, str] | None] = None
    campaign_order: ClassVar[int | None] = None
    fit_role: ClassVar[str | None] = None
    report_figure: ClassVar[ReportFigure | None] = None
    imports: ClassVar[ImportSpec | None] = None
    plot: ClassVar[PlotSpec | None] = None
    sources: ClassVar[dict[str, str]] = {}
    synthetic: ClassVar[str | None] = None
    model_curves: ClassVar[ModelCurves | None] = None
    adds_to_fit: ClassVar[FitInformation | None] = None
    adaptive: ClassVar[AdaptiveSpec | None] = None

    values: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_values(cls, values: Mapping[str, object] | None = None) -> Protocol:
        """Validate ``values`` against :attr:`params` (defaults for the rest)."""
        given = dict(values or {})
        known = {p.name: p for p in cls.params}
        unknown = sorted(set(given) - set(known))
        if unknown:
            raise ValueError(f"{cls.name}: unknown parameter(s) {unknown}; "
                             f"parameters: {sorted(known)}")
        checked = {name: p.validate(given.get(name, p.default), cls.name)
                   for name, p in known.items()}
        proto = cls(values=checked)
        proto.check()
        return proto

    def check(self) -> None:
        """Cross-parameter checks (raise ``ValueError`` naming the parameters)."""

    def drive_levels(self) -> list[tuple[float, float]]:
        """The stack (Vpp, offset V) pairs this run will apply (default: its ``vpp_v`` and
        ``offset_v`` parameters, if it has them)."""
        if "vpp_v" in self.values and "offset_v" in self.values:
            return [(float(self.values["vpp_v"]), float(self.values["offset_v"]))]
        return []

    def check_bench(self, bench: object) -> None:
        """Refuse, before the run exists, drive levels the bench's drive chain does not allow
        (stack limits, amplifier and generator range: ``PiezoDrive.check_levels``, no I/O)."""
        levels = self.drive_levels()
        if not levels:
            return
        try:
            drive = getattr(bench, "drive")
        except (AttributeError, LookupError):  # a bench without a drive chain: nothing to check
            return
        check = getattr(drive, "check_levels", None)
        if check is None:
            return
        for vpp, offset in levels:
            try:
                check(vpp, offset)
            except ValueError as exc:
                raise ValueError(f"{self.name}: parameters vpp_v = {vpp:g} V, offset_v = "
                                 f"{offset:g} V are refused before the run starts: {exc}") from None

    def __getattr__(self, item: str) -> Any:
        values = self.__dict__.get("values", {})
        if item in values:
            return values[item]
        raise AttributeError(item)

    # -- the four steps ----------------------------------------------------------------------
    def setup(self, bench: ProtocolBench) -> None:
        """Prepare the bench (outputs stay off until a step needs them)."""

    def next_point(self, index: int, done: PointTable) -> dict[str, Any] | None:
        """The ``index``-th step's settings given the points recorded so far (``done[column]``:
        a float64 array; ``done.frame()``: a DataFrame), or None when done."""
        raise NotImplementedError

    def measure(self, bench: ProtocolBench, step: dict[str, Any]) -> Point:
        """Take one point."""
        raise NotImplementedError

    def teardown(self, bench: ProtocolBench) -> None:
        """Tidy up (the engine puts every instrument in its safe state afterwards anyway)."""

    def summarize(self, points: pd.DataFrame) -> Mapping[str, object]:
        """Derived results of a complete run (e.g. the stall force), stored with the run."""
        return {}


# -- the registry ----------------------------------------------------------------------------
P = TypeVar("P", bound=type[Protocol])

_REGISTRY: dict[str, type[Protocol]] = {}
_LOADED = False
ENTRY_POINT_GROUP = "labrig.protocols"


def _check_declaration(cls: type[Protocol]) -> None:
    label = f"protocol class {cls.__qualname__}"
    if not (isinstance(cls, type) and issubclass(cls, Protocol)):
        raise ValueError(f"{cls!r} is not a subclass of labrig.runner.protocol.Protocol")
    name = cls.__dict__.get("name")
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"{label}: set its own `name`, an identifier such as 'preload' "
                         f"(got {name!r})")
    if cls.campaign_order is not None and (isinstance(cls.campaign_order, bool)
                                           or not isinstance(cls.campaign_order, int)):
        raise ValueError(f"{label} ({name}): campaign_order = {cls.campaign_order!r} must be "
                         "an int or None")
    if cls.fit_role is not None and cls.fit_role not in FIT_ROLES:
        raise ValueError(f"{label} ({name}): fit_role = {cls.fit_role!r} must be one of "
                         f"{list(FIT_ROLES)} or None")
    if cls.adds_to_fit is not None:
        if not isinstance(cls.adds_to_fit, FitInformation) or not cls.adds_to_fit.informs:
            raise ValueError(f"{label} ({name}): adds_to_fit must be a FitInformation naming "
                             "the fit parameters it informs, or None")
        if cls.fit_role is None:
            raise ValueError(f"{label} ({name}): adds_to_fit needs a fit_role (the fit does not "
                             "read a protocol without one)")
    if cls.report_figure is not None and not isinstance(cls.report_figure, ReportFigure):
        raise ValueError(f"{label} ({name}): report_figure must be a ReportFigure or None")
    if not isinstance(cls.columns, dict) or not cls.columns:
        raise ValueError(f"{label} ({name}): columns must be a non-empty dict name -> unit")
    if cls.imports is not None:
        if not isinstance(cls.imports, ImportSpec):
            raise ValueError(f"{label} ({name}): imports must be an ImportSpec or None")
        unknown = sorted(cls.imports.names() - set(cls.columns))
        if unknown:
            raise ValueError(f"{label} ({name}): imports names {unknown}, not among its "
                             f"columns {list(cls.columns)}")
        if any(not alts for alts in cls.imports.key):
            raise ValueError(f"{label} ({name}): imports.key: each entry needs at least one "
                             "column")
    if cls.next_point is Protocol.next_point or cls.measure is Protocol.measure:
        raise ValueError(f"{label} ({name}): implement next_point and measure")


def register_protocol(cls: P) -> P:
    """Class decorator: add ``cls`` to the registry under ``cls.name`` (checked declarations;
    ``ValueError`` if another class already has that name). Returns ``cls``."""
    _check_declaration(cls)
    if not _LOADED and not cls.__module__.startswith("labrig.protocols"):
        _load()  # the built-ins come first in the registry's order
    old = _REGISTRY.get(cls.name)
    if old is not None and old is not cls and \
            (old.__module__, old.__qualname__) != (cls.__module__, cls.__qualname__):
        raise ValueError(f"protocol name {cls.name!r} of {cls.__module__}.{cls.__qualname__} is "
                         f"already registered by {old.__module__}.{old.__qualname__}")
    _REGISTRY[cls.name] = cls
    return cls


def unregister_protocol(name: str) -> None:
    """Remove the protocol ``name`` from the registry (no-op if absent)."""
    _REGISTRY.pop(name, None)


def _load() -> None:
    """Register the built-in protocols (``labrig.protocols``) and those of installed packages
    (:func:`load_entry_points`), once."""
    global _LOADED
    if _LOADED:
        return
    _LOADED = True
    importlib.import_module("labrig.protocols")
    load_entry_points()


def load_entry_points() -> list[str]:
    """Register the protocols named in installed packages' entry points (group
    ``labrig.protocols``; each names a Protocol class, or a module that registers its classes).
    Done on the first read of the registry; call it again after installing a package in a
    running session. A broken entry point is skipped with a warning. Returns the names added."""
    from importlib.metadata import entry_points

    before = set(_REGISTRY)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
            if isinstance(obj, type) and issubclass(obj, Protocol) and \
                    _REGISTRY.get(obj.__dict__.get("name", "")) is not obj:
                register_protocol(obj)
        except Exception as exc:  # noqa: BLE001 - a broken plugin must not break labrig
            warnings.warn(f"protocol entry point {ep.name!r} ({ep.value}) skipped: {exc}",
                          stacklevel=2)
    return [n for n in _REGISTRY if n not in before]


def registered_protocols() -> dict[str, type[Protocol]]:
    """Every registered protocol, name -> class, in registration order (the built-ins first,
    in the order of ``labrig list`` and the report)."""
    _load()
    return dict(_REGISTRY)


def protocol_class(name: str) -> type[Protocol]:
    """The protocol class called ``name``; ``ValueError`` listing the known ones otherwise."""
    known = registered_protocols()
    try:
        return known[name]
    except KeyError:
        raise ValueError(f"unknown protocol {name!r}; protocols: {sorted(known)}") from None


def campaign_protocols() -> list[type[Protocol]]:
    """The protocols of the campaign, by ``campaign_order`` (ties: registration order)."""
    known = list(registered_protocols().values())
    inside = [c for c in known if c.campaign_order is not None]
    return sorted(inside, key=lambda c: (c.campaign_order, known.index(c)))


def fit_protocols(role: str | None = None) -> dict[str, type[Protocol]]:
    """The protocols whose runs the fit uses (``fit_role`` set; only ``role`` if given)."""
    return {n: c for n, c in registered_protocols().items()
            if c.fit_role is not None and (role is None or c.fit_role == role)}


def import_protocols() -> dict[str, type[Protocol]]:
    """The protocols ``labrig import`` can make runs of (``imports`` set), registration order."""
    return {n: c for n, c in registered_protocols().items() if c.imports is not None}


def report_protocols() -> dict[str, type[Protocol]]:
    """The protocols with a report figure, in the report's order (registration order)."""
    return {n: c for n, c in registered_protocols().items() if c.report_figure is not None}
