"""Equally spaced Gaussian radial basis functions over the normalised state box (docs/DESIGN.md §8).

The grid is the tensor product of one row of Gaussians per dimension. Each row is normalised
to sum to one, so the product is a normalised RBF network (a partition of unity): a linear
readout then interpolates smoothly between centres instead of sagging to zero between them.
Periodic (phase) dimensions use circular distance and centres spaced around the circle.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.linalg.blas import dgemm

from .spaces import StateSpace


@dataclass(frozen=True)
class RBFEncoder:
    space: StateSpace
    centers: int = 5
    width: float = 0.8  # Gaussian σ in units of the centre spacing

    def __post_init__(self) -> None:
        if not isinstance(self.centers, (int, np.integer)) or self.centers < 2:
            raise ValueError(f"RBF centres per dimension must be an integer >= 2, got {self.centers!r}")
        if not (np.isfinite(self.width) and self.width > 0.0):
            raise ValueError(f"RBF width must be > 0 (in centre spacings), got {self.width!r}")

    @property
    def size(self) -> int:
        return int(self.centers) ** 5

    @cached_property
    def _grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | slice, tuple[bool, ...]]:
        """Centres (5, n) and σ (5, 1) in unit coordinates, the periodic rows, and per dimension
        whether it is periodic: the whole grid at once, so one encoding is a handful of array ops."""
        n = int(self.centers)
        periodic = tuple(bool(p) for p in self.space.periodic)
        centres = np.array([np.arange(n) / n if p else np.linspace(0.0, 1.0, n) for p in periodic])
        sigma = np.array([[self.width / n if p else self.width / (n - 1)] for p in periodic])
        rows = np.flatnonzero(periodic)
        # Only phases (dims 4, 5) can be periodic: a slice, so the circular wrap works in place.
        if len(rows) and np.array_equal(rows, np.arange(rows[0], rows[-1] + 1)):
            rows = slice(int(rows[0]), int(rows[-1]) + 1)  # type: ignore[assignment]  # index rows or slice
        return centres, sigma, rows, periodic

    @cached_property
    def _exponent_scale(self) -> np.ndarray:
        """−1/(2σ²) per dimension, repeated along each row (5, n): the Gaussian is exp(d²·scale).
        Full rows, not a (5, 1) column: one state's rows then multiply without broadcasting."""
        return np.repeat(-0.5 / np.square(self._grid[1]), int(self.centers), axis=1)

    def _rows(self, unit: np.ndarray) -> np.ndarray:
        """Normalised Gaussian rows (..., 5, n) for unit coordinates (..., 5) whose linear
        dimensions are already clipped to [0, 1]."""
        centres, _, periodic_rows, _ = self._grid
        d = unit[..., :, None] - centres
        if isinstance(periodic_rows, slice):  # circular distance on the periodic rows
            # u and the centres lie in [0, 1), so d − round(d) is the distance (its sign, ±0.5
            # included, does not matter once squared); exact for |d| < 1.
            wrap = d[..., periodic_rows, :]
            wrap -= np.rint(wrap)
        elif len(periodic_rows):
            d[..., periodic_rows, :] -= np.rint(d[..., periodic_rows, :])
        np.square(d, out=d)
        d *= self._exponent_scale
        g = np.exp(d, out=d)
        g /= np.add.reduce(g, axis=-1, keepdims=True)
        return g

    @staticmethod
    def _tensor(rows: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The tensor product of the rows (..., 5, n) → (..., n⁵), dimension 1 slowest, as
        ((r1 ⊗ r2) ⊗ r3) ⊗ (r4 ⊗ r5): the two pairs in one op, and the last, long product
        with inner loops of n², not n."""
        if rows.ndim == 2:
            return _outer_chain(rows, out)
        head, tail = _head_tail(rows)
        return (head[..., :, None] * tail[..., None, :]).reshape(*head.shape[:-1], -1)

    def encode(self, state: np.ndarray) -> np.ndarray:
        """Features φ(s): (..., 5) → (..., centers⁵), non-negative and summing to 1."""
        if np.shape(state) == (5,):  # one state (an episode's target): the cheaper path, same numbers
            return self.encode_unit(self.space.unit_one(np.asarray(state, dtype=float)))
        unit = self.space.to_unit(state)
        linear = ~np.asarray(self._grid[3])
        unit[..., linear] = np.clip(unit[..., linear], 0.0, 1.0)
        return self._tensor(self._rows(unit))

    def encode_unit(self, unit: list[float], out: np.ndarray | None = None) -> np.ndarray:
        """φ of one state from its :meth:`StateSpace.unit_one` coordinates (the learner's hot
        path computes them once for the box check and the encoding): the same numbers as
        :meth:`encode`. ``out``: a contiguous (centers⁵,) float array to write φ into."""
        clipped = [
            u if p else 0.0 if u < 0.0 else 1.0 if u > 1.0 else u  # min(max()) costs 4x more
            for u, p in zip(unit, self._grid[3])
        ]
        return self._tensor(self._rows(np.array(clipped)), out)


def _head_tail(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(r1 ⊗ r2) ⊗ r3 and r4 ⊗ r5 of rows (..., 5, n), flattened: (..., n³) and (..., n²)."""
    pairs = rows[..., 0::3, :, None] * rows[..., 1::3, None, :]  # r1 ⊗ r2 and r4 ⊗ r5
    lead = rows.shape[:-2]
    head = (pairs[..., 0, :, :].reshape(*lead, -1, 1) * rows[..., 2, None, :]).reshape(*lead, -1)
    return head, pairs[..., 1, :, :].reshape(*lead, -1)


def _outer_chain(rows: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """((r1 ⊗ r2) ⊗ r3) ⊗ (r4 ⊗ r5) of one state's rows (5, n), flattened in C order (into ``out``).

    Every outer product is a BLAS dgemm of rank 1 into zeros (β = 0): C = 1·t ⊗ h in Fortran
    order is h ⊗ t in C order, each element the one product h_i·t_j, exactly what the broadcast
    in :meth:`RBFEncoder._tensor` computes. For vectors this short one dgemm call costs less than
    numpy's broadcasting set-up (~0.5 µs against ~0.9 µs), and the last one writes straight into
    ``out`` without zeroing it first."""
    r1, r2, r3, r4, r5 = rows
    head = _outer(_outer(r1, r2), r3)
    tail = _outer(r4, r5)
    if out is None:
        out = np.empty(head.size * tail.size)
    elif not out.flags.c_contiguous:  # reshape would copy and dgemm write into the copy
        raise ValueError("out must be a contiguous array")
    c = out.reshape((tail.size, head.size), order="F")  # a view: dgemm writes into out
    dgemm(1.0, tail[:, None], head[None, :], 0.0, c, overwrite_c=True)
    return out


def _outer(h: np.ndarray, t: np.ndarray) -> np.ndarray:
    """h ⊗ t flattened in C order (h_i·t_j at i·len(t) + j), as in :func:`_outer_chain`."""
    return dgemm(1.0, t[:, None], h[None, :]).ravel(order="F")
