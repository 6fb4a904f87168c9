"""Motor ticks <-> tendon shortening (metres): spool radius, zero offsets, winding direction, limits."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

# Defaults shared by motor_node's parameters and the emulated rig, so both map ticks the same way.
DEFAULT_TICKS_PER_REV = 4096
DEFAULT_SPOOL_RADIUS = 0.01  # m (the rig's spool is not documented: set it for your rig)
DEFAULT_ZERO_OFFSETS = (0, 0, 0)  # ticks at zero shortening
DEFAULT_DIRECTIONS = (1, 1, 1)  # +1: increasing ticks shorten the tendon
DEFAULT_MIN_POSITION = (0.0, 0.0, 0.0)  # m
DEFAULT_MAX_POSITION = (0.04, 0.04, 0.04)  # m


@dataclass(frozen=True)
class TendonMap:
    ticks_per_rev: int = DEFAULT_TICKS_PER_REV
    spool_radius: float = DEFAULT_SPOOL_RADIUS
    zero_offsets: Sequence[int] = DEFAULT_ZERO_OFFSETS
    directions: Sequence[int] = DEFAULT_DIRECTIONS
    min_position: Sequence[float] = DEFAULT_MIN_POSITION
    max_position: Sequence[float] = DEFAULT_MAX_POSITION
    _zero: np.ndarray = field(init=False, repr=False, compare=False)
    _dir: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = len(self.zero_offsets)
        if self.ticks_per_rev <= 0:
            raise ValueError(f"ticks_per_revolution must be positive, got {self.ticks_per_rev}")
        if not (self.spool_radius > 0 and math.isfinite(self.spool_radius)):
            raise ValueError(f"spool_radius must be positive, got {self.spool_radius}")
        for name in ("directions", "min_position", "max_position"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} needs {n} values (one per motor), got {len(getattr(self, name))}")
        if any(d not in (1, -1) for d in self.directions):
            raise ValueError(f"directions must be +1 or -1, got {list(self.directions)}")
        if any(not lo <= hi for lo, hi in zip(self.min_position, self.max_position, strict=True)):
            raise ValueError("min_position must not exceed max_position")
        object.__setattr__(self, "_zero", np.asarray(self.zero_offsets, dtype=float))
        object.__setattr__(self, "_dir", np.asarray(self.directions, dtype=float))

    @classmethod
    def default(cls, n: int) -> TendonMap:
        """The default map of n motors (motor_node's defaults for 3N motors)."""
        return cls(
            zero_offsets=(DEFAULT_ZERO_OFFSETS[0],) * n,
            directions=(DEFAULT_DIRECTIONS[0],) * n,
            min_position=(DEFAULT_MIN_POSITION[0],) * n,
            max_position=(DEFAULT_MAX_POSITION[0],) * n,
        )

    @property
    def metres_per_tick(self) -> float:
        return 2.0 * math.pi * self.spool_radius / self.ticks_per_rev

    def to_metres(self, ticks: Sequence[float] | np.ndarray) -> np.ndarray:
        return self._dir * (np.asarray(ticks, dtype=float) - self._zero) * self.metres_per_tick

    def to_ticks(self, metres: Sequence[float] | np.ndarray) -> np.ndarray:
        """Metres -> nearest integer ticks (no clamping: call clamp() first)."""
        return np.rint(self._zero + self._dir * np.asarray(metres, dtype=float) / self.metres_per_tick).astype(np.int64)

    def clamp(self, metres: Sequence[float] | np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(metres, dtype=float), self.min_position, self.max_position)
