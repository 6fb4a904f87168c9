"""The model-based inverse: least squares of a target's K-harmonic features on the arm's model
(the PCC model, or an identified one), as a :class:`~softarm_learner.learner.Learner`.

It costs no arm trials: for a target it runs Levenberg–Marquardt on the path residual
(:mod:`softarm_learner.path_residual`, RMS millimetres at the best time shift) over the action, in
the coordinates of :mod:`softarm_learner.action_coordinates`, and the time shift, from a few starts
(the box centre, then seeded random points), and keeps the best. That is the zero-shot guess. Its
learn episode tries it first and then takes Broyden/LM steps on the measured residual, starting
from the model's Jacobian at the solution.

The model is injected (:data:`~softarm_learner.path_residual.Model`, a callable actions → features,
e.g. ``softarm_sim.plant.ExactPlant(..., harmonics=K).measure``): the learner imports no simulator.
With ``feature_harmonics`` K' > K the model's features and the targets carry K' harmonics, so the
arm's own harmonics above K (and the target's) count in the fit, as they do in the error.
Its reward is −(RMS path error in mm), for every K.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import NamedTuple

import numpy as np

from softarm_core.atomic import write_json
from softarm_core.harmonics import feature_count
from softarm_core.layout import SINGLE_MODULE, ArmLayout

from .action_coordinates import Coordinates, coordinates_for
from .learner import Episode, Learner, LearnSettings, Proposal
from .path_residual import Model, PathResidual, jacobian
from .refine import LAMBDA_DOWN, LAMBDA_MAX, LAMBDA_MIN, LAMBDA_UP, MAX_STEP, box_lm_step
from .spaces import ActionSpace, StateSpace

FORMAT = "softarm-model-inverse"
VERSION = 1
DEFAULT_STARTS = 8
DEFAULT_ITERATIONS = 60
LAMBDA_START = 1e-3
CONVERGED_M = 1e-7  # an RMS error this small (0.1 µm) is the model's exact answer
EXACT_M = 1e-6  # a start that reaches 1 µm ends the search: far below any arm's repeatability


class ModelInverseError(ValueError):
    """A model-inverse file is missing, malformed, of an unknown version, or loaded without a model."""


class Solution(NamedTuple):
    """The zero-shot answer for one target: the action (SI) and its solver coordinates, the model's
    features and RMS error (m) at the best time shift θ, each harmonic's share, and the amplitudes
    (or bounded phases) at a bound of the box."""

    action: np.ndarray
    coordinates: np.ndarray
    features: np.ndarray
    rms_m: float
    theta: float
    harmonic_rms_m: np.ndarray
    at_bounds: tuple[str, ...]


def _lm(
    model: Model, coords: Coordinates, residual: PathResidual, v: np.ndarray, iterations: int
) -> tuple[np.ndarray, float, np.ndarray, float]:
    """LM from one start over (solver coordinates v, θ): (v, θ, features, cost = RMS²)."""
    periodic = np.append(~coords.bounded, True)
    features = model(coords.to_action(v[None]))[0]
    theta = residual.best_theta(features)
    r = residual(features, theta)
    cost, damping = float(r @ r), LAMBDA_START
    for _ in range(iterations):
        if cost < CONVERGED_M**2:
            break
        jac = np.column_stack(
            [jacobian(model, coords, residual, v, theta, r), 2.0 * math.pi * residual.theta_derivative(features, theta)]
        )
        x = np.append(v, theta / (2.0 * math.pi))  # θ in turns, like the box
        moved = False
        while damping < LAMBDA_MAX:
            # Periodic components are free: box_lm_step sees them at the centre (a ±½-turn trust region).
            delta = box_lm_step(jac, -r, np.where(periodic, 0.5, x), damping)
            trial = x + delta
            trial[:-1][~coords.bounded] %= 1.0
            f_trial = model(coords.to_action(trial[None, :-1]))[0]
            r_trial = residual(f_trial, 2.0 * math.pi * trial[-1])
            c_trial = float(r_trial @ r_trial)
            if c_trial < cost:
                moved = cost - c_trial > 1e-12 * cost
                v, theta, features, r, cost = trial[:-1], 2.0 * math.pi * trial[-1], f_trial, r_trial, c_trial
                damping = max(damping / LAMBDA_DOWN, LAMBDA_MIN)
                break
            damping *= LAMBDA_UP
        if not moved:
            break
    return v, theta % (2.0 * math.pi), features, cost


@dataclass
class ModelInverse(Learner):
    """Least squares of target features on an injected model of the arm (module docstring)."""

    model: Model
    actions: ActionSpace
    layout: ArmLayout = SINGLE_MODULE
    starts: int = DEFAULT_STARTS
    iterations: int = DEFAULT_ITERATIONS
    seed: int = 0
    metadata: dict = field(default_factory=dict)
    feature_harmonics: int | None = None  # K' >= K of the model's features and targets (default K)

    def __post_init__(self) -> None:
        if not self.actions.fits(self.layout):
            raise ValueError(f"action box of {self.actions.size} components does not fit {self.layout.describe()}")
        if int(self.starts) < 1 or int(self.iterations) < 1:
            raise ValueError(f"starts and iterations must be >= 1, got {self.starts} and {self.iterations}")
        self.harmonics = self.actions.harmonics
        if self.feature_harmonics is None:
            self.feature_harmonics = self.harmonics
        if self.feature_harmonics < self.harmonics:
            raise ValueError(f"feature_harmonics {self.feature_harmonics} < the action's {self.harmonics} harmonics")
        self.coordinates = coordinates_for(self.actions)

    @cached_property
    def _workspace(self) -> np.ndarray:
        """The model's features of 256 seeded actions of the box: the state box and amplitude ranges."""
        f = self.model(self.actions.sample(256, np.random.default_rng(self.seed)))
        return f[np.all(np.isfinite(f), axis=1)]

    @property
    def amplitude_ranges(self) -> np.ndarray:  # type: ignore[override]  # computed, not stored
        w = self._workspace[:, :3]
        return np.maximum(w.max(axis=0) - w.min(axis=0), 1e-6)

    @cached_property
    def reach_m(self) -> np.ndarray:
        """Per axis the largest Σ_k |C_k,a| (m) on the sampled workspace: how far the tip swings."""
        w = self._workspace
        swing = w[:, :3].copy()
        for k in range(2, int(self.feature_harmonics or 1) + 1):
            swing += w[:, 5 + 6 * (k - 2) : 8 + 6 * (k - 2)]
        return swing.max(axis=0)

    @property
    def states(self) -> StateSpace:
        return StateSpace.from_features(self._workspace[:, :5])

    def _starts(self) -> np.ndarray:
        """Solver coordinates of the starts: the box centre's, then seeded random points of the box."""
        rng = np.random.default_rng(self.seed)
        centre = self.coordinates.from_action(self.actions.from_unit(np.full(self.actions.size, 0.5)))
        return np.vstack([centre, rng.random((int(self.starts) - 1, self.actions.size))])

    def solve(self, target: np.ndarray) -> Solution:
        """The zero-shot action for one target's features (6K − 1,)."""
        residual = PathResidual(target)
        if residual.harmonics != self.feature_harmonics:
            raise ValueError(
                f"the target has {residual.harmonics} harmonics, the inverse compares {self.feature_harmonics}"
            )
        best = None
        for start in self._starts():
            result = _lm(self.model, self.coordinates, residual, start, int(self.iterations))
            if best is None or result[3] < best[3]:
                best = result
            if best[3] <= EXACT_M**2:  # the model draws it: no other start can do better
                break
        v, theta, features, cost = best  # type: ignore[misc]  # starts >= 1
        action = self.coordinates.to_action(v)
        return Solution(
            action,
            v,
            features,
            math.sqrt(cost),
            theta,
            residual.per_harmonic(features, theta),
            self._at_bounds(action),
        )

    def _at_bounds(self, action: np.ndarray) -> tuple[str, ...]:
        """Components at a limit that binds: an amplitude at its top or at a bottom above 0, a
        phase at the edge of a range narrower than the circle."""
        unit = self.actions.to_unit(action)
        amplitude, low = self.actions.layout.amplitude_mask, np.asarray(self.actions.low)
        top = unit > 1.0 - 1e-6
        bottom = (unit < 1e-6) & (~amplitude | (low > 0.0))
        binding = (top | bottom) & (amplitude | ~self.actions.periodic)
        names = self.actions.layout.names
        return tuple(names[i] for i in np.flatnonzero(binding))

    def predict(self, targets: np.ndarray) -> np.ndarray:
        t = np.asarray(targets, dtype=float)
        flat = t.reshape(-1, t.shape[-1])
        return np.array([self.solve(s).action for s in flat]).reshape(t.shape[:-1] + (self.actions.size,))

    def knows(self, targets: np.ndarray, tolerance: float = 0.1) -> np.ndarray:
        """Every finite target of the right size: the model answers anywhere (how well, solve says)."""
        t = np.asarray(targets, dtype=float)
        return (t.shape[-1] == feature_count(int(self.feature_harmonics or 1))) & np.all(np.isfinite(t), axis=-1)

    def reward(self, target: np.ndarray, achieved: np.ndarray) -> np.ndarray:
        """−(RMS path error, mm) at the best time shift."""
        return np.asarray(-1e3 * PathResidual(target).rms(achieved))

    def episode(self, target: np.ndarray, settings: LearnSettings, last_reward: float | None = None) -> Episode:
        return ModelEpisode(self, target, settings, settings.initial_reward if last_reward is None else last_reward)

    def snapshot(self) -> object:
        return None  # nothing is learned: the model is the caller's

    def restore(self, snapshot: object) -> None:
        return None

    def weights_finite(self) -> bool:
        return True

    def describe(self) -> str:
        return f"model-based inverse, K = {self.harmonics}, {self.starts} starts"

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        write_json(
            path,
            {
                "format": FORMAT,
                "version": VERSION,
                "layout": self.layout.to_dict(),
                "harmonics": self.harmonics,
                "feature_harmonics": self.feature_harmonics,
                "action_space": {"low": list(self.actions.low), "high": list(self.actions.high)},
                "starts": int(self.starts),
                "iterations": int(self.iterations),
                "seed": int(self.seed),
                "metadata": self.metadata,
            },
        )
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, model: Model | None = None) -> ModelInverse:
        """A saved inverse around ``model`` (the file holds no model: it is the caller's to give)."""
        path = Path(path)
        if model is None:
            raise ModelInverseError(f"{path}: a model inverse needs its model: ModelInverse.load(path, model=...)")
        try:
            header = json.loads(path.read_text())
            if header.get("format") != FORMAT or header.get("version") != VERSION:
                raise ValueError(f"not a {FORMAT} version {VERSION} file")
            box = header["action_space"]
            space = ActionSpace(tuple(box["low"]), tuple(box["high"]), int(header["harmonics"]))
            return cls(
                model,
                space,
                ArmLayout.from_dict(header["layout"]),
                int(header["starts"]),
                int(header["iterations"]),
                int(header["seed"]),
                dict(header.get("metadata", {})),
                header.get("feature_harmonics"),
            )
        except OSError as exc:
            raise ModelInverseError(f"cannot read {path}: {exc}") from exc
        except KeyError as exc:
            raise ModelInverseError(f"{path} is not a valid model-inverse file: field {exc} missing") from exc
        except (TypeError, ValueError, AttributeError) as exc:
            raise ModelInverseError(f"{path} is not a valid model-inverse file: {exc}") from exc


class ModelEpisode(Episode):
    """The zero-shot action first, then LM steps from the best trial with the model's Jacobian at
    the solution, corrected by Broyden's rank-1 update from every measured trial (in the solver's
    coordinates; ``Proposal.unit`` is the unit-box form)."""

    def __init__(self, learner: ModelInverse, target: np.ndarray, settings: LearnSettings, last_reward: float) -> None:
        self.learner, self.settings = learner, settings
        self.target = np.asarray(target, dtype=float)
        self.last_reward = float(last_reward)
        self.residual = PathResidual(self.target)
        self.solution = learner.solve(self.target)
        self.jacobian: np.ndarray | None = None  # dr/dv (6K, m), built at the first step
        self.damping = LAMBDA_START
        self._best: tuple[np.ndarray, np.ndarray, float] | None = None  # coordinates, residual, rms

    @property
    def sigma(self) -> float:
        return 0.0

    def _step(self) -> np.ndarray:
        coords = self.learner.coordinates
        if self.jacobian is None:
            sol = self.solution
            r = self.residual(sol.features, sol.theta)
            self.jacobian = jacobian(self.learner.model, coords, self.residual, sol.coordinates, sol.theta, r)
        v, r_best, _ = self._best  # type: ignore[misc]  # a step follows a measured trial
        delta = box_lm_step(self.jacobian, -r_best, np.where(coords.bounded, v, 0.5), self.damping)
        biggest = float(np.max(np.abs(delta))) if delta.size else 0.0
        if biggest > MAX_STEP:
            delta *= MAX_STEP / biggest
        step = v + delta
        step[~coords.bounded] %= 1.0
        return step

    def propose(self, rng: np.random.Generator, explore: bool = True) -> Proposal:
        if self._best is None:
            v = self.solution.coordinates.copy()
        elif not explore:
            v = self._best[0].copy()
        else:
            v = self._step()
        action = self.learner.coordinates.to_action(v)
        return Proposal(action, self.learner.actions.to_unit(action), 0.0)

    def observe(self, proposal: Proposal, achieved: np.ndarray, learn: bool = True) -> float:
        achieved = np.asarray(achieved, dtype=float)
        r = self.residual(achieved, self.residual.best_theta(achieved))
        rms = float(np.sqrt(r @ r))
        v = self.learner.coordinates.from_action(np.asarray(proposal.action, dtype=float))
        if self._best is not None:
            base, r_base, best_rms = self._best
            dv = v - base
            periodic = ~self.learner.coordinates.bounded
            dv[periodic] = (dv[periodic] + 0.5) % 1.0 - 0.5  # the short way round
            dd = float(dv @ dv)
            if self.jacobian is not None and dd > 1e-12:
                self.jacobian += np.outer(r - r_base - self.jacobian @ dv, dv) / dd
            if rms < best_rms:
                self.damping = max(self.damping / LAMBDA_DOWN, LAMBDA_MIN)
            else:
                self.damping = min(self.damping * LAMBDA_UP, LAMBDA_MAX)
        if self._best is None or rms < self._best[2]:
            self._best = (v, r, rms)
        self.last_reward = -1e3 * rms
        return self.last_reward
