"""The motors' control loop without ROS: a fake bus, a list for joint_states, a recording logger."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest

from softarm_drivers.motor_backend import MotorBackend, MotorError
from softarm_drivers.motor_control import Level, MotorController, MotorSettings
from softarm_drivers.tendon_map import TendonMap

pytestmark = pytest.mark.unit

MAP = TendonMap.default(3)


class FakeBus(MotorBackend):
    """Servos that reach their goal at once; ``fail_open`` makes the port unavailable."""

    def __init__(self) -> None:
        self.ids = [1, 2, 3]
        self.alerts: dict[int, int] = {}
        self.ticks = np.zeros(3, dtype=np.int64)
        self.torque = False
        self.fail_open = False
        self.bus_down = False  # the port opens but every transaction fails (servos do not answer)
        self.opens = 0
        self.goals: list[np.ndarray] = []
        self.closed = 0

    def open(self) -> None:
        if self.fail_open:
            raise MotorError("no such port", port_lost=True)
        self.opens += 1
        if self.bus_down:
            raise MotorError("ping: ID 1 access error")

    def close(self) -> None:
        self.closed += 1

    def set_torque(self, enabled: bool) -> None:
        self.torque = enabled

    def read_positions(self) -> np.ndarray:
        if self.bus_down:
            raise MotorError("sync read: access error")
        return self.ticks.copy()

    def write_goals(self, ticks: Sequence[int] | np.ndarray) -> None:
        self.goals.append(np.asarray(ticks))
        self.ticks = np.asarray(ticks, dtype=np.int64)

    def read_hardware_errors(self) -> dict[int, int]:
        return dict(self.alerts)

    @property
    def position_range(self) -> tuple[int, int]:
        return (-(2**31), 2**31 - 1)


class Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def info(self, message: str, **kwargs: Any) -> None:
        self.lines.append(("info", message))

    def warning(self, message: str, **kwargs: Any) -> None:
        self.lines.append(("warning", message))

    def error(self, message: str, **kwargs: Any) -> None:
        self.lines.append(("error", message))


def settings(**changes: Any) -> MotorSettings:
    values: dict[str, Any] = dict(
        port="/dev/fake",
        control_rate_hz=50.0,
        max_speed=0.25,
        command_timeout_s=0.5,
        enable_torque_on_start=True,
        max_consecutive_errors=3,
        reconnect_min_delay_s=0.5,
        reconnect_max_delay_s=5.0,
        bus_watchdog_ms=0,
    )
    values.update(changes)
    return MotorSettings(**values)


class Clock:
    """Simulated time: the controller sees only what the test advances."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def controller(clock: Clock | None = None, **changes: Any) -> tuple[MotorController, FakeBus, list, Log]:
    bus, published, log = FakeBus(), [], Log()
    c = MotorController(
        settings(**changes), MAP, bus, log, lambda x, v: published.append((x, v)), clock or time.monotonic
    )
    return c, bus, published, log


def run_for(c: MotorController, clock: Clock, seconds: float, until: Any = None) -> float:
    """Control cycles at 50 Hz of simulated time; the simulated time taken until ``until()``
    held (or ``seconds``, if it never did)."""
    start, cycles = clock.now, round(seconds * 50)
    for i in range(cycles):
        clock.now = start + i / 50
        c.control()
        if until is not None and until():
            return clock.now - start
    clock.now = start + cycles / 50
    return seconds


def test_settings_refuse_what_does_not_fit_together() -> None:
    with pytest.raises(ValueError, match="reconnect_min_delay must not exceed"):
        settings(reconnect_min_delay_s=6.0)
    with pytest.raises(ValueError, match="shorter than 3 control periods"):
        settings(bus_watchdog_ms=40)
    assert settings(bus_watchdog_ms=90).watchdog_units == 5  # 20 ms steps, rounded up
    assert settings(control_rate_hz=50.0).watchdog_every == 12


def test_the_goal_ramps_to_a_command_at_max_speed_then_holds_when_commands_stop() -> None:
    c, bus, published, log = controller()
    c.control()  # connects, torque on, goal = present
    assert bus.torque and c.status()[:2] == (Level.OK, "holding (no recent command)")
    c.command(np.array([0.02, 0.0, 0.0]))
    step = 0.25 / 50.0  # max_speed x control period
    c.control()
    assert MAP.to_metres(bus.goals[-1])[0] == pytest.approx(step, abs=MAP.metres_per_tick)
    c.control()
    assert len(published) == 2  # joint_states once per cycle after the connect
    assert c.status()[1] == "following commands"
    c.command_timeout = 0.0  # live: the command is stale at once
    c.control()
    assert ("warning", "no command for 0 s: holding present position") in [(k, m.split(" [")[0]) for k, m in log.lines]
    assert c.status()[1] == "holding (no recent command)"


def test_commands_are_clamped_to_the_limits() -> None:
    c, bus, _, _ = controller(max_speed=10.0)
    c.control()
    c.command(np.array([0.5, -0.1, 0.01]))
    c.control()
    np.testing.assert_allclose(MAP.to_metres(bus.goals[-1]), [0.04, 0.0, 0.01], atol=MAP.metres_per_tick)
    assert c.status()[2]["commands_clamped"] == 1


def test_offline_torque_requests_wait_for_the_connection_and_shutdown_turns_torque_off() -> None:
    c, bus, _, _ = controller(enable_torque_on_start=False)
    bus.fail_open = True
    c.control()
    level, message, values = c.status()
    assert level == Level.ERROR and message == "disconnected: no such port" and not values["connected"]
    ok, text = c.set_torque(True)
    assert not ok and text == "not connected to /dev/fake; torque will be on once connected"
    bus.fail_open = False
    c._next_connect = 0.0  # skip the back-off
    c.control()
    assert bus.torque and c.set_torque(False) == (True, "torque disabled") and not bus.torque
    c.set_torque(True)
    c.shutdown()
    assert not bus.torque and bus.closed >= 1 and not c.status()[2]["connected"]


def test_the_link_returns_within_2_s_after_each_of_five_bursts_of_bus_errors() -> None:
    clock = Clock()
    c, bus, published, _ = controller(clock)
    run_for(c, clock, 1.0)
    assert c.status()[2]["connected"]
    for burst in range(5):
        bus.bus_down = True  # long enough for an unbounded back-off to reach reconnect_max_delay
        run_for(c, clock, 20.0)
        assert not c.status()[2]["connected"]
        bus.bus_down = False  # the bus answers again
        before = len(published)
        back = run_for(c, clock, 10.0, until=lambda n=before: c.status()[2]["connected"] and len(published) > n)
        assert back <= 2.0 + 1 / 50, f"burst {burst + 1}: link back after {back:.2f} s"
        run_for(c, clock, 1.0)
        assert c.status()[:2] == (Level.OK, "holding (no recent command)") and bus.torque
    assert c.status()[2]["reconnects"] == 5


def test_the_bus_is_probed_at_least_every_2_s_and_a_missing_port_backs_off_to_the_maximum() -> None:
    clock = Clock()
    c, bus, _, _ = controller(clock)
    run_for(c, clock, 1.0)
    bus.bus_down = True
    opens = bus.opens
    run_for(c, clock, 30.0)
    # 0.5, 1, 2 s, then every 2 s: within 30 s at least 14 probes of the bus
    assert bus.opens - opens >= 14
    bus.bus_down, bus.fail_open = False, True  # now the device itself is gone
    log_start = len(c._log.lines)  # type: ignore[attr-defined]
    run_for(c, clock, 60.0)
    waits = [
        float(m.rsplit("retrying in ", 1)[1].split(" ")[0])
        for k, m in c._log.lines[log_start:]  # type: ignore[attr-defined]
        if "retrying in" in m
    ]
    assert waits[:3] == [2.0, 4.0, 5.0] and set(waits[2:]) == {5.0}  # grows to reconnect_max_delay
    bus.fail_open = False
    run_for(c, clock, 6.0, until=lambda: c.status()[2]["connected"])
    assert c.status()[2]["connected"]
    assert c._delay == 0.5  # the back-off starts over once connected
