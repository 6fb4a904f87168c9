"""Coordinates a least-squares solver moves in over a CPG action box, each in [0, 1] (bounded,
held at the bound) or periodic (wrapped mod 1).

* :class:`UnitCoordinates`: the unit box itself, a phase whose range is the whole circle periodic.
* :class:`CartesianCoordinates`, for a drawing box (every amplitude from 0, every phase on the whole
  circle): each (amplitude, phase) pair as the point A·(cos φ, sin φ) of the square [−A_max, A_max]²
  (the radius clipped to A_max). In polar form a zero amplitude is a trap: the phase has no
  gradient there and the amplitude's gradient points the wrong way for most phases, so least
  squares stalls at A = 0 whenever a harmonic has to grow from nothing.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from .spaces import TWO_PI, ActionSpace


class Coordinates(Protocol):
    """Solver coordinates v (..., size) of an action box."""

    size: int
    bounded: np.ndarray  # True: held in [0, 1]; False: periodic, wrapped mod 1

    def to_action(self, v: np.ndarray) -> np.ndarray: ...
    def from_action(self, action: np.ndarray) -> np.ndarray: ...


def wrap_unit(unit: np.ndarray, periodic: np.ndarray) -> np.ndarray:
    """Unit actions with periodic components wrapped into [0, 1) and the others clipped to [0, 1]."""
    u = np.clip(unit, 0.0, 1.0)
    u[..., periodic] = np.mod(unit[..., periodic], 1.0)
    return u


class UnitCoordinates:
    """The unit box of ``space``; whole-circle phases wrap."""

    def __init__(self, space: ActionSpace) -> None:
        self.space, self.size = space, space.size
        self.bounded = ~space.periodic

    def to_action(self, v: np.ndarray) -> np.ndarray:
        return self.space.from_unit(wrap_unit(np.asarray(v, dtype=float), ~self.bounded))

    def from_action(self, action: np.ndarray) -> np.ndarray:
        return wrap_unit(self.space.to_unit(action), ~self.bounded)


class CartesianCoordinates:
    """Each (amplitude, phase) pair of a drawing box as a point of a square; oscillator 1's
    fundamental amplitude (it has no phase) as itself."""

    def __init__(self, space: ActionSpace) -> None:
        if not is_drawing_box(space):
            raise ValueError("Cartesian coordinates need every amplitude from 0 and every phase on the whole circle")
        layout = space.layout
        self.space, self.size = space, space.size
        self.bounded = np.ones(space.size, dtype=bool)
        self._high = np.asarray(space.high)
        self._single = layout.amplitudes(1).start  # A1: no phase of its own
        amps, phases = [], []
        for k in range(1, layout.harmonics + 1):
            a, p = range(*layout.amplitudes(k).indices(space.size)), range(*layout.phases(k).indices(space.size))
            amps += list(a)[1:] if k == 1 else list(a)
            phases += list(p)
        self._amp, self._phase = np.array(amps, dtype=int), np.array(phases, dtype=int)

    def to_action(self, v: np.ndarray) -> np.ndarray:
        v = np.clip(np.asarray(v, dtype=float), 0.0, 1.0)
        a = np.empty(v.shape)
        a[..., self._single] = v[..., 0] * self._high[self._single]
        hi = self._high[self._amp]
        p, q = (2.0 * v[..., 1::2] - 1.0) * hi, (2.0 * v[..., 2::2] - 1.0) * hi
        a[..., self._amp] = np.minimum(np.hypot(p, q), hi)
        a[..., self._phase] = np.arctan2(q, p)
        return a

    def from_action(self, action: np.ndarray) -> np.ndarray:
        a = np.asarray(action, dtype=float)
        v = np.empty(a.shape)
        v[..., 0] = a[..., self._single] / self._high[self._single]
        hi, amp, phase = self._high[self._amp], a[..., self._amp], a[..., self._phase]
        v[..., 1::2] = 0.5 * (amp * np.cos(phase) / hi + 1.0)
        v[..., 2::2] = 0.5 * (amp * np.sin(phase) / hi + 1.0)
        return v


def is_drawing_box(space: ActionSpace) -> bool:
    """Every amplitude from 0 and every phase on the whole circle (ActionSpace.for_drawing's box)."""
    amplitude = space.layout.amplitude_mask
    low, span = np.asarray(space.low), np.asarray(space.high) - np.asarray(space.low)
    return bool(np.all(low[amplitude] == 0.0) and np.all(span[~amplitude] >= TWO_PI - 1e-9))


def coordinates_for(space: ActionSpace) -> Coordinates:
    """Cartesian coordinates for a drawing box, the unit box otherwise."""
    return CartesianCoordinates(space) if is_drawing_box(space) else UnitCoordinates(space)
