"""softarm-demo (the main job) end to end, as a user runs it: the installed console script.

One full run on a tiny budget (no policy yet, so the demo trains one; 2 held-out targets, a
short learn request), then two runs that are cut short: Ctrl-C, and a node of the rig dying.
Each must leave no process behind.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import signal
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import helpers
from softarm_bringup import bringup, demo
from softarm_learner.policy import Policy
from softarm_learner.reward import error
from softarm_ros.bag import read_bag

pytestmark = pytest.mark.graph

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# A small budget: the graph is under test, not the policy (300 actions: 30 held-out targets for the long demo).
TRAIN_ARGS = "--train-args=--quick --epochs 1 --workspace-size 300 --first-iterations 30 --later-iterations 5"


@pytest.fixture(scope="module")
def demo_exe(install_dir: Path) -> Path:
    path = install_dir / "softarm_bringup" / "lib" / "softarm_bringup" / "softarm-demo"
    if not path.is_file():
        pytest.fail(f"{path} missing: rebuild with `bash scripts/setup_env.sh`")
    return path


@dataclass
class DemoRun:
    run: subprocess.CompletedProcess[str]
    out: Path
    policy: Path


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory: pytest.TempPathFactory, env: dict[str, str], demo_exe: Path) -> DemoRun:
    base = tmp_path_factory.mktemp("demo")
    out, policy = base / "out", base / "policy" / "policy.npz"
    cmd = [
        str(demo_exe),
        "--out",
        str(out),
        "--policy",
        str(policy),
        TRAIN_ARGS,
        "--targets",
        "2",
        "--learn-iterations",
        "3",
        "--seed",
        "1",
    ]
    run = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240, check=False)
    print(run.stdout + run.stderr[-3000:])
    return DemoRun(run, out, policy)


def assert_all_gone(pids: list[int]) -> None:
    def gone() -> bool:
        for pid in pids:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                continue
            return False
        return True

    helpers.wait_for(gone, 10.0, message=lambda: f"processes {pids} to be gone")


def rig_pids(out: Path) -> list[int]:
    info = json.loads((out / "processes.json").read_text())
    return [p["pid"] for p in info["processes"]]


def test_every_option_has_help() -> None:
    for parser in (demo.build_parser(), bringup.build_parser()):
        undocumented = [a.dest for a in parser._actions if not a.help]
        assert not undocumented, f"{parser.prog}: options without help: {undocumented}"


def test_the_default_policy_is_trained_with_the_workspace_fit() -> None:
    """softarm-demo's own training options are ones softarm-experiment takes, with --init workspace."""
    from softarm_experiment.cli import build_parser as experiment_parser

    train_args = demo.build_parser().parse_args([]).train_args
    options = experiment_parser().parse_args(shlex.split(train_args))
    assert options.quick and options.init == "workspace"


def test_demo_trains_reproduces_learns_and_reports(demo_run: DemoRun) -> None:
    run, out = demo_run.run, demo_run.out
    assert run.returncode == 0, run.stderr[-3000:]
    assert "no policy at" in run.stderr and demo_run.policy.is_file()  # it trained one
    assert "mean reproduce error over 2 held-out targets" in run.stdout
    summary = json.loads((out / "summary.json").read_text())
    rows = summary["rows"]
    assert [r["mode"] for r in rows] == ["reproduce", "reproduce", "learn", "reproduce"]
    ranges = Policy.load(demo_run.policy).amplitude_ranges
    for r in rows:
        assert r["success"], r["message"]
        target, achieved = np.array(r["target"]), np.array(r["achieved"])
        assert np.all(np.isfinite(achieved)) and math.isfinite(r["error"]) and r["iterations"] >= 1
        assert r["error"] == pytest.approx(float(error(target, achieved, ranges)), abs=1e-9)
        # The recorded motion is the applied action's exact steady state: the graph did its job.
        assert r["rms_to_applied_m"] < 2e-4, r
        png = out / r["plot"]
        assert png.read_bytes()[:8] == PNG_MAGIC
    assert rows[2]["iterations"] <= 3
    with np.load(out / "trajectories.npz") as traj:
        assert {"row01_t", "row01_p", "all_t", "all_p"} <= set(traj.files)
        assert traj["row01_p"].shape[1] == 3 and len(traj["row01_t"]) > 100
    poses = read_bag(out / "bag", ["/softarm/tracker/pose"])["/softarm/tracker/pose"]
    assert len(poses) > 100
    assert not list(out.glob(".demo-*.tmp")) and not list(out.glob(".*.tmp"))  # atomic writes, scratch gone
    # Every node was stopped cleanly (exit 0 after SIGINT), and is gone.
    procs = summary["processes"]
    assert {p["name"] for p in procs} == set(bringup.NODES)
    assert all(p["exit_code"] == 0 for p in procs), procs
    assert_all_gone([p["pid"] for p in procs])


def start_long_demo(
    process_manager: helpers.ProcessManager, env: dict[str, str], demo_exe: Path, policy: Path, out: Path
) -> subprocess.Popen[bytes]:
    proc = process_manager.start(
        [str(demo_exe), "--out", str(out), "--policy", str(policy), "--targets", "20", "--no-bag"],
        env,
        name="softarm-demo",
    )
    helpers.wait_for(
        lambda: "[1/20]" in process_manager.output(proc) or proc.poll() is not None,
        120.0,
        message=lambda: "the first target:\n" + process_manager.output(proc),
    )
    assert proc.poll() is None, process_manager.output(proc)
    return proc


def test_ctrl_c_stops_every_process(
    demo_run: DemoRun, env: dict[str, str], demo_exe: Path, tmp_path: Path, process_manager: helpers.ProcessManager
) -> None:
    assert demo_run.policy.is_file(), "needs the policy of the full run"
    proc = start_long_demo(process_manager, env, demo_exe, demo_run.policy, tmp_path / "out")
    pids = rig_pids(tmp_path / "out")
    os.kill(proc.pid, signal.SIGINT)  # what Ctrl-C in its terminal does (the nodes have sessions of their own)
    code = proc.wait(30.0)
    output = process_manager.output(proc)
    assert code == 130 and "interrupted" in output, output[-2000:]
    assert_all_gone(pids)
    assert not (tmp_path / "out" / "summary.json").exists()


def test_a_dying_node_stops_the_demo_and_the_rest(
    demo_run: DemoRun, env: dict[str, str], demo_exe: Path, tmp_path: Path, process_manager: helpers.ProcessManager
) -> None:
    assert demo_run.policy.is_file(), "needs the policy of the full run"
    proc = start_long_demo(process_manager, env, demo_exe, demo_run.policy, tmp_path / "out")
    info = json.loads((tmp_path / "out" / "processes.json").read_text())
    estimator = next(p["pid"] for p in info["processes"] if p["name"] == "estimator_node")
    os.kill(estimator, signal.SIGKILL)
    code = proc.wait(30.0)
    output = process_manager.output(proc)
    assert code == 1 and "estimator_node" in output and "exited" in output, output[-2000:]
    assert_all_gone(rig_pids(tmp_path / "out"))
