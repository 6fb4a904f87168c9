"""Broyden / Levenberg–Marquardt refinement of one target, as an :class:`~softarm_learner.learner.Episode`.

A learn request on an arm that is not quite the model: the policy's guess is close, and what is
missing is a few well-aimed corrections, not Gaussian exploration. The episode

1. proposes the learner's own prediction first (iteration 1 is the reproduce trial);
2. takes its starting Jacobian d features / d action from the learner's inverse map (finite
   differences of the actor d action / d features, inverted by pseudo-inverse): no arm trials;
3. steps by damped Gauss–Newton (Levenberg–Marquardt) from the best action so far, inside the
   unit action box (components that would leave it are held at the bound and the rest re-solved);
   the damping λ shrinks after an improving trial and grows after a worse one;
4. corrects the Jacobian with Broyden's rank-1 update from every trial, good or bad.

The residual is the reward's: amplitudes scaled by 3/sqrt(Σ D(Ak)²), phases compared on the
circle (wrapped) and halved (1 − cos Δφ)/2 = sin²(Δφ/2) ≈ (Δφ/2)², so ‖e‖ tracks the error |R|.

Every trial also teaches the learner through its own episode (``teacher``; for the CACLA policy
its :class:`~softarm_learner.policy.CACLAEpisode`: CACLA's update and the hindsight step), so
adapting one target improves the map around it.

:func:`start_episode` is the one place that picks the episode for ``LearnSettings.refine``.
"""

from __future__ import annotations

import math

import numpy as np

from softarm_core.features import wrap_angle

from .learner import Episode, Learner, LearnSettings, Proposal, Refine
from .reward import TargetReward

# Finite-difference step of the inverse map: this share of each state-box width (the RBF
# centres are 1/4 of a width apart, their σ 1/5: the step resolves the map's slope, not noise).
FD_STEP = 0.02
RCOND = 1e-3  # pseudo-inverse cut-off, relative to the largest singular value
LAMBDA_START, LAMBDA_MIN, LAMBDA_MAX = 1e-2, 1e-6, 1e6
LAMBDA_DOWN, LAMBDA_UP = 3.0, 4.0
MAX_STEP = 0.25  # largest change of one action component per trial (unit box): a trust region
MIN_STEP = 1e-6  # a smaller step would repeat the best action: explore around it instead
# Damping this high means several trials in a row made things worse: the local model is stuck
# (a local minimum of the linear model, a wrong direction Broyden never probes). One trial
# explores around the best action with σ(R) of its reward (a new direction for Broyden), then
# LM resumes at the starting damping.
LAMBDA_STALL = 1.0


def start_episode(
    learner: Learner, target: np.ndarray, settings: LearnSettings, last_reward: float | None = None
) -> Episode:
    """The learn episode ``settings.refine`` asks for: the learner's own (``cacla``), or Broyden
    steps that teach the learner through its own episode (``broyden``)."""
    episode = learner.episode(target, settings, last_reward)
    if settings.refine == Refine.BROYDEN and not isinstance(episode, BroydenEpisode):
        episode = BroydenEpisode(learner, target, settings, episode.last_reward, teacher=episode)
    return episode


def residual_scale(amplitude_ranges: np.ndarray) -> np.ndarray:
    """Per feature, what turns a feature difference into the residual (5,)."""
    amp = 3.0 / math.sqrt(float(np.sum(np.asarray(amplitude_ranges, dtype=float) ** 2)))
    return np.array([amp, amp, amp, 0.5, 0.5])


def residual(target: np.ndarray, achieved: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """e = scale · (target − achieved), phases wrapped to (−π, π] first."""
    d = np.asarray(target, dtype=float) - np.asarray(achieved, dtype=float)
    d[..., 3:] = wrap_angle(d[..., 3:])
    return d * scale


def inverse_jacobian(learner: Learner, target: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """d unit action / d residual coordinates z = scale · features at ``target`` (n, 5).

    A learner may offer it itself (``inverse_jacobian(target, scale)``, e.g. a local-linear fit);
    otherwise central differences of its inverse map, for the CACLA policy of the unclipped
    actor (a clipped component would hide how the map turns)."""
    own = getattr(learner, "inverse_jacobian", None)
    if own is not None:
        return np.asarray(own(target, scale), dtype=float)
    target = np.asarray(target, dtype=float)
    h = FD_STEP * np.asarray(learner.states.width, dtype=float)
    states = np.repeat(target[None, :], 10, axis=0)
    states[np.arange(5), np.arange(5)] += h
    states[5 + np.arange(5), np.arange(5)] -= h
    agent = getattr(learner, "agent", None)
    if agent is not None:  # the CACLA policy
        units = agent.features(states) @ agent.actor_weights
    else:
        units = learner.actions.to_unit(learner.predict(states))
    return ((units[:5] - units[5:]) / (2.0 * h * scale)[:, None]).T


class BroydenEpisode(Episode):
    """Levenberg–Marquardt steps with Broyden Jacobian updates on one target (module docstring)."""

    def __init__(
        self,
        learner: Learner,
        target: np.ndarray,
        settings: LearnSettings,
        last_reward: float,
        teacher: Episode | None = None,
        start: np.ndarray | None = None,
        inverse: np.ndarray | None = None,
    ) -> None:
        """``start``: the first unit action (default: the learner's prediction); ``inverse``:
        d unit action / d z at the target (default: :func:`inverse_jacobian`)."""
        self.learner, self.settings, self.teacher = learner, settings, teacher
        self.target = np.asarray(target, dtype=float)
        self.last_reward = float(last_reward)
        self._scale = residual_scale(learner.amplitude_ranges)
        self._reward = TargetReward(self.target, learner.amplitude_ranges)
        self._start = (
            learner.actions.to_unit(learner.predict(self.target)) if start is None else np.asarray(start, dtype=float)
        )
        self._inverse = inverse
        self.jacobian: np.ndarray | None = None  # d z / d unit action (5, n), built at the first step
        self.damping = LAMBDA_START
        self._best: tuple[np.ndarray, np.ndarray, float] | None = None  # unit action, residual, error
        self._sigma = 0.0

    @property
    def sigma(self) -> float:
        return self._sigma

    def propose(self, rng: np.random.Generator, explore: bool = True) -> Proposal:
        self._sigma = 0.0
        if self._best is None:
            unit = np.clip(self._start, 0.0, 1.0)
        elif not explore:
            unit = self._best[0].copy()
        else:
            unit = self._step(rng)
        return Proposal(self.learner.actions.from_unit(unit), unit, self._sigma)

    def observe(self, proposal: Proposal, achieved: np.ndarray, learn: bool = True) -> float:
        achieved = np.asarray(achieved, dtype=float)
        r = self._reward(achieved)
        e = residual(self.target, achieved, self._scale)
        u = np.asarray(proposal.unit, dtype=float)
        if self._best is None:
            self._best = (u.copy(), e, -r)
        else:
            base, e_base, best_error = self._best
            if self.jacobian is not None:  # Broyden: make J map this trial's step to its change
                du = u - base
                dd = float(du @ du)
                if dd > 1e-12:
                    dz = e_base - e  # z = scale·features, e = z* − z
                    self.jacobian += np.outer(dz - self.jacobian @ du, du) / dd
            if -r < best_error:
                self._best = (u.copy(), e, -r)
                self.damping = max(self.damping / LAMBDA_DOWN, LAMBDA_MIN)
            else:
                self.damping = min(self.damping * LAMBDA_UP, LAMBDA_MAX)
        if learn and self.teacher is not None:
            self.teacher.observe(proposal, achieved, learn=True)
        self.last_reward = r
        return r

    # --- internals --------------------------------------------------------------------------
    def _initial_jacobian(self) -> np.ndarray:
        g = self._inverse if self._inverse is not None else inverse_jacobian(self.learner, self.target, self._scale)
        return np.linalg.pinv(np.asarray(g, dtype=float), rcond=RCOND)

    def _step(self, rng: np.random.Generator) -> np.ndarray:
        """The damped Gauss–Newton step from the best action, held inside the unit box."""
        if self.jacobian is None:
            self.jacobian = self._initial_jacobian()
        u, e, _ = self._best  # type: ignore[misc]  # propose() steps only once observe() set a best
        delta = box_lm_step(self.jacobian, e, u, self.damping)
        biggest = float(np.max(np.abs(delta))) if delta.size else 0.0
        if biggest > MAX_STEP:
            delta *= MAX_STEP / biggest  # u and u + delta lie in the box, so does every point between
        if biggest < MIN_STEP or not np.all(np.isfinite(delta)) or self.damping >= LAMBDA_STALL:
            # Nothing left to step along (a degenerate Jacobian, the box's corner) or stuck: look
            # around the best action with CACLA's σ of its reward instead of repeating it.
            self.damping = LAMBDA_START
            self._sigma = self.settings.exploration.sigma(-self._best[2])  # type: ignore[index]  # as above
            return np.clip(u + self._sigma * rng.standard_normal(u.shape), 0.0, 1.0)
        return np.clip(u + delta, 0.0, 1.0)


def box_lm_step(jacobian: np.ndarray, e: np.ndarray, u: np.ndarray, damping: float) -> np.ndarray:
    """δ minimising ‖e − J δ‖² + λ‖D δ‖² (D² = diag(JᵀJ), Marquardt's scaling) with u + δ in [0, 1]ⁿ:
    components that would leave the box are held at the bound and the others solved again."""
    n = len(u)
    delta = np.zeros(n)
    free = np.ones(n, dtype=bool)
    jtj_diag = np.sum(jacobian * jacobian, axis=0)
    floor = 1e-9 * max(float(jtj_diag.max()), 1e-12)
    for _ in range(n):
        j = jacobian[:, free]
        rhs = e - jacobian[:, ~free] @ delta[~free]
        a = j.T @ j
        a[np.diag_indices_from(a)] += damping * (jtj_diag[free] + floor)
        try:
            delta[free] = np.linalg.solve(a, j.T @ rhs)
        except np.linalg.LinAlgError:
            delta[free] = np.linalg.lstsq(a, j.T @ rhs, rcond=None)[0]
        trial = u + delta
        out = free & ((trial < 0.0) | (trial > 1.0))
        if not out.any():
            break
        delta[out] = np.clip(trial[out], 0.0, 1.0) - u[out]
        free &= ~out
        if not free.any():
            break
    return delta
