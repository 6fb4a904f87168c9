"""The driver nodes, each in its own process, against the pty emulators, seen only through ROS.

Tests in a module share one emulator + node process (starting rclpy processes is the slow
part); every fault test leaves the rig healthy again. The last motor test stops the node.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
import pytest

from drivers_support import NodeProcess, RosProbe, diag_status, diag_values, wait_for
from softarm_core.frames import Transform, from_wxyz
from softarm_drivers import dynamixel_protocol as dp
from softarm_drivers import trakstar_protocol as tp
from softarm_drivers.emulators.dynamixel_emulator import DynamixelEmulator
from softarm_drivers.emulators.trakstar_emulator import TrakstarEmulator
from softarm_drivers.tendon_map import TendonMap
from softarm_ros.stamps import nanoseconds_to_seconds, stamp_to_seconds

pytestmark = pytest.mark.drivers

geometry_msgs = pytest.importorskip("geometry_msgs.msg")  # needs the ROS environment
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import SetBool  # noqa: E402

TRACKER_DIAG = "softarm/tracker_node: trakSTAR"
MOTOR_DIAG = "softarm/motor_node: dynamixel bus"
STARTUP = 20.0  # s, generous: rclpy start-up on a loaded 2-core machine
POS_TOL = 5e-4  # m; position quantisation is 0.11 mm on the 36-inch range


@pytest.fixture(scope="module")
def probe():
    p = RosProbe()
    yield p
    p.close()


def _level(status: DiagnosticStatus) -> int:
    return status.level[0] if isinstance(status.level, bytes) else int(status.level)


# ==================================================================== tracker

TRANSLATION = (0.1, -0.2, 0.05)
RPY_DEG = (0.0, 0.0, 90.0)
BASE_FROM_TRACKER = Transform.from_rpy_degrees(TRANSLATION, RPY_DEG)


def _observed_rate(inbox, seconds: float, what: str) -> tuple[list, float]:
    """Messages received over the next ``seconds`` and their rate (Hz, first to last)."""
    t0 = time.monotonic()
    wait_for(lambda: time.monotonic() - t0 > seconds, seconds + 1.0, f"{seconds:g} s of {what}")
    items = inbox.items(since=t0)
    return items, len(items) / (items[-1][0] - items[0][0])


def _wait_tracker_error(diags, what: str, contains: str = "") -> None:
    """Wait until a fresh tracker diagnostic reports ERROR (level 2), optionally saying ``contains``."""

    def fresh_error() -> bool:
        s = diag_status(diags, TRACKER_DIAG, since=time.monotonic() - 0.3)
        return bool(s) and _level(s) == 2 and contains in s.message

    wait_for(fresh_error, 5, what)


def _set_params(probe: RosProbe, node: str, **values) -> list:
    """Set parameters of a node process one by one (not atomically): one SetParametersResult each."""
    request = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    return list(probe.call(SetParameters, f"{node}/set_parameters", request).results)


def _get_params(probe: RosProbe, node: str, *names: str) -> list:
    values = probe.call(GetParameters, f"{node}/get_parameters", GetParameters.Request(names=list(names))).values
    out = [Parameter.from_parameter_msg(ParameterMsg(name=n, value=v)).value for n, v in zip(names, values)]
    return [v if isinstance(v, (str, bool, int, float)) else list(v) for v in out]


class SettablePose:
    """position_fn whose pose the test sets (tracker frame, the device's (w, x, y, z) order)."""

    def __init__(self) -> None:
        self.pose = ((0.3, 0.05, -0.1), (math.cos(0.25), math.sin(0.25), 0.0, 0.0))

    def __call__(self, t: float):
        return self.pose

    def expected_base(self) -> tuple[np.ndarray, np.ndarray]:
        return BASE_FROM_TRACKER.apply(self.pose[0], from_wxyz(self.pose[1]))


def _matches(msg: PoseStamped, pose: SettablePose) -> bool:
    p, q = pose.expected_base()
    got_p = np.array([msg.pose.position.x, msg.pose.position.y, msg.pose.position.z])
    o = msg.pose.orientation
    got_q = np.array([o.x, o.y, o.z, o.w])
    return bool(np.allclose(got_p, p, atol=POS_TOL) and abs(abs(float(got_q @ q)) - 1.0) < 1e-5)


@pytest.fixture(scope="class")
def tracker(probe):
    pose = SettablePose()
    emu = TrakstarEmulator(pose).start()
    poses = probe.subscribe(PoseStamped, "/softarm/tracker/pose")
    diags = probe.subscribe(DiagnosticArray, "/diagnostics")
    node = NodeProcess(
        "tracker_node",
        {
            "port": emu.link_path,
            "measurement_rate": 50.0,
            "timeout": 0.4,
            "reconnect_min_delay": 0.2,
            "reconnect_max_delay": 0.5,
            "transform_translation": list(TRANSLATION),
            "transform_rpy_deg": list(RPY_DEG),
            "diagnostic_period": 0.25,
        },
    )
    try:
        wait_for(lambda: poses.count() > 5 or not node.alive(), STARTUP, "first poses")
        assert node.alive(), node.output()
        yield emu, pose, poses, diags, node
    finally:
        node.close()
        emu.stop()


class TestTrackerNode:
    """One emulator + tracker_node process for the class (torn down before the motor tests)."""

    def test_tracker_publishes_pose_in_base_frame(self, tracker, probe) -> None:
        emu, pose, poses, _, _ = tracker
        assert (emu.fmt, emu.range_inches, emu.rate_hz, emu.streaming) == (
            tp.POSITION_QUATERNION,
            36,
            50.0,
            True,
        )
        msg = poses.last()
        assert msg.header.frame_id == "softarm_base"
        assert _matches(msg, pose)
        # Stamped from the node clock: close to now on this machine.
        now = nanoseconds_to_seconds(probe.node.get_clock().now().nanoseconds)
        stamp = stamp_to_seconds(msg.header.stamp)
        assert abs(now - stamp) < 2.0
        # A new pose shows up converted.
        pose.pose = ((-0.2, 0.1, 0.15), (math.cos(0.6), 0.0, math.sin(0.6), 0.0))
        wait_for(lambda: _matches(poses.last(), pose), 3, "new pose")

    def test_tracker_rate_and_stamps(self, tracker) -> None:
        emu, _, poses, _, _ = tracker
        items, rate = _observed_rate(poses, 2.0, "poses")
        # The node set the device's measurement rate (what arrives per wall second on a loaded
        # machine is a benchmark figure; printed).
        print(f"tracker poses: {rate:.1f} per s")
        assert items and emu.rate_hz == pytest.approx(50.0)
        stamps = [stamp_to_seconds(m.header.stamp) for _, m in items]
        assert all(b > a for a, b in itertools.pairwise(stamps))

    def test_tracker_diagnostics_ok(self, tracker) -> None:
        _, _, _, diags, _ = tracker
        status = wait_for(lambda: diag_status(diags, TRACKER_DIAG), 5, "tracker diagnostics")
        assert _level(status) == 0, status.message
        assert diag_values(status)["state"] == "streaming"

    def test_tracker_garbage_truncated_misaligned_records(self, tracker) -> None:
        emu, pose, poses, diags, _ = tracker
        t0 = time.monotonic()
        for k in range(10):
            emu.inject(bytes([0x85, 0x11, 0x7F, 0x00]) if k % 2 else b"\xff" * 30)  # line noise
            emu.truncate_next(3 + k)
            time.sleep(0.03)
            emu.misalign_next()
            time.sleep(0.03)
        n = poses.count()
        wait_for(lambda: poses.count() > n + 20, 3, "poses after corruption")
        got = poses.messages(since=t0)
        bad = [m for m in got if not _matches(m, pose)]
        assert got and not bad, (bad[:3], pose.expected_base())  # never a corrupt pose
        status = wait_for(
            lambda: (
                (s := diag_status(diags, TRACKER_DIAG, since=time.monotonic() - 0.3))
                and int(diag_values(s)["truncated_records"]) > 0
                and s
            ),
            3,
            "decoder counters",
        )
        assert int(diag_values(status)["skipped_bytes"]) > 0

    def test_tracker_silent_device_then_recovers(self, tracker) -> None:
        emu, pose, poses, diags, _ = tracker
        emu.silent = True
        try:
            _wait_tracker_error(diags, "silent diagnosed", contains="silent")
        finally:
            emu.silent = False
        n = poses.count()
        wait_for(lambda: poses.count() > n + 20, 8, "poses after silence")
        assert _matches(poses.last(), pose)

    def test_tracker_unplug_replug_reconnects(self, tracker) -> None:
        emu, _, poses, diags, node = tracker
        emu.unplug()
        try:
            _wait_tracker_error(diags, "unplug diagnosed")
            time.sleep(0.5)  # let it fail a few reconnect attempts (back-off) while unplugged
            assert node.alive()
        finally:
            emu.replug()
        n = poses.count()
        wait_for(lambda: poses.count() > n + 20, 8, "poses after replug")
        status = wait_for(
            lambda: (s := diag_status(diags, TRACKER_DIAG, since=time.monotonic() - 0.3)) and _level(s) == 0 and s,
            5,
            "healthy again",
        )
        assert int(diag_values(status)["reconnects"]) >= 1
        assert "reconnect" in node.output().lower() or "retrying" in node.output()

    def test_tracker_parameters_read_only_or_applied_live(self, tracker, probe) -> None:
        _, pose, poses, _, _ = tracker
        node = "/softarm/tracker_node"
        port, rate, short = _set_params(
            probe, node, port="/dev/null", measurement_rate=30.0, transform_translation=[0.0, 0.0]
        )
        assert not port.successful and "read-only" in port.reason
        assert not rate.successful and "read-only" in rate.reason
        assert not short.successful and "transform_translation" in short.reason and "3 values" in short.reason
        assert _get_params(probe, node, "port", "transform_translation")[1] == list(TRANSLATION)
        (frame,) = _set_params(probe, node, frame_id="tracker_test_frame")
        assert frame.successful, frame.reason
        try:
            wait_for(lambda: poses.last().header.frame_id == "tracker_test_frame", 3, "poses in the new frame")
            assert _matches(poses.last(), pose)  # the transform is unchanged
        finally:
            assert _set_params(probe, node, frame_id="softarm_base")[0].successful

    def test_tracker_poll_mode(self, probe) -> None:
        pose = SettablePose()
        with TrakstarEmulator(pose) as emu:
            poses = probe.subscribe(PoseStamped, "/poll/tracker/pose")
            node = NodeProcess(
                "tracker_node",
                {
                    "port": emu.link_path,
                    "mode": "poll",
                    "measurement_rate": 30.0,
                    "range_inches": 72,
                },
                ros_args=(
                    "-r",
                    "__ns:=/poll",
                ),  # keep apart from the module's streaming node
            )
            try:
                wait_for(
                    lambda: poses.count() > 5 or not node.alive(),
                    STARTUP,
                    "first polled poses",
                )
                assert node.alive(), node.output()
                assert not emu.streaming and emu.range_inches == 72
                items, rate = _observed_rate(poses, 1.5, "polled poses")
                print(f"polled poses: {rate:.1f} per s (30 Hz commanded)")
                assert emu.commands.count(bytes((tp.CMD_POINT,))) >= len(items)
                m = poses.last()  # no static transform given: tracker axes = base axes
                p = [m.pose.position.x, m.pose.position.y, m.pose.position.z]
                assert np.allclose(p, pose.pose[0], atol=2 * POS_TOL)
            finally:
                node.close()

    @pytest.mark.parametrize(
        ("params", "needle"),
        [
            ({"measurement_rate": 1000.0}, "measurement_rate"),
            ({"hemisphere": "sideways"}, "hemisphere"),
        ],
    )
    def test_tracker_bad_parameters_clear_error(self, params: dict, needle: str) -> None:
        node = NodeProcess("tracker_node", {"port": "/nonexistent/tty", **params})
        try:
            wait_for(lambda: not node.alive(), STARTUP, "node to refuse to start")
            assert node.proc.returncode == 2
            assert needle in node.output() and "bad parameters" in node.output()
        finally:
            node.close()


# ==================================================================== motors

TMAP = TendonMap()  # the node's defaults: 4096 ticks/rev, 10 mm spool, limits 0..0.04 m
START_M = np.array([0.01, 0.02, 0.005])
MAX_SPEED = 0.1  # m/s
RATE = 50.0  # Hz
STEP_TICKS = MAX_SPEED / RATE / TMAP.metres_per_tick


class CommandStream:
    """Publishes cpg/command at 50 Hz from the probe while a command is set."""

    def __init__(self, probe: RosProbe) -> None:
        self.node = probe.node
        self.pub = self.node.create_publisher(JointState, "/softarm/cpg/command", 10)
        self.x: list[float] | None = None
        self.timer = self.node.create_timer(0.02, self._tick)

    def _tick(self) -> None:
        if self.x is not None:
            self.publish(self.x)

    def publish(self, x: list[float], names: list[str] | None = None) -> None:
        msg = JointState()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.name = names if names is not None else ["tendon_1", "tendon_2", "tendon_3"]
        msg.position = [float(v) for v in x]
        msg.velocity = [0.0] * len(x)
        self.pub.publish(msg)


@pytest.fixture(scope="class")
def motors(probe):
    emu = DynamixelEmulator(initial_positions=TMAP.to_ticks(START_M).tolist(), lag_tau=0.02).start()
    states = probe.subscribe(JointState, "/softarm/joint_states")
    diags = probe.subscribe(DiagnosticArray, "/diagnostics")
    cmd = CommandStream(probe)
    node = NodeProcess(
        "motor_node",
        {
            "port": emu.link_path,
            "command_timeout": 0.3,
            "max_speed": MAX_SPEED,
            "control_rate": RATE,
            "reconnect_min_delay": 0.2,
            "reconnect_max_delay": 0.5,
            "max_consecutive_errors": 2,
            # The emulator answers from a Python thread of this (busy) test process: allow for
            # scheduling delays beyond a real USB adapter's 16 ms latency timer.
            "latency_timer": 40.0,
            "diagnostic_period": 0.25,
        },
    )
    try:
        wait_for(
            lambda: states.count() > 5 or not node.alive(),
            STARTUP,
            "first joint_states",
        )
        assert node.alive(), node.output()
        yield emu, states, diags, cmd, node
    finally:
        cmd.x = None
        node.close()
        emu.stop()


def _positions(msg: JointState) -> np.ndarray:
    return np.array(msg.position)


def _goals_at(emu: DynamixelEmulator, x) -> bool:
    return bool(np.all(np.abs(emu.goal_positions() - TMAP.to_ticks(TMAP.clamp(x))) <= 1))


def _max_goal_step(emu: DynamixelEmulator, since: float) -> float:
    writes = [g for t, g in emu.goal_writes if t >= since]
    return float(np.max(np.abs(np.diff(np.array(writes), axis=0)))) if len(writes) > 1 else 0.0


def _motor_diag(diags, pred=lambda s: True, timeout: float = 5.0, what: str = "motor diagnostics"):
    return wait_for(
        lambda: (s := diag_status(diags, MOTOR_DIAG, since=time.monotonic() - 0.3)) and pred(s) and s,
        timeout,
        what,
    )


class TestMotorNode:
    """One emulator + motor_node process for the class; the last test stops the node."""

    def test_motor_starts_from_present_without_jump(self, motors) -> None:
        emu, states, _, _, _ = motors
        first_goal = emu.goal_writes[0][1]
        assert np.all(np.abs(np.array(first_goal) - TMAP.to_ticks(START_M)) <= 1)  # goal = present
        assert emu.torque_enabled() == [True] * 3
        assert all(emu.read_table(i, dp.ADDR_OPERATING_MODE, 1) == b"\x04" for i in (1, 2, 3))
        msg = states.messages()[0]
        assert list(msg.name) == ["tendon_1", "tendon_2", "tendon_3"]
        assert np.allclose(_positions(msg), START_M, atol=TMAP.metres_per_tick)

    def test_motor_joint_states_rate(self, motors) -> None:
        _, states, _, _, _ = motors
        items, rate = _observed_rate(states, 1.5, "joint_states")
        # The control period shows in the stamps' typical spacing; how many arrive per wall second
        # on a loaded machine is a benchmark figure (a timer starved at load 10 ran at 35 Hz).
        stamps = np.array([stamp_to_seconds(m.header.stamp) for _, m in items])
        assert np.median(np.diff(stamps)) == pytest.approx(1 / 50.0, rel=0.25), (rate, np.diff(stamps))

    def test_motor_follows_commands_rate_limited(self, motors) -> None:
        emu, states, diags, cmd, _ = motors
        target = [0.03, 0.001, 0.025]
        t0 = time.monotonic()
        cmd.x = target
        wait_for(lambda: _goals_at(emu, target), 5, "goals at the command")
        # Ramp, no jump: with every write within a step, the 19 mm move took >= 19 mm / step writes
        # (its time counted in control steps, not wall seconds).
        assert _max_goal_step(emu, t0) <= STEP_TICKS + 1
        wait_for(
            lambda: np.allclose(_positions(states.last()), target, atol=2e-5),
            3,
            "joint_states at the command",
        )
        _motor_diag(diags, lambda s: "following" in s.message, what="'following commands'")

    def test_motor_clamps_to_limits(self, motors) -> None:
        emu, _, _, cmd, _ = motors
        cmd.x = [0.5, -0.1, 0.02]
        wait_for(
            lambda: _goals_at(emu, [0.04, 0.0, 0.02]),
            5,
            "goals clamped to [0.04, 0, 0.02]",
        )

    def test_motor_rejects_nan_and_bad_messages(self, motors) -> None:
        emu, _, diags, cmd, node = motors
        cmd.x = [0.02, 0.02, 0.02]
        wait_for(lambda: _goals_at(emu, cmd.x), 5, "goals at 0.02")
        before = int(diag_values(_motor_diag(diags))["commands_rejected"])
        cmd.publish([math.nan, 0.0, 0.0])
        cmd.publish([0.0, math.inf, 0.0])
        cmd.publish([0.01, 0.01], names=["tendon_1", "tendon_2"])
        _motor_diag(
            diags,
            lambda s: int(diag_values(s)["commands_rejected"]) >= before + 3,
            what="rejections counted",
        )
        assert node.alive() and _goals_at(emu, cmd.x)

    def test_motor_watchdog_holds_present_then_ramps_again(self, motors) -> None:
        emu, _, diags, cmd, _ = motors
        cmd.x = [0.0, 0.0, 0.0]
        wait_for(lambda: _goals_at(emu, cmd.x), 5, "goals at 0")
        cmd.x = [
            0.0,
            0.04,
            0.0,
        ]  # 40 mm: 0.4 s at max_speed, longer than command_timeout (0.3 s)
        wait_for(
            lambda: emu.goal_positions()[1] > TMAP.to_ticks([0, 0.002, 0])[1],
            3,
            "ramp started",
        )
        cmd.x = None  # commands stop mid-ramp
        _motor_diag(diags, lambda s: diag_values(s)["holding"] == "True", what="holding")
        held = emu.goal_positions()
        t0 = time.monotonic()
        wait_for(lambda: time.monotonic() - t0 > 0.5, 1, "0.5 s of holding")
        assert np.array_equal(emu.goal_positions(), held)  # holds, does not finish the ramp
        assert not _goals_at(emu, [0.0, 0.04, 0.0])
        assert np.all(np.abs(emu.present_positions() - held) <= 2)  # held where it was
        t1 = time.monotonic()
        cmd.x = [0.0, 0.04, 0.0]
        wait_for(lambda: _goals_at(emu, cmd.x), 5, "goals at the command after the hold")
        assert _max_goal_step(emu, t1) <= STEP_TICKS + 1

    def test_motor_torque_service(self, motors, probe) -> None:
        emu, _, _, cmd, _ = motors
        cmd.x = None
        res = probe.call(SetBool, "/softarm/motor/enable_torque", SetBool.Request(data=False))
        assert res.success, res.message
        assert emu.torque_enabled() == [False] * 3
        moved = int(TMAP.to_ticks([0.035, 0, 0])[0])
        emu.set_present(1, moved)  # somebody turns motor 1 by hand while torque is off
        res = probe.call(SetBool, "/softarm/motor/enable_torque", SetBool.Request(data=True))
        assert res.success, res.message
        assert emu.torque_enabled() == [True] * 3
        assert abs(emu.goal_positions()[0] - moved) <= 1  # torque on where it is: no jump back

    def test_motor_hardware_error_diagnosed_and_cleared(self, motors, probe) -> None:
        emu, _, diags, _, node = motors
        emu.set_hardware_error(2, 0x04)  # overheating: the servo drops torque
        try:
            status = _motor_diag(
                diags,
                lambda s: "2: 4" in diag_values(s)["hardware_errors"],
                what="hardware error status read",
            )
            assert _level(status) == 2
            assert node.alive()
        finally:
            emu.set_hardware_error(2, 0)
        res = probe.call(SetBool, "/softarm/motor/enable_torque", SetBool.Request(data=True))
        assert res.success, res.message
        _motor_diag(diags, lambda s: _level(s) == 0, what="healthy after clearing")

    def test_motor_error_byte_garbage_and_bad_crc_recover(self, motors) -> None:
        emu, states, diags, _, node = motors

        def counter(key: str) -> int:
            return int(diag_values(_motor_diag(diags))[key])

        errors = counter("comm_errors")
        emu.inject_error(1, dp.ERR_RESULT_FAIL)  # error byte in the next status packet
        _motor_diag(
            diags,
            lambda s: int(diag_values(s)["comm_errors"]) > errors,
            what="error byte counted",
        )
        retried = counter("retried_transactions")
        emu.corrupt_next_crc()  # a corrupt reply is retried
        _motor_diag(
            diags,
            lambda s: int(diag_values(s)["retried_transactions"]) > retried,
            what="retry counted",
        )
        emu.inject(b"\xff\xff\xfd\x00\x01\x99\x99garbage")
        n = states.count()
        wait_for(lambda: states.count() > n + 20, 5, "joint_states after bus faults")
        assert node.alive() and emu.torque_enabled() == [True] * 3

    @pytest.mark.parametrize("fault", ["silent", "unplug"])
    def test_motor_lost_bus_reconnects(self, motors, fault: str) -> None:
        emu, states, diags, cmd, node = motors
        reconnects = int(diag_values(_motor_diag(diags))["reconnects"])
        if fault == "silent":
            emu.silent = True
        else:
            emu.unplug()
        try:
            _motor_diag(
                diags,
                lambda s: _level(s) == 2 and "disconnected" in s.message,
                what="lost bus diagnosed",
            )
            time.sleep(0.5)  # a few failed reconnect attempts
            assert node.alive()
        finally:
            emu.silent = False
            emu.replug()
        n = states.count()
        wait_for(lambda: states.count() > n + 20, 8, "joint_states after reconnect")
        status = _motor_diag(diags, lambda s: _level(s) == 0, what="healthy after reconnect")
        assert int(diag_values(status)["reconnects"]) > reconnects
        assert emu.torque_enabled() == [True] * 3
        cmd.x = [0.01, 0.01, 0.01]
        wait_for(lambda: _goals_at(emu, cmd.x), 5, "following commands after reconnect")
        cmd.x = None

    def test_motor_read_only_and_invalid_parameters_refused(self, motors, probe) -> None:
        emu = motors[0]
        name = "/softarm/motor_node"
        results = _set_params(
            probe,
            name,
            port="/dev/null",
            control_rate=10.0,
            max_position=[0.01, 0.01],
            min_position=[0.05, 0.05, 0.05],
            max_speed=100.0,
        )
        reasons = [r.reason for r in results]
        assert not any(r.successful for r in results), reasons
        assert "read-only" in reasons[0] and "read-only" in reasons[1]
        assert "max_position" in reasons[2] and "3 values" in reasons[2]
        assert "min_position must not exceed max_position" in reasons[3]
        assert _get_params(probe, name, "port", "control_rate", "max_position", "min_position", "max_speed") == [
            emu.link_path,
            RATE,
            list(TMAP.max_position),
            list(TMAP.min_position),
            MAX_SPEED,
        ]

    def test_motor_max_speed_set_at_runtime_is_applied(self, motors, probe) -> None:
        emu, _, _, cmd, _ = motors
        cmd.x = [0.01, 0.01, 0.01]
        wait_for(lambda: _goals_at(emu, cmd.x), 5, "goals at 0.01")
        slow = MAX_SPEED / 5
        (res,) = _set_params(probe, "/softarm/motor_node", max_speed=slow)
        assert res.successful, res.reason
        try:
            t0 = time.monotonic()
            cmd.x = [0.02, 0.01, 0.01]  # 10 mm: 25 control cycles at the new speed, 5 at the old
            wait_for(lambda: _goals_at(emu, cmd.x), 5, "goals at the command at the new speed")
            assert _max_goal_step(emu, t0) <= STEP_TICKS / 5 + 1
            ramp = {g[0] for t, g in emu.goal_writes if t >= t0}
            assert len(ramp) >= round(0.01 / (slow / RATE))  # every step of the ramp was written
        finally:
            # An integer means a double (accept_integers_for_doubles): 1 m/s, then back.
            assert _set_params(probe, "/softarm/motor_node", max_speed=1)[0].successful
            assert _get_params(probe, "/softarm/motor_node", "max_speed") == [1.0]
            assert _set_params(probe, "/softarm/motor_node", max_speed=MAX_SPEED)[0].successful

    def test_motor_limits_set_at_runtime_are_applied(self, motors, probe) -> None:
        emu, _, _, cmd, _ = motors
        name = "/softarm/motor_node"
        (res,) = _set_params(probe, name, max_position=[0.02, 0.02, 0.02])
        assert res.successful, res.reason
        try:
            cmd.x = [0.03, 0.01, 0.03]
            clamped = [0.02, 0.01, 0.02]
            wait_for(lambda: _goals_at(emu, clamped), 5, "goals at the new limits")
            t1 = time.monotonic()
            wait_for(lambda: sum(t >= t1 for t, _ in emu.goal_writes) > 10, 5, "ten more control cycles")
            assert _goals_at(emu, clamped)  # stays at the limit, not on its way to 0.03
        finally:
            assert _set_params(probe, name, max_position=list(TMAP.max_position))[0].successful
        wait_for(lambda: _goals_at(emu, cmd.x), 5, "goals at the command with the limits restored")

    @pytest.mark.parametrize(
        ("params", "needle"),
        [
            ({"ids": [1, 2]}, "ids"),
            ({"spool_radius": -0.01}, "spool_radius"),
            ({"max_position": [0.1]}, "max_position"),
        ],
    )
    def test_motor_bad_parameters_clear_error(self, params: dict, needle: str) -> None:
        node = NodeProcess("motor_node", {"port": "/nonexistent/tty", **params})
        try:
            wait_for(lambda: not node.alive(), STARTUP, "node to refuse to start")
            assert node.proc.returncode == 2, node.output()
            assert needle in node.output() and "bad parameters" in node.output()
        finally:
            node.close()

    def test_motor_torque_off_and_port_closed_on_shutdown(self, motors) -> None:
        # Last motor test: it stops the module's node.
        emu, _, _, _, node = motors
        assert emu.torque_enabled() == [True] * 3
        assert node.stop() == 0
        out = node.output()
        assert emu.torque_enabled() == [False] * 3, out
        assert "torque off" in out and "closed" in out
