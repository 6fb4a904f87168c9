"""Which processes a test started are still alive, found from /proc, and a CPU hog to run beside
them (the shutdown tests: test_bringup_stop.py, test_orphan_nodes.py).

A process is marked by an environment variable its starter gives it: every descendant inherits
it, whether or not it was recorded, reparented or put in a session of its own, so a scan of
``/proc/<pid>/environ`` finds them all. Zombies (exited, not yet reaped) are not alive.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

MARK = "SOFTARM_TEST_PROCESS_MARK"


def new_mark() -> str:
    """A value of MARK no other process has."""
    return uuid.uuid4().hex


def _state(pid: str) -> str:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return stat.rsplit(")", 1)[1].split()[0]  # after "pid (comm)": the state letter


def marked(value: str) -> dict[int, str]:
    """{pid: command line} of every live process whose environment has MARK=value."""
    needle = f"{MARK}={value}".encode()
    found: dict[int, str] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            if needle not in Path(f"/proc/{entry}/environ").read_bytes().split(b"\0") or _state(entry) == "Z":
                continue
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError):  # gone meanwhile, or not ours to read
            continue
        found[int(entry)] = cmdline.strip()[:160]
    return found


def kill_marked(value: str) -> dict[int, str]:
    """SIGKILL every live process marked ``value`` (a failed test's survivors); returns them."""
    survivors = marked(value)
    for pid in survivors:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)
    return survivors


# A bounded busy loop: it ends by itself even if the test that started it cannot kill it.
_HOG = "import time, sys\nend = time.monotonic() + float(sys.argv[1])\nwhile time.monotonic() < end:\n    pass\n"


@contextlib.contextmanager
def cpu_hog(seconds: float, processes: int = 1) -> Iterator[list[subprocess.Popen[bytes]]]:
    """``processes`` busy loops for at most ``seconds`` beside the block; killed when it ends."""
    hogs = [subprocess.Popen([sys.executable, "-c", _HOG, repr(float(seconds))]) for _ in range(processes)]
    try:
        yield hogs
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
