"""cpg/command and cpg/trajectory messages into one command signal (a CommandTrack), for sim_node
and motor_node: each message is taken whole or refused whole with the reason, and a refused one
changes nothing.

A trajectory replaces every point at or after its first one. A cpg/command stamped inside the
horizon already held is the CPG's own sample of it (cpg_node publishes both) and is skipped; one
after it extends the track as before, so a publisher of JointState only (a motor-like player,
an old bag) works unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sensor_msgs.msg import JointState

from softarm_core.command_track import CommandTrack

from .contract import MAX_HORIZON_S
from .joint_state import ordered
from .joint_trajectory import trajectory_points
from .stamps import stamp_to_seconds

MAX_LEAD_S = 1.0  # s: commands starting further ahead of the consumer's clock are refused


class CommandInput:
    def __init__(self, names: Sequence[str], max_horizon_s: float = MAX_HORIZON_S) -> None:
        self.names = list(names)
        self.max_horizon_s = max_horizon_s
        self.track = CommandTrack()
        self.trajectory_end: float | None = None  # s: the last point of the trajectories taken

    def clear(self) -> None:
        self.track.clear()
        self.trajectory_end = None

    def joint_state(self, msg: JointState, now: float) -> str:
        """Take a cpg/command at ``now`` (the consumer's clock, s): '' when taken or skipped, else why not."""
        stamp = stamp_to_seconds(msg.header.stamp)
        if self.trajectory_end is not None and stamp <= self.trajectory_end:
            return ""  # before parsing: at 100 Hz x the time scale, the skip is the common case
        try:
            x, v = ordered(msg, self.names)
        except ValueError as e:
            return str(e)
        reason = _lead(stamp, now)
        if reason:
            return reason
        try:
            self.track.add(stamp, x, v)
        except ValueError as e:
            return str(e)
        return ""

    def trajectory(self, msg: Any, now: float) -> str:
        """Take a cpg/trajectory (trajectory_msgs/JointTrajectory) at ``now``: '' or why not."""
        try:
            stamps, x, v = trajectory_points(msg, self.names, self.max_horizon_s)
        except ValueError as e:
            return str(e)
        reason = _lead(float(stamps[0]), now)
        if reason:
            return reason
        self.track.replace_from(stamps, x, v)
        self.trajectory_end = float(stamps[-1])
        return ""


def _lead(stamp: float, now: float) -> str:
    if stamp > now + MAX_LEAD_S:
        return (
            f"stamped {stamp:.3f} s, ahead of this node's clock ({now:.3f} s) by more than {MAX_LEAD_S:g} s: "
            "is the publisher on the same clock (use_sim_time)?"
        )
    return ""
