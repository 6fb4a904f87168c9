"""``softarm-bringup``: bring up a rig (``--rig sim|emulated|real``), each node its own process, as
:mod:`.description` says, until Ctrl-C.

It does here what ``ros2 launch softarm_bringup softarm_<rig>.launch.py`` does on a full Jazzy
install (the venv has no ``ros2 launch``), from the same description: every node is started
exactly as ``ros2 run <package> <executable> --ros-args --params-file <its package's config
YAML> -p ...`` would start it (:mod:`.processes`).

SIGINT and SIGTERM both stop the rig, escalating as ``ros2 launch`` does (SIGINT to every node,
then SIGTERM, then SIGKILL, :data:`STOP_TIMEOUT_S` apart), exit code 0; a node that exits takes
the rig down (exit code 1); and no node outlives softarm-bringup, however it ends.

Time: on the sim rig with ``time_scale > 0`` the simulator owns simulated time
(``publish_clock:=true``, ``time_scale``) and the other three run with ``use_sim_time:=true``, so
the whole graph runs up to ``time_scale`` times faster than real time; ``time_scale = 0`` and the
emulated and real rigs run on the wall clock.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path

from .description import (  # noqa: F401 (re-exported: the rig's API in one place)
    DEFAULT_POLICY,
    DEFAULT_TRAIN_ARGS,
    NAMESPACE,
    NODES,
    RIG_NAMES,
    RIGS,
    SIM_FIDELITIES,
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
from .emulated import ARMS
from .processes import (  # noqa: F401 (re-exported: the rig's API in one place)
    STOP_TIMEOUT_S,
    Managed,
    Rig,
    Supervisor,
    dds_environment,
    graph_missing,
)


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
    _add_graph_options(p, d)
    _add_device_options(p, d)
    _add_process_options(p, d)
    return p


def _add_graph_options(p: argparse.ArgumentParser, d: RigConfig) -> None:
    """The rig, its time and what every rig's nodes run with."""
    p.add_argument(
        "--rig",
        choices=RIG_NAMES,
        default=d.rig,
        help="sim: the simulator; emulated: the device emulators with the PCC arm (or --arm twin) under the "
        "real drivers; real: the drivers on the serial ports (both wall clock)",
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
        "--fidelity",
        choices=SIM_FIDELITIES,
        default=d.fidelity,
        help="sim rig: simulator back end (kinematic, realistic: the PCC simulator's presets; twin: the MuJoCo "
        "physics twin)",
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


def _add_device_options(p: argparse.ArgumentParser, d: RigConfig) -> None:
    """The emulated and the real rig's devices."""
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
    p.add_argument(
        "--arm",
        choices=ARMS,
        default=d.arm,
        help="emulated rig: the arm behind the device emulators, pcc (the PCC model, the default: the drivers' "
        "check, light on CPU) or twin (the MuJoCo physics twin: gravity, tendon stiffness, its tensions load "
        "the servos)",
    )
    p.add_argument(
        "--twin-params",
        type=Path,
        default=d.twin_params,
        help="emulated rig with --arm twin: the twin's parameter file (default: the installed config/twin.yaml)",
    )
    p.add_argument("--tracker-port", default=d.tracker_port, help="real rig: trakSTAR serial port")
    p.add_argument("--motor-port", default=d.motor_port, help="real rig: Dynamixel bus serial port")


def _add_process_options(p: argparse.ArgumentParser, d: RigConfig) -> None:
    """Which processes start, where they log, which DDS scope they share."""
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
        arm=args.arm,
        twin_params=args.twin_params,
        tracker_port=args.tracker_port,
        motor_port=args.motor_port,
        markers=args.markers,
        nodes=None if args.nodes is None else tuple(args.nodes),
    )


class _StopSignal:
    """SIGINT and SIGTERM alike (a terminal's Ctrl-C, a script's kill, systemd, a supervisor): the
    first interrupts the start-up or the supervision with KeyboardInterrupt, which stops the rig;
    later ones are only counted, so nothing can interrupt the stop itself."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.repeats = 0

    def __call__(self, signum: int, _frame: object) -> None:
        if self.signum is not None:
            self.repeats += 1
            return
        self.signum = signum
        raise KeyboardInterrupt

    def install(self) -> None:
        # Started in the background (`cmd &`) SIGINT arrives ignored; it must still stop the rig.
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self)


def main(argv: list[str] | None = None) -> int:
    stop = _StopSignal()
    stop.install()  # before any child exists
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
            f"(train one: softarm-experiment {DEFAULT_TRAIN_ARGS} --out {args.policy.parent})",
            file=sys.stderr,
        )
    env = dds_environment(os.environ, args.domain_id, not args.network)
    rig = Rig(config, args.log_dir, env, echo=True)
    try:
        return _run(rig, config, env)
    except KeyboardInterrupt:
        name = signal.Signals(stop.signum).name if stop.signum is not None else "interrupt"
        print(f"softarm-bringup: {name}: stopping the rig", file=sys.stderr)
        return 0
    except RigError as exc:
        print(f"softarm-bringup: {exc}", file=sys.stderr)
        return 1
    finally:
        codes = rig.stop()
        print("stopped: " + ", ".join(f"{n} (exit {c})" for n, c in codes.items()), file=sys.stderr)
        if stop.repeats:
            print(f"softarm-bringup: {stop.repeats} more signal(s) while stopping; the stop went on", file=sys.stderr)


def _run(rig: Rig, config: RigConfig, env: dict[str, str]) -> int:
    """Start the rig, then supervise it until a signal (KeyboardInterrupt) or a node dies."""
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


if __name__ == "__main__":
    sys.exit(main())
