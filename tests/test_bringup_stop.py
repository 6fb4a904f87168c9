"""softarm-bringup's sim rig stopped as a script stops it, on a loaded machine, leaves no process.

A script's stop is SIGINT, then SIGTERM 3 s later if softarm-bringup is still there. Ten such
stops in a row, with a CPU hog beside the rig, each at another moment: while softarm-bringup is
starting its children, once sim_node is up (the others still starting), and with the whole rig
up. After each, softarm-bringup has exited 0 and not one process it started is alive: every
process carries a mark in its environment, and /proc is searched for it (a child that was
started but never recorded, or one reparented to PID 1, is found all the same).

The rig starts without a policy (learner_node then refuses requests; nothing here asks it any).

The two races behind an orphaned sim_node, each made certain with a stand-in child (unit): a
signal whose handler raises while a child is being started (it was started but never recorded,
so never stopped), and a SIGTERM whose SystemExit lands inside the stop (the escalation was
abandoned after SIGINT, and a child that did not stop on SIGINT was left running).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import process_tree
import pytest
from graph_support import executable

import helpers
from softarm_bringup import processes

STOPS = 10
TERM_AFTER_S = 3.0  # the script's SIGTERM follows its SIGINT
STARTUP = 120.0  # s: the whole rig on a loaded 2-core machine
EXIT = 60.0  # s: softarm-bringup's escalation is bounded by 2 x STOP_TIMEOUT_S and a SIGKILL
# When SIGINT comes: a line of softarm-bringup's output.
MOMENTS = {
    "starting its children": "starting sim_node:",
    "sim_node up": "[sim_node] [INFO]",
    "the rig up": "rig up on ROS_DOMAIN_ID=",
}


def stop_like_a_script(proc: subprocess.Popen[bytes]) -> None:
    os.kill(proc.pid, signal.SIGINT)
    try:
        proc.wait(TERM_AFTER_S)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGTERM)


def start_bringup(bringup: str, env: dict[str, str], work: Path, mark: str) -> tuple[subprocess.Popen[bytes], Path]:
    """softarm-bringup's sim rig, every process marked ``mark``; (its Popen, its output file)."""
    log = work / "bringup.log"
    cmd = [bringup, "--policy", str(work / "no-policy.npz"), "--log-dir", str(work / "logs")]
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            cmd,
            env={**env, process_tree.MARK: mark},
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    return proc, log


def wait_line(proc: subprocess.Popen[bytes], log: Path, line: str) -> None:
    helpers.wait_for(
        lambda: line in log.read_text(errors="replace") or proc.poll() is not None,
        STARTUP,
        message=lambda: f"{line!r} in softarm-bringup's output:\n{log.read_text(errors='replace')}",
    )
    assert proc.poll() is None, log.read_text(errors="replace")


def stop_once(bringup: str, env: dict[str, str], work: Path, moment: str, line: str) -> None:
    """Start softarm-bringup, stop it like a script once ``line`` is in its output; nothing it
    started may be alive once it has exited."""
    mark = process_tree.new_mark()
    proc, log = start_bringup(bringup, env, work, mark)
    try:
        wait_line(proc, log, line)
        started = process_tree.marked(mark)
        stop_like_a_script(proc)
        code = proc.wait(EXIT)
        survivors = process_tree.marked(mark)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        left = process_tree.kill_marked(mark)
    output = log.read_text(errors="replace")
    assert not survivors and not left, (
        f"{moment}: still running after softarm-bringup exited: {survivors or left}; at the stop: {started}\n{output}"
    )
    assert code == 0 and "stopped: " in output, f"{moment}: softarm-bringup exit code {code}\n{output}"


@pytest.mark.graph
@pytest.mark.timeout(1500)
def test_ten_int_then_term_stops_at_load_leave_no_process(
    install_dir: Path, ros_env: dict[str, str], tmp_path: Path
) -> None:
    bringup = str(executable(install_dir, "softarm_bringup", "softarm-bringup"))
    moments = list(MOMENTS.items())
    with process_tree.cpu_hog(seconds=1400):
        for k in range(STOPS):
            moment, line = moments[k % len(moments)]
            work = tmp_path / f"stop-{k + 1:02d}"
            work.mkdir()
            stop_once(bringup, ros_env, work, f"stop {k + 1} of {STOPS} ({moment})", line)


@pytest.mark.graph
def test_the_rig_dies_with_a_killed_bringup(install_dir: Path, ros_env: dict[str, str], tmp_path: Path) -> None:
    """SIGKILL leaves softarm-bringup no time to stop anything: the kernel sends each node SIGTERM
    as its parent dies, and each stops itself."""
    mark = process_tree.new_mark()
    bringup = str(executable(install_dir, "softarm_bringup", "softarm-bringup"))
    proc, log = start_bringup(bringup, ros_env, tmp_path, mark)
    try:
        wait_line(proc, log, MOMENTS["the rig up"])
        nodes = {pid: cmd for pid, cmd in process_tree.marked(mark).items() if pid != proc.pid}
        assert len(nodes) == 4, nodes
        proc.kill()
        proc.wait()
        helpers.wait_for(
            lambda: not process_tree.marked(mark),
            EXIT,
            message=lambda: f"the nodes to stop by themselves; still running: {process_tree.marked(mark)}",
        )
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        process_tree.kill_marked(mark)


# ------------------------------------------------------------------ the races, made certain

# A child that ignores SIGINT (as a node still starting up, or a stuck one, in effect does).
STUBBORN = (
    "import signal, time\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\nprint('up', flush=True)\ntime.sleep(600)\n"
)


@pytest.fixture
def restore_handlers() -> Iterator[None]:
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


@pytest.fixture
def mark() -> Iterator[str]:
    value = process_tree.new_mark()
    yield value
    process_tree.kill_marked(value)


def _raise(exc: type[BaseException]) -> Callable[[int, object], None]:
    def handler(signum: int, _frame: object) -> None:
        raise exc(128 + signum) if exc is SystemExit else exc()

    return handler


@pytest.mark.unit
def test_a_signal_while_a_child_starts_cannot_leave_it_unrecorded(
    monkeypatch: pytest.MonkeyPatch, restore_handlers: None, mark: str, tmp_path: Path
) -> None:
    """Ctrl-C lands right after the fork (here: sent by the Popen stand-in itself): the child is
    recorded before KeyboardInterrupt is raised, so stop() reaches it."""
    real_popen = subprocess.Popen

    def popen_then_signal(*args: Any, **kwargs: Any) -> subprocess.Popen[bytes]:
        child = real_popen(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGINT)  # Python runs the handler before this returns
        return child

    signal.signal(signal.SIGINT, _raise(KeyboardInterrupt))
    monkeypatch.setattr(processes.subprocess, "Popen", popen_then_signal)
    sup = processes.Supervisor(log_dir=tmp_path, env={**os.environ, process_tree.MARK: mark})
    with pytest.raises(KeyboardInterrupt):
        sup.start("child", [sys.executable, "-c", STUBBORN])
    assert [m.name for m in sup.procs] == ["child"]
    codes = sup.stop(timeout=1.0)
    assert codes["child"] in (-signal.SIGINT, -signal.SIGTERM) and not process_tree.marked(mark)


@pytest.mark.unit
def test_a_sigterm_during_the_stop_cannot_abandon_it(restore_handlers: None, mark: str, tmp_path: Path) -> None:
    """A script's SIGTERM arrives while the children still have their SIGINT: the escalation goes
    on to SIGTERM for the child that ignored SIGINT, and the SystemExit comes only after it."""
    signal.signal(signal.SIGTERM, _raise(SystemExit))
    sup = processes.Supervisor(log_dir=tmp_path, env={**os.environ, process_tree.MARK: mark})
    child = sup.start("child", [sys.executable, "-c", STUBBORN])
    helpers.wait_for(lambda: "up" in child.output(), 30.0, message=child.output)
    later = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGTERM))
    later.start()
    try:
        with pytest.raises(SystemExit):
            sup.stop(timeout=1.5)
    finally:
        later.cancel()
    assert sup.exit_codes == {"child": -signal.SIGTERM} and not process_tree.marked(mark)


@pytest.mark.unit
def test_held_signals_come_after_the_block_and_nothing_elsewhere_changes(restore_handlers: None) -> None:
    came: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, _frame: came.append(signum))
    with processes.signals_held():
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)
        assert came == []
    assert came == [signal.SIGINT]  # the first one, once
    handler = signal.getsignal(signal.SIGINT)
    seen: list[object] = []

    def elsewhere() -> None:
        with processes.signals_held():
            seen.append(signal.getsignal(signal.SIGINT))

    t = threading.Thread(target=elsewhere)
    t.start()
    t.join()
    assert seen == [handler]
