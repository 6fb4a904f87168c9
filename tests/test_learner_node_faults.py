"""learner_node under attack on the simulated rig (issue 10): a burst of clients, corrupt policy
files, a CPG that is killed, restarted or not connected to the arm.

Its own graph (sim_node on sim time, cpg_node, estimator_node, as conftest's ``graph``), because
these tests kill and restart cpg_node. The policy, the probe and the learners come from tests/conftest.py.
"""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
from pathlib import Path

import numpy as np
import process_tree
import pytest
from graph_support import NS, STARTUP, TIME_SCALE, LearnerFactory, Probe, executable, held_out, target_request

import helpers

try:
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from softarm_interfaces.srv import SetTarget
    from softarm_ros.contract import SERVICE_QOS
except ImportError as exc:
    pytest.fail(f"{exc}: build and source the workspace", pytrace=False)

# conftest's own_learner depends on a fixture named graph: this module's (the restartable CPG) stands
# in for it.


class Graph:
    """sim + estimator, and a cpg_node that tests may kill and restart."""

    def __init__(self, procs: helpers.ProcessManager, install: Path, env: dict[str, str], probe: Probe) -> None:
        self.procs, self.install, self.env, self.probe = procs, install, env, probe
        self.cpg: subprocess.Popen[bytes] | None = None

    def start_cpg(self, *ros_args: str) -> subprocess.Popen[bytes]:
        self.cpg = self.procs.start(
            [
                str(executable(self.install, "softarm_cpg", "cpg_node")),
                "--ros-args",
                "-p",
                "use_sim_time:=true",
                *ros_args,
            ],
            self.env,
        )
        helpers.wait_for(
            lambda: "cpg_node:" in self.procs.output(self.cpg) or self.cpg.poll() is not None,
            STARTUP,
            message=lambda: self.procs.output(self.cpg),
        )
        assert self.cpg.poll() is None, self.procs.output(self.cpg)
        return self.cpg

    def kill_cpg(self) -> None:
        assert self.cpg is not None
        os.killpg(self.cpg.pid, signal.SIGKILL)
        self.cpg.wait(10)
        self.procs.stop(self.cpg)

    def restart_cpg(self, *ros_args: str) -> None:
        if self.cpg is not None and self.cpg.poll() is None:
            self.procs.stop(self.cpg)
        self.start_cpg(*ros_args)


@pytest.fixture(scope="module")
def graph(procs: helpers.ProcessManager, install_dir: Path, env: dict[str, str], probe: Probe) -> Graph:
    g = Graph(procs, install_dir, env, probe)
    procs.start(
        [
            str(executable(install_dir, "softarm_sim", "sim_node")),
            "--ros-args",
            "-p",
            "publish_clock:=true",
            "-p",
            f"time_scale:={TIME_SCALE}",
        ],
        env,
    )
    g.start_cpg()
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
    return g


# --- item 1: every request of a burst is answered ------------------------------------------------
def test_a_burst_of_30_clients_gets_30_answers(
    own_learner: LearnerFactory,
    trained: Path,
    probe: Probe,
    procs: helpers.ProcessManager,
    workspace: dict[str, np.ndarray],
) -> None:
    proc = own_learner(policy_file=trained / "policy.npz", save_on_shutdown=False)
    targets = held_out(workspace, 30)
    # Every client's response reader receives all 30 responses (rmw_fastrtps filters them by
    # request writer in its listener): with the default depth of 10 a starved listener lost the
    # first answers of a loaded run (10 of 30) to the later ones. A client of a burst needs the
    # server's depth too (README, Reliability).
    clients = [
        probe.node.create_client(SetTarget, f"{NS}/learner/set_target", qos_profile=SERVICE_QOS) for _ in targets
    ]
    try:
        for c in clients:
            probe.spin_until(c.service_is_ready, STARTUP, "set_target")
            _until_answered(probe, c, procs, proc)
        # Every one waits for its result, so each pre-empts the one before; half refused (amplitude 5 m).
        reqs = [target_request(t) for t in targets]
        for r in reqs[::2]:
            r.amplitude_z = 5.0
        futures = [c.call_async(r) for c, r in zip(clients, reqs)]
        probe.spin_until(
            lambda: all(f.done() for f in futures),
            120.0,
            lambda: (
                f"{sum(f.done() for f in futures)} of 30 answers (none for burst members "
                f"{[i for i, f in enumerate(futures) if not f.done()]})\n" + procs.output(proc)[-3000:]
            ),
        )
    finally:
        for c in clients:
            probe.node.destroy_client(c)
    answers = [f.result() for f in futures]
    refused = [a for a in answers if a.message.startswith("refused")]
    preempted = [a for a in answers if "pre-empted by" in a.message]
    done = [a for a in answers if a.success]
    print(f"burst of 30: {len(refused)} refused, {len(preempted)} pre-empted, {len(done)} reproduced")
    assert len(refused) == 15 and all("absurd" in a.message for a in refused)
    assert len(preempted) + len(done) == 15 and len(done) >= 1, [a.message for a in answers]
    assert proc.poll() is None


def _until_answered(probe: Probe, client, procs: helpers.ProcessManager, proc: subprocess.Popen[bytes]) -> None:
    """Send ``client`` a request the node refuses at once until one answer comes back.

    service_is_ready is the client's view of discovery; the server's response writer may not yet
    have matched this client's response reader, and rmw_fastrtps then drops the response after
    waiting 100 ms (ros2/rmw_fastrtps#390, #467). The burst starts once every client has had one
    answer, so what it measures is the node, not discovery on a loaded machine."""
    bad = target_request(np.array([0.02, 0.02, 5.0, 1.5, 1.5]))
    tries, wait_s = 15, 2.0
    for _ in range(tries):
        future = client.call_async(bad)
        try:
            probe.spin_until(future.done, wait_s)
        except helpers.WaitTimeout:
            continue  # that answer was lost: ask again
        assert future.result().message.startswith("refused"), future.result().message
        return
    raise AssertionError(
        f"no answer to a fresh set_target client in {tries} tries of {wait_s:g} s\n" + procs.output(proc)[-2000:]
    )


# --- item 2: a corrupt policy leaves the node up ----------------------------------------------------
def test_a_corrupt_policy_leaves_the_node_up_without_one(
    own_learner: LearnerFactory,
    trained: Path,
    tmp_path: Path,
    probe: Probe,
    procs: helpers.ProcessManager,
    workspace: dict[str, np.ndarray],
) -> None:
    good = (trained / "policy.npz").read_bytes()
    path = tmp_path / "policy.npz"
    path.write_bytes(good[: len(good) // 2])  # truncated zip
    proc = own_learner(policy_file=path)
    out = procs.output(proc)
    assert "cannot load policy" in out and "Traceback" not in out, out
    flipped = bytearray(good)
    flipped[len(good) // 3] ^= 0xFF
    path.write_bytes(bytes(flipped))
    resp = probe.trigger("reload_policy")
    assert not resp.success and str(path) in resp.message, resp.message
    assert proc.poll() is None, procs.output(proc)
    refused = probe.set_target(held_out(workspace, 1)[0])
    assert not refused.success and "no policy loaded" in refused.message
    path.write_bytes(good)
    assert probe.trigger("reload_policy").success
    assert probe.set_target(held_out(workspace, 1)[0]).success


# --- item 4: the motion measured must be the action's ------------------------------------------------
def test_a_cpg_not_connected_to_the_arm_fails_the_request(
    graph: Graph,
    own_learner: LearnerFactory,
    trained: Path,
    probe: Probe,
    procs: helpers.ProcessManager,
    workspace: dict[str, np.ndarray],
) -> None:
    """cpg_node confirms every action, but its commands go nowhere: the simulator runs free with a
    still arm, which the estimator reports as settled."""
    graph.restart_cpg("-r", "cpg/command:=cpg/command_to_nowhere", "-r", "cpg/trajectory:=cpg/trajectory_to_nowhere")
    try:
        proc = own_learner(policy_file=trained / "policy.npz", iteration_timeout_s=6.0, save_on_shutdown=False)
        resp = probe.set_target(held_out(workspace, 1)[0], timeout=60.0)
        print(f"unconnected CPG: {resp.message}")
        assert not resp.success and "peak-to-peak" in resp.message, resp.message + procs.output(proc)[-2000:]
    finally:
        graph.restart_cpg()


def test_a_killed_cpg_node_fails_the_request_and_a_restarted_one_serves(
    graph: Graph,
    own_learner: LearnerFactory,
    trained: Path,
    probe: Probe,
    procs: helpers.ProcessManager,
    workspace: dict[str, np.ndarray],
) -> None:
    t = held_out(workspace, 1)[0]
    proc = own_learner(policy_file=trained / "policy.npz", iteration_timeout_s=6.0, save_on_shutdown=False)
    first = probe.set_target(t)
    assert first.success, first.message
    graph.kill_cpg()
    try:
        _request_with_a_dead_cpg(probe, procs, proc, t)
    finally:
        graph.start_cpg()
    again = probe.set_target(t, timeout=60.0)
    assert again.success and again.error == pytest.approx(first.error, abs=0.02), (again.message, first.error)


def _request_with_a_dead_cpg(probe: Probe, procs: helpers.ProcessManager, proc, t: np.ndarray) -> None:
    # A subscriber stays on cpg/params (as a dead participant does until its lease runs out): the
    # request gets past "no subscriber", and cpg_node's last /parameter_events hold this very action.
    lingering = probe.node.create_subscription(Float64MultiArray, f"{NS}/cpg/params", lambda _m: None, 10)
    try:
        resp = probe.set_target(t, timeout=60.0)
    finally:
        probe.node.destroy_subscription(lingering)
    print(f"killed CPG: {resp.message}")
    assert not resp.success and "did not confirm" in resp.message, resp.message + procs.output(proc)[-2000:]


def test_a_cpg_restarted_mid_session_never_yields_a_still_arm_iteration(
    graph: Graph,
    own_learner: LearnerFactory,
    trained: Path,
    probe: Probe,
    procs: helpers.ProcessManager,
    workspace: dict[str, np.ndarray],
) -> None:
    t = held_out(workspace, 3)[2]
    proc = own_learner(policy_file=trained / "policy.npz", iteration_timeout_s=6.0, save_on_shutdown=False)
    future = probe.call_async(
        SetTarget, f"{NS}/learner/set_target", target_request(t, "learn", max_iterations=6, tolerance=1e-9)
    )
    probe.spin_until(
        lambda: any(p["iteration"] == "1" and p.get("state") == "running" for p in probe.progress),
        60.0,
        "the first iteration",
    )
    graph.kill_cpg()
    graph.start_cpg()  # starts from its default parameters (amplitudes 0): a still arm
    probe.spin_until(future.done, 120.0, "the learn request's answer")
    resp = future.result()
    errors = [float(p["error"]) for p in probe.progress if p["error"] != "nan"]
    print(f"CPG restarted mid-session: {resp.message}; iteration errors {np.round(errors, 3).tolist()}")
    assert max(errors) < 2.0, errors  # a motionless arm's error is ~4
    # A failure names its kind: cpg_node unconfirmed, the arm still, or (sim_node runs in lock-step
    # with the CPG's commands, so sim time stalls until the restarted CPG is up) a stale clock.
    assert resp.success or re.search(r"cpg_node|\b(still|stale): ", resp.message), resp.message
    assert proc.poll() is None
    assert math.isfinite(resp.error) or not resp.success


# The arm follows each command sim_node's command_delay_s (0.1 s) after its stamp, and the motion
# check's still tail is a tenth of the CPG's 1 s period: features stamped later than that after the
# CPG's last command describe a window with no CPG driving the arm.
ARM_FOLLOWS_S = 0.1
STILL_TAIL_S = 0.1


def test_a_cpg_killed_mid_trial_yields_no_iteration_after_the_kill(
    graph: Graph,
    own_learner: LearnerFactory,
    trained: Path,
    probe: Probe,
    procs: helpers.ProcessManager,
    workspace: dict[str, np.ndarray],
) -> None:
    """cpg_node dies by SIGKILL inside a learn trial's dead time: the arm holds its last command and
    the simulator's clock runs on. No features of a window after the kill may count as an iteration,
    however late joint_states arrive, and the request fails saying the arm is still (or stale)."""
    commands: list[int] = []  # cpg/command stamps, sim ns: when the CPG was alive
    sub = probe.node.create_subscription(
        JointState,
        f"{NS}/cpg/command",
        lambda m: commands.append(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec),
        1000,
    )
    t = held_out(workspace, 3)[1]
    proc = own_learner(policy_file=trained / "policy.npz", iteration_timeout_s=6.0, save_on_shutdown=False)
    try:
        future = probe.call_async(
            SetTarget, f"{NS}/learner/set_target", target_request(t, "learn", max_iterations=20, tolerance=1e-9)
        )
        probe.spin_until(
            lambda: any(p["iteration"] == "1" and p.get("state") == "running" for p in probe.progress),
            60.0,
            "the first iteration",
        )
        # Half way through the next trial's 2 s dead time (sim time, as the CPG stamps it), with a
        # CPU hog beside the rig: joint_states then lag the features (the case that once counted).
        with process_tree.cpu_hog(seconds=300):
            probe.spin_until(lambda: commands, 30.0, "cpg/command")
            kill_after = commands[-1] + 1_000_000_000
            probe.spin_until(lambda: commands[-1] >= kill_after, 30.0, "sim time 1 s into the next trial")
            graph.kill_cpg()
            probe.spin_until(future.done, 120.0, "the learn request's answer")
    finally:
        probe.node.destroy_subscription(sub)
        graph.start_cpg()
    resp = future.result()
    last_command_s = max(commands) / 1e9
    stamps = [float(x) for x in re.findall(r"trial measured: features stamped (\S+) s", procs.output(proc))]
    errors = [float(p["error"]) for p in probe.progress if p["error"] != "nan"]
    print(
        f"CPG killed mid-trial (last command {last_command_s:.3f} s): {resp.message}; measured stamps "
        f"{np.round(stamps, 3).tolist()}; iteration errors {np.round(errors, 3).tolist()}"
    )
    assert stamps, procs.output(proc)[-2000:]
    late = [x for x in stamps if x > last_command_s + ARM_FOLLOWS_S + STILL_TAIL_S]
    assert not late, f"features after the CPG died counted: {late} (last command {last_command_s:.3f} s)"
    assert max(errors) < 2.0, errors  # a motionless arm's error is ~4
    assert not resp.success and re.search(r"\b(still|stale): ", resp.message), resp.message
    assert proc.poll() is None
