#!/usr/bin/env python3
"""Transfer to an arm that is not the model (issue 8, item 5): zero-shot error, trials to reach
error 0.03 per held-out target and total arm trials, per plant and method.

Policy: trained on the nominal kinematic arm (``softarm-experiment --quick``, written to
``--policy`` if missing; its workspace.npz beside it holds the held-out SD2 actions).

Plants:
  nominal     the PCC arm the policy was trained on (kinematic)
  mismatched  PCC with L0 +10 % (0.275 m), d −10 % (0.045 m), b = 0.015 m, tendon 2 10 % weak
              (sim_node module_rest_length / module_actuator_radius / module_bias / tendon_gains)
  realistic   the nominal arm at fidelity realistic (actuator lag, tracker latency and noise)
  twin        the MuJoCo physics twin (sim_node fidelity twin, softarm_sim/twin.py)

Methods (every one starts from the same nominal policy):
  cacla       learn mode, learner_node refine:=cacla
  broyden     learn mode, learner_node refine:=broyden
  identify    softarm-identify on a simulated excitation of the plant's arm (its streaming arm,
              seen by the plant's tracker: noise, latency, drift where the plant has them) →
              overlay → softarm-experiment --quick --sim-params overlay → the retrained policy,
              then learn mode with refine:=broyden

Held-out targets: the policy's SD2 actions (never trained on) measured on the plant, kept where
the policy's state box holds them. Learn mode's iteration 1 is the policy's mean: its error is the
zero-shot error. A target that never reaches 0.03 within ``--budget`` counts as budget + 1 ("not
reached"). Every target starts from the method's policy as loaded (graph: learner/reload_policy
between targets), so targets do not help each other.

Arm trials: every plant call (learn iterations, stopped at 0.03), plus for ``identify`` the
excitation as ``duration / --seconds-per-trial`` trials (default 2.5 s: a learn iteration's
settle + measurement on the sim rig; the run also prints the sim seconds per iteration measured
through the graph).

Graph mode (default): sim_node with the plant's parameters + cpg_node + estimator_node +
learner_node on sim time (softarm_bringup's Rig), requests through the learner/reach_target action
(feedback per iteration). ``--core``: the same TargetSession / run_session loop in-process on
ExactPlant / CalibratedExactPlant / StreamingPlant / TwinPlant (fast; exact features on the PCC
plants, lock-in on realistic and twin).

  python benchmarks/bench_transfer.py --core --quick
  python benchmarks/bench_transfer.py --quick
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import checkout  # noqa: F401 (the checkout's packages first on sys.path)
import numpy as np
from transfer_arms import PLANTS, held_out_targets, identify_plant
from transfer_graph import graph_sessions
from transfer_report import plot, print_table, summarise
from transfer_sessions import METHODS, TOLERANCE, core_sessions

from softarm_learner.policy import Policy

DEFAULT_POLICY = Path("runs/transfer/policy.npz")
# softarm-experiment --quick: the identify method's retraining on the identified arm
RETRAIN = {"workspace_size": 600, "epochs": 4, "first_iterations": 200, "later_iterations": 20}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="20 targets, budget 12 (CI-sized)")
    ap.add_argument("--core", action="store_true", help="in-process plants instead of the node graph (fast)")
    ap.add_argument("--targets", type=int, help="held-out targets per plant (default 30, --quick 20)")
    ap.add_argument("--budget", type=int, help="learn iterations per target (default 20, --quick 12)")
    ap.add_argument("--plants", default=",".join(PLANTS), help=f"comma-separated subset of {','.join(PLANTS)}")
    ap.add_argument("--methods", default=",".join(METHODS), help=f"comma-separated subset of {','.join(METHODS)}")
    ap.add_argument(
        "--policy",
        type=Path,
        default=DEFAULT_POLICY,
        help="the nominal policy (workspace.npz beside it); trained with softarm-experiment --quick if missing",
    )
    ap.add_argument(
        "--train-args",
        default="--quick",
        help="softarm-experiment options for a missing --policy (the nominal kinematic arm)",
    )
    ap.add_argument("--excitation-s", type=float, default=20.0, help="identification excitation, s (<= 60)")
    ap.add_argument(
        "--seconds-per-trial",
        type=float,
        default=2.5,
        help="arm seconds one learn trial takes: converts the excitation into trials",
    )
    ap.add_argument("--time-scale", type=float, default=10.0, help="graph: sim s per wall s (PCC plants)")
    ap.add_argument("--twin-time-scale", type=float, default=4.0, help="graph: sim s per wall s on the twin")
    ap.add_argument("--timeout", type=float, default=90.0, help="graph: wall s for start-up and per answer")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("runs/transfer"), help="transfer.json and transfer.png go here")
    return ap


def method_row(
    plant: str,
    method: str,
    targets: np.ndarray,
    args: argparse.Namespace,
    budget: int,
    policy_path: Path,
    work: Path,
    env: dict[str, str],
) -> dict[str, Any]:
    """One method's sessions on one plant's held-out targets, summarised (printed as it ends)."""
    print(f"   {plant} / {method} ...", file=sys.stderr, flush=True)
    cpu0, wall0 = time.process_time(), time.monotonic()
    path, extra, ident = policy_path, 0, {}
    if method == "identify":
        ident = identify_plant(plant, args.excitation_s, args.seed, work, RETRAIN)
        if "error" in ident:
            print(f"   identification failed: {ident['error']}", file=sys.stderr)
            return {"identification": ident}
        path = Path(ident["policy"])
        # the retrained policy outlives the temporary directory
        keep = args.out / f"retrained_{plant}.npz"
        keep.write_bytes(path.read_bytes())
        ident["policy"] = str(keep)
        extra = int(np.ceil(args.excitation_s / args.seconds_per_trial))
    refine = "broyden" if method == "identify" else method
    if args.core:
        runs, info = core_sessions(plant, path, refine, targets, budget, args.seed), {}
    else:
        scale = args.twin_time_scale if plant == "twin" else args.time_scale
        runs, info = graph_sessions(plant, path, refine, targets, budget, args.seed, scale, args.timeout, work, env)
    row = summarise(runs, budget, extra) if runs else {"targets": 0}
    if info.get("iterations"):
        info["sim_s_per_iteration"] = info["sim_s"] / info["iterations"]
    row |= {"graph": info} if info else {}
    row |= {"identification": ident} if ident else {}
    row |= {"cpu_s": time.process_time() - cpu0, "wall_s": time.monotonic() - wall0}
    if "median_trials" in row:
        print(
            f"   zero-shot {row['zero_shot_mean']:.4f}, median {row['median_trials']:g}, max "
            f"{row['max_trials']}, not reached {row['not_reached']}",
            file=sys.stderr,
            flush=True,
        )
    return row


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    n = args.targets or (20 if args.quick else 30)
    budget = args.budget or (12 if args.quick else 20)
    plants = [p for p in args.plants.split(",") if p]
    methods = [m for m in args.methods.split(",") if m]
    bad = [p for p in plants if p not in PLANTS] + [m for m in methods if m not in METHODS]
    if bad:
        ap.error(f"unknown plants/methods: {bad}")
    from softarm_bringup.demo import own_dds_scope, trained_policy

    env = own_dds_scope()
    policy_path = trained_policy(args.policy, args.seed, env, train_args=args.train_args)
    policy = Policy.load(policy_path)
    args.out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict[str, dict]] = {}
    cpu_start = time.process_time()
    with tempfile.TemporaryDirectory(prefix="bench_transfer_") as tmp:
        for plant in plants:
            print(f"== {plant}: measuring held-out targets ...", file=sys.stderr, flush=True)
            targets = held_out_targets(plant, policy, policy_path.parent / "workspace.npz", n, args.seed)
            rows[plant] = {m: method_row(plant, m, targets, args, budget, policy_path, Path(tmp), env) for m in methods}
    print_table(rows, args, policy_path, n, budget)
    given = argv if argv is not None else sys.argv[1:]
    rerun = ["python", "benchmarks/bench_transfer.py", *(shlex.quote(a) for a in given)]
    print("rerun: " + " ".join(rerun))
    out = {
        "mode": "core" if args.core else "graph",
        "policy": str(policy_path),
        "tolerance": TOLERANCE,
        "budget": budget,
        "targets": n,
        "seconds_per_trial": args.seconds_per_trial,
        "excitation_s": args.excitation_s,
        "load": os.getloadavg()[0],
        "cpu_s": time.process_time() - cpu_start,
        "argv": rerun,
        "plants": rows,
    }
    (args.out / "transfer.json").write_text(json.dumps(out, indent=2))
    plot(rows, budget, args.out / "transfer.png")
    print(f"wrote {args.out / 'transfer.json'} and {args.out / 'transfer.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
