"""Streaming simulated arm: tendon commands in, measured tendons and tracker samples out."""

from __future__ import annotations

from collections import deque

import numpy as np

from softarm_core.layout import ArmLayout, ModuleGeometry, as_layout
from softarm_core.plant import TrackerSample

from .calibration import ArmCalibration
from .fidelity import KINEMATIC, Fidelity, TrackerNoise
from .pcc import tip_pose


class SimulatedArm:
    """A PCC arm (one or more modules) behind first-order actuators, seen through a noisy,
    delayed tracker.

    Call :meth:`advance` with each new tendon command; it integrates the actuator lag exactly
    (piecewise-constant command), takes tracker samples at the tracker rate and releases each
    one ``latency_s`` after it was taken.

    ``calibration`` (softarm_sim.calibration.ArmCalibration) makes the arm differ from its
    command: :attr:`tendons` stay the lagged motor positions, the arm bends under
    gain·tendons + offset, and samples are in the tracker's frame (noise added there).
    """

    def __init__(
        self,
        arm: ArmLayout | ModuleGeometry | None = None,
        fidelity: Fidelity = KINEMATIC,
        rng: np.random.Generator | None = None,
        calibration: ArmCalibration | None = None,
    ) -> None:
        self.layout = as_layout(arm or ModuleGeometry())
        if calibration is not None:
            calibration.check_layout(self.layout)
            if calibration.is_identity and not calibration.moves_tracker:
                calibration = None  # the nominal arm: skip the identity arithmetic
        self.calibration = calibration
        self.fidelity = fidelity
        self.noise = TrackerNoise(fidelity, rng or np.random.default_rng())
        self.tendons = np.zeros(self.layout.n_tendons)
        self.time: float | None = None
        self._next_sample: float | None = None
        self._last_sample_time: float | None = None
        self._pending: deque[TrackerSample] = deque()

    def reset(self, tendons: np.ndarray | None = None) -> None:
        n = self.layout.n_tendons
        self.tendons = np.zeros(n) if tendons is None else np.asarray(tendons, dtype=float).copy()
        self.time = None
        self._next_sample = None
        self._last_sample_time = None
        self._pending.clear()

    def advance(self, t: float, command: np.ndarray) -> list[TrackerSample]:
        """Move to time t under ``command`` (held since the last call); return due samples."""
        command = np.asarray(command, dtype=float)
        n = self.layout.n_tendons
        if command.shape != (n,) or not np.all(np.isfinite(command)):
            raise ValueError(f"tendon command must be {n} finite numbers, got {command!r}")
        if self.time is None:
            self.time = t
            self._next_sample = t
            if self.fidelity.actuator_lag_s == 0.0:
                self.tendons = command.copy()
        if t < self.time:
            raise ValueError(f"time went backwards: {t} < {self.time}")
        period = 1.0 / self.fidelity.tracker_rate_hz if self.fidelity.tracker_rate_hz > 0 else None
        # Tracker samples that fall inside (time, t] see the actuators part-way through the step.
        start, start_tendons = self.time, self.tendons
        while period is not None and self._next_sample <= t:
            ts = self._next_sample
            self._take_sample(ts, self._lagged(start_tendons, command, ts - start))
            self._next_sample = ts + period
        self.tendons = self._lagged(start_tendons, command, t - start)
        self.time = t
        if period is None:
            self._take_sample(t, self.tendons)
        released = []
        while self._pending and self._pending[0].stamp <= t + 1e-12:
            released.append(self._pending.popleft())
        return released

    def _lagged(self, start: np.ndarray, command: np.ndarray, dt: float) -> np.ndarray:
        tau = self.fidelity.actuator_lag_s
        if tau == 0.0:
            return command.copy()
        return command + (start - command) * np.exp(-dt / tau)

    def _take_sample(self, t: float, tendons: np.ndarray) -> None:
        if self.calibration is None:
            position, orientation = tip_pose(tendons, self.layout)
        else:
            position, orientation = self.calibration.tip_pose(tendons, self.layout)
        dt = 0.0 if self._last_sample_time is None else t - self._last_sample_time
        self._last_sample_time = t
        noisy = self.noise.apply(position, dt)
        self._pending.append(TrackerSample(t + self.fidelity.latency_s, noisy, orientation))
