"""No-load speed vs preload (paper Section 6, Fig. 18).

For each preload from 1 to 12 N the operator turns the preload screw until the LC1015 load cell
reads it (the reading is recorded), the motor is driven at 2.5 kHz, 100 Vpp, +50 V offset, and
the no-load speed is measured from the encoder (line fit over a window after settling) with its
spread, forward (+90 degrees) and reverse (-90 degrees).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from labrig.plotspec import ModelCurves, PlotSpec
from labrig.runner.protocol import (AdaptiveSpec, FitInformation, ImportSpec, Param, Point,
                                    PointTable, Protocol, ReportFigure, register_protocol)
from labrig.protocols import _drive
from labrig.protocols._measure import encoder_velocity, mean_force

if TYPE_CHECKING:
    from labrig.roles import ProtocolBench


@register_protocol
class PreloadSpeed(Protocol):
    name: ClassVar[str] = "preload"
    title: ClassVar[str] = "No-load speed vs preload"
    figure: ClassVar[str] = "Fig. 18"
    campaign_order: ClassVar[int | None] = 20
    fit_role: ClassVar[str | None] = "velocity"
    adds_to_fit: ClassVar[FitInformation | None] = FitInformation(
        ("k3_n_per_m", "mu"), "the speed's preload dependence carries k3 through the "
        "contact-force amplitude, and mu where the contact is full")
    imports: ClassVar[ImportSpec | None] = ImportSpec(
        measured=("velocity_m_s", "velocity_sigma_m_s"), conditions=_drive.IMPORT_CONDITIONS,
        key=(("preload_target_n", "preload_n"), ("direction",)), defaults={"direction": 1.0},
        nonnegative=(*_drive.IMPORT_NONNEGATIVE, "preload_target_n", "preload_sigma_n",
                     "velocity_sigma_m_s"),
        choices={"direction": (1.0, -1.0)})
    report_figure: ClassVar[ReportFigure | None] = ReportFigure(
        "Fig. 18: no-load speed vs preload",
        draw="labrig.report.figures:draw_preload", model="labrig.report.curves:preload_model")
    plot: ClassVar[PlotSpec | None] = PlotSpec(
        "Fig. 18  No-load speed vs preload", "preload_n", "velocity_m_s", "preload $F_0$ (N)",
        "speed in drive direction (mm/s)", 1.0, 1e3, series="direction")
    sources: ClassVar[dict[str, str]] = {**_drive.DRIVE_SOURCES, "preload_n": "load cell",
                                         "preload_sigma_n": "load cell",
                                         **_drive.ENCODER_SPEED_SOURCES}
    synthetic: ClassVar[str | None] = "labrig.fit.synthetic:speed_preload_points"
    model_curves: ClassVar[ModelCurves | None] = ModelCurves(
        "speed_preload", tables="labrig.physics.summary:speed_preload_tables",
        draw="labrig.report.model_curves:draw_speed_preload")
    adaptive: ClassVar[AdaptiveSpec | None] = AdaptiveSpec(
        setting="preload_n", target="preload_target_n", allowed="preloads_n",
        directions="directions", change_cost="adaptive_preload_change_s", max_points=24)
    params: ClassVar[tuple[Param, ...]] = (
        Param("preload_start_n", 1.0, "N", "first preload", 0.1, 20.0),
        Param("preload_stop_n", 12.0, "N", "last preload", 0.1, 20.0),
        Param("preload_step_n", 1.0, "N", "preload step", 0.05, 20.0),
        Param("both_directions", True, "", "also measure in reverse (-phase)", kind=bool),
        *_drive.DRIVE, *_drive.VELOCITY_WINDOW, _drive.FORCE_READINGS,
    )
    columns: ClassVar[dict[str, str]] = {
        "preload_target_n": "N", "preload_n": "N", "preload_sigma_n": "N", "direction": "1",
        "velocity_m_s": "m/s", "velocity_sigma_m_s": "m/s", "spread_m_s": "m/s",
        "frequency_hz": "Hz", "vpp_v": "V", "offset_v": "V",
    }

    def check(self) -> None:
        if self.preload_stop_n < self.preload_start_n:
            raise ValueError(f"preload: preload_stop_n = {self.preload_stop_n} N must be >= "
                             f"preload_start_n = {self.preload_start_n} N")

    def preloads_n(self) -> np.ndarray:
        n = int(np.floor((self.preload_stop_n - self.preload_start_n) / self.preload_step_n + 1e-9))
        return self.preload_start_n + self.preload_step_n * np.arange(n + 1)

    def directions(self) -> tuple[int, ...]:
        return (1, -1) if self.both_directions else (1,)

    def planned_points(self) -> int:
        return len(self.preloads_n()) * len(self.directions())

    def next_point(self, index: int, done: PointTable) -> dict[str, float] | None:
        dirs = self.directions()
        if index >= self.planned_points():
            return None
        return {"preload_n": float(self.preloads_n()[index // len(dirs)]),
                "direction": dirs[index % len(dirs)]}

    def setup(self, bench: ProtocolBench) -> None:
        #: what the operator last set (N; None: not yet in this process)
        self.preload_set_n: float | None = None

    def measure(self, bench: ProtocolBench, step: Mapping[str, float]) -> Point:
        if self.preload_set_n != step["preload_n"]:
            bench.drive.off()
            bench.operator.set_preload(step["preload_n"], bench.load_cell.force_n)
            self.preload_set_n = step["preload_n"]
        preload, preload_sigma = mean_force(bench, self.force_readings)
        bench.drive.apply(self.frequency_hz, self.vpp_v, self.offset_v,
                          self.phase_deg * step["direction"])
        v = encoder_velocity(bench, settle_s=self.settle_s, window_s=self.window_s,
                             interval_s=self.interval_s)
        bench.drive.off()
        return Point({"preload_target_n": step["preload_n"], "preload_n": preload,
                      "preload_sigma_n": preload_sigma, "direction": float(step["direction"]),
                      "velocity_m_s": v.mean_m_s, "velocity_sigma_m_s": v.sigma_m_s,
                      "spread_m_s": v.spread_m_s, "frequency_hz": self.frequency_hz,
                      "vpp_v": self.vpp_v, "offset_v": self.offset_v})

    def summarize(self, points) -> dict[str, float]:   # a DataFrame; its stubs refuse idxmax labels
        """The fastest forward point at its measured preload (not its target)."""
        fwd = points[points["direction"] > 0]
        if fwd.empty:
            return {}
        best = fwd.loc[fwd["velocity_m_s"].idxmax()]
        return {"best_preload_n": float(best["preload_n"]),
                "best_velocity_m_s": float(best["velocity_m_s"])}

