"""marker_node: the arm in RViz. ``/softarm/markers`` (visualization_msgs/MarkerArray, frame
``softarm_base``), ``publish_rate_hz`` times per second:

- ``backbone`` (LINE_STRIP) and ``joints`` (SPHERE_LIST: base, module ends): the PCC backbone of
  every module (softarm_sim.pcc.backbone) of the newest ``joint_states`` (tendon_1..tendon_3N, m);
- ``tip_path`` (LINE_STRIP): the ``tracker/pose`` positions of the last period (1/frequency_hz of
  stamp time);
- ``ideal`` (LINE_STRIP, closed): the exact steady tip path of the newest ``cpg/params`` action
  (softarm_sim.steady.steady_tip), what the tip path converges to on the kinematic arm.

A part without data yet is left out (and deleted in RViz once it had been shown: DELETE). Stamps
are those of the data drawn, so a replayed bag draws in bag time; the timer runs on the steady
clock, so the markers keep coming while sim time or a bag is paused.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from geometry_msgs.msg import Point, PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, Float64MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from softarm_core.layout import ArmLayout, ModuleGeometry
from softarm_cpg.network import CPGConfig
from softarm_ros.contract import CPG_PARAMS, JOINT_STATES, MARKERS, STREAM_QOS, TOPIC_QOS, TRACKER_POSE
from softarm_ros.joint_state import ordered
from softarm_ros.node import run_node
from softarm_ros.params import Param, ParameterError, accept_integers_for_doubles, declare_parameters, watch_parameters
from softarm_ros.stamps import stamp_to_seconds
from softarm_sim.pcc import backbone
from softarm_sim.steady import steady_tip

FRAME = "softarm_base"
IDEAL_SAMPLES = 64
MAX_PATH_POINTS = 5000  # tip path: a 1 kHz tracker over a 1 Hz period fits; older points are dropped

PARAMS = [
    Param(
        "modules",
        1,
        "modules of the arm in series (three tendons each; joint names tendon_1..tendon_3N)",
        (1, 100),
        read_only=True,
    ),
    Param("rest_length", 0.25, "module rest length L0, m (as sim_node's)", (0.01, 10.0), read_only=True),
    Param(
        "actuator_radius",
        0.05,
        "actuator distance d from the backbone, m (as sim_node's)",
        (0.001, 1.0),
        read_only=True,
    ),
    Param("bias", 0.01, "fixed bias shortening b of every actuator, m (as sim_node's)", (0.0, 10.0), read_only=True),
    Param(
        "frequency_hz",
        1.0,
        "CPG frequency: the tip path covers one period, the ideal path is its steady state, Hz",
        (0.01, 10.0),
    ),
    Param("publish_rate_hz", 10.0, "marker arrays per second (steady clock)", (0.1, 100.0), read_only=True),
    Param("points_per_module", 20, "backbone points per module", (1, 1000)),
    Param("line_width", 0.004, "backbone line width, m (paths: half of it)", (0.0001, 0.1)),
]
# (r, g, b, a) per marker namespace
COLOURS = {
    "backbone": (0.9, 0.5, 0.1, 1.0),
    "joints": (0.2, 0.2, 0.2, 1.0),
    "tip_path": (0.1, 0.4, 0.9, 1.0),
    "ideal": (0.1, 0.7, 0.2, 0.8),
}


class MarkerNode(Node):
    def __init__(self) -> None:
        super().__init__("marker_node", namespace="softarm")
        v = self._values = declare_parameters(self, PARAMS)
        try:
            geometry = ModuleGeometry(v["rest_length"], v["actuator_radius"], v["bias"])
            self._layout = ArmLayout.uniform(v["modules"], geometry)
        except ValueError as e:
            raise ParameterError(str(e)) from e
        accept_integers_for_doubles(self)
        watch_parameters(self, ["frequency_hz", "points_per_module", "line_width"], lambda _: "", self._apply)
        self._joints: tuple[JointState, np.ndarray] | None = None
        self._path: deque[tuple[float, tuple[float, float, float]]] = deque(maxlen=MAX_PATH_POINTS)
        self._path_stamp = None
        self._action: np.ndarray | None = None
        self._ideal: np.ndarray | None = None
        self._params_stamp = None
        self._shown: set[str] = set()
        self._pub = self.create_publisher(MarkerArray, MARKERS, TOPIC_QOS)
        self._subs = [
            self.create_subscription(JointState, JOINT_STATES, self._on_joints, TOPIC_QOS),
            self.create_subscription(PoseStamped, TRACKER_POSE, self._on_pose, STREAM_QOS),
            self.create_subscription(Float64MultiArray, CPG_PARAMS, self._on_params, TOPIC_QOS),
        ]
        self._timer = self.create_timer(
            1.0 / v["publish_rate_hz"], self._publish, clock=Clock(clock_type=ClockType.STEADY_TIME)
        )
        self.get_logger().info(
            f"marker_node: {self._layout.describe()}, {self._pub.topic_name} at {v['publish_rate_hz']:g}/s in {FRAME}"
        )

    def _apply(self, changed: dict) -> None:
        self._values.update(changed)
        if "frequency_hz" in changed and self._action is not None:
            self._ideal = self._steady(self._action)

    # -- inputs --------------------------------------------------------------------------------
    def _on_joints(self, msg: JointState) -> None:
        try:
            x, _ = ordered(msg, self._layout.joint_names, velocities=False)
        except ValueError as e:
            self.get_logger().warning(f"ignoring joint_states: {e}", throttle_duration_sec=5.0)
            return
        self._joints = (msg, x)

    def _on_pose(self, msg: PoseStamped) -> None:
        p = msg.pose.position
        point = (p.x, p.y, p.z)
        if not np.all(np.isfinite(point)):
            return
        t = stamp_to_seconds(msg.header.stamp)
        if self._path and t < self._path[-1][0]:  # stamps went back (bag loop, restarted sim)
            self._path.clear()
        self._path.append((t, point))
        self._path_stamp = msg.header.stamp
        horizon = t - 1.0 / self._values["frequency_hz"]
        while self._path and self._path[0][0] < horizon:
            self._path.popleft()

    def _on_params(self, msg: Float64MultiArray) -> None:
        try:
            action = self._layout.check_action(np.asarray(msg.data, dtype=float))
            ideal = self._steady(action)
        except ValueError as e:
            self.get_logger().warning(f"ignoring cpg/params: {e}", throttle_duration_sec=5.0)
            return
        self._action, self._ideal = action, ideal
        self._params_stamp = self.get_clock().now().to_msg()  # Float64MultiArray has no header

    def _steady(self, action: np.ndarray) -> np.ndarray:
        tip = steady_tip(action, CPGConfig(self._values["frequency_hz"]), self._layout, samples=IDEAL_SAMPLES)
        return np.vstack([tip, tip[:1]])  # closed: one period returns to its start

    # -- output ----------------------------------------------------------------------------------
    def _marker(self, ns: str, kind: int, points: np.ndarray, stamp, width: float) -> Marker:
        m = Marker(ns=ns, id=0, type=kind, action=Marker.ADD)
        m.header.frame_id = FRAME
        m.header.stamp = stamp
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = width
        m.color = ColorRGBA(r=COLOURS[ns][0], g=COLOURS[ns][1], b=COLOURS[ns][2], a=COLOURS[ns][3])
        m.points = [Point(x=float(a), y=float(b), z=float(c)) for a, b, c in points]
        return m

    def markers(self) -> MarkerArray:
        """The current MarkerArray (what the timer publishes)."""
        w = self._values["line_width"]
        out: list[Marker] = []
        if self._joints is not None:
            msg, x = self._joints
            p = int(self._values["points_per_module"])
            points = backbone(x, self._layout, p)
            out.append(self._marker("backbone", Marker.LINE_STRIP, points, msg.header.stamp, w))
            out.append(self._marker("joints", Marker.SPHERE_LIST, points[::p], msg.header.stamp, 2.5 * w))
        if len(self._path) >= 2:
            path = np.array([q for _, q in self._path])
            out.append(self._marker("tip_path", Marker.LINE_STRIP, path, self._path_stamp, 0.5 * w))
        if self._ideal is not None:
            out.append(self._marker("ideal", Marker.LINE_STRIP, self._ideal, self._params_stamp, 0.5 * w))
        present = {m.ns for m in out}
        for ns in sorted(self._shown - present):  # e.g. the path after stamps went back
            gone = Marker(ns=ns, id=0, action=Marker.DELETE)
            gone.header.frame_id = FRAME
            out.append(gone)
        self._shown = present
        return MarkerArray(markers=out)

    def _publish(self) -> None:
        array = self.markers()
        if array.markers:
            self._pub.publish(array)


def main(args: list[str] | None = None) -> int:
    return run_node(MarkerNode, "marker_node", args)


if __name__ == "__main__":
    raise SystemExit(main())
