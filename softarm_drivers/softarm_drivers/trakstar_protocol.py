"""Flock-of-Birds-compatible RS-232 protocol of the 3D Guidance trakSTAR: pure encode/decode, no I/O.

Record layout (docs/DESIGN.md §11; Ascension's "Position/Orientation Data Format"): every 16-bit word is sent as
two bytes, LSbyte first. Each byte carries 7 data bits in bits 0-6; bit 7 is the phasing bit, set
only on the first byte of a record, so a reader can find record starts in a stream. The two least
significant bits of each word are not transmitted.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

INCH = 0.0254  # metres

# Single-byte commands.
CMD_STREAM = 0x40  # '@'
CMD_POINT = 0x42  # 'B' (also stops STREAM mode)
CMD_HEMISPHERE = 0x4C  # 'L' + HEMI_AXIS + HEMI_SIGN
CMD_EXAMINE_VALUE = 0x4F  # 'O' + param
CMD_CHANGE_VALUE = 0x50  # 'P' + param + data
CMD_POSITION_ANGLES = 0x59  # 'Y'
CMD_POSITION_QUATERNION = 0x5D  # ']'
RS232_TO_FBB = 0xF0  # + address (1..14): route the next command to one bird/sensor

PARAM_POSITION_SCALING = 0x03  # 0 -> 36 inch full scale, 1 -> 72 inch
PARAM_MEASUREMENT_RATE = 0x07  # rate * 256, uint16 little-endian
# CHANGE VALUE data lengths for the parameters this package uses (Ascension's sample code sends
# 'P', param, 2 data bytes for both).
CHANGE_VALUE_DATA_LEN = {PARAM_POSITION_SCALING: 2, PARAM_MEASUREMENT_RATE: 2}
EXAMINE_VALUE_REPLY_LEN = {PARAM_POSITION_SCALING: 2, PARAM_MEASUREMENT_RATE: 2}

# HEMISPHERE command data (HEMI_AXIS, HEMI_SIGN), from Ascension's Flock of Birds sample code.
HEMISPHERES: dict[str, tuple[int, int]] = {
    "forward": (0x00, 0x00),
    "aft": (0x00, 0x01),
    "upper": (0x0C, 0x01),
    "lower": (0x0C, 0x00),
    "left": (0x06, 0x01),
    "right": (0x06, 0x00),
}

FULL_SCALE_INCHES = {36: 36.0, 72: 72.0}
SCALING_CODE = {36: 0, 72: 1}

MIN_RATE_HZ = 20.0
MAX_RATE_HZ = 255.0


@dataclass(frozen=True)
class RecordFormat:
    name: str
    command: int
    words: int

    def record_len(self, group_mode: bool = False) -> int:
        return 2 * self.words + (1 if group_mode else 0)


POSITION_QUATERNION = RecordFormat("position_quaternion", CMD_POSITION_QUATERNION, 7)
POSITION_ANGLES = RecordFormat("position_angles", CMD_POSITION_ANGLES, 6)
RECORD_FORMATS = {f.name: f for f in (POSITION_QUATERNION, POSITION_ANGLES)}
FORMAT_BY_COMMAND = {f.command: f for f in RECORD_FORMATS.values()}


@dataclass(frozen=True)
class Sample:
    """One decoded record in the tracker's frame: SI units, quaternion (w, x, y, z)."""

    position: tuple[float, float, float]  # metres
    quaternion: tuple[float, float, float, float]  # w, x, y, z; unit norm
    address: int | None = None  # group-mode address byte, if any


# ---------------------------------------------------------------- words and commands


def encode_word(word: int, first: bool = False) -> bytes:
    """int16 -> the two transmitted bytes (LSbyte first, 7 data bits each, 2 LSBs dropped)."""
    w = word & 0xFFFF
    lsb = (w >> 2) & 0x7F
    msb = (w >> 9) & 0x7F
    return bytes((lsb | (0x80 if first else 0), msb))


def decode_word(lsb: int, msb: int) -> int:
    """The two received bytes -> int16 (docs/DESIGN.md §11: int16(((msb << 7) | (lsb & 0x7F)) << 2))."""
    w = (((msb & 0x7F) << 7) | (lsb & 0x7F)) << 2
    return w - 0x10000 if w & 0x8000 else w


def to_word(value: float, full_scale: float) -> int:
    """Scale value in [-full_scale, full_scale) to int16, saturating like the unit does."""
    return max(-32768, min(32767, round(value / full_scale * 32768.0)))


def change_value(param: int, data: bytes) -> bytes:
    return bytes((CMD_CHANGE_VALUE, param)) + data


def examine_value(param: int) -> bytes:
    return bytes((CMD_EXAMINE_VALUE, param))


def measurement_rate_command(rate_hz: float) -> bytes:
    if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:
        raise ValueError(f"measurement rate {rate_hz} Hz outside [{MIN_RATE_HZ}, {MAX_RATE_HZ}]")
    return change_value(PARAM_MEASUREMENT_RATE, round(rate_hz * 256).to_bytes(2, "little"))


def scaling_command(range_inches: int) -> bytes:
    return change_value(PARAM_POSITION_SCALING, SCALING_CODE[range_inches].to_bytes(2, "little"))


def hemisphere_command(name: str) -> bytes:
    return bytes((CMD_HEMISPHERE, *HEMISPHERES[name]))


def addressed(command: bytes, address: int) -> bytes:
    """Prefix with RS232-TO-FBB for a bird address 1..14; 0 means a standalone unit (no prefix)."""
    if address == 0:
        return command
    if not 1 <= address <= 14:
        raise ValueError(f"sensor address {address} outside 0..14")
    return bytes((RS232_TO_FBB + address,)) + command


# ---------------------------------------------------------------- records


def quat_from_angles(azimuth: float, elevation: float, roll: float) -> tuple[float, float, float, float]:
    """Bird Euler angles (Z, Y, X order, radians) -> quaternion (w, x, y, z)."""
    cz, sz = math.cos(azimuth / 2), math.sin(azimuth / 2)
    cy, sy = math.cos(elevation / 2), math.sin(elevation / 2)
    cx, sx = math.cos(roll / 2), math.sin(roll / 2)
    return (
        cz * cy * cx + sz * sy * sx,
        cz * cy * sx - sz * sy * cx,
        cz * sy * cx + sz * cy * sx,
        sz * cy * cx - cz * sy * sx,
    )


def angles_from_quat(q: Sequence[float]) -> tuple[float, float, float]:
    """Inverse of quat_from_angles: (azimuth, elevation, roll) in radians."""
    w, x, y, z = q
    az = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    el = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    return az, el, roll


def encode_record(
    position_m: Sequence[float],
    quaternion_wxyz: Sequence[float],
    fmt: RecordFormat = POSITION_QUATERNION,
    range_inches: int = 36,
    address: int | None = None,
) -> bytes:
    """What the unit sends for one measurement (used by the emulator and the tests)."""
    full = FULL_SCALE_INCHES[range_inches]
    words = [to_word(p / INCH, full) for p in position_m]
    if fmt is POSITION_QUATERNION:
        words += [to_word(q, 1.0) for q in quaternion_wxyz]
    else:
        words += [to_word(a, math.pi) for a in angles_from_quat(quaternion_wxyz)]
    out = b"".join(encode_word(w, first=(i == 0)) for i, w in enumerate(words))
    if address is not None:
        out += bytes((address & 0x7F,))
    return out


def decode_record(
    data: bytes,
    fmt: RecordFormat = POSITION_QUATERNION,
    range_inches: int = 36,
    group_mode: bool = False,
    quat_tolerance: float = 0.01,
) -> Sample | None:
    """One record's bytes -> Sample, or None when the bytes cannot be a valid record."""
    n = fmt.record_len(group_mode)
    if len(data) != n or not data[0] & 0x80 or any(b & 0x80 for b in data[1:]):
        return None
    words = [decode_word(data[2 * i], data[2 * i + 1]) for i in range(fmt.words)]
    full = FULL_SCALE_INCHES[range_inches] * INCH
    position = tuple(w / 32768.0 * full for w in words[:3])
    if fmt is POSITION_QUATERNION:
        q = [w / 32768.0 for w in words[3:7]]
    else:
        q = list(quat_from_angles(*(w / 32768.0 * math.pi for w in words[3:6])))
    norm = math.sqrt(sum(c * c for c in q))
    # Quantisation moves |q| by < 1e-3; a corrupt-but-well-phased record rarely has |q| ~ 1.
    if abs(norm - 1.0) > quat_tolerance:
        return None
    quat = tuple(c / norm for c in q)
    return Sample(position, quat, data[-1] if group_mode else None)  # type: ignore[arg-type]


class StreamDecoder:
    """Incremental decoder with phasing-bit resynchronisation.

    Bytes before a phasing byte are skipped; a phasing byte inside a partial record means the
    partial record was truncated, so it is dropped and decoding restarts there. Records that
    fail validation are counted and dropped; no exception escapes feed().

    The format has no checksum, so a truncated record followed by a record that lost its head
    can merge into one well-phased record. Such a merge betrays itself by the byte after it,
    which is not a phasing byte: a complete record is therefore confirmed by the next byte
    (a phasing byte) or by the line going idle (``feed(..., flush=True)``: nothing more is
    waiting), and dropped as ``overlong`` otherwise.
    """

    def __init__(
        self,
        fmt: RecordFormat = POSITION_QUATERNION,
        range_inches: int = 36,
        group_mode: bool = False,
        address: int | None = None,
    ) -> None:
        self.fmt = fmt
        self.range_inches = range_inches
        self.group_mode = group_mode
        self.address = address  # group mode: accept only this address (None: any)
        self._buf = bytearray()
        self._pending: Sample | None = None
        self.records = 0
        self.skipped_bytes = 0
        self.truncated = 0
        self.rejected = 0
        self.overlong = 0

    def reset(self) -> None:
        self._buf.clear()
        self._pending = None

    def feed(self, data: Iterable[int], flush: bool = True) -> list[Sample]:
        """Decode data; with flush, the line is idle after it, which confirms a last record."""
        out: list[Sample] = []
        n = self.fmt.record_len(self.group_mode)
        for b in data:
            if self._pending is not None:
                if b & 0x80:
                    out.append(self._pending)
                    self.records += 1
                else:
                    self.overlong += 1
                self._pending = None
            if b & 0x80:
                if self._buf:
                    self.truncated += 1
                    self.skipped_bytes += len(self._buf)
                self._buf = bytearray((b,))
            elif not self._buf:
                self.skipped_bytes += 1
                continue
            else:
                self._buf.append(b)
            if len(self._buf) == n:
                sample = decode_record(bytes(self._buf), self.fmt, self.range_inches, self.group_mode)
                self._buf.clear()
                if sample is None or (self.group_mode and self.address is not None and sample.address != self.address):
                    self.rejected += 1
                else:
                    self._pending = sample
        if flush and self._pending is not None:
            out.append(self._pending)
            self.records += 1
            self._pending = None
        return out
