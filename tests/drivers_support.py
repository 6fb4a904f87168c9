"""Helpers for the driver tests: ROS environment, node processes, an rclpy probe node, waiting.

Self-contained on purpose (does not depend on tests/conftest.py or tests/helpers.py).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from softarm_drivers.emulators.pty_device import wait_until as wait_for

DRIVERS_DIR = Path(__file__).resolve().parents[1] / "softarm_drivers"
ROS_GLUE_DIR = DRIVERS_DIR.parent / "softarm_ros"  # run_node, parameters, diagnostics of the drivers
CORE_DIR = DRIVERS_DIR.parent / "softarm_cpg"  # ArmLayout: how many motors


def ros_env() -> dict[str, str]:
    """Environment for this process and its children: DDS on this machine, one domain per run."""
    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(DRIVERS_DIR), str(ROS_GLUE_DIR), str(CORE_DIR), env.get("PYTHONPATH", "")) if p
    )
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _ros_arg(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_ros_arg(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    return str(value)


class NodeProcess:
    """A driver node in its own process, started from its module like the entry point does."""

    def __init__(self, module: str, params: dict[str, object], ros_args: tuple[str, ...] = ()) -> None:
        # Kept open for the process's lifetime; close() removes it.
        self._log = tempfile.NamedTemporaryFile(  # noqa: SIM115
            prefix=f"{module}-", suffix=".log", delete=False
        )
        cmd = [sys.executable, "-m", f"softarm_drivers.{module}", "--ros-args"]
        for k, v in params.items():
            cmd += ["-p", f"{k}:={_ros_arg(v)}"]
        cmd += list(ros_args)
        self.proc = subprocess.Popen(cmd, env=ros_env(), stdout=self._log, stderr=subprocess.STDOUT)

    def output(self) -> str:
        return Path(self._log.name).read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGKILL after timeout; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        return self.proc.returncode

    def close(self) -> None:
        self.stop()
        self._log.close()
        os.unlink(self._log.name)


class Recorder:
    """Messages of one subscription with their receive times (monotonic)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: list[tuple[float, Any]] = []

    def __call__(self, msg: Any) -> None:
        with self._lock:
            self._items.append((time.monotonic(), msg))

    def items(self, since: float = 0.0) -> list[tuple[float, Any]]:
        with self._lock:
            return [(t, m) for t, m in self._items if t >= since]

    def messages(self, since: float = 0.0) -> list[Any]:
        return [m for _, m in self.items(since)]

    def last(self) -> Any:
        with self._lock:
            return self._items[-1][1] if self._items else None

    def count(self) -> int:
        with self._lock:
            return len(self._items)


class RosProbe:
    """An rclpy node in the test process, on its own context and executor thread."""

    def __init__(self, name: str = "driver_test_probe") -> None:
        ros_env()
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            self._executor.spin()
        except ExternalShutdownException:
            pass

    def subscribe(self, msg_type: type, topic: str) -> Recorder:
        rec = Recorder()
        self.node.create_subscription(msg_type, topic, rec, 100)
        return rec

    def call(self, srv_type: type, name: str, request: Any, timeout: float = 5.0) -> Any:
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise AssertionError(f"service {name} not available after {timeout} s")
            future = client.call_async(request)
            wait_for(future.done, timeout, f"response from {name}")
            return future.result()
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        self._executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)
        self._thread.join(2.0)


def diag_status(recorder: Recorder, name: str, since: float = 0.0) -> Any:
    """The latest DiagnosticStatus called name, received after since (None if none)."""
    for _, msg in reversed(recorder.items(since)):
        for status in msg.status:
            if status.name == name:
                return status
    return None


def diag_values(status: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}
