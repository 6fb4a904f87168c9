"""Continuous Actor-Critic Learning Automaton for one-step episodes (docs/DESIGN.md §8, paper eqs. 8–12).

One linear critic V(s) = θV·φ(s) and five linear actors Ac(s) = θAc·φ(s) in the unit action
box. With γ = 0, δ = R − V(s). Two choices beyond the paper, both documented in the README:

* Normalised steps: updates are divided by ‖φ(s)‖², so a learning rate α moves V(s) (or Ac(s))
  a fraction α of the way to its target whatever the RBF resolution (NLMS). With a normalised
  5-D RBF grid ‖φ‖² is ~1e-3, and an unnormalised α = 0.1 would barely move anything.
* Hindsight: a trial with action a that produced features ŝ says which action reaches ŝ, so the
  actors also take a supervised step toward a at ŝ. The step is unconditional — goal babbling,
  not CACLA's δ > 0 rule (no critic value is computed or checked for it). Every trial thereby
  teaches the actors the inverse map where the arm actually went.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.blas import dgemm, dger

from .rbf import RBFEncoder


@dataclass(frozen=True)
class Exploration:
    """σ(R) = h / (1 + exp(c·(R + b))) in unit-box action units (paper eq. 12).

    The trial error is about 2σ per component near a solution, so σ must fall well below the
    early-stop threshold as R → 0: with these defaults σ(−0.5) ≈ 0.19, σ(−0.1) ≈ 0.02,
    σ(−0.02) ≈ 0.004.
    """

    h: float = 0.2
    b: float = 0.2
    c: float = 22.0

    def __post_init__(self) -> None:
        for name in ("h", "b", "c"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"exploration constant {name} must be > 0, got {value!r}")

    def sigma(self, last_reward: float) -> float:
        z = self.c * (last_reward + self.b)
        z = -50.0 if z < -50.0 else 50.0 if z > 50.0 else z  # np.clip's value, for a scalar
        return float(self.h / (1.0 + np.exp(z)))  # np.exp, not math.exp: the same last bits as before


class CACLA:
    """Critic and actor weights over an RBF encoder; actions live in the unit box [0, 1]^5."""

    def __init__(
        self, encoder: RBFEncoder, n_actions: int = 5, actor: np.ndarray | None = None, critic: np.ndarray | None = None
    ) -> None:
        self.encoder = encoder
        m = encoder.size
        # Start every actor at the centre of its range and the critic at a pessimistic −1.
        actor = np.full((m, n_actions), 0.5) if actor is None else np.asarray(actor, dtype=float)
        critic = np.full(m, -1.0) if critic is None else np.asarray(critic, dtype=float)
        if actor.shape != (m, n_actions) or critic.shape != (m,):
            raise ValueError(
                f"weights do not match the RBF layout ({m} features): actor {actor.shape}, critic {critic.shape}"
            )
        # Actors and critic as the columns of one Fortran-order array: a trial's step reads and
        # updates all of them in one BLAS call each (see step); the public arrays are views of it.
        self._weights = np.empty((m, n_actions + 1), order="F")
        self._weights[:, :n_actions] = actor
        self._weights[:, n_actions] = critic

    @property
    def actor_weights(self) -> np.ndarray:
        """θA (M, actions): a view; assigning to it writes into the weights (shape kept)."""
        return self._weights[:, :-1]

    @actor_weights.setter
    def actor_weights(self, value: np.ndarray) -> None:
        self._weights[:, :-1] = value

    @property
    def critic_weights(self) -> np.ndarray:
        """θV (M,): a view, like :attr:`actor_weights`."""
        return self._weights[:, -1]

    @critic_weights.setter
    def critic_weights(self, value: np.ndarray) -> None:
        self._weights[:, -1] = value

    def features(self, state: np.ndarray) -> np.ndarray:
        return self.encoder.encode(state)

    def actor(self, phi: np.ndarray) -> np.ndarray:
        """Actor output in the unit box for features (..., M)."""
        return clip_unit(phi @ self.actor_weights)

    def value(self, phi: np.ndarray) -> np.ndarray:
        return phi @ self.critic_weights

    def outputs(self, phi: np.ndarray) -> np.ndarray:
        """φ·[θA θV]: the unclipped actor outputs followed by V(s), in one pass over the weights."""
        return phi @ self._weights

    def explore(self, phi: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
        """Gaussian exploration around the actor, clipped to the box."""
        mean = self.actor(phi)
        noise = rng.standard_normal(mean.shape)
        noise *= sigma
        noise += mean
        return clip_unit(noise)

    def update(
        self,
        phi: np.ndarray,
        action: np.ndarray,
        reward: float,
        critic_rate: float,
        actor_rate: float,
        norm: float | None = None,
    ) -> float:
        """One CACLA step for a single transition; returns δ. ``norm``: ‖φ‖², if the caller
        keeps it (an episode's target φ is the same for all its trials)."""
        norm = float(phi @ phi) if norm is None else norm
        step = phi / norm
        delta = float(reward - self.value(phi))
        step *= critic_rate * delta
        self.critic_weights += step
        if delta > 0.0:
            self._move_actor(phi, action, actor_rate, norm)
        return delta

    def hindsight(self, phi_achieved: np.ndarray, action: np.ndarray, actor_rate: float) -> None:
        """Supervised actor step toward ``action`` at the achieved features (goal babbling; no δ test)."""
        self._move_actor(phi_achieved, action, actor_rate, float(phi_achieved @ phi_achieved))

    def _move_actor(self, phi: np.ndarray, action: np.ndarray, rate: float, norm: float) -> None:
        # Unclipped output: the box clip must not hide how far the weights are from the target.
        error = np.asarray(action, dtype=float) - phi @ self.actor_weights
        dger(rate / norm, phi, error, a=self.actor_weights, overwrite_a=True)

    def step(
        self, phis: np.ndarray, norm: float, action: np.ndarray, reward: float, critic_rate: float, actor_rate: float
    ) -> tuple[float, list[float]]:
        """:meth:`update` at φ and, if ``phis`` = [φ φ̂] (M, 2) in Fortran order rather than φ (M,),
        :meth:`hindsight` at φ̂ after it: the same steps (to rounding) in one read and one
        rank-2 write of the weights instead of three matrix-vector passes and three updates.

        ``norm`` is ‖φ‖². Returns δ and φ·[θA θV] after the step (:meth:`outputs`, which the
        episode's next proposal needs), from the moves' known effect instead of another pass.
        The per-component arithmetic is on a handful of floats: plain Python, not numpy calls.
        """
        w = self._weights
        a = np.asarray(action, dtype=float).tolist()
        hindsight = phis.ndim == 2
        if hindsight:
            out, out_hat = (phis.T @ w).tolist()  # φ·W and φ̂·W in one pass
            cross, norm_hat = (phis[:, 1] @ phis).tolist()  # φ̂·φ, φ̂·φ̂
        else:
            out = (phis @ w).tolist()
        delta = float(reward - out[-1])
        # What the step adds to the weights per unit of φ (row 0) and of φ̂ (row 1).
        if delta > 0.0:  # unclipped outputs: the box clip must not hide how far the weights are
            c = actor_rate / norm
            row = [c * (ai - yi) for ai, yi in zip(a, out)]
        else:
            row = [0.0] * len(a)
        row.append(critic_rate * delta / norm)
        if not hindsight:
            dger(1.0, phis, np.array(row), a=w, overwrite_a=True)
            return delta, [y + norm * r for y, r in zip(out, row)]
        # φ̂·W after the first move is φ̂·W + (φ̂·φ)·row: no second pass needed.
        c = actor_rate / norm_hat
        row_hat = [c * (ai - (yi + cross * r)) for ai, yi, r in zip(a, out_hat, row)]
        row_hat.append(0.0)
        dgemm(1.0, phis, np.array([row, row_hat]), 1.0, w, overwrite_c=True)
        return delta, [y + norm * r + cross * rh for y, r, rh in zip(out, row, row_hat)]


def clip_unit(x: np.ndarray) -> np.ndarray:
    """np.clip(x, 0, 1) in place on a fresh float array: the same values without np.clip's overhead."""
    np.maximum(x, 0.0, out=x)
    np.minimum(x, 1.0, out=x)
    return x
