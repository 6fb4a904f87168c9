"""ROS 2 node around SimulatedArm: stands in for both drivers (motor + tracker).

With ``fidelity: twin`` the arm is the MuJoCo physics twin (softarm_sim/twin.py, parameters from
``twin_params``) behind the same interface: the pose comes from its tip site, joint_states from
its tendon lengths; tracker rate, latency and noise still come from the fidelity parameters.

Subscribes to ``cpg/command`` and ``cpg/trajectory`` like motor_node and publishes ``joint_states`` (measured tendons)
and ``tracker/pose`` (tip pose in ``softarm_base``) like motor_node and tracker_node, with the
same names, types, frames and QoS, so the graph is the same with or without hardware.

The arm follows the command stream ``command_delay_s`` behind its stamps (a motor latency),
reconstructed between commands from their positions and velocities (see command_track), so
what the arm does depends on the commands' stamps only, not on when they happen to arrive. A
``cpg/trajectory`` (the CPG's command ahead) replaces the points at or after its first one.

Two ways to run time:

* ``publish_clock: false`` (default): real time. A timer on the node clock advances the arm
  every ``step_s``.
* ``publish_clock: true``: the node owns simulated time and publishes ``/clock``; run the other
  nodes with ``use_sim_time:=true``. It advances its own clock in fixed steps of ``step_s``, at
  most ``time_scale`` times faster than wall time, and stamps everything with sim time.
  Pipelined lock-step (``sync_to_command``): the step t → t + step_s is taken only once the
  command stream is known up to t + step_s − command_delay_s: the arm never runs ahead of the
  commands it has. With cpg/command alone that is a /clock the CPG answered at least that
  recent; with cpg/trajectory the commands run a horizon ahead of the CPG's clock, so the sim
  steps through the horizon with no round trip per step. However loaded the machine, the poses
  do not depend on the speed (to ~1e-6 m: a CPG that misses clock messages takes longer
  sub-stepped ticks, which the reconstruction bridges). Without commands for
  ``sync_timeout_s`` of wall time (no CPG, or it died) the clock runs free, the arm holding the
  last command, until commands come back.
"""

from __future__ import annotations

import time
from dataclasses import fields
from typing import TYPE_CHECKING

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from softarm_core.plant import TrackerSample
from softarm_ros.command_input import CommandInput
from softarm_ros.contract import CLOCK, CPG_COMMAND, CPG_TRAJECTORY, JOINT_STATES, SIM_RESET, TOPIC_QOS, TRACKER_POSE
from softarm_ros.node import run_node
from softarm_ros.params import (
    ParameterError,
    accept_integers_for_doubles,
    declare_parameters,
    watch_parameters,
)
from softarm_ros.stamps import (
    nanoseconds_to_seconds,
    nanoseconds_to_stamp,
    seconds_to_nanoseconds,
    seconds_to_stamp,
)

from .arm import SimulatedArm
from .calibration import ArmCalibration, SimModel
from .fidelity import PRESETS, Fidelity
from .sim_node_params import CALIBRATION_PARAMS, PARAMS

if TYPE_CHECKING:
    from .twin import TwinArm

FIDELITY_FIELDS = [f.name for f in fields(Fidelity)]
STATUS_PERIOD_S = 10.0  # wall seconds between progress log lines
# While waiting for the CPG, /clock is re-sent this often (wall s): the CPG's /clock subscription
# is best effort (rclpy's TimeSource), so one lost message must not stall the lock-step.
CLOCK_RESEND_S = 0.02


def _describe(c: ArmCalibration) -> str:
    if c.is_identity:
        return "nominal tendons and tracker frame"
    return (
        f"tendon gains {list(c.gains)}, offsets {list(c.offsets)} m, tracker frame t "
        f"{list(c.tracker_translation)} m rpy {list(c.tracker_rpy_deg)} deg"
    )


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__("sim_node", namespace="softarm")
        v = declare_parameters(self, PARAMS)
        try:
            model = SimModel.from_parameters({n: v[n] for n in CALIBRATION_PARAMS})
            fidelity = self._fidelity(v)
        except ValueError as e:
            raise ParameterError(str(e)) from e
        if v["min_tendon"] > v["max_tendon"]:
            raise ParameterError(f"min_tendon {v['min_tendon']} > max_tendon {v['max_tendon']}")
        self._frame_id: str = v["frame_id"]
        self._limits = (v["min_tendon"], v["max_tendon"])
        self._delay = v["command_delay_s"]
        self._step_ns = seconds_to_nanoseconds(v["step_s"])
        self._clock_period_ns = seconds_to_nanoseconds(v["clock_period_s"])
        self._publish_clock: bool = v["publish_clock"]
        self._sync: bool = v["publish_clock"] and v["sync_to_command"]
        self._sync_timeout = v["sync_timeout_s"]
        self._layout = model.layout
        self._joint_names = model.layout.joint_names
        rng = np.random.default_rng(None if v["seed"] < 0 else v["seed"])
        self._arm = self._make_arm(v, model, fidelity, rng)
        self._input = CommandInput(self._joint_names)
        self._last_tendons: np.ndarray | None = None
        self._last_t = 0.0

        accept_integers_for_doubles(self)
        watch_parameters(self, ["time_scale"], self._check_parameters, self._apply_parameters)
        self._pose_pub = self.create_publisher(PoseStamped, TRACKER_POSE, TOPIC_QOS)
        self._joint_pub = self.create_publisher(JointState, JOINT_STATES, TOPIC_QOS)
        self._sub = self.create_subscription(JointState, CPG_COMMAND, self._on_command, TOPIC_QOS)
        self._trajectory_sub = self.create_subscription(JointTrajectory, CPG_TRAJECTORY, self._on_trajectory, TOPIC_QOS)
        self._reset_srv = self.create_service(Trigger, SIM_RESET, self._on_reset)
        if self._publish_clock:
            self._start_sim_clock(v["time_scale"])
        else:
            self._timer = self.create_timer(v["step_s"], self._realtime_step)
        clock = (
            f"publishing /clock at up to {v['time_scale']:g}x real time"
            + (" in lock-step with cpg/command and cpg/trajectory" if self._sync else "")
            if self._publish_clock
            else "real time on the node clock"
        )
        self.get_logger().info(
            f"sim_node: {v['fidelity']} {fidelity}, {model.layout.describe()}, {_describe(model.calibration)}, "
            f"step {v['step_s']:g} s, command delay "
            f"{self._delay:g} s, {clock}; publishing {self._pose_pub.topic_name} ({self._frame_id}), "
            f"{self._joint_pub.topic_name}"
        )

    def _make_arm(
        self, v: dict, model: SimModel, fidelity: Fidelity, rng: np.random.Generator
    ) -> SimulatedArm | TwinArm:
        """The PCC arm of the model, or with ``fidelity: twin`` the MuJoCo twin in its place."""
        if v["fidelity"] != "twin":
            return SimulatedArm(model.layout, fidelity, rng, model.calibration)
        from .twin import TwinArm
        from .twin_params import load_params

        if not model.calibration.is_identity:
            raise ParameterError(
                "tendon_gains, tendon_offsets and the tracker frame apply to the PCC arm, not to fidelity twin"
            )
        try:
            twin = load_params(v["twin_params"] or None)
            arm = TwinArm(model.layout, twin, fidelity, rng)
        except ValueError as e:
            raise ParameterError(str(e)) from e
        self.get_logger().info(
            f"twin: {v['twin_params'] or 'installed config/twin.yaml'}, {twin.segments} "
            f"segments per module, timestep {twin.timestep_s * 1e3:g} ms, {twin.mounting}"
        )
        return arm

    def _start_sim_clock(self, time_scale: float) -> None:
        """Own the sim time: /clock, the wall-paced step timer and the lock-step's watchdog."""
        self._clock_pub = self.create_publisher(ClockMsg, CLOCK, TOPIC_QOS)
        self._sim_ns = 0
        self._synced = False
        self._wait_start: float | None = None
        self._last_clock_sent = 0.0
        self._clock_sent_ns = -1
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._stats = _ClockStats(time.monotonic(), 0)
        self._timer = None
        self._set_time_scale(time_scale)
        # Wakes a blocked lock-step to re-send /clock and to notice the timeout.
        self._watchdog = self.create_timer(CLOCK_RESEND_S, self._pump, clock=self._steady)

    @staticmethod
    def _fidelity(v: dict) -> Fidelity:
        if v["fidelity"] == "twin":
            from .twin import TWIN_TRACKER as preset
        elif v["fidelity"] not in PRESETS:
            raise ValueError(f"unknown fidelity preset '{v['fidelity']}' (choose from {', '.join(PRESETS)}, twin)")
        else:
            preset = PRESETS[v["fidelity"]]
        return Fidelity(**{n: getattr(preset, n) if v[n] is None else v[n] for n in FIDELITY_FIELDS})

    def _check_parameters(self, v: dict) -> str:
        # In real time nothing reads time_scale: refuse rather than report a change that does nothing.
        if not self._publish_clock and v["time_scale"] != self.get_parameter("time_scale").value:
            return "time_scale applies only with publish_clock: true (this node runs in real time)"
        return ""

    def _apply_parameters(self, changed: dict) -> None:
        if self._publish_clock:
            self._set_time_scale(changed["time_scale"])
            self.get_logger().info(f"time_scale set to {changed['time_scale']:g}")

    def _set_time_scale(self, scale: float) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
        self._wall_period = nanoseconds_to_seconds(self._step_ns) / scale
        self._next_wall = time.monotonic()
        # A steady-clock timer: the pace is wall time, whatever clock the node itself uses.
        self._timer = self.create_timer(self._wall_period, self._pump, clock=self._steady)

    def _now(self) -> float:
        """This node's time, s: sim time when it owns the clock, else the node clock."""
        return nanoseconds_to_seconds(self._sim_ns if self._publish_clock else self.get_clock().now().nanoseconds)

    # -- inputs --------------------------------------------------------------------------------
    def _on_command(self, msg: JointState) -> None:
        self._took(CPG_COMMAND, self._input.joint_state(msg, self._now()))

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        self._took(CPG_TRAJECTORY, self._input.trajectory(msg, self._now()))

    def _took(self, topic: str, refusal: str) -> None:
        """After a command message: say why it was refused (nothing changed), or step on."""
        if refusal:
            self._warn(f"ignoring {topic}: {refusal}")
            return
        if self._sync:
            if not self._synced:
                self._synced = True
                self.get_logger().info(f"{topic} arriving: lock-step from t = {self._now():.2f} s")
            self._pump()

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        # The arm restarts straight (tendons at zero); the sim clock never goes back.
        t = self._arm.time
        self._arm.reset()
        if t is not None:
            self._arm.advance(t, np.zeros(self._layout.n_tendons))
        self._last_tendons = None
        response.success = True
        response.message = "simulated arm reset to zero tendon shortening"
        self.get_logger().info(response.message)
        return response

    # -- time ----------------------------------------------------------------------------------
    def _realtime_step(self) -> None:
        t = self._now()
        if t == 0.0:  # use_sim_time before any /clock
            return
        if self._arm.time is not None and t < self._arm.time:
            self.get_logger().warning(f"clock went back to {t:.3f} s: restarting the arm's time")
            self._arm.reset(self._arm.tendons)
            self._input.clear()
            self._last_tendons = None
        self._advance(t)

    def _pump(self) -> None:
        """Take every sim step that is due by wall time and allowed by the lock-step."""
        now = time.monotonic()
        if now - self._next_wall > 0.1:  # far behind (slow machine): no burst to catch up
            self._next_wall = now
        blocked = False
        while now >= self._next_wall:
            if not self._may_step(now):
                blocked = True
                break
            self._sim_ns += self._step_ns
            self._advance(nanoseconds_to_seconds(self._sim_ns))
            if self._sim_ns - self._clock_sent_ns >= self._clock_period_ns:
                self._send_clock()
            self._next_wall += self._wall_period
        if blocked and self._clock_sent_ns != self._sim_ns:
            self._send_clock()  # the time it waits at: the CPG must see it to send what comes next
        # Waiting for the CPG, polling at the step rate would only burn CPU the CPG needs:
        # its commands (and the watchdog timer) call this again.
        if blocked and not self._timer.is_canceled():
            self._timer.cancel()
        elif not blocked and self._timer.is_canceled():
            self._timer.reset()
        if now - self._stats.since >= STATUS_PERIOD_S:
            self._log_stats(now)

    def _may_step(self, now: float) -> bool:
        if not self._sync:
            return True
        latest = self._input.track.latest_stamp
        need = nanoseconds_to_seconds(self._sim_ns + self._step_ns) - self._delay
        if not self._synced or (latest is not None and latest >= need - 1e-9):
            self._end_wait(now)
            return True
        if self._wait_start is None:
            self._wait_start = self._last_clock_sent = now
        elif now - self._wait_start > self._sync_timeout:
            self.get_logger().warning(
                f"no cpg/command stamped {need:.2f} s or later within {self._sync_timeout:g} s of "
                "wall time: the clock runs free (arm holding the last command) until commands come back"
            )
            self._synced = False
            self._end_wait(now)
            return True
        elif now - self._last_clock_sent > CLOCK_RESEND_S:
            self._send_clock()
            self._last_clock_sent = now
        return False

    def _send_clock(self) -> None:
        self._clock_pub.publish(ClockMsg(clock=nanoseconds_to_stamp(self._sim_ns)))
        self._clock_sent_ns = self._sim_ns

    def _end_wait(self, now: float) -> None:
        if self._wait_start is not None:
            self._stats.wait_s += now - self._wait_start
            self._wait_start = None

    def _log_stats(self, now: float) -> None:
        s = self._stats
        wall = now - s.since
        self.get_logger().info(
            f"sim time {nanoseconds_to_seconds(self._sim_ns):.2f} s: "
            f"{nanoseconds_to_seconds(self._sim_ns - s.sim_ns) / wall:.2f}x real time "
            f"over the last {wall:.0f} s (asked {self.get_parameter('time_scale').value:g}x), "
            f"{100 * s.wait_s / wall:.0f} % of it waiting for the CPG, "
            f"{'lock-step' if self._synced or not self._sync else 'free-running'}"
        )
        self._stats = _ClockStats(now, self._sim_ns)

    # -- the arm -------------------------------------------------------------------------------
    def _advance(self, t: float) -> None:
        command = self._input.track.at(t - self._delay)
        command = np.zeros(self._layout.n_tendons) if command is None else np.clip(command, *self._limits)
        for sample in self._arm.advance(t, command):
            self._publish_pose(sample)
        tendons = self._arm.tendons
        msg = JointState()
        msg.header.stamp = seconds_to_stamp(t)
        msg.name = self._joint_names
        msg.position = tendons.tolist()
        if self._last_tendons is not None and t > self._last_t:
            msg.velocity = ((tendons - self._last_tendons) / (t - self._last_t)).tolist()
        else:
            msg.velocity = [0.0] * self._layout.n_tendons
        self._joint_pub.publish(msg)
        self._last_tendons, self._last_t = tendons.copy(), t

    def _publish_pose(self, sample: TrackerSample) -> None:
        msg = PoseStamped()
        msg.header.stamp = seconds_to_stamp(sample.stamp)
        msg.header.frame_id = self._frame_id
        p, q = msg.pose.position, msg.pose.orientation
        p.x, p.y, p.z = (float(c) for c in sample.position)
        q.x, q.y, q.z, q.w = (float(c) for c in sample.orientation)
        self._pose_pub.publish(msg)

    def _warn(self, text: str) -> None:
        self.get_logger().warning(text, throttle_duration_sec=2.0)


class _ClockStats:
    """Progress of the sim clock since ``since`` (wall, monotonic s)."""

    def __init__(self, since: float, sim_ns: int) -> None:
        self.since, self.sim_ns, self.wait_s = since, sim_ns, 0.0


def main(args: list[str] | None = None) -> int:
    return run_node(SimNode, "sim_node", args)


if __name__ == "__main__":
    raise SystemExit(main())
