"""The stream of stamped tendon commands, as a continuous signal an arm (simulated or motors) follows.

Each ``cpg/command`` carries x(s) and dx/dt(s) at its stamp s; a ``cpg/trajectory`` carries
several such points ahead of the clock and replaces every point at or after its first one.
Between two commands the signal is the cubic Hermite interpolant of both ends (positions and
velocities), so the arm sees the CPG's smooth output whatever the spacing of the commands: the error is about
A·ω⁴·Δ⁴/384 for a sinusoid of amplitude A sampled every Δ (5e-7 m for 2 cm at 1 Hz and Δ = 50 ms),
where holding each command would be off by up to A·ω·Δ. Past the newest command the signal
holds its position (a motor holds its last goal).
"""

from __future__ import annotations

from collections import deque

import numpy as np


class CommandTrack:
    def __init__(self) -> None:
        self._points: deque[tuple[float, np.ndarray, np.ndarray]] = deque()

    def clear(self) -> None:
        self._points.clear()

    @property
    def latest_stamp(self) -> float | None:
        return self._points[-1][0] if self._points else None

    def add(self, stamp: float, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Append a command; stamps must increase (ValueError otherwise, nothing changed).
        Without a velocity, the secant from the previous command stands in for it."""
        x = np.asarray(position, dtype=float)
        if self._points:
            s_prev, x_prev, _ = self._points[-1]
            if stamp <= s_prev:
                raise ValueError(f"command stamp {stamp:.6f} s is not after the previous {s_prev:.6f} s")
            if velocity is None:
                velocity = (x - x_prev) / (stamp - s_prev)
        v = np.zeros_like(x) if velocity is None else np.asarray(velocity, dtype=float)
        self._points.append((stamp, x, v))

    def replace_from(self, stamps: np.ndarray, positions: np.ndarray, velocities: np.ndarray | None) -> None:
        """A horizon of points (stamps increasing, checked by the caller): every point at or
        after ``stamps[0]`` is dropped, then these are appended. Without velocities, secants."""
        pts = self._points
        while pts and pts[-1][0] >= stamps[0]:
            pts.pop()
        for k, stamp in enumerate(stamps):
            self.add(float(stamp), positions[k], None if velocities is None else velocities[k])

    def at(self, t: float) -> np.ndarray | None:
        """The command signal at time t, or None before any command. Evaluation times must not
        decrease between calls: older commands are dropped as they stop mattering."""
        pts = self._points
        if not pts:
            return None
        while len(pts) > 1 and pts[1][0] <= t:
            pts.popleft()
        s0, x0, v0 = pts[0]
        if t <= s0 or len(pts) == 1:
            return x0.copy()
        s1, x1, v1 = pts[1]
        h = s1 - s0
        u = (t - s0) / h
        h00 = (1.0 + 2.0 * u) * (1.0 - u) ** 2
        h10 = u * (1.0 - u) ** 2
        h01 = u * u * (3.0 - 2.0 * u)
        h11 = u * u * (u - 1.0)
        x: np.ndarray = h00 * x0 + h10 * h * v0 + h01 * x1 + h11 * h * v1
        return x
