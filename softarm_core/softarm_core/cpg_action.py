"""The CPG action with K harmonics per tendon oscillator: its layout, names and checks, in one place
(docs/DESIGN.md §3).

Oscillator i of n drives its tendon with a raised cosine per harmonic k = 1..K,

    x_i = Σ_k A_k,i·(1 + cos(k·θ_i + χ_k,i)),     χ_1,i ≡ 0, θ_i locked at ωt + ψ_i,

so x_i stays in [0, 2·Σ_k A_k,i] whatever the phases: tendons only pull. K = 1 is the paper's
x_i = A_i·(1 + cos θ_i). The action vector extends today's ``[A1..An, ψ2..ψn]`` (2n − 1) by one
block per harmonic k = 2..K: ``[A1hk..Anhk, chi1hk..chinhk]`` (2n each), size 2nK − 1.

The size alone does not tell K: a two-module K = 1 action and a one-module K = 2 action both have
11 components. K is always said explicitly (the ``harmonics`` parameter), never guessed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .harmonics import check_harmonics
from .layout import ArmLayout


@dataclass(frozen=True)
class ActionLayout:
    """Where each component of an n-oscillator, K-harmonic CPG action sits."""

    n_tendons: int
    harmonics: int = 1

    def __post_init__(self) -> None:
        n = self.n_tendons
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"a CPG needs at least one oscillator, got {n!r}")
        object.__setattr__(self, "n_tendons", int(n))
        object.__setattr__(self, "harmonics", check_harmonics(self.harmonics))

    @classmethod
    def for_arm(cls, arm: ArmLayout, harmonics: int = 1) -> ActionLayout:
        return cls(arm.n_tendons, harmonics)

    @property
    def size(self) -> int:
        return 2 * self.n_tendons * self.harmonics - 1

    def amplitudes(self, k: int) -> slice:
        """Components of harmonic k's amplitudes A_k,1..A_k,n."""
        n = self.n_tendons
        start = 0 if k == 1 else 2 * n - 1 + 2 * n * (k - 2)
        return slice(start, start + n)

    def phases(self, k: int) -> slice:
        """Components of harmonic k's phases: ψ2..ψn for k = 1 (ψ1 ≡ 0), χ_k,1..χ_k,n for k >= 2."""
        n = self.n_tendons
        if k == 1:
            return slice(n, 2 * n - 1)
        start = 2 * n - 1 + 2 * n * (k - 2) + n
        return slice(start, start + n)

    @property
    def amplitude_mask(self) -> NDArray[np.bool_]:
        """True at every amplitude component (metres, >= 0)."""
        mask = np.zeros(self.size, dtype=bool)
        for k in range(1, self.harmonics + 1):
            mask[self.amplitudes(k)] = True
        return mask

    @property
    def names(self) -> list[str]:
        n = self.n_tendons
        names = [f"A{j}" for j in range(1, n + 1)] + [f"phi{j}1" for j in range(2, n + 1)]
        for k in range(2, self.harmonics + 1):
            names += [f"A{j}h{k}" for j in range(1, n + 1)] + [f"chi{j}h{k}" for j in range(1, n + 1)]
        return names

    @property
    def label(self) -> str:
        """The dim label of cpg/params: ``A1,A2,A3,phi21,phi31`` for one module and K = 1."""
        return ",".join(self.names)

    def describe(self) -> str:
        return f"{self.n_tendons} oscillators x {self.harmonics} harmonic{'s' if self.harmonics > 1 else ''}"

    def check(self, actions: Any) -> NDArray[np.float64]:
        """Actions as floats (..., 2nK − 1); refuse the wrong size, NaN/inf and negative amplitudes."""
        a = np.asarray(actions, dtype=float)
        if a.ndim == 0 or a.shape[-1] != self.size:
            raise ValueError(
                f"a CPG action for {self.describe()} has {self.size} components ({self.label}), got shape {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError("CPG action contains NaN or inf")
        if np.any(a[..., self.amplitude_mask] < 0.0):
            raise ValueError("CPG amplitudes must be >= 0 (tendon shortening, metres)")
        return a

    def split(self, actions: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Checked actions (..., size) → amplitudes (..., K, n) and phases (..., K, n): row 0 is
        (0, ψ2, …, ψn), row k − 1 is χ_k (each relative to k·θ_i)."""
        lead = actions.shape[:-1]
        amp = np.stack([actions[..., self.amplitudes(k)] for k in range(1, self.harmonics + 1)], axis=-2)
        phase = np.empty(lead + (self.harmonics, self.n_tendons))
        phase[..., 0, 0] = 0.0
        phase[..., 0, 1:] = actions[..., self.phases(1)]
        for k in range(2, self.harmonics + 1):
            phase[..., k - 1, :] = actions[..., self.phases(k)]
        return amp, phase

    def extend(self, actions: Any, harmonics: int) -> NDArray[np.float64]:
        """An action of ``harmonics`` ≤ K harmonics for the same oscillators, with zero amplitude
        (and phase) in every harmonic it does not have: the same tendon commands."""
        lower = ActionLayout(self.n_tendons, harmonics)
        if lower.harmonics > self.harmonics:
            raise ValueError(f"cannot fit an action of {lower.describe()} into {self.describe()}")
        a = lower.check(actions)
        out = np.zeros(a.shape[:-1] + (self.size,))
        out[..., : lower.size] = a
        return out

    def peak_command(self, actions: NDArray[np.float64]) -> NDArray[np.float64]:
        """The largest shortening each tendon is commanded, 2·Σ_k A_k,i (..., n)."""
        amp, _ = self.split(actions)
        peak: NDArray[np.float64] = 2.0 * amp.sum(axis=-2)
        return peak


def harmonic_box_high(amplitude_high: float, harmonics: int, max_tendon: float) -> float:
    """The largest amplitude of each harmonic k >= 2 that keeps 2·(A_1 + Σ_k A_k) ≤ max_tendon
    at every corner of the box, A_1 ≤ amplitude_high; NaN-free, >= 0."""
    k = check_harmonics(harmonics)
    if k == 1:
        return 0.0
    room = 0.5 * max_tendon - amplitude_high
    if not (math.isfinite(room) and room > 0.0):
        raise ValueError(
            f"no room for harmonics: 2 x the fundamental's largest amplitude {amplitude_high:g} m "
            f"already reaches the tendon's {max_tendon:g} m"
        )
    return room / (k - 1)
