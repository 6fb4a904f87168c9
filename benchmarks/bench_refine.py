#!/usr/bin/env python3
"""Learn mode on an arm that is not the model (issue 8, item 3): trials to reach an error of
0.03 per held-out target, ``refine: cacla`` against ``refine: broyden``.

The policy is trained on the nominal kinematic arm (its workspace measured there; the actors
fitted to the SD1 pairs, ``--init workspace``, or ``--train`` for the paper's CACLA protocol on
top). The learn sessions run on a mismatched PCC arm, L0 0.275 m, d 0.045 m, b 0.015 m (+10 %,
−10 %, +50 %), through the same TargetSession / run_session loop learner_node runs, with
learner_node's defaults (rate 0.2, h 0.1, hindsight, iteration 1 = the policy's mean). Each
target starts from the trained policy (a fresh copy), so targets do not help each other.

Held-out targets: features of random actions on the mismatched arm inside the policy's state
box. A target that does not reach 0.03 within the budget counts as the budget + 1.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import checkout  # noqa: F401 (the checkout's packages first on sys.path)
import numpy as np

from softarm_core.layout import ArmLayout, ModuleGeometry
from softarm_cpg.network import CPGConfig
from softarm_experiment.config import ExperimentConfig
from softarm_experiment.experiment import (
    build_workspace,
    evaluate,
    init_from_workspace,
    learn_target,
    make_plant,
    new_policy,
    run_experiment,
)
from softarm_learner.cacla import Exploration
from softarm_learner.learner import REFINERS, LearnSettings
from softarm_sim.plant import ExactPlant

MISMATCHED = ModuleGeometry(rest_length=0.275, actuator_radius=0.045, bias=0.015)
TOLERANCE = 0.03


def trained_policy(workspace_size: int, seed: int, train: bool):
    config = ExperimentConfig(workspace_size=workspace_size, seed=seed, init="workspace")
    if train:
        return run_experiment(replace(config, init="none")).policy
    rng = np.random.default_rng(seed)
    plant = make_plant(config, rng)
    ws = build_workspace(config, plant, rng)
    policy = new_policy(config, ws)
    init_from_workspace(config, policy, ws)
    return policy


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="20 targets, a 1200-pair workspace (CI-sized)")
    p.add_argument("--targets", type=int, help="held-out targets (default 40, --quick 20)")
    p.add_argument("--budget", type=int, default=50, help="learn iterations per target")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--train",
        action="store_true",
        help="policy: the paper's CACLA + hindsight protocol instead of the workspace fit",
    )
    p.add_argument("--json", type=Path, help="also write the figures here")
    return p


def refine_row(policy, arm: ExactPlant, targets: np.ndarray, refine: str, budget: int, seed: int) -> dict:
    """Learn sessions with one refiner, each target from a fresh copy of the policy."""
    settings = LearnSettings(rate=0.2, exploration=Exploration(0.1, 0.2, 22.0), hindsight=True, refine=refine)
    trials, best = [], []
    t0 = time.process_time()
    for i, target in enumerate(targets):
        s = learn_target(
            copy.deepcopy(policy),
            arm,
            target,
            np.random.default_rng(seed + i),
            budget,
            settings,
            TOLERANCE,
        )
        out = s.outcome()
        trials.append(out.best_iteration if out.error < TOLERANCE else budget + 1)
        best.append(out.error)
    t = np.array(trials)
    return {
        "median_trials": float(np.median(t)),
        "max_trials": int(t.max()),
        "reached": int(np.sum(t <= budget)),
        "within_8": int(np.sum(t <= 8)),
        "total_trials": int(t.clip(max=budget).sum()),
        "mean_best_error": float(np.mean(best)),
        "trials": t.tolist(),
        "cpu_s": time.process_time() - t0,
    }


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    n_targets = args.targets or (20 if args.quick else 40)
    print("training the nominal policy ...", file=sys.stderr, flush=True)
    policy = trained_policy(1200 if args.quick else 3200, args.seed, args.train)
    arm = ExactPlant(CPGConfig(frequency_hz=1.0), ArmLayout.uniform(1, MISMATCHED))
    candidates = arm.measure(ExperimentConfig().actions.sample(20 * n_targets, np.random.default_rng(args.seed + 7)))
    targets = candidates[policy.knows(candidates, 0.0)][:n_targets]
    zero_shot, _ = evaluate(policy, arm, targets)
    rows = {refine: refine_row(policy, arm, targets, refine, args.budget, args.seed) for refine in REFINERS}
    print(
        f"mismatched arm L0={MISMATCHED.rest_length} d={MISMATCHED.actuator_radius} b={MISMATCHED.bias}; "
        f"{len(targets)} held-out targets; zero-shot error mean {zero_shot.mean():.4f} median "
        f"{np.median(zero_shot):.4f}; tolerance {TOLERANCE}, budget {args.budget}"
    )
    print(f"{'refine':8s} {'median':>7s} {'max':>5s} {'reached':>8s} {'<= 8':>5s} {'trials':>7s} {'cpu s':>6s}")
    for refine, r in rows.items():
        print(
            f"{refine:8s} {r['median_trials']:7.1f} {r['max_trials']:5d} {r['reached']:5d}/{len(targets):<2d} "
            f"{r['within_8']:5d} {r['total_trials']:7d} {r['cpu_s']:6.1f}"
        )
    print("(a target that never reaches the tolerance counts as budget + 1; trials: all spent, capped at the budget)")
    print(
        "reproduce: python benchmarks/bench_refine.py"
        + (" --quick" if args.quick else "")
        + (" --train" if args.train else "")
        + f" --seed {args.seed}"
    )
    if args.json:
        args.json.write_text(json.dumps({"zero_shot_mean": float(zero_shot.mean()), **rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
