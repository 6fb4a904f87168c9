"""Every node dies with whatever started it, as ``ros2 run`` and ``ros2 launch`` start it.

A parent (a small Python script, as ``ros2 run`` is) starts a node from its installed executable
and is then killed, with SIGTERM (what systemd and most supervisors send; ``ros2 run`` and
``ros2 launch`` then die without stopping their children) or SIGKILL. The node must stop by
itself: the kernel sends it SIGTERM as its parent dies (run_node's ``PR_SET_PDEATHSIG``), which
it handles as an ordinary stop, exit code 0, no traceback, and no un-awaited coroutine.

The node's exit status is read by a reaper above the parent: it makes itself a child subreaper
(``PR_SET_CHILD_SUBREAPER``), so the orphaned node becomes its child rather than PID 1's, and
writes what ``waitpid`` says (or that the node was still running ``ORPHAN_EXIT`` s after its
parent died, and had to be killed).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import process_tree
import pytest
from graph_support import executable

import helpers

pytestmark = [
    pytest.mark.graph,
    pytest.mark.skipif(sys.platform != "linux", reason="parent-death signals and subreapers are Linux's"),
]

STARTUP = 60.0  # s: one node on a loaded 2-core machine
ORPHAN_EXIT = 30.0  # s: from the parent's death to the node's exit, at most

# Starts the node (argv[3:]), prints its pid, waits to be killed. Its output goes to the file
# argv[1] straight ("file"), or through a pipe this parent copies to the file ("pipe", as
# ros2 launch's screen output does): once the parent is dead the node's writes find no reader.
PARENT = """
import subprocess, sys, threading, time
log, mode, argv = open(sys.argv[1], "wb"), sys.argv[2], sys.argv[3:]
out = subprocess.PIPE if mode == "pipe" else log
node = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)
print(node.pid, flush=True)


def copy():
    for line in iter(node.stdout.readline, b""):
        log.write(line)
        log.flush()


if mode == "pipe":
    threading.Thread(target=copy, daemon=True).start()
time.sleep(3600)
"""

# argv: work dir, seconds the orphan may take, output mode, node argv. Writes work/pids.json,
# then work/result.json: the node's exit code, or "hung" if it had to be killed.
REAPER = """
import ctypes, json, os, signal, subprocess, sys, time
work, grace, mode, node = sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4:]
ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)  # PR_SET_CHILD_SUBREAPER
parent = subprocess.Popen([sys.executable, "-c", PARENT, os.path.join(work, "node.log"), mode, *node],
                          stdout=subprocess.PIPE)
node_pid = int(parent.stdout.readline())
with open(os.path.join(work, "pids.json"), "w") as f:
    json.dump({"parent": parent.pid, "node": node_pid}, f)
done, parent_died = {}, None
while node_pid not in done:
    if parent_died is not None and time.monotonic() - parent_died > grace:
        os.kill(node_pid, signal.SIGKILL)
        done["hung"] = True
        os.waitpid(node_pid, 0)
        break
    pid, status = os.waitpid(-1, os.WNOHANG)
    if pid == 0:
        time.sleep(0.05)
        continue
    done[pid] = os.waitstatus_to_exitcode(status)
    if pid == parent.pid:
        parent_died = time.monotonic()
result = {"node": done.get(node_pid), "hung": done.get("hung", False)}
with open(os.path.join(work, "result.json"), "w") as f:
    json.dump(result, f)
"""

# A node whose cleanup prints (as motor_node's, tracker_node's and learner_node's do).
PRINTING_NODE = """
import sys
from rclpy.node import Node
from softarm_ros.node import run_node


class Printing(Node):
    def __init__(self):
        super().__init__("printing_node")
        self.get_logger().info("printing_node up")


def cleanup(node):
    print("[printing_node] cleaned up", file=sys.stderr, flush=True)


sys.exit(run_node(Printing, "printing_node", sys.argv[1:], cleanup=cleanup))
"""

NODES = {
    "cpg_node": ("softarm_cpg", "cpg_node", [], "cpg_node: "),
    # Owning a free-running sim clock (no CPG): what the orphan of the bug report was doing.
    "sim_node": ("softarm_sim", "sim_node", ["-p", "publish_clock:=true", "-p", "time_scale:=10.0"], "sim_node: "),
    # A MultiThreadedExecutor (its queued handlers are what went un-awaited), without a policy.
    "learner_node": ("softarm_learner", "learner_node", ["-p", "policy_file:=''"], "learner_node ready"),
}


def read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):  # not there, or not written completely yet
        return None


def orphan(argv: list[str], started: str, mode: str, parent_signal: int, env: dict[str, str], work: Path) -> tuple:
    """Start ``argv`` under a parent under a reaper, kill the parent once ``started`` is in the
    node's output; (the reaper's result, the pids, the node's output)."""
    mark = process_tree.new_mark()
    script = f"PARENT = {PARENT!r}\n{REAPER}"
    reaper = subprocess.Popen(
        [sys.executable, "-c", script, str(work), repr(ORPHAN_EXIT), mode, *argv],
        env={**env, process_tree.MARK: mark},
        stdin=subprocess.DEVNULL,
    )
    log = work / "node.log"

    def output() -> str:
        return log.read_text(errors="replace") if log.exists() else ""

    try:
        pids = helpers.wait_for(lambda: read_json(work / "pids.json"), STARTUP, message="the reaper's pids.json")
        helpers.wait_for(
            lambda: started in output() or reaper.poll() is not None,
            STARTUP,
            message=lambda: f"{started!r} in:\n{output()}",
        )
        os.kill(pids["parent"], parent_signal)
        result = helpers.wait_for(
            lambda: read_json(work / "result.json"), ORPHAN_EXIT + 30.0, message=lambda: f"the orphan:\n{output()}"
        )
        reaper.wait(10.0)
    finally:
        if reaper.poll() is None:
            reaper.kill()
            reaper.wait()
        process_tree.kill_marked(mark)
    return result, pids, output()


@pytest.mark.parametrize("parent_signal", [signal.SIGTERM, signal.SIGKILL], ids=["sigterm", "sigkill"])
@pytest.mark.parametrize("name", list(NODES))
def test_a_node_stops_by_itself_when_its_parent_dies(
    name: str, parent_signal: signal.Signals, install_dir: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    package, exe, params, started = NODES[name]
    argv = [str(executable(install_dir, package, exe)), "--ros-args", *params]
    result, pids, text = orphan(argv, started, "file", parent_signal, ros_env, tmp_path)
    assert not result["hung"], f"{name} still ran {ORPHAN_EXIT:g} s after its parent died:\n{text}"
    assert result["node"] == 0, f"{name} exit code {result['node']}:\n{text}"
    assert f"SIGTERM received (parent pid {pids['parent']} exited): shutting down" in text, text
    assert "Traceback" not in text and "never awaited" not in text, text


def test_an_orphan_whose_output_went_through_its_dead_parent_still_stops_cleanly(
    ros_env: dict[str, str], tmp_path: Path
) -> None:
    """Under ros2 launch (screen output) or softarm-bringup the output is a pipe to the parent:
    once the parent is dead, a cleanup that prints meets EPIPE; it must not fail for that."""
    argv = [sys.executable, "-c", PRINTING_NODE]
    result, _, text = orphan(argv, "printing_node up", "pipe", signal.SIGKILL, ros_env, tmp_path)
    assert not result["hung"] and result["node"] == 0, f"{result}\n{text}"
