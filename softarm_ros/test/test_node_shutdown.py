"""run_node's signal handling, in this process: a signal stops the spin, the cleanup runs once and
a further signal cannot interrupt it, errors once shutdown has begun are a normal exit.
(tests/test_shutdown.py sends the signals to every real node process.)"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node

from softarm_ros import node as node_module
from softarm_ros.node import StopRequest, run_node

pytestmark = pytest.mark.unit


@pytest.fixture(autouse=True)
def _restore_signal_handlers() -> Iterator[None]:
    """run_node leaves its handlers installed (for the interpreter's exit); not in pytest."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


class SignalsItself(Node):
    """Sends itself ``first`` from a timer; its cleanup is hit by SIGINT and SIGTERM midway."""

    events: list[str] = []
    first = signal.SIGTERM
    raise_after_signal: BaseException | None = None

    def __init__(self) -> None:
        super().__init__("signals_itself")
        self.ticks = 0
        self.create_timer(0.01, self._tick)

    def _tick(self) -> None:
        self.ticks += 1
        if self.ticks == 1:
            os.kill(os.getpid(), self.first)  # the handler has run when kill() returns
            if self.raise_after_signal is not None:
                raise self.raise_after_signal

    def close(self) -> None:
        SignalsItself.events.append("cleanup start")
        os.kill(os.getpid(), signal.SIGINT)  # a second Ctrl-C, then a supervisor's SIGTERM
        os.kill(os.getpid(), signal.SIGTERM)
        SignalsItself.events.append("cleanup end")


@pytest.mark.parametrize("first", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_and_cleanup_runs_once_shielded(
    first: signal.Signals, capfd: pytest.CaptureFixture[str]
) -> None:
    SignalsItself.events, SignalsItself.first, SignalsItself.raise_after_signal = [], first, None
    assert run_node(SignalsItself, "signals_itself", [], cleanup=SignalsItself.close) == 0
    assert SignalsItself.events == ["cleanup start", "cleanup end"]
    err = capfd.readouterr().err
    assert f"{first.name} received: shutting down" in err
    assert "ignored 2 further signal(s) during shutdown" in err and "Traceback" not in err


def test_an_error_while_shutting_down_is_a_normal_exit(capfd: pytest.CaptureFixture[str]) -> None:
    # A callback that fails once the signal is in (here: right after it), like a publish racing
    # a context that shuts down.
    class ContextGone(Exception):
        pass

    SignalsItself.events, SignalsItself.first = [], signal.SIGINT
    SignalsItself.raise_after_signal = ContextGone("publisher's context is invalid")
    try:
        code = run_node(SignalsItself, "signals_itself", [], cleanup=SignalsItself.close)
    finally:
        SignalsItself.raise_after_signal = None
    assert code == 0 and SignalsItself.events == ["cleanup start", "cleanup end"]
    assert "Traceback" not in capfd.readouterr().err


class Fails(Node):
    cleaned: list[str] = []

    def __init__(self) -> None:
        super().__init__("fails")
        self.create_timer(0.01, self._fail)

    def _fail(self) -> None:
        raise RuntimeError("a real bug")

    def close(self) -> None:
        Fails.cleaned.append("torque off")


def test_an_error_while_running_propagates_after_the_cleanup() -> None:
    Fails.cleaned = []
    with pytest.raises(RuntimeError, match="a real bug"):
        run_node(Fails, "fails", [], cleanup=Fails.close)
    assert Fails.cleaned == ["torque off"]


def test_stop_request_counts_repeats() -> None:
    stop = StopRequest()
    assert not stop.requested
    stop(signal.SIGINT)
    stop(signal.SIGINT)
    stop(signal.SIGTERM)
    assert stop.signum == signal.SIGINT and stop.repeats == 2


class BusyPool(Node):
    """Many reentrant timers whose callbacks take a while: the MultiThreadedExecutor's pool holds a
    backlog of handler tasks that have not started when the node signals itself."""

    ran = 0

    def __init__(self) -> None:
        super().__init__("busy_pool")
        group = ReentrantCallbackGroup()
        self.timers_ = [self.create_timer(0.001, self._work, callback_group=group) for _ in range(24)]
        self.create_timer(0.2, lambda: os.kill(os.getpid(), signal.SIGTERM))

    def _work(self) -> None:
        BusyPool.ran += 1
        time.sleep(0.02)


def busy_pool_main() -> int:
    return run_node(BusyPool, "busy_pool", [], executor=lambda: MultiThreadedExecutor(num_threads=2))


def test_shutdown_leaves_no_coroutine_unawaited() -> None:
    """The handler tasks the pool never started are closed: nothing prints "coroutine ... was never
    awaited" when the executor is finally collected (at interpreter exit: the context keeps it)."""
    here = str(Path(__file__).parent)
    script = f"import sys; sys.path.insert(0, {here!r}); import test_node_shutdown as t; sys.exit(t.busy_pool_main())"
    run = subprocess.run([sys.executable, "-X", "dev", "-c", script], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "SIGTERM received: shutting down" in run.stderr
    assert "never awaited" not in run.stderr and "Traceback" not in run.stderr, run.stderr


@pytest.mark.skipif(sys.platform != "linux", reason="PR_SET_PDEATHSIG is Linux's")
def test_a_parent_gone_before_the_death_signal_was_asked_for_is_a_stop(monkeypatch: pytest.MonkeyPatch) -> None:
    """The parent may exit between this process's start and run_node's prctl: no signal would ever
    come, so follow_parent sees the changed parent pid and stops at once."""
    monkeypatch.setattr(node_module, "_PARENT_PID", os.getppid() + 100_000)
    stop = StopRequest()
    stop.follow_parent()
    assert stop.requested and stop.signum == signal.SIGTERM and stop.orphaned
    assert stop.describe() == f"SIGTERM received (parent pid {os.getppid() + 100_000} exited)"
    monkeypatch.undo()
    alive = StopRequest()
    alive.follow_parent()
    assert not alive.requested
