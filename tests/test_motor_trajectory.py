"""motor_node on cpg/trajectory, against the pty Dynamixel emulator: it follows a trajectory with
no cpg/command at all (sampled at its control tick), and a bad trajectory is refused, counted
and never reaches the bus."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from drivers_support import NodeProcess, RosProbe, diag_status, diag_values, wait_for
from softarm_drivers.emulators.dynamixel_emulator import DynamixelEmulator
from softarm_drivers.tendon_map import TendonMap

pytestmark = pytest.mark.drivers

pytest.importorskip("trajectory_msgs.msg")  # needs the ROS environment
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

MOTOR_DIAG = "softarm/motor_node: dynamixel bus"
STARTUP = 20.0  # s, generous: rclpy start-up on a loaded 2-core machine
TMAP = TendonMap()
START_M = np.array([0.01, 0.02, 0.005])
NAMES = ["tendon_1", "tendon_2", "tendon_3"]


@pytest.fixture(scope="module")
def rig():
    probe = RosProbe("motor_trajectory_probe")
    emu = DynamixelEmulator(initial_positions=TMAP.to_ticks(START_M).tolist(), lag_tau=0.02).start()
    states = probe.subscribe(JointState, "/softarm/joint_states")
    diags = probe.subscribe(DiagnosticArray, "/diagnostics")
    pub = probe.node.create_publisher(JointTrajectory, "/softarm/cpg/trajectory", 10)
    node = NodeProcess(
        "motor_node",
        {
            "port": emu.link_path,
            "command_timeout": 0.3,
            "max_speed": 0.1,
            "control_rate": 50.0,
            "latency_timer": 40.0,  # the emulator is a thread of this busy process
            "diagnostic_period": 0.25,
        },
    )
    try:
        up = lambda: (states.count() > 5 and pub.get_subscription_count() > 0) or not node.alive()  # noqa: E731
        wait_for(up, STARTUP, "motor_node up")
        assert node.alive(), node.output()
        yield probe, emu, diags, pub, node
    finally:
        node.close()
        emu.stop()
        probe.close()


def trajectory(probe: RosProbe, value: float, span_s: float = 0.9) -> JointTrajectory:
    """``value`` on every tendon from now for span_s (two points, standing still)."""
    msg = JointTrajectory(joint_names=NAMES)
    msg.header.stamp = probe.node.get_clock().now().to_msg()
    for offset in (0.0, span_s):
        p = JointTrajectoryPoint(positions=[value] * 3, velocities=[0.0] * 3)
        p.time_from_start.sec, p.time_from_start.nanosec = divmod(round(offset * 1e9), 1_000_000_000)
        msg.points.append(p)
    return msg


def goal_written(emu: DynamixelEmulator, value: float, since: float) -> bool:
    target = TMAP.to_ticks(np.full(3, value))
    return any(np.all(np.abs(np.array(g) - target) <= 1) for t, g in emu.goal_writes if t >= since)


def rejected(diags) -> int:
    status = wait_for(lambda: diag_status(diags, MOTOR_DIAG, since=time.monotonic() - 0.3), 5.0, "motor diagnostics")
    return int(diag_values(status)["commands_rejected"])


def test_motor_node_follows_a_trajectory_without_cpg_command(rig) -> None:
    probe, emu, _, pub, node = rig
    t0 = time.monotonic()

    def reached() -> bool:
        pub.publish(trajectory(probe, 0.02))  # a fresh horizon each poll, as cpg_node refills it
        return goal_written(emu, 0.02, t0)

    try:
        wait_for(reached, 10.0, "goals at the trajectory's 0.02 m", interval=0.3)
    except AssertionError as e:
        raise AssertionError(f"{e}\n{node.output()}") from None


def test_a_bad_trajectory_is_refused_and_never_reaches_the_bus(rig) -> None:
    probe, emu, diags, pub, node = rig
    before = rejected(diags)
    t0 = time.monotonic()
    bad = [trajectory(probe, 0.035) for _ in range(3)]
    bad[0].points[1].positions = [0.035, math.nan, 0.035]
    bad[1].points[1].time_from_start = bad[1].points[0].time_from_start  # not increasing
    bad[2].joint_names = ["tendon_1", "tendon_2", "tendon_9"]
    for msg in bad:
        pub.publish(msg)
    wait_for(lambda: rejected(diags) >= before + 3, 10.0, "three rejections counted")
    assert "rejecting cpg/trajectory" in node.output()
    assert not goal_written(emu, 0.035, t0)
