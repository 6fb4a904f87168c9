"""``softarm-demo``: the main job. A trained policy draws held-out target rhythms on the simulated
rig, through the ROS 2 node graph.

1. Makes sure a policy exists (``--policy``; trains one with ``softarm-experiment`` when it is
   missing or with ``--retrain``; its progress bar shows) (:mod:`.demo_policy`).
2. Brings up the simulated rig (:mod:`.processes`: sim_node owning sim time at ``--time-scale``
   with the ``--fidelity`` back end, cpg_node, estimator_node, learner_node, separate processes).
3. Sends ``--targets`` held-out targets (SD2 of the policy's workspace.npz) to
   ``/softarm/learner/set_target`` in reproduce mode (what ``ros2 service call`` does), then one
   learn request on the worst of them and a reproduce of it afterwards (``--learn-iterations``),
   recording ``/softarm/tracker/pose`` throughout (and a rosbag2 MCAP of the run)
   (:mod:`.demo_requests`, :mod:`.demo_graph`).
4. Prints and saves a summary table (``summary.json``), the trajectories (``trajectories.npz``)
   and one PNG per request: the recorded tip trajectory against the target's ideal trajectory
   (the exact steady state of the CPG action that produced the target in SD) (:mod:`.demo_report`).

Every process it starts is stopped on exit, on Ctrl-C, on SIGTERM and on error.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from softarm_core.atomic import write_json
from softarm_learner.policy import Policy, PolicyError

from .demo_graph import GraphClient, record_joint_states
from .demo_policy import Targets, ensure_policy, load_targets, trained_policy
from .demo_report import write_outputs
from .demo_requests import learn_worst, reproduce_targets
from .demo_rows import Row, log
from .description import DEFAULT_POLICY, DEFAULT_TRAIN_ARGS, SIM_FIDELITIES, RigConfig, RigError
from .processes import Rig, Supervisor, own_dds_scope

# The demo's pieces for the benchmarks that drive the same graph (bench_graph, bench_reliability).
__all__ = [
    "DEFAULT_POLICY",
    "GraphClient",
    "Row",
    "build_parser",
    "load_targets",
    "main",
    "own_dds_scope",
    "run",
    "trained_policy",
]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="softarm-demo",
        description="The main job: bring up the simulated rig (four ROS 2 nodes, sim time), have a trained policy "
        "reproduce held-out targets through the learner_node's SetTarget service, learn one of them a little "
        "further, record the tip trajectories, and write a summary table and plots.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    _add_policy_options(p)
    _add_rig_options(p)
    return p


def _add_policy_options(p: argparse.ArgumentParser) -> None:
    """Where the run goes, the arm, its policy and the targets."""
    p.add_argument(
        "--out",
        type=Path,
        default=Path("runs/demo"),
        help="output directory: summary.json, trajectories.npz, PNGs, bag/, logs/",
    )
    p.add_argument(
        "--modules",
        type=int,
        default=1,
        choices=range(1, 11),
        metavar="N",
        help="arm modules in series, three tendons each (1..10)",
    )
    p.add_argument(
        "--policy",
        type=Path,
        help=f"policy file; its directory must also hold the workspace.npz it was trained on. Trained "
        f"(softarm-experiment --modules N) when missing (default: {DEFAULT_POLICY} for one module, "
        f"runs/policy-Nmodules/policy.npz for N)",
    )
    p.add_argument("--retrain", action="store_true", help="train the policy even if the file exists")
    p.add_argument(
        "--train-args",
        default=DEFAULT_TRAIN_ARGS,
        help="options for softarm-experiment when training, as one word: --train-args='--quick --epochs 2'; "
        "the default is the quick budget with the actors fitted to the workspace first; "
        "--train-args='' for the paper's protocol (~1.5 min on a free core)",
    )
    p.add_argument("--targets", type=int, default=5, help="number of held-out (SD2) targets to reproduce")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed for choosing targets, for training, for the simulator and the learner's exploration",
    )


def _add_rig_options(p: argparse.ArgumentParser) -> None:
    """The simulated rig, the requests sent to it and the recording."""
    p.add_argument(
        "--fidelity",
        choices=SIM_FIDELITIES,
        default=RigConfig.fidelity,
        help="simulator back end (sim_node's fidelity): kinematic, the paper's PCC simulator; realistic, PCC with "
        "actuator lag, tracker latency and noise; twin, the MuJoCo physics twin (slower)",
    )
    p.add_argument(
        "--time-scale",
        type=float,
        default=10.0,
        help="sim seconds per wall second (sim_node owns /clock); 0 = real time on the wall clock",
    )
    p.add_argument(
        "--learn-iterations",
        type=int,
        default=10,
        help="budget of one learn request on the worst reproduced target (0 = no learn request)",
    )
    p.add_argument(
        "--learn-tolerance",
        type=float,
        default=0.02,
        help="the learn request stops below this error (or half the error it starts from, if lower)",
    )
    p.add_argument(
        "--record-periods",
        type=float,
        default=2.0,
        help="keep recording this many CPG periods after each response (the plotted steady window)",
    )
    p.add_argument("--request-timeout", type=float, default=120.0, help="wall seconds allowed per request")
    p.add_argument("--startup-timeout", type=float, default=60.0, help="wall seconds allowed for the rig to come up")
    p.add_argument("--no-bag", action="store_true", help="do not write the rosbag2 (MCAP) recording OUT/bag")
    p.add_argument(
        "--domain-id",
        type=int,
        help="ROS_DOMAIN_ID of the rig (default: the environment's, else one derived from the pid, so "
        "two demos on one machine do not meet)",
    )
    p.add_argument(
        "--network",
        action="store_true",
        help="keep the environment's DDS discovery range (default: LOCALHOST, this machine only)",
    )


def rig_config(args: argparse.Namespace, policy_file: Path, frequency_hz: float) -> RigConfig:
    """The simulated rig a demo run brings up."""
    return RigConfig(
        time_scale=args.time_scale,
        policy_file=policy_file,
        save_file=args.out / "policy_after_learn.npz",
        frequency_hz=frequency_hz,
        fidelity=args.fidelity,
        seed=args.seed,
        modules=args.modules,
    )


@dataclass
class _Running:
    """What a run stops however it ends: the demo's own node first, then the rig, then a trainer."""

    trainer: Supervisor
    rig: Rig | None = None
    graph: GraphClient | None = None

    def close_graph(self) -> None:
        if self.graph is not None:
            self.graph.close()
            self.graph = None

    def stop(self) -> None:
        self.close_graph()
        for sup in (self.rig, self.trainer):
            if sup is not None:
                sup.stop()


def _raise_exit(signum: int, _frame: Any) -> None:
    raise SystemExit(128 + signum)  # SIGTERM → the same cleanup as Ctrl-C


def run(args: argparse.Namespace) -> int:
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    env = own_dds_scope(args.domain_id, not args.network)
    wall0 = time.monotonic()
    running = _Running(Supervisor(env=env))
    scratch = out / f".demo-{os.getpid()}.tmp"  # the bag grows here; moved to OUT/bag when complete
    try:
        return _demo(args, env, running, scratch, wall0)
    except KeyboardInterrupt:
        log("interrupted: stopping every process")
        return 130
    except (RigError, PolicyError, ValueError) as exc:
        log(f"softarm-demo: error: {exc}")
        return 1
    finally:
        running.stop()
        shutil.rmtree(scratch, ignore_errors=True)


def _demo(args: argparse.Namespace, env: dict[str, str], running: _Running, scratch: Path, wall0: float) -> int:
    out: Path = args.out
    policy_path, policy, targets = _policy_and_targets(args, running.trainer)
    frequency = float(policy.metadata.get("frequency_hz", 1.0))
    config = rig_config(args, policy_path, frequency)
    running.rig = rig = Rig(config, out / "logs", env)
    _start_rig(rig, args, env)
    _fresh_outputs(out, scratch)
    joint_log: list[tuple[float, list[float]]] = []  # joint_states, for the twin pictures
    running.graph = graph = GraphClient(
        None if args.no_bag else scratch / "bag",
        config.sim_time,
        setup=lambda node: record_joint_states(node, joint_log),
    )
    graph.wait_ready(rig, args.startup_timeout)
    log(f"rig up after {time.monotonic() - wall0:.1f} s; {args.targets} held-out targets, policy {policy_path}")
    rows = reproduce_targets(graph, rig, targets, args, frequency, "sim" if config.sim_time else "wall")
    rows += learn_worst(graph, rig, rows, args, frequency)
    # Everything recorded: stop the graph before the plotting (it needs the CPU more).
    everything = graph.all_poses()
    segments = [graph.poses(r.t_start, r.t_end) for r in rows]
    running.close_graph()
    codes = rig.stop()
    if not args.no_bag:
        final = out / "bag"
        if final.exists():
            shutil.rmtree(final)
        os.replace(scratch / "bag", final)
    wall_s = time.monotonic() - wall0
    return write_outputs(
        out, args, rows, segments, everything, frequency, policy_path, policy, rig, codes, wall_s, joints=joint_log
    )


def _policy_and_targets(args: argparse.Namespace, trainer: Supervisor) -> tuple[Path, Policy, Targets]:
    """The policy (trained first if needed) and the held-out targets of its workspace."""
    policy_path = ensure_policy(args, trainer)
    policy = Policy.load(policy_path)
    targets = load_targets(policy_path.parent / "workspace.npz", args.targets, args.seed)
    if policy.layout.n_modules != args.modules:
        raise RigError(
            f"{policy_path} is a policy for {policy.layout.describe()}, not {args.modules} module(s): "
            f"--retrain, or give --policy of a {args.modules}-module policy"
        )
    return policy_path, policy, targets


def _start_rig(rig: Rig, args: argparse.Namespace, env: dict[str, str]) -> None:
    rig.start_nodes(args.startup_timeout)
    write_json(args.out / "processes.json", {"demo_pid": os.getpid(), "processes": rig.describe()})
    log(
        f"rig starting on ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0')}: "
        + ", ".join(f"{m.name} (pid {m.pid})" for m in rig.procs)
        + (f"; sim time at up to {args.time_scale:g}x" if rig.config.sim_time else "; real time")
        + f"; logs in {args.out / 'logs'}"
    )


def _fresh_outputs(out: Path, scratch: Path) -> None:
    """An empty scratch directory, and no files of an earlier run that this one might not write."""
    shutil.rmtree(scratch, ignore_errors=True)
    scratch.mkdir()
    (out / "policy_after_learn.npz").unlink(missing_ok=True)  # only this run's learning counts
    for old in out.glob("target_*.png"):
        old.unlink()


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.targets < 1:
        parser.error("--targets must be >= 1")
    if args.time_scale < 0:
        parser.error("--time-scale must be >= 0")
    if args.policy is None:
        args.policy = DEFAULT_POLICY if args.modules == 1 else Path(f"runs/policy-{args.modules}modules/policy.npz")
    signal.signal(signal.SIGTERM, _raise_exit)
    # A shell that starts a command in the background (`cmd &`, CI runners) leaves SIGINT ignored,
    # and Python then installs no KeyboardInterrupt handler: Ctrl-C must always stop the demo.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
