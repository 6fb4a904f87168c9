"""CACLA as a :class:`~softarm_learner.learner.Learner`: the trained policy, and its file.

The policy is the RBF layout, state normalisation, action box, reward ranges, the arm layout it
drives, the weights and a version. The file is a NumPy ``.npz`` (no pickles) with a JSON header,
written atomically: a crash mid-save leaves the previous policy intact. Version 2 stores the
arm layout; version 1 files (before N modules) load as the one-module arm.

A file is bounded before it is read and its weights are judged once they are
(:mod:`~softarm_learner.policy_limits`): float weights whose outputs stay near the action box.
A policy that would be refused on loading is not saved either.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np

from softarm_core.layout import SINGLE_MODULE, ArmLayout

from .cacla import CACLA
from .header_npz import read_header_npz, shorten, write_header_npz
from .learner import Episode, Learner, LearnSettings, Proposal
from .policy_limits import MAX_MODULES, POLICY_LIMITS, output_problem
from .rbf import RBFEncoder
from .reward import TargetReward
from .spaces import ActionSpace, StateSpace

FORMAT = "softarm-policy"
VERSION = 2
READABLE_VERSIONS = (1, 2)


class PolicyError(ValueError):
    """A policy file is missing, malformed, of an unknown version or of another arm."""


@dataclass
class Policy(Learner):
    """CACLA's critic and actors over an RBF encoding of the target, for one arm layout."""

    agent: CACLA
    actions: ActionSpace
    amplitude_ranges: np.ndarray  # D(Ax), D(Ay), D(Az) of the workspace, for the reward
    metadata: dict = field(default_factory=dict)
    layout: ArmLayout = SINGLE_MODULE

    def __post_init__(self) -> None:
        if not self.actions.fits(self.layout):
            raise ValueError(
                f"action box of {self.actions.size} components does not fit {self.layout.describe()} "
                f"({self.layout.action_size})"
            )
        if self.agent.actor_weights.shape[1] != self.actions.size:
            raise ValueError(f"{self.agent.actor_weights.shape[1]} actors for {self.actions.size} action components")

    @property
    def states(self) -> StateSpace:
        return self.agent.encoder.space

    def predict(self, targets: np.ndarray) -> np.ndarray:
        """The actor's action (SI units) for target features (..., 5)."""
        return self.actions.from_unit(self.agent.actor(self.agent.features(targets)))

    def episode(self, target: np.ndarray, settings: LearnSettings, last_reward: float | None = None) -> Episode:
        return CACLAEpisode(
            self,
            np.asarray(target, dtype=float),
            settings,
            settings.initial_reward if last_reward is None else last_reward,
        )

    def snapshot(self) -> object:
        return self.agent.actor_weights.copy(), self.agent.critic_weights.copy()

    def restore(self, snapshot: object) -> None:
        actor, critic = cast(tuple[np.ndarray, np.ndarray], snapshot)
        np.copyto(self.agent.actor_weights, actor)  # in place: the agent's arrays stay the ones it owns
        np.copyto(self.agent.critic_weights, critic)

    def weights_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.agent.actor_weights)) and np.all(np.isfinite(self.agent.critic_weights)))

    def describe(self) -> str:
        enc = self.agent.encoder
        return f"{enc.size} RBF features ({enc.centers}/dim)"

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        for what, w in (("actor", self.agent.actor_weights), ("critic", self.agent.critic_weights)):
            if not np.all(np.isfinite(w)):  # a diverged policy must not replace a good file
                raise PolicyError(f"not saving the policy to {path}: its {what} weights are non-finite")
        if why := output_problem(self.agent):  # nor one this build would refuse to load
            raise PolicyError(f"not saving the policy to {path}: {why}")
        enc = self.agent.encoder
        header = {
            "format": FORMAT,
            "version": VERSION,
            "layout": self.layout.to_dict(),
            "rbf": {"centers": int(enc.centers), "width": float(enc.width)},
            "state_space": {"low": list(enc.space.low), "width": list(enc.space.width)},
            "action_space": {"low": list(self.actions.low), "high": list(self.actions.high)},
            "amplitude_ranges": [float(v) for v in self.amplitude_ranges],
            "metadata": self.metadata,
        }
        return write_header_npz(path, header, actor=self.agent.actor_weights, critic=self.agent.critic_weights)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Policy:
        """The policy in ``path``; PolicyError naming the file and the reason if it is not one."""
        path = Path(path)
        header, arrays = read_header_npz(
            path, "policy", FORMAT, READABLE_VERSIONS, ("actor", "critic"), PolicyError, POLICY_LIMITS
        )
        try:
            policy = cls._from_file(header, arrays["actor"], arrays["critic"])
            if why := output_problem(policy.agent):
                raise ValueError(why)
            return policy
        except KeyError as exc:
            raise PolicyError(shorten(f"{path} is not a valid policy: header field {exc} missing")) from exc
        except (TypeError, ValueError, AttributeError, IndexError, OverflowError) as exc:
            raise PolicyError(shorten(f"{path} is not a valid policy: {exc}")) from exc

    @classmethod
    def _from_file(cls, header: dict, actor: np.ndarray, critic: np.ndarray) -> Policy:
        layout = ArmLayout.from_dict(header["layout"]) if "layout" in header else SINGLE_MODULE
        if layout.n_modules > MAX_MODULES:
            raise ValueError(f"{layout.n_modules} modules, more than the {MAX_MODULES} a policy may drive")
        space = StateSpace(
            tuple(_numbers(header["state_space"]["low"], "state_space low", 5)),
            tuple(_numbers(header["state_space"]["width"], "state_space width", 5)),
        )
        centers, width = header["rbf"]["centers"], _numbers([header["rbf"]["width"]], "rbf width", 1)[0]
        if not isinstance(centers, int) or isinstance(centers, bool):
            raise ValueError(f"rbf centers must be an integer, got {centers!r}")
        encoder = RBFEncoder(space, centers, float(width))
        n = layout.action_size
        actions = ActionSpace(
            tuple(_numbers(header["action_space"]["low"], "action_space low", n)),
            tuple(_numbers(header["action_space"]["high"], "action_space high", n)),
        )
        ranges = _numbers(header["amplitude_ranges"], "amplitude_ranges", 3)
        if np.any(ranges <= 0.0):
            raise ValueError(f"amplitude_ranges must be > 0 (the reward divides by them), got {ranges.tolist()}")
        metadata = header.get("metadata", {})
        if not isinstance(metadata, dict):
            raise ValueError(f"metadata must be a JSON object, got {type(metadata).__name__}")
        agent = CACLA(encoder, actions.size, actor=_weights(actor, "actor"), critic=_weights(critic, "critic"))
        return cls(agent, actions, ranges, metadata, layout)


def policy_file_problem(path: Path) -> str:
    """Why an existing file is not a softarm policy file ('' = it is one): a regular file within
    the size limit whose header names the policy format (its weights are not read)."""
    try:
        read_header_npz(path, "policy", FORMAT, READABLE_VERSIONS, (), PolicyError, POLICY_LIMITS)
    except PolicyError as exc:
        return str(exc)
    return ""


def _numbers(value: object, what: str, size: int) -> np.ndarray:
    """A header list of ``size`` finite JSON numbers (a string of digits is not one)."""
    if (
        not isinstance(value, list)
        or len(value) != size
        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    ):
        raise ValueError(f"{what} must be a list of {size} numbers, got {str(value)[:80]}")
    arr = np.array(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr.tolist()}")
    return arr


def _weights(arr: np.ndarray, what: str) -> np.ndarray:
    """Stored weights: a float array of finite values (shapes are CACLA's check). Integers are not
    weights a policy saves: an int8 array is a file of another kind, however it converts."""
    if arr.dtype.kind != "f":
        raise ValueError(f"{what} weights must be floating point, got dtype {arr.dtype}")
    bad = int(np.count_nonzero(~np.isfinite(arr)))
    if bad:
        raise ValueError(f"{what} weights are non-finite ({bad} of {arr.size} values NaN or inf)")
    return arr


class CACLAEpisode(Episode):
    """CACLA trials on one target (docs/DESIGN.md §8): Gaussian exploration around the actor with σ(R) of
    the last reward; critic update with δ = R − V(s); actor update toward the trial when δ > 0;
    with hindsight, an actor update toward the trial at the features it achieved.

    This is the training loop's hot path (one propose/observe per trial), so what is fixed for
    the episode (φ of the target, ‖φ‖², the reward's target) is computed once, the achieved
    features' unit coordinates serve both the box check and their encoding, one fused
    :meth:`CACLA.step` does a trial's three moves, and the actor output at the target comes
    from the previous step instead of another pass over the weights."""

    def __init__(self, policy: Policy, target: np.ndarray, settings: LearnSettings, last_reward: float) -> None:
        self.policy, self.target, self.settings = policy, target, settings
        self.last_reward = float(last_reward)
        agent, space = policy.agent, policy.states
        # φ of the target and beside it the φ̂ of a trial's achieved features: CACLA.step
        # takes both as one Fortran-order (M, 2) array.
        self._phis = np.empty((agent.encoder.size, 2), order="F")
        self._phi = self._phis[:, 0]
        unit = space.unit_one(target)
        agent.encoder.encode_unit(unit, out=self._phi)
        self._norm = float(self._phi @ self._phi)
        self._reward = TargetReward(target, policy.amplitude_ranges)
        # φ·[θA θV], kept up to date by observe. Not read here: a previous session may still be
        # making its last update (learner_node creates the next session meanwhile).
        self._outputs: list[float] | None = None

    @property
    def sigma(self) -> float:
        return self.settings.exploration.sigma(self.last_reward)

    def propose(self, rng: np.random.Generator, explore: bool = True) -> Proposal:
        if self._outputs is None:
            self._outputs = self.policy.agent.outputs(self._phi).tolist()
        # clip_unit of the actor outputs; a conditional clips a float ~4x faster than min(max())
        mean = [0.0 if y < 0.0 else 1.0 if y > 1.0 else y for y in self._outputs[:-1]]
        if explore:
            sigma = self.sigma
            # CACLA.explore's numbers, for a handful of floats without numpy's per-call cost
            noise = rng.standard_normal(len(mean)).tolist()
            unit = [0.0 if (x := m + sigma * z) < 0.0 else 1.0 if x > 1.0 else x for m, z in zip(mean, noise)]
        else:
            sigma, unit = 0.0, mean
        return Proposal(self.policy.actions.from_unit_one(unit), np.array(unit), sigma)

    def observe(self, proposal: Proposal, achieved: np.ndarray, learn: bool = True) -> float:
        achieved = np.asarray(achieved, dtype=float)
        r = self._reward(achieved)
        if learn:
            agent, rate = self.policy.agent, self.settings.rate
            phis = self._phi
            if self.settings.hindsight:
                space = self.policy.states
                unit = space.unit_one(achieved)
                if space.contains_unit(unit, tolerance=0.0):  # = policy.knows(achieved, 0.0)
                    agent.encoder.encode_unit(unit, out=self._phis[:, 1])
                    phis = self._phis
            _, self._outputs = agent.step(phis, self._norm, proposal.unit, r, critic_rate=rate, actor_rate=rate)
        self.last_reward = r
        return r
