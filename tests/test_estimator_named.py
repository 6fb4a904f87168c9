"""estimator_node's features as plotting tools see them (issue 9, item 6, the estimator half).

PlotJuggler and Foxglove index a Float64MultiArray as ``data[k]``, whatever its layout, so the
estimator names each component in the layout (one dim each, after the comma-joined one every
reader already parses) and also publishes ``estimator/features_named`` (DiagnosticArray, one
key per component, the pose's stamp), which PlotJuggler turns into named series.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from helpers import spin_until
from softarm_estimator.estimator_node import FEATURES_NAMES
from softarm_ros.arrays import array_labels
from softarm_ros.stamps import seconds_to_stamp, stamp_to_seconds

pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

NS = "/softarm"
STARTUP = 30.0


def test_features_are_named_per_component(
    rclpy_node: Node, start_process: Callable[..., Any], ros_env: dict, install_dir: Any
) -> None:
    node = rclpy_node
    exe = install_dir / "softarm_estimator" / "lib" / "softarm_estimator" / "estimator_node"
    start_process([str(exe), "--ros-args", "-p", "frequency_hz:=1.0"], ros_env, name="estimator_node")
    features: list[Float64MultiArray] = []
    named: list[DiagnosticArray] = []
    node.create_subscription(Float64MultiArray, f"{NS}/estimator/features", features.append, 500)
    node.create_subscription(DiagnosticArray, f"{NS}/estimator/features_named", named.append, 500)
    pub = node.create_publisher(PoseStamped, f"{NS}/tracker/pose", 500)
    spin_until(node, lambda: pub.get_subscription_count() > 0, STARTUP, "estimator_node subscribed to poses")

    # Two periods of a known ellipse at 100 Hz of stamp time (sent as fast as it goes).
    for i in range(200):
        t = 100.0 + 0.01 * i
        msg = PoseStamped()
        msg.header.stamp = seconds_to_stamp(t)
        msg.header.frame_id = "softarm_base"
        w = 2.0 * math.pi * t
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (
            0.01 * math.cos(w),
            0.02 * math.cos(w - 0.5),
            0.2 + 0.003 * math.cos(w + 1.0),
        )
        pub.publish(msg)
        if i % 20 == 0:
            spin_until(node, lambda: True, 1.0)
    spin_until(
        node, lambda: features and named and named[-1].header.stamp.sec == 101, 20.0, "features of the last pose"
    )

    msg = features[-1]
    first, *each = msg.layout.dim
    assert first.label == ",".join(FEATURES_NAMES) and first.size == len(msg.data) == 7
    assert [d.label for d in each] == list(FEATURES_NAMES)
    assert all(d.size == 1 and d.stride == 1 for d in each)
    assert array_labels(msg) == list(FEATURES_NAMES)  # what learner_node reads ("stamp")
    assert FEATURES_NAMES[:5] == ("amplitude_x", "amplitude_y", "amplitude_z", "phase_yx", "phase_zx")

    # The named twin: same values, keyed by name, stamped with the pose.
    by_stamp = {round(m.data[6], 6): m for m in features}
    last = named[-1]
    (status,) = last.status
    values = {kv.key: float(kv.value) for kv in status.values}
    assert list(values) == list(FEATURES_NAMES)
    stamp = stamp_to_seconds(last.header.stamp)
    assert values["stamp"] == pytest.approx(stamp, abs=1e-9)
    assert last.header.frame_id == "softarm_base"
    twin = by_stamp[round(values["stamp"], 6)]
    np.testing.assert_array_equal([values[k] for k in FEATURES_NAMES], twin.data)
    np.testing.assert_allclose(
        [values["amplitude_x"], values["amplitude_y"], values["amplitude_z"]], [0.01, 0.02, 0.003], rtol=1e-3
    )
    assert values["phase_yx"] == pytest.approx(-0.5, abs=1e-3)
