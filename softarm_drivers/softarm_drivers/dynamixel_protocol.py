"""DYNAMIXEL Protocol 2.0 packets: build, parse, CRC-16 and byte stuffing. Pure, no I/O.

The driver itself talks through the official ``dynamixel_sdk``; this module is the independent
implementation the emulator and the tests use, checked against the e-Manual's example packets.

Packet: FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS... | CRC_L CRC_H, where LEN counts
INST + PARAMS (after stuffing) + CRC, and the CRC covers everything from the header on.
Status packets have INST = 0x55 followed by the ERROR byte, then the parameters.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC

PING = 0x01
READ = 0x02
WRITE = 0x03
STATUS = 0x55
SYNC_READ = 0x82
SYNC_WRITE = 0x83

# Error byte: bit 7 = hardware alert (see Hardware Error Status), bits 0-6 = error number.
ERR_ALERT = 0x80
ERR_RESULT_FAIL = 0x01
ERR_INSTRUCTION = 0x02
ERR_CRC = 0x03
ERR_DATA_RANGE = 0x04
ERR_DATA_LENGTH = 0x05
ERR_DATA_LIMIT = 0x06
ERR_ACCESS = 0x07

# X-series control table addresses this package uses.
ADDR_MODEL_NUMBER = 0  # 2 bytes
ADDR_FIRMWARE_VERSION = 6
ADDR_ID = 7
ADDR_OPERATING_MODE = 11
ADDR_TORQUE_ENABLE = 64
ADDR_HARDWARE_ERROR_STATUS = 70
# Bus Watchdog (1 byte, signed; needs firmware v38+): 0 = off (writing 0 also clears a trip),
# 1..127 = stop the motor when no instruction packet arrives for that many 20 ms units while
# torque is on; reads -1 once tripped, and the goal values are then read-only (Data Range Error).
ADDR_BUS_WATCHDOG = 98
BUS_WATCHDOG_UNIT_MS = 20
BUS_WATCHDOG_MAX = 127
BUS_WATCHDOG_TRIPPED = -1
# Goal PWM 100 (2 bytes), Goal Current 102 (2), Goal Velocity 104 (4), Goal Position 116 (4):
# the goal values a tripped watchdog makes read-only (the profiles at 108 and 112 stay writable).
GOAL_VALUE_RANGES = ((100, 108), (116, 120))
ADDR_GOAL_POSITION = 116  # 4 bytes, signed
ADDR_PRESENT_POSITION = 132  # 4 bytes, signed

MAX_PACKET = 1024


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray | Sequence[int], crc: int = 0) -> int:
    """CRC-16/BUYPASS (poly 0x8005, init 0, no reflection), as the e-Manual specifies."""
    for b in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert 0xFD after every FF FF FD inside INST+PARAMS (so no header appears mid-packet).

    The preceding ID/length bytes are never FF FF, so the pattern can only be found inside body.
    """
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if (
            body[i] == 0xFD
            and len(out) >= 3
            and out[-3] == 0xFF
            and out[-2] == 0xFF
            and i + 1 < len(body)
            and body[i + 1] == 0xFD
        ):
            i += 1  # skip the stuffed FD
        i += 1
    return bytes(out)


def build_packet(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    body = stuff(bytes((instruction,)) + bytes(params))
    head = HEADER + bytes((dxl_id,)) + (len(body) + 2).to_bytes(2, "little")
    pkt = head + body
    return pkt + crc16(pkt).to_bytes(2, "little")


def build_status(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    return build_packet(dxl_id, STATUS, bytes((error,)) + bytes(params))


def ping(dxl_id: int) -> bytes:
    return build_packet(dxl_id, PING)


def read(dxl_id: int, address: int, length: int) -> bytes:
    return build_packet(dxl_id, READ, address.to_bytes(2, "little") + length.to_bytes(2, "little"))


def write(dxl_id: int, address: int, data: bytes) -> bytes:
    return build_packet(dxl_id, WRITE, address.to_bytes(2, "little") + data)


def sync_read(ids: Sequence[int], address: int, length: int) -> bytes:
    return build_packet(
        BROADCAST_ID,
        SYNC_READ,
        address.to_bytes(2, "little") + length.to_bytes(2, "little") + bytes(ids),
    )


def sync_write(address: int, length: int, data: dict[int, bytes]) -> bytes:
    params = address.to_bytes(2, "little") + length.to_bytes(2, "little")
    for dxl_id, d in data.items():
        if len(d) != length:
            raise ValueError(f"sync write data for ID {dxl_id} has {len(d)} bytes, expected {length}")
        params += bytes((dxl_id,)) + d
    return build_packet(BROADCAST_ID, SYNC_WRITE, params)


@dataclass(frozen=True)
class Packet:
    dxl_id: int
    instruction: int
    params: bytes  # unstuffed; for a status packet, params[0] is the error byte

    @property
    def error(self) -> int:
        return self.params[0] if self.instruction == STATUS and self.params else 0

    @property
    def data(self) -> bytes:
        return self.params[1:] if self.instruction == STATUS else self.params


class PacketParser:
    """Finds CRC-valid packets in a byte stream; skips garbage; never raises from feed()."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.skipped_bytes = 0
        self.crc_errors = 0

    def feed(self, data: bytes) -> list[Packet]:
        self._buf += data
        out: list[Packet] = []
        while True:
            start = self._buf.find(HEADER)
            if start < 0:
                # Keep a possible partial header at the end.
                keep = next((k for k in (3, 2, 1) if self._buf.endswith(HEADER[:k])), 0)
                self.skipped_bytes += len(self._buf) - keep
                del self._buf[: len(self._buf) - keep]
                return out
            if start:
                self.skipped_bytes += start
                del self._buf[:start]
            if len(self._buf) < 7:
                return out
            dxl_id = self._buf[4]
            length = int.from_bytes(self._buf[5:7], "little")
            if length < 3 or length + 7 > MAX_PACKET or dxl_id == 0xFF or dxl_id == 0xFD:
                self.skipped_bytes += 1
                del self._buf[:1]  # not a real header: look for the next one
                continue
            total = 7 + length
            if len(self._buf) < total:
                return out
            pkt = bytes(self._buf[:total])
            if crc16(pkt[:-2]) != int.from_bytes(pkt[-2:], "little"):
                self.crc_errors += 1
                self.skipped_bytes += 1
                del self._buf[:1]
                continue
            del self._buf[:total]
            body = unstuff(pkt[7:-2])
            out.append(Packet(dxl_id, body[0], body[1:]))
