"""sim_node with a mismatched arm (issue 8, item 4): per-module geometry, tendon gains and offsets
and a tracker frame offset; it publishes the poses softarm_sim.calibration predicts, joint_states
the motor positions, and refuses lists of the wrong length with exit code 2."""

from __future__ import annotations

import math
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import helpers
from softarm_sim.calibration import SimModel

pytestmark = pytest.mark.graph

try:
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState
except ImportError as exc:
    pytest.fail(f"{exc}: build and source the workspace (bash scripts/setup_env.sh)", pytrace=False)

NS = "/softarm"
STARTUP = 60.0
PARAMS = {
    "module_rest_length": [0.27],
    "module_actuator_radius": [0.045],
    "module_bias": [0.015],
    "tendon_gains": [1.0, 0.9, 1.1],
    "tendon_offsets": [0.002, -0.001, 0.0],
    "tracker_translation": [0.1, -0.05, 0.3],
    "tracker_rpy_deg": [10.0, -5.0, 60.0],
}


def _arg(v: Any) -> str:
    return "[" + ",".join(repr(float(x)) for x in v) + "]"


def sim_command(install: Path, **params: Any) -> list[str]:
    cmd = [str(install / "softarm_sim" / "lib" / "softarm_sim" / "sim_node"), "--ros-args"]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={_arg(v) if isinstance(v, list) else v}"]
    return cmd


def test_sim_node_publishes_the_calibrated_poses(
    install_dir: Path, start_process: Callable[..., Any], ros_env: dict, rclpy_node: Any
) -> None:
    start_process(sim_command(install_dir, **PARAMS), ros_env, name="sim_node")
    node = rclpy_node
    model = SimModel.from_parameters(PARAMS)
    x = np.array([0.02, 0.005, 0.012])
    pub = node.create_publisher(JointState, f"{NS}/cpg/command", 10)
    poses: list[tuple[np.ndarray, np.ndarray]] = []
    joints: list[np.ndarray] = []

    def on_pose(m: PoseStamped) -> None:
        p, q = m.pose.position, m.pose.orientation
        poses.append((np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])))

    node.create_subscription(PoseStamped, f"{NS}/tracker/pose", on_pose, 100)
    node.create_subscription(JointState, f"{NS}/joint_states", lambda m: joints.append(np.array(m.position)), 10)

    def send() -> None:
        msg = JointState(name=["tendon_1", "tendon_2", "tendon_3"], position=x.tolist(), velocity=[0.0] * 3)
        msg.header.stamp = node.get_clock().now().to_msg()
        pub.publish(msg)

    node.create_timer(0.02, send)
    helpers.spin_until(
        node,
        lambda: joints and np.allclose(joints[-1], x, atol=1e-9),
        STARTUP,
        lambda: f"joint_states to reach the command {x} (last {joints[-1:]})",
    )
    # joint_states reports the motor positions; the arm bends under gain * x + offset.
    n = len(poses)
    helpers.spin_until(node, lambda: len(poses) >= n + 20, 10.0, "tracker poses")
    want_p, want_q = model.calibration.tip_pose(x, model.layout)
    got_p, got_q = poses[-1]
    np.testing.assert_allclose(got_p, want_p, atol=1e-9)
    assert abs(float(np.dot(got_q, want_q))) == pytest.approx(1.0, abs=1e-9)
    # ... which is not the nominal arm's pose, nor the nominal pose moved by the frame alone.
    nominal_p, _ = SimModel.from_parameters({}).calibration.tip_pose(x, SimModel.nominal().layout)
    assert np.linalg.norm(got_p - nominal_p) > 0.05
    frame_only = model.calibration.to_tracker(SimModel.nominal().calibration.tip_pose(x, model.layout)[0])
    assert np.linalg.norm(got_p - frame_only) > 1e-3
    angle = math.degrees(2 * math.acos(min(1.0, abs(float(np.dot(got_q, [0, 0, 0, 1]))))))
    assert angle > 5.0  # the tracker frame turns the reported orientation too


@pytest.mark.parametrize(
    ("name", "value", "needs"),
    [
        ("tendon_gains", [1.0, 1.0], "needs 6 values (one per tendon of 2 modules x 3 tendons"),
        ("tendon_offsets", [0.0] * 3, "needs 6 values (one per tendon of 2 modules x 3 tendons"),
        ("module_rest_length", [0.25], "needs 2 values (one per module of 2 modules x 3 tendons)"),
        ("tracker_rpy_deg", [0.0, 0.0], "needs 3 values (roll, pitch, yaw in deg)"),
        ("tendon_gains", [1.0, 1.0, 1.0, 1.0, 1.0, -1.0], "tendon_gains must lie in"),
    ],
)
def test_bad_calibration_parameters_exit_2(
    install_dir: Path, ros_env: dict, name: str, value: list, needs: str
) -> None:
    p = subprocess.run(
        sim_command(install_dir, modules=2, **{name: value}),
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=STARTUP,
    )
    assert p.returncode == 2, p.stdout + p.stderr
    out = p.stdout + p.stderr
    assert needs in out and (name in out or "tendon_gains" in out), out
