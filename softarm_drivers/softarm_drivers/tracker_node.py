"""ROS 2 driver for the trakSTAR tracker: publishes the tip pose as ``tracker/pose``.

Threading: a reader thread (``TrakstarReader``) owns the serial port, so no serial read ever
blocks the executor. Each decoded sample is stamped from the node clock with its measurement time
(in stream mode, records that one read returns together are back-dated a period apart:
``trakstar.stream_times``), queued, and a guard condition wakes the executor, which publishes it.
"""

from __future__ import annotations

import collections
import math
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.duration import Duration
from rclpy.node import Node

from softarm_core.frames import Transform, from_wxyz
from softarm_drivers import trakstar_protocol as tp
from softarm_drivers.trakstar import TrakstarConfig, TrakstarReader
from softarm_ros.contract import DIAGNOSTICS, TOPIC_QOS, TRACKER_POSE
from softarm_ros.diagnostics import ERROR, OK, WARN, diagnostics
from softarm_ros.node import run_node
from softarm_ros.params import (
    Param,
    ParameterError,
    accept_integers_for_doubles,
    declare_parameters,
    float_list,
    watch_parameters,
)
from softarm_ros.stamps import seconds_to_nanoseconds

# The device and reader settings are read at start-up (read-only); the published frame and the
# tracker -> base transform are applied live (LIVE_PARAMS), e.g. while calibrating the mount.
PARAMS = [
    Param(
        "port",
        "/dev/ttyUSB0",
        "serial device of the trakSTAR (a stable /dev/serial/by-id path is best)",
        read_only=True,
    ),
    Param("baud_rate", 115200, "RS-232 baud rate (must match the unit's setting)", (1200, 4000000), read_only=True),
    Param(
        "sensor_address", 0, "FBB address for RS232-TO-FBB prefix, 0 = standalone/no prefix", (0, 14), read_only=True
    ),
    Param("group_mode", False, "records carry a trailing address byte (unit set up for group mode)", read_only=True),
    Param(
        "measurement_rate",
        80.0,
        "measurement rate, Hz (also the poll rate in poll mode)",
        (20.0, 255.0),
        read_only=True,
    ),
    Param("range_inches", 36, "position full scale: 36 or 72 inch", (36, 72), read_only=True, step=36),
    Param("hemisphere", "forward", "operating hemisphere: forward, aft, upper, lower, left, right", read_only=True),
    Param("record_format", "position_quaternion", "position_quaternion or position_angles", read_only=True),
    Param("mode", "stream", "stream (unit streams at the rate) or poll (POINT at the rate)", read_only=True),
    Param("frame_id", "softarm_base", "frame of the published pose"),
    Param("transform_translation", [0.0, 0.0, 0.0], "tracker origin in the arm base frame, m (x, y, z)"),
    Param("transform_rpy_deg", [0.0, 0.0, 0.0], "tracker frame orientation in the base frame: roll, pitch, yaw, deg"),
    Param(
        "timeout", 1.0, "no valid record for this long = device silent -> reconnect, s", (0.05, 60.0), read_only=True
    ),
    Param("reconnect_min_delay", 0.5, "first reconnect back-off, s", (0.01, 60.0), read_only=True),
    Param("reconnect_max_delay", 5.0, "longest reconnect back-off, s", (0.01, 600.0), read_only=True),
    Param("rts_reset", False, "pulse RTS on connect to reset the unit (behaviour unconfirmed)", read_only=True),
    Param("verify_config", True, "read back scaling and rate with EXAMINE VALUE after configuring", read_only=True),
    Param("diagnostic_period", 1.0, "period of /diagnostics messages, s", (0.05, 60.0), read_only=True),
]
LIVE_PARAMS = ("frame_id", "transform_translation", "transform_rpy_deg")


def _transform(v: dict) -> Transform:
    """The tracker -> base transform of v (ParameterError naming a wrong-sized or non-finite list)."""
    translation = float_list(v, "transform_translation", 3)
    rpy = float_list(v, "transform_rpy_deg", 3)
    if not all(math.isfinite(x) for x in (*translation, *rpy)):
        raise ParameterError("transform_translation and transform_rpy_deg must be finite")
    return Transform.from_rpy_degrees(translation, rpy)


class TrackerNode(Node):
    def __init__(self) -> None:
        super().__init__("tracker_node", namespace="softarm")
        v = declare_parameters(self, PARAMS)
        self._config = TrakstarConfig(
            port=v["port"],
            baud_rate=v["baud_rate"],
            address=v["sensor_address"],
            rate_hz=v["measurement_rate"],
            range_inches=v["range_inches"],
            hemisphere=v["hemisphere"],
            record_format=v["record_format"],
            mode=v["mode"],
            group_mode=v["group_mode"],
            timeout=v["timeout"],
            reconnect_min=v["reconnect_min_delay"],
            reconnect_max=v["reconnect_max_delay"],
            rts_reset=v["rts_reset"],
            verify_config=v["verify_config"],
        )
        try:
            self._config.validate()
        except ValueError as e:
            raise ParameterError(str(e)) from e
        self._frame_id = v["frame_id"]
        self._transform = _transform(v)
        self._pub = self.create_publisher(PoseStamped, TRACKER_POSE, TOPIC_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, TOPIC_QOS)
        self._queue: collections.deque = collections.deque(maxlen=1000)
        self._queue_lock = threading.Lock()
        self._wake = self.create_guard_condition(self._publish_queued)
        self._published = 0
        self._rate_window = (time.monotonic(), 0)
        self._diag_timer = self.create_timer(v["diagnostic_period"], self._publish_diagnostics)
        accept_integers_for_doubles(self)  # `transform_translation [0, 0, 1]` means doubles
        watch_parameters(self, LIVE_PARAMS, self._check_live, self._apply_live)
        self._reader = TrakstarReader(self._config, self._on_sample, self.get_logger())
        self._reader.start()
        self.get_logger().info(
            f"tracker_node started: {self._config.port}, publishing {self._pub.topic_name} in '{self._frame_id}'"
        )

    # Live parameters: applied in the executor thread, like the publishing that uses them.
    @staticmethod
    def _check_live(v: dict) -> str:
        try:
            _transform(v)
        except ValueError as e:
            return str(e)
        return ""

    def _apply_live(self, changed: dict) -> None:
        self._frame_id = self.get_parameter("frame_id").value
        self._transform = _transform({n: self.get_parameter(n).value for n in LIVE_PARAMS})
        self.get_logger().info("parameters set: " + ", ".join(f"{k}={v}" for k, v in sorted(changed.items())))

    # Reader thread: stamp with the measurement time, hand over to the executor.
    def _on_sample(self, sample: tp.Sample, measured: float) -> None:
        age_ns = max(0, seconds_to_nanoseconds(time.monotonic() - measured))
        stamp = (self.get_clock().now() - Duration(nanoseconds=age_ns)).to_msg()
        with self._queue_lock:
            self._queue.append((stamp, sample))
        self._wake.trigger()

    def _publish_queued(self) -> None:
        while True:
            with self._queue_lock:
                if not self._queue:
                    return
                stamp, sample = self._queue.popleft()
            p, q = self._transform.apply(sample.position, from_wxyz(sample.quaternion))
            msg = PoseStamped()
            msg.header.stamp = stamp
            msg.header.frame_id = self._frame_id
            msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(c) for c in p)
            o = msg.pose.orientation
            o.x, o.y, o.z, o.w = (float(c) for c in q)
            self._pub.publish(msg)
            self._published += 1

    def _publish_diagnostics(self) -> None:
        s = self._reader.stats
        now = time.monotonic()
        t0, n0 = self._rate_window
        rate = (self._published - n0) / max(now - t0, 1e-6)
        self._rate_window = (now, self._published)
        if s.state in ("streaming", "polling") and now - s.last_sample_time < self._config.timeout:
            level, message = (WARN, "; ".join(s.warnings)) if s.warnings else (OK, f"{s.state} at {rate:.1f} Hz")
        elif s.state == "silent":
            level, message = ERROR, f"device silent: {s.last_error}"
        else:
            level, message = (
                ERROR,
                f"{s.state}: {s.last_error}" if s.last_error else s.state,
            )
        self._diag_pub.publish(
            diagnostics(
                self,
                "softarm/tracker_node: trakSTAR",
                self._config.port,
                level,
                message,
                {
                    "state": s.state,
                    "port": self._config.port,
                    "published": self._published,
                    "publish_rate_hz": f"{rate:.2f}",
                    "configured_rate_hz": self._config.rate_hz,
                    "reconnects": s.reconnects,
                    "skipped_bytes": s.skipped_bytes,
                    "truncated_records": s.truncated_records,
                    "rejected_records": s.rejected_records,
                    "last_error": s.last_error,
                },
            )
        )

    def close(self) -> None:
        self._reader.stop()
        print(
            f"[tracker_node] port {self._config.port} closed",
            file=sys.stderr,
            flush=True,
        )


def main(args: list[str] | None = None) -> int:
    return run_node(TrackerNode, "tracker_node", args, cleanup=TrackerNode.close)


if __name__ == "__main__":
    sys.exit(main())
