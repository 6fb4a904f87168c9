"""The Dynamixel bus watchdog (X-series address 98): emulated, configured by motor_node, and what
stops the motors when motor_node dies without cleaning up (kill -9).

Part 1 is pure (emulator + SDK backend on a pty); part 2 runs motor_node in its own process.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from drivers_support import NodeProcess, RosProbe, wait_for
from softarm_drivers import dynamixel_protocol as dp
from softarm_drivers.emulators.dynamixel_emulator import DynamixelEmulator
from softarm_drivers.motor_backend import DynamixelBackend, MotorError
from softarm_drivers.tendon_map import TendonMap

pytestmark = pytest.mark.drivers

IDS = (1, 2, 3)
STARTUP = 20.0  # s: rclpy start-up on a loaded 2-core machine


@pytest.fixture
def bus():
    emu = DynamixelEmulator(IDS, initial_positions=[100, 200, 300]).start()
    backend = DynamixelBackend(emu.link_path, 57600, IDS, operating_mode=4, latency_timer_ms=40.0)
    backend.open()
    try:
        yield emu, backend
    finally:
        backend.close()
        emu.stop()


def test_emulated_watchdog_stops_a_quiet_servo_and_locks_its_goal(bus) -> None:
    emu, backend = bus
    backend.set_torque(True)
    backend.set_bus_watchdog(5)  # 100 ms
    assert backend.read_bus_watchdog() == {1: 5, 2: 5, 3: 5}
    backend.write_goals([1000, 1000, 1000])
    wait_for(lambda: np.all(emu.present_positions() == 1000), 2.0, "servos at the goal")
    # The bus goes quiet: every servo trips, reads -1 and stops where it is.
    wait_for(lambda: emu.bus_watchdog() == [dp.BUS_WATCHDOG_TRIPPED] * 3, 2.0, "watchdog trip")
    assert emu.watchdog_trips() == [1, 1, 1]
    assert backend.read_bus_watchdog() == {1: -1, 2: -1, 3: -1}
    # Goal values are read-only now (sync write: no status packet, silently refused) ...
    backend.write_goals([2000, 2000, 2000])
    time.sleep(0.05)
    assert emu.goal_positions().tolist() == [1000] * 3 and emu.present_positions().tolist() == [1000] * 3
    # ... a single write says Data Range Error, and only 0 clears the trip.
    with pytest.raises(MotorError, match="error byte 0x04"):
        backend._txrx("goal", 1, backend._ph.write4ByteTxRx, backend._port, 1, dp.ADDR_GOAL_POSITION, 2000)
    with pytest.raises(MotorError, match="error byte 0x04"):
        backend.set_bus_watchdog(5)
    backend.set_bus_watchdog(0)
    assert backend.read_bus_watchdog() == {1: 0, 2: 0, 3: 0}
    backend.write_goals([2000, 2000, 2000])
    wait_for(lambda: np.all(emu.present_positions() == 2000), 2.0, "following again after the clear")


def test_emulated_watchdog_watches_only_with_torque_on(bus) -> None:
    emu, backend = bus
    backend.set_bus_watchdog(3)  # torque off (open() leaves it off)
    time.sleep(0.3)  # 5x the window without a packet
    assert emu.bus_watchdog() == [3, 3, 3]
    with pytest.raises(ValueError):
        backend.set_bus_watchdog(128)
    # Out of range on the wire (the SDK writes any byte): a negative window is a Data Range Error.
    with pytest.raises(MotorError, match="error byte 0x04"):
        backend._txrx("wd", 1, backend._ph.write1ByteTxRx, backend._port, 1, dp.ADDR_BUS_WATCHDOG, 200)


def test_open_clears_a_trip_left_by_a_dead_driver() -> None:
    with DynamixelEmulator(IDS) as emu:
        first = DynamixelBackend(emu.link_path, 57600, IDS, latency_timer_ms=40.0)
        first.open()
        first.set_torque(True)
        first.set_bus_watchdog(3)
        first.close()  # dies without disarming
        wait_for(lambda: emu.bus_watchdog() == [-1] * 3, 2.0, "watchdog trip")
        second = DynamixelBackend(emu.link_path, 57600, IDS, latency_timer_ms=40.0)
        second.open()
        try:
            assert emu.bus_watchdog() == [0, 0, 0] and emu.torque_enabled() == [False] * 3
        finally:
            second.close()


# ------------------------------------------------------------------ motor_node, kill -9

TMAP = TendonMap()  # motor_node's defaults
FAR_M = [0.035, 0.03, 0.025]


def test_motor_node_killed_with_sigkill_leaves_the_motors_stopped() -> None:
    pytest.importorskip("sensor_msgs.msg")  # needs the ROS environment
    from sensor_msgs.msg import JointState

    emu = DynamixelEmulator(IDS, initial_positions=TMAP.to_ticks([0.005, 0.005, 0.005]).tolist(), lag_tau=0.02).start()
    probe = RosProbe("watchdog_test_probe")
    node = NodeProcess(
        "motor_node",
        {
            "port": emu.link_path,
            "max_speed": 0.01,
            "control_rate": 50.0,
            "bus_watchdog_ms": 100,
            "latency_timer": 40.0,
            "command_timeout": 5.0,
        },
    )
    pub = probe.node.create_publisher(JointState, "/softarm/cpg/command", 10)

    def command() -> None:
        msg = JointState(name=["tendon_1", "tendon_2", "tendon_3"], position=FAR_M)
        pub.publish(msg)

    timer = probe.node.create_timer(0.02, command)
    try:
        wait_for(lambda: emu.bus_watchdog() == [5, 5, 5] or not node.alive(), STARTUP, "watchdog armed (100 ms)")
        assert node.alive(), node.output()
        assert "bus watchdog 100 ms" in node.output()
        start = emu.present_positions()
        # Following: 10 mm/s toward FAR_M, i.e. still moving when the node dies.
        wait_for(lambda: np.all(np.abs(emu.present_positions() - start) > 50), 10.0, "motors following")
        node.proc.kill()
        node.proc.wait(5.0)
        killed = time.monotonic()
        wait_for(
            lambda: emu.bus_watchdog() == [dp.BUS_WATCHDOG_TRIPPED] * 3,
            2.0,
            "the watchdog to stop the motors after kill -9",
        )
        tripped_after = time.monotonic() - killed
        stopped = emu.present_positions()
        time.sleep(0.3)  # lag 20 ms: a servo still following would move well over a tick here
        assert np.abs(emu.present_positions() - stopped).max() <= 1.0, "motors still moving"
        assert np.all(np.abs(TMAP.to_ticks(FAR_M) - stopped) > 50), "stopped short of the command"
        assert tripped_after < 2.0
    finally:
        probe.node.destroy_timer(timer)
        node.close()
        probe.close()
        emu.stop()


def test_motor_node_disarms_the_watchdog_on_clean_shutdown() -> None:
    pytest.importorskip("sensor_msgs.msg")
    with DynamixelEmulator(IDS) as emu:
        node = NodeProcess("motor_node", {"port": emu.link_path, "bus_watchdog_ms": 90, "latency_timer": 40.0})
        try:
            # 90 ms rounds up to 5 units of 20 ms.
            wait_for(lambda: emu.bus_watchdog() == [5, 5, 5] or not node.alive(), STARTUP, "watchdog armed")
            assert node.stop() == 0, node.output()
            assert emu.bus_watchdog() == [0, 0, 0] and emu.torque_enabled() == [False] * 3, node.output()
            assert emu.watchdog_trips() == [0, 0, 0]
            assert "bus watchdog off" in node.output()
        finally:
            node.close()


def test_motor_node_refuses_a_watchdog_shorter_than_three_control_periods() -> None:
    pytest.importorskip("sensor_msgs.msg")
    node = NodeProcess("motor_node", {"port": "/nonexistent/tty", "bus_watchdog_ms": 40, "control_rate": 50.0})
    try:
        wait_for(lambda: not node.alive(), STARTUP, "node to refuse to start")
        assert node.proc.returncode == 2, node.output()
        assert "bus_watchdog_ms" in node.output() and "bad parameters" in node.output()
    finally:
        node.close()
