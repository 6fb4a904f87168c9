"""ROS 2 node around the streaming feature estimators: ``tracker/pose`` in,
``estimator/features`` out.

Each pose is fed with its ``header.stamp`` (not the arrival time), so the estimate is the same
whatever the transport delay, in real time, in sim time or from a bag. Published:
(Ax, Ay, Az, φYX, φZX, settledness), metres and radians, after every accepted pose once
features exist, or at most ``publish_rate_hz`` times per second of stamp time.

The layout names every component twice over (softarm_ros.arrays "named" form): the first dim's
label is the comma-joined list every reader already parses, then one dim per component. Plotting
tools index a Float64MultiArray as ``data[k]`` whatever its layout, so with ``publish_named`` the
same values also go out on ``estimator/features_named`` as a diagnostic_msgs/DiagnosticArray
(header stamp = the pose's, one key per component), which PlotJuggler turns into series named
``.../amplitude_x`` ... ``.../phase_zx`` and Foxglove lists by key.
"""

from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from softarm_core.features import FEATURE_NAMES
from softarm_ros.arrays import named_array
from softarm_ros.contract import (
    ESTIMATOR_FEATURES,
    ESTIMATOR_FEATURES_NAMED,
    ESTIMATOR_RESET,
    SENSOR_QOS,
    TOPIC_QOS,
    TRACKER_POSE,
)
from softarm_ros.node import run_node
from softarm_ros.params import (
    Param,
    ParameterError,
    accept_integers_for_doubles,
    declare_parameters,
    watch_parameters,
)
from softarm_ros.stamps import stamp_to_seconds

from .adaptive import AdaptiveFourierEstimator
from .base import StreamingEstimator
from .lockin import LockInEstimator

# Float64MultiArray has no header, so the stamp (s) of the newest pose used travels as the last
# component: the learner then knows how old an estimate is, not just when it arrived.
FEATURES_NAMES = (*FEATURE_NAMES, "settledness", "stamp")
FEATURES_LABEL = ",".join(FEATURES_NAMES)
METHODS = ("lockin", "adaptive")
# Changing any of these rebuilds the estimator (what it learned no longer applies).
REBUILD_PARAMS = ("method", "frequency_hz", "lockin_periods", "settle_history_periods")

PARAMS = [
    Param("method", "lockin", f"estimator: {' | '.join(METHODS)}"),
    Param("frequency_hz", 1.0, "known signal frequency: must equal the CPG's frequency_hz, Hz", (0.01, 10.0)),
    Param("lockin_periods", 1.0, "lockin: sliding-window length in periods", (0.5, 100.0)),
    Param(
        "settle_history_periods",
        0.25,
        "settledness compares the features with their own values over this many periods (a short history "
        "checks they are not moving now; learner_node's dead time proves the window holds no transient)",
        (0.05, 10.0),
    ),
    Param("publish_rate_hz", 0.0, "most features messages per second of stamp time (0: one per pose)", (0.0, 10000.0)),
    Param("expected_frame_id", "softarm_base", "warn (once) when poses arrive in another frame"),
    Param(
        "publish_named",
        True,
        "also publish estimator/features_named (DiagnosticArray, one key per "
        "component) for plotting tools that do not read Float64MultiArray layouts",
    ),
]


def make_estimator(
    method: str, frequency_hz: float, lockin_periods: float, settle_history_periods: float = 1.0
) -> StreamingEstimator:
    if method == "lockin":
        return LockInEstimator(frequency_hz, periods=lockin_periods, settle_history_periods=settle_history_periods)
    if method == "adaptive":
        return AdaptiveFourierEstimator(frequency_hz, settle_history_periods=settle_history_periods)
    raise ValueError(f"unknown method '{method}' (choose from {', '.join(METHODS)})")


class EstimatorNode(Node):
    def __init__(self) -> None:
        super().__init__("estimator_node", namespace="softarm")
        self._values = declare_parameters(self, PARAMS)
        self._estimator = self._build(self._values)
        self._last_publish: float | None = None
        self._warned_frames: set[str] = set()
        accept_integers_for_doubles(self)
        watch_parameters(self, list(self._values), self._check, self._apply_parameters)
        self._pub = self.create_publisher(Float64MultiArray, ESTIMATOR_FEATURES, TOPIC_QOS)
        self._named_pub = self.create_publisher(DiagnosticArray, ESTIMATOR_FEATURES_NAMED, TOPIC_QOS)
        # A deep queue keeps a CPU-starved estimator (sim time at 10x on a busy machine) from losing poses.
        self._sub = self.create_subscription(PoseStamped, TRACKER_POSE, self._on_pose, SENSOR_QOS)
        self._reset_srv = self.create_service(Trigger, ESTIMATOR_RESET, self._on_reset)
        v = self._values
        self.get_logger().info(
            f"estimator_node: {v['method']} at {v['frequency_hz']:g} Hz"
            + (f" over {v['lockin_periods']:g} period(s)" if v["method"] == "lockin" else "")
            + f", publishing {self._pub.topic_name} ({FEATURES_LABEL}) "
            + (f"at most {v['publish_rate_hz']:g}/s" if v["publish_rate_hz"] > 0 else "per pose")
            + f" from {self._sub.topic_name}"
        )

    # -- parameters --------------------------------------------------------------------------
    @staticmethod
    def _build(v: dict) -> StreamingEstimator:
        try:
            return make_estimator(v["method"], v["frequency_hz"], v["lockin_periods"], v["settle_history_periods"])
        except ValueError as e:
            raise ParameterError(str(e)) from e

    @staticmethod
    def _check(v: dict) -> str:
        if v["method"] not in METHODS:
            return f"method must be one of {', '.join(METHODS)}"
        return ""

    def _apply_parameters(self, changed: dict) -> None:
        self._values.update(changed)
        if changed.keys() & set(REBUILD_PARAMS):
            self._estimator = self._build(self._values)
            self._last_publish = None
        self.get_logger().info("parameters set: " + ", ".join(f"{k}={v}" for k, v in sorted(changed.items())))

    # -- data ----------------------------------------------------------------------------------
    def _on_pose(self, msg: PoseStamped) -> None:
        frame = msg.header.frame_id
        if frame != self._values["expected_frame_id"] and frame not in self._warned_frames:
            self._warned_frames.add(frame)
            self.get_logger().warning(
                f"poses in frame '{frame}', expected '{self._values['expected_frame_id']}': using them as they are"
            )
        t = stamp_to_seconds(msg.header.stamp)
        p = msg.pose.position
        position = (p.x, p.y, p.z)
        if not all(math.isfinite(c) for c in position):
            self.get_logger().warning(f"rejecting non-finite pose {position}", throttle_duration_sec=2.0)
            return
        last = self._last_publish
        try:
            self._estimator.update(t, position)
        except ValueError:
            # Stamps went back: a bag loop or a restarted simulator. Old data means nothing now.
            self.get_logger().warning(f"pose stamps went back to {t:.3f} s: estimator reset")
            self._estimator.reset()
            self._last_publish = last = None
            self._estimator.update(t, position)
        rate = self._values["publish_rate_hz"]
        if rate > 0.0 and last is not None and t - last < 1.0 / rate:
            return
        features = self._estimator.features
        if features is None:
            return
        values = [*features, self._estimator.settledness, t]
        self._pub.publish(named_array(values, FEATURES_NAMES))
        if self._values["publish_named"]:
            self._named_pub.publish(self._named(values, msg))
        self._last_publish = t

    def _named(self, values: list[float], pose: PoseStamped) -> DiagnosticArray:
        # repr: the shortest text that parses back to the same double.
        status = DiagnosticStatus(
            level=DiagnosticStatus.OK,
            name="features",
            hardware_id=self.get_name(),
            message=self._values["method"],
            values=[KeyValue(key=k, value=repr(float(v))) for k, v in zip(FEATURES_NAMES, values)],
        )
        out = DiagnosticArray(status=[status])
        out.header.stamp = pose.header.stamp
        out.header.frame_id = pose.header.frame_id
        return out

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._estimator.reset()
        self._last_publish = None
        response.success = True
        response.message = f"{self._values['method']} estimator reset"
        self.get_logger().info(response.message)
        return response


def main(args: list[str] | None = None) -> int:
    return run_node(EstimatorNode, "estimator_node", args)


if __name__ == "__main__":
    raise SystemExit(main())
