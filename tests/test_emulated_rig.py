"""The whole graph on the emulated rig, and the swap: one check, two back ends.

The rig back end is pcc_rig_emulator (Dynamixel + trakSTAR emulators on ptys with the PCC arm
between them, 20 ms servo lag, 0.3 mm tracker noise) under the real tracker_node and motor_node,
each its own process, in real time. The sim back end is sim_node alone. Above either run the
same cpg_node, estimator_node and learner_node command lines (tests/graph_support.py), with the
policy that tests/conftest.py's fixture trains (``softarm-experiment --quick --epochs 2``).
"""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from graph_support import (
    ACTUATOR_LAG_S,
    BACKENDS,
    DRIVER_DIAGNOSTICS,
    TWIN_STATIC_TOL,
    Probe,
    check_static_pose,
    config,
    driver_diagnostics,
    held_out,
    motor_limits_fit_the_cpg,
    reproduce_targets,
    start_backend,
    start_upper_graph,
)

import helpers
from softarm_drivers.emulators.pcc_rig import node_parameters, tendon_map_from
from softarm_drivers.tendon_map import TendonMap
from softarm_learner.policy import Policy
from softarm_learner.spaces import SIMULATION_ACTIONS

pytestmark = [pytest.mark.graph, pytest.mark.drivers]

N_TARGETS = 3
# A bent, asymmetric tendon state (every motor at a different position, none at a limit).
STATIC_X = (0.03, 0.004, 0.015)


def test_parameter_files_agree_and_let_the_cpg_through(install_dir: Path) -> None:
    motor = node_parameters(config(install_dir, "softarm_drivers", "motor.yaml"), "motor_node")
    tracker = node_parameters(config(install_dir, "softarm_drivers", "tracker.yaml"), "tracker_node")
    # The emulated rig and motor_node build their tendon maps from the same file and defaults.
    built, default = tendon_map_from(motor), TendonMap()
    for name in ("ticks_per_rev", "spool_radius", "zero_offsets", "directions", "min_position", "max_position"):
        assert list(np.atleast_1d(getattr(built, name))) == list(np.atleast_1d(getattr(default, name))), name
    # The base frame is the transmitter's (the emulated rig reports base-frame poses).
    assert tracker["transform_translation"] == [0.0, 0.0, 0.0] and tracker["transform_rpy_deg"] == [0.0, 0.0, 0.0]
    # Commands xi = Ai (1 + cos θi) for the experiment's largest amplitude at ν = 1 Hz pass unclipped
    # and unslowed (motor_node's 50 Hz control rate under the CPG's 100 Hz only resamples them).
    assert motor_limits_fit_the_cpg(motor, max(SIMULATION_ACTIONS.high[:3]), 1.0) == []


def test_pcc_rig_emulator_is_installed_with_help(install_dir: Path, ros_env: dict[str, str]) -> None:
    exe = install_dir / "softarm_drivers" / "lib" / "softarm_drivers" / "pcc_rig_emulator"
    run = subprocess.run([str(exe), "--help"], env=ros_env, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    for option in ("--dynamixel-link", "--trakstar-link", "--lag", "--motor-params", "--tracker-params"):
        assert option in run.stdout


@pytest.mark.parametrize("backend", BACKENDS)
def test_the_same_graph_reproduces_held_out_targets(
    backend: str,
    process_manager: helpers.ProcessManager,
    install_dir: Path,
    env: dict[str, str],
    probe: Probe,
    trained: Path,
    workspace: dict[str, np.ndarray],
    tmp_path: Path,
) -> None:
    start = time.monotonic()
    start_backend(backend, process_manager, install_dir, env, tmp_path)
    pos_err, ang_err = check_static_pose(probe, STATIC_X, **(TWIN_STATIC_TOL if backend == "twin" else {}))
    policy_file = trained / "policy.npz"
    start_upper_graph(process_manager, install_dir, env, policy_file, tmp_path / "scratch_policy.npz")
    up = time.monotonic() - start
    targets = held_out(workspace, N_TARGETS)
    assert Policy.load(policy_file).knows(targets).all()
    errors, predicted = reproduce_targets(
        probe, policy_file, targets, ACTUATOR_LAG_S[backend], wall_clock=backend == "rig"
    )
    print(
        f"{backend}: static pose error {pos_err * 1e3:.2f} mm / {ang_err:.3f} deg; reproduce errors "
        f"{', '.join(f'{e:.4f}' for e in errors)} (mean {np.mean(errors):.4f}; closed form predicts "
        f"{', '.join(f'{e:.4f}' for e in predicted)}); graph up in {up:.1f} s, "
        f"{time.monotonic() - start:.1f} s in all"
    )
    if backend == "rig":
        # After the whole run both drivers are still up and never lost their devices. (Not "no bus
        # errors": a retried transaction on a loaded machine is the driver working as designed.)
        diags = driver_diagnostics(probe)
        for name in DRIVER_DIAGNOSTICS:
            level, values = diags[name]
            print(f"{name}: level {level}, {values}")
            assert level in (0, 1) and values["reconnects"] == "0", (name, values)
        assert diags[DRIVER_DIAGNOSTICS[1]][1]["commands_rejected"] == "0"
        assert int(diags[DRIVER_DIAGNOSTICS[0]][1]["published"]) > 0
