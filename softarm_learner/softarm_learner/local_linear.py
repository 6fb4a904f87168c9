"""The local-linear inverse: the strongest simple baseline, as a :class:`~softarm_learner.learner.Learner`.

It keeps the workspace pairs (action, features) as they were measured. For a target it takes
the k nearest pairs in feature space (amplitudes scaled as the reward scales them,
3/sqrt(Σ D(Ak)²); phases in radians on the circle), fits ``action ≈ a0 + M (s − s*)`` to them
by tricube-weighted least squares, and predicts ``a0`` (clipped to the action box). No
training trials: the workspace measurement is all it uses.

Its learn episode proposes that prediction first and then refines with Broyden/LM steps
(:class:`~softarm_learner.refine.BroydenEpisode`) whose starting Jacobian is the local fit's
``M``, inverted; every trial becomes one more pair (with ``hindsight``), so the same
evaluate() and learn loop run it as they run the CACLA policy.

The file is a NumPy ``.npz`` without pickles: ``header`` (JSON: format ``softarm-local-linear``,
version 1, the arm layout, action box, state box, amplitude ranges, k, metadata), ``actions``
(N, n) and ``features`` (N, 5); written atomically like the policy.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np

from softarm_core.features import wrap_angle
from softarm_core.layout import SINGLE_MODULE, ArmLayout

from .header_npz import read_header_npz, write_header_npz
from .learner import Episode, Learner, LearnSettings, Proposal
from .refine import BroydenEpisode, residual_scale
from .reward import TargetReward
from .spaces import ActionSpace, StateSpace

FORMAT = "softarm-local-linear"
VERSION = 1
DEFAULT_NEIGHBOURS = 30  # 6 coefficients per action component; 30 keeps the fit well posed
RIDGE = 1e-6  # relative to the weighted design's trace: only guards a degenerate neighbourhood


class LocalLinearError(ValueError):
    """A local-linear file is missing, malformed, of an unknown version or of another arm."""


@dataclass
class LocalLinearInverse(Learner):
    """k-nearest-neighbour weighted linear inverse over measured (action, features) pairs."""

    pairs_actions: np.ndarray  # (N, n) SI
    pairs_features: np.ndarray  # (N, 5)
    actions: ActionSpace
    amplitude_ranges: np.ndarray
    space: StateSpace
    layout: ArmLayout = SINGLE_MODULE
    neighbours: int = DEFAULT_NEIGHBOURS
    metadata: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.pairs_actions = np.array(self.pairs_actions, dtype=float).reshape(-1, self.actions.size)
        self.pairs_features = np.array(self.pairs_features, dtype=float).reshape(-1, 5)
        self.amplitude_ranges = np.asarray(self.amplitude_ranges, dtype=float)
        if not self.actions.fits(self.layout):
            raise ValueError(f"action box of {self.actions.size} components does not fit {self.layout.describe()}")
        if len(self.pairs_actions) != len(self.pairs_features):
            raise ValueError(f"{len(self.pairs_actions)} actions for {len(self.pairs_features)} feature sets")
        if not (isinstance(self.neighbours, (int, np.integer)) and self.neighbours >= self.actions.size + 2):
            raise ValueError(f"neighbours must be an integer >= {self.actions.size + 2}, got {self.neighbours!r}")
        if len(self.pairs_actions) < self.neighbours:
            raise ValueError(f"{len(self.pairs_actions)} pairs are fewer than the {self.neighbours} neighbours")
        for what, arr in (("actions", self.pairs_actions), ("features", self.pairs_features)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"pair {what} must be finite")
        self._weights = np.array([3.0 / math.sqrt(float(np.sum(self.amplitude_ranges**2)))] * 3 + [1.0, 1.0])
        self._units = self.actions.to_unit(self.pairs_actions)

    @classmethod
    def from_workspace(
        cls,
        actions: np.ndarray,
        features: np.ndarray,
        action_space: ActionSpace,
        amplitude_ranges: np.ndarray,
        layout: ArmLayout = SINGLE_MODULE,
        neighbours: int = DEFAULT_NEIGHBOURS,
        metadata: dict | None = None,
    ) -> LocalLinearInverse:
        """The inverse of measured pairs; the state box is theirs (as a policy's is SD1's)."""
        ok = np.all(np.isfinite(features), axis=1)
        return cls(
            actions[ok],
            features[ok],
            action_space,
            amplitude_ranges,
            StateSpace.from_features(features[ok]),
            layout,
            neighbours,
            dict(metadata or {}),
        )

    @property
    def states(self) -> StateSpace:
        return self.space

    # --- the map ----------------------------------------------------------------------------
    def _offsets(self, target: np.ndarray) -> np.ndarray:
        """Every pair's scaled feature offset from ``target`` (N, 5), phases wrapped."""
        d = self.pairs_features - target
        d[:, 3:] = wrap_angle(d[:, 3:])
        return d * self._weights

    def local_fit(self, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(a0, M) in the unit action box: a ≈ a0 + M · (w · (s − target)) near ``target``."""
        target = np.asarray(target, dtype=float)
        d = self._offsets(target)
        dist = np.sqrt(np.sum(d * d, axis=1))
        k = self.neighbours
        idx = np.argpartition(dist, k - 1)[:k]
        reach = float(dist[idx].max()) * 1.0001 + 1e-12
        w = (1.0 - (dist[idx] / reach) ** 3) ** 3  # tricube: the farthest neighbours fade out
        x = np.hstack([np.ones((k, 1)), d[idx]]) * np.sqrt(w)[:, None]
        y = self._units[idx] * np.sqrt(w)[:, None]
        a = x.T @ x
        a[np.diag_indices_from(a)] += RIDGE * np.trace(a) / len(a)
        coef = np.linalg.solve(a, x.T @ y)
        return coef[0], coef[1:].T

    def predict(self, targets: np.ndarray) -> np.ndarray:
        t = np.asarray(targets, dtype=float)
        flat = t.reshape(-1, 5)
        units = np.array([np.clip(self.local_fit(s)[0], 0.0, 1.0) for s in flat])
        return self.actions.from_unit(units).reshape(t.shape[:-1] + (self.actions.size,))

    def inverse_jacobian(self, target: np.ndarray, scale: np.ndarray) -> np.ndarray:
        """d unit action / d (scale · features) at ``target``: the local fit's M, rescaled."""
        return self.local_fit(target)[1] * (self._weights / np.asarray(scale, dtype=float))

    def add(self, action: np.ndarray, features: np.ndarray) -> None:
        """One more measured pair (a learn trial): the map uses it from the next prediction on."""
        action, features = np.asarray(action, dtype=float), np.asarray(features, dtype=float)
        if action.shape != (self.actions.size,) or features.shape != (5,):
            raise ValueError(
                f"a pair is ({self.actions.size},) action and (5,) features, got {action.shape} and {features.shape}"
            )
        if not (np.all(np.isfinite(action)) and np.all(np.isfinite(features))):
            return  # nothing measured: nothing to learn
        self.pairs_actions = np.vstack([self.pairs_actions, action])
        self.pairs_features = np.vstack([self.pairs_features, features])
        self._units = np.vstack([self._units, self.actions.to_unit(action)])

    def snapshot(self) -> object:
        # add() replaces these arrays and never writes into them: references are a copy
        return self.pairs_actions, self.pairs_features, self._units

    def restore(self, snapshot: object) -> None:
        self.pairs_actions, self.pairs_features, self._units = cast(tuple[np.ndarray, np.ndarray, np.ndarray], snapshot)

    def weights_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.pairs_actions)) and np.all(np.isfinite(self.pairs_features)))

    def describe(self) -> str:
        return f"{len(self.pairs_actions)} measured pairs, {self.neighbours} neighbours"

    def episode(self, target: np.ndarray, settings: LearnSettings, last_reward: float | None = None) -> Episode:
        target = np.asarray(target, dtype=float)
        reward = settings.initial_reward if last_reward is None else last_reward
        a0, m = self.local_fit(target)  # one fit gives the start and the Jacobian
        inverse = m * (self._weights / residual_scale(self.amplitude_ranges))
        return BroydenEpisode(
            self,
            target,
            settings,
            reward,
            teacher=PairEpisode(self, target, settings, reward),
            start=np.clip(a0, 0.0, 1.0),
            inverse=inverse,
        )

    # --- file -------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        header = {
            "format": FORMAT,
            "version": VERSION,
            "layout": self.layout.to_dict(),
            "action_space": {"low": list(self.actions.low), "high": list(self.actions.high)},
            "state_space": {"low": list(self.space.low), "width": list(self.space.width)},
            "amplitude_ranges": [float(v) for v in self.amplitude_ranges],
            "neighbours": int(self.neighbours),
            "metadata": self.metadata,
        }
        return write_header_npz(path, header, actions=self.pairs_actions, features=self.pairs_features)

    @classmethod
    def load(cls, path: str | os.PathLike) -> LocalLinearInverse:
        path = Path(path)
        header, arrays = read_header_npz(
            path, "local-linear", FORMAT, (VERSION,), ("actions", "features"), LocalLinearError
        )
        actions, features = arrays["actions"], arrays["features"]
        try:
            layout = ArmLayout.from_dict(header["layout"])
            space = StateSpace(tuple(header["state_space"]["low"]), tuple(header["state_space"]["width"]))
            box = ActionSpace(tuple(header["action_space"]["low"]), tuple(header["action_space"]["high"]))
            ranges = np.array(header["amplitude_ranges"], dtype=float)
            if ranges.shape != (3,) or not np.all(np.isfinite(ranges)) or np.any(ranges <= 0.0):
                raise ValueError(f"amplitude_ranges must be 3 numbers > 0, got {header['amplitude_ranges']!r}")
            if actions.dtype.kind not in "fiu" or features.dtype.kind not in "fiu":
                raise ValueError("pairs must be numbers")
            return cls(
                actions, features, box, ranges, space, layout, int(header["neighbours"]), header.get("metadata", {})
            )
        except KeyError as exc:
            raise LocalLinearError(f"{path} is not a valid local-linear file: header field {exc} missing") from exc
        except (TypeError, ValueError, AttributeError) as exc:
            raise LocalLinearError(f"{path} is not a valid local-linear file: {exc}") from exc


class PairEpisode(Episode):
    """The local-linear learner's own episode: it proposes the local fit's action and learns a
    trial by keeping it as one more pair (with ``hindsight``; no exploration of its own)."""

    def __init__(
        self, learner: LocalLinearInverse, target: np.ndarray, settings: LearnSettings, last_reward: float
    ) -> None:
        self.learner, self.target, self.settings = learner, target, settings
        self.last_reward = float(last_reward)
        self._reward = TargetReward(target, learner.amplitude_ranges)

    @property
    def sigma(self) -> float:
        return 0.0

    def propose(self, rng: np.random.Generator, explore: bool = True) -> Proposal:
        unit = np.clip(self.learner.local_fit(self.target)[0], 0.0, 1.0)
        return Proposal(self.learner.actions.from_unit(unit), unit, 0.0)

    def observe(self, proposal: Proposal, achieved: np.ndarray, learn: bool = True) -> float:
        achieved = np.asarray(achieved, dtype=float)
        r = self._reward(achieved)
        if learn and self.settings.hindsight:
            self.learner.add(proposal.action, achieved)
        self.last_reward = r
        return r
