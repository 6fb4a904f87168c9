"""The MuJoCo twin behind the real drivers: ``softarm-bringup --rig emulated --arm twin``.

The back end is what softarm-bringup starts for the emulated rig: pcc_rig_emulator with the twin
(gravity, finite tendon stiffness) and the devices' quirks at their defaults (servo P-loop, top
speed and current limit; tracker noise, lost records, 16 ms adapter latency; a transmitter 30 cm
from the arm, turned, which tracker_node's transform undoes), under the real tracker_node and
motor_node. Above it the same cpg_node, estimator_node and learner_node as every back end of
test_emulated_rig.py, and the same check: held-out targets reproduced, each error the one the
closed form predicts for the PCC arm with the servos' 20 ms lag.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from graph_support import (
    DRIVER_DIAGNOSTICS,
    RIG_LAG_S,
    STARTUP,
    TWIN_STATIC_TOL,
    Probe,
    check_static_pose,
    driver_diagnostics,
    executable,
    held_out,
    reproduce_targets,
    start_upper_graph,
)

import helpers

pytestmark = [pytest.mark.graph, pytest.mark.drivers]

N_TARGETS = 3
STATIC_X = (0.03, 0.004, 0.015)  # bent, asymmetric, no motor at a limit (as test_emulated_rig.py)
BACK_END = ("pcc_rig_emulator", "tracker_node", "motor_node")


def test_the_twin_behind_the_real_drivers_reproduces_held_out_targets(
    process_manager: helpers.ProcessManager,
    install_dir: Path,
    env: dict[str, str],
    probe: Probe,
    trained: Path,
    workspace: dict[str, np.ndarray],
    tmp_path: Path,
) -> None:
    start = time.monotonic()
    bringup = process_manager.start(
        [
            str(executable(install_dir, "softarm_bringup", "softarm-bringup")),
            "--rig",
            "emulated",
            "--arm",
            "twin",
            "--nodes",
            *BACK_END,  # the upper graph as every back end's (graph_support), after the static check
            "--dynamixel-link",
            str(tmp_path / "dxl"),
            "--trakstar-link",
            str(tmp_path / "trakstar"),
        ],
        env,
    )
    helpers.wait_for(
        lambda: "rig up on" in process_manager.output(bringup) or bringup.poll() is not None,
        3 * STARTUP,
        message=lambda: process_manager.output(bringup),
    )
    assert bringup.poll() is None, process_manager.output(bringup)
    assert "arm: twin" in process_manager.output(bringup)
    pos_err, ang_err = check_static_pose(probe, STATIC_X, **TWIN_STATIC_TOL)
    policy_file = trained / "policy.npz"
    start_upper_graph(process_manager, install_dir, env, policy_file, tmp_path / "scratch_policy.npz")
    up = time.monotonic() - start
    errors, predicted = reproduce_targets(
        probe, policy_file, held_out(workspace, N_TARGETS), RIG_LAG_S, wall_clock=True
    )
    print(
        f"emulated twin rig: static pose error {pos_err * 1e3:.2f} mm / {ang_err:.3f} deg; reproduce errors "
        f"{', '.join(f'{e:.4f}' for e in errors)} (mean {np.mean(errors):.4f}; closed form predicts "
        f"{', '.join(f'{e:.4f}' for e in predicted)}); graph up in {up:.1f} s, {time.monotonic() - start:.1f} s in all"
    )
    # Lost records and the adapter's latency cost the drivers nothing: never reconnected.
    diags = driver_diagnostics(probe)
    for name in DRIVER_DIAGNOSTICS:
        level, values = diags[name]
        print(f"{name}: level {level}, {values}")
        assert level in (0, 1) and values["reconnects"] == "0", (name, values)
    assert bringup.poll() is None, process_manager.output(bringup)
