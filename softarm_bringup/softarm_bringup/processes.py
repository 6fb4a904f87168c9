"""A rig's processes: each node started as ``ros2 run`` would start it, in its own session, and
every one of them stopped however the supervisor ends.

:class:`Rig` starts the processes :mod:`.description` lists for a RigConfig (the executable in
``<prefix>/lib/<package>/``, found through the ament index, with its package's YAML and the
``-p`` overrides), in order, each in its own session so that stopping it reaches everything it
started.

Stopping (:meth:`Supervisor.stop`): SIGINT to every process group at once (rclpy shuts down
cleanly; the learner saves a policy it changed), then SIGTERM, then SIGKILL, each after a
timeout, as ``ros2 launch`` escalates. No child outlives the supervisor:

- starting a process and recording it, and the whole escalation, run with SIGINT and SIGTERM
  held (:func:`signals_held`): a handler that raises (KeyboardInterrupt, a SIGTERM handler's
  SystemExit) acts only once the block is done, so it can neither leave a started child
  unrecorded, hence never stopped, nor abandon a stop between its SIGINT and its SIGKILL;
- each child gets SIGTERM when the supervisor dies without stopping it (``PR_SET_PDEATHSIG``,
  Linux, set before the child's program starts, and the child exits at once if the supervisor
  is already gone); the nodes ask for it again themselves (softarm_ros.node.run_node). The
  kernel sends it when the *thread* that started the child ends: start them from the main
  thread (or one that outlives them).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from .description import NAMESPACE, SPECS, RigConfig, RigError, node_commands

STOP_TIMEOUT_S = 5.0


def dds_environment(environ: Mapping[str, str], domain_id: int | None, localhost_only: bool) -> dict[str, str]:
    """``environ`` with the DDS scope of a simulated rig: a domain id and, by default, discovery
    kept on this machine (the simulated rig lives on it; nothing goes on the network)."""
    env = dict(environ)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    if localhost_only:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        for name in ("ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS"):  # would widen it again
            env.pop(name, None)
    return env


def own_dds_scope(domain_id: int | None = None, localhost_only: bool = True) -> dict[str, str]:
    """Give this process (and what it starts) a DDS scope: ``domain_id``, else the environment's
    ROS_DOMAIN_ID, else one derived from the pid (two runs on one machine do not meet); discovery
    on this machine unless ``localhost_only`` is false. Returns the environment for children."""
    domain = domain_id
    if domain is None and "ROS_DOMAIN_ID" not in os.environ:
        domain = 1 + os.getpid() % 101
    env = dds_environment(os.environ, domain, localhost_only)
    os.environ.update(env)  # this process's own nodes join the same domain
    return env


# ------------------------------------------------------------------------------------ processes

try:  # looked up once here: the child, between fork and exec, should only make the call
    _PRCTL = ctypes.CDLL(None, use_errno=True).prctl if sys.platform == "linux" else None
except (OSError, AttributeError):
    _PRCTL = None
_PR_SET_PDEATHSIG = 1
HELD_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _die_with(parent: int) -> Callable[[], None]:
    """A preexec_fn: SIGTERM to the child when ``parent`` dies; if it died before the request
    took effect, no signal would come, so the child ends before its program starts."""

    def preexec() -> None:
        _PRCTL(_PR_SET_PDEATHSIG, int(signal.SIGTERM))  # type: ignore[misc]  # only used when _PRCTL is set
        if os.getppid() != parent:
            os._exit(1)

    return preexec


@contextlib.contextmanager
def signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM wait until the block is done; the first that came is then raised again
    (its own handler runs: KeyboardInterrupt, SystemExit, death by SIG_DFL).

    Python handlers run in the main thread only, so elsewhere nothing can interrupt the block and
    nothing is changed. A handler that raises while the handlers are being swapped (before the
    block starts, or after it ended) still finds every handler put back."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []
    previous: dict[int, Any] = {}
    try:
        for sig in HELD_SIGNALS:
            previous[sig] = signal.signal(sig, lambda signum, _frame: came.append(signum))
        yield
    finally:
        _restore_handlers(list(previous.items()))
        if came:
            signal.raise_signal(came[0])


def _restore_handlers(handlers: list[tuple[int, Any]]) -> None:
    """Put each handler back, even if one that is back already raises meanwhile."""
    if not handlers:
        return
    try:
        sig, handler = handlers[0]
        signal.signal(sig, signal.SIG_DFL if handler is None else handler)
    finally:
        _restore_handlers(handlers[1:])


class Managed:
    """One started process; its output goes to a log file and/or this terminal (prefixed)."""

    def __init__(
        self, name: str, popen: subprocess.Popen[bytes], log_path: Path | None, log: IO[bytes] | None, echo: bool
    ) -> None:
        self.name, self.popen, self.log_path, self._log = name, popen, log_path, log
        self._lines: deque[str] = deque(maxlen=2000)
        self._pump: threading.Thread | None = None
        if popen.stdout is not None:  # piped: a thread copies it to the log and the terminal
            self._pump = threading.Thread(
                target=self._copy, args=(popen.stdout, echo), daemon=True, name=f"output-{name}"
            )
            self._pump.start()

    @property
    def pid(self) -> int:
        return self.popen.pid

    def _copy(self, stream: IO[bytes], echo: bool) -> None:
        for raw in iter(stream.readline, b""):
            if self._log is not None and not self._log.closed:
                self._log.write(raw)
                self._log.flush()
            line = raw.decode(errors="replace").rstrip("\n")
            self._lines.append(line)
            if echo:
                print(f"[{self.name}] {line}", file=sys.stderr, flush=True)
        stream.close()

    def output(self) -> str:
        """What it printed so far (the last 2000 lines when piped)."""
        if self._pump is not None or self.log_path is None:
            return "\n".join(self._lines)
        if self._log is not None and not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def tail(self, lines: int = 30) -> str:
        if self._pump is None and self.log_path is None:
            return "(its output went to the terminal)"
        return "\n".join(self.output().splitlines()[-lines:])

    def close(self) -> None:
        if self._pump is not None:
            self._pump.join(timeout=2.0)
        if self._log is not None:
            self._log.close()


class Supervisor:
    """Starts processes in their own sessions and stops all of them (see the module docstring).

    Output of each process: ``log_dir/<name>.log`` when ``log_dir`` is given, and/or this
    terminal, each line prefixed with ``[name]`` (``echo``), like ``ros2 launch``.
    """

    def __init__(self, log_dir: Path | None = None, env: Mapping[str, str] | None = None, echo: bool = False) -> None:
        self.log_dir = log_dir
        self.env = None if env is None else dict(env)
        self.echo = echo
        self.procs: list[Managed] = []
        self.exit_codes: dict[str, int] = {}

    def start(self, name: str, argv: Sequence[str], *, capture: bool = True) -> Managed:
        """Start ``argv``; ``capture=False``: its output goes straight to this terminal."""
        log_path = fh = None
        if capture and self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log_path = self.log_dir / f"{name}.log"
            fh = open(log_path, "wb")  # noqa: SIM115 - closed in stop()
        piped = capture and self.echo
        stdout = subprocess.PIPE if piped else fh
        with signals_held():  # a child started is a child recorded (and so stopped)
            try:
                popen = subprocess.Popen(
                    list(argv),
                    env=self.env,
                    stdin=subprocess.DEVNULL,
                    stdout=stdout,
                    stderr=subprocess.STDOUT if stdout is not None else None,
                    start_new_session=True,
                    preexec_fn=_die_with(os.getpid()) if _PRCTL else None,
                )
            except OSError as exc:
                if fh:
                    fh.close()
                raise RigError(f"cannot start {name}: {exc}") from exc
            managed = Managed(name, popen, log_path, fh, piped)
            self.procs.append(managed)
        return managed

    def check(self) -> None:
        """Raise RigError when a process has exited (they all should run until stop())."""
        for m in self.procs:
            code = m.popen.poll()
            if code is not None:
                raise RigError(f"{m.name} (pid {m.pid}) exited with code {code}; its last output:\n{m.tail()}")

    def wait(
        self, predicate: Callable[[], Any], timeout: float, what: str | Callable[[], str], interval: float = 0.05
    ) -> Any:
        """Poll ``predicate`` until truthy, checking meanwhile that every process still runs."""
        deadline = time.monotonic() + timeout
        while True:
            result = predicate()
            if result:
                return result
            self.check()
            if time.monotonic() > deadline:
                raise RigError(f"timed out after {timeout:g} s waiting for {what() if callable(what) else what}")
            time.sleep(interval)

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> dict[str, int]:
        """Stop everything (idempotent); return {name: exit code} (negative: killed by that signal).

        SIGINT, SIGTERM, SIGKILL to each process group, ``timeout`` apart; a signal to this
        process meanwhile waits until every child is gone (:func:`signals_held`)."""
        with signals_held():
            live = [m for m in self.procs if m.popen.poll() is None]
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
                live = [m for m in live if m.popen.poll() is None]
                if not live:
                    break
                for m in live:
                    with contextlib.suppress(ProcessLookupError, PermissionError):
                        os.killpg(m.pid, sig)
                deadline = time.monotonic() + timeout
                for m in live:
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        m.popen.wait(max(0.0, deadline - time.monotonic()))
            for m in self.procs:
                m.popen.wait()
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(m.pid, signal.SIGKILL)  # stragglers left in its group
                m.close()
                self.exit_codes[m.name] = m.popen.returncode
        return dict(self.exit_codes)

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class Rig(Supervisor):
    """A rig's processes (``config.node_names()``, in start order) under a Supervisor."""

    def __init__(
        self, config: RigConfig, log_dir: Path | None = None, env: Mapping[str, str] | None = None, echo: bool = False
    ) -> None:
        super().__init__(log_dir, env, echo)
        self.config = config
        self.commands = node_commands(config)

    def start_nodes(self, timeout: float = 60.0) -> list[Managed]:
        """Start the processes in order; one marked ``after_started`` (NodeSpec) only once those
        before it are up: the drivers once the emulator's ptys exist, the learner last.

        A DDS participant that appears while the others are still starting can take seconds to
        be discovered by them (Fast DDS repeats its announcements only every few seconds):
        meanwhile the learner would see cpg_node's subscription while cpg_node does not yet
        match the learner's writer, and the first volatile cpg/params would be lost.
        """
        started: list[Managed] = []
        for c in self.commands:
            if c.spec.after_started and started:
                self.wait_started(started, timeout)
            started.append(self.start(c.name, c.argv()))
        return started

    def wait_started(self, procs: Sequence[Managed], timeout: float) -> None:
        """Until each has logged its start-up line (see NodeSpec.started)."""
        marks = {m.name: SPECS[m.name].started for m in procs if m.name in SPECS}
        if self.log_dir is None and not self.echo:  # output not seen: nothing to wait on
            return

        def missing() -> list[str]:
            return [m.name for m in procs if m.name in marks and marks[m.name] not in m.output()]

        self.wait(lambda: not missing(), timeout, lambda: f"{', '.join(missing())} to start")

    def describe(self) -> list[dict[str, Any]]:
        return [
            {
                "name": m.name,
                "pid": m.pid,
                "log": str(m.log_path) if m.log_path else None,
                "exit_code": self.exit_codes.get(m.name),
            }
            for m in self.procs
        ]


def graph_missing(node: Any, config: RigConfig) -> list[str]:
    """What of the rig's graph a node does not see yet ([] = everything is up)."""
    ns = NAMESPACE
    checks = {
        "sim_node": (lambda: node.count_publishers(f"{ns}/tracker/pose") > 0, "sim_node publishing tracker/pose"),
        "tracker_node": (
            lambda: node.count_publishers(f"{ns}/tracker/pose") > 0,
            "tracker_node publishing tracker/pose",
        ),
        "motor_node": (lambda: node.count_publishers(f"{ns}/joint_states") > 0, "motor_node publishing joint_states"),
        "cpg_node": (lambda: node.count_subscribers(f"{ns}/cpg/params") > 0, "cpg_node subscribed to cpg/params"),
        "estimator_node": (
            lambda: node.count_subscribers(f"{ns}/tracker/pose") > 0,
            "estimator_node subscribed to tracker/pose",
        ),
        "learner_node": (
            lambda: node.count_publishers(f"{ns}/learner/progress") > 0,
            "learner_node publishing learner/progress",
        ),
        "marker_node": (lambda: node.count_publishers(f"{ns}/markers") > 0, "marker_node publishing markers"),
    }
    return [what for name, (ok, what) in checks.items() if name in config.node_names() and not ok()]
