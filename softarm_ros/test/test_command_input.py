"""cpg/command and cpg/trajectory into one command signal (softarm_ros.command_input): a horizon
replaces what it covers, bad trajectories are refused whole and change nothing."""

from __future__ import annotations

import math
import re
from types import SimpleNamespace

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from softarm_ros.command_input import CommandInput
from softarm_ros.joint_trajectory import trajectory_points

pytestmark = pytest.mark.unit

NAMES = ["tendon_1", "tendon_2", "tendon_3"]


def stamp(t: float) -> SimpleNamespace:
    ns = round(t * 1e9)
    return SimpleNamespace(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def trajectory(start: float, offsets, positions, velocities=None, names=NAMES) -> SimpleNamespace:
    """A JointTrajectory as far as the reader looks (header.stamp, joint_names, points)."""
    points = [
        SimpleNamespace(
            time_from_start=stamp(o), positions=list(p), velocities=[] if velocities is None else list(velocities[k])
        )
        for k, (o, p) in enumerate(zip(offsets, positions))
    ]
    return SimpleNamespace(header=SimpleNamespace(stamp=stamp(start)), joint_names=list(names), points=points)


def ramp(start: float, n: int = 11, value: float = 0.01) -> SimpleNamespace:
    offsets = [0.01 * k for k in range(n)]
    return trajectory(start, offsets, [[value + o, 2 * value, 3 * value] for o in offsets])


def test_points_in_the_consumers_order_at_absolute_times() -> None:
    msg = trajectory(2.0, [0.0, 0.05], [[3, 1, 2], [6, 4, 5]], [[30, 10, 20], [60, 40, 50]], ["c", "a", "b"])
    t, x, v = trajectory_points(msg, ["a", "b", "c"], 1.0)
    np.testing.assert_allclose(t, [2.0, 2.05])
    assert x.tolist() == [[1, 2, 3], [4, 5, 6]] and v.tolist() == [[10, 20, 30], [40, 50, 60]]
    assert trajectory_points(trajectory(2.0, [0.0], [[1, 2, 3]]), NAMES, 1.0)[2] is None


@pytest.mark.parametrize(
    ("msg", "reason"),
    [
        (trajectory(1.0, [0.0, 0.02, 0.02], [[0.01] * 3] * 3), "do not increase strictly"),
        (trajectory(1.0, [0.0, 0.02, 0.01], [[0.01] * 3] * 3), "do not increase strictly"),
        (trajectory(1.0, [0.0, 0.01], [[0.01, math.nan, 0.01], [0.01] * 3]), "non-finite positions"),
        (trajectory(1.0, [0.0], [[0.01] * 3], [[0.0, math.inf, 0.0]]), "non-finite velocities"),
        (trajectory(1.0, [0.0], [[0.01] * 3], names=["tendon_1", "tendon_2", "tendon_9"]), "lack \\['tendon_3'\\]"),
        (trajectory(1.0, [0.0], [[0.01] * 3], names=["tendon_1", "tendon_1", "tendon_2"]), "repeat"),
        (trajectory(1.0, [0.0, 1.5], [[0.01] * 3] * 2), "longer than the 1 s allowed"),
        (trajectory(1.0, [0.0], [[0.01] * 2]), "positions of \\[2\\] values per point for 3 joints"),
        (trajectory(1.0, [], []), "no points"),
        (trajectory(0.0, [0.0], [[0.01] * 3]), "header.stamp is zero"),
    ],
)
def test_bad_trajectories_are_refused_and_change_nothing(msg: SimpleNamespace, reason: str) -> None:
    feed = CommandInput(NAMES)
    assert feed.trajectory(ramp(1.0), 1.0) == ""
    before = feed.track.at(1.05)
    refusal = feed.trajectory(msg, 1.05)
    assert refusal and re.search(reason, refusal), refusal
    assert feed.trajectory_end == pytest.approx(1.1) and feed.track.latest_stamp == pytest.approx(1.1)
    np.testing.assert_array_equal(feed.track.at(1.05), before)


def test_a_trajectory_starting_too_far_ahead_of_the_clock_is_refused() -> None:
    feed = CommandInput(NAMES)
    assert "ahead of this node's clock" in feed.trajectory(ramp(3.0), 1.0)
    assert feed.track.latest_stamp is None


def test_a_new_trajectory_replaces_every_point_at_or_after_its_first() -> None:
    feed = CommandInput(NAMES)
    assert feed.trajectory(ramp(1.0), 1.0) == ""
    assert feed.track.at(1.02)[0] == pytest.approx(0.03)
    assert feed.trajectory(ramp(1.05, n=3, value=0.02), 1.03) == ""  # a cut at 1.05
    assert feed.trajectory_end == pytest.approx(1.07) and feed.track.latest_stamp == pytest.approx(1.07)
    assert feed.track.at(1.04)[0] == pytest.approx(0.05)  # the old points before the cut stay
    assert feed.track.at(1.06)[1] == pytest.approx(0.04)  # the new ones after it
    assert feed.track.at(2.0)[0] == pytest.approx(0.04)  # past the end: holds the last point


def test_joint_states_inside_the_horizon_are_skipped_and_after_it_extend() -> None:
    feed = CommandInput(NAMES)
    assert feed.trajectory(ramp(1.0), 1.0) == ""
    inside = JointState(name=NAMES, position=[0.5, 0.5, 0.5])
    inside.header.stamp.sec, inside.header.stamp.nanosec = 1, 50_000_000
    assert feed.joint_state(inside, 1.05) == "" and feed.track.latest_stamp == pytest.approx(1.1)
    after = JointState(name=NAMES, position=[0.5, 0.5, 0.5])
    after.header.stamp.sec, after.header.stamp.nanosec = 1, 200_000_000
    assert feed.joint_state(after, 1.1) == "" and feed.track.latest_stamp == pytest.approx(1.2)
    wrong = JointState(name=["x"], position=[1.0])
    wrong.header.stamp.sec, wrong.header.stamp.nanosec = 1, 300_000_000
    assert "lack" in feed.joint_state(wrong, 1.2) and feed.track.latest_stamp == pytest.approx(1.2)


def test_joint_states_alone_work_as_before() -> None:
    feed = CommandInput(NAMES)
    for k, t in enumerate([1.0, 1.01, 1.02]):
        msg = JointState(name=NAMES, position=[0.01 * k] * 3)
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1, round((t - 1.0) * 1e9)
        assert feed.joint_state(msg, t) == ""
    assert "not after the previous" in feed.joint_state(msg, 1.02)
    assert feed.track.latest_stamp == pytest.approx(1.02)
