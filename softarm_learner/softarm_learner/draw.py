"""A drawing from a user's trajectory to the action, before any trial and after each: the ROS-free
core of goal acceptance, a dry run and the result of a draw request (docs/DESIGN.md §6, §8).

:func:`plan_drawing` checks one period of points and stamps (softarm_core.trajectory: each refusal
a ValueError that says why), refuses a trajectory far beyond what the arm reaches, and solves the
model-based inverse for it: the zero-shot action, the path the model predicts, its error in
millimetres and what could not be drawn. :func:`drawn_error_mm` and :func:`aligned_path` turn the
features an arm achieved into the error of the request and a path that overlays the asked one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from softarm_core.harmonics import features_to_phasors, path_of_phasors
from softarm_core.trajectory import PeriodicPath, periodic_path_features

from .model_inverse import ModelInverse, Solution
from .path_residual import PathResidual

REACH_MARGIN = 2.0  # a trajectory is refused beyond this many times the sampled workspace's reach
PATH_SAMPLES = 64


@dataclass(frozen=True)
class DrawPlan:
    """What the arm will draw for one trajectory, by the model (no trial yet)."""

    target: PeriodicPath
    solution: Solution
    error_mm: float  # predicted: the model's miss in harmonics 1..K and the target above K
    reachable: bool  # error_mm <= the tolerance
    reasons: tuple[str, ...]  # what could not be drawn, for a person
    asked_path: np.ndarray  # (PATH_SAMPLES, 3) the target's K-harmonic path, around its centre
    predicted_path: np.ndarray  # (PATH_SAMPLES, 3) the model's, in the same time and place

    def summary(self) -> list[str]:
        """Lines for a dry run or a result message."""
        t, s = self.target, self.solution
        lines = [
            f"trajectory: {t.samples} samples per period at {t.frequency_hz:.4g} Hz, {1e3 * t.size_m:.1f} mm "
            f"across, K = {t.harmonics} ({'closed' if t.closed else 'open'})",
            "harmonic errors (mm): " + ", ".join(f"{k + 1}: {1e3 * e:.3f}" for k, e in enumerate(s.harmonic_rms_m)),
            f"zero-shot prediction: {self.error_mm:.3f} mm RMS ({'reachable' if self.reachable else 'not reachable'})",
        ]
        return lines + [f"could not be drawn: {r}" for r in self.reasons]


def plan_drawing(
    points: np.ndarray,
    stamps: np.ndarray,
    inverse: ModelInverse,
    tolerance_mm: float = 1.0,
    frequency_range_hz: tuple[float, float] | None = None,
) -> DrawPlan:
    """Check a trajectory and solve for it (ValueError: refused, the message says why)."""
    if not (math.isfinite(tolerance_mm) and tolerance_mm > 0.0):
        raise ValueError(f"the tolerance must be > 0 mm, got {tolerance_mm!r}")
    path = periodic_path_features(points, stamps, int(inverse.feature_harmonics or 1), frequency_range_hz)
    check_reach(path, inverse)
    sol = inverse.solve(path.features)
    error_mm = 1e3 * math.hypot(sol.rms_m, path.unmodelled_rms_m)
    reasons = []
    for k, e in enumerate(sol.harmonic_rms_m, start=1):
        if 1e3 * e > 0.5 * tolerance_mm:
            reasons.append(f"harmonic {k} is {1e3 * e:.2f} mm off")
    if sol.at_bounds:
        reasons.append("the action is at the box's limit in " + ", ".join(sol.at_bounds))
    if 1e3 * path.unmodelled_rms_m > 0.5 * tolerance_mm:
        reasons.append(f"{1e3 * path.unmodelled_rms_m:.2f} mm of the trajectory is in harmonics above {path.harmonics}")
    asked = path_of_phasors(features_to_phasors(path.features), PATH_SAMPLES, path.centre)
    return DrawPlan(
        path,
        sol,
        error_mm,
        error_mm <= tolerance_mm,
        tuple(reasons),
        asked,
        aligned_path(path, sol.features),
    )


def check_reach(path: PeriodicPath, inverse: ModelInverse) -> None:
    """Refuse a trajectory whose amplitude on an axis (Σ_k |C_k,a|) is beyond REACH_MARGIN times the
    largest the model shows on the sampled workspace."""
    reach = inverse.reach_m
    ask = np.sum(np.abs(path.phasors), axis=0)
    for axis, a, r in zip("xyz", ask, reach):
        if a > REACH_MARGIN * r:
            raise ValueError(
                f"the trajectory is beyond the workspace: it swings {1e3 * a:.1f} mm in {axis} from its centre, "
                f"the arm about {1e3 * r:.1f} mm"
            )


def drawn_error_mm(path: PeriodicPath, achieved: np.ndarray) -> float:
    """The request's error for achieved features (6K − 1,): RMS mm at the best time shift, with what
    the target has above K (the arm drawing K harmonics cannot draw it)."""
    return 1e3 * math.hypot(PathResidual(path.features).rms(np.asarray(achieved, dtype=float)), path.unmodelled_rms_m)


def aligned_path(path: PeriodicPath, achieved: np.ndarray, centre: np.ndarray | None = None) -> np.ndarray:
    """The path (PATH_SAMPLES, 3) that achieved features describe, shifted in time to overlay the
    target's (the asked path of :class:`DrawPlan`), around ``centre`` (default: the target's)."""
    residual = PathResidual(path.features)
    achieved = np.asarray(achieved, dtype=float)
    phasors = residual.shifted(achieved, residual.best_theta(achieved))
    return path_of_phasors(phasors, PATH_SAMPLES, path.centre if centre is None else centre)
