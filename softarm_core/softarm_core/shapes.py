"""Named periodic shapes as one period of tip points: what a user can ask the arm to draw.

Each shape is a planar curve of a given size (its largest extent, m), drawn in the local (u, v)
plane, then turned into 3-D by a plane rotation (roll, pitch, yaw, degrees, the ROS fixed-axis
convention; (0, 0, 0) is the x-y plane) and moved to a centre. The samples are uniform in time
over one period, the closing sample not repeated (an *open* path, see softarm_core.trajectory).

| shape        | (u, v) at phase θ                                  | harmonics          |
|--------------|----------------------------------------------------|--------------------|
| circle       | (cos θ, sin θ)                                     | 1                  |
| ellipse      | (cos θ, aspect·sin θ)                              | 1                  |
| line         | (cos θ, 0)                                         | 1                  |
| figure-eight | (sin θ, sin θ cos θ) (Gerono's lemniscate)         | u: 1, v: 2         |
| limaçon      | ((b + cos θ) cos θ, (b + cos θ) sin θ), b = aspect | 1, 2               |
| lemniscate   | Bernoulli's: (cos θ, sin θ cos θ)/(1 + sin² θ)     | u: odd, v: even    |
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .frames import rpy_matrix

Curve = Callable[[NDArray[np.float64], float], tuple[NDArray[np.float64], NDArray[np.float64]]]


def _circle(th: NDArray[np.float64], aspect: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    return np.cos(th), np.sin(th)


def _ellipse(th: NDArray[np.float64], aspect: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    return np.cos(th), aspect * np.sin(th)


def _line(th: NDArray[np.float64], aspect: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    return np.cos(th), np.zeros_like(th)


def _figure_eight(th: NDArray[np.float64], aspect: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    return np.sin(th), aspect * np.sin(th) * np.cos(th)


def _limacon(th: NDArray[np.float64], aspect: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    r = aspect + np.cos(th)
    return r * np.cos(th), r * np.sin(th)


def _lemniscate(th: NDArray[np.float64], aspect: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    d = 1.0 + np.sin(th) ** 2
    return np.cos(th) / d, aspect * np.sin(th) * np.cos(th) / d


SHAPES: dict[str, tuple[Curve, float]] = {  # name → (curve, default aspect)
    "circle": (_circle, 1.0),
    "ellipse": (_ellipse, 0.5),
    "line": (_line, 1.0),
    "figure-eight": (_figure_eight, 1.0),
    "limacon": (_limacon, 1.5),
    "lemniscate": (_lemniscate, 1.0),
}


def shape_path(
    name: str,
    size_m: float,
    samples: int = 64,
    frequency_hz: float = 1.0,
    rpy_deg: ArrayLike = (0.0, 0.0, 0.0),
    aspect: float | None = None,
    centre: ArrayLike = (0.0, 0.0, 0.0),
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One period of a named shape: points (samples, 3) in metres and their stamps (samples,) in s.

    ``size_m`` is the largest extent of the curve in its plane; ``aspect`` its shape parameter
    (ellipse: minor/major axis; figure-eight, lemniscate: height scale; limaçon: b/a, > 1 has no
    inner loop); ``rpy_deg`` turns the x-y plane into the drawing plane."""
    if name not in SHAPES:
        raise ValueError(f"unknown shape {name!r}: one of {', '.join(SHAPES)}")
    if not (np.isfinite(size_m) and size_m > 0.0):
        raise ValueError(f"a shape's size must be > 0 m, got {size_m!r}")
    if int(samples) < 8:
        raise ValueError(f"a shape needs at least 8 samples per period, got {samples}")
    if not (np.isfinite(frequency_hz) and frequency_hz > 0.0):
        raise ValueError(f"frequency must be > 0 Hz, got {frequency_hz!r}")
    curve, default_aspect = SHAPES[name]
    a = default_aspect if aspect is None else float(aspect)
    if not (np.isfinite(a) and a > 0.0):
        raise ValueError(f"aspect must be > 0, got {aspect!r}")
    th = 2.0 * np.pi * np.arange(int(samples)) / int(samples)
    u, v = curve(th, a)
    # Scale on a fine sampling of the same curve so that the size does not depend on `samples`.
    fu, fv = curve(np.linspace(0.0, 2.0 * np.pi, 2049), a)
    extent = max(float(np.ptp(fu)), float(np.ptp(fv)))
    local = np.stack([u, v, np.zeros_like(u)], axis=1) * (size_m / extent)
    rotation = rpy_matrix(tuple(float(v) for v in np.asarray(rpy_deg, dtype=float).ravel()))
    points = local @ rotation.T + np.asarray(centre, dtype=float)
    return points, np.arange(int(samples)) / (int(samples) * frequency_hz)
