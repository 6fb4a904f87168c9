"""softarm-demo's own rclpy node, spun in a background thread: the SetTarget client, the recording
of tracker/pose (and of the rest into the bag), and the learner's progress as log lines.

rclpy is imported when a client is made, so the rest of the demo (and its ``--help``) runs without it.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from softarm_ros.stamps import nanoseconds_to_seconds, stamp_to_seconds

from .demo_rows import Row, log
from .description import NAMESPACE
from .processes import Rig, graph_missing


class GraphClient:
    """The demo's rclpy node, spun in a background thread: SetTarget client, pose recording, progress."""

    def __init__(self, bag_path: Path | None, sim_time: bool, setup: Callable[[Any], None] | None = None) -> None:
        """``setup(node)``: extra subscriptions etc., made before the spinning starts."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.serialization import deserialize_message
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import Float64MultiArray

        from softarm_interfaces.srv import SetTarget
        from softarm_ros.contract import (
            CPG_PARAMS,
            ESTIMATOR_FEATURES,
            LEARNER_PROGRESS,
            LEARNER_SET_TARGET,
            STREAM_QOS,
            TRACKER_POSE,
        )

        from .bag import BagRecorder

        # Python's own SIGINT handling (KeyboardInterrupt in the main thread) drives the cleanup.
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        self._rclpy = rclpy
        # On sim time the node clock follows /clock: "now" stays right even when the pose queue
        # runs behind, and the bag's timestamps are sim time (ros2 bag record --use-sim-time).
        self.node = rclpy.create_node(
            f"softarm_demo_{os.getpid()}",
            namespace=NAMESPACE,
            parameter_overrides=[Parameter("use_sim_time", value=sim_time)],
        )
        self._lock = threading.Lock()
        self._stamps: list[float] = []
        self._positions: list[tuple[float, float, float]] = []
        self._last_progress: tuple[str | None, str | None] = (None, None)
        self._deserialize = lambda raw: deserialize_message(raw, PoseStamped)
        topics = {TRACKER_POSE: PoseStamped}
        if bag_path is not None:  # the rest of what `ros2 bag record` would take in the demo
            topics |= {
                CPG_PARAMS: Float64MultiArray,
                ESTIMATOR_FEATURES: Float64MultiArray,
                LEARNER_PROGRESS: DiagnosticStatus,
            }
        self.recorder = BagRecorder(self.node, bag_path, topics, on_message={TRACKER_POSE: self._on_pose})
        self.node.create_subscription(DiagnosticStatus, LEARNER_PROGRESS, self._on_progress, STREAM_QOS)
        self.client = self.node.create_client(SetTarget, LEARNER_SET_TARGET)
        self._srv = SetTarget
        if setup is not None:
            setup(self.node)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name="demo-spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            self.executor.spin()
        except (ExternalShutdownException, KeyboardInterrupt):
            pass

    def _on_pose(self, raw: bytes, _recv_ns: int) -> None:
        msg = self._deserialize(raw)
        p = msg.pose.position
        with self._lock:
            self._stamps.append(stamp_to_seconds(msg.header.stamp))
            self._positions.append((p.x, p.y, p.z))

    def _on_progress(self, msg: Any) -> None:
        v = {kv.key: kv.value for kv in msg.values}
        key = (v.get("request"), v.get("iteration"))
        # One line per finished learn iteration (the next one's start repeats its error).
        if v.get("mode") == "learn" and v.get("error") not in (None, "", "nan") and key != self._last_progress:
            self._last_progress = key
            log(
                f"    learn request #{v.get('request')} iteration {v.get('iteration')}/{v.get('max_iterations')}: "
                f"error {float(v['error']):.4f}, σ {float(v.get('sigma', 'nan')):.3g} ({v.get('state')})"
            )

    def now(self) -> float:
        """The node clock, s (sim time on a sim-time rig; 0 before the first /clock)."""
        return nanoseconds_to_seconds(self.node.get_clock().now().nanoseconds)

    def latest_stamp(self) -> float:
        with self._lock:
            return self._stamps[-1] if self._stamps else math.nan

    def poses(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            t = np.array(self._stamps)
            p = np.array(self._positions).reshape(-1, 3)
        keep = (t >= t0) & (t <= t1)
        return t[keep], p[keep]

    def all_poses(self) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            return np.array(self._stamps), np.array(self._positions).reshape(-1, 3)

    def wait_ready(self, rig: Rig, timeout: float) -> None:
        rig.wait(
            lambda: (
                self.client.service_is_ready()
                and not graph_missing(self.node, rig.config)
                and self._stamps
                and self.now() > 0
            ),
            timeout,
            lambda: f"the rig to come up (missing: {', '.join(graph_missing(self.node, rig.config)) or 'poses'})",
        )

    def call(self, row: Row, rig: Rig, timeout: float, *, max_iterations: int = 0, tolerance: float = 0.0) -> None:
        """Send row's target in row.mode, wait for the response, fill in the row."""
        ax, ay, az, pyx, pzx = (float(v) for v in row.target)
        req = self._srv.Request(
            amplitude_x=ax,
            amplitude_y=ay,
            amplitude_z=az,
            phase_yx=pyx,
            phase_zx=pzx,
            mode=row.mode,
            max_iterations=max_iterations,
            tolerance=tolerance,
            wait=True,
        )
        row.t_start = self.now()
        wall0 = time.monotonic()
        future = self.client.call_async(req)
        rig.wait(future.done, timeout, f"the response to {row.label}")
        row.wall_s = time.monotonic() - wall0
        row.t_response = self.now()
        row.sim_s = row.t_response - row.t_start
        resp = future.result()
        row.success, row.message = bool(resp.success), resp.message
        row.achieved, row.cpg_params = np.array(resp.achieved, float), np.array(resp.cpg_params, float)
        row.error, row.iterations = float(resp.error), int(resp.iterations)

    def close(self) -> None:
        self.recorder.close()
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown()
        self._thread.join(timeout=2.0)


def record_joint_states(node: Any, log_to: list[tuple[float, list[float]]]) -> None:
    """Keep (stamp, tendon shortenings) of every joint_states message (the twin pictures pose the arm so)."""
    from sensor_msgs.msg import JointState

    from softarm_ros.contract import JOINT_STATES, STREAM_QOS

    def on_joints(msg: JointState) -> None:
        log_to.append((stamp_to_seconds(msg.header.stamp), list(msg.position)))

    node.create_subscription(JointState, f"{NAMESPACE}/{JOINT_STATES}", on_joints, STREAM_QOS)
