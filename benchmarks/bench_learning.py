#!/usr/bin/env python3
"""Learning benchmark: the paper's simulation experiment under several settings, beside the paper.

Each scenario runs ``softarm_experiment.experiment.run_experiment`` in-process on one core and
prints mean/median repeatability and generalisation error, trials, wall time, the CPU cost of one
training trial (CPU time of the training phase without its learning-curve probes, divided by the
training trials; BLAS single-threaded as in training) and, side by side, the CPU seconds of the
training phase, of the in-process run and of the whole ``softarm-experiment`` command for the same
configuration (a fresh interpreter: imports, workspace, training, evaluation, files and plots; its
user + sys time as the operating system counts it, like ``/usr/bin/time``). ``--no-command`` skips
the command run, which doubles the benchmark's time. Target: the whole command <= 30 s CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import fields, replace
from pathlib import Path

import checkout  # noqa: F401 (the checkout's packages first on sys.path)
import numpy as np

from softarm_experiment.config import ExperimentConfig
from softarm_experiment.experiment import (
    ExperimentResult,
    TrainingLog,
    build_workspace,
    evaluate,
    make_plant,
    nearest_training_distance,
    run_experiment,
)
from softarm_learner.local_linear import LocalLinearInverse
from softarm_learner.reward import amplitude_ranges

# The paper's "approximately 35 000 samples" are target presentations (~2 900 SD1 targets x 12
# epochs, each up to 1000 or 50 iterations), not trials: it reports no trial count.
PAPER = {"repeatability": 0.1508, "generalization": 0.1672, "samples": 35000}

SCENARIOS = {
    # The paper's protocol on the kinematic simulator with exact steady-state features.
    "paper-protocol": ExperimentConfig(),
    # The same with a first-epoch budget of 100 instead of 1000 iterations per target.
    "budget-100": ExperimentConfig(first_iterations=100),
    # No hindsight relabelling: the paper's plain CACLA (with normalised steps), same protocol.
    "plain-cacla": ExperimentConfig(hindsight=False),
    # The rig workflow on a realistic plant: 50 ms actuator lag, 20 ms latency, 80 Hz tracker with
    # noise, drift and quantisation, features from the streaming lock-in estimator. Start from the
    # paper-protocol policy (trained on the kinematic simulator), measure SD on this plant
    # (400 trials) and fine-tune for one epoch of at most 20 trials per target.
    "realistic-lockin": ExperimentConfig(
        features="lockin", fidelity="realistic", workspace_size=400, epochs=1, first_iterations=20, first_rate=0.1
    ),
    # Use every trial (issue 8): the actors fitted to the SD1 workspace pairs before CACLA starts
    # (ridge least squares on the RBF features); presentations start with the fit's guess.
    "workspace-fit": ExperimentConfig(init="workspace"),
    # The local-linear inverse of the SD1 workspace pairs alone: no training trials.
    "local-linear": ExperimentConfig(epochs=1),
}
NEEDS_PRETRAINED = {"realistic-lockin": "paper-protocol"}
NO_TRAINING = {"local-linear"}


def run_local_linear(config: ExperimentConfig) -> ExperimentResult:
    """The protocol's workspace, split and evaluation with the local-linear inverse of SD1's pairs."""
    start = time.perf_counter()
    rng = np.random.default_rng(config.seed)
    plant = make_plant(config, rng)
    ws = build_workspace(config, plant, rng)
    ranges = amplitude_ranges(ws.features)
    learner = LocalLinearInverse.from_workspace(
        ws.actions[ws.train],
        ws.features[ws.train],
        config.actions,
        ranges,
        config.layout,
        metadata={"seed": config.seed},
    )
    rep, _ = evaluate(learner, plant, ws.features[ws.train])
    gen, _ = evaluate(learner, plant, ws.features[ws.test])
    dist = nearest_training_distance(ws.features[ws.test], ws.features[ws.train], ranges)
    return ExperimentResult(config, ws, learner, TrainingLog(), rep, gen, dist, time.perf_counter() - start)


# ExperimentConfig fields whose softarm-experiment option is not --field-name.
OPTION_NAMES = {"frequency_hz": "--frequency"}


def command_args(cfg: ExperimentConfig) -> list[str]:
    """softarm-experiment's options for ``cfg`` (what differs from the defaults, the seed and arm)."""
    default = ExperimentConfig(modules=cfg.modules)
    args = ["--seed", str(cfg.seed), "--modules", str(cfg.modules)]
    for f in fields(ExperimentConfig):
        value = getattr(cfg, f.name)
        if f.name in ("seed", "modules", "actions") or value == getattr(default, f.name):
            continue
        if f.name == "hindsight":
            args.append("--no-hindsight")
        else:
            args += [OPTION_NAMES.get(f.name, "--" + f.name.replace("_", "-")), str(value)]
    return args


def command_cpu(cfg: ExperimentConfig, out: Path) -> tuple[float, dict]:
    """User + sys CPU seconds of the whole command in a fresh interpreter, and its metrics."""
    packages = [str(p.parent) for p in sorted(checkout.ROOT.glob("softarm_*/package.xml"))]  # as checkout does
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([*packages, os.environ.get("PYTHONPATH", "")]))
    argv = [sys.executable, "-m", "softarm_experiment.cli", *command_args(cfg), "--out", str(out)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(argv, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return cpu, json.loads((out / "metrics.json").read_text())


def run(name: str, seed: int, modules: int, policies: dict[str, Path], tmp: Path, command: bool = True) -> dict:
    cfg = replace(SCENARIOS[name], seed=seed, modules=modules, actions=None)  # the action box of `modules`
    if name in NEEDS_PRETRAINED:
        base = NEEDS_PRETRAINED[name]
        if base not in policies:
            run(base, seed, modules, policies, tmp, command=False)
        cfg = replace(cfg, init_policy=str(policies[base]))
    print(f"running {name} ...", file=sys.stderr, flush=True)
    t0 = time.process_time()
    result = run_local_linear(cfg) if name in NO_TRAINING else run_experiment(cfg)
    m = result.metrics()
    m["cpu_time_s"] = time.process_time() - t0
    m["train_cpu_s"] = result.log.cpu_time_s
    m["trial_cpu_us"] = result.log.cpu_us_per_trial
    policies[name] = result.policy.save(tmp / f"{name}.npz")
    m["command_cpu_s"] = float("nan")
    if command and name not in NO_TRAINING:
        print(f"running {name} as softarm-experiment ...", file=sys.stderr, flush=True)
        m["command_cpu_s"], cm = command_cpu(cfg, tmp / f"{name}-command")
        same = {k: cm[k] for k in ("repeatability", "generalization", "samples")} == {
            k: m[k] for k in ("repeatability", "generalization", "samples")
        }
        if not same:
            print(f"warning: {name}: the command's metrics differ from the in-process run's", file=sys.stderr)
    return m


def arm_trials(metrics: dict) -> int:
    """Plant calls, counted the same way for every method: workspace + training trials."""
    return int(metrics["samples"]) + int(metrics["workspace_trials"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument(
        "--scenario", choices=sorted(SCENARIOS), action="append", help="scenario to run (repeatable); default: all"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--modules", type=int, default=1, help="arm modules in series (action of 6N - 1 components)")
    p.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    p.add_argument("--no-command", action="store_true", help="skip the whole-command run (its CPU column: nan)")
    args = p.parse_args(argv)
    names = args.scenario or list(SCENARIOS)
    rows, policies = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            rows[name] = run(name, args.seed, args.modules, policies, Path(tmp), command=not args.no_command)
    print()
    if args.modules != 1:
        print(f"arm: {args.modules} modules")
    print(
        f"{'scenario':18s} {'repeat. mean':>12s} {'median':>8s} {'general. mean':>13s} {'median':>8s} "
        f"{'trials':>8s} {'err@35k':>8s} {'wall s':>7s} {'us/trial':>8s} {'CPU s: train':>12s} {'run':>6s} "
        f"{'command':>7s}"
    )
    print(
        f"{'paper (simulation)':18s} {PAPER['repeatability']:12.4f} {'':>8s} {PAPER['generalization']:13.4f} "
        f"{'':>8s} {'n/a':>8s} {'':>8s} {'':>7s} {'':>8s} {'':>12s} {'':>6s} {'':>7s}  "
        f"({PAPER['samples']} presentations)"
    )
    for name, m in rows.items():
        r, g, c = m["repeatability"], m["generalization"], m["learning_curve"]
        # Policy error on the probe targets after 35 000 training trials (a fixed scale; the paper's
        # 35 000 are presentations, see PAPER).
        at35k = next(
            (e for s, e in zip(c["samples"], c["error"]) if s >= PAPER["samples"]),
            c["error"][-1] if c["error"] else float("nan"),
        )
        print(
            f"{name:18s} {r['mean']:12.4f} {r['median']:8.4f} {g['mean']:13.4f} {g['median']:8.4f} "
            f"{m['samples']:8d} {at35k:8.4f} {m['wall_time_s']:7.1f} {m['trial_cpu_us']:8.1f} "
            f"{m['train_cpu_s']:12.1f} {m['cpu_time_s']:6.1f} {m['command_cpu_s']:7.1f}  "
            f"(+{m['workspace_trials']} workspace = {arm_trials(m)} arm trials)"
        )
        if m["config"].get("init_policy"):
            print(
                f"{'':18s} (before fine-tuning, on this plant: probe error {c['error'][0]:.4f}; "
                f"{m['workspace_trials']} workspace trials)"
            )
    print(
        f"\nreproduce: python benchmarks/bench_learning.py --seed {args.seed}"
        + (f" --modules {args.modules}" if args.modules != 1 else "")
        + "".join(f" --scenario {n}" for n in names if args.scenario)
    )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
