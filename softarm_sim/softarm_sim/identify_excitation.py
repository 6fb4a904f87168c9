"""The identification's excitation: a multisine per tendon (softarm-identify). ROS-free.

The frequency lines k·f0 of the band [f_min, f_max] are dealt round-robin to the tendons, so
each line is driven by one tendon only and every tendon has lines across the whole band: the
gains of different tendons are not confounded, the low lines see the arm's static map (geometry,
gains, offsets), the high ones the lag (at 2 Hz ωτ = 0.63 for τ = 50 ms: a 15 % drop and 0.56 rad
of phase, against a pure delay's phase only). Schroeder phases keep the crest factor low; each
tendon's signal is scaled to span the working range [low, high] (the CPG's x = A(1 + cos) covers
[0, 0.04] m), so the axial shortening (which separates gain from d) and the PCC nonlinearity are
visible. A raised-cosine fade-in starts it from the straight arm without a step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MAX_EXCITATION_S = 60.0
MIN_EXCITATION_S = 5.0
MAX_TENDON_M = 0.06  # sim_node's max_tendon: no rig shortens a tendon further


@dataclass(frozen=True)
class ExcitationDesign:
    duration_s: float = 20.0  # the accuracy targets hold from here on (docs/results.md); longer costs arm time
    rate_hz: float = 100.0
    f_min_hz: float = 0.1
    f_max_hz: float = 2.0
    low_m: float = 0.002
    high_m: float = 0.038
    # The fade is a window: it smears each tendon's lines into the others' and leaves its seconds
    # weakly excited, so it is kept short; 1 s still starts the arm without a step.
    fade_s: float = 1.0

    def __post_init__(self) -> None:
        if not (MIN_EXCITATION_S <= self.duration_s <= MAX_EXCITATION_S):
            raise ValueError(
                f"excitation duration must lie in [{MIN_EXCITATION_S:g}, {MAX_EXCITATION_S:g}] s, "
                f"got {self.duration_s!r}"
            )
        if not (10.0 <= self.rate_hz <= 1000.0):
            raise ValueError(f"command rate must lie in [10, 1000] Hz, got {self.rate_hz!r}")
        if not (0.0 < self.f_min_hz < self.f_max_hz <= self.rate_hz / 10.0):
            raise ValueError(f"need 0 < f_min < f_max <= rate/10, got {self.f_min_hz!r}, {self.f_max_hz!r}")
        if not (0.0 <= self.low_m < self.high_m <= MAX_TENDON_M):
            raise ValueError(
                f"need 0 <= low < high <= {MAX_TENDON_M:g} m (sim_node's max_tendon), "
                f"got {self.low_m!r}, {self.high_m!r}"
            )
        if not (0.0 <= self.fade_s < self.duration_s / 2):
            raise ValueError(f"fade_s must lie in [0, duration/2), got {self.fade_s!r}")


def excitation(
    n_tendons: int, design: ExcitationDesign = ExcitationDesign()
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times (K,), tendon positions (K, n) and velocities (K, n) of the multisine excitation."""
    d = design
    t = np.arange(round(d.duration_s * d.rate_hz) + 1) / d.rate_hz
    f0 = 1.0 / d.duration_s
    lines = np.arange(math.ceil(d.f_min_hz / f0), math.floor(d.f_max_hz / f0) + 1)
    if len(lines) < 2 * n_tendons:
        raise ValueError(
            f"the band [{d.f_min_hz:g}, {d.f_max_hz:g}] Hz holds {len(lines)} lines of "
            f"{f0:g} Hz: too few for {n_tendons} tendons (lengthen the excitation)"
        )
    x = np.empty((len(t), n_tendons))
    v = np.empty_like(x)
    for j in range(n_tendons):
        k = lines[j::n_tendons].astype(float)
        m = np.arange(1, len(k) + 1)
        phase = -np.pi * m * (m - 1) / len(k)  # Schroeder
        w = 2 * np.pi * f0 * k
        arg = np.outer(t, w) + phase
        s, ds = np.cos(arg).sum(1), -(np.sin(arg) * w).sum(1)
        lo, hi = s.min(), s.max()
        scale = (d.high_m - d.low_m) / (hi - lo)
        x[:, j] = d.low_m + (s - lo) * scale
        v[:, j] = ds * scale
    if d.fade_s > 0:  # raised-cosine fade-in from the straight arm (x = 0)
        r = np.clip(t / d.fade_s, 0.0, 1.0)
        fade, dfade = 0.5 - 0.5 * np.cos(np.pi * r), np.where(r < 1.0, 0.5 * np.pi / d.fade_s * np.sin(np.pi * r), 0.0)
        v = v * fade[:, None] + x * dfade[:, None]
        x = x * fade[:, None]
    return t, x, v
