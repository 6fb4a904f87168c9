"""The main() every softarm node shares: init, spin until a signal or shutdown, clean up once.

Signals: rclpy's own handlers are not installed (``SignalHandlerOptions.NO``). rclpy's handler
shuts the context down the moment the signal arrives, while timers, subscriptions and worker
threads still run, so they race a dead context ("publisher's context is invalid", failed takes)
and a second Ctrl-C (``ros2 launch`` forwards one, the terminal sends another) raises
KeyboardInterrupt inside the cleanup. Here SIGINT and SIGTERM only *record* the request: the
spin loop sees it within ``POLL_S``, stops dispatching, the cleanup runs exactly once with the
context still valid, repeated signals are counted and ignored, and only then is the node
destroyed and rclpy shut down. Exit code 0.
"""

from __future__ import annotations

import atexit
import signal
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from types import FrameType

import rclpy
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.rcutils_logger import RcutilsLogger
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

POLL_S = 0.1  # spin granularity: how late a signal is noticed (Python handlers run between waits)
CALLBACK_WAIT_S = 5.0  # how long callbacks still running in executor threads may take to finish
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """SIGINT/SIGTERM handler: the first signal requests shutdown, repeats are only counted.

    It never raises and never logs (a Python signal handler runs between two bytecodes of the
    main thread, possibly inside a lock or a bus transaction), so the cleanup is shielded.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self.repeats = 0

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def __call__(self, signum: int, _frame: FrameType | None = None) -> None:
        if self.signum is None:
            self.signum = signum
        else:
            self.repeats += 1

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
            _ATEXIT_REGISTERED = True
        return True


_ATEXIT_REGISTERED = False


def _ignore_stop_signals() -> None:
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)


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
    cleanup: Callable[[Node], None] | None = None,
) -> int:
    """demo_nodes_py-style main: init, spin until SIGINT/SIGTERM or shutdown, clean up once.

    A ValueError while constructing the node (ParameterError and the like) is a refused
    configuration: logged without a traceback, exit code 2.

    ``executor`` builds the executor (default: SingleThreadedExecutor); ``cleanup`` runs once,
    after dispatching has stopped and before the node is destroyed, with the context still
    valid (torque off, ports closed, policy saved); further signals cannot interrupt it.
    A signal, KeyboardInterrupt, an external rclpy shutdown, or any error raised once shutdown
    has begun (RCLError "context is invalid", failed takes) is a normal exit, code 0; an error
    while running normally still propagates (a traceback, after the cleanup).
    """
    logger = rclpy.logging.get_logger(name)
    stop = StopRequest()
    stop.install()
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
        try:
            while not stop.requested and ex.context.ok():
                ex.spin_once(timeout_sec=POLL_S)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except Exception as e:
            if not (stop.requested or not ex.context.ok()):
                raise
            logger.info(f"ignored during shutdown: {e!r}")
        if stop.requested:
            logger.info(f"{signal.Signals(stop.signum).name} received: shutting down")
    finally:
        if ex is not None:
            ex.shutdown(timeout_sec=0.0)  # no new callbacks; running ones finish below
        if node is not None:
            code = _finish(node, ex, cleanup, logger)
        if stop.repeats:
            logger.info(f"ignored {stop.repeats} further signal(s) during shutdown")
        rclpy.try_shutdown()
    return code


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


def _fetch_outcomes(executor: Executor, logger: RcutilsLogger) -> None:
    """Read what the finished callback tasks the executor no longer looks at raised (the spin loop
    would have): logged at debug level, not printed by the tasks' finaliser."""
    for task in list(getattr(executor, "_futures", ())):
        if task.done() and task.exception() is not None:
            logger.debug(f"callback ended during shutdown: {task.exception()!r}")
