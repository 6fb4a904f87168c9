"""Session-wide DDS isolation and shared fixtures for the softarm tests.

Fixtures: ``ros_env``, ``install_dir``, ``process_manager``, ``start_process``, ``launch``, ``wait_for``,
``rclpy_node``; the helpers behind them live in tests/helpers.py. For the graph tests: ``trained`` and
``workspace`` (a policy from the batch experiment, trained once per session), ``procs`` and ``probe``
(per module), ``graph`` (the simulated rig on sim time; a module may define its own), ``start_learner``,
``learner`` (one per class) and ``own_learner`` (per test); their helpers live in tests/graph_support.py,
imported only by these fixtures so that pure-library tests need no ROS environment.
"""

from __future__ import annotations

import fcntl
import math
import os
import shutil
import subprocess
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

import helpers

if TYPE_CHECKING:
    import numpy as np
    from graph_support import LearnerFactory, Probe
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


# ================================================================== the graph tests' fixtures


@pytest.fixture(scope="session")
def trained(tmp_path_factory: pytest.TempPathFactory, install_dir: Path, _ros_env_session: dict[str, str]) -> Path:
    """A policy from the batch experiment (the console script), with its workspace. Tests only read
    it (a test that changes a policy writes a copy)."""
    from graph_support import run_experiment

    if "PYTEST_XDIST_WORKER" not in os.environ:
        return run_experiment(install_dir, _ros_env_session, tmp_path_factory.mktemp("experiment"), "--epochs", "2")
    # Under pytest-xdist: the first worker to get here runs it, into the session's shared temp dir.
    shared = tmp_path_factory.getbasetemp().parent / "experiment"
    with open(shared.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (shared / "done").exists():
            shutil.rmtree(shared, ignore_errors=True)  # a worker that died half way
            run_experiment(install_dir, _ros_env_session, shared, "--epochs", "2")
            (shared / "done").touch()
    return shared


@pytest.fixture(scope="session")
def workspace(trained: Path) -> dict[str, np.ndarray]:
    import numpy as np

    with np.load(trained / "workspace.npz") as ws:
        return {k: ws[k] for k in ws.files}


@pytest.fixture(scope="module")
def procs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[helpers.ProcessManager]:
    manager = helpers.ProcessManager(tmp_path_factory.mktemp("logs"))
    yield manager
    manager.stop_all()


@pytest.fixture(scope="module")
def probe() -> Iterator[Probe]:
    import rclpy
    from graph_support import Probe

    if rclpy.ok():
        pytest.fail("rclpy is already initialised: a previous test did not shut it down")
    p = Probe()
    yield p
    p.close()


@pytest.fixture(scope="module")
def graph(procs: helpers.ProcessManager, install_dir: Path, env: dict[str, str], probe: Probe) -> None:
    """sim + cpg + estimator on sim time; returns once CPG commands move the simulated arm."""
    from graph_support import NS, STARTUP, TIME_SCALE, executable
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    sim_args = ["-p", "publish_clock:=true", "-p", f"time_scale:={TIME_SCALE}"]
    procs.start([str(executable(install_dir, "softarm_sim", "sim_node")), "--ros-args", *sim_args], env)
    procs.start(
        [str(executable(install_dir, "softarm_cpg", "cpg_node")), "--ros-args", "-p", "use_sim_time:=true"], env
    )
    procs.start(
        [
            str(executable(install_dir, "softarm_estimator", "estimator_node")),
            "--ros-args",
            "-p",
            "use_sim_time:=true",
            "-p",
            "publish_rate_hz:=20.0",
        ],
        env,
    )
    # A volatile message is lost until the CPG's subscription has matched, so wait for it; then
    # check that the commands of a test action really reach the arm (tendons leave zero).
    pub = probe.node.create_publisher(Float64MultiArray, f"{NS}/cpg/params", 10)
    tendons: list[float] = []
    sub = probe.node.create_subscription(
        JointState, f"{NS}/joint_states", lambda m: tendons.append(max(m.position, default=0.0)), 10
    )
    probe.spin_until(lambda: pub.get_subscription_count() > 0, STARTUP, "cpg_node subscribing to cpg/params")
    msg = Float64MultiArray(data=[0.01, 0.01, 0.01, math.radians(120), math.radians(240)])
    msg.layout.dim = [MultiArrayDimension(label="A1,A2,A3,phi21,phi31", size=5, stride=5)]
    pub.publish(msg)
    probe.spin_until(lambda: tendons and tendons[-1] > 1e-3, STARTUP, "the arm moving under CPG commands")
    probe.node.destroy_subscription(sub)
    probe.node.destroy_publisher(pub)


@pytest.fixture(scope="module")
def start_learner(procs: helpers.ProcessManager, install_dir: Path, env: dict[str, str]) -> LearnerFactory:
    """Start a learner_node on sim time with the package's YAML plus overrides; returns the Popen."""
    from graph_support import SETTLE_S, STARTUP, executable

    yaml = install_dir / "softarm_learner" / "share" / "softarm_learner" / "config" / "learner.yaml"
    assert yaml.is_file()

    def start(**params: object) -> subprocess.Popen[bytes]:
        args = [
            "--ros-args",
            "--params-file",
            str(yaml),
            "-p",
            "use_sim_time:=true",
            "-p",
            "seed:=1",
            "-p",
            f"settle_time_s:={SETTLE_S}",
        ]
        for k, v in params.items():
            args += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
        proc = procs.start([str(executable(install_dir, "softarm_learner", "learner_node")), *args], env)
        helpers.wait_for(
            lambda: "learner_node ready" in procs.output(proc) or proc.poll() is not None,
            STARTUP,
            message=lambda: "learner_node start-up:\n" + procs.output(proc),
        )
        assert proc.poll() is None, procs.output(proc)
        return proc

    return start


@pytest.fixture(scope="class")
def learner(
    graph: None,
    start_learner: LearnerFactory,
    procs: helpers.ProcessManager,
    trained: Path,
    tmp_path_factory: pytest.TempPathFactory,
    probe: Probe,
) -> Iterator[subprocess.Popen[bytes]]:
    """The shared learner on the trained policy (its saves go to a scratch file); stopped after
    its class, because two learners would fight over cpg/params."""
    scratch = tmp_path_factory.mktemp("shared") / "policy.npz"
    proc = start_learner(policy_file=trained / "policy.npz", save_file=scratch)
    yield proc
    procs.stop(proc)


@pytest.fixture
def own_learner(
    graph: object, start_learner: LearnerFactory, procs: helpers.ProcessManager, probe: Probe
) -> Iterator[LearnerFactory]:
    """start_learner for one test; what it started is stopped at the end of the test."""
    started = []

    def start(**params: object) -> subprocess.Popen[bytes]:
        started.append(start_learner(**params))
        return started[-1]

    probe.progress.clear()
    yield start
    for proc in started:
        code = procs.stop(proc)
        tail = "\n".join(procs.output(proc).splitlines()[-40:])
        print(f"--- learner_node (pid {proc.pid}, exit {code}) ---\n{tail}")  # shown when the test failed
