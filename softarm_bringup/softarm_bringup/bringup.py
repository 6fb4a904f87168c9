"""Bring up a rig (``--rig sim|emulated|real``), each node its own process, as :mod:`.description` says.

``softarm-bringup`` does here what ``ros2 launch softarm_bringup softarm_<rig>.launch.py`` does on
a full Jazzy install (the venv has no ``ros2 launch``), from the same description: every node is
started exactly as ``ros2 run <package> <executable> --ros-args --params-file <its package's
config YAML> -p ...`` would start it (the executable in ``<prefix>/lib/<package>/``, found
through the ament index), in its own session, so stopping it reaches everything it started.

Time: on the sim rig with ``time_scale > 0`` the simulator owns simulated time
(``publish_clock:=true``, ``time_scale``) and the other three run with ``use_sim_time:=true``, so
the whole graph runs up to ``time_scale`` times faster than real time; ``time_scale = 0`` and the
emulated and real rigs run on the wall clock.

Stopping (:meth:`Supervisor.stop`): SIGINT to every process group at once (rclpy shuts down
cleanly; the learner saves a policy it changed), then SIGTERM, then SIGKILL, each after a
timeout. Children also get SIGTERM if the supervising thread dies without stopping them
(``PR_SET_PDEATHSIG``, Linux), so a SIGKILLed demo does not leave a rig running.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from .description import (  # noqa: F401 (re-exported: the rig's API in one place)
    DEFAULT_POLICY,
    NAMESPACE,
    NODES,
    RIG_NAMES,
    RIGS,
    SPECS,
    NodeCommand,
    NodeSpec,
    RigConfig,
    RigError,
    executable_path,
    node_commands,
    node_parameters,
    params_file_path,
    ros_value,
)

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


# ------------------------------------------------------------------------------------ processes

try:  # looked up once here: the child, between fork and exec, should only make the call
    _PRCTL = ctypes.CDLL(None, use_errno=True).prctl if sys.platform == "linux" else None
except (OSError, AttributeError):
    _PRCTL = None


def _die_with_parent() -> None:
    _PRCTL(1, signal.SIGTERM)  # type: ignore[misc]  # PR_SET_PDEATHSIG; only a preexec_fn when _PRCTL is set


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
        try:
            popen = subprocess.Popen(
                list(argv),
                env=self.env,
                stdin=subprocess.DEVNULL,
                stdout=stdout,
                stderr=subprocess.STDOUT if stdout is not None else None,
                start_new_session=True,
                preexec_fn=_die_with_parent if _PRCTL else None,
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
        """Stop everything (idempotent); return {name: exit code} (negative: killed by that signal)."""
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


# ---------------------------------------------------------------------------------- softarm-bringup


def _yes(text: str) -> bool:
    """A launch-style boolean (true/false, 1/0, yes/no)."""
    t = text.strip().lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def build_parser() -> argparse.ArgumentParser:
    d = RigConfig()
    p = argparse.ArgumentParser(
        prog="softarm-bringup",
        description="Start a rig under /softarm, each node its own process with its package's YAML, and keep it "
        "running until Ctrl-C; then stop every process. sim: sim_node, cpg_node, estimator_node, learner_node; "
        "emulated: pcc_rig_emulator, tracker_node, motor_node and the same three; real: tracker_node, motor_node "
        "and the same three. What `ros2 launch softarm_bringup softarm_{sim,emulated,rig}.launch.py` does on a "
        "full ROS 2 Jazzy install (from the same description).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--rig",
        choices=RIG_NAMES,
        default=d.rig,
        help="sim: the simulator; emulated: the device emulators with the PCC arm under the real "
        "drivers; real: the drivers on the serial ports (both wall clock)",
    )
    p.add_argument(
        "--time-scale",
        type=float,
        default=d.time_scale,
        help="sim rig: sim seconds per wall second (sim_node publishes /clock, the others use_sim_time); "
        "0 = real time on the wall clock",
    )
    p.add_argument(
        "--policy",
        type=Path,
        default=d.policy_file,
        help="policy file for learner_node (softarm-experiment writes one)",
    )
    p.add_argument(
        "--save-file",
        type=Path,
        default=d.save_file,
        help="where learner_node saves a policy it changed (default: --policy)",
    )
    p.add_argument("--frequency", type=float, default=d.frequency_hz, help="CPG and estimator frequency, Hz")
    p.add_argument(
        "--fidelity", choices=("kinematic", "realistic"), default=d.fidelity, help="sim rig: simulator preset"
    )
    p.add_argument("--seed", type=int, default=d.seed, help="simulator noise and learner exploration seed")
    p.add_argument(
        "--modules",
        type=int,
        default=d.modules,
        help="arm modules in series, three tendons each (the policy must be for the same layout)",
    )
    p.add_argument(
        "--estimator-rate",
        type=float,
        default=d.estimator_rate_hz,
        help="estimator/features messages per second of stamp time (0 = one per pose)",
    )
    p.add_argument(
        "--dynamixel-link", default=d.dynamixel_link, help="emulated rig: the emulated motor bus (motor_node's port)"
    )
    p.add_argument(
        "--trakstar-link", default=d.trakstar_link, help="emulated rig: the emulated tracker (tracker_node's port)"
    )
    p.add_argument("--lag", type=float, default=d.lag_s, help="emulated rig: servo first-order lag, s")
    p.add_argument(
        "--tracker-noise",
        type=float,
        default=d.tracker_noise_m,
        help="emulated rig: tracker white position noise (std), m",
    )
    p.add_argument("--tracker-port", default=d.tracker_port, help="real rig: trakSTAR serial port")
    p.add_argument("--motor-port", default=d.motor_port, help="real rig: Dynamixel bus serial port")
    p.add_argument(
        "--markers",
        nargs="?",
        const=True,
        default=d.markers,
        type=_yes,
        help="also start marker_node (RViz markers on /softarm/markers); `--markers` or `--markers true`",
    )
    p.add_argument(
        "--nodes", nargs="+", choices=tuple(SPECS), help="start only these of the rig's nodes (default: all of them)"
    )
    p.add_argument("--log-dir", type=Path, help="also write each node's output to LOG_DIR/<node>.log")
    p.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: the environment's)")
    p.add_argument(
        "--network",
        action="store_true",
        help="keep the environment's DDS discovery range (default: LOCALHOST, this machine only)",
    )
    p.add_argument(
        "--print", dest="print_only", action="store_true", help="only print the equivalent `ros2 run` lines and exit"
    )
    return p


def config_from_args(args: argparse.Namespace) -> RigConfig:
    """The RigConfig of softarm-bringup's options (the launch files: description.config_from_launch)."""
    return RigConfig(
        rig=args.rig,
        time_scale=args.time_scale,
        policy_file=args.policy,
        save_file=args.save_file,
        frequency_hz=args.frequency,
        fidelity=args.fidelity,
        seed=args.seed,
        modules=args.modules,
        estimator_rate_hz=args.estimator_rate,
        dynamixel_link=args.dynamixel_link,
        trakstar_link=args.trakstar_link,
        lag_s=args.lag,
        tracker_noise_m=args.tracker_noise,
        tracker_port=args.tracker_port,
        motor_port=args.motor_port,
        markers=args.markers,
        nodes=None if args.nodes is None else tuple(args.nodes),
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    config = config_from_args(args)
    try:
        commands = node_commands(config)
    except ValueError as exc:
        parser.error(str(exc))
    if args.print_only:
        for c in commands:
            print(c.ros2_run())
        return 0
    if "learner_node" in config.node_names() and not args.policy.is_file():
        print(
            f"softarm-bringup: warning: no policy at {args.policy}: learner_node will refuse requests "
            f"(train one: softarm-experiment --quick --out {args.policy.parent})",
            file=sys.stderr,
        )
    env = dds_environment(os.environ, args.domain_id, not args.network)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))  # → the finally below
    # Started in the background (`cmd &`), SIGINT arrives ignored; Ctrl-C must still stop the rig.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    rig = Rig(config, args.log_dir, env, echo=True)
    try:
        for c in rig.commands:
            print(f"starting {c.name}: {c.ros2_run()}", file=sys.stderr)
        rig.start_nodes()
        rig.wait_started(rig.procs, 60.0)
        print(
            f"rig up on ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0')} "
            f"({config.rig} rig, "
            f"{'sim time at up to ' + format(config.time_scale, 'g') + 'x' if config.sim_time else 'real time'})"
            "; Ctrl-C stops it",
            file=sys.stderr,
        )
        while True:  # supervise: a dead node takes the rig down, loudly
            rig.check()
            time.sleep(0.5)
    except KeyboardInterrupt:
        return 0
    except RigError as exc:
        print(f"softarm-bringup: {exc}", file=sys.stderr)
        return 1
    finally:
        codes = rig.stop()
        print("stopped: " + ", ".join(f"{n} (exit {c})" for n, c in codes.items()), file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
