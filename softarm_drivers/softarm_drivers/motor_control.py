"""The tendon motors' control loop without ROS: connect, follow the commands, hold, recover.

:class:`MotorController` owns the bus (a :class:`~softarm_drivers.motor_backend.MotorBackend`)
and is driven by motor_node: :meth:`~MotorController.control` once per control period,
:meth:`~MotorController.command` per accepted cpg/command, :meth:`~MotorController.set_torque`
from the torque service, :meth:`~MotorController.status` for /diagnostics. It logs through the
node's logger and hands each measured position to ``publish`` (joint_states).

Safety: goals are clamped to the limits; the goal starts at the present position and moves
toward the commands at most ``max_speed`` (no jump at start, after a hold, or after a
reconnect); when commands stop for ``command_timeout`` the motors hold the present position of
that moment; torque goes off and the port closes on shutdown. The servos' bus watchdog
(``bus_watchdog_ms``) stops the motors by itself when the bus goes quiet for that long, e.g.
after ``kill -9`` of the node; the controller checks for a trip a few times a second, re-arms and
restarts from the present position, and disarms the watchdog on a clean shutdown.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Protocol

import numpy as np

from softarm_drivers import dynamixel_protocol as dp
from softarm_drivers import tendon_map as tm
from softarm_drivers.motor_backend import MotorBackend, MotorError

WATCHDOG_CHECKS_PER_S = 4  # how often a trip of the bus watchdog is looked for
MIN_WATCHDOG_PERIODS = 3  # a window shorter than a few bus cycles would trip on ordinary executor jitter
SHUTDOWN_TORQUE_ATTEMPTS = 3
# Longest wait between two probes of a bus that does not answer while its port opens: a link
# whose servos answer again comes back within this, whatever reconnect_max_delay is.
BUS_PROBE_MAX_DELAY_S = 2.0


class Level(IntEnum):
    """diagnostic_msgs/DiagnosticStatus levels."""

    OK = 0
    WARN = 1
    ERROR = 2


class Log(Protocol):
    """What the controller logs through (an rclpy logger: ``throttle_duration_sec`` and friends)."""

    def info(self, message: str, **kwargs: Any) -> Any: ...
    def warning(self, message: str, **kwargs: Any) -> Any: ...
    def error(self, message: str, **kwargs: Any) -> Any: ...


@dataclass(frozen=True)
class MotorSettings:
    """The start-up settings of the loop (motor_node's read-only parameters); ValueError when
    they do not fit together."""

    port: str
    control_rate_hz: float
    max_speed: float
    command_timeout_s: float
    enable_torque_on_start: bool
    max_consecutive_errors: int
    reconnect_min_delay_s: float
    reconnect_max_delay_s: float
    bus_watchdog_ms: int

    def __post_init__(self) -> None:
        if self.reconnect_min_delay_s > self.reconnect_max_delay_s:
            raise ValueError("reconnect_min_delay must not exceed reconnect_max_delay")
        shortest = MIN_WATCHDOG_PERIODS * 1000.0 / self.control_rate_hz
        if 0 < self.bus_watchdog_ms < shortest:
            raise ValueError(
                f"bus_watchdog_ms {self.bus_watchdog_ms} is shorter than {MIN_WATCHDOG_PERIODS} control periods "
                f"({shortest:g} ms at control_rate {self.control_rate_hz:g} Hz); use 0 to turn it off"
            )

    @property
    def period_s(self) -> float:
        return 1.0 / self.control_rate_hz

    @property
    def watchdog_units(self) -> int:
        """The watchdog window in the register's 20 ms steps, rounded up (0: off)."""
        return -(-self.bus_watchdog_ms // dp.BUS_WATCHDOG_UNIT_MS)

    @property
    def watchdog_every(self) -> int:
        """Control cycles between two looks at the watchdog."""
        return max(1, round(self.control_rate_hz / WATCHDOG_CHECKS_PER_S))


class MotorController:
    def __init__(
        self,
        settings: MotorSettings,
        tendon_map: tm.TendonMap,
        backend: MotorBackend,
        log: Log,
        publish: Callable[[np.ndarray, np.ndarray | None], None],
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.settings = settings
        self.tendon_map = tendon_map  # live: motor_node replaces it when the limits change
        self.max_speed = settings.max_speed  # live
        self.command_timeout = settings.command_timeout_s  # live
        self._backend = backend
        self._log = log
        self._publish = publish
        self._clock = clock
        self._port = settings.port
        self._dt = settings.period_s
        self._watchdog_units = settings.watchdog_units

        self._connected = False
        self._torque = False
        self._want_torque = settings.enable_torque_on_start
        self._next_connect = 0.0
        self._delay = settings.reconnect_min_delay_s
        self._errors_in_row = 0
        self._comm_errors = 0
        self._reconnects = 0
        self._connects = 0
        self._last_error = ""
        self._last_error_time = -math.inf
        self._present: np.ndarray | None = None  # metres
        self._present_time = 0.0
        self._goal: np.ndarray | None = None  # metres, the rate-limited goal last written
        self._command: np.ndarray | None = None
        self._command_time = -math.inf
        self._holding = True
        self._hold: np.ndarray | None = None
        self._received = 0
        self._rejected = 0
        self._clamped = 0
        self._alerts: dict[int, int] = {}
        self._cycle = 0
        self._watchdog_trips = 0

    def watchdog_text(self) -> str:
        return f"{self._watchdog_units * dp.BUS_WATCHDOG_UNIT_MS} ms" if self._watchdog_units else "off"

    # ------------------------------------------------------------------ commands

    def command(self, x: np.ndarray) -> None:
        """An accepted command (metres, in motor order), followed from the next cycle on."""
        self._received += 1
        self._command = x
        self._command_time = self._clock()

    def reject(self) -> None:
        """A command that could not be parsed (counted for the diagnostics)."""
        self._rejected += 1

    def set_torque(self, enabled: bool) -> tuple[bool, str]:
        """The torque service: (success, message); remembered for the next connect when offline."""
        self._want_torque = enabled
        if not self._connected:
            state = "on" if enabled else "off"
            return False, f"not connected to {self._port}; torque will be {state} once connected"
        try:
            self._apply_torque(enabled)
        except MotorError as e:
            self._bus_error(e)
            return False, f"torque {'on' if enabled else 'off'} failed: {e}"
        message = f"torque {'enabled' if enabled else 'disabled'}"
        self._log.info(message)
        return True, message

    def _apply_torque(self, enabled: bool) -> None:
        if enabled:
            if self._watchdog_units:
                self._backend.set_bus_watchdog(0)  # clears a trip: goal writes are refused until then
            # The servo moves to Goal Position the moment torque comes on: make that "here".
            present = self._backend.read_positions()
            self._backend.write_goals(present)
            self._present = self.tendon_map.to_metres(present)
            self._start_from_present()
        self._backend.set_torque(enabled)
        self._torque = enabled
        if enabled and self._watchdog_units:
            # The watchdog only watches while torque is on (X-series e-Manual, Bus Watchdog 98).
            self._backend.set_bus_watchdog(self._watchdog_units)

    def _check_watchdog(self) -> None:
        """A tripped watchdog (bus quiet too long: a stalled executor, a flaky cable) stopped the
        motors and locked their goals; say so, then re-arm and follow again from where they are."""
        tripped = [i for i, value in self._backend.read_bus_watchdog().items() if value == dp.BUS_WATCHDOG_TRIPPED]
        if not tripped:
            return
        self._watchdog_trips += 1
        self._last_error = f"bus watchdog tripped on IDs {tripped}"
        self._log.error(
            f"bus watchdog tripped on IDs {tripped} (no instruction for over {self.watchdog_text()}): "
            "the motors stopped; re-arming and restarting from the present position"
        )
        self._apply_torque(True)

    def _start_from_present(self) -> None:
        """Goal := present, hold; only commands that arrive after this are followed."""
        assert self._present is not None
        self._command = None
        self._goal = self._present.copy()
        self._hold = self._present.copy()
        self._holding = True

    # ------------------------------------------------------------------ bus

    def _connect(self) -> None:
        now = self._clock()
        if now < self._next_connect:
            return
        try:
            self._log.info(f"connecting to {self._port}")
            self._backend.open()
            self._connected = True
            self._present = self.tendon_map.to_metres(self._backend.read_positions())
            self._start_from_present()
        except MotorError as e:
            self._backend.close()
            self._connected = False
            self._last_error = str(e)
            wait = self._back_off(e)
            self._log.warning(f"cannot connect ({e}); retrying in {wait:.1f} s")
            self._next_connect = now + wait
            return
        self._delay = self.settings.reconnect_min_delay_s
        self._errors_in_row = 0
        if self._connects:
            self._reconnects += 1
        self._connects += 1
        assert self._present is not None
        self._log.info(f"connected: present {np.round(self._present, 5).tolist()} m")
        if self._want_torque:
            try:
                self._apply_torque(True)
                self._log.info("torque enabled")
            except MotorError as e:
                # Stay connected (joint_states, diagnostics); enable_torque can retry later.
                self._log.error(f"could not enable torque: {e}")
                self._bus_error(e)

    def _back_off(self, e: MotorError) -> float:
        """The wait before the next connect after a failed one, doubling from reconnect_min_delay.
        A port that cannot be opened (device gone) backs off up to reconnect_max_delay; a port
        that opens but whose bus does not answer is probed at least every BUS_PROBE_MAX_DELAY_S,
        so the link returns soon after a burst of bus errors ends."""
        cap = self.settings.reconnect_max_delay_s
        if not e.port_lost:
            cap = min(cap, max(BUS_PROBE_MAX_DELAY_S, self.settings.reconnect_min_delay_s))
        wait = min(self._delay, cap)
        self._delay = min(2 * wait, cap)
        return wait

    def _bus_error(self, e: MotorError) -> None:
        self._comm_errors += 1
        self._last_error_time = self._clock()
        self._errors_in_row += 1
        self._last_error = str(e)
        self._log.warning(f"bus error: {e}", throttle_duration_sec=1.0)
        if e.port_lost or self._errors_in_row >= self.settings.max_consecutive_errors:
            self._log.error(f"lost the bus ({e}); closing {self._port} and reconnecting")
            self._backend.close()
            self._connected = False
            self._torque = False
            self._next_connect = self._clock() + self._delay

    def control(self) -> None:
        """One control cycle: (re)connect, or read, publish, check the watchdog, write the goals."""
        if not self._connected:
            self._connect()
            return
        try:
            ticks = self._backend.read_positions()
            now = self._clock()
            present = self.tendon_map.to_metres(ticks)
            self._publish(present, self._velocity(present, now))
            self._present, self._present_time = present, now
            if self._backend.alerts:
                self._alerts = self._backend.read_hardware_errors()
            else:
                self._alerts = {}
            self._cycle += 1
            if self._torque and self._watchdog_units and self._cycle % self.settings.watchdog_every == 0:
                self._check_watchdog()
            if self._torque:
                # Limits are in metres; also keep within what the operating mode accepts.
                lo, hi = self._backend.position_range
                self._backend.write_goals(np.clip(self.tendon_map.to_ticks(self._next_goal(now)), lo, hi))
            self._errors_in_row = 0
        except MotorError as e:
            self._bus_error(e)

    def _velocity(self, present: np.ndarray, now: float) -> np.ndarray | None:
        """From the previous reading (None for the first one)."""
        if self._present is not None and now > self._present_time:
            return (present - self._present) / (now - self._present_time)
        return None

    def _next_goal(self, now: float) -> np.ndarray:
        assert self._present is not None and self._goal is not None
        fresh = self._command is not None and now - self._command_time <= self.command_timeout
        if not fresh:
            if not self._holding:
                self._log.warning(
                    f"no command for {self.command_timeout:g} s: holding present position "
                    f"{np.round(self._present, 5).tolist()} m"
                )
                self._hold = self._present.copy()
                self._goal = self._present.copy()
                self._holding = True
            assert self._hold is not None
            return self._hold
        if self._holding:
            self._log.info("commands arriving: following cpg/command")
            self._holding = False
        assert self._command is not None
        target = self.tendon_map.clamp(self._command)
        if not np.array_equal(target, self._command):
            self._clamped += 1
            self._log.warning(
                f"command {np.round(self._command, 5).tolist()} m clamped to limits",
                throttle_duration_sec=2.0,
            )
        step = self.max_speed * self._dt
        self._goal = self._goal + np.clip(target - self._goal, -step, step)
        return self._goal

    # ------------------------------------------------------------------ diagnostics and the end

    def status(self) -> tuple[Level, str, dict[str, object]]:
        """(level, message, values) of the bus for /diagnostics."""
        if not self._connected:
            level, message = Level.ERROR, f"disconnected: {self._last_error}"
        elif self._want_torque and not self._torque:
            level, message = Level.ERROR, f"torque could not be enabled: {self._last_error}"
        elif self._alerts:
            level, message = Level.ERROR, f"hardware error status {self._alerts}"
        elif self._errors_in_row:
            level, message = Level.WARN, f"bus errors: {self._last_error}"
        elif self._holding:
            level, message = Level.OK, "holding (no recent command)" if self._torque else "torque off"
        else:
            level, message = Level.OK, "following commands"
        return (
            level,
            message,
            {
                "connected": self._connected,
                "torque": self._torque,
                "holding": self._holding,
                "present_m": [] if self._present is None else np.round(self._present, 6).tolist(),
                "goal_m": [] if self._goal is None else np.round(self._goal, 6).tolist(),
                "commands_received": self._received,
                "commands_rejected": self._rejected,
                "commands_clamped": self._clamped,
                "comm_errors": self._comm_errors,
                "reconnects": self._reconnects,
                "bus_watchdog_trips": self._watchdog_trips,
                "retried_transactions": getattr(self._backend, "retried", 0),
                "hardware_errors": self._alerts,
                "last_error": self._last_error,
            },
        )

    def shutdown(self) -> None:
        """Torque off, watchdog disarmed and port closed; written to stderr, since the ROS logger
        may be gone by now."""
        if self._connected:
            for attempt in range(SHUTDOWN_TORQUE_ATTEMPTS):
                try:
                    self._backend.set_torque(False)
                    print("[motor_node] torque off", file=sys.stderr, flush=True)
                    break
                except MotorError as e:
                    print(
                        f"[motor_node] torque off failed (attempt {attempt + 1}): {e}",
                        file=sys.stderr,
                        flush=True,
                    )
            if self._watchdog_units:
                # Disarmed, so the next controller (or the Dynamixel Wizard) is not stopped by it.
                try:
                    self._backend.set_bus_watchdog(0)
                    print("[motor_node] bus watchdog off", file=sys.stderr, flush=True)
                except MotorError as e:
                    print(f"[motor_node] bus watchdog off failed: {e}", file=sys.stderr, flush=True)
        self._backend.close()
        self._connected = False
        print(f"[motor_node] port {self._port} closed", file=sys.stderr, flush=True)
