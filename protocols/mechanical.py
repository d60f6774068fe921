"""Mechanical characteristic: thrust vs velocity (paper Section 6, Fig. 20).

At 2.5 kHz, 100 Vpp and a 4 N preload, load weights are hung from the mover in steps from zero
until the motor stalls; at each load the velocity comes from the encoder and the thrust from the
load cell in the load string. The stall point (thrust at zero velocity) is found by linear
interpolation between the last forward and the first stalled point.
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
    import pandas as pd

    from labrig.roles import ProtocolBench


@register_protocol
class Mechanical(Protocol):
    name: ClassVar[str] = "mechanical"
    title: ClassVar[str] = "Mechanical characteristic (thrust vs velocity)"
    figure: ClassVar[str] = "Fig. 20"
    campaign_order: ClassVar[int | None] = 30
    fit_role: ClassVar[str | None] = "velocity"
    adds_to_fit: ClassVar[FitInformation | None] = FitInformation(
        ("mu", "gamma", "rail_friction_n"),
        "the thrust-velocity slope separates mu from gamma and the rail friction",
        how="hung weights")
    imports: ClassVar[ImportSpec | None] = ImportSpec(
        measured=("load_n", "velocity_m_s", "velocity_sigma_m_s"),
        conditions=_drive.IMPORT_CONDITIONS,
        key=(("load_target_n", "load_n"),),
        nonnegative=(*_drive.IMPORT_NONNEGATIVE, "load_sigma_n", "velocity_sigma_m_s"))
    report_figure: ClassVar[ReportFigure | None] = ReportFigure(
        "Fig. 20: mechanical characteristic (speed vs thrust)",
        draw="labrig.report.figures:draw_mechanical", model="labrig.report.curves:mechanical_model")
    plot: ClassVar[PlotSpec | None] = PlotSpec(
        "Fig. 20  Mechanical characteristic", "load_n", "velocity_m_s", "thrust $F_L$ (N)",
        "mover speed (mm/s)", 1.0, 1e3)
    sources: ClassVar[dict[str, str]] = {**_drive.DRIVE_SOURCES, "preload_n": "load cell",
                                         "load_n": "load cell", "load_sigma_n": "load cell",
                                         **_drive.ENCODER_SPEED_SOURCES}
    synthetic: ClassVar[str | None] = "labrig.fit.synthetic:speed_load_points"
    model_curves: ClassVar[ModelCurves | None] = ModelCurves(
        "thrust_velocity", tables="labrig.physics.summary:thrust_velocity_tables",
        draw="labrig.report.model_curves:draw_thrust_velocity")
    adaptive: ClassVar[AdaptiveSpec | None] = AdaptiveSpec(
        setting="load_n", target="load_target_n", allowed="loads_n",
        change_cost="adaptive_load_change_s", max_points=12)
    params: ClassVar[tuple[Param, ...]] = (
        _drive.PRELOAD,
        Param("load_step_n", 0.05, "N", "load increment", 0.001, 10.0),
        Param("load_max_n", 1.5, "N", "largest load tried", 0.0, 50.0),
        Param("points_past_stall", 1, "", "loads measured after the stall", 0, 100, kind=int),
        Param("load_tolerance_n", 0.05, "N", "how close the load cell must read the load "
              "target when the weights are hung (at least half the display resolution)",
              0.001, 10.0),
        *_drive.DRIVE, *_drive.VELOCITY_WINDOW, _drive.FORCE_READINGS,
    )
    columns: ClassVar[dict[str, str]] = {
        "load_target_n": "N", "load_n": "N", "load_sigma_n": "N", "velocity_m_s": "m/s",
        "velocity_sigma_m_s": "m/s", "spread_m_s": "m/s", "preload_n": "N",
        "frequency_hz": "Hz", "vpp_v": "V", "offset_v": "V",
    }

    def planned_points(self) -> int:
        return int(self.load_max_n / self.load_step_n + 1e-9) + 1

    def loads_n(self) -> np.ndarray:
        """The loads the run may hang (N): ``0..load_max_n`` in ``load_step_n`` steps."""
        n = int(self.load_max_n / self.load_step_n + 1e-9) + 1
        return np.round(np.arange(n) * self.load_step_n, 12)

    def setup(self, bench: ProtocolBench) -> None:
        bench.drive.off()
        bench.operator.set_preload(self.preload_n, bench.load_cell.force_n)
        self.preload_read_n, _ = mean_force(bench, self.force_readings)

    def next_point(self, index: int, done: PointTable) -> dict[str, float] | None:
        if index >= self.planned_points():
            return None
        if len(done):
            stalled = int((done["velocity_m_s"] <= 0).sum())
            if stalled > self.points_past_stall:
                return None
        return {"load_n": round(index * self.load_step_n, 12)}

    def measure(self, bench: ProtocolBench, step: Mapping[str, float]) -> Point:
        bench.drive.off()
        bench.operator.set_load(step["load_n"], bench.load_cell.force_n, self.load_tolerance_n)
        bench.drive.apply(self.frequency_hz, self.vpp_v, self.offset_v, self.phase_deg)
        v = encoder_velocity(bench, settle_s=self.settle_s, window_s=self.window_s,
                             interval_s=self.interval_s)
        load, load_sigma = mean_force(bench, self.force_readings)
        bench.drive.off()
        return Point({"load_target_n": step["load_n"], "load_n": load, "load_sigma_n": load_sigma,
                      "velocity_m_s": v.mean_m_s, "velocity_sigma_m_s": v.sigma_m_s,
                      "spread_m_s": v.spread_m_s, "preload_n": self.preload_read_n,
                      "frequency_hz": self.frequency_hz, "vpp_v": self.vpp_v,
                      "offset_v": self.offset_v})

    def teardown(self, bench: ProtocolBench) -> None:
        bench.operator.set_load(0.0, bench.load_cell.force_n, self.load_tolerance_n)

    def summarize(self, points: pd.DataFrame) -> dict[str, float]:
        """Stall force and no-load speed from the measured loads (not the targets)."""
        return stall_point(points["load_n"].to_numpy(), points["velocity_m_s"].to_numpy())


def stall_point(load_n: np.ndarray, velocity_m_s: np.ndarray) -> dict[str, float]:
    """Stall force (N): where velocity crosses zero, interpolated linearly between the last
    point moving forward and the next; and the no-load speed (m/s) at the lightest load."""
    out: dict[str, float] = {"no_load_speed_m_s": float(velocity_m_s[np.argmin(load_n)])}
    order = np.argsort(load_n)
    f, v = load_n[order], velocity_m_s[order]
    crossing = np.flatnonzero((v[:-1] > 0) & (v[1:] <= 0))
    if crossing.size:
        i = crossing[0]
        out["stall_force_n"] = float(f[i] + (f[i + 1] - f[i]) * v[i] / (v[i] - v[i + 1]))
    return out
