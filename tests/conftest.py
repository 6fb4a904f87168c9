"""Session-wide DDS isolation and shared fixtures for the softarm tests.

Fixtures: ``ros_env``, ``install_dir``, ``process_manager``, ``start_process``, ``launch``, ``wait_for``,
``rclpy_node``. The helpers behind them live in tests/helpers.py.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

import helpers

if TYPE_CHECKING:
    from rclpy.node import Node

# Before any test module can import rclpy, and inherited by every subprocess: keep this
# session's DDS traffic on localhost and on a domain of its own.
helpers.apply_dds_isolation()

_NOT_BUILT = (
    "ros_ws is not built: run `bash scripts/setup_env.sh` (or scripts/run_tests.sh), then "
    "`source .venv/bin/activate && source ros_ws/install/setup.bash`"
)


@pytest.fixture(scope="session")
def install_dir() -> Path:
    """ros_ws/install (fails with a hint when the workspace has not been built)."""
    if not (helpers.INSTALL_DIR / "setup.bash").is_file():
        pytest.fail(_NOT_BUILT)
    return helpers.INSTALL_DIR


@pytest.fixture(scope="session")
def _ros_env_session(install_dir: Path) -> dict[str, str]:
    env = helpers.sourced_env(install_dir / "setup.bash", os.environ)
    env.update(helpers.dds_isolation_env())
    for name in helpers.DDS_UNSET:
        env.pop(name, None)
    return env


@pytest.fixture(scope="module")
def env(_ros_env_session: dict[str, str]) -> dict[str, str]:
    """ros_env for module-scoped fixtures (a graph started once per test module)."""
    return dict(_ros_env_session)


@pytest.fixture
def ros_env(_ros_env_session: dict[str, str]) -> dict[str, str]:
    """Env for subprocesses: this env + ros_ws/install/setup.bash + the DDS isolation.

    A fresh copy per test, so a test may modify it.
    """
    return dict(_ros_env_session)


@pytest.fixture
def process_manager(tmp_path: Path) -> Iterator[helpers.ProcessManager]:
    """Starts processes (``.start(cmd, env)``) and stops all of them at teardown."""
    manager = helpers.ProcessManager(tmp_path)
    yield manager
    manager.stop_all()


@pytest.fixture
def start_process(
    process_manager: helpers.ProcessManager,
) -> Callable[..., object]:
    """``start_process(cmd, env=None, *, cwd=None, name=None) -> Popen``; stopped at teardown
    (SIGINT, then SIGTERM, then SIGKILL). Output: ``process_manager.output(proc)``."""
    return process_manager.start


@pytest.fixture
def launch(start_process: Callable[..., object], ros_env: dict[str, str], install_dir: Path) -> Callable[..., object]:
    """launch(pkg, exe, **params) starts an installed node as ``ros2 run`` would, with its installed
    YAML defaults (share/<pkg>/config/<name>.yaml) and -p overrides."""
    from softarm_bringup.description import ros_value

    def start(pkg: str, exe: str, **params: object) -> object:
        config = install_dir / pkg / "share" / pkg / "config" / f"{exe.removesuffix('_node')}.yaml"
        cmd = [str(install_dir / pkg / "lib" / pkg / exe), "--ros-args", "--params-file", str(config)]
        for k, v in params.items():
            cmd += ["-p", f"{k}:={ros_value(v)}"]
        return start_process(cmd, ros_env, name=exe)

    return start


@pytest.fixture
def wait_for() -> Callable[..., object]:
    """``wait_for(predicate, timeout=10, interval=0.05, message="")``: see helpers.wait_for."""
    return helpers.wait_for


@pytest.fixture
def rclpy_node() -> Iterator[Node]:
    """An initialised rclpy (default context) and a node for test-side clients/subscribers.

    Spin it with ``helpers.spin_until(node, predicate, timeout)``; shut down at teardown.
    """
    import rclpy

    if rclpy.ok():
        pytest.fail("rclpy is already initialised: a previous test did not shut it down")
    rclpy.init()
    node = rclpy.create_node(f"softarm_test_{uuid.uuid4().hex[:8]}")
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
