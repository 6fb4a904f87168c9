"""The residual of a drawing: how far the path that features describe is from the target's, as a
vector whose norm is the RMS distance in metres (docs/DESIGN.md §8, model-based inverse).

With canonical phasors C̃ (softarm_core.harmonics.features_to_phasors) of the achieved and target
features and a time shift θ of the achieved path,

    r(θ) = [Re, Im] of (C̃^achieved_k,a·e^{ikθ} − C̃^target_k,a)/√2,      ‖r‖ = RMS distance (m)

(Parseval), so least squares on r is least squares on the path in millimetres, and minimising
over θ too is the "best time shift" of the error's definition. A phase of a harmonic of zero
amplitude weighs nothing here, where a feature difference would wrap at random.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from softarm_core.harmonics import best_shift, feature_count, features_to_phasors, harmonics_of

from .action_coordinates import Coordinates

# What a model-based inverse needs of the arm's model: actions (m, size) → features (m, 6K − 1).
Model = Callable[[np.ndarray], np.ndarray]
FD_STEP = 1e-6  # finite-difference step in the unit box: the closed-form model is smooth


def batch_model(plant: object) -> Model:
    """A plant as a :data:`Model`: its vectorised ``measure`` if it has one, else ``measure_one`` per row."""
    measure = getattr(plant, "measure", None)
    if callable(measure) and not hasattr(plant, "arm"):  # a streaming plant's measure runs trials
        return measure
    one = plant.measure_one  # type: ignore[attr-defined]
    return lambda actions: np.stack([one(a) for a in np.asarray(actions, dtype=float)])


class PathResidual:
    """The residual of features against one target's (6K − 1,) features."""

    def __init__(self, target: np.ndarray) -> None:
        target = np.asarray(target, dtype=float)
        self.harmonics = harmonics_of(target.shape[-1])
        if target.shape != (feature_count(self.harmonics),) or not np.all(np.isfinite(target)):
            raise ValueError(f"a target is {feature_count(self.harmonics)} finite features, got {target!r}")
        self.target = target
        self.phasors = features_to_phasors(target)  # (K, 3)
        self._k = np.arange(1, self.harmonics + 1)

    def aligned(self, features: np.ndarray) -> np.ndarray:
        """Phasors (..., K, 3) of ``features`` referenced to the target's fundamental: shifted in
        time so that Σ_a conj(C^target_1,a)·C_1,a is real and positive.

        The features' own reference, arg C_1,x, turns wildly with the action where x's fundamental
        is small (a figure-eight whose x axis carries only the second harmonic): held against a
        fixed θ, a residual in that frame would have no useful derivative. Referenced to the
        fundamental the target asks for, it is smooth wherever the path is near the target."""
        p = features_to_phasors(features)
        z = np.sum(np.conj(self.phasors[0]) * p[..., 0, :], axis=-1)
        rho = np.angle(z)[..., None, None]  # 0 where z is 0: the features' own frame
        return p * np.exp(-1j * self._k[:, None] * rho)

    def shifted(self, features: np.ndarray, theta: float) -> np.ndarray:
        """:meth:`aligned` phasors (..., K, 3) of ``features`` shifted by θ."""
        return self.aligned(features) * np.exp(1j * self._k * theta)[:, None]

    def __call__(self, features: np.ndarray, theta: float) -> np.ndarray:
        """r (..., 6K) at shift θ (rad of the fundamental)."""
        d = (self.shifted(features, theta) - self.phasors) / math.sqrt(2.0)
        return np.concatenate([d.real.reshape(d.shape[:-2] + (-1,)), d.imag.reshape(d.shape[:-2] + (-1,))], axis=-1)

    def theta_derivative(self, features: np.ndarray, theta: float) -> np.ndarray:
        """dr/dθ (6K,) at θ."""
        d = 1j * self._k[:, None] * self.shifted(features, theta) / math.sqrt(2.0)
        return np.concatenate([d.real.ravel(), d.imag.ravel()])

    def best_theta(self, features: np.ndarray) -> float:
        """The shift of ``features``' path that brings it closest to the target's."""
        z = np.sum(np.conj(self.phasors) * self.aligned(features), axis=1)
        return best_shift(z)

    def rms(self, features: np.ndarray) -> float:
        """RMS distance (m) of the two centred paths at the best time shift."""
        r = self(features, self.best_theta(features))
        return float(np.sqrt(r @ r))

    def per_harmonic(self, features: np.ndarray, theta: float) -> np.ndarray:
        """RMS distance (m) of each harmonic k = 1..K at shift θ: (K,)."""
        d = self.shifted(features, theta) - self.phasors
        return np.sqrt(0.5 * np.sum(np.abs(d) ** 2, axis=1))


def jacobian(
    model: Model, coords: Coordinates, residual: PathResidual, v: np.ndarray, theta: float, r: np.ndarray
) -> np.ndarray:
    """dr/dv (6K, m) in the solver's coordinates by forward differences, one batch of m model
    evaluations, θ held."""
    m = len(v)
    step = np.full(m, FD_STEP)
    step[(v + step > 1.0) & coords.bounded] *= -1.0  # stay inside the box at its top
    probes = np.repeat(v[None, :], m, axis=0)
    probes[np.arange(m), np.arange(m)] += step
    features = model(coords.to_action(probes))
    return ((residual(features, theta) - r) / step[:, None]).T
