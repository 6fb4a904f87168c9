"""The one interface every learning algorithm offers the learning loop (cf. Stable-Baselines3's
``BaseAlgorithm``: learn/predict/save/load), sized from the arm's layout.

A :class:`Learner` maps target features to CPG actions. Learning happens in episodes, one per
target presentation (γ = 0: every trial is a one-step episode)::

    episode = learner.episode(target, settings, last_reward)
    proposal = episode.propose(rng, explore=True)     # the action to try
    reward = episode.observe(proposal, achieved)      # what the arm did with it; learns

The loop that drives episodes through a plant (the batch experiment, learner_node) is
:mod:`softarm_learner.target_session`; it knows nothing about how an algorithm learns.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import NamedTuple

import numpy as np

from softarm_core.layout import ArmLayout

from .cacla import Exploration
from .reward import WORST_REWARD, reward
from .spaces import ActionSpace, StateSpace


class Refine(StrEnum):
    """How a learn session picks its trials after the first: CACLA's Gaussian exploration, or
    Broyden/Levenberg–Marquardt steps from the policy's inverse map (softarm_learner/refine.py).
    The values are what parameters and files say."""

    CACLA = "cacla"
    BROYDEN = "broyden"


REFINERS = tuple(r.value for r in Refine)


@dataclass
class LearnSettings:
    """Hyper-parameters of one episode (learner_node reads them from its parameters per request)."""

    rate: float = 0.1
    exploration: Exploration = field(default_factory=Exploration)
    hindsight: bool = True
    initial_reward: float = WORST_REWARD  # σ of the first trial: a request knows no reward yet
    refine: Refine = Refine.CACLA  # (or its string) the session picks the episode: refine.start_episode
    # A learn session's iteration 1 is the policy's mean (σ = 0, as reproduce), and later
    # exploring trials take σ(R) of the best reward so far, not of the last. The batch
    # experiment turns it off: the paper's σ is of the target's last reward.
    reproduce_first: bool = True

    def __post_init__(self) -> None:
        if self.refine not in REFINERS:
            raise ValueError(f"refine must be one of {', '.join(REFINERS)}, got {self.refine!r}")
        self.refine = Refine(self.refine)


class Proposal(NamedTuple):
    """One action to try: SI units as published, its unit-box form and the exploration σ."""

    action: np.ndarray
    unit: np.ndarray
    sigma: float


class Episode(ABC):
    """Trials on one target; keeps what the algorithm needs between them (encoded target, last R)."""

    target: np.ndarray
    last_reward: float

    @property
    @abstractmethod
    def sigma(self) -> float:
        """Exploration σ of the next exploring proposal."""

    @abstractmethod
    def propose(self, rng: np.random.Generator, explore: bool = True) -> Proposal:
        """The next action: the policy's mean (explore=False) or an exploratory trial."""

    @abstractmethod
    def observe(self, proposal: Proposal, achieved: np.ndarray, learn: bool = True) -> float:
        """The features ``achieved`` by ``proposal``: returns the reward and, if ``learn``, updates."""


class Learner(ABC):
    """Target features (5,) → CPG action (2n − 1,) for the arm of :attr:`layout`."""

    layout: ArmLayout
    actions: ActionSpace
    amplitude_ranges: np.ndarray  # D(Ax), D(Ay), D(Az) of the workspace: the reward's scale
    metadata: dict

    @property
    @abstractmethod
    def states(self) -> StateSpace:
        """The feature box the learner knows."""

    @abstractmethod
    def predict(self, targets: np.ndarray) -> np.ndarray:
        """Noiseless actions (SI) for targets (..., 5)."""

    @abstractmethod
    def episode(self, target: np.ndarray, settings: LearnSettings, last_reward: float | None = None) -> Episode:
        """Start trials on ``target`` (``last_reward``: of its previous presentation, if any)."""

    @abstractmethod
    def save(self, path: str | os.PathLike) -> Path:
        """Write the learner atomically (a crash leaves the previous file intact)."""

    @classmethod
    @abstractmethod
    def load(cls, path: str | os.PathLike) -> Learner:
        """Read a file written by :meth:`save`; raise a ValueError subclass naming what is wrong."""

    @abstractmethod
    def snapshot(self) -> object:
        """An opaque copy of everything learning changes, for :meth:`restore`."""

    @abstractmethod
    def restore(self, snapshot: object) -> None:
        """Undo the learning since :meth:`snapshot` returned ``snapshot``."""

    @abstractmethod
    def weights_finite(self) -> bool:
        """Whether everything learning changes is finite (an update can overflow)."""

    def describe(self) -> str:
        """What the learner is made of, for a log line."""
        return type(self).__name__

    def knows(self, targets: np.ndarray, tolerance: float = 0.1) -> np.ndarray:
        """Whether targets lie in the workspace box the learner was trained on (± tolerance)."""
        return self.states.contains(targets, tolerance)

    def reward(self, target: np.ndarray, achieved: np.ndarray) -> np.ndarray:
        return reward(target, achieved, self.amplitude_ranges)

    def check_layout(self, layout: ArmLayout) -> None:
        """Raise ValueError unless this learner drives an arm of ``layout``'s structure."""
        if not self.layout.same_structure(layout):
            raise ValueError(f"the policy is for {self.layout.describe()}, but the graph runs {layout.describe()}")
