"""cpg_node, sim_node and estimator_node as separate processes, seen only through ROS.

Each node runs from its installed executable (ros_ws/install/<pkg>/lib/<pkg>/<exe>); the test
talks to them from one rclpy node over DDS on loopback (conftest's isolation). Tests:

- sim_node's command reconstruction (no ROS).
- cpg_node alone: command rate, the commanded phase lags (fitted from the published positions),
  cpg/params and SetParameters (incl. refused values), NaN params, cpg/reset.
- sim_node + cpg_node + estimator_node (adaptive) in real time: poses in softarm_base that are the PCC tip
  of the published joint_states; features equal to the exact steady features.
- the same graph on sim time (/clock at 10x): clock speed-up, poses, features (lockin).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from helpers import call_service, spin_until
from softarm_core.command_track import CommandTrack
from softarm_core.features import wrap_angle
from softarm_core.layout import ModuleGeometry
from softarm_cpg.network import ACTION_LABEL, CPGConfig
from softarm_ros.arrays import labelled_array
from softarm_ros.stamps import nanoseconds_to_seconds, stamp_to_seconds
from softarm_sim.fidelity import KINEMATIC
from softarm_sim.pcc import tip_position
from softarm_sim.steady import steady_features

pytest.importorskip("rclpy")
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterEvent
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

pytestmark = pytest.mark.graph

NS = "/softarm"
STARTUP = 30.0  # s: starting rclpy processes on a loaded 2-core machine is slow
ACTION = np.array([0.01, 0.015, 0.02, math.radians(120.0), math.radians(240.0)])
ACTION_PARAMS = {
    "amplitude_1": 0.01,
    "amplitude_2": 0.015,
    "amplitude_3": 0.02,
    "phase_21_deg": 120.0,
    "phase_31_deg": 240.0,
}
# The estimator's own agreement bounds (docs/DESIGN.md §6): 2 % + 0.2 mm, 2°. "Settled" means the
# features move less than these, so a test cannot ask for more.
AMP_RTOL, AMP_ATOL, PHASE_TOL = 0.02, 0.2e-3, math.radians(2.0)


def seconds(stamp: Any) -> float:
    return stamp_to_seconds(stamp)


class Inbox:
    """Keeps the messages of one topic (stamp order), to be read between spins."""

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: Any = 50) -> None:
        self.messages: list[Any] = []
        self._sub = node.create_subscription(msg_type, topic, self.messages.append, qos)
        self._node = node

    def clear(self) -> None:
        self.messages.clear()

    def close(self) -> None:
        self._node.destroy_subscription(self._sub)


def collect(node: Node, inbox: Inbox, count: int, timeout: float, what: str) -> list[Any]:
    inbox.clear()
    spin_until(node, lambda: len(inbox.messages) >= count, timeout, f"{count} messages on {what}")
    return list(inbox.messages)


def steady_commands(node: Node, inbox: Inbox, settle_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Stamps and positions of one period (1 s) of commands, starting settle_s of stamp time
    after the newest command so far (so that a change made before has settled)."""
    spin_until(node, lambda: inbox.messages, 10.0, "a command")
    start = seconds(inbox.messages[-1].header.stamp) + settle_s

    def period_seen() -> bool:
        return seconds(inbox.messages[-1].header.stamp) >= start + 1.0

    spin_until(node, period_seen, settle_s + 10.0, "one period of commands")
    t, x = command_arrays(inbox.messages)
    keep = (t >= start) & (t < start + 1.0 - 1e-6)
    inbox.clear()
    return t[keep], x[keep]


def fit_fundamental(t: np.ndarray, y: np.ndarray, hz: float) -> np.ndarray:
    """Least-squares y ≈ m + Re(c e^{iωt}) per column: the complex amplitudes c."""
    w = 2.0 * math.pi * hz * (t - t[0])
    design = np.stack([np.ones_like(w), np.cos(w), np.sin(w)], axis=1)
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    return coef[1] - 1j * coef[2]


def command_arrays(msgs: list[JointState]) -> tuple[np.ndarray, np.ndarray]:
    return np.array([seconds(m.header.stamp) for m in msgs]), np.array([m.position for m in msgs])


def set_params(node: Node, client: AsyncParameterClient, **values: float) -> list[Any]:
    """SetParameters as `ros2 param set` sends it (an int stays an int)."""
    future = client.set_parameters([Parameter(k, value=v) for k, v in values.items()])
    spin_until(node, future.done, 10.0, f"set_parameters {values}")
    return list(future.result().results)


def get_params(node: Node, client: AsyncParameterClient, *names: str) -> list[float]:
    future = client.get_parameters(list(names))
    spin_until(node, future.done, 10.0, f"get_parameters {names}")
    return [v.double_value for v in future.result().values]


def assert_features_match(node: Node, inbox: Inbox, action: np.ndarray, timeout: float) -> None:
    """Waits for a settled estimate, then compares it with the exact steady features."""
    expected = steady_features(action, CPGConfig(), ModuleGeometry(), KINEMATIC)

    def settled() -> bool:
        return bool(inbox.messages) and inbox.messages[-1].data[5] > 0.95

    inbox.clear()
    spin_until(node, settled, timeout, "settled estimator/features")
    msg = inbox.messages[-1]
    assert msg.layout.dim[0].label == "amplitude_x,amplitude_y,amplitude_z,phase_yx,phase_zx,settledness,stamp"
    # The stamp of the newest pose used: data time, not arrival time (the learner relies on it).
    newest = inbox.messages[-1].data[6]
    assert 0.0 < newest <= nanoseconds_to_seconds(node.get_clock().now().nanoseconds) + 1e-3
    assert newest >= inbox.messages[0].data[6]
    got = np.array(msg.data[:5])
    np.testing.assert_allclose(got[:3], expected[:3], rtol=AMP_RTOL, atol=AMP_ATOL)
    assert np.all(np.abs(wrap_angle(got[3:] - expected[3:])) < PHASE_TOL), (
        f"phases {np.degrees(got[3:])} deg, expected {np.degrees(expected[3:])} deg"
    )


def assert_poses_are_tips(node: Node, timeout: float) -> int:
    """Poses in softarm_base whose positions are the PCC tip of the joint_states of the same
    stamp (kinematic sim: no latency, no noise). Returns how many pairs were compared."""
    poses = Inbox(node, PoseStamped, f"{NS}/tracker/pose", 200)
    joints = Inbox(node, JointState, f"{NS}/joint_states", 200)
    try:
        # Both subscriptions matched first, so that the two streams cover the same stamps.
        spin_until(node, lambda: poses.messages and joints.messages, timeout, "poses and joint_states")
        poses.clear()
        joints.clear()
        spin_until(
            node, lambda: len(poses.messages) >= 50 and len(joints.messages) >= 50, timeout, "50 poses and joint_states"
        )
    finally:
        poses.close()
        joints.close()
    tendons = {(m.header.stamp.sec, m.header.stamp.nanosec): np.array(m.position) for m in joints.messages}
    pairs = [(m, tendons[k]) for m in poses.messages if (k := (m.header.stamp.sec, m.header.stamp.nanosec)) in tendons]
    assert len(pairs) >= 20, f"only {len(pairs)} poses share a stamp with a joint_states message"
    assert {m.header.frame_id for m, _ in pairs} == {"softarm_base"}
    got = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m, _ in pairs])
    want = tip_position(np.array([x for _, x in pairs]), ModuleGeometry())
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert np.ptp(np.array([x for _, x in pairs]), axis=0).max() > 1e-3, "the arm is not moving"
    return len(pairs)


# ======================================================================== command track


def test_command_track_reconstructs_smooth_commands() -> None:
    """sim_node's view of sparse, irregular commands: the Hermite reconstruction is within
    A·ω⁴·Δ⁴/384 of the continuous signal (Δ up to 50 ms here) and holds after the last one."""
    a, w = 0.02, 2.0 * math.pi
    rng = np.random.default_rng(0)
    stamps = np.cumsum(rng.uniform(0.01, 0.05, 60))
    track = CommandTrack()
    for s in stamps:
        track.add(s, a * (1 + np.cos(w * s)) * np.ones(3), -a * w * np.sin(w * s) * np.ones(3))
    t = np.linspace(stamps[0], stamps[-1], 500)
    got = np.array([track.at(ti)[0] for ti in t])
    assert np.max(np.abs(got - a * (1 + np.cos(w * t)))) < a * w**4 * 0.05**4 / 384
    assert track.at(stamps[-1] + 1.0)[0] == pytest.approx(a * (1 + np.cos(w * stamps[-1])))


# ============================================================================ cpg_node alone


def test_cpg_node_commands_params_and_bad_input(rclpy_node: Node, launch: Callable[..., Any]) -> None:
    node = rclpy_node
    launch("softarm_cpg", "cpg_node", **ACTION_PARAMS)
    commands = Inbox(node, JointState, f"{NS}/cpg/command", 200)
    collect(node, commands, 1, STARTUP, "cpg/command")

    assert list(commands.messages[0].name) == ["tendon_1", "tendon_2", "tendon_3"]
    # Rate and phase lags, once the amplitudes have converged (α = 20: ~0.7 s). The stamps are
    # system time here, so their spacing is the real publishing rate.
    t, x = steady_commands(node, commands, 1.0)
    # The stamps' typical spacing is the control period; how many arrive per wall second on a
    # loaded machine is a benchmark figure (benchmarks/bench_graph.py), not asserted here.
    assert np.median(np.diff(t)) == pytest.approx(0.01, rel=0.05)
    c = fit_fundamental(t, x, 1.0)
    np.testing.assert_allclose(np.abs(c), ACTION[:3], rtol=0.01)
    lags = wrap_angle(np.angle(c[1:] * np.conj(c[0])))
    assert np.all(np.abs(wrap_angle(lags - ACTION[3:])) < math.radians(1.0)), np.degrees(lags)

    # cpg/params (radians) becomes the parameters (degrees) and the commands.
    params_pub = node.create_publisher(Float64MultiArray, f"{NS}/cpg/params", 10)
    client = AsyncParameterClient(node, f"{NS}/cpg_node")
    assert client.wait_for_services(10.0)
    new = [0.012, 0.016, 0.008, math.radians(100.0), math.radians(250.0)]
    spin_until(node, lambda: params_pub.get_subscription_count() > 0, 10.0, "cpg_node subscribed to cpg/params")
    params_pub.publish(labelled_array(new, ACTION_LABEL))
    names = ["amplitude_1", "amplitude_2", "amplitude_3", "phase_21_deg", "phase_31_deg"]
    want = [*new[:3], 100.0, 250.0]
    spin_until(node, lambda: np.allclose(get_params(node, client, *names), want), 10.0, "params from cpg/params")
    t, x = steady_commands(node, commands, 1.5)  # amplitudes and phases settle in ~1 s
    c = fit_fundamental(t, x, 1.0)
    np.testing.assert_allclose(np.abs(c), new[:3], rtol=0.02)
    lags = wrap_angle(np.angle(c[1:] * np.conj(c[0])))
    assert np.all(np.abs(wrap_angle(lags - np.array(new[3:]))) < math.radians(2.0)), np.degrees(lags)

    # SetParameters (what `ros2 param set` calls): bad values refused with a reason.
    (r,) = set_params(node, client, amplitude_1=-0.01)
    assert not r.successful and r.reason
    (r,) = set_params(node, client, amplitude_1=0.05)  # above max_amplitude = 0.03
    assert not r.successful and "max_amplitude" in r.reason
    (r,) = set_params(node, client, phase_21_deg=float("nan"))
    assert not r.successful
    (r,) = set_params(node, client, phase_21_deg=110)  # `ros2 param set ... phase_21_deg 110`
    assert r.successful, r.reason
    (r,) = set_params(node, client, amplitude_1=0.004)
    assert r.successful, r.reason
    assert get_params(node, client, "amplitude_1", "phase_21_deg") == pytest.approx([0.004, 110.0])

    # Bad cpg/params (NaN, too few values, negative amplitude) are ignored; the node keeps going.
    for bad in ([math.nan, 0.01, 0.01, 1.0, 2.0], [0.01, 0.01], [-0.01, 0.01, 0.01, 1.0, 2.0]):
        params_pub.publish(Float64MultiArray(data=bad))
    collect(node, commands, 50, 10.0, "cpg/command after bad params")
    assert get_params(node, client, "amplitude_1", "amplitude_2") == pytest.approx([0.004, 0.016])
    assert np.all(np.isfinite(np.array(commands.messages[-1].position)))
    check_phase_rule(node, params_pub, client)

    # A reset network restarts from zero amplitude: all three tendons near 0 at once, which the
    # running oscillators (phases 110° and 250° apart) never show.
    assert call_service(node, Trigger, f"{NS}/cpg/reset", Trigger.Request()).success
    spin_until(
        node, lambda: any(max(m.position) < 1e-3 for m in commands.messages), 5.0, "a command from the reset CPG"
    )


def check_phase_rule(node: Node, params_pub: Any, client: AsyncParameterClient) -> None:
    """cpg/params phases follow SetTarget's rule: beyond a turn (1e300 rad, 7 rad) refused and
    nothing changes; 6 rad applied (wrapped to degrees). Holds amplitudes 4, 16, 8 mm, phases 110°, 250°."""
    events = Inbox(node, ParameterEvent, "/parameter_events", 100)
    # This node's own parameter-events writer and cpg_node's.
    spin_until(node, lambda: events._sub.get_publisher_count() >= 2, 10.0, "cpg_node on /parameter_events")
    amplitudes = [0.004, 0.016, 0.008]
    for phase in (1e300, 7.0, 6.0):  # one reliable writer: delivered in this order
        params_pub.publish(labelled_array([*amplitudes, phase, math.radians(250.0)], ACTION_LABEL))
    applied = math.degrees(6.0)
    spin_until(
        node, lambda: get_params(node, client, "phase_21_deg")[0] == pytest.approx(applied), 10.0, "6 rad applied"
    )
    # The refused two were handled first and set nothing: every phase_21_deg cpg_node announced is 6 rad's.
    announced = [
        p.value.double_value
        for e in events.messages
        if e.node == f"{NS}/cpg_node"
        for p in e.changed_parameters
        if p.name == "phase_21_deg"
    ]
    assert announced == pytest.approx([applied]), announced
    assert get_params(node, client, "phase_31_deg") == pytest.approx([250.0])
    events.close()


# ==================================================================== the graph, real time


def test_graph_real_time(rclpy_node: Node, launch: Callable[..., Any]) -> None:
    node = rclpy_node
    launch("softarm_sim", "sim_node", seed=0)
    launch("softarm_cpg", "cpg_node")
    launch("softarm_estimator", "estimator_node", method="adaptive")
    features = Inbox(node, Float64MultiArray, f"{NS}/estimator/features", 50)
    params_pub = node.create_publisher(Float64MultiArray, f"{NS}/cpg/params", 10)
    spin_until(node, lambda: params_pub.get_subscription_count() > 0, STARTUP, "cpg_node up")
    # The learner's path: an action on cpg/params.
    params_pub.publish(labelled_array(ACTION, ACTION_LABEL))

    assert_poses_are_tips(node, STARTUP)
    assert_features_match(node, features, ACTION, STARTUP)

    # A NaN pose reaches the estimator: rejected, the estimator keeps publishing.
    bad_pose = node.create_publisher(PoseStamped, f"{NS}/tracker/pose", 10)
    msg = PoseStamped()
    msg.header.frame_id = "softarm_base"
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.pose.position.x = math.nan
    bad_pose.publish(msg)
    collect(node, features, 20, 10.0, "estimator/features after a NaN pose")

    # Estimator parameters at run time: an unknown method is refused, a frequency accepted
    # (the estimator restarts, so features pause for half a period).
    client = AsyncParameterClient(node, f"{NS}/estimator_node")
    assert client.wait_for_services(10.0)
    future = client.set_parameters([Parameter("method", value="fft")])
    spin_until(node, future.done, 10.0, "set method")
    assert not future.result().results[0].successful
    (r,) = set_params(node, client, frequency_hz=1)
    assert r.successful, r.reason
    collect(node, features, 5, 10.0, "estimator/features after a frequency change")
    assert call_service(node, Trigger, f"{NS}/estimator/reset", Trigger.Request()).success
    assert call_service(node, Trigger, f"{NS}/sim/reset", Trigger.Request()).success


# ===================================================================== the graph, sim time


def test_graph_sim_time(rclpy_node: Node, launch: Callable[..., Any]) -> None:
    node = rclpy_node
    launch("softarm_sim", "sim_node", seed=0, publish_clock=True, time_scale=10.0)
    launch("softarm_cpg", "cpg_node", use_sim_time=True, **ACTION_PARAMS)

    def clock_sample() -> tuple[float, float]:
        """(wall, sim) from one fresh /clock message."""
        inbox = Inbox(node, Clock, "/clock", QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        try:
            spin_until(node, lambda: inbox.messages, STARTUP, "/clock")
            return time.monotonic(), seconds(inbox.messages[-1].clock)
        finally:
            inbox.close()

    # Once the CPG has joined the lock-step (its first command): the node owns a clock of its own
    # that starts at 0 and only moves forward. How fast it runs is CPU-bound on a shared machine,
    # so it is a benchmark figure (benchmarks/bench_graph.py), only printed here.
    commands = Inbox(node, JointState, f"{NS}/cpg/command", 10)
    collect(node, commands, 1, STARTUP, "cpg/command")
    commands.close()
    wall0, sim0 = clock_sample()
    assert sim0 < 600.0, f"/clock at {sim0:.1f} s: not a simulated clock started by sim_node"
    samples, deadline = [(wall0, sim0)], time.monotonic() + STARTUP
    while samples[-1][1] < sim0 + 2.0:  # each sample waits for a fresh /clock message
        assert time.monotonic() < deadline, f"/clock did not advance 2 s within {STARTUP} s: {samples}"
        samples.append(clock_sample())
    sims = [v for _, v in samples]
    assert all(b >= a for a, b in zip(sims, sims[1:])), f"/clock went backwards: {sims}"
    (wall1, sim1) = samples[-1]
    print(f"sim clock speed: {(sim1 - sim0) / (wall1 - wall0):.1f}x real time (asked 10x; a benchmark figure)")

    assert_poses_are_tips(node, 10.0)
    # At 10x sim time the poses arrive ~10x faster than real time; on a busy machine the node may
    # drop some. The lock-in fit uses the actual stamps and does not mind gaps (the adaptive
    # oscillators integrate between samples and do), so it is the estimator for this run.
    launch("softarm_estimator", "estimator_node", use_sim_time=True, method="lockin", publish_rate_hz=20.0)
    features = Inbox(node, Float64MultiArray, f"{NS}/estimator/features", 50)
    assert_features_match(node, features, ACTION, STARTUP)
