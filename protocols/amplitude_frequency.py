"""Longitudinal amplitude-frequency response of the drive end (paper Section 6, Fig. 19).

The laser vibrometer looks at the drive end; the stacks are driven at 100 Vpp with a +50 V
forward bias, 90 degrees apart, at frequencies from 0.5 to 5 kHz (linear or logarithmic steps).
At each frequency a vibrometer trace gives the longitudinal amplitude and phase at the drive
frequency (lock-in fit over whole cycles); the trace is stored with the point.

The phase (``phase_rad``, foot displacement ``y1 = A sin(wt + phase)``) is against drive
channel 1, as the model's (:func:`labrig.physics.longitudinal.foot_response`): the vibrometer
records a channel-1 drive signal (the HV amplifier's monitor of stack 1, bench key
``[vibrometer] reference_channel``) in the same scope record and reports the foot's phase
relative to it. A bench without a reference channel stores NaN: the scope's trigger instant
bears no fixed relation to the drive's phase (it falls at the end of the settle wait, a whole
number of drive cycles after ``PHAS:SYNC`` only by chance).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from labrig.plotspec import ModelCurves, PlotSpec
from labrig.runner.protocol import (AdaptiveSpec, FitInformation, ImportSpec, Param, Point,
                                    Protocol, ReportFigure, register_protocol)
from labrig.protocols import _drive
from labrig.protocols._measure import mean_force

if TYPE_CHECKING:
    import pandas as pd

    from labrig.roles import ProtocolBench, VibrometerRecord


@register_protocol
class AmplitudeFrequency(_drive.FrequencySweep, Protocol):
    name: ClassVar[str] = "amplitude_frequency"
    title: ClassVar[str] = "Amplitude-frequency response of the drive end"
    figure: ClassVar[str] = "Fig. 19"
    campaign_order: ClassVar[int | None] = 10
    fit_role: ClassVar[str | None] = "amplitude"
    adds_to_fit: ClassVar[FitInformation | None] = FitInformation(
        ("k3_n_per_m", "foot_gain_m_per_v"),
        "the foot amplitude separates k3 from the foot (force) gain")
    imports: ClassVar[ImportSpec | None] = ImportSpec(
        measured=("amplitude_m",), conditions=_drive.IMPORT_CONDITIONS, key=(("frequency_hz",),),
        nonnegative=(*_drive.IMPORT_NONNEGATIVE, "amplitude_m", "amplitude_sigma_m"))
    report_figure: ClassVar[ReportFigure | None] = ReportFigure(
        "Fig. 19: amplitude-frequency characteristic",
        draw="labrig.report.figures:draw_amplitude", model="labrig.report.curves:amplitude_model")
    plot: ClassVar[PlotSpec | None] = PlotSpec(
        "Fig. 19  Amplitude-frequency characteristic", "frequency_hz", "amplitude_m",
        "drive frequency (kHz)", "longitudinal amplitude $|Y_1|$ (nm)", 1e-3, 1e9, x_log=True)
    sources: ClassVar[dict[str, str]] = {
        **_drive.DRIVE_SOURCES, "preload_n": "load cell",
        **{c: "vibrometer" for c in ("amplitude_m", "amplitude_sigma_m", "phase_rad",
                                     "velocity_amplitude_m_s", "signal_level", "overrange")}}
    synthetic: ClassVar[str | None] = "labrig.fit.synthetic:amplitude_sweep_points"
    model_curves: ClassVar[ModelCurves | None] = ModelCurves(
        "amplitude_frequency", tables="labrig.physics.summary:foot_amplitude_tables",
        draw="labrig.report.model_curves:draw_foot_amplitude")
    adaptive: ClassVar[AdaptiveSpec | None] = AdaptiveSpec(
        setting="frequency_hz", target="frequency_hz", allowed="frequencies_hz",
        change_cost="adaptive_frequency_change_s", max_points=30, observable="amplitude")
    params: ClassVar[tuple[Param, ...]] = (
        *_drive.frequency_sweep(500.0, 5000.0, 30),
        Param("spacing", "log", "", "frequency steps", choices=("log", "linear")),
        _drive.VPP, _drive.OFFSET, _drive.PHASE,
        Param("cycles", 40, "", "drive cycles per vibrometer record", 2, 100000, kind=int),
        Param("points", 16000, "", "samples per vibrometer record", 100, 2_000_000, kind=int),
        Param("settle_cycles", 100, "", "drive cycles to wait before recording", 0, 1_000_000,
              kind=int),
        Param("settle_min_s", 0.15, "s", "shortest wait before recording (the switch-on transient "
              "of the ~750 Hz mode, time constant 1/(zeta w) ~ 11 ms, must have died out)",
              0.0, 60.0),
        Param("velocity_range_mm_s_per_v", 1.0, "mm/s/V", "vibrometer decoder range", 0.001, 10000.0),
    )
    columns: ClassVar[dict[str, str]] = {
        "frequency_hz": "Hz", "amplitude_m": "m", "amplitude_sigma_m": "m", "phase_rad": "rad",
        "velocity_amplitude_m_s": "m/s", "signal_level": "1", "overrange": "1",
        "vpp_v": "V", "offset_v": "V", "preload_n": "N",
    }
    trace_channels: ClassVar[dict[str, str] | None] = {"velocity_m_s": "m/s"}

    def setup(self, bench: ProtocolBench) -> None:
        self.preload_read_n, _ = mean_force(bench, 10)
        self.scale_v_per_div = 0.01  # scope channel scale; grows when a record clips

    def record(self, bench: ProtocolBench, f: float) -> VibrometerRecord:
        """One vibrometer record at ``f`` (Hz); a record that clips on the scope or over-ranges
        the decoder is taken again with twice the scope scale (up to 2.5 V/div, the decoder's
        +-10 V on 8 divisions), so the lock-in never sees a clipped sine."""
        vib = bench.vibrometer
        while True:
            vib.configure(self.velocity_range_mm_s_per_v, self.cycles / f, self.points,
                          channel_scale_v_per_div=self.scale_v_per_div)
            trace = vib.measure(f)
            if not (trace.scope_clipped or trace.overrange) or self.scale_v_per_div >= 2.5:
                return trace
            self.scale_v_per_div = min(self.scale_v_per_div * 2, 2.5)

    def measure(self, bench: ProtocolBench, step: Mapping[str, float]) -> Point:
        f = step["frequency_hz"]
        bench.drive.apply(f, self.vpp_v, self.offset_v, self.phase_deg)
        bench.clock.wait(max(self.settle_cycles / f, self.settle_min_s))
        tr = self.record(bench, f)
        bench.drive.off()
        sigma_v = lockin_sigma_m_s(tr.t_s, tr.velocity_m_s, f)
        values = {"frequency_hz": f, "amplitude_m": tr.amplitude_m,
                  "amplitude_sigma_m": sigma_v / (2 * np.pi * f),
                  "phase_rad": tr.phase_rad if tr.phase_reference == "drive" else float("nan"),
                  "velocity_amplitude_m_s": tr.velocity_amplitude_m_s,
                  "signal_level": float(tr.signal_level), "overrange": float(tr.overrange),
                  "vpp_v": self.vpp_v, "offset_v": self.offset_v, "preload_n": self.preload_read_n}
        dt = float(tr.t_s[1] - tr.t_s[0]) if tr.t_s.size > 1 else None
        return Point(values, {"velocity_m_s": tr.velocity_m_s}, trace_dt_s=dt,
                     trace_t0_s=float(tr.t_s[0]) if tr.t_s.size else 0.0)

    def summarize(self, points: pd.DataFrame) -> dict[str, float]:
        a = points["amplitude_m"].to_numpy()
        f = points["frequency_hz"].to_numpy()
        band = (f >= 2200) & (f <= 3500)
        out: dict[str, float] = {"peak_frequency_hz": float(f[np.argmax(a)])}
        if band.sum() >= 2:
            out["band_change_percent"] = float((a[band].max() - a[band].min())
                                               / a[band].mean() * 100)
        return out


#: harmonics of the drive fitted out of a record that does not span whole drive cycles
NOISE_HARMONICS = 20


def lockin_sigma_m_s(t_s: np.ndarray, velocity_m_s: np.ndarray, frequency_hz: float) -> float:
    """Standard error (m/s) of the drive-frequency sine amplitude fitted to a record: the noise
    left once the mean and the drive's harmonics are taken out, times ``sqrt(2/n)``. The
    harmonics a foot in partial contact makes are signal, not noise: over whole drive cycles
    they do not disturb the fundamental's fit, so they do not count in its error. Over whole
    cycles every harmonic is an FFT bin of its own (all of them are removed); otherwise the
    first :data:`NOISE_HARMONICS` are fitted out."""
    n = int(velocity_m_s.size)
    if n < 4:
        return float("nan")
    dt = float(t_s[1] - t_s[0])
    cycles = frequency_hz * n * dt
    whole = round(cycles)
    if whole >= 1 and abs(cycles - whole) <= 1e-6 * cycles:
        spectrum = np.fft.rfft(velocity_m_s)
        spectrum[::whole] = 0.0          # the mean and every harmonic of the drive
        resid = np.fft.irfft(spectrum, n)
        removed = 2 * ((spectrum.size - 1) // whole) + 1
    else:
        k_max = max(1, min(NOISE_HARMONICS, int(0.5 / (dt * frequency_hz)) - 1))
        phase = 2 * np.pi * frequency_hz * (t_s - t_s[0])
        columns = [np.ones(n)]
        for k in range(1, k_max + 1):
            columns += [np.sin(k * phase), np.cos(k * phase)]
        design = np.column_stack(columns)
        coef, *_ = np.linalg.lstsq(design, velocity_m_s, rcond=None)
        resid = velocity_m_s - design @ coef
        removed = design.shape[1]
    dof = max(n - removed, 1)
    return float(np.sqrt(np.sum(resid ** 2) / dof) * np.sqrt(2.0 / n))
