"""The simulated world every emulator shares: one motor, the bench clock, the manual setup.

Emulators write the generator's outputs here and read the mover position, the foot motion and
the load-cell force; the world turns generator outputs into stack voltages through the HV
amplifier model (:mod:`labrig.physics.amplifier`) and integrates the motor
(:func:`labrig.physics.simulate.advance`) lazily, up to the clock's time, whenever something is
read or changed. Physics time never runs ahead of the clock except by an acquisition, which
moves a virtual clock along with it.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from labrig.physics import simulate
from labrig.physics.amplifier import AmplifierSpec, amplifier_output
from labrig.physics.kinematics import StackDrive
from labrig.physics.params import MotorParams
from labrig.clock import Clock
from labrig.sim.interface import Acquisition, GeneratorOutput

__all__ = ["SimWorld", "Acquisition", "GeneratorOutput", "IDLE_SETTLE_S"]

#: with the drive off, physics is integrated this long (s) for transients to die, then frozen
IDLE_SETTLE_S = 0.05


class SimWorld:
    """One simulated motor on one bench, shared by every emulator.

    ``preload_n`` (mean contact force, N) and ``load_n`` (force opposing +x on the mover, N) are
    the true values the (simulated) operator set; ``load_cell_site`` says which of them the load
    cell sits in: ``"preload"`` or ``"load"``.
    """

    def __init__(self, motor: MotorParams, amplifier: AmplifierSpec, clock: Clock, *,
                 seed: int = 0, preload_n: float = 4.0, steps_per_cycle: int = 400) -> None:
        self.motor = motor
        self.amplifier = amplifier
        self.clock = clock
        self.rng = np.random.default_rng(seed)
        self.steps_per_cycle = steps_per_cycle
        self.preload_n = float(preload_n)
        self.load_n = 0.0
        self.load_cell_site = "preload"
        self.outputs = {1: GeneratorOutput(), 2: GeneratorOutput()}
        self._t = clock.now_s()
        self._phase_ref_s = 0.0
        self._burst: tuple[float, float] | None = None  # (start_s, end_s) of a triggered burst
        self._idle_s = math.inf  # time the drive has been off
        self._drive = self._compute_drive()
        self._state = simulate.initial_state(motor, self._drive, self.preload_n, 0.0,
                                             mover_velocity_m_s=0.0, t_s=self._t)

    # -- the emulators' side ---------------------------------------------------------------
    def now_s(self) -> float:
        """Bench-clock time (s)."""
        return self.clock.now_s()

    def set_generator_output(self, channel: int, out: object) -> None:
        """A generator channel's output changed (any object with GeneratorOutput's fields)."""
        if channel not in self.outputs:
            raise ValueError(f"generator channel {channel!r} is not one of {list(self.outputs)}")
        self._sync()
        new = GeneratorOutput.from_object(out)
        if new.burst_enabled and not self.outputs[channel].burst_enabled:
            self._burst = None
        self.outputs[channel] = new
        self._drive_changed()

    def phase_sync(self) -> None:
        """``PHAS:SYNC``: both channels' phases count from now."""
        self._sync()
        self._phase_ref_s = self._t
        self._drive_changed()

    def trigger_burst(self) -> None:
        """``*TRG``: channels in burst mode emit their ``burst_cycles`` cycles from now."""
        self._sync()
        f = self._frequency_hz()
        cycles = max((o.burst_cycles for o in self.outputs.values() if o.on and o.burst_enabled),
                     default=0)
        if cycles:
            self._burst = (self._t, self._t + cycles / f)
            self._phase_ref_s = self._t
            self._drive_changed()

    def mover_position_m(self) -> float:
        """Mover position now (m)."""
        self._sync()
        return float(self._state.mover_x_m[0])

    def mover_velocity_m_s(self) -> float:
        """Mover velocity now (m/s)."""
        self._sync()
        return float(self._state.mover_v_m_s[0])

    def load_cell_force_n(self) -> float:
        """True force on the load cell now (N, compression positive)."""
        return self.preload_n if self.load_cell_site == "preload" else self.load_n

    def acquire(self, dt_s: float, n: int) -> Acquisition:
        """Record ``n`` samples ``dt_s`` apart from now; moves physics (and a virtual clock) to
        the end of the window."""
        if not (dt_s > 0 and n >= 1):
            raise ValueError(f"acquisition dt_s = {dt_s!r} s and n = {n!r} must be > 0")
        self._sync()
        t0, t_end = self._t, self._t + dt_s * n
        times = t0 + dt_s * np.arange(n)
        stack_v = np.zeros((2, n))
        generator_v = np.zeros((2, n))
        pieces = []
        for seg_end in self._segment_ends(t_end):
            drive = self._drive
            spc = self.steps_per_cycle
            # the drive signals over this segment (the drive is constant within one)
            seg = (times >= self._t) & ((times < seg_end) | (seg_end >= t_end))
            stack_v[:, seg] = drive.voltages_v(times[seg])
            generator_v[:, seg] = self._generator_output_v(times[seg])
            self._state, tr = simulate.advance(self.motor, drive, self._state, seg_end - self._t,
                                               preload_n=self.preload_n, load_n=self.load_n,
                                               record_stride=1, steps_per_cycle=spc)
            assert tr is not None  # record_stride=1 records a trace
            pieces.append(tr)
            self._t = seg_end
            self._after_segment()
        trace_t = np.concatenate([p.t_s for p in pieces])

        def series(name: str) -> np.ndarray:
            # samples are taken after each simulator step (<= 1 us apart): interpolate onto the
            # acquisition's times (the first one, at t0, takes the first step's value)
            return np.interp(times, trace_t, np.concatenate([getattr(p, name)[0] for p in pieces]))

        acq = Acquisition(
            t_s=times,
            foot_displacement_m=series("tip_y_m"),
            foot_velocity_m_s=series("foot_velocity_m_s"),
            tip_x_m=series("tip_x_m"),
            normal_force_n=series("normal_force_n"),
            mover_x_m=series("mover_x_m"),
            frequency_hz=self._frequency_hz() if self._drive_on() else 0.0,
            stack_voltage_v=stack_v,
            generator_output_v=generator_v,
        )
        self.clock.advance_to(t_end)
        return acq

    # -- the operator's side -----------------------------------------------------------------
    def set_preload(self, preload_n: float) -> None:
        """The preload screw now holds ``preload_n`` (N); the load cell sits under the stator."""
        if not preload_n > 0:
            raise ValueError(f"preload = {preload_n!r} N is outside the allowed range (0, inf) N")
        self._sync()
        self.preload_n = float(preload_n)
        self.load_cell_site = "preload"

    def set_load(self, load_n: float) -> None:
        """Weights hanging from the mover pull ``load_n`` (N, >= 0) against +x motion; the load
        cell sits in the string."""
        if not load_n >= 0:
            raise ValueError(f"load = {load_n!r} N is outside the allowed range [0, inf) N")
        self._sync()
        self.load_n = float(load_n)
        self.load_cell_site = "load"

    # -- stack drive ---------------------------------------------------------------------------
    @property
    def stack_drive(self) -> StackDrive:
        """The stack voltages the amplifier makes of the generator outputs right now."""
        return self._drive

    def _frequency_hz(self) -> float:
        on = [o for o in self.outputs.values() if o.on]
        return (on[0] if on else self.outputs[1]).frequency_hz

    def _channel_active(self, out: GeneratorOutput) -> bool:
        if not out.on or out.function.upper() not in ("SIN", "SINUSOID"):
            return False
        if out.burst_enabled:
            return self._burst is not None and self._burst[0] <= self._t < self._burst[1]
        return True

    def _generator_output_v(self, t_s: np.ndarray) -> np.ndarray:
        """Both generator channels' BNC outputs (V, shape ``(2, len(t_s))``) at times ``t_s``
        (s), in the current state: a sine counted from the phase reference while the channel
        emits, its offset while a burst channel waits, 0 V with the output off."""
        f = self._frequency_hz()
        out_v = np.zeros((2, len(t_s)))
        for i, ch in enumerate((1, 2)):
            out = self.outputs[ch]
            if not out.on:
                continue
            out_v[i] = out.offset_v
            if self._channel_active(out):
                out_v[i] += out.amplitude_vpp / 2 * np.sin(
                    2 * math.pi * f * (t_s - self._phase_ref_s) + math.radians(out.phase_deg))
        return out_v

    def _compute_drive(self) -> StackDrive:
        f = self._frequency_hz()
        parts = []
        for ch in (1, 2):
            out = self.outputs[ch]
            if not out.on:
                parts.append((0.0, 0.0, 0.0))
                continue
            active = self._channel_active(out)
            amp = amplifier_output(self.amplifier, out.amplitude_vpp / 2 if active else 0.0,
                                   out.offset_v, f)
            phase = (out.phase_deg - math.degrees(amp.phase_lag_rad)
                     - 360.0 * f * self._phase_ref_s) % 360.0
            parts.append((amp.amplitude_v, amp.offset_v, phase))
        (a1, o1, p1), (a2, o2, p2) = parts
        return StackDrive(f, a1, a2, o1, o2, p1, p2)

    def _drive_on(self) -> bool:
        return self._drive.amplitude1_v > 0 or self._drive.amplitude2_v > 0

    def _drive_changed(self) -> None:
        was_on = self._drive_on()
        self._drive = self._compute_drive()
        if self._drive_on():
            self._idle_s = math.inf
        elif was_on or self._idle_s == math.inf:
            self._idle_s = 0.0

    def _segment_ends(self, target_s: float) -> list[float]:
        ends = []
        if self._burst is not None and self._t < self._burst[1] < target_s:
            ends.append(self._burst[1])
        ends.append(target_s)
        return ends

    def _after_segment(self) -> None:
        if self._burst is not None and self._t >= self._burst[1] - 1e-12:
            self._burst = None
            self._drive_changed()

    def sync(self) -> None:
        """Integrate the physics up to the clock's time (a served clock's ``WAIT`` calls it, so
        the wait's cost is paid before the reply, not by the next instrument read)."""
        self._sync()

    def catch_up(self, max_s: float) -> None:
        """Integrate at most ``max_s`` (s) of the way from physics time towards the clock's time
        (a served world's ticker calls it, so a read never waits for a long stretch)."""
        if not max_s > 0:
            raise ValueError(f"max_s = {max_s!r} s must be > 0")
        self._sync(min(self.clock.now_s(), self._t + max_s))

    def _sync(self, target_s: float | None = None) -> None:
        """Integrate the motor from physics time up to ``target_s`` (default: the clock's
        time)."""
        target = self.clock.now_s() if target_s is None else target_s
        for seg_end in self._segment_ends(target):
            if seg_end <= self._t:
                continue
            duration = seg_end - self._t
            if not self._drive_on():
                remaining = IDLE_SETTLE_S - self._idle_s
                run = min(duration, max(remaining, 0.0))
                if run > 0:
                    self._state, _ = simulate.advance(self.motor, self._drive, self._state, run,
                                                      preload_n=self.preload_n, load_n=self.load_n,
                                                      steps_per_cycle=self.steps_per_cycle)
                self._idle_s += duration
                if self._idle_s >= IDLE_SETTLE_S:  # settled: freeze, at rest
                    s = self._state
                    zero = np.zeros_like(s.mover_v_m_s)
                    self._state = replace(s, t_s=seg_end, y1=zero.copy(), y2=zero.copy(),
                                          v1=zero.copy(), v2=zero.copy(),
                                          mover_v_m_s=zero.copy())
                else:
                    self._state = replace(self._state, t_s=seg_end)
            else:
                self._state, _ = simulate.advance(self.motor, self._drive, self._state, duration,
                                                  preload_n=self.preload_n, load_n=self.load_n,
                                                  steps_per_cycle=self.steps_per_cycle)
            self._t = seg_end
            self._after_segment()
