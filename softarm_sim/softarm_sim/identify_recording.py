"""What the identification fits: the commanded tendons and the tracker poses of an excitation,
from a bag or received live, and the checks that refuse a recording that cannot identify
anything. ROS-free (the bag is read with rosbags, through softarm_ros.bag).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from softarm_core.layout import ArmLayout
from softarm_ros.bag import BagError, bag_info, read_bag
from softarm_ros.contract import CPG_COMMAND, TRACKER_POSE
from softarm_ros.stamps import stamp_to_seconds

from .identify_excitation import MAX_TENDON_M, MIN_EXCITATION_S

COMMAND_TYPE = "sensor_msgs/msg/JointState"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
MIN_COMMAND_SPREAD_M = 1e-3  # peak-to-peak of the tendon commands below this: nothing was excited
# RMS tip motion below this under the excitation (which moves a working arm's tip by tens of mm):
# the arm does not move, what the poses show is tracker noise and drift.
MIN_POSE_RMS_M = 2e-3
MIN_COMMANDS = 10  # fewer cpg/command messages cannot be an excitation (it has thousands)
MIN_POSES = 50  # fewer poses during the commands: the tracker and the commands are not on one clock
# Poses stamped up to this long after the last command still show it (the arm follows the
# commands command_delay_s + latency behind).
POSE_TAIL_S = 1.0
UNIT_QUATERNION_TOL = 1e-3  # |q| further from 1: a tracker without orientation (zeros) or garbage
# A tracked tip further than this from the tracker's origin is no arm of this size (tens of cm)
# in any room a tracker covers: corrupt or mis-scaled poses, which would stall the fit.
MAX_POSE_M = 10.0
# Commands may leave [0, MAX_TENDON_M] by this much: a rig's rounding, not a corrupt value.
TENDON_RANGE_TOL_M = 1e-6


class IdentifyError(ValueError):
    """Bad input or a failed fit: the message says why; nothing is written."""


class BadInput(IdentifyError):
    """Input refused before any fit (an unreadable bag, impossible values, an unusable --out)."""


@dataclass
class Recording:
    """Commanded tendons (cpg/command) and tracker poses, stamps in seconds (header stamps)."""

    command_t: np.ndarray  # (K,)
    command_x: np.ndarray  # (K, n) m
    pose_t: np.ndarray  # (M,)
    pose_p: np.ndarray  # (M, 3) m
    command_v: np.ndarray | None = None  # (K, n) m/s, when every command carried velocities
    source: str = "recording"
    pose_q: np.ndarray | None = None  # (M, 4) quaternions (x, y, z, w), when the tracker reports them

    def __post_init__(self) -> None:
        self.command_t = np.asarray(self.command_t, dtype=float).reshape(-1)
        self.command_x = np.asarray(self.command_x, dtype=float)
        self.pose_t = np.asarray(self.pose_t, dtype=float).reshape(-1)
        self.pose_p = np.asarray(self.pose_p, dtype=float).reshape(-1, 3)
        if self.command_v is not None:
            self.command_v = np.asarray(self.command_v, dtype=float)
        if self.pose_q is not None:
            self.pose_q = np.asarray(self.pose_q, dtype=float).reshape(-1, 4)

    @property
    def n_tendons(self) -> int:
        return self.command_x.shape[1] if self.command_x.ndim == 2 else 0


def read_recording(path: str | Path, namespace: str = "/softarm") -> Recording:
    """cpg/command and tracker/pose of a rosbag2 directory (MCAP or sqlite3)."""
    path = Path(path)
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    command_topic, pose_topic = f"{ns}/{CPG_COMMAND}", f"{ns}/{TRACKER_POSE}"
    if not path.exists():
        raise IdentifyError(f"no bag at {path}")
    try:
        types = bag_info(path).types()
    except BagError as exc:
        raise BadInput(f"{path} is not a readable rosbag2 directory: {exc}") from exc
    topics = ", ".join(sorted(types))
    for topic, kind in ((pose_topic, POSE_TYPE), (command_topic, COMMAND_TYPE)):
        if topic not in types:
            raise IdentifyError(f"{path} has no {topic} messages (topics: {topics or 'none'})")
        if types[topic] != {kind}:
            raise IdentifyError(f"{path}: {topic} is {', '.join(sorted(types[topic]))}, not {kind}")
    try:
        data = read_bag(path, [command_topic, pose_topic])
    except BagError as exc:
        raise BadInput(str(exc)) from exc
    poses = [_pose_sample(msg) for _, msg in data[pose_topic]]
    commands = [
        (
            stamp_to_seconds(msg.header.stamp),
            list(msg.name),
            np.asarray(msg.position, dtype=float),
            np.asarray(msg.velocity, dtype=float),
        )
        for _, msg in data[command_topic]
    ]
    if not poses:
        raise IdentifyError(f"{path} has no {pose_topic} messages (topics: {topics})")
    if not commands:
        raise IdentifyError(f"{path} has no {command_topic} messages (topics: {topics})")
    return recording_from_messages(commands, poses, f"{path}")


def _pose_sample(msg: Any) -> tuple[float, tuple[float, ...]]:
    p, q = msg.pose.position, msg.pose.orientation
    return stamp_to_seconds(msg.header.stamp), (p.x, p.y, p.z, q.x, q.y, q.z, q.w)


def recording_from_messages(
    commands: Sequence[tuple[float, list[str], np.ndarray, np.ndarray]],
    poses: Sequence[tuple[float, Sequence[float]]],
    source: str,
) -> Recording:
    """Commands ordered by joint name (tendon_1..tendon_3N) and both streams by stamp; commands are
    (stamp, names, positions, velocities), poses (stamp, (x, y, z[, qx, qy, qz, qw])), as read
    from a bag or received live."""
    names = commands[0][1]
    n = len(names)
    if n == 0 or n % 3:
        raise IdentifyError(f"{source}: cpg/command names {names}: need tendon_1..tendon_3N")
    want = ArmLayout.uniform(n // 3).joint_names
    if sorted(names, key=_natural) != want:
        raise IdentifyError(f"{source}: cpg/command names {names} are not tendon_1..tendon_{n}")
    t, x, v = [], [], []
    for stamp, msg_names, pos, vel in commands:
        if msg_names != names or len(pos) != n:
            raise IdentifyError(f"{source}: cpg/command changes its joints ({msg_names} after {names})")
        order = [msg_names.index(w) for w in want]
        t.append(stamp)
        x.append(pos[order])
        v.append(vel[order] if len(vel) == n else None)
    velocities = None if any(row is None for row in v) else np.array(v)
    pose = np.array([p for _, p in poses], dtype=float).reshape(len(poses), -1)
    quats = pose[:, 3:7] if pose.shape[1] == 7 else None
    if quats is not None and not np.all(np.abs(np.linalg.norm(quats, axis=1) - 1.0) < UNIT_QUATERNION_TOL):
        quats = None  # positions only
    return Recording(np.array(t), np.array(x), np.array([s for s, _ in poses]), pose[:, :3], velocities, source, quats)


def _natural(name: str) -> tuple[str, int]:
    head, _, tail = name.rpartition("_")
    return (head, int(tail)) if tail.isdigit() else (name, 0)


def check_values(rec: Recording) -> None:
    """BadInput for values no rig produces: non-finite commands or stamps, commands outside the
    tendon range, poses beyond MAX_POSE_M. Non-finite poses pass (a tracker's dropouts, dropped)."""
    bad = int(np.sum(~np.all(np.isfinite(rec.command_x), axis=1) | ~np.isfinite(rec.command_t)))
    if bad:
        raise BadInput(f"{rec.source}: {bad} of {len(rec.command_t)} cpg/command messages are not finite")
    lo, hi = -TENDON_RANGE_TOL_M, MAX_TENDON_M + TENDON_RANGE_TOL_M
    if rec.command_x.size and not (lo <= rec.command_x.min() and rec.command_x.max() <= hi):
        raise BadInput(
            f"{rec.source}: cpg/command positions span [{rec.command_x.min():.6g}, {rec.command_x.max():.6g}] m, "
            f"outside the tendon range [0, {MAX_TENDON_M:g}] m"
        )
    with np.errstate(invalid="ignore", over="ignore"):
        far = np.abs(rec.pose_p) > MAX_POSE_M
    if far.any():
        raise BadInput(f"{rec.source}: {int(far.any(axis=1).sum())} tracker poses lie beyond {MAX_POSE_M:g} m")


def check_recording(rec: Recording) -> Recording:
    """Refuse what cannot identify anything; returns the recording trimmed to the excitation."""
    if rec.n_tendons == 0 or rec.n_tendons % 3:
        raise IdentifyError(f"{rec.source}: commands need 3N tendons, got shape {rec.command_x.shape}")
    if len(rec.pose_t) == 0:
        raise IdentifyError(f"{rec.source}: no tracker/pose messages")
    if len(rec.command_t) < MIN_COMMANDS:
        raise IdentifyError(f"{rec.source}: {len(rec.command_t)} cpg/command messages: not an excitation")
    check_values(rec)
    finite = np.all(np.isfinite(rec.command_x), axis=1) & np.isfinite(rec.command_t)
    order = np.argsort(rec.command_t[finite], kind="stable")
    ct, cx = rec.command_t[finite][order], rec.command_x[finite][order]
    cv = None if rec.command_v is None else rec.command_v[finite][order]
    keep = np.concatenate([[True], np.diff(ct) > 0])  # one command per stamp
    ct, cx = ct[keep], cx[keep]
    cv = None if cv is None or not np.all(np.isfinite(cv[keep])) else cv[keep]
    spread = float(np.max(np.ptp(cx, axis=0)))
    if spread < MIN_COMMAND_SPREAD_M:
        raise IdentifyError(
            f"{rec.source}: the tendon commands span {spread * 1e3:.2f} mm: nothing was excited "
            "(publish the excitation: softarm-identify live, with cpg_node stopped)"
        )
    ok = np.all(np.isfinite(rec.pose_p), axis=1) & (rec.pose_t >= ct[0]) & (rec.pose_t <= ct[-1] + POSE_TAIL_S)
    pt, pp = rec.pose_t[ok], rec.pose_p[ok]
    pq = None if rec.pose_q is None else rec.pose_q[ok]
    if len(pt) < MIN_POSES:
        raise IdentifyError(
            f"{rec.source}: {len(pt)} tracker poses during the {ct[-1] - ct[0]:.1f} s of "
            "commands: too few (are both on the same clock?)"
        )
    duration = float(min(ct[-1], pt[-1]) - ct[0])
    if duration < MIN_EXCITATION_S:
        raise IdentifyError(
            f"{rec.source}: {duration:.1f} s of excitation with poses: need at least {MIN_EXCITATION_S:g} s"
        )
    pose_rms = float(np.sqrt(np.mean(np.sum((pp - pp.mean(0)) ** 2, axis=1))))
    if pose_rms < MIN_POSE_RMS_M:
        raise IdentifyError(
            f"{rec.source}: the arm does not move: the tracker poses vary by "
            f"{pose_rms * 1e3:.2f} mm RMS "
            f"while the commands span {spread * 1e3:.1f} mm (arm powered? motors enabled? tracker "
            "sensor on the tip?)"
        )
    return Recording(ct, cx, pt, pp, cv, rec.source, pq)
