"""ROS 2 driver for the three tendon motors: ``cpg/command`` in, ``joint_states`` out.

Threading: every bus transaction happens in the control timer callback (or in the torque
service, which the single-threaded executor serialises with it), so the bus has one user. A
transaction is bounded by the SDK's packet timeout (tens of ms), so the executor is never held
longer than one control cycle's set of transactions.

Safety: goals are clamped to the limits; the goal starts at the present position and moves
toward the commands at most ``max_speed`` (no jump at start, after a hold, or after a
reconnect); when commands stop for ``command_timeout`` the motors hold the present position of
that moment; torque goes off and the port closes on shutdown. The servos' bus watchdog
(``bus_watchdog_ms``) stops the motors by itself when the bus goes quiet for that long, e.g.
after ``kill -9`` of this node; the node checks for a trip a few times a second, re-arms and
restarts from the present position, and disarms the watchdog on a clean shutdown.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool

from softarm_core.layout import ArmLayout
from softarm_drivers import dynamixel_protocol as dp
from softarm_drivers import tendon_map as tm
from softarm_drivers.motor_backend import DynamixelBackend, MotorBackend, MotorError
from softarm_ros.diagnostics import ERROR, OK, WARN, diagnostics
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
    Param("reconnect_min_delay", 0.5, "first reconnect back-off, s", (0.01, 60.0), read_only=True),
    Param("reconnect_max_delay", 5.0, "longest reconnect back-off, s", (0.01, 600.0), read_only=True),
    # 500 ms like command_timeout: at 100 ms a starved host (load 10 on 2 cores) tripped it every few
    # seconds, each trip stopping the arm mid-trial; half a second still stops a killed driver's motors.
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
        self._names = list(v["joint_names"])
        n = len(self._names)
        if sorted(self._names) != sorted(layout.joint_names) or len(set(self._names)) != n:
            raise ParameterError(
                f"parameter 'joint_names' {self._names} does not match the arm ({layout.describe()}, "
                f"parameter modules = {layout.n_modules}): it needs {layout.joint_names} (in any order)"
            )
        if len(v["ids"]) != n:
            raise ParameterError(f"parameter 'ids' needs {n} values (one per joint name), got {len(v['ids'])}")
        try:
            self._map = tm.TendonMap(
                v["ticks_per_revolution"],
                v["spool_radius"],
                [int(x) for x in v["zero_offsets"]],
                [int(x) for x in v["directions"]],
                float_list(v, "min_position", n),
                float_list(v, "max_position", n),
            )
            self._backend = backend or DynamixelBackend(
                v["port"],
                v["baud_rate"],
                v["ids"],
                v["operating_mode"],
                v["latency_timer"],
                v["retries"],
            )
        except ValueError as e:
            raise ParameterError(str(e)) from e
        if v["reconnect_min_delay"] > v["reconnect_max_delay"]:
            raise ParameterError("reconnect_min_delay must not exceed reconnect_max_delay")
        # A window shorter than a few bus cycles would trip on ordinary executor jitter.
        if 0 < v["bus_watchdog_ms"] < 3000.0 / v["control_rate"]:
            raise ParameterError(
                f"bus_watchdog_ms {v['bus_watchdog_ms']} is shorter than 3 control periods "
                f"({3000.0 / v['control_rate']:g} ms at control_rate {v['control_rate']:g} Hz); use 0 to turn it off"
            )
        self._watchdog_units = -(-v["bus_watchdog_ms"] // dp.BUS_WATCHDOG_UNIT_MS)  # ceil
        self._watchdog_every = max(1, round(0.25 * v["control_rate"]))  # trip check ~4 times a second
        self._port = v["port"]
        self._max_speed = v["max_speed"]
        self._timeout = v["command_timeout"]
        self._dt = 1.0 / v["control_rate"]
        self._torque_on_start = v["enable_torque_on_start"]
        self._max_errors = v["max_consecutive_errors"]
        self._backoff = (v["reconnect_min_delay"], v["reconnect_max_delay"])

        self._connected = False
        self._torque = False
        self._want_torque = self._torque_on_start
        self._next_connect = 0.0
        self._delay = self._backoff[0]
        self._errors_in_row = 0
        self._comm_errors = 0
        self._reconnects = 0
        self._connects = 0
        self._last_error = ""
        self._last_error_time = -math.inf
        self._present: np.ndarray | None = None  # metres
        self._present_time = 0.0
        self._goal: np.ndarray | None = None  # metres, the rate-limited goal last written
        self._command: np.ndarray | None = None
        self._command_time = -math.inf
        self._holding = True
        self._hold: np.ndarray | None = None
        self._received = 0
        self._rejected = 0
        self._clamped = 0
        self._alerts: dict[int, int] = {}
        self._cycle = 0
        self._watchdog_trips = 0

        self._pub = self.create_publisher(JointState, "joint_states", 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._sub = self.create_subscription(JointState, "cpg/command", self._on_command, 10)
        self._srv = self.create_service(SetBool, "motor/enable_torque", self._on_enable_torque)
        accept_integers_for_doubles(self)  # `ros2 param set ... max_speed 1` means 1.0
        watch_parameters(self, LIVE_PARAMS, self._check_live, self._apply_live)
        self._timer = self.create_timer(self._dt, self._control)
        self._diag_timer = self.create_timer(v["diagnostic_period"], self._publish_diagnostics)
        self.get_logger().info(
            f"motor_node started: {self._port} @ {v['baud_rate']} baud, IDs {list(v['ids'])}, "
            f"mode {v['operating_mode']}, {v['control_rate']:g} Hz, bus watchdog {self._watchdog_text()}, "
            f"limits {list(self._map.min_position)}.."
            f"{list(self._map.max_position)} m"
        )

    def _watchdog_text(self) -> str:
        return f"{self._watchdog_units * dp.BUS_WATCHDOG_UNIT_MS} ms" if self._watchdog_units else "off"

    # ------------------------------------------------------------------ live limits

    def _limited_map(self, v: dict) -> tm.TendonMap:
        """The tendon map with the limits of v (ValueError saying which is wrong)."""
        n = len(self._names)
        return dataclasses.replace(
            self._map, min_position=float_list(v, "min_position", n), max_position=float_list(v, "max_position", n)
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
        if changed.keys() & {"min_position", "max_position"}:
            self._map = self._limited_map({n: self.get_parameter(n).value for n in ("min_position", "max_position")})
        self._max_speed = self.get_parameter("max_speed").value
        self._timeout = self.get_parameter("command_timeout").value
        self.get_logger().info(
            "parameters set: "
            + ", ".join(f"{k}={v}" for k, v in sorted(changed.items()))
            + f"; limits {list(self._map.min_position)}..{list(self._map.max_position)} m, "
            f"max_speed {self._max_speed:g} m/s, command_timeout {self._timeout:g} s"
        )

    # ------------------------------------------------------------------ commands

    def _on_command(self, msg: JointState) -> None:
        x = self._parse_command(msg)
        if x is None:
            self._rejected += 1
            return
        self._received += 1
        self._command = x
        self._command_time = time.monotonic()

    def _parse_command(self, msg: JointState) -> np.ndarray | None:
        try:
            x, _ = ordered(msg, self._names, velocities=False)
        except ValueError as e:
            self.get_logger().warning(f"rejecting command: {e}", throttle_duration_sec=2.0)
            return None
        return x

    def _on_enable_torque(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        self._want_torque = bool(request.data)
        if not self._connected:
            response.success = False
            state = "on" if request.data else "off"
            response.message = f"not connected to {self._port}; torque will be {state} once connected"
            return response
        try:
            self._apply_torque(bool(request.data))
        except MotorError as e:
            self._bus_error(e)
            response.success, response.message = (
                False,
                f"torque {'on' if request.data else 'off'} failed: {e}",
            )
            return response
        response.success = True
        response.message = f"torque {'enabled' if request.data else 'disabled'}"
        self.get_logger().info(response.message)
        return response

    def _apply_torque(self, enabled: bool) -> None:
        if enabled:
            if self._watchdog_units:
                self._backend.set_bus_watchdog(0)  # clears a trip: goal writes are refused until then
            # The servo moves to Goal Position the moment torque comes on: make that "here".
            present = self._backend.read_positions()
            self._backend.write_goals(present)
            self._present = self._map.to_metres(present)
            self._start_from_present()
        self._backend.set_torque(enabled)
        self._torque = enabled
        if enabled and self._watchdog_units:
            # The watchdog only watches while torque is on (X-series e-Manual, Bus Watchdog 98).
            self._backend.set_bus_watchdog(self._watchdog_units)

    def _check_watchdog(self) -> None:
        """A tripped watchdog (bus quiet too long: a stalled executor, a flaky cable) stopped the
        motors and locked their goals; say so, then re-arm and follow again from where they are."""
        tripped = [i for i, value in self._backend.read_bus_watchdog().items() if value == dp.BUS_WATCHDOG_TRIPPED]
        if not tripped:
            return
        self._watchdog_trips += 1
        self._last_error = f"bus watchdog tripped on IDs {tripped}"
        self.get_logger().error(
            f"bus watchdog tripped on IDs {tripped} (no instruction for over {self._watchdog_text()}): "
            "the motors stopped; re-arming and restarting from the present position"
        )
        self._apply_torque(True)

    def _start_from_present(self) -> None:
        """Goal := present, hold; only commands that arrive after this are followed."""
        assert self._present is not None
        self._command = None
        self._goal = self._present.copy()
        self._hold = self._present.copy()
        self._holding = True

    # ------------------------------------------------------------------ bus

    def _connect(self) -> None:
        now = time.monotonic()
        if now < self._next_connect:
            return
        try:
            self.get_logger().info(f"connecting to {self._port}")
            self._backend.open()
            self._connected = True
            self._present = self._map.to_metres(self._backend.read_positions())
            self._start_from_present()
        except MotorError as e:
            self._backend.close()
            self._connected = False
            self._last_error = str(e)
            self.get_logger().warning(f"cannot connect ({e}); retrying in {self._delay:.1f} s")
            self._next_connect = now + self._delay
            self._delay = min(2 * self._delay, self._backoff[1])
            return
        self._delay = self._backoff[0]
        self._errors_in_row = 0
        if self._connects:
            self._reconnects += 1
        self._connects += 1
        self.get_logger().info(f"connected: present {np.round(self._present, 5).tolist()} m")
        if self._want_torque:
            try:
                self._apply_torque(True)
                self.get_logger().info("torque enabled")
            except MotorError as e:
                # Stay connected (joint_states, diagnostics); enable_torque can retry later.
                self.get_logger().error(f"could not enable torque: {e}")
                self._bus_error(e)

    def _bus_error(self, e: MotorError) -> None:
        self._comm_errors += 1
        self._last_error_time = time.monotonic()
        self._errors_in_row += 1
        self._last_error = str(e)
        self.get_logger().warning(f"bus error: {e}", throttle_duration_sec=1.0)
        if e.port_lost or self._errors_in_row >= self._max_errors:
            self.get_logger().error(f"lost the bus ({e}); closing {self._port} and reconnecting")
            self._backend.close()
            self._connected = False
            self._torque = False
            self._next_connect = time.monotonic() + self._delay

    def _control(self) -> None:
        if not self._connected:
            self._connect()
            return
        try:
            ticks = self._backend.read_positions()
            now = time.monotonic()
            present = self._map.to_metres(ticks)
            self._publish_joint_states(present, now)
            self._present, self._present_time = present, now
            if self._backend.alerts:
                self._alerts = self._backend.read_hardware_errors()
            else:
                self._alerts = {}
            self._cycle += 1
            if self._torque and self._watchdog_units and self._cycle % self._watchdog_every == 0:
                self._check_watchdog()
            if self._torque:
                # Limits are in metres; also keep within what the operating mode accepts.
                lo, hi = self._backend.position_range
                self._backend.write_goals(np.clip(self._map.to_ticks(self._next_goal(now)), lo, hi))
            self._errors_in_row = 0
        except MotorError as e:
            self._bus_error(e)

    def _next_goal(self, now: float) -> np.ndarray:
        assert self._present is not None and self._goal is not None
        fresh = self._command is not None and now - self._command_time <= self._timeout
        if not fresh:
            if not self._holding:
                self.get_logger().warning(
                    f"no command for {self._timeout:g} s: holding present position "
                    f"{np.round(self._present, 5).tolist()} m"
                )
                self._hold = self._present.copy()
                self._goal = self._present.copy()
                self._holding = True
            return self._hold
        if self._holding:
            self.get_logger().info("commands arriving: following cpg/command")
            self._holding = False
        assert self._command is not None
        target = self._map.clamp(self._command)
        if not np.array_equal(target, self._command):
            self._clamped += 1
            self.get_logger().warning(
                f"command {np.round(self._command, 5).tolist()} m clamped to limits",
                throttle_duration_sec=2.0,
            )
        step = self._max_speed * self._dt
        self._goal = self._goal + np.clip(target - self._goal, -step, step)
        return self._goal

    def _publish_joint_states(self, present: np.ndarray, now: float) -> None:
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = self._names
        msg.position = [float(x) for x in present]
        if self._present is not None and now > self._present_time:
            msg.velocity = [float(v) for v in (present - self._present) / (now - self._present_time)]
        self._pub.publish(msg)

    def _publish_diagnostics(self) -> None:
        if not self._connected:
            level, message = ERROR, f"disconnected: {self._last_error}"
        elif self._want_torque and not self._torque:
            level, message = ERROR, f"torque could not be enabled: {self._last_error}"
        elif self._alerts:
            level, message = ERROR, f"hardware error status {self._alerts}"
        elif self._errors_in_row:
            level, message = WARN, f"bus errors: {self._last_error}"
        elif self._holding:
            level, message = (
                OK,
                "holding (no recent command)" if self._torque else "torque off",
            )
        else:
            level, message = OK, "following commands"
        self._diag_pub.publish(
            diagnostics(
                self,
                "softarm/motor_node: dynamixel bus",
                self._port,
                level,
                message,
                {
                    "connected": self._connected,
                    "torque": self._torque,
                    "holding": self._holding,
                    "present_m": [] if self._present is None else np.round(self._present, 6).tolist(),
                    "goal_m": [] if self._goal is None else np.round(self._goal, 6).tolist(),
                    "commands_received": self._received,
                    "commands_rejected": self._rejected,
                    "commands_clamped": self._clamped,
                    "comm_errors": self._comm_errors,
                    "reconnects": self._reconnects,
                    "bus_watchdog_trips": self._watchdog_trips,
                    "retried_transactions": getattr(self._backend, "retried", 0),
                    "hardware_errors": self._alerts,
                    "last_error": self._last_error,
                },
            )
        )

    def shutdown(self) -> None:
        """Torque off and port closed; safe to call without a ROS context."""
        if self._connected:
            for attempt in range(3):
                try:
                    self._backend.set_torque(False)
                    print("[motor_node] torque off", file=sys.stderr, flush=True)
                    break
                except MotorError as e:
                    print(
                        f"[motor_node] torque off failed (attempt {attempt + 1}): {e}",
                        file=sys.stderr,
                        flush=True,
                    )
            if self._watchdog_units:
                # Disarmed, so the next controller (or the Dynamixel Wizard) is not stopped by it.
                try:
                    self._backend.set_bus_watchdog(0)
                    print("[motor_node] bus watchdog off", file=sys.stderr, flush=True)
                except MotorError as e:
                    print(f"[motor_node] bus watchdog off failed: {e}", file=sys.stderr, flush=True)
        self._backend.close()
        self._connected = False
        print(f"[motor_node] port {self._port} closed", file=sys.stderr, flush=True)


def main(args: list[str] | None = None) -> int:
    return run_node(MotorNode, "motor_node", args, cleanup=MotorNode.shutdown)


if __name__ == "__main__":
    sys.exit(main())
