"""Emulated DYNAMIXEL X-series servos (Protocol 2.0) sharing one bus on a pty.

Each servo has a 256-byte control table (Model Number 0, Firmware 6, ID 7, Operating Mode 11,
Torque Enable 64, Hardware Error Status 70, Goal Position 116, Present Position 132, ...) and
answers PING, READ, WRITE, SYNC_READ and SYNC_WRITE. With torque on, the present position follows
the goal as the servo's own position loop does: a P-loop (a first-order lag, ``lag_tau`` s; 0 =
instant), no faster than the Velocity Limit (44, 0.229 rpm units; ``max_speed_rps``), and never
pulling a load that needs more than the Current Limit (38, 2.69 mA units, the XM430 layout;
``current_limit_a``): ``load_fn()`` gives each servo's load current (A, > 0 resisting motion to
higher ticks), and a servo whose load reaches the limit stalls in that direction. Present
Current (126) reports it. Positions are whole ticks (4096 per turn), as the encoder's are.

Bus Watchdog (98): with torque on and a window of 1..127 x 20 ms, a servo that receives no
instruction packet (addressed to it, broadcast, or a sync read/write naming it) for longer than
the window stops where it is (its goal becomes the present position), the register reads -1
and goal writes are refused (Data Range Error) until 0 is written, as the X-series e-Manual
describes. ``writes`` logs every WRITE instruction (time, id, address, data, error).

Fault hooks: inject() garbage, ``silent``, unplug()/replug(), set_hardware_error() (alert bit
in every status packet + Hardware Error Status, torque off as a real servo does),
inject_error() (error number in the next status packets, instruction not executed),
corrupt_next_crc().
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np

from softarm_drivers import dynamixel_protocol as dp
from softarm_drivers.emulators.pty_device import PtyDevice, serve_until_stopped

XL430_W250 = 1060  # model number
EEPROM_END = 64  # addresses below are EEPROM: writable only with torque off
# Writable ranges (start, end) beyond EEPROM; everything else is read-only.
RAM_WRITABLE = ((64, 70), (76, 124))
EEPROM_WRITABLE = ((7, 64),)
TICKS_PER_REV = 4096
ADDR_CURRENT_LIMIT = 38  # 2 bytes, EEPROM
ADDR_VELOCITY_LIMIT = 44  # 4 bytes, EEPROM
ADDR_PRESENT_CURRENT = 126  # 2 bytes, signed
CURRENT_UNIT_A = 0.00269
VELOCITY_UNIT_RPM = 0.229
LoadFn = Callable[[], Sequence[float]]


class Servo:
    def __init__(
        self, dxl_id: int, model: int, position: int, max_speed_rps: float = 0.0, current_limit_a: float = 0.0
    ) -> None:
        self.table = bytearray(256)
        self.table[dp.ADDR_MODEL_NUMBER : dp.ADDR_MODEL_NUMBER + 2] = model.to_bytes(2, "little")
        self.table[dp.ADDR_FIRMWARE_VERSION] = 46
        self.table[dp.ADDR_ID] = dxl_id
        self.table[8] = 1  # Baud Rate code 1 = 57600
        self.table[dp.ADDR_OPERATING_MODE] = 3
        self.set_i32(ADDR_VELOCITY_LIMIT, round(max_speed_rps * 60.0 / VELOCITY_UNIT_RPM))
        self.table[ADDR_CURRENT_LIMIT : ADDR_CURRENT_LIMIT + 2] = round(current_limit_a / CURRENT_UNIT_A).to_bytes(
            2, "little"
        )
        self.position = float(position)
        self.set_i32(dp.ADDR_GOAL_POSITION, position)
        self.set_i32(dp.ADDR_PRESENT_POSITION, position)
        self.pending_error = 0
        self.pending_error_count = 0
        self.last_instruction = time.monotonic()
        self.watchdog_trips = 0

    @property
    def dxl_id(self) -> int:
        return self.table[dp.ADDR_ID]

    def i32(self, addr: int) -> int:
        return int.from_bytes(self.table[addr : addr + 4], "little", signed=True)

    def set_i32(self, addr: int, value: int) -> None:
        self.table[addr : addr + 4] = int(value).to_bytes(4, "little", signed=True)

    @property
    def torque(self) -> bool:
        return bool(self.table[dp.ADDR_TORQUE_ENABLE])

    @property
    def bus_watchdog(self) -> int:
        return int.from_bytes(self.table[dp.ADDR_BUS_WATCHDOG : dp.ADDR_BUS_WATCHDOG + 1], "little", signed=True)

    @property
    def watchdog_tripped(self) -> bool:
        return self.bus_watchdog == dp.BUS_WATCHDOG_TRIPPED

    @property
    def alert(self) -> int:
        return dp.ERR_ALERT if self.table[dp.ADDR_HARDWARE_ERROR_STATUS] else 0

    def read(self, addr: int, length: int) -> tuple[int, bytes]:
        if addr + length > len(self.table) or length == 0:
            return dp.ERR_ACCESS, b""
        return 0, bytes(self.table[addr : addr + length])

    def write(self, addr: int, data: bytes) -> int:
        """Apply a write; returns the error number (0 = done)."""
        end = addr + len(data)
        if any(a <= addr and end <= b for a, b in EEPROM_WRITABLE):
            if self.torque:
                return dp.ERR_ACCESS  # EEPROM is locked while torque is on
        elif not any(a <= addr and end <= b for a, b in RAM_WRITABLE):
            return dp.ERR_ACCESS
        if self.watchdog_tripped and any(addr < b and a < end for a, b in dp.GOAL_VALUE_RANGES):
            return dp.ERR_DATA_RANGE  # goal values are read-only until the trip is cleared
        if addr <= dp.ADDR_BUS_WATCHDOG < end:
            value = int.from_bytes(
                data[dp.ADDR_BUS_WATCHDOG - addr : dp.ADDR_BUS_WATCHDOG - addr + 1], "little", signed=True
            )
            if not 0 <= value <= dp.BUS_WATCHDOG_MAX or (value and self.watchdog_tripped):
                return dp.ERR_DATA_RANGE  # only 0 clears a trip
        if addr <= dp.ADDR_TORQUE_ENABLE < end and data[dp.ADDR_TORQUE_ENABLE - addr] not in (0, 1):
            return dp.ERR_DATA_RANGE
        if addr <= dp.ADDR_TORQUE_ENABLE < end and data[dp.ADDR_TORQUE_ENABLE - addr] and self.alert:
            return dp.ERR_RESULT_FAIL  # cannot re-enable torque before the error is cleared
        self.table[addr:end] = data
        return 0

    def heard(self, now: float) -> None:
        """An instruction packet for this servo arrived (what the bus watchdog watches)."""
        self.last_instruction = now

    def check_watchdog(self, now: float) -> None:
        window = self.bus_watchdog
        if self.torque and window > 0 and now - self.last_instruction > window * dp.BUS_WATCHDOG_UNIT_MS / 1000:
            self.table[dp.ADDR_BUS_WATCHDOG] = dp.BUS_WATCHDOG_TRIPPED & 0xFF
            self.set_i32(dp.ADDR_GOAL_POSITION, round(self.position))  # stops where it is
            self.watchdog_trips += 1

    @property
    def max_speed(self) -> float:
        """Velocity Limit in ticks/s (0: none)."""
        return self.i32(ADDR_VELOCITY_LIMIT) * VELOCITY_UNIT_RPM / 60.0 * TICKS_PER_REV

    @property
    def current_limit(self) -> float:
        """Current Limit in A (0: none)."""
        return int.from_bytes(self.table[ADDR_CURRENT_LIMIT : ADDR_CURRENT_LIMIT + 2], "little") * CURRENT_UNIT_A

    def step(self, dt: float, tau: float, load: float = 0.0) -> None:
        """Advance the position loop by ``dt`` s against a load drawing ``load`` A (> 0 resists +ticks)."""
        limit = self.current_limit
        if self.torque:
            goal = self.i32(dp.ADDR_GOAL_POSITION)
            k = 1.0 if tau <= 0 else 1.0 - math.exp(-dt / tau)
            move = (goal - self.position) * k
            if self.max_speed > 0:
                move = max(-self.max_speed * dt, min(self.max_speed * dt, move))
            if limit > 0 and abs(load) >= limit and move * load > 0:
                move = 0.0  # stalled: pulling harder would need more current than the limit
            self.position += move
        current = (max(-limit, min(limit, load)) if limit > 0 else load) if self.torque else 0.0
        self.table[ADDR_PRESENT_CURRENT : ADDR_PRESENT_CURRENT + 2] = round(current / CURRENT_UNIT_A).to_bytes(
            2, "little", signed=True
        )
        self.set_i32(dp.ADDR_PRESENT_POSITION, round(self.position))


class DynamixelEmulator(PtyDevice):
    def __init__(
        self,
        ids: Sequence[int] = (1, 2, 3),
        link_path: str | None = None,
        initial_positions: Sequence[int] | None = None,
        lag_tau: float = 0.0,
        model: int = XL430_W250,
        max_speed_rps: float = 0.0,
        current_limit_a: float = 0.0,
        load_fn: LoadFn | None = None,
    ) -> None:
        positions = initial_positions if initial_positions is not None else [0] * len(ids)
        self.servos = {
            i: Servo(i, model, p, max_speed_rps, current_limit_a) for i, p in zip(ids, positions, strict=True)
        }
        self.lag_tau = lag_tau
        self.load_fn = load_fn
        self.goal_writes: list[tuple[float, tuple[int, ...]]] = []  # (time, goals) per goal write
        self.writes: list[tuple[float, int, int, bytes, int]] = []  # WRITE: (time, id, addr, data, error)
        self._parser = dp.PacketParser()
        self._last_step = time.monotonic()
        self._corrupt_next = False
        super().__init__(link_path)

    # ------------------------------------------------------------------ state, for rigs and tests

    def goal_positions(self) -> np.ndarray:
        with self._lock:
            return np.array([s.i32(dp.ADDR_GOAL_POSITION) for s in self.servos.values()])

    def present_positions(self) -> np.ndarray:
        with self._lock:
            return np.array([s.position for s in self.servos.values()])

    def torque_enabled(self) -> list[bool]:
        with self._lock:
            return [s.torque for s in self.servos.values()]

    def bus_watchdog(self) -> list[int]:
        """Bus Watchdog register per servo (-1 = tripped: the servo stopped)."""
        with self._lock:
            return [s.bus_watchdog for s in self.servos.values()]

    def watchdog_trips(self) -> list[int]:
        with self._lock:
            return [s.watchdog_trips for s in self.servos.values()]

    def register_writes(self, addr: int) -> list[tuple[int, bytes]]:
        """(id, data) of every successful WRITE instruction to ``addr``, oldest first."""
        with self._lock:
            return [(i, d) for _, i, a, d, err in self.writes if a == addr and not err]

    def read_table(self, dxl_id: int, addr: int, length: int) -> bytes:
        with self._lock:
            return bytes(self.servos[dxl_id].table[addr : addr + length])

    def set_present(self, dxl_id: int, ticks: int) -> None:
        """Move a servo by hand (e.g. back-drive with torque off)."""
        with self._lock:
            self.servos[dxl_id].position = float(ticks)
            self.servos[dxl_id].set_i32(dp.ADDR_PRESENT_POSITION, ticks)

    # ------------------------------------------------------------------ faults

    def set_hardware_error(self, dxl_id: int, bits: int) -> None:
        """Hardware Error Status bits (e.g. 0x04 overheating); nonzero also drops torque."""
        with self._lock:
            s = self.servos[dxl_id]
            s.table[dp.ADDR_HARDWARE_ERROR_STATUS] = bits
            if bits:
                s.table[dp.ADDR_TORQUE_ENABLE] = 0

    def inject_error(self, dxl_id: int, error: int = dp.ERR_RESULT_FAIL, count: int = 1) -> None:
        with self._lock:
            self.servos[dxl_id].pending_error = error
            self.servos[dxl_id].pending_error_count = count

    def corrupt_next_crc(self) -> None:
        self._corrupt_next = True

    # ------------------------------------------------------------------ bus

    def _reply(self, servo: Servo, error: int, data: bytes = b"") -> None:
        pkt = bytearray(dp.build_status(servo.dxl_id, error | servo.alert, data))
        if self._corrupt_next:
            pkt[-1] ^= 0xFF
            self._corrupt_next = False
        self.write(bytes(pkt))

    def _take_pending_error(self, servo: Servo) -> int:
        if servo.pending_error_count > 0:
            servo.pending_error_count -= 1
            return servo.pending_error
        return 0

    def on_bytes(self, data: bytes) -> None:
        for pkt in self._parser.feed(data):
            self._handle(pkt)

    def _handle(self, pkt: dp.Packet) -> None:
        p = pkt.params
        now = time.monotonic()
        if pkt.instruction == dp.SYNC_READ and pkt.dxl_id == dp.BROADCAST_ID and len(p) >= 5:
            self._sync_read(p, now)
        elif pkt.instruction == dp.SYNC_WRITE and pkt.dxl_id == dp.BROADCAST_ID and len(p) >= 4:
            self._sync_write(p, now)
        else:
            targets = (
                list(self.servos.values())
                if pkt.dxl_id == dp.BROADCAST_ID
                else ([self.servos[pkt.dxl_id]] if pkt.dxl_id in self.servos else [])
            )
            for servo in targets:
                self._instruction(servo, pkt, now)

    def _sync_read(self, p: bytes, now: float) -> None:
        addr, length = int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little")
        for dxl_id in p[4:]:
            if dxl_id in self.servos:
                self.servos[dxl_id].heard(now)
                self._answer_read(self.servos[dxl_id], addr, length)

    def _sync_write(self, p: bytes, now: float) -> None:
        addr, length = int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little")
        chunk = 1 + length
        for k in range(4, len(p) - chunk + 1, chunk):
            servo = self.servos.get(p[k])
            if servo is not None:
                servo.heard(now)
                servo.write(addr, p[k + 1 : k + chunk])  # no status packet for sync write
        self._log_goal_write(addr, length)

    def _instruction(self, servo: Servo, pkt: dp.Packet, now: float) -> None:
        """PING, READ or WRITE addressed to ``servo`` (itself or by broadcast)."""
        p = pkt.params
        servo.heard(now)
        err = self._take_pending_error(servo)
        if err:
            self._reply(servo, err)
            return
        if pkt.instruction == dp.PING:
            self._reply(servo, 0, servo.read(dp.ADDR_MODEL_NUMBER, 2)[1] + bytes((servo.table[6],)))
        elif pkt.instruction == dp.READ and len(p) == 4:
            self._answer_read(servo, int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little"))
        elif pkt.instruction == dp.WRITE and len(p) >= 3:
            addr = int.from_bytes(p[0:2], "little")
            err = servo.write(addr, p[2:])
            self.writes.append((now, servo.dxl_id, addr, bytes(p[2:]), err))
            del self.writes[:-10000]
            if pkt.dxl_id != dp.BROADCAST_ID:
                self._reply(servo, err)
            self._log_goal_write(addr, len(p) - 2)
        elif pkt.dxl_id != dp.BROADCAST_ID:
            self._reply(servo, dp.ERR_INSTRUCTION)

    def _answer_read(self, servo: Servo, addr: int, length: int) -> None:
        err = self._take_pending_error(servo)
        if err:
            self._reply(servo, err)
            return
        err, data = servo.read(addr, length)
        self._reply(servo, err, data)

    def _log_goal_write(self, addr: int, length: int) -> None:
        if addr <= dp.ADDR_GOAL_POSITION < addr + length:
            self.goal_writes.append(
                (
                    time.monotonic(),
                    tuple(s.i32(dp.ADDR_GOAL_POSITION) for s in self.servos.values()),
                )
            )
            del self.goal_writes[:-10000]

    def present_currents(self) -> np.ndarray:
        """Present Current per servo, A."""
        with self._lock:
            return (
                np.array(
                    [
                        int.from_bytes(s.table[ADDR_PRESENT_CURRENT : ADDR_PRESENT_CURRENT + 2], "little", signed=True)
                        for s in self.servos.values()
                    ]
                )
                * CURRENT_UNIT_A
            )

    def tick(self, now: float) -> None:
        dt, self._last_step = now - self._last_step, now
        loads = self.load_fn() if self.load_fn is not None else [0.0] * len(self.servos)
        for s, load in zip(self.servos.values(), loads, strict=True):
            s.check_watchdog(now)
            s.step(dt, self.lag_tau, float(load))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--link", help="stable symlink path for the bus (default: a temp path)")
    parser.add_argument("--ids", type=int, nargs="+", default=[1, 2, 3], help="servo IDs")
    parser.add_argument("--lag", type=float, default=0.0, help="first-order lag of present position, s")
    parser.add_argument("--initial", type=int, nargs="+", help="initial present positions, ticks")
    parser.add_argument("--max-speed", type=float, default=0.0, help="Velocity Limit, rev/s (0: none)")
    parser.add_argument("--current-limit", type=float, default=0.0, help="Current Limit, A (0: none)")
    args = parser.parse_args(argv)
    emu = DynamixelEmulator(
        args.ids, args.link, args.initial, args.lag, max_speed_rps=args.max_speed, current_limit_a=args.current_limit
    ).start()
    return serve_until_stopped(
        emu, ready=f"Dynamixel emulator (IDs {args.ids}) on {emu.link_path} -> {emu.slave_path} (Ctrl-C to stop)"
    )


if __name__ == "__main__":
    sys.exit(main())
