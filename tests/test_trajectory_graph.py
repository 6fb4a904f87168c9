"""cpg/trajectory, the CPG's command ahead, through real processes:

- a parameter change cuts the published horizon at once (cpg_node alone, on a clock this test
  holds still, so "at once" means with no clock step);
- sim_node never steps past the commands it has: fed by trajectories only, its clock stops within
  one horizon (plus the command delay) of the last trajectory once cpg_node is killed;
- bad trajectories are refused with the reason in the log and change nothing.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from helpers import ProcessManager, spin_until
from softarm_ros.stamps import seconds_to_stamp, stamp_to_seconds

pytest.importorskip("rclpy")
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

pytestmark = pytest.mark.graph

NS = "/softarm"
STARTUP = 30.0  # s: starting rclpy processes on a loaded 2-core machine is slow
NAMES = ["tendon_1", "tendon_2", "tendon_3"]
ACTION_PARAMS = {"amplitude_1": 0.01, "amplitude_2": 0.015, "amplitude_3": 0.02}
HORIZON, DELAY, STEP = 0.1, 0.1, 0.01  # cpg_node horizon_s, sim_node command_delay_s and step_s


def start_node(
    procs: ProcessManager, env: dict[str, str], install: Path, pkg: str, exe: str, *extra: str, **params: object
) -> Any:
    """As conftest's ``launch`` (installed YAML, -p overrides), with extra ROS args (remaps)."""
    from softarm_bringup.description import ros_value

    config = install / pkg / "share" / pkg / "config" / f"{exe.removesuffix('_node')}.yaml"
    cmd = [str(install / pkg / "lib" / pkg / exe), "--ros-args", "--params-file", str(config), *extra]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={ros_value(v)}"]
    return procs.start(cmd, env, name=exe)


def end_of(msg: JointTrajectory) -> float:
    return stamp_to_seconds(msg.header.stamp) + stamp_to_seconds(msg.points[-1].time_from_start)


def points_of(msg: JointTrajectory) -> dict[int, np.ndarray]:
    """{stamp in ms: positions} of a trajectory."""
    t0 = stamp_to_seconds(msg.header.stamp)
    return {round(1e3 * (t0 + stamp_to_seconds(p.time_from_start))): np.array(p.positions) for p in msg.points}


def test_a_parameter_change_cuts_the_published_horizon_at_once(
    rclpy_node: Node, launch: Callable[..., Any], process_manager: ProcessManager
) -> None:
    node = rclpy_node
    proc = launch("softarm_cpg", "cpg_node", use_sim_time=True, horizon_s=HORIZON, **ACTION_PARAMS)
    clock = node.create_publisher(Clock, "/clock", 10)
    trajectories: list[JointTrajectory] = []
    commands: list[JointState] = []
    subs = [
        node.create_subscription(JointTrajectory, f"{NS}/cpg/trajectory", trajectories.append, 100),
        node.create_subscription(JointState, f"{NS}/cpg/command", commands.append, 100),
    ]
    # cpg_node ticks once per clock value: a tick before these subscriptions matched is never seen.
    spin_until(
        node,
        lambda: clock.get_subscription_count() > 0 and all(s.get_publisher_count() > 0 for s in subs),
        STARTUP,
        lambda: f"cpg_node's /clock, cpg/command and cpg/trajectory matched\n{process_manager.output(proc)}",
    )

    def tick_at(t: float) -> None:
        """The clock at t, re-sent until cpg_node has ticked there (/clock is best effort)."""

        def ticked() -> bool:
            clock.publish(Clock(clock=seconds_to_stamp(t)))
            return any(abs(stamp_to_seconds(m.header.stamp) - t) < 1e-9 for m in commands)

        spin_until(node, ticked, STARTUP, lambda: f"cpg_node ticking at {t} s\n{process_manager.output(proc)}")

    for k in range(3):
        tick_at(5.0 + 0.01 * k)
    spin_until(node, lambda: trajectories, 10.0, "a trajectory")
    assert list(trajectories[0].joint_names) == NAMES
    assert stamp_to_seconds(trajectories[0].header.stamp) == pytest.approx(5.0)
    held: dict[int, np.ndarray] = {}
    for m in trajectories:  # what a consumer holds: each message replaces from its first point on
        first = round(1e3 * stamp_to_seconds(m.header.stamp))
        held = {k: v for k, v in held.items() if k < first} | points_of(m)
    before_end = max(held)
    assert before_end == pytest.approx(5100, abs=1)
    seen = len(trajectories)

    client = AsyncParameterClient(node, f"{NS}/cpg_node")
    assert client.wait_for_services(10.0)
    future = client.set_parameters([Parameter("amplitude_1", value=0.025)])
    spin_until(node, future.done, 10.0, "set_parameters")
    assert future.result().results[0].successful
    spin_until(node, lambda: len(trajectories) > seen, 10.0, "the cut, with the clock standing still")

    cut = trajectories[seen]
    assert stamp_to_seconds(cut.header.stamp) == pytest.approx(5.02)  # the change's time, not the end
    new = points_of(cut)
    assert min(new) == 5020 < before_end and max(new) == 5120
    np.testing.assert_allclose(new[5020], held[5020], rtol=0, atol=1e-12)  # no jump at the cut
    assert new[5100][0] - held[5100][0] > 1e-4  # tendon 1 rises toward the new amplitude
    np.testing.assert_allclose(new[5100][1:], held[5100][1:], rtol=0, atol=1e-12)  # the others as before


def test_sim_node_never_steps_past_the_commands_it_has_when_the_cpg_is_killed(
    rclpy_node: Node, process_manager: ProcessManager, ros_env: dict[str, str], install_dir: Path
) -> None:
    node = rclpy_node
    sim = start_node(
        process_manager,
        ros_env,
        install_dir,
        "softarm_sim",
        "sim_node",
        seed=0,
        publish_clock=True,
        time_scale=20.0,
        sync_timeout_s=60.0,  # the clock must not run free within the test
        command_delay_s=DELAY,
    )
    # cpg/command goes elsewhere: the sim's only commands are the trajectories.
    cpg = start_node(
        process_manager,
        ros_env,
        install_dir,
        "softarm_cpg",
        "cpg_node",
        "-r",
        "cpg/command:=cpg/command_elsewhere",
        use_sim_time=True,
        horizon_s=HORIZON,
        **ACTION_PARAMS,
    )
    latest = {"clock": 0.0, "changed": time.monotonic(), "end": 0.0}

    def on_clock(m: Clock) -> None:
        t = stamp_to_seconds(m.clock)
        if t != latest["clock"]:
            latest["clock"], latest["changed"] = t, time.monotonic()

    def on_trajectory(m: JointTrajectory) -> None:
        latest["end"] = max(latest["end"], end_of(m))

    node.create_subscription(Clock, "/clock", on_clock, QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    node.create_subscription(JointTrajectory, f"{NS}/cpg/trajectory", on_trajectory, 100)
    spin_until(
        node,
        lambda: "cpg/trajectory arriving: lock-step" in process_manager.output(sim),
        60.0,
        lambda: "the sim in lock-step with cpg/trajectory\n" + process_manager.output(sim),
    )
    synced = latest["clock"]
    # This node's subscription may match after the sim has run for a while: wait for its own
    # trajectories too, or "the last trajectory seen" would be none.
    spin_until(
        node,
        lambda: latest["clock"] > synced + 2.0 and latest["end"] > synced + 2.0,
        60.0,
        "2 s of sim time in lock-step, and cpg/trajectory seen here",
    )

    cpg.kill()
    cpg.wait(10.0)
    spin_until(
        node,
        lambda: time.monotonic() - latest["changed"] > 2.0,
        30.0,
        lambda: f"the sim clock to stop (at {latest['clock']:.3f} s)\n" + process_manager.output(sim),
    )
    stopped, end = latest["clock"], latest["end"]
    print(f"clock stopped at {stopped:.3f} s; the last trajectory seen ends at {end:.3f} s")
    assert stopped <= end + HORIZON + DELAY + 1e-6, "the sim stepped past the commands it had"
    assert stopped >= synced + 2.0
    assert "runs free" not in process_manager.output(sim)


def bad_trajectories(now: float) -> list[tuple[str, JointTrajectory]]:
    """(the reason sim_node must log, a trajectory it must refuse), each commanding 0.04 m."""

    def make(offsets: list[float], names: list[str] = NAMES, value: float = 0.04) -> JointTrajectory:
        msg = JointTrajectory(joint_names=names)
        msg.header.stamp = seconds_to_stamp(now)
        for o in offsets:
            p = JointTrajectoryPoint(positions=[value] * len(names))
            p.time_from_start.sec, p.time_from_start.nanosec = divmod(round(o * 1e9), 1_000_000_000)
            msg.points.append(p)
        return msg

    nan = make([0.0, 0.1])
    nan.points[1].positions = [0.04, math.nan, 0.04]
    return [
        ("do not increase strictly", make([0.0, 0.2, 0.1])),
        ("non-finite positions", nan),
        ("lack ['tendon_3']", make([0.0, 0.1], ["tendon_1", "tendon_2", "tendon_9"])),
        ("longer than the 1 s allowed", make([0.0, 0.5, 1.5])),
    ]


def test_bad_trajectories_are_refused_and_change_nothing(
    rclpy_node: Node, launch: Callable[..., Any], process_manager: ProcessManager
) -> None:
    node = rclpy_node
    sim = launch("softarm_sim", "sim_node", seed=0)  # real time: the node clock is this test's
    pub = node.create_publisher(JointTrajectory, f"{NS}/cpg/trajectory", 10)
    states: list[JointState] = []
    node.create_subscription(JointState, f"{NS}/joint_states", states.append, 100)
    spin_until(node, lambda: pub.get_subscription_count() > 0 and states, STARTUP, "sim_node up")

    def now() -> float:
        return node.get_clock().now().nanoseconds * 1e-9

    good = bad_trajectories(now())[0][1]
    good.points = good.points[:1]
    good.points[0].positions = [0.02, 0.02, 0.02]
    pub.publish(good)

    def holding_two_cm() -> bool:
        return bool(states) and np.allclose(states[-1].position, 0.02, atol=1e-9)

    spin_until(node, holding_two_cm, 10.0, lambda: "the arm at 2 cm\n" + process_manager.output(sim))
    for reason, msg in bad_trajectories(now()):
        # Sent again until logged: sim_node's warnings are throttled (one per 2 s).
        def refused(r: str = reason, m: JointTrajectory = msg) -> bool:
            pub.publish(m)
            return r in process_manager.output(sim)

        spin_until(node, refused, 20.0, lambda r=reason: f"sim_node logging '{r}'\n" + process_manager.output(sim), 0.3)
    states.clear()
    spin_until(node, lambda: len(states) >= 50, 10.0, "50 joint_states after the bad trajectories")
    got = np.array([m.position for m in states])
    np.testing.assert_allclose(got, 0.02, rtol=0, atol=1e-9)  # nothing of 0.04 m reached the arm
