"""trajectory_msgs/JointTrajectory -> arrays in a fixed joint order (cpg/trajectory for the sim and
the motors), refused whole when anything in it is wrong: a consumer then keeps what it had."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .stamps import stamp_to_seconds


def trajectory_points(
    msg: Any, names: Sequence[str], max_horizon_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(stamps (m,) s, positions (m, n), velocities (m, n) or None) of a JointTrajectory, joints in
    ``names`` order; stamps are ``header.stamp + time_from_start``.

    The message must name every joint of ``names`` (any order, extras ignored), once each; each
    point has one position per name and either no velocities or one per name, all finite; the
    times increase strictly from >= 0 and span at most ``max_horizon_s``; the header is stamped
    (its start time is the point of the message). Raises ValueError saying what is wrong.
    """
    joints = list(msg.joint_names)
    if len(set(joints)) != len(joints):
        raise ValueError(f"joint names {joints} repeat a joint")
    index = {name: i for i, name in enumerate(joints)}
    missing = [j for j in names if j not in index]
    if missing:
        raise ValueError(f"joint names {joints} lack {missing} (need {list(names)})")
    if not msg.points:
        raise ValueError("no points")
    start = stamp_to_seconds(msg.header.stamp)
    if start <= 0.0:
        raise ValueError("header.stamp is zero: a trajectory needs its start time")
    offsets = np.array([stamp_to_seconds(p.time_from_start) for p in msg.points])
    if offsets[0] < 0.0 or np.any(np.diff(offsets) <= 0.0):
        raise ValueError(f"times_from_start {np.round(offsets, 6).tolist()} s do not increase strictly from >= 0")
    if offsets[-1] - offsets[0] > max_horizon_s:
        raise ValueError(f"spans {offsets[-1] - offsets[0]:.3f} s, longer than the {max_horizon_s:g} s allowed")
    order = [index[j] for j in names]
    x = _block(msg.points, "positions", len(joints), order, required=True)
    v = _block(msg.points, "velocities", len(joints), order, required=False)
    return start + offsets, x, v


def _block(points: Sequence[Any], field: str, size: int, order: list[int], required: bool) -> np.ndarray | None:
    """One field of every point as (m, n) in ``order``; None when no point has it (and not required)."""
    lengths = {len(getattr(p, field)) for p in points}
    if not required and lengths == {0}:
        return None
    if lengths != {size}:
        raise ValueError(f"{field} of {sorted(lengths)} values per point for {size} joints")
    values = np.array([getattr(p, field) for p in points], dtype=float)[:, order]
    if not np.all(np.isfinite(values)):
        raise ValueError(f"non-finite {field}")
    return values
