"""A serial device emulated on a pseudo-terminal, with "unplug"/"replug" at a stable path.

The emulator owns the master side; the driver opens the slave through a symlink (``link_path``)
that survives unplugging, just like a udev ``/dev/serial/by-id`` name does for a real adapter.

``latency_s`` delays everything the device sends by that long, as a USB-serial adapter does (an
FTDI chip holds bytes until its latency timer, 16 ms by default on Linux, runs out): the driver
sees each byte late, and stamps what it measured late by as much.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import signal
import tempfile
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from typing import Any, Self


class PtyDevice:
    """Serve a pty in a thread; subclasses implement on_bytes() and, optionally, tick()."""

    tick_period = 0.002  # s, how often tick() runs

    def __init__(self, link_path: str | None = None) -> None:
        if link_path is None:
            self._tmpdir = tempfile.mkdtemp(prefix="softarm-emu-")
            link_path = os.path.join(self._tmpdir, "tty")
        else:
            self._tmpdir = None
        self.link_path = link_path
        self._lock = threading.RLock()
        self._master: int | None = None
        self._slave: int | None = None
        self.slave_path: str | None = None
        self.silent = False  # fault: swallow input, send nothing
        self.bytes_in = 0
        self.bytes_dropped = 0
        self.latency_s = 0.0  # s, every byte sent reaches the driver this much later
        self._outbox: deque[tuple[float, bytes]] = deque()  # (release time, bytes) under latency
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._plug()

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> Self:
        self._thread = threading.Thread(target=self._serve, name=type(self).__name__, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.unplug()
        if self._tmpdir is not None:
            with contextlib.suppress(OSError):
                os.rmdir(self._tmpdir)

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # termios is per device: raw from the first byte, no echo, no CR mapping
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.slave_path = os.ttyname(slave)
        tmp = self.link_path + ".new"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(self.slave_path, tmp)
        os.replace(tmp, self.link_path)

    def unplug(self) -> None:
        """Fault: the adapter vanishes (path gone; the driver's open fd gets EIO)."""
        with self._lock:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.link_path)
            for fd in (self._master, self._slave):
                if fd is not None:
                    with contextlib.suppress(OSError):
                        os.close(fd)
            self._master = self._slave = None
            self._outbox.clear()  # bytes still in the adapter die with it

    def replug(self) -> None:
        """The adapter comes back: a new pty behind the same link path."""
        with self._lock:
            if self._master is None:
                self._plug()

    @property
    def plugged(self) -> bool:
        return self._master is not None

    # ------------------------------------------------------------------ I/O

    def write(self, data: bytes) -> int:
        """Send to the driver (``latency_s`` later); bytes the pty cannot take are lost, as on a real line."""
        with self._lock:
            if self._master is None or not data:
                return 0
            if self.latency_s > 0:
                self._outbox.append((time.monotonic() + self.latency_s, bytes(data)))
                return len(data)
            return self._send_now(data)

    def _send_now(self, data: bytes) -> int:
        with self._lock:
            if self._master is None:
                return 0
            try:
                n = os.write(self._master, data)
            except BlockingIOError:
                n = 0
            except OSError:
                return 0
            self.bytes_dropped += len(data) - n
            return n

    def inject(self, data: bytes) -> None:
        """Fault: raw bytes (garbage) onto the line."""
        self.write(data)

    def _release(self, now: float) -> None:
        """Send what the adapter has held for ``latency_s``."""
        while self._outbox and self._outbox[0][0] <= now:
            self._send_now(self._outbox.popleft()[1])

    def on_bytes(self, data: bytes) -> None:  # pragma: no cover - overridden
        pass

    def tick(self, now: float) -> None:
        pass

    def _serve(self) -> None:
        while not self._stop.is_set():
            fd = self._master
            if fd is None:
                time.sleep(self.tick_period)
                continue
            try:
                ready, _, _ = select.select([fd], [], [], self.tick_period)
            except (OSError, ValueError):
                continue  # fd closed by unplug() under our feet
            data = b""
            if ready:
                try:
                    data = os.read(fd, 4096)
                except BlockingIOError:
                    pass
                except OSError as e:
                    if e.errno not in (errno.EIO, errno.EBADF):
                        raise
            with self._lock:
                if data:
                    self.bytes_in += len(data)
                    if not self.silent:
                        self.on_bytes(data)
                if not self.silent:
                    self.tick(time.monotonic())
                self._release(time.monotonic())


def serve_until_stopped(device: PtyDevice | object, ready: str = "") -> int:
    """Run an emulator's command-line main until Ctrl-C or SIGTERM, then stop it (which removes
    its links). ``device`` is anything with ``stop()``; ``ready`` is printed once the signal
    handlers are in place (whoever waits for it may signal at once); returns the exit code 0."""
    stop = threading.Event()
    # SIGTERM too (process managers, test teardown), so the links go away on every normal stop;
    # SIGINT explicitly, since a command started in the background inherits it ignored.
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    if ready:
        print(ready, flush=True)
    try:
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        device.stop()
        # Exiting now: a repeated Ctrl-C must not kill the interpreter while it finalises (which
        # resets Python-level handlers to SIG_DFL: exit -2 instead of 0). SIG_IGN survives that.
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return 0


def wait_until(predicate: Callable[[], Any], timeout: float, what: str, interval: float = 0.02) -> Any:
    """Poll ``predicate`` until truthy (returned) or raise AssertionError after ``timeout`` s:
    how a test waits for an emulator to have seen something (never a bare sleep)."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)
