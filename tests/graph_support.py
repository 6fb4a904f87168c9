"""The node graph seen through ROS, for the graph tests: the shared names, the test's own probe
node, request builders, and the graph over a swappable back end (docs/DESIGN.md §10: the
simulator publishes and subscribes exactly what the two drivers do), for tests that run one check
against either.

Back ends: ``sim`` (sim_node) or ``rig`` (pcc_rig_emulator + tracker_node + motor_node on its
ptys). Above them the same cpg_node, estimator_node and learner_node command lines, all on the
wall clock (the drivers cannot use sim time, so the simulator runs in real time too and the
upper graph is started identically). The fixtures built on these (the trained policy, the probe,
the simulated rig on sim time, learners) are in tests/conftest.py.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest

import helpers

try:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger

    from softarm_interfaces.srv import SetTarget
except ImportError as exc:  # not a skip: these tests must run wherever the workspace is built
    pytest.fail(
        f"{exc}: build and source the workspace (bash scripts/setup_env.sh, then "
        "source .venv/bin/activate && source ros_ws/install/setup.bash)",
        pytrace=False,
    )
from softarm_core.layout import ArmLayout, ModuleGeometry
from softarm_cpg.network import CPGConfig
from softarm_learner.policy import Policy
from softarm_learner.reward import error
from softarm_sim.fidelity import KINEMATIC
from softarm_sim.pcc import tip_pose
from softarm_sim.plant import ExactPlant

NS = "/softarm"
STARTUP = 30.0  # s, generous: rclpy start-up of several processes on a loaded 2-core machine
TIME_SCALE = 5.0  # sim seconds per wall second of the simulated rig on sim time
SETTLE_S = 2.0  # learner settle_time_s (the package default): sim seconds on sim time, else wall seconds
FREQUENCY_HZ = 1.0  # the CPG and estimator frequency of the graphs (the nodes' default)
FINAL = ("reproduced", "converged", "budget exhausted", "pre-empted", "failed")
LearnerFactory = Callable[..., subprocess.Popen[bytes]]


def executable(install: Path, package: str, name: str) -> Path:
    path = install / package / "lib" / package / name
    if not path.is_file():
        pytest.fail(f"{path} missing: rebuild with `bash scripts/setup_env.sh`")
    return path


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


def held_out(workspace: dict[str, np.ndarray], n: int) -> np.ndarray:
    """The first ``n`` held-out targets of the trained policy's workspace."""
    return workspace["features"][workspace["test"][:n]]


BACKENDS = ("sim", "rig", "twin")  # twin: sim_node with fidelity twin (the MuJoCo physics twin)
JOINTS = ["tendon_1", "tendon_2", "tendon_3"]
MAX_MEAN_ERROR = 0.15  # the criterion of the simulator-only test in test_learner_node.py
# The emulated servos lag the goal by 20 ms (first order) and the emulated tracker adds 0.3 mm of
# white noise (the realistic preset's noise, softarm_sim/fidelity.py), so the rig is not the ideal
# kinematic model the policy was trained on. (With the preset's 50 ms lag the reproduce error
# rises to ~0.11, exactly as the closed-form steady state predicts: that is the policy's gap, not
# the graph's.)
RIG_LAG_S = 0.02
RIG_NOISE_M = 0.0003
ACTUATOR_LAG_S = {"sim": 0.0, "rig": RIG_LAG_S, "twin": 0.0}  # sim_node runs its default kinematic preset
# The twin is not PCC: its servos have finite stiffness (joint_states within ~0.8 mm of the command)
# and its quasi-static tip is ~0.8 mm / 0.3 deg from PCC's at STATIC_X (bench_twin.py); the bounds
# of check_static_pose for it, measured with margin.
TWIN_STATIC_TOL = {"pos_tol": 2e-3, "angle_tol_deg": 1.0, "joint_tol": 2e-3}
PREDICTION_TOL = 0.02  # |measured - predicted| error per target, on sim time
# The emulated rigs run on the wall clock (the drivers' control loop and the tracker's stream):
# a starved machine adds lag and jitter, 0.06 against a predicted 0.023 seen at load 8 with three
# test workers. A still arm (~4), a wrong tendon map or frame (> 0.3) is still far outside.
WALL_CLOCK_PREDICTION_TOL = 0.05


def config(install: Path, package: str, name: str) -> Path:
    path = install / package / "share" / package / "config" / name
    assert path.is_file(), f"{path} missing: rebuild with `bash scripts/setup_env.sh`"
    return path


def _wait_line(procs: helpers.ProcessManager, proc: subprocess.Popen[bytes], text: str) -> None:
    helpers.wait_for(
        lambda: text in procs.output(proc) or proc.poll() is not None,
        STARTUP,
        message=lambda: f"{text!r} from {proc.args[0]}:\n" + procs.output(proc),
    )
    assert proc.poll() is None, procs.output(proc)


def start_backend(
    kind: str, procs: helpers.ProcessManager, install: Path, env: dict[str, str], tmp: Path, modules: int = 1
) -> list[subprocess.Popen[bytes]]:
    """What owns tracker/pose and joint_states and consumes cpg/command, for an arm of ``modules``
    modules (3N tendons, motors)."""
    if kind in ("sim", "twin"):
        fidelity = "twin" if kind == "twin" else "kinematic"
        return [
            procs.start(
                [
                    str(executable(install, "softarm_sim", "sim_node")),
                    "--ros-args",
                    "-p",
                    f"modules:={modules}",
                    "-p",
                    f"fidelity:={fidelity}",
                ],
                env,
            )
        ]
    if kind != "rig":
        raise ValueError(f"unknown back end {kind!r}")
    motor_yaml = config(install, "softarm_drivers", "motor.yaml")
    tracker_yaml = config(install, "softarm_drivers", "tracker.yaml")
    dxl, trakstar = tmp / "dxl", tmp / "trakstar"
    # The emulator reads the nodes' own parameter files: one tendon map, one static transform.
    rig = procs.start(
        [
            str(executable(install, "softarm_drivers", "pcc_rig_emulator")),
            "--dynamixel-link",
            str(dxl),
            "--trakstar-link",
            str(trakstar),
            "--motor-params",
            str(motor_yaml),
            "--tracker-params",
            str(tracker_yaml),
            "--lag",
            str(RIG_LAG_S),
            "--tracker-noise",
            str(RIG_NOISE_M),
            "--modules",
            str(modules),
        ],
        env,
    )
    _wait_line(procs, rig, "pcc rig ready")
    tracker = procs.start(
        [
            str(executable(install, "softarm_drivers", "tracker_node")),
            "--ros-args",
            "--params-file",
            str(tracker_yaml),
            "-p",
            f"port:={trakstar}",
        ],
        env,
    )
    motor = procs.start(
        [
            str(executable(install, "softarm_drivers", "motor_node")),
            "--ros-args",
            "--params-file",
            str(motor_yaml),
            "-p",
            f"port:={dxl}",
            "-p",
            f"modules:={modules}",
        ],
        env,
    )
    return [rig, tracker, motor]


def start_upper_graph(
    procs: helpers.ProcessManager,
    install: Path,
    env: dict[str, str],
    policy_file: Path,
    save_file: Path,
    modules: int = 1,
) -> subprocess.Popen[bytes]:
    """cpg + estimator + learner, the same command lines for every back end; returns the learner
    once it is ready."""
    procs.start([str(executable(install, "softarm_cpg", "cpg_node")), "--ros-args", "-p", f"modules:={modules}"], env)
    procs.start(
        [str(executable(install, "softarm_estimator", "estimator_node")), "--ros-args", "-p", "publish_rate_hz:=20.0"],
        env,
    )
    learner = procs.start(
        [
            str(executable(install, "softarm_learner", "learner_node")),
            "--ros-args",
            "--params-file",
            str(config(install, "softarm_learner", "learner.yaml")),
            "-p",
            f"policy_file:={policy_file}",
            "-p",
            f"save_file:={save_file}",
            "-p",
            "seed:=1",
            "-p",
            f"settle_time_s:={SETTLE_S}",
            "-p",
            f"modules:={modules}",
        ],
        env,
    )
    _wait_line(procs, learner, "learner_node ready")
    return learner


def assert_one_back_end(probe: Probe) -> None:
    """Exactly one publisher of each back-end topic: a second one means another graph shares this
    DDS domain (e.g. a parallel test session whose pid-derived ROS_DOMAIN_ID collides)."""
    for topic in (f"{NS}/tracker/pose", f"{NS}/joint_states"):
        n = probe.node.count_publishers(topic)
        assert n == 1, (
            f"{n} publishers of {topic} on ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')}: another "
            "graph shares the domain; rerun with SOFTARM_TEST_ROS_DOMAIN_ID set to a free id"
        )


def check_static_pose(
    probe: Probe,
    x: Sequence[float],
    geometry: ModuleGeometry | ArmLayout = ModuleGeometry(),
    pos_tol: float = 5e-4,
    angle_tol_deg: float = 0.5,
    joint_tol: float = 2e-5,
) -> tuple[float, float]:
    """Hold tendon command ``x`` on cpg/command (before cpg_node runs), wait for joint_states to
    reach it, and compare the mean reported tip pose with the PCC model at ``x``: the tendon map,
    winding directions, static transform and quaternion order all in one (3N tendons for an
    ArmLayout ``geometry`` of N modules). Returns the position (m) and orientation (deg) errors."""
    x = np.asarray(x, dtype=float)
    node = probe.node
    pub = node.create_publisher(JointState, f"{NS}/cpg/command", 10)
    joints: list[np.ndarray] = []
    poses: list[tuple[float, np.ndarray, np.ndarray]] = []

    def on_pose(m: PoseStamped) -> None:
        p, o = m.pose.position, m.pose.orientation
        poses.append((time.monotonic(), np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w])))

    subs = [
        node.create_subscription(JointState, f"{NS}/joint_states", lambda m: joints.append(np.array(m.position)), 10),
        node.create_subscription(PoseStamped, f"{NS}/tracker/pose", on_pose, 100),
    ]

    def send() -> None:
        msg = JointState(
            name=[f"tendon_{j}" for j in range(1, len(x) + 1)], position=x.tolist(), velocity=[0.0] * len(x)
        )
        msg.header.stamp = node.get_clock().now().to_msg()
        pub.publish(msg)

    timer = node.create_timer(0.02, send)  # steady commands, or the motor driver's watchdog holds
    try:
        probe.spin_until(lambda: pub.get_subscription_count() > 0, STARTUP, "a cpg/command subscriber")
        probe.spin_until(
            lambda: joints and np.allclose(joints[-1], x, atol=joint_tol),
            STARTUP,
            lambda: f"joint_states to reach {x} (last {joints[-1:]})",
        )
        reached = time.monotonic() + 0.3  # the servo lag and the tracker's latency
        probe.spin_until(lambda: sum(t > reached for t, _, _ in poses) >= 20, STARTUP, "tracker poses")
    finally:
        node.destroy_timer(timer)
        for s in subs:
            node.destroy_subscription(s)
        node.destroy_publisher(pub)
    assert_one_back_end(probe)
    late = [(p, q) for t, p, q in poses if t > reached]
    got_p = np.mean([p for p, _ in late], axis=0)
    want_p, want_q = tip_pose(x, geometry)
    dot = min(1.0, abs(float(np.dot(late[-1][1], want_q))))
    pos_err, ang_err = float(np.linalg.norm(got_p - want_p)), math.degrees(2.0 * math.acos(dot))
    assert pos_err < pos_tol and ang_err < angle_tol_deg, (got_p, want_p, late[-1][1], want_q)
    return pos_err, ang_err


def predicted_errors(policy: Policy, targets: np.ndarray, actuator_lag_s: float) -> np.ndarray:
    """The errors the exact steady state of the PCC arm (the policy's layout, with this actuator
    lag) gives the policy's actions: what a correct graph must measure."""
    plant = ExactPlant(
        CPGConfig(frequency_hz=1.0), policy.layout, dataclasses.replace(KINEMATIC, actuator_lag_s=actuator_lag_s)
    )
    return error(targets, plant.measure(policy.predict(targets)), policy.amplitude_ranges)


def reproduce_targets(
    probe: Probe, policy_file: Path, targets: np.ndarray, actuator_lag_s: float, wall_clock: bool = False
) -> tuple[list[float], np.ndarray]:
    """THE check, the same for every back end: a reproduce request per target through
    learner/set_target; each must succeed with one noiseless policy step and a consistent error,
    the mean error must be <= MAX_MEAN_ERROR, and each error must be the one the closed-form
    steady state predicts for the arm (``actuator_lag_s`` is the only thing a back end tells; a
    ``wall_clock`` rig gets WALL_CLOCK_PREDICTION_TOL). Returns the measured and predicted errors."""
    policy = Policy.load(policy_file)
    errors = []
    for t in targets:
        resp = probe.set_target(t)
        assert resp.success, resp.message
        assert resp.iterations == 1 and resp.message.startswith("reproduced"), resp.message
        np.testing.assert_allclose(resp.cpg_params, policy.predict(t), rtol=1e-9)  # the mean, no noise
        assert np.all(np.isfinite(resp.achieved))
        assert resp.error == pytest.approx(float(error(t, np.array(resp.achieved), policy.amplitude_ranges)))
        errors.append(float(resp.error))
    assert_one_back_end(probe)
    predicted = predicted_errors(policy, targets, actuator_lag_s)
    assert np.mean(errors) <= MAX_MEAN_ERROR, errors
    np.testing.assert_allclose(errors, predicted, atol=WALL_CLOCK_PREDICTION_TOL if wall_clock else PREDICTION_TOL)
    return errors, predicted


DRIVER_DIAGNOSTICS = ("softarm/tracker_node: trakSTAR", "softarm/motor_node: dynamixel bus")


def driver_diagnostics(probe: Probe, timeout: float = 5.0) -> dict[str, tuple[int, dict[str, str]]]:
    """The next /diagnostics status of each driver: name -> (level, values)."""
    seen: dict[str, tuple[int, dict[str, str]]] = {}

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name in DRIVER_DIAGNOSTICS:
                level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
                seen[st.name] = (level, {kv.key: kv.value for kv in st.values})

    sub = probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    try:
        probe.spin_until(
            lambda: len(seen) == len(DRIVER_DIAGNOSTICS),
            timeout,
            lambda: f"diagnostics of both drivers (got {sorted(seen)})",
        )
    finally:
        probe.node.destroy_subscription(sub)
    return seen


def motor_limits_fit_the_cpg(motor: dict[str, object], max_amplitude: float, frequency_hz: float) -> list[str]:
    """Why motor_node's parameters would distort the CPG's steady commands xi = Ai(1 + cos θi)
    (empty: they don't): 0 <= x <= 2 A_max, |dx/dt| <= 2π ν A_max."""
    problems = []
    lo, hi = motor.get("min_position", [0.0] * 3), motor.get("max_position", [0.04] * 3)
    if any(v > 0.0 for v in lo):
        problems.append(f"min_position {lo} clips x = 0")
    if any(v < 2.0 * max_amplitude for v in hi):
        problems.append(f"max_position {hi} clips x = 2 A = {2 * max_amplitude}")
    speed = 2.0 * math.pi * frequency_hz * max_amplitude
    if float(motor.get("max_speed", 0.25)) < speed:
        problems.append(f"max_speed {motor.get('max_speed')} below the CPG's {speed:.3f} m/s")
    return problems


def run_experiment(install: Path, env: dict[str, str], out: Path, *args: str) -> Path:
    """softarm-experiment --quick (seed 3, no plots) into ``out``, as the installed console script."""
    cmd = [
        str(executable(install, "softarm_experiment", "softarm-experiment")),
        "--quick",
        "--out",
        str(out),
        "--no-plots",
        "--no-progress",
        "--seed",
        "3",
        *args,
    ]
    run = subprocess.run(cmd, check=False, env=env, capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stdout + run.stderr
    return out
