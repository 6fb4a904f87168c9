"""Fourier features with K harmonics (docs/DESIGN.md §6): phasors, features, the path they describe
and the distance between two paths in metres.

Per axis a in (x, y, z) one period of a periodic path is

    p_a(t) = m_a + Σ_{k=1..K} |C_k,a| cos(k ω t + arg C_k,a)

and its features are the paper's five of the fundamental (:func:`~softarm_core.features.phasors_to_features`,
bit for bit) followed, for each k = 2..K, by

    |C_k,x|, |C_k,y|, |C_k,z|,  wrap(arg C_k,a − k·arg C_1,x) for a = x, y, z

A time shift t → t + τ adds k·ωτ to arg C_k,a and ωτ to arg C_1,x, so every feature is invariant to
it: 5 + 6(K − 1) = 6K − 1 features. The *canonical* phasors C̃_k,a = C_k,a·e^{−ik·arg C_1,x} are the
path shifted in time so that x's fundamental has phase 0; they and the features determine each
other (:func:`features_to_phasors`).

The distance between two paths is the RMS over one period of the centred paths' difference at the
best time shift; by Parseval it is a function of the phasors alone (:func:`phasor_rms_error`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .features import AMPLITUDE_SLICE, FEATURE_NAMES, _wrap, fundamental_phasors, phasors_to_features, sampled_features

PER_HARMONIC = 6  # features of one harmonic k >= 2: three amplitudes, three phases
MAX_HARMONICS = 8


def check_harmonics(harmonics: int) -> int:
    """K as an int in [1, MAX_HARMONICS]; anything else is refused with the reason."""
    if isinstance(harmonics, bool) or not isinstance(harmonics, (int, np.integer)):
        raise ValueError(f"harmonics must be an integer, got {harmonics!r}")
    if not 1 <= harmonics <= MAX_HARMONICS:
        raise ValueError(f"harmonics must be in [1, {MAX_HARMONICS}], got {harmonics}")
    return int(harmonics)


def feature_count(harmonics: int) -> int:
    """6K − 1: the paper's five, then six per harmonic k >= 2."""
    return 6 * check_harmonics(harmonics) - 1


def harmonics_of(n_features: int) -> int:
    """K of a feature vector of 6K − 1 components."""
    k, rest = divmod(int(n_features) + 1, PER_HARMONIC)
    if rest or k < 1:
        raise ValueError(f"K-harmonic features have 6K - 1 components (5, 11, 17, ...), got {n_features}")
    return check_harmonics(k)


def feature_names(harmonics: int) -> tuple[str, ...]:
    """The paper's five names, then ``amplitude_x_2, …, phase_z_2`` for harmonic 2 and so on."""
    names = list(FEATURE_NAMES)
    for k in range(2, check_harmonics(harmonics) + 1):
        names += [f"amplitude_{a}_{k}" for a in "xyz"] + [f"phase_{a}_{k}" for a in "xyz"]
    return tuple(names)


def phase_mask(harmonics: int) -> NDArray[np.bool_]:
    """True where a feature is an angle (compare it wrapped)."""
    mask = np.zeros(feature_count(harmonics), dtype=bool)
    mask[3:5] = True
    for k in range(2, harmonics + 1):
        start = 5 + PER_HARMONIC * (k - 2) + 3
        mask[start : start + 3] = True
    return mask


@lru_cache(maxsize=64)
def _upper_basis(n_samples: int, n_per_period: int, harmonics: int) -> NDArray[np.float64]:
    """(N, 2(K − 1)) [cos, sin] of harmonics 2..K, scaled so p @ W gives (Re C_k, −Im C_k)."""
    n = np.arange(n_samples)
    columns = [np.zeros((n_samples, 0))]
    for k in range(2, harmonics + 1):
        arg = 2.0 * np.pi * ((k * n) % n_per_period) / n_per_period  # integer reduction: exact turns
        columns.append((2.0 / n_samples) * np.stack([np.cos(arg), np.sin(arg)], axis=1))
    basis: NDArray[np.float64] = np.concatenate(columns, axis=1)
    basis.flags.writeable = False
    return basis


def upper_basis(n_samples: int, n_per_period: int, harmonics: int) -> NDArray[np.float64]:
    """The (read-only, cached) DFT basis of harmonics 2..K for N samples, n_per_period per period.

    The fundamental keeps :func:`~softarm_core.features.fundamental_basis`, so the first five
    features of any K are the paper's five as the K = 1 code computes them, bit for bit."""
    k = check_harmonics(harmonics)
    if n_per_period <= 2 * k or n_samples < n_per_period or n_samples % n_per_period:
        raise ValueError(
            f"need N={n_samples} a positive multiple of n_per_period={n_per_period} > 2K = {2 * k} "
            "(whole periods, every harmonic below the Nyquist rate)"
        )
    return _upper_basis(n_samples, n_per_period, k)


def harmonic_phasors(p: ArrayLike, n_per_period: int, harmonics: int) -> NDArray[np.complex128]:
    """Phasors (..., K, 3) of signals p (..., N, 3) sampled uniformly over whole periods, referenced
    to the first sample; row 0 is :func:`~softarm_core.features.fundamental_phasors`' result."""
    arr = np.asarray(p, dtype=float)
    if arr.ndim < 2 or arr.shape[-1] != 3:
        raise ValueError(f"p must have shape (..., N, 3), got {arr.shape}")
    upper = upper_basis(arr.shape[-2], n_per_period, harmonics)
    first = fundamental_phasors(arr, n_per_period)[..., None, :]
    return np.concatenate([first, upper_phasors(arr, upper)], axis=-2)


def upper_phasors(p: NDArray[np.float64], upper: NDArray[np.float64]) -> NDArray[np.complex128]:
    """Phasors (..., K − 1, 3) of harmonics 2..K of float signals p (..., N, 3), basis of :func:`upper_basis`."""
    cs = np.swapaxes(p, -1, -2) @ upper  # (..., 3, 2(K − 1))
    return np.swapaxes(cs[..., 0::2] - 1j * cs[..., 1::2], -1, -2)


def phasors_to_harmonic_features(c: ArrayLike) -> NDArray[np.float64]:
    """Phasors (..., K, 3) → features (..., 6K − 1); the first five are phasors_to_features(c[..., 0, :])."""
    c = np.asarray(c, dtype=complex)
    if c.ndim < 2 or c.shape[-1] != 3:
        raise ValueError(f"phasors must have shape (..., K, 3), got {c.shape}")
    k_max = check_harmonics(c.shape[-2])
    out = np.empty(c.shape[:-2] + (6 * k_max - 1,))
    out[..., :5] = phasors_to_features(c[..., 0, :])
    _upper_features(out, c[..., 1:, :], np.angle(c[..., 0, :1]))
    return out


def _upper_features(out: NDArray[np.float64], upper: NDArray[np.complex128], ref: NDArray[np.float64]) -> None:
    """Write harmonics 2..K's features into out[..., 5:] from their phasors (..., K − 1, 3) and
    arg C_1,x (..., 1)."""
    for k in range(2, upper.shape[-2] + 2):
        start = 5 + PER_HARMONIC * (k - 2)
        ck = upper[..., k - 2, :]
        out[..., start : start + 3] = np.abs(ck)
        out[..., start + 3 : start + 6] = _wrap(np.angle(ck) - k * ref)


def harmonic_features(p: ArrayLike, n_per_period: int, harmonics: int) -> NDArray[np.float64]:
    """K-harmonic features (..., 6K − 1) of uniformly sampled signals p (..., N, 3) over whole
    periods; K = 1 gives :func:`~softarm_core.features.fourier_features`' five, bit for bit."""
    return phasors_to_harmonic_features(harmonic_phasors(p, n_per_period, harmonics))


def sampled_harmonic_features(
    p: NDArray[np.float64], basis: NDArray[np.float64], upper: NDArray[np.float64]
) -> NDArray[np.float64]:
    """:func:`harmonic_features` of float signals p (..., N, 3) with the fundamental basis of
    :func:`~softarm_core.features.fundamental_basis` and :func:`upper_basis` given, no checks: the
    first five are :func:`~softarm_core.features.sampled_features`' (the K = 1 plant's), bit for bit."""
    first = sampled_features(p, basis)
    c1x = p[..., :, 0] @ basis  # (..., 2): Re C_1,x, −Im C_1,x
    ref = -np.arctan2(c1x[..., 1], c1x[..., 0])[..., None]  # arg C_1,x
    upper_c = upper_phasors(p, upper)
    out = np.empty(p.shape[:-2] + (5 + PER_HARMONIC * upper_c.shape[-2],))
    out[..., :5] = first
    _upper_features(out, upper_c, ref)
    return out


def features_to_phasors(features: ArrayLike) -> NDArray[np.complex128]:
    """Canonical phasors (..., K, 3) of features (..., 6K − 1): arg C̃_1,x = 0, so the path they give
    is the featured path shifted in time to put x's fundamental phase at 0."""
    f = np.asarray(features, dtype=float)
    k_max = harmonics_of(f.shape[-1])
    c = np.empty(f.shape[:-1] + (k_max, 3), dtype=complex)
    amp = f[..., AMPLITUDE_SLICE]
    c[..., 0, 0] = amp[..., 0]
    c[..., 0, 1] = amp[..., 1] * np.exp(1j * f[..., 3])
    c[..., 0, 2] = amp[..., 2] * np.exp(1j * f[..., 4])
    for k in range(2, k_max + 1):
        start = 5 + PER_HARMONIC * (k - 2)
        c[..., k - 1, :] = f[..., start : start + 3] * np.exp(1j * f[..., start + 3 : start + 6])
    return c


def canonical_phasors(c: ArrayLike) -> NDArray[np.complex128]:
    """Phasors (..., K, 3) shifted in time so that arg C_1,x = 0 (what the features describe)."""
    c = np.asarray(c, dtype=complex)
    ref = np.exp(-1j * np.angle(c[..., 0:1, 0:1]))  # (..., 1, 1)
    k = np.arange(1, c.shape[-2] + 1)[:, None]
    out: NDArray[np.complex128] = c * ref**k
    return out


def path_of_phasors(c: ArrayLike, samples: int, centre: ArrayLike = (0.0, 0.0, 0.0)) -> NDArray[np.float64]:
    """One period of the path (samples, 3) at t_n = n/samples periods, n = 0..samples − 1."""
    c = np.asarray(c, dtype=complex)
    if c.ndim != 2 or c.shape[-1] != 3:
        raise ValueError(f"phasors must have shape (K, 3), got {c.shape}")
    if int(samples) < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    n = np.arange(int(samples))
    k = np.arange(1, c.shape[0] + 1)
    turns = np.exp(2j * np.pi * np.outer(n, k) / int(samples))  # (samples, K)
    path: NDArray[np.float64] = np.asarray(centre, dtype=float) + (turns @ c).real
    return path


def path_of_features(features: ArrayLike, samples: int, centre: ArrayLike = (0.0, 0.0, 0.0)) -> NDArray[np.float64]:
    """The path (samples, 3) that K-harmonic features describe, around ``centre``: one period from
    the instant x's fundamental peaks."""
    return path_of_phasors(features_to_phasors(features), samples, centre)


def phasor_rms_error(a: ArrayLike, b: ArrayLike) -> float:
    """RMS over one period of the distance between two centred paths given by their phasors (K, 3)
    (each may have its own K; a missing harmonic is zero), at the time shift of ``a`` that
    minimises it. Parseval: ‖Δp‖²_RMS = Σ_k Σ_a |C^a_k e^{ikθ} − C^b_k|²/2, minimised over θ."""
    ca, cb = np.asarray(a, dtype=complex), np.asarray(b, dtype=complex)
    k_max = max(ca.shape[0], cb.shape[0])
    za, zb = np.zeros((k_max, 3), dtype=complex), np.zeros((k_max, 3), dtype=complex)
    za[: ca.shape[0]], zb[: cb.shape[0]] = ca, cb
    z = np.sum(np.conj(zb) * za, axis=1)  # (K,): S(θ) = Re Σ_k z_k e^{ikθ}
    theta = best_shift(z)
    shifted = za * np.exp(1j * np.arange(1, k_max + 1) * theta)[:, None]
    return rms_of_phasors(shifted - zb)  # directly, not ΣP − S: no cancellation near 0


def best_shift(z: NDArray[np.complex128]) -> float:
    """θ in [0, 2π) maximising S(θ) = Re Σ_k z_k e^{ikθ}: a grid fine enough for harmonic K, then
    Newton steps held within one grid cell."""
    k = np.arange(1, len(z) + 1)
    grid_n = 32 * len(z)
    grid = 2.0 * np.pi * np.arange(grid_n) / grid_n
    values = np.real(np.exp(1j * np.outer(grid, k)) @ z)
    theta0 = theta = float(grid[int(np.argmax(values))])
    cell = 2.0 * np.pi / grid_n
    for _ in range(8):
        e = z * np.exp(1j * k * theta)
        d1, d2 = float(np.real(np.sum(1j * k * e))), float(np.real(np.sum(-(k**2) * e)))
        if d2 >= 0.0:  # not a maximum's neighbourhood: keep the grid point
            break
        theta = min(max(theta - d1 / d2, theta0 - cell), theta0 + cell)
    return theta % (2.0 * np.pi)


def path_phasors(path: ArrayLike, harmonics: int | None = None) -> NDArray[np.complex128]:
    """Phasors (K, 3) of one period of a uniformly sampled path (N, 3) (the closing sample not
    repeated); K defaults to every harmonic below the Nyquist rate."""
    p = np.asarray(path, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 3:
        raise ValueError(f"a path is (N >= 3, 3) points, got shape {p.shape}")
    k_max = (len(p) - 1) // 2 if harmonics is None else check_harmonics(harmonics)
    spectrum = np.fft.rfft(p, axis=0) * (2.0 / len(p))
    return spectrum[1 : k_max + 1]  # (2/N)·Σ p e^{−ikωt} = A e^{iφ} for A cos(kωt + φ)


def path_rms_error(a: ArrayLike, b: ArrayLike) -> float:
    """RMS distance (m) of two uniformly sampled one-period paths (N, 3) (any N each), centred, at
    the best time shift: their trigonometric interpolants compared over one period."""
    return phasor_rms_error(path_phasors(a), path_phasors(b))


def rms_of_phasors(c: ArrayLike) -> float:
    """RMS (m) of the centred path of phasors (K, 3) about its centre."""
    return float(np.sqrt(0.5 * np.sum(np.abs(np.asarray(c, dtype=complex)) ** 2)))
