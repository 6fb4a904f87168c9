"""Use the workspace trials: fit the policy's actors to the (action, features) pairs of SD.

The workspace measurement is a set of true transitions, each saying which action reaches which
features. Before CACLA starts (``softarm-experiment --init workspace``), the actors are fitted
to them by ridge-regularised least squares on the RBF features of the achieved features::

    θA = 0.5 + Φᵀ α,   (Φ Φᵀ + λ I) α = U − 0.5        (U: unit-box actions, Φ: (N, M) features)

i.e. min ‖Φ θA − U‖² + λ ‖θA − 0.5‖²: the actors shrink toward the box centre (CACLA's start)
where no pair says otherwise. With N ≤ M pairs the N × N (dual) system is the smaller one;
with more pairs than features the M × M normal system is solved instead. λ is ``ridge`` times
the mean diagonal of Φ Φᵀ, so it does not depend on the RBF resolution.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .policy import Policy

DEFAULT_RIDGE = 1e-3
INIT_CHOICES = ("none", "workspace")


def fit_actor(
    policy: Policy, actions: np.ndarray, features: np.ndarray, ridge: float = DEFAULT_RIDGE, critic: float | None = None
) -> np.ndarray:
    """Write the least-squares fit of the unit-box ``actions`` (N, n) on φ(``features``) (N, 5)
    into ``policy``'s actor weights; ``critic``: also set every critic weight to it (V(s) = it,
    since φ sums to 1). Pairs whose features lie outside the state box are used clipped, as the
    encoder sees them. Returns the fit's residuals in the unit box (N, n)."""
    actions = np.asarray(actions, dtype=float)
    features = np.asarray(features, dtype=float)
    if actions.ndim != 2 or actions.shape[1] != policy.actions.size or len(actions) != len(features):
        raise ValueError(
            f"need (N, {policy.actions.size}) actions and (N, 5) features, got {actions.shape} and {features.shape}"
        )
    if not (np.isfinite(ridge) and ridge > 0.0):
        raise ValueError(f"ridge must be a finite number > 0, got {ridge!r}")
    ok = np.all(np.isfinite(features), axis=1) & np.all(np.isfinite(actions), axis=1)
    targets = np.clip(policy.actions.to_unit(actions[ok]), 0.0, 1.0) - 0.5
    phi = policy.agent.features(features[ok])
    n, m = phi.shape
    if n <= m:
        gram = phi @ phi.T
        gram[np.diag_indices_from(gram)] += ridge * np.trace(gram) / n
        weights = 0.5 + phi.T @ scipy.linalg.solve(gram, targets, assume_a="pos")
    else:
        normal = phi.T @ phi
        normal[np.diag_indices_from(normal)] += ridge * np.trace(normal) / m
        weights = 0.5 + scipy.linalg.solve(normal, phi.T @ targets, assume_a="pos")
    policy.agent.actor_weights = weights
    if critic is not None:
        policy.agent.critic_weights = np.full(m, float(critic))
    return np.clip(phi @ weights, 0.0, 1.0) - 0.5 - targets
