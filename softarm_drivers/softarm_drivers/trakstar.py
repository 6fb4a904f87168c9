"""trakSTAR serial device: configure, stream or poll, resynchronise, reconnect.

``TrakstarDevice`` is one open connection (pyserial); ``TrakstarReader`` is the thread that owns
it: it (re)connects with exponential back-off, configures the unit, reads records and hands each
decoded sample to a callback. A unit that stays silent for ``timeout`` seconds is treated like a
vanished one: close, reopen, reconfigure.
"""

from __future__ import annotations

import termios
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import serial

from softarm_drivers import trakstar_protocol as tp

MODES = ("stream", "poll")


class Logger(Protocol):
    def info(self, msg: str) -> object: ...
    def warning(self, msg: str) -> object: ...
    def error(self, msg: str) -> object: ...


class TrakstarError(Exception):
    pass


class TrakstarSilent(TrakstarError):
    """The port is fine but no valid record arrives."""


@dataclass
class TrakstarConfig:
    port: str
    baud_rate: int = 115200  # trakSTAR's own RS-232 default is not confirmed publicly
    address: int = 0  # 0: standalone unit; 1..14: RS232-TO-FBB prefix on every command
    rate_hz: float = 80.0
    range_inches: int = 36
    hemisphere: str = "forward"
    record_format: str = "position_quaternion"
    mode: str = "stream"
    group_mode: bool = False  # records carry an address byte (the unit must be set up for it)
    timeout: float = 1.0  # s without a valid record -> device silent -> reconnect
    reconnect_min: float = 0.5
    reconnect_max: float = 5.0
    rts_reset: bool = False  # pulse RTS on connect (reset behaviour not confirmed publicly)
    verify_config: bool = True  # EXAMINE VALUE the scaling and rate after setting them

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        if not self.port:
            raise ValueError("port must not be empty")
        if self.baud_rate <= 0:
            raise ValueError(f"baud_rate must be positive, got {self.baud_rate}")
        if not 0 <= self.address <= 14:
            raise ValueError(f"sensor_address must be in 0..14, got {self.address}")
        if not tp.MIN_RATE_HZ <= self.rate_hz <= tp.MAX_RATE_HZ:
            raise ValueError(f"measurement_rate must be in [{tp.MIN_RATE_HZ}, {tp.MAX_RATE_HZ}] Hz, got {self.rate_hz}")
        if self.range_inches not in tp.FULL_SCALE_INCHES:
            raise ValueError(f"range_inches must be 36 or 72, got {self.range_inches}")
        if self.hemisphere not in tp.HEMISPHERES:
            raise ValueError(f"hemisphere must be one of {sorted(tp.HEMISPHERES)}, got {self.hemisphere!r}")
        if self.record_format not in tp.RECORD_FORMATS:
            raise ValueError(f"record_format must be one of {sorted(tp.RECORD_FORMATS)}, got {self.record_format!r}")
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if not self.timeout > 0:
            raise ValueError(f"timeout must be positive, got {self.timeout}")
        if not 0 < self.reconnect_min <= self.reconnect_max:
            raise ValueError("need 0 < reconnect_min_delay <= reconnect_max_delay")

    @property
    def fmt(self) -> tp.RecordFormat:
        return tp.RECORD_FORMATS[self.record_format]


class TrakstarDevice:
    """One open serial connection to the unit."""

    def __init__(self, config: TrakstarConfig) -> None:
        self.config = config
        self.decoder = tp.StreamDecoder(config.fmt, config.range_inches, config.group_mode)
        self._ser: serial.Serial | None = None

    def open(self) -> None:
        c = self.config
        try:
            self._ser = serial.Serial(c.port, c.baud_rate, timeout=0.05, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as e:
            raise TrakstarError(f"cannot open {c.port}: {e}") from e
        if c.rts_reset:
            self._ser.rts = True
            time.sleep(0.1)
            self._ser.rts = False
            time.sleep(1.0)

    def close(self) -> None:
        if self._ser is not None:
            try:
                self._ser.close()
            except (serial.SerialException, OSError, termios.error):
                pass
            self._ser = None

    def _send(self, command: bytes) -> None:
        assert self._ser is not None
        try:
            self._ser.write(tp.addressed(command, self.config.address))
        except (serial.SerialException, OSError, termios.error) as e:
            raise TrakstarError(f"write failed: {e}") from e

    def _read(self, n: int) -> bytes:
        assert self._ser is not None
        try:
            return self._ser.read(n)
        except (serial.SerialException, OSError, termios.error) as e:
            raise TrakstarError(f"read failed: {e}") from e

    def _read_exactly(self, n: int, timeout: float) -> bytes:
        out = b""
        deadline = time.monotonic() + timeout
        while len(out) < n and time.monotonic() < deadline:
            out += self._read(n - len(out))
        return out

    def _drain(self, quiet: float = 0.05, max_time: float = 0.5) -> None:
        """Read until the line has been quiet for ``quiet`` s (flushes a stream being stopped)."""
        end = time.monotonic() + max_time
        last = time.monotonic()
        while time.monotonic() < end and time.monotonic() - last < quiet:
            if self._read(4096):
                last = time.monotonic()

    def _examine(self, param: int) -> int:
        self._send(tp.examine_value(param))
        reply = self._read_exactly(tp.EXAMINE_VALUE_REPLY_LEN[param], timeout=0.5)
        if len(reply) < 2:
            raise TrakstarSilent(f"no reply to EXAMINE VALUE {param:#04x} (device silent?)")
        return int.from_bytes(reply[:2], "little")

    def configure(self) -> list[str]:
        """Stop any stream, set format/scaling/rate/hemisphere; returns warnings (if any)."""
        c = self.config
        warnings: list[str] = []
        self._send(bytes((tp.CMD_POINT,)))  # stops STREAM mode; answers with one record
        self._drain()
        self._send(bytes((c.fmt.command,)))
        self._send(tp.scaling_command(c.range_inches))
        self._send(tp.measurement_rate_command(c.rate_hz))
        self._send(tp.hemisphere_command(c.hemisphere))
        if c.verify_config:
            scaling = self._examine(tp.PARAM_POSITION_SCALING)
            if scaling != tp.SCALING_CODE[c.range_inches]:
                warnings.append(f"unit reports position scaling {scaling}, expected {tp.SCALING_CODE[c.range_inches]}")
            rate = self._examine(tp.PARAM_MEASUREMENT_RATE) / 256.0
            if abs(rate - c.rate_hz) > 0.01:
                warnings.append(f"unit reports measurement rate {rate:.2f} Hz, expected {c.rate_hz:.2f} Hz")
        self.decoder.reset()
        if self._ser is not None:
            try:
                self._ser.reset_input_buffer()
            except (serial.SerialException, OSError, termios.error) as e:
                raise TrakstarError(f"flush failed: {e}") from e
        return warnings

    def start_stream(self) -> None:
        self._send(bytes((tp.CMD_STREAM,)))

    def request_point(self) -> None:
        self._send(bytes((tp.CMD_POINT,)))

    def read_samples(self) -> list[tp.Sample]:
        """Whatever records have arrived (waits at most the serial timeout)."""
        assert self._ser is not None
        try:
            waiting = self._ser.in_waiting
        except (serial.SerialException, OSError, termios.error) as e:
            raise TrakstarError(f"read failed: {e}") from e
        data = self._read(max(1, waiting))
        try:
            idle = self._ser.in_waiting == 0
        except (serial.SerialException, OSError, termios.error) as e:
            raise TrakstarError(f"read failed: {e}") from e
        return self.decoder.feed(data, flush=idle)


@dataclass
class ReaderStats:
    state: str = "starting"  # connecting | streaming | polling | silent | disconnected | stopped
    samples: int = 0
    reconnects: int = 0
    last_error: str = ""
    last_sample_time: float = 0.0  # time.monotonic()
    connected_since: float = 0.0
    warnings: list[str] = field(default_factory=list)
    skipped_bytes: int = 0
    truncated_records: int = 0
    rejected_records: int = 0


def stream_times(now: float, count: int, period: float, after: float) -> list[float]:
    """Measurement times of ``count`` streamed records that one read returned at ``now``.

    A streaming unit sends a record every ``period``: records that arrive together were held back
    (a descheduled reader thread, a USB adapter's latency timer) and were measured a period
    apart, the last one at the latest by ``now``. Stamping them all ``now`` put several poses at
    one instant, which the feature fit reads as a jerk. Times stay after ``after`` (the previous
    record's): if the back-dated ones would not, the records share (after, now] evenly."""
    if count <= 0:
        return []
    first = now - (count - 1) * period
    if first > after:
        return [first + i * period for i in range(count)]
    step = (now - after) / count
    return [after + (i + 1) * step for i in range(count)]


class TrakstarReader:
    """Owns the device in a thread; calls ``on_sample(sample, t)`` (from that thread) for every
    sample, ``t`` its measurement time on ``time.monotonic()`` (:func:`stream_times` in stream
    mode, the arrival in poll mode)."""

    def __init__(
        self,
        config: TrakstarConfig,
        on_sample: Callable[[tp.Sample, float], None],
        log: Logger,
    ) -> None:
        config.validate()
        self.config = config
        self.on_sample = on_sample
        self.log = log
        self.stats = ReaderStats()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="trakstar-reader", daemon=True)
        self._counts_base = (0, 0, 0)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        self._thread.join(timeout)
        self.stats.state = "stopped"

    def _run(self) -> None:
        delay = self.config.reconnect_min
        first = True
        while not self._stop.is_set():
            device = TrakstarDevice(self.config)
            self.stats.state = "connecting"
            try:
                self._connect(device)
            except TrakstarError as e:
                device.close()
                self.stats.state = "silent" if isinstance(e, TrakstarSilent) else "disconnected"
                self.stats.last_error = str(e)
                self.log.warning(f"tracker: {e}; retrying in {delay:.1f} s")
                self._stop.wait(delay)
                delay = min(2 * delay, self.config.reconnect_max)
                continue
            if not first:
                self.stats.reconnects += 1
            first = False
            delay = self.config.reconnect_min
            try:
                self._serve(device)
            except TrakstarError as e:
                self.stats.last_error = str(e)
                self.stats.state = "silent" if isinstance(e, TrakstarSilent) else "disconnected"
                self.log.error(f"tracker: connection lost ({e}); reconnecting")
            finally:
                self._fold_counts(device)
                device.close()

    def _connect(self, device: TrakstarDevice) -> None:
        c = self.config
        self.log.info(f"tracker: opening {c.port} at {c.baud_rate} baud")
        device.open()
        warnings = device.configure()
        for w in warnings:
            self.log.warning(f"tracker: {w}")
        self.stats.warnings = warnings
        self.log.info(
            f"tracker: configured {c.record_format}, {c.range_inches}-inch range, {c.rate_hz:g} Hz, "
            f"hemisphere {c.hemisphere}, {c.mode} mode"
        )
        if c.mode == "stream":
            device.start_stream()

    def _fold_counts(self, device: TrakstarDevice) -> None:
        d = device.decoder
        self.stats.skipped_bytes += d.skipped_bytes
        self.stats.truncated_records += d.truncated
        self.stats.rejected_records += d.rejected + d.overlong
        d.skipped_bytes = d.truncated = d.rejected = d.overlong = 0

    def _serve(self, device: TrakstarDevice) -> None:
        c = self.config
        period = 1.0 / c.rate_hz
        now = time.monotonic()
        self.stats.connected_since = now
        last_valid = now
        last_time = now  # the newest record's measurement time
        next_poll = now
        self.stats.state = "streaming" if c.mode == "stream" else "polling"
        while not self._stop.is_set():
            now = time.monotonic()
            if c.mode == "poll" and now >= next_poll:
                device.request_point()
                next_poll = max(next_poll + period, now)
            samples = device.read_samples()
            self._fold_counts(device)
            now = time.monotonic()
            times = stream_times(now, len(samples), period, last_time) if c.mode == "stream" else [now] * len(samples)
            for s, t in zip(samples, times):
                self.stats.samples += 1
                self.stats.last_sample_time = now
                last_valid = now
                self.on_sample(s, t)
            if times:
                last_time = times[-1]
            if samples and self.stats.state == "silent":
                self.stats.state = "streaming" if c.mode == "stream" else "polling"
            if now - last_valid > c.timeout:
                self.stats.state = "silent"
                raise TrakstarSilent(f"no valid record for {c.timeout:g} s (device silent)")
