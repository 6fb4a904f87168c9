"""ROS 2 node around CPGNetwork: integrates it at a fixed rate and publishes ``cpg/command``.

One oscillator per tendon of the arm: ``modules`` (N) modules of three tendons give 3N. The
action (A1..A3N in m, φ21..φ(3N)1) comes from ``cpg/params`` (radians, from the learner) or
from the parameters ``amplitude_j`` / ``phase_j1_deg`` (degrees, for a human with
``ros2 param set``). Both paths end in the parameters, so ``ros2 param get`` always shows
the action in force. The timer runs on the node clock and each tick integrates the node-clock
time elapsed since the previous one, so with ``use_sim_time`` the CPG follows /clock exactly
(one tick per sim step) and a late or missed tick costs no phase.

With ``horizon_s`` > 0 it also publishes the command ahead on ``cpg/trajectory`` (see
lookahead): the points up to now + horizon_s, refilled each half horizon, so a consumer steps
through them without a round trip per step. A change of the action, the CPG constants or a reset
is published at once as a cut: a message whose first point is the change's time, which replaces
every point at or after it.
"""

from __future__ import annotations

import math

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from softarm_core.layout import ArmLayout
from softarm_core.phases import MAX_PHASE_DEG, phase_refusal
from softarm_ros.contract import (
    CPG_COMMAND,
    CPG_PARAMS,
    CPG_RESET,
    CPG_TRAJECTORY,
    MAX_HORIZON_S,
    TOPIC_QOS,
    amplitude_params,
    phase_params,
)
from softarm_ros.node import run_node
from softarm_ros.params import (
    Param,
    ParameterError,
    accept_integers_for_doubles,
    declare_parameters,
    watch_parameters,
)
from softarm_ros.stamps import nanoseconds_to_seconds, nanoseconds_to_stamp

from .lookahead import Lookahead, Points
from .network import CPGConfig, CPGNetwork, validate_actions

CONFIG_PARAMS = ("frequency_hz", "alpha", "coupling")
AMPLITUDE_LIMIT = 0.1  # m: hard bound of the amplitude parameters; max_amplitude is the soft one
MODULES_PARAM = Param(
    "modules", 1, "modules of the arm in series (three tendons each): 3N oscillators", (1, 100), read_only=True
)


def layout_params(layout: ArmLayout) -> list[Param]:
    nominal = np.degrees(layout.nominal_phases())
    return [
        *(
            Param(n, 0.0, f"tendon {n.split('_')[1]} amplitude: x oscillates in [0, 2A], m", (0.0, AMPLITUDE_LIMIT))
            for n in amplitude_params(layout)
        ),
        *(
            Param(
                n,
                float(round(nominal[k], 9)),
                f"phase of tendon {n.split('_')[1][:-1]} relative to tendon 1, degrees",
                (-MAX_PHASE_DEG, MAX_PHASE_DEG),
            )
            for k, n in enumerate(phase_params(layout))
        ),
    ]


PARAMS = [
    Param("rate_hz", 100.0, "control rate: timer period on the node clock, Hz", (1.0, 1000.0), read_only=True),
    Param("frequency_hz", 1.0, "CPG frequency ν (the estimator must use the same), Hz", (0.01, 10.0)),
    Param("alpha", 20.0, "amplitude gain α (critically damped, time constant 2/α), 1/s", (0.1, 1000.0)),
    Param("coupling", 3.0, "phase coupling weight w, 1/s", (0.01, 1000.0)),
    Param(
        "max_amplitude",
        0.03,
        "largest accepted amplitude of any tendon (cpg/params and parameters), m",
        (0.0, AMPLITUDE_LIMIT),
    ),
    Param(
        "max_catchup_s",
        1.0,
        "longest clock gap integrated (in sub-steps); a longer jump of the clock integrates only this much, s",
        (0.01, 60.0),
    ),
    Param(
        "horizon_s",
        0.1,
        "publish the command this far ahead on cpg/trajectory, refilled each half horizon "
        "(0: cpg/command only, the consumer waits a round trip per step), s",
        (0.0, MAX_HORIZON_S),
        read_only=True,
    ),
]


class CPGNode(Node):
    def __init__(self) -> None:
        super().__init__("cpg_node", namespace="softarm")
        modules = declare_parameters(self, [MODULES_PARAM])["modules"]
        self._layout = ArmLayout.uniform(modules)
        self._amplitude_params = amplitude_params(self._layout)
        self._phase_params = phase_params(self._layout)
        self._action_params = self._amplitude_params + self._phase_params
        self._joint_names = self._layout.joint_names
        v = declare_parameters(self, PARAMS + layout_params(self._layout))
        self._values = dict(v)
        error = self._check(v)
        if error:
            raise ParameterError(error)
        self._period = 1.0 / v["rate_hz"]
        self._network = CPGNetwork(self._config(v), self._action(v), self._layout.n_tendons)
        self._last_tick: Time | None = None
        horizon_ns = round(v["horizon_s"] * 1e9)
        self._ahead = Lookahead(round(self._period * 1e9), horizon_ns) if horizon_ns > 0 else None

        accept_integers_for_doubles(self)
        watch_parameters(self, list(self._values), self._check, self._apply_parameters)
        self._pub = self.create_publisher(JointState, CPG_COMMAND, TOPIC_QOS)
        self._trajectory_pub = self.create_publisher(JointTrajectory, CPG_TRAJECTORY, TOPIC_QOS)
        self._sub = self.create_subscription(Float64MultiArray, CPG_PARAMS, self._on_params, TOPIC_QOS)
        self._reset_srv = self.create_service(Trigger, CPG_RESET, self._on_reset)
        self._timer = self.create_timer(self._period, self._tick)
        self.get_logger().info(
            f"cpg_node: {self._layout.n_tendons} oscillators ({self._layout.describe()}), integrating at "
            f"{v['rate_hz']:g} Hz on the "
            f"{'sim' if self.get_parameter('use_sim_time').value else 'system'} clock, "
            f"ν={v['frequency_hz']:g} Hz α={v['alpha']:g} w={v['coupling']:g}, "
            f"action {self._describe(self._network.action)}; publishing {self._pub.topic_name}"
            + (f" and {self._trajectory_pub.topic_name} {v['horizon_s']:g} s ahead" if self._ahead else "")
            + f", listening on {self._sub.topic_name}"
        )

    # -- parameters --------------------------------------------------------------------------
    @staticmethod
    def _config(v: dict) -> CPGConfig:
        return CPGConfig(v["frequency_hz"], v["alpha"], v["coupling"])

    def _action(self, v: dict) -> np.ndarray:
        return np.array([*(v[n] for n in self._amplitude_params), *(math.radians(v[n]) for n in self._phase_params)])

    def _check(self, v: dict) -> str:
        """Why these values are unacceptable together ('' when fine); ranges are rclpy's job."""
        too_big = [n for n in self._amplitude_params if v[n] > v["max_amplitude"]]
        if too_big:
            return f"{', '.join(too_big)} above max_amplitude = {v['max_amplitude']:g} m"
        try:
            CPGConfig(v["frequency_hz"], v["alpha"], v["coupling"])
        except ValueError as e:
            return str(e)
        return ""

    def _apply_parameters(self, changed: dict) -> None:
        self._values.update(changed)
        if changed.keys() & set(CONFIG_PARAMS):
            self._network.config = self._config(self._values)
        if changed.keys() & set(self._action_params):
            self._network.set_action(self._action(self._values))
        if changed.keys() & {*CONFIG_PARAMS, *self._action_params}:
            self._cut()
        self.get_logger().info("parameters set: " + ", ".join(f"{n}={self._values[n]:g}" for n in sorted(changed)))

    # -- inputs --------------------------------------------------------------------------------
    def _on_params(self, msg: Float64MultiArray) -> None:
        data = np.array(msg.data, dtype=float)
        try:
            a = validate_actions(data, self._layout.n_tendons)
        except ValueError as e:
            self.get_logger().warning(f"ignoring cpg/params {data.tolist()}: {e}")
            return
        n = self._layout.n_tendons
        # The same phase rule as a target request's: beyond a turn is a mistake, not an angle.
        reason = phase_refusal((f"ψ{j + 2}", float(x)) for j, x in enumerate(a[n:]))
        if reason:
            self.get_logger().warning(f"ignoring cpg/params {data.tolist()}: {reason}")
            return
        # Through the parameters, so they show the action in force and the same checks apply.
        # Phases are wrapped to [0, 360) degrees: the oscillators only see them modulo a turn.
        values = [*a[:n], *np.degrees(np.mod(a[n:], 2.0 * math.pi))]
        result = self.set_parameters_atomically(
            [Parameter(name, Parameter.Type.DOUBLE, float(x)) for name, x in zip(self._action_params, values)]
        )
        if not result.successful:
            self.get_logger().warning(f"ignoring cpg/params {data.tolist()}: {result.reason}")

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        # A fresh network: phase-locked, amplitudes rising from zero to the action.
        self._network = CPGNetwork(self._network.config, self._network.action, self._layout.n_tendons)
        self._cut()
        response.success = True
        response.message = "CPG state reset (amplitudes restart from 0, phases locked)"
        self.get_logger().info(response.message)
        return response

    # -- control loop --------------------------------------------------------------------------
    def _tick(self) -> None:
        now = self.get_clock().now()
        if now.nanoseconds == 0:  # use_sim_time before the first /clock message
            return
        if self._last_tick is None:
            x, dx = self._network.outputs()
        else:
            dt = nanoseconds_to_seconds((now - self._last_tick).nanoseconds)
            if dt <= 0.0:
                if dt < 0.0:
                    self.get_logger().warning(f"clock went back {-dt:.3f} s: restarting the tick timing")
                    self._last_tick = now
                    self._cut()
                return
            x, dx = self._integrate(dt)
        self._last_tick = now
        msg = JointState()
        msg.header.stamp = now.to_msg()
        msg.name = self._joint_names
        msg.position = x.tolist()
        msg.velocity = dx.tolist()
        self._pub.publish(msg)
        self._publish_ahead(now.nanoseconds)

    # -- the command ahead ---------------------------------------------------------------------
    def _publish_ahead(self, now_ns: int) -> None:
        """Refill cpg/trajectory; a lead that fell behind the clock (a starved node, a jump)
        restarts from the network, which is at now."""
        if self._ahead is None:
            return
        end = self._ahead.end_ns
        pts = self._ahead.restart(self._network, now_ns) if end is None or end < now_ns else self._ahead.extend(now_ns)
        if pts is not None:
            self._trajectory_pub.publish(self._trajectory(pts))

    def _cut(self) -> None:
        """The network changed at its last tick: the horizon from there on is published again."""
        if self._ahead is None or self._last_tick is None:
            return
        self._trajectory_pub.publish(self._trajectory(self._ahead.restart(self._network, self._last_tick.nanoseconds)))

    def _trajectory(self, pts: Points) -> JointTrajectory:
        msg = JointTrajectory()
        start = int(pts.stamps_ns[0])
        msg.header.stamp = nanoseconds_to_stamp(start)
        msg.joint_names = self._joint_names
        for stamp, x, dx in zip(pts.stamps_ns.tolist(), pts.positions.tolist(), pts.velocities.tolist()):
            point = JointTrajectoryPoint(positions=x, velocities=dx)
            offset = stamp - start
            point.time_from_start.sec, point.time_from_start.nanosec = divmod(offset, 1_000_000_000)
            msg.points.append(point)
        return msg

    def _integrate(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance the network by dt (sub-stepped); return the outputs at the end."""
        cap = self._values["max_catchup_s"]
        if dt > max(cap, self._period):
            self.get_logger().warning(
                f"clock jumped {dt:.3f} s since the last tick: integrating only {cap:g} s",
                throttle_duration_sec=5.0,
            )
            dt = cap
        # Sub-steps no longer than the nominal period keep RK4 as accurate as at the set rate.
        n = max(1, math.ceil(dt / self._period - 1e-6))
        for _ in range(n - 1):
            self._network.step(dt / n)
        return self._network.step(dt / n)

    def _describe(self, a: np.ndarray) -> str:
        n = self._layout.n_tendons
        return (
            f"A=({', '.join(f'{x * 1e3:.2f}' for x in a[:n])}) mm "
            f"φ=({', '.join(f'{math.degrees(x):.1f}' for x in a[n:])})°"
        )


def main(args: list[str] | None = None) -> int:
    return run_node(CPGNode, "cpg_node", args)


if __name__ == "__main__":
    raise SystemExit(main())
