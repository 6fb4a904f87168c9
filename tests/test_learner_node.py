"""learner_node in the running node graph on the simulated rig, seen only through ROS.

One graph per module, each node its own process from ros_ws/install: sim_node owns simulated
time (publish_clock, time_scale 5), cpg_node, estimator_node and learner_node run on
use_sim_time, so every settle wait runs several times faster than real time. The policy is
trained once per module by ``softarm-experiment --quick --epochs 2`` (~20 s, generalisation
error ~0.03). Learner processes: one shared by the reproduce, refusal, progress and
pre-emption tests, one for learning and saving, one started without a policy.
"""

from __future__ import annotations

import math
import shutil
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

import helpers
from softarm_core.layout import ModuleGeometry
from softarm_cpg.network import CPGConfig
from softarm_learner.policy import Policy
from softarm_learner.reward import error
from softarm_sim.plant import ExactPlant

pytestmark = pytest.mark.graph

try:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticStatus
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    from std_srvs.srv import Trigger

    from softarm_interfaces.srv import SetTarget
except ImportError as exc:  # not a skip: these tests must run wherever the workspace is built
    pytest.fail(
        f"{exc}: build and source the workspace (bash scripts/setup_env.sh, then "
        "source .venv/bin/activate && source ros_ws/install/setup.bash)",
        pytrace=False,
    )

NS = "/softarm"
STARTUP = 30.0  # s, generous: rclpy start-up of several processes on a loaded 2-core machine
TIME_SCALE = 5.0
SETTLE_S = 2.0  # learner settle_time_s (sim seconds)
FREQUENCY_HZ = 1.0  # the CPG and estimator frequency of this graph (the nodes' default)
FINAL = ("reproduced", "converged", "budget exhausted", "pre-empted", "failed")


def executable(install: Path, package: str, name: str) -> Path:
    path = install / package / "lib" / package / name
    if not path.is_file():
        pytest.fail(f"{path} missing: rebuild with `bash scripts/setup_env.sh`")
    return path


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory, install_dir: Path, env: dict[str, str]) -> Path:
    """A policy from the batch experiment (the console script), with its workspace."""
    out = tmp_path_factory.mktemp("experiment")
    cmd = [
        str(executable(install_dir, "softarm_learner", "softarm-experiment")),
        "--quick",
        "--epochs",
        "2",
        "--out",
        str(out),
        "--no-plots",
        "--no-progress",
        "--seed",
        "3",
    ]
    run = subprocess.run(cmd, check=False, env=env, capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stdout + run.stderr
    return out


@pytest.fixture(scope="module")
def workspace(trained: Path) -> dict[str, np.ndarray]:
    with np.load(trained / "workspace.npz") as ws:
        return {k: ws[k] for k in ws.files}


@pytest.fixture(scope="module")
def procs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[helpers.ProcessManager]:
    manager = helpers.ProcessManager(tmp_path_factory.mktemp("logs"))
    yield manager
    manager.stop_all()


class Probe:
    """The test's own rclpy node: service calls, topic capture, spinning."""

    def __init__(self) -> None:
        rclpy.init()
        self.node = rclpy.create_node("softarm_learner_test")
        self.progress: list[dict[str, str]] = []
        self.node.create_subscription(DiagnosticStatus, f"{NS}/learner/progress", self._on_progress, 100)
        self.clients: dict[str, object] = {}

    def _on_progress(self, msg: DiagnosticStatus) -> None:
        self.progress.append({kv.key: kv.value for kv in msg.values} | {"_message": msg.message})

    def spin_until(self, predicate: Callable[[], object], timeout: float, message: str = "") -> object:
        return helpers.spin_until(self.node, predicate, timeout, message)

    def client(self, srv_type: type, name: str):
        if name not in self.clients:
            self.clients[name] = self.node.create_client(srv_type, name)
        c = self.clients[name]
        self.spin_until(c.service_is_ready, STARTUP, f"service {name}")
        return c

    def call_async(self, srv_type: type, name: str, request: object):
        return self.client(srv_type, name).call_async(request)

    def call(self, srv_type: type, name: str, request: object, timeout: float = 60.0):
        future = self.call_async(srv_type, name, request)
        self.spin_until(future.done, timeout, f"response from {name}")
        return future.result()

    def set_target(self, target: np.ndarray, mode: str = "", timeout: float = 60.0, **fields) -> SetTarget.Response:
        return self.call(SetTarget, f"{NS}/learner/set_target", target_request(target, mode, **fields), timeout)

    def trigger(self, name: str) -> Trigger.Response:
        return self.call(Trigger, f"{NS}/learner/{name}", Trigger.Request())

    def progress_of(self, request_id: int) -> list[dict[str, str]]:
        return [p for p in self.progress if p.get("request") == str(request_id)]

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown()


def target_request(
    target: np.ndarray, mode: str = "", *, wait: bool = True, max_iterations: int = 0, tolerance: float = 0.0
) -> SetTarget.Request:
    ax, ay, az, pyx, pzx = (float(v) for v in target)
    return SetTarget.Request(
        amplitude_x=ax,
        amplitude_y=ay,
        amplitude_z=az,
        phase_yx=pyx,
        phase_zx=pzx,
        mode=mode,
        max_iterations=max_iterations,
        tolerance=tolerance,
        wait=wait,
    )


def request_id(message: str) -> int:
    # "accepted as request #7; ..." → 7
    return int(message.split("request #", 1)[1].split(";")[0].split()[0])


@pytest.fixture(scope="module")
def probe() -> Iterator[Probe]:
    if rclpy.ok():
        pytest.fail("rclpy is already initialised: a previous test did not shut it down")
    p = Probe()
    yield p
    p.close()


@pytest.fixture(scope="module")
def graph(procs: helpers.ProcessManager, install_dir: Path, env: dict[str, str], probe: Probe) -> None:
    """sim + cpg + estimator on sim time; returns once CPG commands move the simulated arm."""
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


LearnerFactory = Callable[..., object]


@pytest.fixture(scope="module")
def start_learner(procs: helpers.ProcessManager, install_dir: Path, env: dict[str, str]) -> LearnerFactory:
    """Start a learner_node with the package's YAML plus overrides; returns the Popen."""
    yaml = install_dir / "softarm_learner" / "share" / "softarm_learner" / "config" / "learner.yaml"
    assert yaml.is_file()

    def start(**params: object):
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
) -> Iterator[object]:
    """The shared learner on the trained policy (its saves go to a scratch file); stopped after
    its class, because two learners would fight over cpg/params."""
    scratch = tmp_path_factory.mktemp("shared") / "policy.npz"
    proc = start_learner(policy_file=trained / "policy.npz", save_file=scratch)
    yield proc
    procs.stop(proc)


@pytest.fixture
def own_learner(
    graph: None, start_learner: LearnerFactory, procs: helpers.ProcessManager, probe: Probe
) -> Iterator[LearnerFactory]:
    """start_learner for one test; what it started is stopped at the end of the test."""
    started = []

    def start(**params: object):
        started.append(start_learner(**params))
        return started[-1]

    probe.progress.clear()
    yield start
    for proc in started:
        code = procs.stop(proc)
        tail = "\n".join(procs.output(proc).splitlines()[-40:])
        print(f"--- learner_node (pid {proc.pid}, exit {code}) ---\n{tail}")  # shown when the test failed


def held_out(workspace: dict[str, np.ndarray], n: int) -> np.ndarray:
    return workspace["features"][workspace["test"][:n]]


# ================================================================== the shared learner


class TestSharedLearner:
    """reproduce, refusals, progress and pre-emption on one learner process."""

    def test_reproduce_held_out_targets_through_the_graph(
        self, learner, probe: Probe, procs: helpers.ProcessManager, trained: Path, workspace: dict[str, np.ndarray]
    ) -> None:
        policy = Policy.load(trained / "policy.npz")
        targets = held_out(workspace, 12)
        errors, walls = [], []
        probe.client(SetTarget, f"{NS}/learner/set_target")  # discovery is not what is timed here
        for t in targets:
            start = time.monotonic()
            resp = probe.set_target(t)
            walls.append(time.monotonic() - start)
            assert resp.success, resp.message + "\n" + procs.output(learner)
            assert resp.iterations == 1 and resp.message.startswith("reproduced")
            np.testing.assert_allclose(resp.cpg_params, policy.predict(t), rtol=1e-9)  # the mean, no noise
            assert np.all(np.isfinite(resp.achieved))
            assert resp.error == pytest.approx(float(error(t, np.array(resp.achieved), policy.amplitude_ranges)))
            errors.append(resp.error)
        print(
            f"reproduce: mean error {np.mean(errors):.4f} over {len(errors)} held-out targets, "
            f"wall per request median {np.median(walls):.2f} s (max {max(walls):.2f} s)"
        )
        assert np.mean(errors) <= 0.15, errors
        # The settle wait is SETTLE_S of sim time, then one period of lock-in data: waits on the wall
        # clock could not answer in less than both in wall time; waits that follow /clock do, even
        # when a loaded machine runs sim time only a few times faster than real time.
        assert np.median(walls) < SETTLE_S + 1.0 / FREQUENCY_HZ, walls

    @pytest.mark.parametrize(
        ("overrides", "reason"),
        [
            ({"amplitude_x": math.nan}, "finite"),
            ({"phase_zx": math.inf}, "finite"),
            ({"amplitude_y": -0.002}, ">= 0"),
            ({"amplitude_z": 5.0}, "absurd"),
            ({"amplitude_x": 0.5}, "outside what the policy knows"),
            ({"mode": "dance"}, "unknown mode"),
        ],
    )
    def test_refusals_and_the_node_keeps_serving(
        self,
        learner,
        probe: Probe,
        procs: helpers.ProcessManager,
        workspace: dict[str, np.ndarray],
        overrides: dict,
        reason: str,
    ) -> None:
        t = held_out(workspace, 1)[0]
        req = target_request(t)
        for k, v in overrides.items():
            setattr(req, k, v)
        resp = probe.call(SetTarget, f"{NS}/learner/set_target", req)
        assert not resp.success and resp.message.startswith("refused") and reason in resp.message, resp.message
        assert resp.iterations == 0
        assert learner.poll() is None, procs.output(learner)
        again = probe.set_target(t)
        assert again.success, again.message

    def test_wait_false_returns_at_once_and_progress_appears(
        self, learner, probe: Probe, workspace: dict[str, np.ndarray]
    ) -> None:
        t = held_out(workspace, 2)[1]
        start = time.monotonic()
        resp = probe.set_target(t, "learn", wait=False, max_iterations=3, tolerance=1e-6)
        answered = time.monotonic() - start
        assert resp.success and resp.message.startswith("accepted"), resp.message
        assert resp.iterations == 0
        rid = request_id(resp.message)
        done = probe.spin_until(
            lambda: [p for p in probe.progress_of(rid) if p["state"] in FINAL], 60.0, f"request #{rid} to finish"
        )
        final = done[-1]
        print(f"wait=false answered in {answered:.3f} s; 3 learn iterations took {time.monotonic() - start:.2f} s")
        assert final["state"] == "budget exhausted" and final["iteration"] == "3", final
        iterations = {p["iteration"] for p in probe.progress_of(rid)}
        assert {"1", "2", "3"} <= iterations
        for key in ("target", "mode", "iteration", "error", "sigma", "action", "state"):
            assert key in final
        assert final["mode"] == "learn" and math.isfinite(float(final["error"])) and float(final["sigma"]) > 0

    def test_a_second_request_preempts_the_first(self, learner, probe: Probe, workspace: dict[str, np.ndarray]) -> None:
        first_target, second_target = held_out(workspace, 4)[2:4]
        # A long learn request waiting for its result: its service call blocks in the learner...
        first = probe.call_async(
            SetTarget,
            f"{NS}/learner/set_target",
            target_request(first_target, "learn", max_iterations=100000, tolerance=1e-9),
        )
        running = probe.spin_until(
            lambda: [p for p in probe.progress if p.get("max_iterations") == "100000" and p["iteration"] == "1"],
            60.0,
            "the long request to run an iteration",
        )
        rid = int(running[0]["request"])
        # ... and a second request still gets through and takes over.
        start = time.monotonic()
        second = probe.set_target(second_target)
        assert second.success and f"pre-empted request #{rid}" in second.message, second.message
        probe.spin_until(first.done, 10.0, "the pre-empted request's response")
        old = first.result()
        print(f"pre-empting reproduce request answered in {time.monotonic() - start:.2f} s")
        assert not old.success and "pre-empted by request" in old.message, old.message
        assert old.iterations >= 1
        assert probe.spin_until(lambda: any(p["state"] == "pre-empted" for p in probe.progress_of(rid)), 5.0)

    def test_a_graph_that_never_settles_fails_the_request_not_the_node(
        self, learner, probe: Probe, workspace: dict[str, np.ndarray]
    ) -> None:
        # Parameters are read per request: a dead time far beyond the wall-clock safety net.
        set_params(probe, settle_time_s=600.0, iteration_timeout_s=1.0)
        t = held_out(workspace, 1)[0]
        try:
            start = time.monotonic()
            resp = probe.set_target(t)
            assert time.monotonic() - start < 10.0
            assert not resp.success and resp.message.startswith("failed") and "within 1 s" in resp.message, resp.message
        finally:
            set_params(probe, settle_time_s=SETTLE_S, iteration_timeout_s=30.0)
        assert probe.set_target(t).success


def set_params(probe: Probe, **values: float) -> None:
    req = SetParameters.Request(
        parameters=[
            Parameter(name=k, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(v)))
            for k, v in values.items()
        ]
    )
    resp = probe.call(SetParameters, f"{NS}/learner_node/set_parameters", req)
    assert all(r.successful for r in resp.results), [r.reason for r in resp.results]


# ================================================================== learning and saving


def test_learn_improves_a_poor_target_and_policies_are_saved(
    own_learner: LearnerFactory,
    trained: Path,
    tmp_path: Path,
    probe: Probe,
    procs: helpers.ProcessManager,
    workspace: dict[str, np.ndarray],
) -> None:
    # Perturb the trained policy: every actor output halfway back to the centre of the box.
    policy = Policy.load(trained / "policy.npz")
    policy.agent.actor_weights[:] = 0.5 * policy.agent.actor_weights + 0.25
    perturbed, saved = tmp_path / "perturbed.npz", tmp_path / "saved.npz"
    policy.save(perturbed)
    # Rate 0.3: with it, 20 iterations cut this error to <= 0.5x for 16 of 16 exploration seeds
    # offline (exact plant); the node's default 0.2 is gentler on a policy that is mostly right.
    proc = own_learner(policy_file=perturbed, save_file=saved, learning_rate=0.3)
    # The held-out target the perturbed policy fits worst (predicted with the exact steady
    # state; what counts below is measured through the graph).
    targets = held_out(workspace, 40)
    exact = ExactPlant(CPGConfig(frequency_hz=1.0), ModuleGeometry())
    t = targets[int(np.argmax(error(targets, exact.measure(policy.predict(targets)), policy.amplitude_ranges)))]
    before = probe.set_target(t)
    assert before.success, before.message + procs.output(proc)
    start = time.monotonic()
    learned = probe.set_target(t, "learn", max_iterations=20, tolerance=0.03, timeout=120.0)
    learn_wall = time.monotonic() - start
    assert learned.success, learned.message + procs.output(proc)
    assert 1 <= learned.iterations <= 20
    after = probe.set_target(t)
    print(
        f"learn: reproduce error {before.error:.3f} -> {after.error:.3f} after {learned.iterations} "
        f"iterations in {learn_wall:.1f} s wall ({learned.message})"
    )
    assert after.error < 0.7 * before.error, (before.error, after.error, learned.message)

    resp = probe.trigger("save_policy")
    assert resp.success and str(saved) in resp.message, resp.message
    loaded = Policy.load(saved)
    assert not np.allclose(loaded.agent.actor_weights, policy.agent.actor_weights)  # it learned
    np.testing.assert_allclose(loaded.predict(t), after.cpg_params, rtol=1e-9)
    assert not list(tmp_path.glob(".saved.npz.*"))  # atomic save leaves no temporary behind

    # Learn a little more, then stop the node: it saves on shutdown.
    more = probe.set_target(t, "learn", max_iterations=2, tolerance=1e-9)
    assert more.success, more.message
    mtime = saved.stat().st_mtime_ns
    assert procs.stop(proc) == 0, procs.output(proc)
    assert "saved policy" in procs.output(proc) and saved.stat().st_mtime_ns > mtime
    assert not np.array_equal(Policy.load(saved).agent.actor_weights, loaded.agent.actor_weights)


def test_without_a_policy_requests_are_refused_until_reload(
    own_learner: LearnerFactory,
    trained: Path,
    tmp_path: Path,
    probe: Probe,
    procs: helpers.ProcessManager,
    workspace: dict[str, np.ndarray],
) -> None:
    path = tmp_path / "later.npz"
    proc = own_learner(policy_file=path)
    t = held_out(workspace, 1)[0]
    resp = probe.set_target(t)
    assert not resp.success and "no policy loaded" in resp.message, resp.message
    assert "no policy file at" in procs.output(proc)
    assert not probe.trigger("save_policy").success

    path.write_bytes(b"not a policy")
    bad = probe.trigger("reload_policy")
    assert not bad.success and "not a readable policy" in bad.message, bad.message
    assert not probe.set_target(t).success

    shutil.copy(trained / "policy.npz", path)
    good = probe.trigger("reload_policy")
    assert good.success and "loaded policy" in good.message, good.message
    resp = probe.set_target(t)
    assert resp.success, resp.message
    assert procs.stop(proc) == 0
    assert "saved policy" not in procs.output(proc)  # nothing learned, nothing written
