"""``softarm-identify live``: play the identification excitation on ``cpg/command`` through the
running graph and record ``tracker/pose``, for the same fit as a recorded bag (identify.py).

The player stands in for cpg_node (which must be stopped: a second publisher of cpg/command is
refused, before and during the run) and commands the arm the way cpg_node does: a timer on the
node clock at the excitation's rate, each tick publishing a ``sensor_msgs/JointState``
(``tendon_1..tendon_3N``, positions and velocities) stamped with the node clock. With
``use_sim_time`` that clock is sim_node's /clock, so the timer ticks once per sim step and
sim_node's lock-step (it steps only once commands stamped up to ``t + step_s − command_delay_s``
have arrived) keeps both in step at any speed. There each command is stamped one command period
ahead of the clock, so a /clock message lost on its best-effort subscription never leaves the
sim waiting; sim_node follows stamps, not arrival times. On the system clock a command is
stamped when it is sent (motor_node applies commands on arrival).

Each command carries the excitation at its own stamp (a cubic Hermite interpolation of the
designed samples, exact positions and velocities), so late or missed ticks cost no accuracy.
The run: the start position (the straight arm) held ``SETTLE_S``, the excitation, a raised-cosine
return to the start position over ``RETURN_S``, that position held ``HOLD_S`` more, then the
node ends. The commands from the excitation's start to the end (return and hold included: the arm
follows them too, and a pose stamped just before the last excitation command would otherwise end
the recording short of the design's length) and the poses stamped within them are fitted.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.timer import Timer
from sensor_msgs.msg import JointState

from softarm_core.layout import ArmLayout
from softarm_ros.contract import CPG_COMMAND, STREAM_QOS, TOPIC_QOS, TRACKER_POSE
from softarm_ros.node import run_node
from softarm_ros.stamps import nanoseconds_to_seconds, seconds_to_stamp, stamp_to_seconds

from .identify_excitation import ExcitationDesign, excitation
from .identify_recording import COMMAND_TYPE, POSE_TYPE, IdentifyError, Recording, recording_from_messages

NODE_NAME = "softarm_identify"
SETTLE_S = 1.0  # node-clock s of the start position before the excitation: the fit assumes the arm at rest there
RETURN_S = 1.0  # node-clock s of the raised-cosine return to the start position (no step at the end)
HOLD_S = 0.5  # node-clock s the start position is sent after the return, so a lock-stepped sim reaches it
GRACE_S = 2.0  # wall s after the graph is complete: time for a later-discovered publisher of cpg/command to show
WATCH_S = 0.25  # wall period of the graph check, the stall watchdog and the progress line
PROGRESS_S = 3.0  # wall s between progress lines
UNKNOWN = "_NODE_NAME_UNKNOWN_"  # rmw's node name of an endpoint whose participant is not yet matched


class Interrupted(Exception):
    """The run was stopped (Ctrl-C, SIGTERM, rclpy shutdown) before the excitation ended."""


@dataclass(frozen=True)
class LiveConfig:
    modules: int = 1
    design: ExcitationDesign = field(default_factory=ExcitationDesign)
    wait_s: float = 20.0  # wall s allowed for the graph and the first pose, and for any stall while playing

    def __post_init__(self) -> None:
        if self.modules < 1:
            raise ValueError(f"--modules must be >= 1, got {self.modules}")
        if not (math.isfinite(self.wait_s) and self.wait_s > 0):
            raise ValueError(f"--wait must be > 0 s, got {self.wait_s!r}")


class ExcitationPlayer(Node):
    """Plays the excitation on cpg/command and records what it sent and every tracker/pose."""

    def __init__(self, config: LiveConfig, namespace: str) -> None:
        super().__init__(NODE_NAME, namespace=namespace)
        from scipy.interpolate import CubicHermiteSpline

        self._config = config
        self._source = f"live run on {self.get_namespace()}"
        self._names = ArmLayout.uniform(config.modules).joint_names
        t, x, v = excitation(len(self._names), config.design)
        self._excitation = CubicHermiteSpline(t, x, v, axis=0)
        self._excitation_v = self._excitation.derivative()
        self._duration = float(t[-1])
        self._rest = x[0].copy()  # where the excitation starts (0 with the fade-in) and the run ends
        self._end_x: np.ndarray | None = None
        self._period = 1.0 / config.design.rate_hz
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._lead = self._period if self._sim_time else 0.0
        # Outputs, read by play() once the node has stopped.
        self.commands: list[tuple[float, list[str], np.ndarray, np.ndarray]] = []  # from τ = 0 on
        self.poses: list[tuple[float, tuple[float, ...]]] = []
        self.window: tuple[float, float] | None = None  # stamps of the first and last recorded command
        self.error: str | None = None
        self.finished = False

        self._t0: float | None = None  # node-clock s of τ = 0 (the excitation's start)
        self._last_stamp = -math.inf
        self._tau = -math.inf
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._pub = self.create_publisher(JointState, CPG_COMMAND, TOPIC_QOS)
        self._sub = self.create_subscription(PoseStamped, TRACKER_POSE, self._on_pose, STREAM_QOS)
        self._tick_timer: Timer | None = None
        self._started = time.monotonic()
        self._ready_since: float | None = None
        self._unnamed_since: float | None = None
        self._last_progress = 0.0
        self._clock_seen = (time.monotonic(), 0)  # (wall, node ns) when the node clock last moved
        self._pose_seen = (time.monotonic(), 0)  # (wall, pose count) when a pose last arrived
        # Wall time: it must notice a stopped /clock, which would also stop a node-clock timer.
        self._watch = self.create_timer(WATCH_S, self._on_watch, clock=self._steady)
        self.get_logger().info(
            f"{NODE_NAME}: {len(self._names)} tendons, {self._duration:g} s of excitation at "
            f"{config.design.rate_hz:g} Hz on {self._pub.topic_name} "
            f"({'sim' if self._sim_time else 'system'} clock), recording {self._sub.topic_name}; "
            f"waiting up to {config.wait_s:g} s for the graph"
        )

    def _clock_s(self) -> float:
        return nanoseconds_to_seconds(self.get_clock().now().nanoseconds)

    # -- the graph ------------------------------------------------------------------------------
    def _other_publishers(self) -> list[str]:
        """Names of the other publishers of cpg/command ('' for one whose node is not named yet)."""
        me = (self.get_name(), self.get_namespace())
        return sorted(
            {
                "" if UNKNOWN in i.node_name else f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                for i in self.get_publishers_info_by_topic(self._pub.topic_name)
                if (i.node_name, i.node_namespace) != me
            }
        )

    def _missing(self) -> list[str]:
        """What the run still needs ([] = ready); IdentifyError for what waiting cannot fix."""
        missing = []
        trackers = _typed(self.get_publishers_info_by_topic, self._sub.topic_name, POSE_TYPE, "published")
        if not trackers:
            missing.append(f"no publisher of {self._sub.topic_name} (tracker_node or sim_node)")
        elif not self.poses:
            missing.append(f"no pose on {self._sub.topic_name} yet")
        consumers = _typed(self.get_subscriptions_info_by_topic, self._pub.topic_name, COMMAND_TYPE, "subscribed")
        if not consumers:
            missing.append(f"nothing subscribed to {self._pub.topic_name} (motor_node or sim_node)")
        if self._sim_time and self.get_clock().now().nanoseconds == 0:
            missing.append("no /clock (use_sim_time is set: is sim_node running with publish_clock?)")
        return missing

    # -- callbacks ------------------------------------------------------------------------------
    def _on_pose(self, msg: PoseStamped) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        self.poses.append((stamp_to_seconds(msg.header.stamp), (p.x, p.y, p.z, q.x, q.y, q.z, q.w)))

    def _on_watch(self) -> None:
        if self.finished or self.error:
            return
        now = time.monotonic()
        try:
            others = self._other_publishers()
            # DDS reports an endpoint before its node's name: wait a little for the name, not forever.
            if others != [""]:
                self._unnamed_since = None
            elif self._unnamed_since is None:
                self._unnamed_since = now
            if others and (others != [""] or now - self._unnamed_since > GRACE_S):
                names = ", ".join(n or "a node not named yet" for n in others)
                raise IdentifyError(
                    f"{self._pub.topic_name} has another publisher ({names}): stop cpg_node (and anything else "
                    "commanding the arm) before softarm-identify live"
                )
            if others:  # not named yet: neither start nor count the wait against the graph
                return
            if self._t0 is None:
                self._wait_for_graph(now)
            else:
                self._watch_run(now)
        except IdentifyError as exc:
            self._fail(str(exc))

    def _wait_for_graph(self, now: float) -> None:
        missing = self._missing()
        if missing:
            self._ready_since = None
            if now - self._started > self._config.wait_s:
                raise IdentifyError(f"the graph is not ready after {self._config.wait_s:g} s: {'; '.join(missing)}")
            return
        if self._ready_since is None:
            self._ready_since = now
            return
        if now - self._ready_since < GRACE_S:
            return
        self._t0 = self._clock_s() + SETTLE_S
        self._clock_seen = (now, self.get_clock().now().nanoseconds)
        self._pose_seen = (now, len(self.poses))
        self._last_progress = now
        self._tick_timer = self.create_timer(self._period, self._tick)  # on the node clock, like cpg_node
        self.get_logger().info(
            f"graph ready ({len(self.poses)} poses so far): holding the start position "
            f"{SETTLE_S:g} s, then playing the excitation"
        )

    def _watch_run(self, now: float) -> None:
        wait = self._config.wait_s
        clock_ns = self.get_clock().now().nanoseconds
        if clock_ns != self._clock_seen[1]:
            self._clock_seen = (now, clock_ns)
        elif now - self._clock_seen[0] > wait:
            raise IdentifyError(
                f"the clock stopped at {nanoseconds_to_seconds(clock_ns):.2f} s for {wait:g} s (sim_node gone?)"
            )
        if len(self.poses) != self._pose_seen[1]:
            self._pose_seen = (now, len(self.poses))
        elif now - self._pose_seen[0] > wait:
            raise IdentifyError(f"no pose on {self._sub.topic_name} for {wait:g} s (tracker gone?)")
        if now - self._last_progress >= PROGRESS_S:
            self._last_progress = now
            tau = min(max(self._tau, 0.0), self._duration)
            self.get_logger().info(
                f"excitation {tau:.1f} / {self._duration:g} s, {len(self.commands)} commands, {len(self.poses)} poses"
            )

    def _tick(self) -> None:
        if self.finished or self.error or self._t0 is None:
            return
        stamp = self._clock_s() + self._lead
        if stamp <= self._last_stamp:  # stamps must not go back (sim_node's command track refuses them)
            return
        tau = stamp - self._t0
        # The excitation's first and last samples are sent at exactly τ = 0 and τ = T (stamped between
        # the previous tick and this one), so the recording spans the whole design whatever the ticks.
        for edge in (0.0, self._duration):
            if self._tau < edge < tau:
                self._send(self._t0 + edge, edge)
        if tau > self._duration + RETURN_S + HOLD_S:
            self._finish()
        else:
            self._send(stamp, tau)

    def _send(self, stamp: float, tau: float) -> None:
        """Publish (and from τ = 0 on record) the command of time τ, stamped ``stamp``."""
        zero = np.zeros(len(self._names))
        if tau < 0.0:
            x, v = self._rest, zero
        elif tau <= self._duration:
            x, v = self._excitation(tau), self._excitation_v(tau)
        elif tau <= self._duration + RETURN_S:
            if self._end_x is None:
                self._end_x = self._excitation(self._duration)
                self.get_logger().info(f"excitation done: returning to the start position over {RETURN_S:g} s")
            r = (tau - self._duration) / RETURN_S
            w, dw = 0.5 + 0.5 * math.cos(math.pi * r), -0.5 * math.pi / RETURN_S * math.sin(math.pi * r)
            x, v = self._rest + (self._end_x - self._rest) * w, (self._end_x - self._rest) * dw
        else:
            x, v = self._rest, zero
        if tau >= 0.0:
            self.commands.append((stamp, self._names, x, v))
        self._tau, self._last_stamp = tau, stamp
        msg = JointState()
        msg.header.stamp = seconds_to_stamp(stamp)
        msg.name = self._names
        msg.position = [float(c) for c in x]
        msg.velocity = [float(c) for c in v]
        self._pub.publish(msg)

    # -- the end --------------------------------------------------------------------------------
    def _finish(self) -> None:
        self.finished = True
        if self.commands:
            self.window = (self.commands[0][0], self.commands[-1][0])
        self.get_logger().info(
            f"done: {len(self.commands)} commands, {len(self.poses)} poses; the arm holds the start position"
        )
        self.context.try_shutdown()  # ends run_node's spin; the fit runs outside ROS

    def _fail(self, text: str) -> None:
        self.error = text
        if self._t0 is not None:
            self.get_logger().error(f"stopping the excitation: {text} (the arm holds the last command)")
        self.context.try_shutdown()

    def on_stop(self) -> None:
        """run_node's cleanup: a signal ended the run (the motors hold the last command)."""
        if not (self.finished or self.error):
            where = "before it started" if self._t0 is None or self._tau < 0 else f"at {self._tau:.1f} s"
            self.get_logger().warning(f"interrupted {where}: the excitation stopped, the arm holds the last command")

    def recording(self) -> Recording:
        """The commands sent from τ = 0 on and the poses stamped within them (IdentifyError if none)."""
        if not self.commands or self.window is None:
            raise IdentifyError("no excitation command was sent")
        first, last = self.window
        # Later poses show commands the Recording does not hold (its model holds the last one).
        poses = [p for p in self.poses if first <= p[0] <= last]
        if not poses:
            raise IdentifyError(
                f"no tracker/pose stamped during the excitation ({len(self.poses)} poses in all, "
                f"commands stamped {first:.2f}..{last:.2f} s): is the tracker on the same clock?"
            )
        return recording_from_messages(self.commands, poses, self._source)


def play(config: LiveConfig, namespace: str, ros_args: list[str] | None = None) -> Recording:
    """Run the player until the excitation is done; its Recording. IdentifyError when the graph
    is not fit for it, Interrupted on a signal."""
    holder: list[ExcitationPlayer] = []

    def factory() -> ExcitationPlayer:
        holder.append(ExcitationPlayer(config, namespace))
        return holder[0]

    code = run_node(
        factory, NODE_NAME, ["softarm-identify", *(ros_args or [])], cleanup=lambda _node: holder[0].on_stop()
    )
    if not holder:
        raise IdentifyError(f"the node did not start (exit code {code}: see the log above)")
    node = holder[0]
    if node.error:
        raise IdentifyError(node.error)
    if not node.finished:
        raise Interrupted("the excitation was interrupted")
    return node.recording()


def _typed(info: Callable[[str], list[Any]], topic: str, type_name: str, role: str) -> list[Any]:
    """The endpoints ``info(topic)`` lists (publishers or subscriptions); IdentifyError if any is of
    another message type."""
    endpoints = info(topic)
    wrong = sorted({i.topic_type for i in endpoints} - {type_name})
    if wrong:
        raise IdentifyError(f"{topic} is {role} as {', '.join(wrong)}, not {type_name}")
    return endpoints
