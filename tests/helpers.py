"""Reusable test helpers: DDS isolation, managed subprocesses, polling, rclpy service calls.

conftest.py exposes them as fixtures; tests may also import them (``from helpers import ...``).
rclpy is imported lazily so that pure-library tests run without a ROS environment.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Callable, Mapping, MutableMapping, Sequence
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from rclpy.executors import Executor
    from rclpy.node import Node

T = TypeVar("T")

REPO_ROOT = Path(__file__).resolve().parent.parent
WS_DIR = REPO_ROOT / "ros_ws"
INSTALL_DIR = WS_DIR / "install"
VENV_DIR = REPO_ROOT / ".venv"


def dds_isolation_env(pid: int | None = None) -> dict[str, str]:
    """Env vars that keep this test session's DDS traffic to itself.

    Localhost-only discovery plus a domain id in 1..101 derived from the pid, so parallel
    sessions on one machine (other developers, CI) don't see each other's nodes; the workers
    of one pytest-xdist session get consecutive ids (one domain each, never the same).
    SOFTARM_TEST_ROS_DOMAIN_ID overrides the id (e.g. to watch a test with ``ros2 topic``).
    """
    override = os.environ.get("SOFTARM_TEST_ROS_DOMAIN_ID")
    domain_id = int(override) if override else _session_domain(pid)
    return {
        "ROS_DOMAIN_ID": str(domain_id),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
    }


def _session_domain(pid: int | None) -> int:
    worker, count = os.environ.get("PYTEST_XDIST_WORKER"), os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if pid is None and worker and count:  # the controller's pid is the session's
        n = int(count)
        return 1 + (os.getppid() % (101 // n)) * n + int(worker.removeprefix("gw")) % n
    return 1 + (os.getpid() if pid is None else pid) % 101


# Variables that would widen discovery again (ROS_LOCALHOST_ONLY is deprecated in Jazzy and
# conflicts with ROS_AUTOMATIC_DISCOVERY_RANGE).
DDS_UNSET = ("ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS", "FASTRTPS_DEFAULT_PROFILES_FILE")


def apply_dds_isolation(environ: MutableMapping[str, str] = os.environ) -> None:
    """Apply dds_isolation_env() to ``environ`` (default: this process, inherited by children)."""
    for name in DDS_UNSET:
        environ.pop(name, None)
    environ.update(dds_isolation_env())


def sourced_env(setup_script: Path, base: Mapping[str, str]) -> dict[str, str]:
    """The environment after ``source setup_script`` in bash on top of ``base``."""
    out = subprocess.run(
        ["bash", "-c", 'source "$1" >/dev/null && env -0', "bash", str(setup_script)],
        env=dict(base),
        capture_output=True,
        check=True,
        timeout=60,
    ).stdout
    pairs = (item.split(b"=", 1) for item in out.split(b"\0") if b"=" in item)
    return {k.decode(): v.decode(errors="replace") for k, v in pairs}


class WaitTimeout(AssertionError):
    """wait_for() gave up; an AssertionError so pytest reports it as a plain test failure."""


def wait_for(
    predicate: Callable[[], T],
    timeout: float = 10.0,
    interval: float = 0.05,
    message: str | Callable[[], str] = "",
    *,
    sleep: Callable[[float], Any] = time.sleep,
) -> T:
    """Poll ``predicate`` until it returns something truthy, and return that value.

    Raises WaitTimeout naming ``message`` (a string, or a callable evaluated only on timeout,
    e.g. to append a process's output) after ``timeout`` seconds. Exceptions raised by the
    predicate propagate. ``sleep`` is what runs between polls (spin_until passes an rclpy spin).
    """
    deadline = time.monotonic() + timeout
    while True:
        result = predicate()
        if result:
            return result
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            what = message() if callable(message) else message
            what = what or getattr(predicate, "__name__", repr(predicate))
            raise WaitTimeout(f"timed out after {timeout:g} s waiting for: {what}")
        sleep(min(interval, remaining))


def spin_until(
    spinner: Node | Executor,
    predicate: Callable[[], T],
    timeout: float = 10.0,
    message: str | Callable[[], str] = "",
    interval: float = 0.05,
) -> T:
    """wait_for() that spins a node (or an executor holding several) between polls."""
    import rclpy
    from rclpy.executors import Executor

    if isinstance(spinner, Executor):
        executor = spinner

        def spin(t: float) -> None:
            executor.spin_once(timeout_sec=t)
    else:
        node = spinner

        def spin(t: float) -> None:
            rclpy.spin_once(node, timeout_sec=t)

    return wait_for(predicate, timeout, interval, message, sleep=spin)


def call_service(
    node: Node,
    srv_type: Any,
    name: str,
    request: Any,
    timeout: float = 10.0,
    spinner: Node | Executor | None = None,
) -> Any:
    """Call service ``name`` once from ``node`` and return the response (waits for the server).

    ``spinner``: what to spin while waiting (default ``node``; pass an executor when the server
    lives in this process too).
    """
    spin_target = node if spinner is None else spinner
    client = node.create_client(srv_type, name)
    try:
        spin_until(spin_target, client.service_is_ready, timeout, f"service {name} to appear")
        future = client.call_async(request)
        spin_until(spin_target, future.done, timeout, f"response from service {name}")
        if future.exception() is not None:
            raise AssertionError(f"service {name} failed: {future.exception()!r}")
        return future.result()
    finally:
        node.destroy_client(client)


class ProcessManager:
    """Starts subprocesses, logs their output, and stops them all at the end of a test.

    Each process gets its own session (process group), so stop() reaches its children too
    (SIGINT, then SIGTERM, then SIGKILL, each after ``timeout`` seconds). stdout and stderr go
    to a log file in ``log_dir`` (no pipes that could fill up and block the child).
    """

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self._procs: list[tuple[subprocess.Popen[bytes], Path, IO[bytes]]] = []

    def start(
        self,
        cmd: Sequence[str],
        env: Mapping[str, str] | None = None,
        *,
        cwd: str | Path | None = None,
        name: str | None = None,
    ) -> subprocess.Popen[bytes]:
        """Start ``cmd`` (an argv list) with ``env`` (default: this process's environment)."""
        label = name or Path(cmd[0]).name
        log_path = self.log_dir / f"proc{len(self._procs):02d}-{label}.log"
        log = open(log_path, "wb")  # noqa: SIM115 - closed in stop()
        proc = subprocess.Popen(
            list(cmd),
            env=None if env is None else dict(env),
            cwd=cwd,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self._procs.append((proc, log_path, log))
        return proc

    def _entry(self, proc: subprocess.Popen[bytes]) -> tuple[Path, IO[bytes]]:
        for p, log_path, log in self._procs:
            if p is proc:
                return log_path, log
        raise ValueError(f"process {proc.pid} was not started by this ProcessManager")

    def output(self, proc: subprocess.Popen[bytes]) -> str:
        """Everything ``proc`` wrote to stdout and stderr so far."""
        log_path, log = self._entry(proc)
        if not log.closed:
            log.flush()
        return log_path.read_text(errors="replace")

    def stop(self, proc: subprocess.Popen[bytes], timeout: float = 5.0) -> int:
        """Stop ``proc`` and its process group; return its exit code (negative: signal)."""
        _, log = self._entry(proc)
        if log.closed:  # stopped before
            return proc.wait()
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if proc.poll() is not None:
                break
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                continue
        proc.wait()
        try:  # stragglers left in the group once the leader is gone
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        log.close()
        return proc.returncode

    def stop_all(self, timeout: float = 5.0) -> None:
        """Stop every process (newest first) and print the tail of each log (pytest shows it
        under "Captured stdout teardown" when the test failed)."""
        for proc, log_path, _ in reversed(self._procs):
            code = self.stop(proc, timeout)
            tail = "\n".join(log_path.read_text(errors="replace").splitlines()[-40:])
            print(f"--- {log_path.name} (pid {proc.pid}, exit {code}) ---\n{tail}")
        self._procs.clear()
