"""Motor bus backends behind one small interface, so another controller can replace Dynamixel.

``DynamixelBackend`` uses the official ``dynamixel_sdk`` (Protocol 2.0): PortHandler,
PacketHandler, GroupSyncWrite for the goals and GroupSyncRead for the present positions. Every
transaction's communication result and every status packet's error byte are checked; failures
raise ``MotorError`` with what went wrong. A hardware alert (bit 7 of the error byte) does not
invalidate the data, so it is recorded in ``alerts`` (with the Hardware Error Status) instead.
"""

from __future__ import annotations

import abc
import termios
from collections.abc import Callable, Sequence

import dynamixel_sdk as sdk
import numpy as np
import serial

from softarm_drivers import dynamixel_protocol as dp

LATENCY_TIMER_DEFAULT = 16.0  # ms, dynamixel_sdk.port_handler.LATENCY_TIMER
RETRY_RESULTS = (sdk.COMM_RX_TIMEOUT, sdk.COMM_RX_CORRUPT)
# Position range each operating mode accepts (X-series e-Manual).
POSITION_RANGE = {3: (0, 4095), 4: (-1_048_575, 1_048_575)}


class MotorError(Exception):
    """A bus transaction failed (timeout, corrupt packet, error byte, vanished port)."""

    def __init__(self, message: str, port_lost: bool = False, transient: bool = False) -> None:
        super().__init__(message)
        self.port_lost = port_lost
        self.transient = transient  # a timeout or corrupt reply: worth one more try


class MotorBackend(abc.ABC):
    """Positions in raw motor units (ticks); the node maps them to metres."""

    ids: Sequence[int]
    alerts: dict[int, int]  # id -> hardware error bits, for ids whose last status had an alert

    @abc.abstractmethod
    def open(self) -> None:
        """Connect and configure (torque left off)."""

    @abc.abstractmethod
    def close(self) -> None: ...

    @abc.abstractmethod
    def set_torque(self, enabled: bool) -> None: ...

    @abc.abstractmethod
    def read_positions(self) -> np.ndarray:
        """Present positions, ticks, one per id."""

    @abc.abstractmethod
    def write_goals(self, ticks: Sequence[int] | np.ndarray) -> None: ...

    @abc.abstractmethod
    def read_hardware_errors(self) -> dict[int, int]:
        """Hardware Error Status of every id with an alert (also refreshes ``alerts``)."""

    @property
    @abc.abstractmethod
    def position_range(self) -> tuple[int, int]: ...

    def set_bus_watchdog(self, units: int) -> None:
        """Arm (1..127 x 20 ms) or disarm (0, also clears a trip) the motors' bus watchdog.

        A backend whose bus has no watchdog keeps this default: nothing to configure.
        """
        return None

    def read_bus_watchdog(self) -> dict[int, int]:
        """Bus watchdog register per id (-1 = tripped); empty if the bus has none."""
        return {}


class _PortHandler(sdk.PortHandler):
    """The SDK's PortHandler with the USB latency-timer allowance as a setting (SDK: 16 ms)."""

    def __init__(self, port_name: str, latency_timer_ms: float) -> None:
        super().__init__(port_name)
        self.latency_timer_ms = latency_timer_ms

    def setPacketTimeout(self, packet_length: int) -> None:  # the SDK's method name
        super().setPacketTimeout(packet_length)
        self.packet_timeout += 2.0 * (self.latency_timer_ms - LATENCY_TIMER_DEFAULT)


def _i32(value: int) -> int:
    return value - (1 << 32) if value & 0x80000000 else value


class DynamixelBackend(MotorBackend):
    def __init__(
        self,
        port: str,
        baud_rate: int,
        ids: Sequence[int],
        operating_mode: int = 4,
        latency_timer_ms: float = LATENCY_TIMER_DEFAULT,
        retries: int = 1,
    ) -> None:
        if operating_mode not in POSITION_RANGE:
            raise ValueError(f"operating_mode must be 3 (position) or 4 (extended position), got {operating_mode}")
        self.port_name = port
        self.baud_rate = baud_rate
        self.ids = list(ids)
        self.operating_mode = operating_mode
        self.latency_timer_ms = latency_timer_ms
        self.retries = retries  # extra attempts after a timeout / corrupt reply
        self.retried = 0  # how many transactions needed a retry
        self.alerts: dict[int, int] = {}
        self.models: dict[int, int] = {}
        self._port: sdk.PortHandler | None = None
        self._ph = sdk.PacketHandler(2.0)
        self._sync_write: sdk.GroupSyncWrite | None = None
        self._sync_read: sdk.GroupSyncRead | None = None

    @property
    def position_range(self) -> tuple[int, int]:
        return POSITION_RANGE[self.operating_mode]

    # ------------------------------------------------------------------ checks

    def _check(self, result: int, error: int, what: str, dxl_id: int | None = None) -> None:
        if result != sdk.COMM_SUCCESS:
            raise MotorError(
                f"{what}: {self._ph.getTxRxResult(result)}",
                transient=result in RETRY_RESULTS,
            )
        if error & 0x7F:
            raise MotorError(f"{what}: ID {dxl_id} {self._ph.getRxPacketError(error)} (error byte {error:#04x})")
        if dxl_id is not None:
            if error & dp.ERR_ALERT:
                self.alerts.setdefault(dxl_id, -1)  # bits read lazily by read_hardware_errors()
            else:
                self.alerts.pop(dxl_id, None)

    def _guard(self, what: str) -> _PortGuard:
        return _PortGuard(what)

    def _txrx(self, what: str, dxl_id: int | None, fn: Callable[..., tuple], *args: object) -> tuple:
        """Run one SDK transaction (returning (..., result, error)), retrying transient faults."""
        self._clear_interrupted()
        for attempt in range(self.retries + 1):
            with self._guard(what):
                out = fn(*args)
            result, error = out[-2], out[-1]
            if result not in RETRY_RESULTS or attempt == self.retries:
                break
            self.retried += 1
        self._check(result, error, what, dxl_id)
        return out

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> None:
        self.close()
        port = _PortHandler(self.port_name, self.latency_timer_ms)
        with self._guard(f"open {self.port_name}"):
            if not port.openPort():
                raise MotorError(f"cannot open {self.port_name}", port_lost=True)
            if not port.setBaudRate(self.baud_rate):
                port.closePort()
                raise MotorError(f"unsupported baud rate {self.baud_rate}")
        self._port = port
        try:
            for dxl_id in self.ids:
                model, _, _ = self._txrx("ping", dxl_id, self._ph.ping, port, dxl_id)
                self.models[dxl_id] = model
            self.set_torque(False)  # Operating Mode is in EEPROM: writable only with torque off
            # A watchdog tripped under a driver that died (kill -9) locks the goal values until
            # 0 is written. Best effort: servos before firmware v38 have no such register.
            try:
                self.set_bus_watchdog(0)
            except MotorError:
                pass
            for dxl_id in self.ids:
                self._txrx(
                    "write operating mode",
                    dxl_id,
                    self._ph.write1ByteTxRx,
                    port,
                    dxl_id,
                    dp.ADDR_OPERATING_MODE,
                    self.operating_mode,
                )
        except MotorError:
            self.close()
            raise
        self._sync_write = sdk.GroupSyncWrite(port, self._ph, dp.ADDR_GOAL_POSITION, 4)
        self._sync_read = sdk.GroupSyncRead(port, self._ph, dp.ADDR_PRESENT_POSITION, 4)
        for dxl_id in self.ids:
            self._sync_read.addParam(dxl_id)

    def close(self) -> None:
        if self._port is not None:
            try:
                self._port.closePort()
            except (serial.SerialException, OSError, AttributeError, termios.error):
                pass
        self._port = None
        self._sync_write = self._sync_read = None

    @property
    def is_open(self) -> bool:
        return self._port is not None

    def _require_port(self) -> sdk.PortHandler:
        if self._port is None:
            raise MotorError("port not open", port_lost=True)
        return self._port

    # ------------------------------------------------------------------ transactions

    def set_torque(self, enabled: bool) -> None:
        port = self._require_port()
        what = f"torque {'on' if enabled else 'off'}"
        for dxl_id in self.ids:
            self._txrx(
                what,
                dxl_id,
                self._ph.write1ByteTxRx,
                port,
                dxl_id,
                dp.ADDR_TORQUE_ENABLE,
                int(enabled),
            )

    def set_bus_watchdog(self, units: int) -> None:
        if not 0 <= units <= dp.BUS_WATCHDOG_MAX:
            raise ValueError(f"bus watchdog {units} outside 0..{dp.BUS_WATCHDOG_MAX} (x 20 ms)")
        port = self._require_port()
        for dxl_id in self.ids:
            self._txrx(
                f"bus watchdog {units * dp.BUS_WATCHDOG_UNIT_MS} ms",
                dxl_id,
                self._ph.write1ByteTxRx,
                port,
                dxl_id,
                dp.ADDR_BUS_WATCHDOG,
                units,
            )

    def read_bus_watchdog(self) -> dict[int, int]:
        port = self._require_port()
        out = {}
        for dxl_id in self.ids:
            value, _, _ = self._txrx(
                "read bus watchdog", dxl_id, self._ph.read1ByteTxRx, port, dxl_id, dp.ADDR_BUS_WATCHDOG
            )
            out[dxl_id] = value - 256 if value > 127 else value  # signed byte
        return out

    def read_positions(self) -> np.ndarray:
        for attempt in range(self.retries + 1):
            try:
                return self._sync_read_positions()
            except MotorError as e:
                if e.port_lost or not e.transient or attempt == self.retries:
                    raise
                self.retried += 1
        raise AssertionError("unreachable")

    def _clear_interrupted(self) -> None:
        # A transaction interrupted by an exception (e.g. KeyboardInterrupt at shutdown) leaves
        # the SDK's busy flag set; this backend is the bus's only user, so clear it.
        if self._port is not None:
            self._port.is_using = False

    def _sync_read_positions(self) -> np.ndarray:
        port = self._require_port()
        self._clear_interrupted()
        assert self._sync_read is not None
        what = "sync read present position"
        out = np.zeros(len(self.ids), dtype=np.int64)
        with self._guard(what):
            self._check(self._sync_read.txPacket(), 0, what)
            # GroupSyncRead.rxPacket() drops the error bytes, so receive each status packet here.
            for k, dxl_id in enumerate(self.ids):
                data, result, error = self._ph.readRx(port, dxl_id, 4)
                self._check(result, error, what, dxl_id)
                out[k] = _i32(int.from_bytes(bytes(data), "little"))
        return out

    def write_goals(self, ticks: Sequence[int] | np.ndarray) -> None:
        self._require_port()
        assert self._sync_write is not None
        lo, hi = self.position_range
        self._clear_interrupted()
        self._sync_write.clearParam()
        for dxl_id, t in zip(self.ids, ticks, strict=True):
            t = int(t)
            if not lo <= t <= hi:
                raise MotorError(f"goal {t} for ID {dxl_id} outside operating-mode range [{lo}, {hi}]")
            if not self._sync_write.addParam(dxl_id, list((t & 0xFFFFFFFF).to_bytes(4, "little"))):
                raise MotorError(f"sync write: cannot add goal for ID {dxl_id}")
        with self._guard("sync write goal position"):
            result = self._sync_write.txPacket()
        self._check(result, 0, "sync write goal position")

    def read_hardware_errors(self) -> dict[int, int]:
        """Hardware Error Status of every id with an alert (also refreshes ``alerts``)."""
        port = self._require_port()
        for dxl_id in list(self.alerts):
            with self._guard("read hardware error status"):
                value, result, error = self._ph.read1ByteTxRx(port, dxl_id, dp.ADDR_HARDWARE_ERROR_STATUS)
            if result != sdk.COMM_SUCCESS or error & 0x7F:
                continue  # keep the alert (bits -1 = not read yet); the next cycle tries again
            self.alerts[dxl_id] = value
            if not error & dp.ERR_ALERT:
                self.alerts.pop(dxl_id, None)
        return dict(self.alerts)


class _PortGuard:
    """Turn pyserial/OS errors inside the SDK (vanished port) into MotorError(port_lost=True)."""

    def __init__(self, what: str) -> None:
        self.what = what

    def __enter__(self) -> None:
        return None

    def __exit__(  # type: ignore[exit-return]  # never swallows: returns False or raises
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: object,
    ) -> bool:
        if exc_type is not None and issubclass(exc_type, (serial.SerialException, OSError, TypeError, termios.error)):
            raise MotorError(f"{self.what}: port lost ({exc})", port_lost=True) from exc
        return False
