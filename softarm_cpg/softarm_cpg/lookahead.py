"""The CPG's command ahead of the clock, as points over a short horizon (``cpg/trajectory``).

The CPG is a deterministic function of its state, its parameters and the clock, so what it will
command over the next ``horizon`` is known now. :class:`Lookahead` runs a copy of the node's
network ahead (the lead) on a grid of the control period and hands out the points not published
yet; a consumer then needs no round trip per control step. A change of parameters is a cut: the
lead restarts from the node's own network at the change, and the consumer replaces every point at
or after the cut's first one. Times are integer nanoseconds of the node clock.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from .network import CPGNetwork


@dataclass(frozen=True)
class Points:
    """Command points: stamps (m,) ns, positions and velocities (m, n) in m and m/s."""

    stamps_ns: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray


class Lookahead:
    def __init__(self, period_ns: int, horizon_ns: int) -> None:
        if period_ns <= 0 or horizon_ns <= 0:
            raise ValueError(f"period and horizon must be positive, got {period_ns} ns and {horizon_ns} ns")
        self.period_ns, self.horizon_ns = int(period_ns), int(horizon_ns)
        self._lead: CPGNetwork | None = None
        self._end_ns: int | None = None

    @property
    def end_ns(self) -> int | None:
        """Stamp of the last point handed out (None before the first, or after :meth:`clear`)."""
        return self._end_ns

    def clear(self) -> None:
        self._lead = self._end_ns = None

    def restart(self, network: CPGNetwork, t_ns: int) -> Points:
        """A cut: the lead restarts from a copy of ``network`` (whose state is the one at t) and the
        points run from t itself to t + horizon."""
        self._lead = copy.deepcopy(network)
        x, dx = self._lead.outputs()
        self._end_ns = int(t_ns)
        rest = self._advance(int(t_ns) + self.horizon_ns)
        return Points(
            np.concatenate([[t_ns], rest.stamps_ns]).astype(np.int64),
            np.vstack([x, rest.positions]),
            np.vstack([dx, rest.velocities]),
        )

    def extend(self, now_ns: int) -> Points | None:
        """The points after the last one up to now + horizon, once at most half the horizon is
        left ahead of ``now`` (None otherwise: one message per half horizon, not per tick).
        The lead must be running (:meth:`restart`) and not behind ``now``."""
        if self._lead is None or self._end_ns is None or self._end_ns < now_ns:
            raise RuntimeError("Lookahead.extend needs a lead at or ahead of now: restart it first")
        if 2 * (self._end_ns - now_ns) > self.horizon_ns:
            return None
        pts = self._advance(now_ns + self.horizon_ns)
        return pts if pts.stamps_ns.size else None

    def _advance(self, until_ns: int) -> Points:
        """Integrate the lead one period at a time while the next grid point is <= until."""
        assert self._lead is not None and self._end_ns is not None
        count = max(0, (until_ns - self._end_ns) // self.period_ns)
        n = self._lead.n
        stamps = self._end_ns + self.period_ns * np.arange(1, count + 1, dtype=np.int64)
        x, dx = np.empty((count, n)), np.empty((count, n))
        dt = self.period_ns * 1e-9
        for k in range(count):
            x[k], dx[k] = self._lead.step(dt)
        if count:
            self._end_ns = int(stamps[-1])
        return Points(stamps, x, dx)
