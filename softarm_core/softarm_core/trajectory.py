"""One period of a user's trajectory (points and their stamps, e.g. a nav_msgs/Path) → its
K-harmonic features and frequency, or a refusal that says what is wrong (docs/DESIGN.md §6).

The stamps give the timing: the period is the time from the first sample to the sample after the
last, which is the first again. A *closed* path repeats its first point at its end (the last
sample is at t0 + T and is dropped); an *open* one stops one sample short, and the period is its
span plus one median sample interval. Anything else is not one period and is refused.

The phasors are the least-squares fit of the mean and harmonics 1..K at the actual stamps
(irregular sampling costs nothing but conditioning); for uniform samples over the period it is
the DFT of §6. What the K harmonics leave out is reported as ``unmodelled_rms_m``.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .harmonics import check_harmonics, phasors_to_harmonic_features, rms_of_phasors

MIN_SAMPLES = 8  # per period: fewer cannot show even the second harmonic with margin
CLOSED_TOL = 1e-3  # a last point within this share of the size of the first closes the path
OPEN_GAP_STEPS = 3.0  # an open path's closing gap may be this many median steps
OPEN_GAP_SIZE = 0.5  # … and at most this share of its size


@dataclass(frozen=True)
class PeriodicPath:
    """What one period of a trajectory says: features (6K − 1,), the phasors (K, 3) referenced to
    the first sample, the frequency, the mean position, the size and the fit's leftovers."""

    features: NDArray[np.float64]
    phasors: NDArray[np.complex128]
    frequency_hz: float
    centre: NDArray[np.float64]
    size_m: float  # the largest peak-to-peak extent of one axis
    samples: int  # distinct samples in the period
    closed: bool  # the last sample repeated the first
    rms_m: float  # RMS of the centred K-harmonic path
    unmodelled_rms_m: float  # RMS of what harmonics above K (and noise) leave in the samples

    @property
    def harmonics(self) -> int:
        return int(self.phasors.shape[0])

    @property
    def period_s(self) -> float:
        return 1.0 / self.frequency_hz


def _check_samples(points: ArrayLike, stamps: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    p = np.asarray(points, dtype=float)
    t = np.asarray(stamps, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"a trajectory is (N, 3) points x, y, z in metres, got shape {p.shape}")
    if t.shape != (len(p),):
        raise ValueError(f"need one stamp per point: {len(p)} points, stamps of shape {t.shape}")
    if len(p) < 2:
        raise ValueError(f"a trajectory needs at least {MIN_SAMPLES} samples per period, got {len(p)}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"point {int(np.argmin(np.all(np.isfinite(p), axis=1)))} is not finite (NaN or inf)")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"stamp {int(np.argmin(np.isfinite(t)))} is not finite (NaN or inf)")
    dt = np.diff(t)
    if np.any(dt <= 0.0):
        i = int(np.argmin(dt > 0.0))
        raise ValueError(
            f"stamps must increase: stamp {i + 1} ({t[i + 1]:.6g} s) is not after stamp {i} ({t[i]:.6g} s)"
        )
    return p, t


def _period(
    p: NDArray[np.float64], t: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], float, bool]:
    """The samples of one period (closing duplicate dropped), their stamps, the period, closed?"""
    size = float(np.max(np.ptp(p, axis=0)))
    if size <= 0.0:
        raise ValueError("the trajectory does not move: every point is the same")
    gap = float(np.linalg.norm(p[-1] - p[0]))
    if gap <= CLOSED_TOL * size:
        return p[:-1], t[:-1], float(t[-1] - t[0]), True
    step = float(np.median(np.linalg.norm(np.diff(p, axis=0), axis=1)))
    if gap > OPEN_GAP_STEPS * step or gap > OPEN_GAP_SIZE * size:
        raise ValueError(
            f"the trajectory is not one period: its last point is {1e3 * gap:.2f} mm from its first, "
            f"on a path {1e3 * size:.2f} mm across (a median step of {1e3 * step:.2f} mm); "
            "give one period whose end comes back to its start"
        )
    return p, t, float(t[-1] - t[0] + np.median(np.diff(t))), False


def design_matrix(tau: ArrayLike, omega: float, harmonics: int) -> NDArray[np.float64]:
    """[1, cos ωτ, sin ωτ, …, cos Kωτ, sin Kωτ] (N, 2K + 1) at times τ (s) from the phase reference."""
    tau = np.asarray(tau, dtype=float)
    k = np.arange(1, check_harmonics(harmonics) + 1)
    arg = omega * np.outer(tau, k)
    d = np.empty((len(tau), 2 * len(k) + 1))
    d[:, 0] = 1.0
    d[:, 1::2], d[:, 2::2] = np.cos(arg), np.sin(arg)
    return d


def fit_phasors(
    tau: ArrayLike, p: ArrayLike, omega: float, harmonics: int
) -> tuple[NDArray[np.float64], NDArray[np.complex128], NDArray[np.float64]]:
    """Least squares of mean and harmonics 1..K at times τ: (mean (3,), phasors (K, 3), residuals (N, 3)).

    A cos(kωτ + φ) = A cos φ cos kωτ − A sin φ sin kωτ, so C_k = a_k − i·b_k."""
    d = design_matrix(tau, omega, harmonics)
    p = np.asarray(p, dtype=float)
    coef, *_ = np.linalg.lstsq(d, p, rcond=None)
    return coef[0], coef[1::2] - 1j * coef[2::2], p - d @ coef


def periodic_path_features(
    points: ArrayLike,
    stamps: ArrayLike,
    harmonics: int = 1,
    frequency_range_hz: tuple[float, float] | None = None,
) -> PeriodicPath:
    """Features of one period of a trajectory sampled at increasing stamps (s); ValueError with
    the reason for a path that is not finite, not increasing, not one period, too sparse, too
    gappy for harmonic K or (``frequency_range_hz``) at a frequency the CPG cannot run."""
    k = check_harmonics(harmonics)
    p, t = _check_samples(points, stamps)
    p, t, period, closed = _period(p, t)
    needed = max(MIN_SAMPLES, 2 * k + 1)
    if len(p) < needed:
        raise ValueError(f"a period needs at least {needed} distinct samples for K = {k}, got {len(p)}")
    gaps = np.diff(np.append(t, t[0] + period))
    if float(gaps.max()) > period / (2 * k):
        raise ValueError(
            f"the samples leave a gap of {gaps.max():.4g} s in a period of {period:.4g} s: more than "
            f"1/{2 * k} of it, so harmonic {k} cannot be told"
        )
    frequency = 1.0 / period
    if frequency_range_hz is not None:
        lo, hi = frequency_range_hz
        if not lo <= frequency <= hi:
            raise ValueError(f"the trajectory's frequency {frequency:.4g} Hz is outside the CPG's [{lo:g}, {hi:g}] Hz")
    mean, c, resid = fit_phasors(t - t[0], p, 2.0 * math.pi * frequency, k)
    return PeriodicPath(
        features=phasors_to_harmonic_features(c),
        phasors=c,
        frequency_hz=frequency,
        centre=mean,
        size_m=float(np.max(np.ptp(p, axis=0))),
        samples=len(p),
        closed=closed,
        rms_m=rms_of_phasors(c),
        unmodelled_rms_m=float(np.sqrt(np.mean(np.sum(resid * resid, axis=1)))),
    )


def read_csv(
    path: str | os.PathLike[str], frequency_hz: float | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """One period of a trajectory from a CSV file: a header naming the columns ``t, x, y, z``
    (seconds, metres; any order, other columns refused) or ``x, y, z`` with ``frequency_hz`` (the
    rows then uniform over one period, the first not repeated). Returns (points (N, 3), stamps (N,));
    a ValueError says which file, row or column is wrong."""
    with open(path, newline="") as f:
        rows = [row for row in csv.reader(f) if row and any(cell.strip() for cell in row)]
    if not rows:
        raise ValueError(f"{path}: empty, need a header t,x,y,z (or x,y,z) and one row per sample")
    header = [cell.strip().lower() for cell in rows[0]]
    if sorted(header) not in (["t", "x", "y", "z"], ["x", "y", "z"]):
        raise ValueError(f"{path}: need columns t,x,y,z (s, m) or x,y,z (m), got {','.join(rows[0])}")
    values = np.empty((len(rows) - 1, len(header)))
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise ValueError(f"{path}: row {i} has {len(row)} values, the header {len(header)}")
        try:
            values[i - 2] = [float(cell) for cell in row]
        except ValueError as exc:
            raise ValueError(f"{path}: row {i}: not a number ({exc})") from exc
    points = values[:, [header.index(a) for a in "xyz"]]
    if "t" in header:
        if frequency_hz is not None:
            raise ValueError(f"{path}: has a t column: the stamps give the frequency, do not give one too")
        return points, values[:, header.index("t")]
    if frequency_hz is None or not (math.isfinite(frequency_hz) and frequency_hz > 0.0):
        raise ValueError(f"{path}: no t column, so a frequency > 0 Hz is needed, got {frequency_hz!r}")
    return points, np.arange(len(points)) / (len(points) * frequency_hz)
