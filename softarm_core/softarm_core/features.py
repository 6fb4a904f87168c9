"""The trajectory-feature convention (docs/DESIGN.md §6), in one place.

Per axis k in (x, y, z) the steady tip signal is modelled as

    p_k(t) = m_k + A_k cos(w t + phi_k) + B_k cos(2 w t + chi_k)

and described by its fundamental phasor c_k = A_k exp(i phi_k). The published features are

    (A_x, A_y, A_z, wrap(phi_y - phi_x), wrap(phi_z - phi_x)),   wrap to (-pi, pi].

Every estimator produces fundamental phasors and goes through `phasors_to_features`, so the
sign and wrapping conventions cannot drift apart between them.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

FEATURE_NAMES: tuple[str, ...] = (
    "amplitude_x",
    "amplitude_y",
    "amplitude_z",
    "phase_yx",
    "phase_zx",
)
N_FEATURES = len(FEATURE_NAMES)
AMPLITUDE_SLICE = slice(0, 3)
PHASE_SLICE = slice(3, 5)


def wrap_angle(a: ArrayLike) -> NDArray[np.float64] | float:
    """Wrap angles (rad) to (-pi, pi]; vectorised, a scalar in gives a float out."""
    out = _wrap(np.asarray(a, dtype=float))
    return float(out) if out.ndim == 0 else out


def _wrap(arr: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.pi - np.mod(np.pi - arr, 2.0 * np.pi)
    # np.mod can round up to exactly 2*pi for tiny negative arguments, giving -pi.
    low = out <= -np.pi
    if np.count_nonzero(low):  # rare: skip the np.where pass (count_nonzero: no .any() wrapper)
        out = np.where(low, out + 2.0 * np.pi, out)
    return out


def wrap_angle_one(a: float) -> float:
    """:func:`wrap_angle` of one float with the same operations (Python's float % is np.mod's),
    without numpy's per-call cost: for hot paths that handle one feature vector at a time."""
    out = math.pi - (math.pi - a) % (2.0 * math.pi)
    return out + 2.0 * math.pi if out <= -math.pi else out


def phasors_to_features(c: ArrayLike) -> NDArray[np.float64]:
    """Fundamental phasors (..., 3) complex, c_k = A_k e^{i phi_k}  ->  features (..., 5)."""
    c = np.asarray(c, dtype=complex)
    if c.shape[-1:] != (3,):
        raise ValueError(f"phasors must have a last axis of length 3, got shape {c.shape}")
    return _phasor_features(c.real, -c.imag)


def _phasor_features(re: NDArray[np.float64], neg_im: NDArray[np.float64]) -> NDArray[np.float64]:
    """Features (..., 5) of the phasors c = re − i·neg_im (..., 3): the form the DFT basis gives."""
    out = np.empty(re.shape[:-1] + (N_FEATURES,))
    np.hypot(re, neg_im, out=out[..., AMPLITUDE_SLICE])  # = np.abs(c)
    minus_phi = np.arctan2(neg_im, re)  # −arg c_k (atan2 is odd in its first argument)
    if re.ndim == 1:  # one trial's phasors: two differences in floats, not four array ops
        mx, my, mz = minus_phi.tolist()
        out[3], out[4] = wrap_angle_one(mx - my), wrap_angle_one(mx - mz)
        return out
    out[..., PHASE_SLICE] = _wrap(minus_phi[..., :1] - minus_phi[..., 1:])  # φk − φx
    return out


@lru_cache(maxsize=64)
def _fundamental_basis(n_samples: int, n_per_period: int) -> NDArray[np.float64]:
    """(N, 2) real matrix [cos, sin] of the fundamental, scaled so p @ W gives (Re c, -Im c).

    Cached (read-only): a simulated trial evaluates it for the same N every time."""
    n = np.arange(n_samples)
    arg = 2.0 * np.pi * n / n_per_period
    basis: NDArray[np.float64] = (2.0 / n_samples) * np.stack([np.cos(arg), np.sin(arg)], axis=1)
    basis.flags.writeable = False
    return basis


def fundamental_phasors(p: ArrayLike, n_per_period: int) -> NDArray[np.complex128]:
    """Fundamental phasors (..., 3) of signals p (..., N, 3) sampled uniformly, n_per_period
    samples per period, over a whole number of periods (N a multiple of n_per_period).

    The phase is referenced to the first sample: p[..., n, k] = A_k cos(2 pi n / n_per_period
    + phi_k) + ... gives c_k = A_k e^{i phi_k} (the DFT bin of the fundamental, times 2/N).
    """
    p = np.asarray(p, dtype=float)
    if p.ndim < 2 or p.shape[-1] != 3:
        raise ValueError(f"p must have shape (..., N, 3), got {p.shape}")
    n_samples = p.shape[-2]
    if n_per_period < 3:
        raise ValueError(f"n_per_period must be >= 3 to resolve the fundamental, got {n_per_period}")
    if n_samples < n_per_period or n_samples % n_per_period:
        raise ValueError(
            f"need a whole number of periods: N={n_samples} is not a positive multiple of n_per_period={n_per_period}"
        )
    return _phasors(p, _fundamental_basis(n_samples, n_per_period))


def _phasors(p: NDArray[np.float64], basis: NDArray[np.float64]) -> NDArray[np.complex128]:
    # One batched real matrix product (BLAS) instead of a full FFT: only one bin is needed.
    cs = np.swapaxes(p, -1, -2) @ basis  # (..., 3, 2)
    return cs[..., 0] - 1j * cs[..., 1]


def fourier_features(p: ArrayLike, n_per_period: int) -> NDArray[np.float64]:
    """Exact features (..., 5) of signals p (..., N, 3) sampled uniformly over whole periods.

    Exact for any mean and any harmonics below the Nyquist rate; vectorised over leading axes.
    """
    return phasors_to_features(fundamental_phasors(p, n_per_period))


def sampled_features(p: NDArray[np.float64], basis: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`fourier_features` of float signals p (..., N, 3) with the basis of
    :func:`fundamental_basis` given and no checks: for callers that validated p's shape once."""
    cs = basis.T @ p  # (..., 2, 3): rows Re c and −Im c, without the complex intermediate
    return _phasor_features(cs[..., 0, :], cs[..., 1, :])


def fundamental_basis(n_samples: int, n_per_period: int) -> NDArray[np.float64]:
    """The (read-only, cached) (N, 2) DFT basis of the fundamental that :func:`sampled_features` takes."""
    if n_per_period < 3 or n_samples < n_per_period or n_samples % n_per_period:
        raise ValueError(f"need N={n_samples} a positive multiple of n_per_period={n_per_period} >= 3")
    return _fundamental_basis(n_samples, n_per_period)
