"""ROS 2 driver for the tendon motors: ``cpg/command`` or ``cpg/trajectory`` in, ``joint_states`` out.

A thin node around :class:`~softarm_drivers.motor_control.MotorController`, which holds the
control loop and its safety rules (see there). Threading: every bus transaction happens in the
control timer callback (or in the torque service, which the single-threaded executor serialises
with it), so the bus has one user. A transaction is bounded by the SDK's packet timeout (tens of
ms), so the executor is never held longer than one control cycle's set of transactions.

A ``cpg/trajectory`` (the CPG's command ahead) is sampled at each control tick on the node clock
while it covers the tick; then it is the command, over any cpg/command of the same moment.
Past its last point only cpg/command moves the goal, and without that the motors hold after
``command_timeout`` as they do when cpg/command stops.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from softarm_core.layout import ArmLayout
from softarm_drivers import tendon_map as tm
from softarm_drivers.motor_backend import DynamixelBackend, MotorBackend
from softarm_drivers.motor_control import MotorController, MotorSettings
from softarm_ros.command_input import CommandInput
from softarm_ros.contract import (
    CPG_COMMAND,
    CPG_TRAJECTORY,
    DIAGNOSTICS,
    JOINT_STATES,
    MOTOR_ENABLE_TORQUE,
    TOPIC_QOS,
)
from softarm_ros.diagnostics import diagnostics
from softarm_ros.joint_state import ordered
from softarm_ros.node import run_node
from softarm_ros.params import (
    Param,
    ParameterError,
    accept_integers_for_doubles,
    declare_parameters,
    float_list,
    watch_parameters,
)

# Only the limits are live (LIVE_PARAMS: validated, then applied to the running node); the rest
# is read at start-up (bus, map, rates), so it is read-only rather than silently ignored.
MODULES_PARAM = Param(
    "modules",
    1,
    "modules of the arm (three tendons each): one motor per tendon, "
    "joint names tendon_1..tendon_3N; the per-motor lists below default to 3N entries",
    (1, 100),
    read_only=True,
)


def layout_params(layout: ArmLayout) -> list[Param]:
    """The per-motor parameters, their defaults sized for the arm's 3N motors."""
    n = layout.n_tendons
    return [
        Param("ids", list(range(1, n + 1)), "Dynamixel IDs of the motors of tendon_1..tendon_3N", read_only=True),
        Param("zero_offsets", [0] * n, "ticks at zero tendon shortening, per motor", read_only=True),
        Param("directions", [1] * n, "+1/-1 per motor: sign of ticks that shortens the tendon", read_only=True),
        Param("min_position", [tm.DEFAULT_MIN_POSITION[0]] * n, "lower limit of tendon shortening, m, per motor"),
        Param("max_position", [tm.DEFAULT_MAX_POSITION[0]] * n, "upper limit of tendon shortening, m, per motor"),
        Param(
            "joint_names",
            layout.joint_names,
            "names in cpg/command and joint_states, one per motor "
            "(tendon_1..tendon_3N in any order: the order pairs them with ids)",
            read_only=True,
        ),
    ]


PARAMS = [
    Param("port", "/dev/ttyUSB0", "serial device of the Dynamixel bus (U2D2 or similar)", read_only=True),
    Param("baud_rate", 57600, "bus baud rate", (9600, 4500000), read_only=True),
    Param("operating_mode", 4, "3 = position, 4 = extended position (multi-turn)", (3, 4), read_only=True),
    Param(
        "ticks_per_revolution",
        tm.DEFAULT_TICKS_PER_REV,
        "encoder ticks per motor revolution",
        (1, 1_000_000),
        read_only=True,
    ),
    Param("spool_radius", tm.DEFAULT_SPOOL_RADIUS, "tendon spool radius, m", (1e-4, 1.0), read_only=True),
    Param("max_speed", 0.25, "rate limit of the goal, m/s", (1e-4, 10.0)),
    Param("command_timeout", 0.5, "hold the present position when no command for this long, s", (0.01, 60.0)),
    Param("control_rate", 50.0, "bus read/write and joint_states rate, Hz", (1.0, 500.0), read_only=True),
    Param("enable_torque_on_start", True, "enable torque once connected (and after each reconnect)", read_only=True),
    Param(
        "latency_timer",
        16.0,
        "USB-serial latency allowance, ms (SDK packet timeout = 2x this + 2)",
        (1.0, 1000.0),
        read_only=True,
    ),
    Param("retries", 1, "extra attempts of a transaction after a timeout or corrupt reply", (0, 10), read_only=True),
    Param("max_consecutive_errors", 3, "failed cycles in a row before the port is reopened", (1, 1000), read_only=True),
    Param(
        "reconnect_min_delay",
        0.5,
        "first reconnect back-off, s; doubles per failed connect, back to this once connected",
        (0.01, 60.0),
        read_only=True,
    ),
    Param(
        "reconnect_max_delay",
        5.0,
        "longest reconnect back-off while the port cannot be opened, s; a port that opens but whose "
        "servos do not answer is retried at least every 2 s (or reconnect_min_delay if longer)",
        (0.01, 600.0),
        read_only=True,
    ),
    # 500 ms like command_timeout: a host starved of CPU can miss a 100 ms deadline and stop the arm
    # mid-trial; half a second still stops a killed driver's motors (docs/results.md has the runs).
    Param(
        "bus_watchdog_ms",
        500,
        "servo bus watchdog: the motors stop when no instruction reaches them "
        "for this long, ms (20 ms steps, rounded up; 0 = off; at least 3 control periods)",
        (0, 2540),
        read_only=True,
    ),
    Param("diagnostic_period", 1.0, "period of /diagnostics messages, s", (0.05, 60.0), read_only=True),
]
LIVE_PARAMS = ("min_position", "max_position", "max_speed", "command_timeout")


class MotorNode(Node):
    def __init__(self, backend: MotorBackend | None = None) -> None:
        super().__init__("motor_node", namespace="softarm")
        layout = ArmLayout.uniform(declare_parameters(self, [MODULES_PARAM])["modules"])
        v = declare_parameters(self, PARAMS + layout_params(layout))
        self._names = self._joint_names(v, layout)
        self._port = v["port"]
        try:
            tendon_map = tm.TendonMap(
                v["ticks_per_revolution"],
                v["spool_radius"],
                [int(x) for x in v["zero_offsets"]],
                [int(x) for x in v["directions"]],
                float_list(v, "min_position", len(self._names)),
                float_list(v, "max_position", len(self._names)),
            )
            backend = backend or DynamixelBackend(
                v["port"], v["baud_rate"], v["ids"], v["operating_mode"], v["latency_timer"], v["retries"]
            )
            settings = MotorSettings(
                v["port"],
                v["control_rate"],
                v["max_speed"],
                v["command_timeout"],
                v["enable_torque_on_start"],
                v["max_consecutive_errors"],
                v["reconnect_min_delay"],
                v["reconnect_max_delay"],
                v["bus_watchdog_ms"],
            )
        except ValueError as e:
            raise ParameterError(str(e)) from e
        self._controller = MotorController(settings, tendon_map, backend, self.get_logger(), self._publish_joint_states)
        self._pub = self.create_publisher(JointState, JOINT_STATES, TOPIC_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, TOPIC_QOS)
        self._sub = self.create_subscription(JointState, CPG_COMMAND, self._on_command, TOPIC_QOS)
        self._trajectory = CommandInput(self._names)
        self._trajectory_sub = self.create_subscription(JointTrajectory, CPG_TRAJECTORY, self._on_trajectory, TOPIC_QOS)
        self._srv = self.create_service(SetBool, MOTOR_ENABLE_TORQUE, self._on_enable_torque)
        accept_integers_for_doubles(self)  # `ros2 param set ... max_speed 1` means 1.0
        watch_parameters(self, LIVE_PARAMS, self._check_live, self._apply_live)
        self._timer = self.create_timer(settings.period_s, self._control)
        self._diag_timer = self.create_timer(v["diagnostic_period"], self._publish_diagnostics)
        self.get_logger().info(
            f"motor_node started: {self._port} @ {v['baud_rate']} baud, IDs {list(v['ids'])}, "
            f"mode {v['operating_mode']}, {v['control_rate']:g} Hz, bus watchdog {self._controller.watchdog_text()}, "
            f"limits {list(tendon_map.min_position)}.."
            f"{list(tendon_map.max_position)} m"
        )

    @staticmethod
    def _joint_names(v: dict, layout: ArmLayout) -> list[str]:
        """The motors' joint names in ids order (ParameterError unless they are the arm's, once each)."""
        names = list(v["joint_names"])
        if sorted(names) != sorted(layout.joint_names) or len(set(names)) != len(names):
            raise ParameterError(
                f"parameter 'joint_names' {names} does not match the arm ({layout.describe()}, "
                f"parameter modules = {layout.n_modules}): it needs {layout.joint_names} (in any order)"
            )
        if len(v["ids"]) != len(names):
            raise ParameterError(f"parameter 'ids' needs {len(names)} values (one per joint name), got {len(v['ids'])}")
        return names

    # ------------------------------------------------------------------ live limits

    def _limited_map(self, v: dict) -> tm.TendonMap:
        """The tendon map with the limits of v (ValueError saying which is wrong)."""
        n = len(self._names)
        return dataclasses.replace(
            self._controller.tendon_map,
            min_position=float_list(v, "min_position", n),
            max_position=float_list(v, "max_position", n),
        )

    def _check_live(self, v: dict) -> str:
        """Why these limits are unacceptable ('' if fine); rclpy already checked the ranges."""
        try:
            limits = self._limited_map(v)
        except ValueError as e:
            return str(e)
        if not np.all(np.isfinite([*limits.min_position, *limits.max_position])):
            return "min_position and max_position must be finite"
        return ""

    def _apply_live(self, changed: dict) -> None:
        # Takes effect at the next control cycle: the goal ramps toward the (re-clamped) command
        # at the new speed, so tighter limits or a lower speed never make the goal jump.
        c = self._controller
        if changed.keys() & {"min_position", "max_position"}:
            c.tendon_map = self._limited_map({n: self.get_parameter(n).value for n in ("min_position", "max_position")})
        c.max_speed = self.get_parameter("max_speed").value
        c.command_timeout = self.get_parameter("command_timeout").value
        self.get_logger().info(
            "parameters set: "
            + ", ".join(f"{k}={v}" for k, v in sorted(changed.items()))
            + f"; limits {list(c.tendon_map.min_position)}..{list(c.tendon_map.max_position)} m, "
            f"max_speed {c.max_speed:g} m/s, command_timeout {c.command_timeout:g} s"
        )

    # ------------------------------------------------------------------ topics and the service

    def _on_command(self, msg: JointState) -> None:
        try:
            x, _ = ordered(msg, self._names, velocities=False)
        except ValueError as e:
            self.get_logger().warning(f"rejecting command: {e}", throttle_duration_sec=2.0)
            self._controller.reject()
            return
        self._controller.command(x)

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        refusal = self._trajectory.trajectory(msg, self._now())
        if refusal:
            self.get_logger().warning(f"rejecting cpg/trajectory: {refusal}", throttle_duration_sec=2.0)
            self._controller.reject()

    def _control(self) -> None:
        """One control cycle, the trajectory's sample at this tick being the command."""
        now = self._now()
        end = self._trajectory.trajectory_end
        if end is not None and now <= end:
            x = self._trajectory.track.at(now)
            if x is not None:
                self._controller.command(x)
        self._controller.control()

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_enable_torque(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        response.success, response.message = self._controller.set_torque(bool(request.data))
        return response

    def _publish_joint_states(self, present: np.ndarray, velocity: np.ndarray | None) -> None:
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = self._names
        msg.position = [float(x) for x in present]
        if velocity is not None:
            msg.velocity = [float(v) for v in velocity]
        self._pub.publish(msg)

    def _publish_diagnostics(self) -> None:
        level, message, values = self._controller.status()
        self._diag_pub.publish(
            diagnostics(self, "softarm/motor_node: dynamixel bus", self._port, level, message, values)
        )

    def shutdown(self) -> None:
        """Torque off and port closed; safe to call without a ROS context."""
        self._controller.shutdown()


def main(args: list[str] | None = None) -> int:
    return run_node(MotorNode, "motor_node", args, cleanup=MotorNode.shutdown)


if __name__ == "__main__":
    sys.exit(main())
