"""Adaptive variants of the protocols that declare one (``adaptive``, a
:class:`labrig.runner.protocol.AdaptiveSpec` with a ``setting``; docs/adaptive.md).

A variant is its base protocol (same ``name``, steps, columns and fit role, so the fit, the
report and ``labrig show`` read its runs as the base protocol's) with the ``adaptive_*``
parameters of :mod:`labrig.adaptive.options` and the decision columns of
:data:`labrig.adaptive.loop.DECISION_COLUMNS`; ``next_point`` asks the loop
(:func:`labrig.adaptive.loop.decide`) instead of walking the grid, among the values the
declaration's ``allowed`` method gives. Variants are built from the registry, not registered:
:func:`adaptive_class` finds them, and :class:`labrig.adaptive.cli.AdaptiveRunEngine` resumes
their runs (a stored run with ``adaptive = true``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping
from typing import Any, ClassVar

import numpy as np

from labrig.adaptive.estimator import (NAMES, Amplitudes, LoopModel, Observations, Settings,
                                       no_amplitudes, no_observations, no_settings)
from labrig.adaptive.loop import DECISION_COLUMNS, Decision, bench_cost_s, decide
from labrig.adaptive.options import ADAPTIVE_PARAMS, AdaptiveOptions
from labrig.bench.config import section_defaults
from labrig.physics.params import load_motor
from labrig.runner.protocol import (AdaptiveSpec, Param, Point, PointTable, Protocol,
                                    registered_protocols)

__all__ = ["adaptive_class", "adaptive_spec", "is_adaptive", "ADAPTIVE_PROTOCOLS",
           "run_observations"]

#: the model inputs a setting may be (N)
_FORCES = ("preload_n", "load_n")


def _spread(grid: np.ndarray, k: int) -> np.ndarray:
    """``k`` values of ``grid`` spread evenly over it, ends included (all if fewer)."""
    if grid.size <= k:
        return grid.copy()
    return grid[np.unique(np.round(np.linspace(0, grid.size - 1, k)).astype(int))]


def _rounding_n() -> float:
    return float(section_defaults("load_cell")["resolution_n"]) / math.sqrt(12.0)


def adaptive_spec(cls: type[Protocol]) -> AdaptiveSpec | None:
    """The protocol class's adaptive declaration (None: it has none)."""
    return cls.adaptive


class _Adaptive(Protocol):
    """The adaptive loop around a base protocol (the class after it in the MRO)."""

    spec: ClassVar[AdaptiveSpec] = AdaptiveSpec()

    def _opts(self) -> AdaptiveOptions:
        return AdaptiveOptions.from_values(self.values)

    def check(self) -> None:
        super().check()
        opts = self._opts()  # ValueError naming --target
        try:
            load_motor(opts.motor)
        except (FileNotFoundError, ValueError) as exc:
            raise ValueError(f"{self.name}: adaptive_motor = {opts.motor!r}: {exc}") from None

    def _amplitude(self) -> bool:
        return self.spec.observable == "amplitude"

    def _settle_cycles(self) -> int:
        """Settling of the velocity model (drive cycles): this run's ``settle_s``, or that of
        the first earlier velocity run fitted with it (125: 0.05 s at 2.5 kHz)."""
        if "settle_s" in self.values:
            return int(round(float(self.values["settle_s"]) * float(self.values["frequency_hz"])))
        return int(self.__dict__.get("_prior_settle", 125))

    def _model(self) -> LoopModel:
        cached = self.__dict__.get("_loop_model")
        if cached is None:
            opts = self._opts()
            loads = self.spec.setting == "load_n" or bool(np.any(self._prior().sigma_load_n > 0))
            cached = LoopModel(load_motor(opts.motor), steps_per_cycle=opts.steps_per_cycle,
                               settle_cycles=self._settle_cycles(), with_load=loads)
            self.__dict__["_loop_model"] = cached
        return cached

    # earlier runs of the archive, fitted with this run's points -------------------------------
    def set_prior(self, prior: Observations, runs: list[str], settle_cycles: int | None) -> None:
        """The points of the archive's earlier runs the loop fits with this run's (``runs``:
        their names and protocols, for the summary); set by the engine before the run."""
        self.__dict__.update(_prior_obs=prior, _prior_runs=list(runs))
        if settle_cycles is not None:
            self.__dict__["_prior_settle"] = int(settle_cycles)
        self.__dict__.pop("_loop_model", None)

    def _prior(self) -> Observations:
        return self.__dict__.get("_prior_obs") or no_observations()

    # the setting, from the declaration --------------------------------------------------------
    def _grid(self) -> np.ndarray:
        return np.asarray(getattr(self, str(self.spec.allowed))(), float)

    def _directions(self) -> tuple[int, ...]:
        return tuple(getattr(self, self.spec.directions)()) if self.spec.directions else (1,)

    def _sign(self) -> float:
        return 1.0 if float(self.values.get("phase_deg", 90.0)) >= 0 else -1.0

    def _step(self, value: float, direction: int) -> dict[str, Any]:
        step: dict[str, Any] = {str(self.spec.setting): float(value)}
        if self.spec.directions:
            step["direction"] = direction
        return step

    def _coarse_steps(self) -> list[dict[str, Any]]:
        return [self._step(float(v), 1) for v in _spread(self._grid(), self._opts().coarse_points)]

    def _current_key(self, done: PointTable) -> float | None:
        """The setting now set on the bench (the last point's), None before the first."""
        return float(done[str(self.spec.target)][-1]) if len(done) else None

    def _drive(self, n: int) -> dict[str, np.ndarray]:
        f = float(self.values["frequency_hz"])
        return {"frequency_hz": np.full(n, f), "vpp_v": np.full(n, float(self.values["vpp_v"])),
                "offset_v": np.full(n, float(self.values["offset_v"])),
                "window_cycles": np.full(n, max(1, int(round(float(self.values["window_s"])
                                                             * f))))}

    def _settings(self, chosen: np.ndarray, direction: np.ndarray) -> Settings:
        n = chosen.size
        forces = {q: (chosen if q == self.spec.setting
                      else np.full(n, float(self.values.get(q, 0.0)))) for q in _FORCES}
        return Settings(preload_n=forces["preload_n"], load_n=forces["load_n"],
                        direction=self._sign() * direction, **self._drive(n))

    def _candidates(self, done: PointTable
                    ) -> tuple[Settings | Amplitudes, np.ndarray, list[dict]]:
        values = _spread(self._grid(), self._opts().candidates)
        steps = [self._step(float(v), d) for v in values for d in self._directions()]
        chosen = np.array([s[str(self.spec.setting)] for s in steps], float)
        if self._amplitude():  # at the preload the run read at its start
            pre = float(done["preload_n"][-1]) if len(done) else math.nan
            return (Amplitudes(chosen, np.full(chosen.size, float(self.values["vpp_v"])),
                               np.full(chosen.size, pre)), chosen.copy(), steps)
        direction = np.array([float(s.get("direction", 1)) for s in steps])
        return self._settings(chosen, direction), chosen.copy(), steps

    def _observations(self, done: PointTable) -> Observations:
        """This run's points, then the earlier runs' (:meth:`set_prior`)."""
        return self._own_observations(done).concat(self._prior())

    def _own_observations(self, done: PointTable) -> Observations:
        """This run's points as the loop's observations (SI units)."""
        n = len(done)
        if self._amplitude():
            e = np.zeros(0)
            amp = Amplitudes(np.array(done["frequency_hz"], float), np.array(done["vpp_v"], float),
                             np.array(done["preload_n"], float),
                             np.array(done["amplitude_m"], float),
                             np.array(done["amplitude_sigma_m"], float))
            return Observations(no_settings(), e, e, e, e, e, e, amp)
        direction = (np.array(done["direction"], float) if self.spec.directions
                     else np.ones(n))
        s = self._settings(np.array(done[str(self.spec.target)], float), direction)
        offsets, sigmas = {}, {}
        noise = float(section_defaults("load_cell")["noise_n"])
        for q in _FORCES:
            target = getattr(s, q)
            measured = q in self.columns
            offsets[q] = np.array(done[q], float) - target if measured else np.zeros(n)
            sigma_col = q.replace("_n", "_sigma_n")
            if sigma_col in self.columns:
                sigmas[q] = np.hypot(np.nan_to_num(np.array(done[sigma_col], float)),
                                     _rounding_n())
            else:
                sigmas[q] = np.full(n, math.hypot(noise, _rounding_n()) if measured else 0.0)
        return Observations(s, np.array(done["velocity_m_s"], float),
                            np.array(done["velocity_sigma_m_s"], float), sigmas["preload_n"],
                            sigmas["load_n"], offsets["preload_n"], offsets["load_n"],
                            no_amplitudes())

    def _change_s(self) -> float:
        return float(self.values[self.spec.change_cost])

    def _measure_s(self, keys: np.ndarray) -> np.ndarray:
        """The bench-time model's measurement (s) of a point at each setting of ``keys``:
        settling, window (or record) and the overhead, without the setting's change."""
        keys = np.atleast_1d(np.asarray(keys, float))
        if self._amplitude():  # FrequencySweep.measure: max(settle cycles, settle_min_s) + record
            v = self.values
            return (np.maximum(float(v["settle_cycles"]) / keys, float(v["settle_min_s"]))
                    + float(v["cycles"]) / keys + self._opts().overhead_s)
        return np.full(keys.size, float(self.values["settle_s"]) + float(self.values["window_s"])
                       + self._opts().overhead_s)

    # the protocol ------------------------------------------------------------------------------
    def planned_points(self) -> int:
        return self._opts().max_points

    def _warm(self, done: PointTable) -> np.ndarray | None:
        """The last recorded estimate, as coordinates (None: none, or on a bound: scan)."""
        if not len(done):
            return None
        cols = [np.asarray(done[f"estimate_{n}"], float) for n in NAMES]
        ok = np.flatnonzero(np.all(np.isfinite(np.vstack(cols)), axis=0))
        if not ok.size:
            return None
        model = self._model()
        warm = model.x_of({n: float(c[ok[-1]]) for n, c in zip(NAMES, cols)})
        if np.any(np.isclose(warm, model.lo, atol=1e-6)) or \
                np.any(np.isclose(warm, model.hi, atol=1e-6)):
            return None  # an estimate on a bound: scan again
        return warm

    def next_point(self, index: int, done: PointTable) -> dict[str, Any] | None:
        opts = self._opts()
        coarse = self._coarse_steps()[:opts.max_points]
        modelled = float(done["bench_time_model_s"][-1]) if len(done) else 0.0
        current = self._current_key(done)
        bench_s = float(done["bench_time_s"][-1]) if len(done) else 0.0
        cost = math.nan
        if index < len(coarse):
            key = np.array([coarse[index][str(self.spec.setting)]])
            cost = float(bench_cost_s(key, current, self._measure_s(key), self._change_s())[0])
        # a coarse point the budget does not allow: the loop decides (and stops) instead
        if index < len(coarse) and (opts.budget_s is None or bench_s + cost <= opts.budget_s):
            step = dict(coarse[index])
            record = {c: math.nan for c in DECISION_COLUMNS}
            record.update({"adaptive_coarse": 1.0, "cost_model_s": cost,
                           "bench_time_model_s": modelled + cost, "_bench_before_s": bench_s})
            for c in ("point_bench_time_s", "bench_time_s"):
                record.pop(c)
            step["_decision"] = record
            return step
        if not len(done):  # the budget does not allow the first point
            self.__dict__["_decision"] = Decision(
                None, f"budget {opts.budget_s:g} s of bench time is less than the first "
                f"point's modelled {cost:.3g} s", {}, None)
            return None
        cands, keys, steps = self._candidates(done)
        d = decide(opts, self._model(), self._observations(done), self._warm(done), cands, keys,
                   current, self._measure_s(keys), self._change_s(), len(done), bench_s,
                   self.name, np.array(done[str(self.spec.target)]))
        self.__dict__["_decision"] = d
        if d.choice is None:
            return None
        step = dict(steps[d.choice])
        step["_decision"] = {**d.columns, "bench_time_model_s": modelled
                             + d.columns["cost_model_s"], "_bench_before_s": bench_s}
        return step

    def measure(self, bench, step: Mapping[str, Any]) -> Point:
        record = dict(step["_decision"])
        t0 = bench.clock.now_s()
        point = super().measure(bench, {k: v for k, v in step.items() if k != "_decision"})
        before = record.pop("_bench_before_s")
        values = dict(point.values)
        values.update(record)
        t1 = bench.clock.now_s()
        values["point_bench_time_s"] = t1 - t0
        values["bench_time_s"] = before + (t1 - t0)
        return dataclasses.replace(point, values=values)

    def summarize(self, points) -> dict[str, Any]:
        # no point when the budget does not allow the first: the base summary needs points
        base = super().summarize(points) if len(points) else {}
        return {**base, **self.adaptive_summary()}

    def adaptive_summary(self) -> dict[str, Any]:
        """The stop reason and the final estimate (the loop's fit of every point)."""
        d: Decision | None = self.__dict__.get("_decision")
        if d is None:
            out0 = {"adaptive_stop": "stopped before any decision (the coarse points only)"}
            if self.__dict__.get("_prior_runs"):
                out0["adaptive_prior_runs"] = ", ".join(self.__dict__["_prior_runs"])
            return out0
        out: dict[str, Any] = {"adaptive_stop": d.reason}
        if self.__dict__.get("_prior_runs"):
            out["adaptive_prior_runs"] = ", ".join(self.__dict__["_prior_runs"])
        if d.notes and d.notes[0] not in d.reason:
            out["adaptive_notes"] = "; ".join(d.notes)
        if d.estimate is not None:
            s = d.estimate.sigma_rel_all
            for n, v in d.estimate.values.items():
                out[f"adaptive_{n}"] = float(v)
                out[f"adaptive_sigma_{n}"] = float(s[n] * v)
        return out


_VARIANTS: dict[type[Protocol], type[Protocol]] = {}


def _variant(base: type[Protocol], spec: AdaptiveSpec) -> type[Protocol]:
    cls = _VARIANTS.get(base)
    if cls is None:
        params = tuple(dataclasses.replace(p, default=spec.max_points)
                       if p.name == "adaptive_max_points" else p for p in ADAPTIVE_PARAMS)
        cls = type(f"Adaptive{base.__name__}", (_Adaptive, base), {
            "__doc__": f"{base.__name__} with each next {spec.setting} chosen by the adaptive "
                       "loop (docs/adaptive.md).",
            "spec": spec, "params": base.params + params,
            "columns": {**base.columns, **DECISION_COLUMNS}, "__module__": __name__})
        _VARIANTS[base] = cls
    return cls


class _Variants(Mapping[str, type[Protocol]]):
    """Live view: protocol name -> its adaptive variant, for every registered protocol whose
    declaration has a ``setting``."""

    def _all(self) -> dict[str, type[Protocol]]:
        out = {}
        for name, cls in registered_protocols().items():
            spec = adaptive_spec(cls)
            if spec is not None and spec.setting is not None:
                out[name] = _variant(cls, spec)
        return out

    def __getitem__(self, name: str) -> type[Protocol]:
        return self._all()[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._all())

    def __len__(self) -> int:
        return len(self._all())


#: base protocol name -> its adaptive class
ADAPTIVE_PROTOCOLS: Mapping[str, type[Protocol]] = _Variants()


def adaptive_class(name: str) -> type[Protocol]:
    """The adaptive class of the protocol ``name``; ``ValueError`` naming the ones there are."""
    try:
        return ADAPTIVE_PROTOCOLS[name]
    except KeyError:
        raise ValueError(f"--adaptive: protocol {name!r} has no adaptive variant; adaptive "
                         f"protocols: {sorted(ADAPTIVE_PROTOCOLS)}") from None


def is_adaptive(parameters: dict[str, Any]) -> bool:
    """Whether a stored run's parameters are an adaptive run's."""
    return bool(parameters.get("adaptive", False))


def run_observations(protocol: str, parameters: Mapping[str, Any], points
                     ) -> tuple[Observations, int | None] | None:
    """A stored run's points (a grid or an adaptive run of a protocol with an adaptive
    declaration) as the loop's observations, with its velocity model's settling (drive
    cycles; None for an amplitude run); None for another protocol's run."""
    cls = ADAPTIVE_PROTOCOLS.get(protocol)
    if cls is None or not len(points):
        return None
    known = {p.name for p in cls.params}
    proto = cls.from_values({k: v for k, v in parameters.items() if k in known})
    assert isinstance(proto, _Adaptive)
    obs = proto._own_observations(points)
    return obs, (None if proto._amplitude() else proto._settle_cycles())
