"""What one learning trial is: a plant turns a CPG action into the features the arm draws.

A :class:`Plant` is anything that does one trial on an arm: the closed-form steady state
(``softarm_sim.plant.ExactPlant``), the streaming loop of CPG, arm, tracker and estimator
(``StreamingPlant``, ``TwinPlant``), or the node graph as learner_node sees it. Every learning
loop, the batch experiment's and the node's, talks to a plant through this interface only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .layout import ArmLayout


class Plant(Protocol):
    """One trial: apply an action (2n − 1,), return the settled features (5,) (NaN: no measurement)."""

    layout: ArmLayout

    def measure_one(self, action: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class TrackerSample:
    """One tracker reading: the time it is delivered, position (m) and quaternion (x, y, z, w)."""

    stamp: float
    position: np.ndarray
    orientation: np.ndarray


class StreamingArm(Protocol):
    """What a streaming plant drives: hold ``command`` (tendon shortenings, m) until t, return the
    tracker samples due by then."""

    def advance(self, t: float, command: np.ndarray) -> list[TrackerSample]: ...


class FeatureEstimator(Protocol):
    """What a streaming plant reads (softarm_estimator's estimators are ones): tip positions in,
    features and how settled they are out."""

    features: np.ndarray | None
    settledness: float

    def update(self, t: float, p: np.ndarray) -> None: ...
    def reset(self) -> None: ...
