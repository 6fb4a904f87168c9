"""The main() every softarm node shares: init, spin until a signal or shutdown, clean up once.

Signals: rclpy's own handlers are not installed (``SignalHandlerOptions.NO``). rclpy's handler
shuts the context down the moment the signal arrives, while timers, subscriptions and worker
threads still run, so they race a dead context ("publisher's context is invalid", failed takes)
and a second Ctrl-C (``ros2 launch`` forwards one, the terminal sends another) raises
KeyboardInterrupt inside the cleanup. Here SIGINT and SIGTERM only *record* the request: the
spin loop sees it within ``POLL_S``, stops dispatching, the cleanup runs exactly once with the
context still valid, repeated signals are counted and ignored, and only then is the node
destroyed and rclpy shut down. Exit code 0. A node with work in flight (an action goal whose
client waits for its result) drains it first: ``drain`` ends that work while the executor still
spins, for at most ``DRAIN_S``, since rclpy sends an action result from an executor task.

A node dies with whatever started it (``ros2 launch``, ``ros2 run``, softarm-bringup, a test):
run_node asks the kernel for SIGTERM when the parent exits (Linux ``PR_SET_PDEATHSIG``), which
is then an ordinary stop, and stops at once if the parent is already gone; an orphan's writes to
stdout and stderr that find no reader (a pipe to the dead parent) are dropped, so its cleanup
still runs to the end. Shutdown is bounded:
callbacks still running get ``CALLBACK_WAIT_S``, handler tasks that never started are closed,
and an interpreter exit that hangs anyway (a thread that will not end, DDS teardown) is cut
short after ``EXIT_GRACE_S`` with the threads' stacks on stderr, so that no orphan outlives
its supervisor.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import faulthandler
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from types import FrameType
from typing import Any

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.rcutils_logger import RcutilsLogger
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

POLL_S = 0.1  # spin granularity: how late a signal is noticed (Python handlers run between waits)
CALLBACK_WAIT_S = 5.0  # how long callbacks still running in executor threads may take to finish
DRAIN_S = 5.0  # how long a node's drain may keep the executor spinning after a stop
DRAIN_POLL_S = 0.02
# From the start of the interpreter's exit (threads joined, DDS torn down) to a forced one; a
# supervisor escalates to SIGKILL after 10 s, so a healthy exit takes far less.
EXIT_GRACE_S = 15.0
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
PARENT_DEATH_SIGNAL = signal.SIGTERM
_PR_SET_PDEATHSIG = 1
# As early as this process can know it: the parent may die before run_node asks to follow it.
_PARENT_PID = os.getppid()


class StopRequest:
    """SIGINT/SIGTERM handler: the first signal requests shutdown, repeats are only counted.

    It never raises and never logs (a Python signal handler runs between two bytecodes of the
    main thread, possibly inside a lock or a bus transaction), so the cleanup is shielded.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self.repeats = 0
        self.orphaned = False  # the signal is the parent's death (or the parent was gone already)

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def __call__(self, signum: int, _frame: FrameType | None = None) -> None:
        if self.signum is None:
            self.signum = signum
            self.orphaned = os.getppid() != _PARENT_PID
        else:
            self.repeats += 1

    def describe(self) -> str:
        name = signal.Signals(self.signum).name if self.signum is not None else "stop"
        return f"{name} received" + (f" (parent pid {_PARENT_PID} exited)" if self.orphaned else "")

    def install(self) -> bool:
        """Become the handler of SIGINT and SIGTERM (only possible in the main thread).

        The handlers stay installed after run_node returns: a late signal while the interpreter
        joins threads at exit must not turn into a KeyboardInterrupt traceback. At exit they
        become SIG_IGN: finalisation resets Python-level handlers to SIG_DFL, and a second
        Ctrl-C arriving while DDS tears down would then kill the process (exit 130/143).
        """
        if threading.current_thread() is not threading.main_thread():
            return False
        for sig in STOP_SIGNALS:
            signal.signal(sig, self)
        global _ATEXIT_REGISTERED
        if not _ATEXIT_REGISTERED:
            atexit.register(_ignore_stop_signals)
            _register_before_thread_joins(_bound_the_exit)
            _ATEXIT_REGISTERED = True
        return True

    def follow_parent(self) -> None:
        """Get PARENT_DEATH_SIGNAL when the parent exits; stop now if it has exited already.

        Call it once the handlers are in, so that the signal is an ordinary stop. The kernel
        sends it when the parent *thread* that started this process ends (a supervisor must
        start its children from a thread that outlives them: its main thread)."""
        if _PRCTL is None or _PRCTL(_PR_SET_PDEATHSIG, int(PARENT_DEATH_SIGNAL)) != 0:
            return
        if os.getppid() != _PARENT_PID:  # died before the request: no signal will come
            self(PARENT_DEATH_SIGNAL)


_ATEXIT_REGISTERED = False
try:
    _PRCTL = ctypes.CDLL(None, use_errno=True).prctl if sys.platform == "linux" else None
except (OSError, AttributeError):
    _PRCTL = None


def _ignore_stop_signals() -> None:
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


def _register_before_thread_joins(func: Callable[[], None]) -> None:
    """Run ``func`` when the interpreter starts to exit, before it joins the remaining threads
    (CPython's threading hook; plain atexit, which runs after the joins, elsewhere)."""
    hook = getattr(threading, "_register_atexit", None)
    if callable(hook):
        hook(func)
    else:
        atexit.register(func)


def _bound_the_exit() -> None:
    """Arm a forced exit: a thread that will not end or a teardown that hangs must not keep an
    orphan alive with its stop signals ignored. faulthandler's watchdog (a C thread) prints
    every thread's stack and exits 1; SIGALRM ends what runs after Python has finalised."""
    faulthandler.dump_traceback_later(EXIT_GRACE_S, exit=True)
    signal.alarm(int(EXIT_GRACE_S) + 5)


class _ReaderGone:
    """A text stream that drops what it is given once nobody reads it any more (EPIPE): an
    orphan's output often went through its dead parent (``ros2 launch``'s screen, a supervisor's
    pipe), and a cleanup that prints must not fail there, nor the exit's final flush."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except (BrokenPipeError, ValueError):  # reader gone, or the stream closed
            self._stream = open(os.devnull, "w")  # noqa: SIM115 - lives as long as the process
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except (BrokenPipeError, ValueError):
            self._stream = open(os.devnull, "w")  # noqa: SIM115 - lives as long as the process

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _outlive_the_reader() -> None:
    """Once the parent is gone: stdout and stderr writes that find no reader are dropped."""
    if sys.stdout is not None:
        sys.stdout = _ReaderGone(sys.stdout)  # type: ignore[assignment]
    if sys.stderr is not None:
        sys.stderr = _ReaderGone(sys.stderr)  # type: ignore[assignment]


def _wait_for_callbacks(executor: Executor, timeout: float) -> bool:
    """Wait until callbacks already running in executor threads have returned.

    Executor.shutdown(timeout_sec) should do this, but jazzy's sets ``_is_shutdown`` and then
    skips the wait behind ``if not self._is_shutdown``; its work tracker is what it would use.
    """
    tracker = getattr(executor, "_work_tracker", None)
    wait = getattr(tracker, "wait", None)
    return bool(wait(timeout)) if callable(wait) else True


def run_node(
    factory: Callable[[], Node],
    name: str,
    args: list[str] | None = None,
    *,
    executor: Callable[[], Executor] | None = None,
    drain: Callable[[Node], Callable[[], bool]] | None = None,
    cleanup: Callable[[Node], None] | None = None,
) -> int:
    """demo_nodes_py-style main: init, spin until SIGINT/SIGTERM or shutdown, clean up once.

    A ValueError while constructing the node (ParameterError and the like) is a refused
    configuration: logged without a traceback, exit code 2.

    ``executor`` builds the executor (default: SingleThreadedExecutor); ``drain``, at a stop
    signal, starts ending the node's work in flight and returns whether it has ended: the executor
    spins on (at most ``DRAIN_S``) until it has and every callback a finished future scheduled
    (an action result to send) has run; ``cleanup`` runs once,
    after dispatching has stopped and before the node is destroyed, with the context still
    valid (torque off, ports closed, policy saved); further signals cannot interrupt it.
    A signal, KeyboardInterrupt, an external rclpy shutdown, or any error raised once shutdown
    has begun (RCLError "context is invalid", failed takes) is a normal exit, code 0; an error
    while running normally still propagates (a traceback, after the cleanup).
    """
    logger = rclpy.logging.get_logger(name)
    stop = StopRequest()
    if stop.install():
        stop.follow_parent()
    # Before rclpy.init: a signal during start-up (parameters, ports) then also ends cleanly.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node: Node | None = None
    ex: Executor | None = None
    code = 0
    try:
        try:
            node = factory()
        except ValueError as e:
            logger.fatal(f"bad parameters, not starting: {e}")
            return 2
        logger = node.get_logger()
        ex = executor() if executor is not None else SingleThreadedExecutor()
        ex.add_node(node)
        _spin(ex, stop, logger)
        if stop.requested:
            logger.info(f"{stop.describe()}: shutting down")
            if drain is not None and not _drained(ex, drain(node)):
                logger.warning(f"work still in flight after {DRAIN_S:g} s of draining; shutting down anyway")
    finally:
        if stop.orphaned:
            _outlive_the_reader()
        if ex is not None:
            ex.shutdown(timeout_sec=0.0)  # no new callbacks; running ones finish below
        if node is not None:
            code = _finish(node, ex, cleanup, logger)
        if stop.repeats:
            logger.info(f"ignored {stop.repeats} further signal(s) during shutdown")
        rclpy.try_shutdown()
    return code


def _spin(ex: Executor, stop: StopRequest, logger: RcutilsLogger) -> None:
    """Dispatch callbacks until a stop signal or the context's shutdown."""
    try:
        while not stop.requested and ex.context.ok():
            ex.spin_once(timeout_sec=POLL_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as e:
        if not (stop.requested or not ex.context.ok()):
            raise
        logger.info(f"ignored during shutdown: {e!r}")


def _drained(executor: Executor, drained: Callable[[], bool]) -> bool:
    """Spin ``executor`` until ``drained()`` and no future's done callback waits to run, or DRAIN_S."""
    deadline = time.monotonic() + DRAIN_S
    while executor.context.ok() and time.monotonic() < deadline:
        if drained() and not _callbacks_pending(executor):
            return True
        with contextlib.suppress(Exception):  # a failed take while the graph goes away
            executor.spin_once(timeout_sec=DRAIN_POLL_S)
    return False


def _callbacks_pending(executor: Executor) -> bool:
    """A task made by ``create_task`` (a future's done callback: no entity) has not finished."""
    lock = getattr(executor, "_tasks_lock", None)
    if lock is None:
        return False
    with lock:
        return any(entity is None and not task.done() for task, entity, _ in getattr(executor, "_tasks", ()))


def _finish(node: Node, ex: Executor | None, cleanup: Callable[[Node], None] | None, logger: RcutilsLogger) -> int:
    """Cleanup (once), wait for callbacks in executor threads, destroy the node; exit code."""
    code = 0
    if cleanup is not None:
        try:
            cleanup(node)
        except Exception as e:  # noqa: BLE001 - report it and still destroy the node
            logger.error(f"cleanup failed: {e!r}")
            code = 1
    if ex is not None:
        _drop_queued(ex)
        _close_unstarted(ex)
        if not _wait_for_callbacks(ex, CALLBACK_WAIT_S):
            logger.warning(f"callbacks still running after {CALLBACK_WAIT_S:g} s; destroying the node anyway")
    try:
        node.destroy_node()
    except Exception as e:  # noqa: BLE001 - a handle that shutdown already invalidated
        logger.debug(f"destroy_node: {e!r}")
    if ex is not None:
        _fetch_outcomes(ex, logger)
    return code


def _drop_queued(executor: Executor) -> None:
    """Cancel the callbacks a MultiThreadedExecutor handed to its thread pool that have not started.

    Run after the node is destroyed, such a callback's take fails ("cannot use Destroyable") and
    its task prints "The following exception was never retrieved" at exit."""
    pool = getattr(executor, "_executor", None)
    if isinstance(pool, ThreadPoolExecutor):
        pool.shutdown(wait=False, cancel_futures=True)


def _close_unstarted(executor: Executor) -> None:
    """Cancel the handler tasks the executor made but will never run: each holds a coroutine that
    would otherwise be collected un-awaited ("coroutine 'Executor._make_handler.<locals>.handler'
    was never awaited" at exit). Cancelling closes it; a task running in a pool thread holds its
    lock and is left to finish."""
    lock = getattr(executor, "_tasks_lock", None)
    if lock is None:
        return
    with lock:
        tasks = [entry[0] for entry in getattr(executor, "_tasks", ())]
    tasks += list(getattr(executor, "_futures", ()))
    for task in tasks:
        task_lock = getattr(task, "_task_lock", None)
        if task_lock is None or not task_lock.acquire(blocking=False):
            continue
        try:
            with contextlib.suppress(Exception):  # a done callback on a shut-down executor
                task.cancel()
        finally:
            task_lock.release()


def _fetch_outcomes(executor: Executor, logger: RcutilsLogger) -> None:
    """Read what the finished callback tasks the executor no longer looks at raised (the spin loop
    would have): logged at debug level, not printed by the tasks' finaliser."""
    for task in list(getattr(executor, "_futures", ())):
        if task.done() and task.exception() is not None:
            logger.debug(f"callback ended during shutdown: {task.exception()!r}")
