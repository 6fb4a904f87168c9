"""``softarm-identify``: fit an arm's geometry, tendon calibration, lag and tracker frame to a
short excitation and write a sim_node parameter overlay (softarm_sim/identify.py)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from softarm_core.atomic import atomic_open
from softarm_core.layout import ArmLayout

from .identify import identify
from .identify_excitation import MAX_EXCITATION_S, ExcitationDesign, excitation
from .identify_recording import BadInput, IdentifyError, Recording, read_recording
from .identify_report import check_output_path, table, write_overlay

# Exit codes: bad input refused before any run or fit (as argparse's usage errors), and a run or
# fit that failed.
EXIT_BAD_INPUT = 2
EXIT_FAILED = 1


def build_parser() -> argparse.ArgumentParser:
    d = ExcitationDesign()
    p = argparse.ArgumentParser(
        prog="softarm-identify",
        description="Identify a soft arm (per module L0 - b and d, per tendon gain and offset, actuator lag, "
        "tracker frame) from a short multisine excitation, and write the identified values as a sim_node "
        "parameter overlay (ROS 2 parameter file) for sim_node and softarm-experiment --sim-params.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser(
        "bag",
        help="identify from a recorded rosbag2 directory (cpg/command and tracker/pose)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Read the commanded tendons (cpg/command, header stamps) and the tracker poses "
        "(tracker/pose) of a bag recorded while the excitation ran (cpg_node stopped), fit, print "
        "the table and write --out atomically. Bad input (an unreadable bag, impossible values, "
        "an --out that is a directory or in a missing one): one line, exit 2; a failed fit: a "
        "message, exit 1; nothing written either way.",
    )
    b.add_argument("bag", type=Path, help="rosbag2 directory (metadata.yaml + .mcap or .db3)")
    b.add_argument("--namespace", default="/softarm", help="namespace of the graph's topics in the bag")
    _add_fit_options(b)
    live = sub.add_parser(
        "live",
        help="play the excitation through the running graph (cpg_node stopped) and identify from what the tracker saw",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="An rclpy node that checks the graph (tracker/pose published, cpg/command "
        "consumed by motor_node or sim_node, no other cpg/command publisher), holds the start "
        "position 1 s, publishes the excitation on cpg/command like cpg_node (node clock, "
        "use_sim_time with --use-sim-time or --ros-args -p use_sim_time:=true), records "
        "tracker/pose, returns the tendons to the start position (0: the straight arm), then "
        "fits, prints the table and writes --out atomically. Bad input or a failed fit: a "
        "message, exit 1, nothing written; Ctrl-C: the excitation stops, exit 130, nothing "
        "written. ROS arguments follow --ros-args.",
    )
    live.add_argument("--namespace", default="/softarm", help="namespace of the graph's topics")
    live.add_argument("--modules", type=int, default=1, help="modules of the arm (3 tendons each)")
    live.add_argument(
        "--wait",
        type=float,
        default=20.0,
        help="wall s allowed for the graph and the first pose, and for any stall while playing",
    )
    live.add_argument("--use-sim-time", action="store_true", help="run on /clock (sim_node with publish_clock)")
    _add_design_options(live, d)
    _add_fit_options(live)
    e = sub.add_parser(
        "excitation",
        help="write the excitation (CSV: t, tendon_1..tendon_3N) for a rig to play",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="The multisine per tendon (distinct interleaved frequency lines per tendon, "
        "each spanning [--low, --high]) as a CSV of positions; publish it on cpg/command at "
        "--rate with cpg_node stopped while recording tracker/pose and cpg/command.",
    )
    e.add_argument("--out", type=Path, required=True, help="CSV file to write")
    e.add_argument("--modules", type=int, default=1, help="modules of the arm (3 tendons each)")
    _add_design_options(e, d)
    return p


def _add_design_options(p: argparse.ArgumentParser, d: ExcitationDesign) -> None:
    """The excitation's design: the same for the CSV and the live run."""
    p.add_argument("--duration", type=float, default=d.duration_s, help=f"length, s (at most {MAX_EXCITATION_S:g})")
    p.add_argument("--rate", type=float, default=d.rate_hz, help="command rate, Hz")
    p.add_argument("--f-min", type=float, default=d.f_min_hz, help="lowest frequency line, Hz")
    p.add_argument("--f-max", type=float, default=d.f_max_hz, help="highest frequency line, Hz")
    p.add_argument("--low", type=float, default=d.low_m, help="lowest tendon shortening, m")
    p.add_argument("--high", type=float, default=d.high_m, help="highest tendon shortening, m")
    p.add_argument("--fade", type=float, default=d.fade_s, help="raised-cosine fade-in from 0, s")


def _design(args: argparse.Namespace) -> ExcitationDesign:
    return ExcitationDesign(args.duration, args.rate, args.f_min, args.f_max, args.low, args.high, args.fade)


def _add_fit_options(p: argparse.ArgumentParser) -> None:
    """What the fit of a recording needs: the same for a bag and a live run."""
    p.add_argument("--out", type=Path, required=True, help="the overlay to write (YAML, /**: ros__parameters)")
    p.add_argument(
        "--bias",
        type=float,
        nargs="+",
        default=[0.01],
        metavar="B",
        help="assumed bias shortening b per module (one value: every module), m; only L0 - b is "
        "observable, the overlay's L0 is the identified L0 - b plus this",
    )
    p.add_argument(
        "--position-noise",
        type=float,
        default=3e-4,
        help="tracker position noise (std per axis), m: the weight of the position residuals",
    )
    p.add_argument(
        "--orientation-noise",
        type=float,
        default=0.2,
        help="tracker orientation noise, deg: the weight of the orientation residuals",
    )
    p.add_argument(
        "--no-orientation",
        action="store_true",
        help="fit positions only (a tracker whose orientation is missing or not to be trusted)",
    )


def _biases(args: argparse.Namespace, n_mod: int, what: str) -> list[float]:
    bias = args.bias * n_mod if len(args.bias) == 1 else args.bias
    if len(bias) != n_mod:
        raise IdentifyError(f"--bias: {len(args.bias)} values for {n_mod} modules ({what})")
    return bias


def _fit_and_write(rec: Recording, args: argparse.Namespace) -> int:
    """Fit a recording (a bag's or a live run's), print the table, write the overlay atomically."""
    bias = _biases(args, rec.n_tendons // 3, f"the recording has {rec.n_tendons} tendons")
    result = identify(
        rec,
        bias,
        position_noise_m=args.position_noise,
        orientation_noise_deg=None if args.no_orientation else args.orientation_noise,
    )
    print(table(result))
    write_overlay(result, args.out)
    print(f"wrote {args.out}")
    return 0


def _run_bag(args: argparse.Namespace) -> int:
    check_output_path(args.out)
    return _fit_and_write(read_recording(args.bag, args.namespace), args)


def _run_live(args: argparse.Namespace, ros_args: list[str]) -> int:
    from .identify_live import Interrupted, LiveConfig, play  # rclpy only here: the others run without ROS

    config = LiveConfig(args.modules, _design(args), args.wait)
    _biases(args, args.modules, f"--modules {args.modules}")  # refuse before the run, not after it
    check_output_path(args.out)
    if args.use_sim_time:
        ros_args = [*ros_args, "--ros-args", "-p", "use_sim_time:=true"]
    try:
        rec = play(config, args.namespace, ros_args)
    except Interrupted as exc:
        print(f"softarm-identify: {exc}: nothing written", file=sys.stderr)
        return 130  # 128 + SIGINT: a script must not take a stopped run for an identification
    return _fit_and_write(rec, args)


def _run_excitation(args: argparse.Namespace) -> int:
    if args.modules < 1:
        raise IdentifyError(f"--modules must be >= 1, got {args.modules}")
    check_output_path(args.out)
    names = ArmLayout.uniform(args.modules).joint_names
    t, x, _ = excitation(len(names), _design(args))
    header = ",".join(["t", *names])
    with atomic_open(args.out, "w") as fh:
        np.savetxt(fh, np.column_stack([t, x]), delimiter=",", header=header, comments="", fmt="%.9f")
    print(f"wrote {args.out}: {len(t)} commands over {t[-1]:g} s")
    return 0


def _split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(our arguments, ROS arguments from the first --ros-args on) without importing rclpy."""
    if "--ros-args" not in argv:
        return argv, []
    k = argv.index("--ros-args")
    return argv[:k], argv[k:]


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    ours, ros_args = _split_ros_args(list(sys.argv[1:] if argv is None else argv))
    args = parser.parse_args(ours)
    if ros_args and args.command != "live":
        parser.error("--ros-args applies to the live command only")
    try:
        if args.command == "live":
            return _run_live(args, ros_args)
        return _run_bag(args) if args.command == "bag" else _run_excitation(args)
    except BadInput as exc:
        print(f"softarm-identify: error: {_one_line(exc)} (nothing written)", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (IdentifyError, ValueError) as exc:
        print(f"softarm-identify: error: {_one_line(exc)} (nothing written)", file=sys.stderr)
        return EXIT_FAILED


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


if __name__ == "__main__":
    sys.exit(main())
