"""trakSTAR (Flock-of-Birds command set) emulator on a pty.

Answers POINT, STREAM, record-format, CHANGE VALUE (scaling, rate), EXAMINE VALUE and HEMISPHERE
commands (optionally behind an RS232-TO-FBB address prefix) and streams records whose pose comes
from ``position_fn(t) -> (xyz metres, quaternion wxyz)``, t in seconds since start.

Quirks of the real unit, each off (0) unless asked for: ``noise_std`` (white position noise, m),
``drop_rate`` (the chance that a streamed record is lost whole: the driver sees one period with
no record) and the adapter's ``latency_s`` (:class:`PtyDevice`). The measurement rate is the
one the driver sets with CHANGE VALUE (80 Hz until then, the unit's default).

Fault hooks: inject() garbage, truncate_next(), misalign_next(), ``silent``, unplug()/replug().
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections import deque
from collections.abc import Callable, Sequence

import numpy as np

from softarm_drivers import trakstar_protocol as tp
from softarm_drivers.emulators.pty_device import PtyDevice, serve_until_stopped

PoseFn = Callable[[float], tuple[Sequence[float], Sequence[float]]]


def circle_pose(
    t: float,
) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """Default trajectory: a 5 cm circle at 0.5 Hz, 30 cm in front of the transmitter."""
    w = 2 * math.pi * 0.5
    return (0.3, 0.05 * math.cos(w * t), 0.05 * math.sin(w * t)), (1.0, 0.0, 0.0, 0.0)


class TrakstarEmulator(PtyDevice):
    def __init__(
        self,
        position_fn: PoseFn = circle_pose,
        link_path: str | None = None,
        address: int = 0,
        noise_std: float = 0.0,
        seed: int = 0,
        drop_rate: float = 0.0,
        latency_s: float = 0.0,
    ) -> None:
        if not 0.0 <= drop_rate < 1.0:
            raise ValueError(f"drop_rate must be in [0, 1), got {drop_rate}")
        self.position_fn = position_fn
        self.address = address  # 0: standalone, answers unaddressed commands
        self.noise_std = noise_std  # metres, white noise on each position axis
        self.drop_rate = drop_rate  # chance that a streamed record is lost
        self._rng = np.random.default_rng(seed)
        self.fmt = tp.POSITION_QUATERNION
        self.range_inches = 36
        self.rate_hz = 80.0
        self.hemisphere = "forward"
        self.streaming = False
        self.records_sent = 0
        self.records_dropped = 0
        # (measurement time on time.monotonic(), position sent) of the latest records, for tests
        self.sent: deque[tuple[float, np.ndarray]] = deque(maxlen=2000)
        self.commands: list[bytes] = []  # every complete command received, for tests
        self._pending = bytearray()
        self._t0 = time.monotonic()
        self._next_record = 0.0
        self._truncate_next: int | None = None
        self._misalign_next = False
        super().__init__(link_path)
        self.latency_s = latency_s

    # ------------------------------------------------------------------ faults

    def truncate_next(self, keep: int = 5) -> None:
        """Fault: the next record is cut after ``keep`` bytes."""
        self._truncate_next = keep

    def misalign_next(self) -> None:
        """Fault: the next record arrives without its phasing byte (starts mid-record)."""
        self._misalign_next = True

    # ------------------------------------------------------------------ device

    def _measure(self, t: float) -> tuple[np.ndarray, Sequence[float]]:
        position, q = self.position_fn(t)
        xyz = np.asarray(position, dtype=float)
        if self.noise_std > 0:
            xyz = xyz + self._rng.normal(0.0, self.noise_std, 3)
        return xyz, q

    def record(self, t: float) -> bytes:
        xyz, q = self._measure(t)
        return tp.encode_record(xyz, q, self.fmt, self.range_inches)

    def _send_record(self, now: float, streamed: bool = False) -> None:
        xyz, q = self._measure(now - self._t0)
        if streamed and self.drop_rate > 0 and self._rng.random() < self.drop_rate:
            self.records_dropped += 1
            return
        self.sent.append((now, xyz))
        rec = tp.encode_record(xyz, q, self.fmt, self.range_inches)
        if self._truncate_next is not None:
            rec, self._truncate_next = rec[: self._truncate_next], None
        elif self._misalign_next:
            rec, self._misalign_next = rec[1:], False
        self.write(rec)
        self.records_sent += 1

    def on_bytes(self, data: bytes) -> None:
        self._pending += data
        while self._pending:
            n = self._command_length(self._pending)
            if n is None:
                return  # wait for the rest of the command
            cmd, self._pending = bytes(self._pending[:n]), self._pending[n:]
            self.commands.append(cmd)
            self._execute(cmd)

    def _command_length(self, buf: bytearray) -> int | None:
        """Bytes in the command at the start of buf, None if incomplete."""
        i = 1 if buf[0] & 0xF0 == tp.RS232_TO_FBB else 0
        if len(buf) <= i:
            return None
        c = buf[i]
        if c == tp.CMD_CHANGE_VALUE:
            if len(buf) < i + 2:
                return None
            n = i + 2 + tp.CHANGE_VALUE_DATA_LEN.get(buf[i + 1], 0)
        elif c == tp.CMD_EXAMINE_VALUE:
            n = i + 2
        elif c == tp.CMD_HEMISPHERE:
            n = i + 3
        else:
            n = i + 1
        return n if len(buf) >= n else None

    def _execute(self, cmd: bytes) -> None:
        if cmd[0] & 0xF0 == tp.RS232_TO_FBB:
            if cmd[0] - tp.RS232_TO_FBB != self.address:
                return  # addressed to another bird
            cmd = cmd[1:]
        c = cmd[0]
        now = time.monotonic()
        if c == tp.CMD_POINT:
            self.streaming = False
            self._send_record(now)
        elif c == tp.CMD_STREAM:
            self.streaming = True
            self._next_record = now
        elif c in tp.FORMAT_BY_COMMAND:
            self.fmt = tp.FORMAT_BY_COMMAND[c]
        elif c == tp.CMD_CHANGE_VALUE:
            value = int.from_bytes(cmd[2:4], "little")
            if cmd[1] == tp.PARAM_POSITION_SCALING and value in (0, 1):
                self.range_inches = 72 if value else 36
            elif cmd[1] == tp.PARAM_MEASUREMENT_RATE and value > 0:
                self.rate_hz = value / 256.0
        elif c == tp.CMD_EXAMINE_VALUE:
            if cmd[1] == tp.PARAM_POSITION_SCALING:
                self.write(tp.SCALING_CODE[self.range_inches].to_bytes(2, "little"))
            elif cmd[1] == tp.PARAM_MEASUREMENT_RATE:
                self.write(round(self.rate_hz * 256).to_bytes(2, "little"))
        elif c == tp.CMD_HEMISPHERE:
            codes = {v: k for k, v in tp.HEMISPHERES.items()}
            self.hemisphere = codes.get((cmd[1], cmd[2]), self.hemisphere)

    def tick(self, now: float) -> None:
        if self.streaming and now >= self._next_record:
            self._send_record(now, streamed=True)
            # Keep the long-run rate exact, but never burst to catch up after a stall.
            self._next_record = max(self._next_record + 1.0 / self.rate_hz, now)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--link", help="stable symlink path for the device (default: a temp path)")
    parser.add_argument("--address", type=int, default=0, help="FBB address (0: standalone)")
    parser.add_argument("--noise", type=float, default=0.0, help="position noise std, metres")
    parser.add_argument("--drop-rate", type=float, default=0.0, help="chance that a streamed record is lost")
    parser.add_argument("--latency", type=float, default=0.0, help="USB-serial adapter latency, s")
    args = parser.parse_args(argv)
    emu = TrakstarEmulator(
        link_path=args.link,
        address=args.address,
        noise_std=args.noise,
        drop_rate=args.drop_rate,
        latency_s=args.latency,
    ).start()
    return serve_until_stopped(emu, ready=f"trakSTAR emulator on {emu.link_path} -> {emu.slave_path} (Ctrl-C to stop)")


if __name__ == "__main__":
    sys.exit(main())
