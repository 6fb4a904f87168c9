"""Clean shutdown of every node and of the rig emulator CLI, as real processes (issue 9, item 2).

Each is stopped three ways: SIGINT; SIGINT and a second SIGINT 50 ms later (what ``ros2 launch``
plus the terminal's Ctrl-C deliver); SIGTERM. Each must exit 0 without a traceback, with its
cleanup run once: motor_node writes Torque Enable (64) = 0 to every motor, learner_node saves
the policy a learn goal changed exactly once (while the goal is still running), and that goal
gets its result (aborted: node shutdown) before the node goes.

One start-up per variant and group: sim + cpg + estimator + learner (on sim time, learning),
then motor_node + tracker_node on in-process emulators, then pcc_rig_emulator alone.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

import helpers
from softarm_drivers.emulators.dynamixel_emulator import DynamixelEmulator
from softarm_drivers.emulators.trakstar_emulator import TrakstarEmulator
from softarm_learner.cacla import CACLA
from softarm_learner.policy import Policy
from softarm_learner.rbf import RBFEncoder
from softarm_learner.spaces import SIMULATION_ACTIONS, StateSpace

pytest.importorskip("rclpy")
import rclpy  # noqa: E402
from action_msgs.msg import GoalStatus  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402

from softarm_interfaces.action import ReachTarget  # noqa: E402

pytestmark = [pytest.mark.graph, pytest.mark.drivers]

STARTUP = 30.0  # s: starting rclpy processes on a loaded 2-core machine is slow
STOP = 20.0  # s: from the signal to the exit (cleanup included)
VARIANTS = {
    "sigint": ((signal.SIGINT, 0.0),),
    "sigint-twice": ((signal.SIGINT, 0.0), (signal.SIGINT, 0.05)),
    "sigterm": ((signal.SIGTERM, 0.0),),
}
SPACE = StateSpace((0.01, 0.01, 0.0, 2.0, -math.pi), (0.04, 0.04, 0.01, 1.0, 2 * math.pi))
TARGET = (0.03, 0.03, 0.005, 2.5, 0.3)


@pytest.fixture(params=list(VARIANTS), ids=list(VARIANTS))
def variant(request: pytest.FixtureRequest) -> tuple[tuple[signal.Signals, float], ...]:
    return VARIANTS[request.param]


def exe(install: Path, pkg: str, name: str) -> str:
    return str(install / pkg / "lib" / pkg / name)


def wait_line(
    procs: helpers.ProcessManager, proc: subprocess.Popen[bytes], text: str, timeout: float = STARTUP
) -> None:
    helpers.wait_for(
        lambda: text in procs.output(proc) or proc.poll() is not None,
        timeout,
        message=lambda: f"{text!r} in the output of pid {proc.pid}:\n{procs.output(proc)}",
    )
    assert proc.poll() is None, procs.output(proc)


def send(procs: list[subprocess.Popen[bytes]], signals: tuple[tuple[signal.Signals, float], ...]) -> None:
    """The variant's signals to every process at once (as a launch file's Ctrl-C does)."""
    for sig, delay in signals:
        time.sleep(delay)
        for p in procs:
            os.kill(p.pid, sig)


def assert_clean_exits(manager: helpers.ProcessManager, procs: dict[str, subprocess.Popen[bytes]]) -> dict[str, str]:
    """Every process exits 0 without a traceback; returns their outputs."""
    outputs = {}
    for name, p in procs.items():
        try:
            code = p.wait(STOP)
        except subprocess.TimeoutExpired:
            code = None
        out = manager.output(p)
        assert code == 0, f"{name} exit code {code}:\n{out}"
        assert "Traceback" not in out, f"{name}:\n{out}"
        outputs[name] = out
    return outputs


def make_policy(path: Path) -> Policy:
    agent = CACLA(RBFEncoder(SPACE, centers=3, width=0.7))
    agent.actor_weights[:] = np.random.default_rng(2).random(agent.actor_weights.shape)
    agent.critic_weights[:] = -np.random.default_rng(3).random(agent.critic_weights.shape)
    policy = Policy(agent, SIMULATION_ACTIONS, np.array([0.03, 0.04, 0.01]), {"seed": 7})
    policy.save(path)
    return policy


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[helpers.ProcessManager]:
    manager = helpers.ProcessManager(tmp_path)
    yield manager
    manager.stop_all()


def test_graph_nodes_stop_cleanly_and_the_learner_saves_once(
    variant, procs: helpers.ProcessManager, install_dir: Path, ros_env: dict[str, str], rclpy_node, tmp_path: Path
) -> None:
    original = make_policy(tmp_path / "policy.npz")
    saved = tmp_path / "saved.npz"
    sim_time = ["-p", "use_sim_time:=true"]
    started = {
        "sim_node": procs.start(
            [
                exe(install_dir, "softarm_sim", "sim_node"),
                "--ros-args",
                "-p",
                "publish_clock:=true",
                "-p",
                "time_scale:=5.0",
            ],
            ros_env,
            name="sim_node",
        ),
        "cpg_node": procs.start(
            [exe(install_dir, "softarm_cpg", "cpg_node"), "--ros-args", *sim_time], ros_env, name="cpg_node"
        ),
        "estimator_node": procs.start(
            [
                exe(install_dir, "softarm_estimator", "estimator_node"),
                "--ros-args",
                *sim_time,
                "-p",
                "publish_rate_hz:=20.0",
            ],
            ros_env,
            name="estimator_node",
        ),
        "learner_node": procs.start(
            [
                exe(install_dir, "softarm_learner", "learner_node"),
                "--ros-args",
                *sim_time,
                "-p",
                f"policy_file:={tmp_path / 'policy.npz'}",
                "-p",
                f"save_file:={saved}",
                "-p",
                "seed:=1",
                "-p",
                "settle_time_s:=2.0",
            ],
            ros_env,
            name="learner_node",
        ),
    }
    for name, proc in started.items():
        wait_line(procs, proc, "learner_node ready" if name == "learner_node" else f"]: {name}: ")
    # A long learn goal, still running at the signal: one finished iteration = a changed policy.
    client = ActionClient(rclpy_node, ReachTarget, "/softarm/learner/reach_target")
    assert client.wait_for_server(timeout_sec=STARTUP), "learner/reach_target not available"
    goal = ReachTarget.Goal(
        amplitude_x=TARGET[0],
        amplitude_y=TARGET[1],
        amplitude_z=TARGET[2],
        phase_yx=TARGET[3],
        phase_zx=TARGET[4],
        mode="learn",
        max_iterations=1000,
        tolerance=1e-6,
    )
    sent = client.send_goal_async(goal)
    rclpy.spin_until_future_complete(rclpy_node, sent, timeout_sec=STARTUP)
    assert sent.done() and sent.result().accepted, "the learn goal was not accepted"
    result = sent.result().get_result_async()
    wait_line(procs, started["learner_node"], "learn iteration 1/", timeout=60.0)

    send(list(started.values()), variant)
    # The running goal gets its result before the node goes (a client waiting on it must not hang).
    rclpy.spin_until_future_complete(rclpy_node, result, timeout_sec=STOP)
    outputs = assert_clean_exits(procs, started)
    learner = outputs["learner_node"]
    assert result.done(), f"the running goal got no result before learner_node exited:\n{learner}"
    status, answer = result.result().status, result.result().result
    assert status == GoalStatus.STATUS_ABORTED and "node shutdown" in answer.message, (status, answer.message)
    assert answer.iterations >= 1
    # One save: _save_policy logs "]: saved policy to ..." once per call (close() also prints it).
    assert learner.count("]: saved policy to") == 1, learner
    assert learner.count(f"]: saved policy to {saved} (shutdown)") == 1, learner
    changed = Policy.load(saved)
    assert not np.array_equal(changed.agent.critic_weights, original.agent.critic_weights)  # it learned


def test_driver_nodes_stop_cleanly_with_torque_off(
    variant, procs: helpers.ProcessManager, install_dir: Path, ros_env: dict[str, str]
) -> None:
    with DynamixelEmulator((1, 2, 3)) as motors, TrakstarEmulator() as tracker:
        started = {
            "motor_node": procs.start(
                [
                    exe(install_dir, "softarm_drivers", "motor_node"),
                    "--ros-args",
                    "-p",
                    f"port:={motors.link_path}",
                    "-p",
                    "latency_timer:=40.0",
                ],
                ros_env,
                name="motor_node",
            ),
            "tracker_node": procs.start(
                [exe(install_dir, "softarm_drivers", "tracker_node"), "--ros-args", "-p", f"port:={tracker.link_path}"],
                ros_env,
                name="tracker_node",
            ),
        }
        helpers.wait_for(
            lambda: motors.torque_enabled() == [True] * 3 and tracker.streaming,
            STARTUP,
            message=lambda: (
                "torque on and the tracker streaming:\n" + "\n".join(procs.output(p) for p in started.values())
            ),
        )
        send(list(started.values()), variant)
        outputs = assert_clean_exits(procs, started)
        torque = motors.register_writes(64)
        for dxl_id in (1, 2, 3):
            last = [data for i, data in torque if i == dxl_id][-1:]
            assert last == [b"\x00"], (dxl_id, torque, outputs["motor_node"])
        assert motors.torque_enabled() == [False] * 3
        assert outputs["motor_node"].count("[motor_node] torque off") == 1, outputs["motor_node"]
        assert outputs["motor_node"].count("closed") == 1 and outputs["tracker_node"].count("closed") == 1


def test_pcc_rig_emulator_stops_cleanly(
    variant, procs: helpers.ProcessManager, install_dir: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    links = (tmp_path / "dxl", tmp_path / "trakstar")
    proc = procs.start(
        [
            exe(install_dir, "softarm_drivers", "pcc_rig_emulator"),
            "--dynamixel-link",
            str(links[0]),
            "--trakstar-link",
            str(links[1]),
        ],
        ros_env,
        name="pcc_rig_emulator",
    )
    wait_line(procs, proc, "pcc rig ready")
    send([proc], variant)
    assert_clean_exits(procs, {"pcc_rig_emulator": proc})
    assert not any(link.exists() for link in links)  # stop() removes its links
