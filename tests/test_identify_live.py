"""softarm-identify live (issue 8, item 4) through a real graph: sim_node on sim time simulates a
hidden mismatched arm, the installed console script plays the excitation on cpg/command (no
cpg_node), and the overlay it writes recovers the arm. It refuses a graph where cpg_node still
publishes, and bad input or Ctrl-C write nothing."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import helpers
from softarm_sim.calibration import SimModel, load_sim_model
from softarm_sim.identify_model import gauge

pytestmark = pytest.mark.graph

try:
    from sensor_msgs.msg import JointState
except ImportError as exc:
    pytest.fail(f"{exc}: build and source the workspace (bash scripts/setup_env.sh)", pytrace=False)

NS = "/softarm"
STARTUP = 60.0
RUN_TIMEOUT = 240.0  # wall s for a whole live run (the default 20 s of sim time at 5x, plus the fit), loaded
TIME_SCALE = 5.0
# The hidden arm (test_identify.py's): L0 +10 %, d -10 %, b = 0.015 m, a weak and a strong tendon,
# offsets, a 50 ms lag and a tracker frame turned and shifted; a tracker with 80 Hz, 20 ms latency
# and 0.3 mm of white noise.
HIDDEN = {
    "module_rest_length": [0.275],
    "module_actuator_radius": [0.045],
    "module_bias": [0.015],
    "tendon_gains": [1.0, 0.9, 1.05],
    "tendon_offsets": [0.001, -0.0005, 0.0],
    "tracker_translation": [0.05, -0.02, 0.3],
    "tracker_rpy_deg": [5.0, -3.0, 30.0],
}
TRACKER = {"actuator_lag_s": 0.05, "latency_s": 0.02, "tracker_rate_hz": 80.0, "noise_std_m": 0.0003}


def _value(v: Any) -> str:
    return "[" + ",".join(repr(float(x)) for x in v) + "]" if isinstance(v, list) else str(v)


def exe(install: Path, package: str, name: str) -> str:
    path = install / package / "lib" / package / name
    if not path.is_file():
        pytest.fail(f"{path} missing: rebuild with `bash scripts/setup_env.sh`")
    return str(path)


def sim_node(install: Path, **params: Any) -> list[str]:
    """sim_node owning sim time (lock-step with cpg/command) with ``params``."""
    cmd = [
        exe(install, "softarm_sim", "sim_node"),
        "--ros-args",
        "-p",
        "publish_clock:=true",
        "-p",
        f"time_scale:={TIME_SCALE}",
        "-p",
        "seed:=0",
    ]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={_value(v)}"]
    return cmd


def live(install: Path, out: Path, *args: str) -> list[str]:
    return [exe(install, "softarm_sim", "softarm-identify"), "live", "--out", str(out), *args]


def finish(procs: helpers.ProcessManager, proc: subprocess.Popen[bytes], timeout: float) -> tuple[int, str]:
    helpers.wait_for(
        lambda: proc.poll() is not None, timeout, message=lambda: "softarm-identify live to end:\n" + procs.output(proc)
    )
    return proc.returncode, procs.output(proc)


def wait_line(procs: helpers.ProcessManager, proc: subprocess.Popen[bytes], text: str) -> None:
    helpers.wait_for(
        lambda: text in procs.output(proc) or proc.poll() is not None,
        STARTUP,
        message=lambda: f"{text!r} from {proc.args[0]}:\n" + procs.output(proc),
    )
    assert proc.poll() is None, procs.output(proc)


def test_live_run_recovers_the_hidden_arm(
    install_dir: Path, process_manager: helpers.ProcessManager, ros_env: dict, rclpy_node: Any, tmp_path: Path
) -> None:
    procs = process_manager
    sim = procs.start(sim_node(install_dir, **HIDDEN, **TRACKER), ros_env, name="sim_node")
    wait_line(procs, sim, "sim_node:")
    out = tmp_path / "identified.yaml"
    # The default excitation: the design users get is the one held to these tolerances.
    proc = procs.start(live(install_dir, out, "--use-sim-time"), ros_env, name="identify")
    code, log = finish(procs, proc, RUN_TIMEOUT)
    assert code == 0, log
    assert "graph ready" in log and "excitation done" in log and f"wrote {out}" in log and "gain tendon_2" in log
    assert sim.poll() is None, procs.output(sim)  # the sim followed the player and is still there

    truth = SimModel.from_parameters({**HIDDEN, "actuator_lag_s": TRACKER["actuator_lag_s"]})
    model = load_sim_model(out)
    arcs, offsets = gauge(truth)
    got_arcs, got_offsets = gauge(model)
    # What the poses determine (L0 - b - mean offset, see identify.py) to 1 %, the rest as the
    # in-process fit of test_identify.py is held to.
    np.testing.assert_allclose(got_arcs, arcs, rtol=0.01)
    assert model.layout.modules[0].actuator_radius == pytest.approx(0.045, rel=0.02)
    np.testing.assert_allclose(model.calibration.gains, truth.calibration.gains, rtol=0.02)
    np.testing.assert_allclose(got_offsets, offsets, atol=1e-3)
    assert model.actuator_lag_s == pytest.approx(0.05, abs=0.005)
    np.testing.assert_allclose(model.calibration.tracker_rpy_deg, HIDDEN["tracker_rpy_deg"], atol=1.0)
    np.testing.assert_allclose(model.calibration.tracker_translation, HIDDEN["tracker_translation"], atol=2e-3)

    # At the end the tendons are back at the start position (0: the straight arm) and stay there.
    joints: list[list[float]] = []
    rclpy_node.create_subscription(JointState, f"{NS}/joint_states", lambda m: joints.append(list(m.position)), 10)
    helpers.spin_until(rclpy_node, lambda: len(joints) >= 5, STARTUP, "joint_states from sim_node")
    np.testing.assert_allclose(joints[-1], [0.0, 0.0, 0.0], atol=1e-9)


def test_live_refuses_while_cpg_node_publishes(
    install_dir: Path, process_manager: helpers.ProcessManager, ros_env: dict, tmp_path: Path
) -> None:
    procs = process_manager
    cpg = procs.start([exe(install_dir, "softarm_cpg", "cpg_node")], ros_env, name="cpg_node")
    wait_line(procs, cpg, "cpg_node:")
    out = tmp_path / "identified.yaml"
    p = subprocess.run(
        live(install_dir, out, "--duration", "10"), env=ros_env, capture_output=True, text=True, timeout=STARTUP
    )
    assert p.returncode == 1, p.stdout + p.stderr
    assert f"{NS}/cpg/command has another publisher ({NS}/cpg_node): stop cpg_node" in p.stderr, p.stderr
    assert "nothing written" in p.stderr and not out.exists()


def test_live_bad_input_exits_1_and_writes_nothing(
    install_dir: Path, process_manager: helpers.ProcessManager, ros_env: dict, tmp_path: Path
) -> None:
    out = tmp_path / "identified.yaml"

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            live(install_dir, out, *args), env=ros_env, capture_output=True, text=True, timeout=STARTUP
        )

    p = run("--duration", "61")  # refused before any ROS
    assert p.returncode == 1 and "excitation duration must lie in [5, 60] s" in p.stderr, p.stderr
    p = run("--duration", "10", "--wait", "2")  # an empty graph
    assert p.returncode == 1, p.stdout + p.stderr
    assert f"the graph is not ready after 2 s: no publisher of {NS}/tracker/pose" in p.stderr, p.stderr
    assert f"nothing subscribed to {NS}/cpg/command" in p.stderr
    # An arm that does not move (sim_node clamps every command to 0): the whole run, then the refusal.
    procs = process_manager
    sim = procs.start(sim_node(install_dir, max_tendon=0.0), ros_env, name="sim_node")
    wait_line(procs, sim, "sim_node:")
    proc = procs.start(live(install_dir, out, "--duration", "5", "--use-sim-time"), ros_env, name="identify")
    code, log = finish(procs, proc, RUN_TIMEOUT)
    assert code == 1 and "the arm does not move" in log and "nothing written" in log, log
    assert not list(tmp_path.glob("*.yaml*")) and not list(tmp_path.glob(".identified*"))


def test_ctrl_c_stops_the_excitation_and_writes_nothing(
    install_dir: Path, process_manager: helpers.ProcessManager, ros_env: dict, tmp_path: Path
) -> None:
    procs = process_manager
    sim = procs.start(sim_node(install_dir), ros_env, name="sim_node")
    wait_line(procs, sim, "sim_node:")
    out = tmp_path / "identified.yaml"
    proc = procs.start(live(install_dir, out, "--duration", "60", "--use-sim-time"), ros_env, name="identify")
    wait_line(procs, proc, "graph ready")
    wait_line(procs, sim, "cpg/command arriving")  # the excitation is playing
    code = procs.stop(proc)  # SIGINT first
    log = procs.output(proc)
    assert code == 130, log
    assert "interrupted" in log and "the excitation stopped" in log and "nothing written" in log, log
    assert not out.exists() and not list(tmp_path.glob(".identified*"))
