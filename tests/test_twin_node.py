"""sim_node with fidelity:=twin (the MuJoCo physics twin) publishes exactly the drivers' topics:
tracker/pose from the tip site, joint_states from the tendon lengths, /clock; same types, frames
and QoS (reliable, volatile, keep-last 10: docs/DESIGN.md §10); and the tip moves when commanded."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("rclpy")
from geometry_msgs.msg import PoseStamped  # noqa: E402 (after the skips)
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from helpers import spin_until  # noqa: E402

pytestmark = pytest.mark.graph

NS = "/softarm"
STARTUP = 30.0
TOPICS = {
    f"{NS}/tracker/pose": "geometry_msgs/msg/PoseStamped",
    f"{NS}/joint_states": "sensor_msgs/msg/JointState",
    "/clock": "rosgraph_msgs/msg/Clock",
}


def test_twin_publishes_the_drivers_topics_and_moves(rclpy_node: Node, launch: Callable[..., Any]) -> None:
    node = rclpy_node
    launch("softarm_sim", "sim_node", fidelity="twin", publish_clock=True, time_scale=2.0, seed=0)
    poses: list[PoseStamped] = []
    joints: list[JointState] = []
    clock: list[Clock] = []
    node.create_subscription(PoseStamped, f"{NS}/tracker/pose", poses.append, 100)
    node.create_subscription(JointState, f"{NS}/joint_states", joints.append, 100)
    node.create_subscription(
        Clock, "/clock", clock.append, QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
    )
    spin_until(node, lambda: len(poses) > 20 and len(joints) > 20 and clock, STARTUP, "twin poses, joints, clock")

    for topic, type_name in TOPICS.items():
        (info,) = node.get_publishers_info_by_topic(topic)
        assert info.topic_type == type_name
        qos = info.qos_profile
        assert qos.reliability == ReliabilityPolicy.RELIABLE and qos.durability == DurabilityPolicy.VOLATILE
        assert qos.history in (HistoryPolicy.KEEP_LAST, HistoryPolicy.UNKNOWN)  # depth is not on the wire
    assert {p.header.frame_id for p in poses} == {"softarm_base"}
    assert joints[-1].name == ["tendon_1", "tendon_2", "tendon_3"]
    assert len(joints[-1].position) == 3 and len(joints[-1].velocity) == 3
    rest = poses[-1].pose.position
    assert abs(rest.x) < 1e-3 and abs(rest.y) < 1e-3 and rest.z == pytest.approx(0.24, abs=2e-3)
    assert np.allclose(joints[-1].position, 0.0, atol=1e-3)
    stamps = [p.header.stamp.sec + p.header.stamp.nanosec * 1e-9 for p in poses]
    assert np.all(np.diff(stamps) > 0) and stamps[-1] > 0.0  # sim-time stamps

    # Pull tendon 1: the tip swings toward +x, joint_states reports the shortening.
    pub = node.create_publisher(JointState, f"{NS}/cpg/command", 10)
    x = [0.02, 0.0, 0.0]

    def send() -> None:
        if clock:
            msg = JointState(name=["tendon_1", "tendon_2", "tendon_3"], position=x, velocity=[0.0] * 3)
            msg.header.stamp = clock[-1].clock  # the sim's own time
            pub.publish(msg)

    node.create_timer(0.02, send)
    spin_until(node, lambda: poses and poses[-1].pose.position.x > 0.02, STARTUP, "the tip to move toward +x")
    spin_until(node, lambda: abs(joints[-1].position[0] - 0.02) < 2e-3, STARTUP, "tendon_1 shortened by 20 mm")
    tip = poses[-1].pose.position
    assert abs(tip.y) < 2e-3 and tip.z < rest.z
