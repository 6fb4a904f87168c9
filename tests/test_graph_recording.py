"""The node graph on the simulated rig, recorded like ``ros2 bag record -s mcap`` and checked offline.

Real processes, started as softarm_bringup.bringup builds them (what ``ros2 run`` executes):
sim_node, cpg_node, estimator_node, learner_node, on the session's trained policy
(tests/conftest.py). The test's node subscribes raw to the graph's topics and writes the CDR
bytes to a rosbag2 MCAP directory (softarm_bringup.bag, rosbags Writer), reads it back with the
rosbags Reader and typestore, and recomputes the estimator's features from the recorded poses.

* real time (module fixture): one reproduce request through learner/set_target, recorded;
* sim time: /clock from sim_node at time_scale 10 drives the other three (use_sim_time); the
  graph stamps in sim time and reaches the same steady features as the real-time run. (How much
  faster than real time it runs is a benchmark figure, benchmarks/bench_graph.py, not a test.)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import helpers
from softarm_bringup.bag import BagRecorder, match_published, poses_array, recompute_features
from softarm_bringup.bringup import NAMESPACE, NODES, RigConfig, graph_missing, node_commands
from softarm_core.layout import ModuleGeometry
from softarm_cpg.network import CPGConfig
from softarm_ros.bag import read_bag
from softarm_ros.stamps import nanoseconds_to_seconds, stamp_to_seconds
from softarm_sim.steady import steady_features

pytestmark = pytest.mark.graph

try:
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from softarm_interfaces.srv import SetTarget
except ImportError as exc:  # not a skip: these tests must run wherever the workspace is built
    pytest.fail(f"{exc}: build and source the workspace (bash scripts/setup_env.sh)", pytrace=False)

STARTUP = 60.0  # s: several rclpy processes starting on a loaded 2-core machine
FREQUENCY = 1.0
TOPICS = {
    "tracker/pose": PoseStamped,
    "estimator/features": Float64MultiArray,
    "cpg/command": JointState,
    "cpg/params": Float64MultiArray,
}
MOVING = 5e-4  # m: features with every amplitude above this have well-defined phases
# Steady features of one action on two clocks: a quarter of docs/DESIGN.md §6's estimator agreement bounds
# (2 % + 0.2 mm, 2°); the kinematic simulator has no noise, they agree to ~1e-5 in practice.
REL_TOL, ABS_TOL, PHASE_TOL = 0.005, 5e-5, math.radians(0.5)


def held_out_targets(trained: Path) -> np.ndarray:
    """Two SD2 targets: a first one (applied at once after start-up), then the one under test."""
    with np.load(trained / "workspace.npz") as ws:
        return ws["features"][ws["test"][:2]]


def start_graph(
    procs: helpers.ProcessManager,
    env: dict[str, str],
    config: RigConfig,
    before_learner: Callable[[], None] = lambda: None,
) -> dict[str, Any]:
    """Start the rig's nodes; the learner last, once the others have started (see Rig.start_nodes)."""
    started: dict[str, Any] = {}

    def up(names: list[str]) -> bool:
        for n in names:
            assert started[n].poll() is None, f"{n} exited:\n{procs.output(started[n])}"
        return all(NODES[n].started in procs.output(started[n]) for n in names)

    commands = node_commands(config)
    for c in commands:
        if c.name != "learner_node":
            started[c.name] = procs.start(c.argv(), env, name=c.name)
    helpers.wait_for(lambda: up(list(started)), STARTUP, message="sim, cpg and estimator nodes to start")
    before_learner()
    for c in commands:
        if c.name == "learner_node":
            started[c.name] = procs.start(c.argv(), env, name=c.name)
            helpers.wait_for(lambda: up(["learner_node"]), STARTUP, message="learner_node to start")
    return started


def set_target(node: Any, target: np.ndarray, timeout: float = 60.0) -> Any:
    ax, ay, az, pyx, pzx = (float(v) for v in target)
    req = SetTarget.Request(
        amplitude_x=ax, amplitude_y=ay, amplitude_z=az, phase_yx=pyx, phase_zx=pzx, mode="reproduce", wait=True
    )
    return helpers.call_service(node, SetTarget, f"{NAMESPACE}/learner/set_target", req, timeout)


def applied_first_time(node: Any, target: np.ndarray) -> None:
    """One reproduce request, and cpg_node's parameters show its action in force: learner_node
    confirms every action it publishes, so no request is lost to DDS discovery after start-up."""
    client = AsyncParameterClient(node, f"{NAMESPACE}/cpg_node")
    assert client.wait_for_services(10.0)
    response = set_target(node, target)
    assert response.success, response.message
    future = client.get_parameters(["amplitude_1", "amplitude_2", "amplitude_3"])
    helpers.spin_until(node, future.done, 10.0, "cpg_node's parameters")
    assert [v.double_value for v in future.result().values] == list(response.cpg_params[:3])


@dataclass
class RealTimeRun:
    bag: Path
    response: Any
    target: np.ndarray
    steady: np.ndarray  # the last features published, 1.5 periods after the response


@pytest.fixture(scope="module")
def realtime(trained: Path, env: dict[str, str], tmp_path_factory: pytest.TempPathFactory) -> RealTimeRun:
    """The graph on the wall clock, every topic recorded around one reproduce request."""
    if rclpy.ok():
        pytest.fail("rclpy is already initialised: a previous test did not shut it down")
    base = tmp_path_factory.mktemp("realtime")
    procs = helpers.ProcessManager(base)
    # One features message per pose, so that every message has one pose it belongs to.
    config = RigConfig(
        time_scale=0.0, policy_file=trained / "policy.npz", estimator_rate_hz=0.0, frequency_hz=FREQUENCY
    )
    bag = base / "bag"
    first, target = held_out_targets(trained)
    rclpy.init()
    node = rclpy.create_node("softarm_recorder_test")
    recorder = None
    try:

        def record() -> None:
            # Before the learner starts, so the learner's cpg/params writer meets a recorder that exists.
            nonlocal recorder
            recorder = BagRecorder(node, bag, {f"{NAMESPACE}/{k}": v for k, v in TOPICS.items()})

        start_graph(procs, env, config, record)
        assert recorder is not None
        counts = recorder.counts
        helpers.spin_until(
            node,
            lambda: (
                not graph_missing(node, config)
                and counts[f"{NAMESPACE}/tracker/pose"] > 100
                and counts[f"{NAMESPACE}/estimator/features"] > 0
            ),
            STARTUP,
            lambda: f"the graph (missing {graph_missing(node, config)}, counts {counts})",
        )
        applied_first_time(node, first)
        response = set_target(node, target)
        assert response.success, response.message
        # 1.5 more periods of the applied action (stamps are the wall-clock ROS time here).
        until = time.time() + 1.5 / FREQUENCY
        last: list[np.ndarray] = []
        sub = node.create_subscription(
            Float64MultiArray, f"{NAMESPACE}/estimator/features", lambda m: last.append(np.array(m.data)), 100
        )
        helpers.spin_until(node, lambda: time.time() > until and last, 30.0, "1.5 periods after the response")
        node.destroy_subscription(sub)
    finally:
        if recorder is not None:
            recorder.close()
        node.destroy_node()
        rclpy.try_shutdown()
        procs.stop_all()
    return RealTimeRun(bag, response, target, last[-1][:5])


def test_the_bag_holds_the_graph_topics(realtime: RealTimeRun) -> None:
    names = {f"{NAMESPACE}/{k}" for k in TOPICS}
    assert (realtime.bag / "metadata.yaml").is_file() and list(realtime.bag.glob("*.mcap"))
    assert "storage_identifier: mcap" in (realtime.bag / "metadata.yaml").read_text()
    data = read_bag(realtime.bag)
    assert set(data) == names
    for topic, msgs in data.items():
        stamps = [t for t, _ in msgs]
        assert stamps == sorted(stamps), f"{topic}: bag timestamps out of order"
    poses = [m for _, m in data[f"{NAMESPACE}/tracker/pose"]]
    assert len(poses) > 300 and {p.header.frame_id for p in poses} == {"softarm_base"}
    commands = [m for _, m in data[f"{NAMESPACE}/cpg/command"]]
    assert all(list(c.name) == ["tendon_1", "tendon_2", "tendon_3"] for c in commands)
    dt = np.diff([stamp_to_seconds(c.header.stamp) for c in commands])
    # The CPG's 100 Hz timer on the wall clock: a loaded machine can make ticks late, never early.
    assert np.all(dt > 0) and np.median(dt) >= 0.01 - 2e-3, np.median(dt)
    # The learner's last action (after the first request's), exactly as the response reports it.
    params = [m for _, m in data[f"{NAMESPACE}/cpg/params"]]
    assert len(params) >= 2
    np.testing.assert_array_equal(params[-1].data, realtime.response.cpg_params)
    assert params[-1].layout.dim[0].label == "A1,A2,A3,phi21,phi31"
    features = [m for _, m in data[f"{NAMESPACE}/estimator/features"]]
    assert features[0].layout.dim[0].label.endswith(",settledness,stamp")
    assert all(len(m.data) == 7 for m in features)


def test_features_recomputed_from_recorded_poses_equal_the_published(realtime: RealTimeRun) -> None:
    data = read_bag(realtime.bag, [f"{NAMESPACE}/tracker/pose", f"{NAMESPACE}/estimator/features"])
    t, p = poses_array(m for _, m in data[f"{NAMESPACE}/tracker/pose"])
    published = np.array([m.data for _, m in data[f"{NAMESPACE}/estimator/features"]])
    offline = recompute_features(t, p, FREQUENCY, periods=1.0)  # estimator.yaml: lockin over 1 period
    # Phases of a resting arm are undefined; from the first motion on every message counts.
    moving = published[np.all(published[:, :3] > MOVING, axis=1)]
    # The two topics arrive independently: when recording stops, the features of the newest pose
    # may be in the bag while that pose is not. Only features of recorded poses can be compared.
    moving = moving[moving[:, 6] <= t[-1]]
    assert len(moving) > 150, f"only {len(moving)} features messages of a moving arm recorded"
    match = match_published(moving, t, offline, amp_tol=1e-9, phase_tol=1e-7)
    print(
        f"{len(moving)} features messages of the moving arm, {len(t)} poses: largest difference to the "
        f"offline lock-in {match.max_amplitude_error:.2e} m, {match.max_phase_error:.2e} rad"
    )
    assert np.all(match.pose_index >= 0), "features stamped with a pose that is not in the recording"
    bad = np.flatnonzero(~match.close)
    assert bad.size == 0, f"{bad.size} published features differ from the offline ones, e.g. {moving[bad[:3]]}"
    # One message per pose (publish_rate_hz 0), in pose order. A busy machine may make the recorder's
    # keep-last queue drop the odd message (so would `ros2 bag record`): order is strict, gaps rare.
    steps = np.diff(match.pose_index)
    assert np.all(steps >= 1), "features out of pose order"
    assert np.mean(steps == 1) >= 0.98, f"{np.sum(steps != 1)} gaps in {len(steps)} consecutive messages"
    # The learner's measurement is one of those messages, to the last bit.
    achieved = np.array(realtime.response.achieved)
    assert np.min(np.max(np.abs(moving[:, :5] - achieved), axis=1)) == 0.0


def assert_features_agree(a: np.ndarray, b: np.ndarray, what: str) -> None:
    amp_tol = REL_TOL * np.abs(b[:3]) + ABS_TOL
    phase = np.abs(np.angle(np.exp(1j * (a[3:5] - b[3:5]))))
    assert np.all(np.abs(a[:3] - b[:3]) <= amp_tol) and np.all(phase <= PHASE_TOL), (
        f"{what}: {a.tolist()} vs {b.tolist()}"
    )


def test_sim_time_reaches_the_same_features(
    realtime: RealTimeRun, trained: Path, env: dict[str, str], rclpy_node: Any, process_manager: helpers.ProcessManager
) -> None:
    node = rclpy_node
    config = RigConfig(time_scale=10.0, policy_file=trained / "policy.npz", frequency_hz=FREQUENCY)
    start_graph(process_manager, env, config)
    node.set_parameters([Parameter("use_sim_time", value=True)])  # its clock now follows /clock
    features: list[np.ndarray] = []
    node.create_subscription(
        Float64MultiArray, f"{NAMESPACE}/estimator/features", lambda m: features.append(np.array(m.data)), 100
    )
    clock: list[float] = []
    node.create_subscription(
        Clock,
        "/clock",
        lambda m: clock.append(stamp_to_seconds(m.clock)),
        QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT),
    )
    helpers.spin_until(
        node,
        lambda: not graph_missing(node, config) and clock and features,
        STARTUP,
        lambda: f"the sim-time graph (missing {graph_missing(node, config)})",
    )
    applied_first_time(node, held_out_targets(trained)[0])

    def sim_now() -> float:
        return nanoseconds_to_seconds(node.get_clock().now().nanoseconds)

    response = set_target(node, realtime.target)
    assert response.success, response.message
    # 1.5 more periods of the applied action, in sim time (features carry their pose's stamp).
    until = sim_now() + 1.5 / FREQUENCY
    helpers.spin_until(node, lambda: features[-1][6] >= until, 30.0, "1.5 sim periods after the response")
    # Stamped on /clock's time base, not the wall clock's (~1.7e9 s).
    assert abs(features[-1][6] - clock[-1]) < 60.0, (features[-1][6], clock[-1])

    # The same policy step; the same steady motion, whatever the clock.
    np.testing.assert_array_equal(response.cpg_params, realtime.response.cpg_params)
    steady = features[-1][:5]
    exact = steady_features(np.array(response.cpg_params), CPGConfig(FREQUENCY), ModuleGeometry())
    print(
        f"steady features sim time {np.round(steady, 5).tolist()}, real time "
        f"{np.round(realtime.steady, 5).tolist()}, exact {np.round(exact, 5).tolist()}"
    )
    assert_features_agree(steady, realtime.steady, "sim time vs real time")
    assert_features_agree(steady, exact, "sim time vs the exact steady state")
    assert_features_agree(realtime.steady, exact, "real time vs the exact steady state")
