"""The two-module arm end to end through the real node graph, and the refusal of bad layouts
(issue 7: every sized node takes ``modules``; the action has 6N − 1 = 11 components).

One two-module policy is trained per test module by ``softarm-experiment --modules 2`` on a small
budget (~10 s; generalisation error ~0.03) and shared by:

* the simulated rig (sim_node owning sim time, cpg/estimator/learner on use_sim_time, all with
  modules:=2 where sized): reproduce requests answer with the policy's 11-component mean, and the
  achieved features are the exact steady features of that action on the two-module PCC chain;
  a short learn request runs;
* the emulated rig with six motors (pcc_rig_emulator --modules 2 under tracker_node and
  motor_node modules:=2, the same upper graph, wall time): a held tendon command puts the tip
  where the PCC chain says, and a reproduce request measures the error the closed form predicts
  with the emulated servo lag;
* refusals, each a real process: a learner with a policy of the other layout stays up without
  it, naming both layouts; motor_node with motor lists of the wrong size exits 2 naming them;
  every sized node (and the emulator) refuses modules 0 with exit 2.

Each error assertion is against the closed-form steady state (graph_support.predicted_errors),
not a fixed number. The two graphs never run at the same time (one owner of joint_states).
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from graph_support import (
    MAX_MEAN_ERROR,
    NS,
    RIG_LAG_S,
    STARTUP,
    Probe,
    assert_one_back_end,
    check_static_pose,
    config,
    executable,
    predicted_errors,
    reproduce_targets,
    run_experiment,
    start_backend,
    start_upper_graph,
)
from sensor_msgs.msg import JointState

import helpers
from softarm_core.layout import ArmLayout
from softarm_cpg.network import CPGConfig
from softarm_learner.policy import Policy
from softarm_learner.reward import error
from softarm_sim.steady import steady_features

pytestmark = pytest.mark.graph

MODULES = 2
LAYOUT = ArmLayout.uniform(MODULES)
CPG = CPGConfig(frequency_hz=1.0)  # cpg_node's default frequency
TIME_SCALE = 5.0  # sim seconds per wall second on the simulated rig
SETTLE_S = 2.0  # learner settle_time_s (sim seconds on the simulated rig)
N_SIM_TARGETS = 3
# Achieved vs exact steady features of the applied action, in the reward's units (|R|): the
# estimator's lock-in on the noiseless kinematic simulator in lock-step sim time (measured
# <= 1e-4). Also how close the measured errors must be to the closed form here; the rig, with
# tracker noise, gets graph_support.PREDICTION_TOL (in reproduce_targets).
FEATURE_TOL = 2e-3
# Six tendon shortenings, every motor different, none at a limit: the chain bends both modules.
STATIC_X = (0.03, 0.004, 0.015, 0.008, 0.025, 0.002)


# ================================================================== policies and targets


@pytest.fixture(scope="module")
def experiment(tmp_path_factory: pytest.TempPathFactory, install_dir: Path, env: dict[str, str]) -> Path:
    """The two-module policy with its workspace: the smallest budget tried (400 actions, 2 epochs)
    whose held-out error (~0.03) leaves MAX_MEAN_ERROR far away; 200 actions or 1 epoch give
    0.05-0.07."""
    return run_experiment(
        install_dir,
        env,
        tmp_path_factory.mktemp("two_modules"),
        "--modules",
        str(MODULES),
        "--workspace-size",
        "400",
        "--epochs",
        "2",
    )


@pytest.fixture(scope="module")
def policy_file(experiment: Path) -> Path:
    policy = Policy.load(experiment / "policy.npz")
    assert policy.layout.same_structure(LAYOUT) and policy.actions.size == LAYOUT.action_size == 11
    return experiment / "policy.npz"


@pytest.fixture(scope="module")
def one_module_policy(trained: Path) -> Path:
    """A valid one-module policy file (the session's, tests/conftest.py: it must only be refused)."""
    assert Policy.load(trained / "policy.npz").layout.n_modules == 1
    return trained / "policy.npz"


@pytest.fixture(scope="module")
def targets(experiment: Path, policy_file: Path) -> np.ndarray:
    """Held-out targets (SD2) inside what the policy knows."""
    with np.load(experiment / "workspace.npz") as ws:
        held_out = ws["features"][ws["test"]]
    known = held_out[Policy.load(policy_file).knows(held_out)]
    assert len(known) >= N_SIM_TARGETS, held_out
    return known


# ================================================================== helpers


def wait_ready(procs: helpers.ProcessManager, proc: subprocess.Popen[bytes], text: str) -> str:
    """Wait for ``text`` in the output of a process that must stay up; returns the output."""
    helpers.wait_for(
        lambda: text in procs.output(proc) or proc.poll() is not None,
        STARTUP,
        message=lambda: f"{text!r} from {proc.args[0]}:\n" + procs.output(proc),
    )
    assert proc.poll() is None, procs.output(proc)
    return procs.output(proc)


def wait_exit(procs: helpers.ProcessManager, proc: subprocess.Popen[bytes]) -> tuple[int, str]:
    """Wait for a process that must refuse to run; returns its exit code and output."""
    helpers.wait_for(
        lambda: proc.poll() is not None, STARTUP, message=lambda: f"{proc.args[0]} to exit:\n" + procs.output(proc)
    )
    return proc.returncode, procs.output(proc)


def joint_names(probe: Probe) -> list[str]:
    """The names of the next joint_states message."""
    got: list[list[str]] = []
    sub = probe.node.create_subscription(JointState, f"{NS}/joint_states", lambda m: got.append(list(m.name)), 10)
    try:
        probe.spin_until(lambda: got, STARTUP, "a joint_states message")
    finally:
        probe.node.destroy_subscription(sub)
    return got[-1]


def feature_error(exact: np.ndarray, achieved: np.ndarray, policy: Policy) -> float:
    return float(error(exact, achieved, policy.amplitude_ranges))


# ================================================================== the simulated rig


@pytest.fixture(scope="class")
def sim_graph(
    tmp_path_factory: pytest.TempPathFactory,
    install_dir: Path,
    env: dict[str, str],
    probe: Probe,
    policy_file: Path,
) -> Iterator[tuple[helpers.ProcessManager, object]]:
    """sim_node (publish_clock, time scale 5) + cpg + estimator + learner on sim time, every sized
    node with modules:=2; yields the process manager and the learner once it is ready. Stopped
    after its class: the emulated rig must be the only owner of joint_states later."""
    procs = helpers.ProcessManager(tmp_path_factory.mktemp("sim_logs"))
    modules = ["-p", f"modules:={MODULES}"]
    sim_time = ["-p", "use_sim_time:=true"]
    try:
        procs.start(
            [
                str(executable(install_dir, "softarm_sim", "sim_node")),
                "--ros-args",
                *modules,
                "-p",
                "publish_clock:=true",
                "-p",
                f"time_scale:={TIME_SCALE}",
            ],
            env,
        )
        procs.start([str(executable(install_dir, "softarm_cpg", "cpg_node")), "--ros-args", *modules, *sim_time], env)
        procs.start(
            [
                str(executable(install_dir, "softarm_estimator", "estimator_node")),
                "--ros-args",
                *sim_time,
                "-p",
                "publish_rate_hz:=20.0",
            ],
            env,
        )
        learner = procs.start(
            [
                str(executable(install_dir, "softarm_learner", "learner_node")),
                "--ros-args",
                "--params-file",
                str(config(install_dir, "softarm_learner", "learner.yaml")),
                *modules,
                *sim_time,
                "-p",
                "seed:=1",
                "-p",
                f"settle_time_s:={SETTLE_S}",
                "-p",
                f"policy_file:={policy_file}",
                "-p",
                f"save_file:={tmp_path_factory.mktemp('sim_save') / 'policy.npz'}",
            ],
            env,
        )
        out = wait_ready(procs, learner, "learner_node ready")
        assert f"for {LAYOUT.describe()}" in out, out
        yield procs, learner
    finally:
        procs.stop_all()


class TestSimulatedTwoModuleRig:
    def test_sim_node_publishes_six_tendons(self, sim_graph, probe: Probe) -> None:
        assert joint_names(probe) == LAYOUT.joint_names == [f"tendon_{j}" for j in range(1, 7)]

    def test_reproduce_held_out_targets(
        self,
        sim_graph,
        probe: Probe,
        policy_file: Path,
        targets: np.ndarray,
    ) -> None:
        procs, learner = sim_graph
        policy = Policy.load(policy_file)
        chosen = targets[:N_SIM_TARGETS]
        errors, gaps = [], []
        for t in chosen:
            resp = probe.set_target(t)
            assert resp.success, resp.message + "\n" + procs.output(learner)
            assert resp.iterations == 1 and resp.message.startswith("reproduced"), resp.message
            assert len(resp.cpg_params) == LAYOUT.action_size
            np.testing.assert_allclose(resp.cpg_params, policy.predict(t), rtol=1e-9)  # the mean, no noise
            achieved = np.array(resp.achieved)
            # What the two-module chain draws for exactly this action at steady state.
            exact = steady_features(np.array(resp.cpg_params), CPG, LAYOUT)
            gaps.append(feature_error(exact, achieved, policy))
            assert gaps[-1] <= FEATURE_TOL, (achieved, exact)
            assert resp.error == pytest.approx(float(error(t, achieved, policy.amplitude_ranges)))
            errors.append(float(resp.error))
        assert_one_back_end(probe)
        predicted = predicted_errors(policy, chosen, 0.0)
        gap_text = ", ".join(f"{g:.1e}" for g in gaps)
        print(
            f"sim, 2 modules: reproduce errors {np.round(errors, 4).tolist()} (closed form "
            f"{np.round(predicted, 4).tolist()}); achieved vs exact steady features (|R|) {gap_text}"
        )
        assert np.mean(errors) <= MAX_MEAN_ERROR, errors
        np.testing.assert_allclose(errors, predicted, atol=FEATURE_TOL)

    def test_learn_request_explores_all_eleven_components(
        self,
        sim_graph,
        probe: Probe,
        policy_file: Path,
        targets: np.ndarray,
    ) -> None:
        procs, learner = sim_graph
        policy = Policy.load(policy_file)
        resp = probe.set_target(targets[0], "learn", max_iterations=2, tolerance=1e-9, timeout=120.0)
        assert resp.success, resp.message + "\n" + procs.output(learner)
        assert 1 <= resp.iterations <= 2 and resp.message.startswith("budget exhausted"), resp.message
        action = np.array(resp.cpg_params)
        assert action.shape == (LAYOUT.action_size,) and np.all(np.isfinite(action))
        low, high = np.asarray(policy.actions.low), np.asarray(policy.actions.high)
        assert np.all(action >= low - 1e-12) and np.all(action <= high + 1e-12), action  # explored inside the box
        # The last trial's features are those of its (exploring) action on the two-module chain.
        exact = steady_features(action, CPG, LAYOUT)
        assert feature_error(exact, np.array(resp.achieved), policy) <= FEATURE_TOL, (resp.achieved, exact)
        assert learner.poll() is None


# ================================================================== the emulated rig, six motors


def test_emulated_six_motor_rig_reproduces_a_target(
    process_manager: helpers.ProcessManager,
    install_dir: Path,
    env: dict[str, str],
    probe: Probe,
    policy_file: Path,
    targets: np.ndarray,
    tmp_path: Path,
) -> None:
    rig, _, motor = start_backend("rig", process_manager, install_dir, env, tmp_path, modules=MODULES)
    assert "ids [1, 2, 3, 4, 5, 6]" in process_manager.output(rig), process_manager.output(rig)
    assert joint_names(probe) == LAYOUT.joint_names, process_manager.output(motor)
    # Tendon map, winding, transform and the PCC chain of both modules in one held pose.
    pos_err, ang_err = check_static_pose(probe, STATIC_X, LAYOUT)
    start_upper_graph(process_manager, install_dir, env, policy_file, tmp_path / "scratch.npz", modules=MODULES)
    errors, predicted = reproduce_targets(probe, policy_file, targets[:1], RIG_LAG_S, wall_clock=True)
    print(
        f"rig, 6 motors: static pose error {pos_err * 1e3:.2f} mm / {ang_err:.3f} deg; reproduce error "
        f"{errors[0]:.4f} (closed form with {RIG_LAG_S * 1e3:g} ms servo lag {predicted[0]:.4f})"
    )
    assert motor.poll() is None, process_manager.output(motor)


# ================================================================== refusals


@pytest.mark.parametrize(("graph_modules", "policy_modules"), [(2, 1), (1, 2)])
def test_learner_refuses_a_policy_of_another_layout(
    graph_modules: int,
    policy_modules: int,
    process_manager: helpers.ProcessManager,
    install_dir: Path,
    env: dict[str, str],
    probe: Probe,
    one_module_policy: Path,
    request: pytest.FixtureRequest,
) -> None:
    # Only the (1, 2) case needs the two-module policy: (2, 1) does not depend on loading it.
    path = one_module_policy if policy_modules == 1 else request.getfixturevalue("policy_file")
    with np.load(one_module_policy.parent / "workspace.npz") as ws:
        target = ws["features"][ws["test"][0]]  # any sensible target: it must be refused anyway
    learner = process_manager.start(
        [
            str(executable(install_dir, "softarm_learner", "learner_node")),
            "--ros-args",
            "-p",
            f"modules:={graph_modules}",
            "-p",
            f"policy_file:={path}",
        ],
        env,
    )
    out = wait_ready(process_manager, learner, "learner_node ready")
    both = (
        f"the policy is for {ArmLayout.uniform(policy_modules).describe()}, but the graph runs "
        f"{ArmLayout.uniform(graph_modules).describe()}"
    )
    assert both in out and "NO POLICY" in out, out
    resp = probe.set_target(target)
    assert not resp.success and resp.message.startswith("refused") and "no policy" in resp.message, resp.message
    reload = probe.trigger("reload_policy")  # the file is still of the other arm
    assert not reload.success and both in reload.message, reload.message
    assert learner.poll() is None, process_manager.output(learner)


@pytest.mark.parametrize(
    ("modules", "override", "named"),
    [
        (
            2,
            "joint_names:=[tendon_1, tendon_2, tendon_3]",
            [
                "parameter 'joint_names' ['tendon_1', 'tendon_2', 'tendon_3'] does not match the arm",
                LAYOUT.describe(),
                "modules = 2",
                str(LAYOUT.joint_names),
            ],
        ),
        (
            1,
            "joint_names:=[tendon_1, tendon_2, tendon_3, tendon_4, tendon_5, tendon_6]",
            [
                "parameter 'joint_names'",
                "does not match the arm",
                ArmLayout.uniform(1).describe(),
                "modules = 1",
                "['tendon_1', 'tendon_2', 'tendon_3'] (in any order)",
            ],
        ),
        (2, "ids:=[1, 2, 3]", ["parameter 'ids' needs 6 values"]),
    ],
)
def test_motor_node_refuses_motor_lists_of_another_layout(
    modules: int,
    override: str,
    named: list[str],
    process_manager: helpers.ProcessManager,
    install_dir: Path,
    env: dict[str, str],
    tmp_path: Path,
) -> None:
    # A real six-motor bus, so only the layout in the parameters is wrong.
    dxl = tmp_path / "dxl"
    rig = process_manager.start(
        [
            str(executable(install_dir, "softarm_drivers", "pcc_rig_emulator")),
            "--dynamixel-link",
            str(dxl),
            "--trakstar-link",
            str(tmp_path / "trakstar"),
            "--modules",
            "2",
        ],
        env,
    )
    wait_ready(process_manager, rig, "pcc rig ready")
    motor = process_manager.start(
        [
            str(executable(install_dir, "softarm_drivers", "motor_node")),
            "--ros-args",
            "--params-file",
            str(config(install_dir, "softarm_drivers", "motor.yaml")),
            "-p",
            f"port:={dxl}",
            "-p",
            f"modules:={modules}",
            "-p",
            override,
        ],
        env,
    )
    code, out = wait_exit(process_manager, motor)
    assert code == 2, out
    assert "bad parameters, not starting" in out, out
    for text in named:
        assert text in out, (text, out)


@pytest.mark.parametrize(
    ("package", "node"),
    [
        ("softarm_cpg", "cpg_node"),
        ("softarm_sim", "sim_node"),
        ("softarm_learner", "learner_node"),
        ("softarm_drivers", "motor_node"),
    ],
)
def test_sized_nodes_refuse_zero_modules(
    package: str, node: str, process_manager: helpers.ProcessManager, install_dir: Path, env: dict[str, str]
) -> None:
    proc = process_manager.start([str(executable(install_dir, package, node)), "--ros-args", "-p", "modules:=0"], env)
    code, out = wait_exit(process_manager, proc)
    assert code == 2, out
    assert "parameter 'modules' is out of range (1, 100)" in out, out


def test_the_emulated_rig_refuses_zero_modules(
    process_manager: helpers.ProcessManager, install_dir: Path, env: dict[str, str], tmp_path: Path
) -> None:
    proc = process_manager.start(
        [
            str(executable(install_dir, "softarm_drivers", "pcc_rig_emulator")),
            "--dynamixel-link",
            str(tmp_path / "dxl"),
            "--trakstar-link",
            str(tmp_path / "trakstar"),
            "--modules",
            "0",
        ],
        env,
    )
    code, out = wait_exit(process_manager, proc)
    assert code == 2 and "modules must be an integer >= 1" in out, out
