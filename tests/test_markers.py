"""The arm as RViz markers (issue 9, item 5): softarm_sim.pcc.backbone and marker_node.

- backbone(): (N·P + 1, 3) points, the base at the origin, neighbours ≈ s_m/P apart along each
  module's arc, the last point the tip of tip_pose (one and two modules, batched).
- sim_node + cpg_node + marker_node as processes, an action on cpg/params as the learner sends
  it: every marker in softarm_base; the backbone from the origin with the right spacing and its
  last point the tracker pose of the same stamp (the kinematic sim publishes both per step);
  the tip path of one period; the ideal path closed, equal to steady_tip of the action, and the
  settled tip path lying on it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from helpers import spin_until
from softarm_core.layout import ArmLayout, ModuleGeometry
from softarm_cpg.network import ACTION_LABEL, CPGConfig
from softarm_ros.arrays import labelled_array
from softarm_sim.pcc import backbone, tip_pose
from softarm_sim.steady import steady_tip

NS = "/softarm"
STARTUP = 30.0
ACTION = np.array([0.01, 0.015, 0.02, math.radians(120.0), math.radians(240.0)])


# ================================================================================ backbone()


@pytest.mark.parametrize("modules", [1, 2, 3])
def test_backbone_runs_from_the_base_to_the_tip(modules: int) -> None:
    layout = ArmLayout.uniform(modules)
    rng = np.random.default_rng(modules)
    x = rng.uniform(0.0, 0.03, (4, layout.n_tendons))
    x[0] = 0.0  # straight
    p = 12
    points = backbone(x, layout, p)
    assert points.shape == (4, modules * p + 1, 3)
    np.testing.assert_array_equal(points[:, 0], 0.0)
    np.testing.assert_allclose(points[:, -1], tip_pose(x, layout)[0], atol=1e-12)
    # each module's end is that module's tip in the chain (the tip of the first m modules)
    for m in range(1, modules):
        sub = ArmLayout.uniform(m)
        np.testing.assert_allclose(points[:, m * p], tip_pose(x[:, : 3 * m], sub)[0], atol=1e-12)
    # neighbours: chords of arcs of length s_m/P, ≤ s_m/P and within the bend's chord ratio of it
    g = ModuleGeometry()
    steps = np.linalg.norm(np.diff(points, axis=1), axis=-1).reshape(4, modules, p)
    arc = (g.rest_length - g.bias - x.reshape(4, modules, 3).mean(axis=-1)) / p
    assert np.all(steps <= arc[..., None] * (1 + 1e-12))
    np.testing.assert_allclose(steps, np.broadcast_to(arc[..., None], steps.shape), rtol=1e-3)
    np.testing.assert_allclose(points[0, :, :2], 0.0, atol=1e-15)  # straight: on the z axis
    np.testing.assert_allclose(points[0, :, 2], np.linspace(0.0, modules * 0.24, modules * p + 1), atol=1e-12)


def test_backbone_of_one_configuration_and_bad_input() -> None:
    layout = ArmLayout.uniform(1)
    x = np.array([0.02, 0.0, 0.0])
    pts = backbone(x, ModuleGeometry(), 1)
    assert pts.shape == (2, 3)
    np.testing.assert_allclose(pts[1], tip_pose(x, layout)[0], rtol=1e-12, atol=1e-15)
    assert pts[1, 0] > 0.0  # shortening tendon 1 (on +x) bends the tip towards +x
    with pytest.raises(ValueError, match="tendons"):
        backbone(np.zeros(4), layout)
    with pytest.raises(ValueError, match="points_per_module"):
        backbone(x, layout, 0)


# =========================================================================== marker_node


def _points(marker: Any) -> np.ndarray:
    return np.array([[p.x, p.y, p.z] for p in marker.points]).reshape(-1, 3)


def _distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(np.einsum("pkd,kd->pk", points[:, None] - a, ab) / np.einsum("kd,kd->k", ab, ab), 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.linalg.norm(points[:, None] - closest, axis=-1).min(axis=1)


def test_marker_node_draws_backbone_tip_path_and_ideal(rclpy_node: Any, launch: Callable[..., Any]) -> None:
    pytest.importorskip("rclpy")
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Float64MultiArray
    from visualization_msgs.msg import Marker, MarkerArray

    node = rclpy_node
    p = 15
    launch("softarm_sim", "sim_node", seed=0)
    launch("softarm_cpg", "cpg_node")
    launch("softarm_bringup", "marker_node", points_per_module=p, publish_rate_hz=20.0)
    arrays: list[Any] = []
    poses: dict[tuple[int, int], np.ndarray] = {}

    def on_pose(m: Any) -> None:
        poses[(m.header.stamp.sec, m.header.stamp.nanosec)] = np.array(
            [m.pose.position.x, m.pose.position.y, m.pose.position.z]
        )

    node.create_subscription(MarkerArray, f"{NS}/markers", arrays.append, 10)
    node.create_subscription(PoseStamped, f"{NS}/tracker/pose", on_pose, 500)
    params = node.create_publisher(Float64MultiArray, f"{NS}/cpg/params", 10)
    spin_until(node, lambda: params.get_subscription_count() >= 2, STARTUP, "cpg_node and marker_node on cpg/params")
    params.publish(labelled_array(ACTION, ACTION_LABEL))  # the learner's path

    def latest() -> dict[str, Any]:
        return {m.ns: m for m in arrays[-1].markers} if arrays else {}

    spin_until(node, lambda: {"backbone", "joints", "tip_path", "ideal"} <= set(latest()), STARTUP, "all four markers")
    # Let the CPG and the arm settle on the action (~1 s), then one period more for the tip path.
    t0 = node.get_clock().now().nanoseconds
    spin_until(node, lambda: node.get_clock().now().nanoseconds - t0 > 3e9, 10.0, "3 s of markers")
    arrays.clear()
    spin_until(node, lambda: len(arrays) >= 5, 10.0, "5 more marker arrays")

    matched = 0
    for array in arrays:
        by_ns = {m.ns: m for m in array.markers}
        assert {m.header.frame_id for m in array.markers} == {"softarm_base"}
        assert all(m.action == Marker.ADD for m in array.markers)
        bone = by_ns["backbone"]
        assert bone.type == Marker.LINE_STRIP
        pts = _points(bone)
        assert pts.shape == (p + 1, 3)
        np.testing.assert_array_equal(pts[0], 0.0)
        steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        np.testing.assert_allclose(steps, steps.mean(), rtol=1e-9)  # constant curvature: equal chords
        assert 0.22 / p < steps.mean() <= 0.24 / p  # s = L0 − b − mean(x) with 0 ≤ x ≤ 0.04
        np.testing.assert_allclose(_points(by_ns["joints"]), pts[[0, -1]])
        key = (bone.header.stamp.sec, bone.header.stamp.nanosec)
        if key in poses:  # the kinematic sim publishes the pose of the same joint_states per step
            np.testing.assert_allclose(pts[-1], poses[key], atol=1e-6)
            matched += 1
    assert matched >= 1, "no backbone stamp matched a tracker pose"

    m = latest()
    ideal = _points(m["ideal"])
    want = steady_tip(ACTION, CPGConfig(1.0), ArmLayout.uniform(1), samples=64)
    assert ideal.shape == (65, 3)
    np.testing.assert_array_equal(ideal[0], ideal[-1])  # closed over one period
    np.testing.assert_allclose(ideal[:-1], want, atol=1e-6)
    path = _points(m["tip_path"])
    assert 50 <= len(path) <= 102, f"{len(path)} tip path points over one period at 100 Hz"
    # Settled: the tip runs on the ideal path (the kinematic arm has no lag or noise).
    gap = _distance_to_polyline(path, ideal)
    assert gap.max() < 1e-3, f"tip path up to {gap.max() * 1e3:.2f} mm off the ideal path"
    # ...and covers it: the path's extent in each axis is the ideal's.
    np.testing.assert_allclose(np.ptp(path, axis=0), np.ptp(ideal, axis=0), atol=1e-3)
