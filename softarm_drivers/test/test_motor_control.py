"""The motors' control loop without ROS: a fake bus, a list for joint_states, a recording logger."""

from __future__ import annotations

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
        self.goals: list[np.ndarray] = []
        self.closed = 0

    def open(self) -> None:
        if self.fail_open:
            raise MotorError("no such port", port_lost=True)

    def close(self) -> None:
        self.closed += 1

    def set_torque(self, enabled: bool) -> None:
        self.torque = enabled

    def read_positions(self) -> np.ndarray:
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


def controller(**changes: Any) -> tuple[MotorController, FakeBus, list, Log]:
    bus, published, log = FakeBus(), [], Log()
    c = MotorController(settings(**changes), MAP, bus, log, lambda x, v: published.append((x, v)))
    return c, bus, published, log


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
