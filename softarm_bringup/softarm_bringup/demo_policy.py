"""softarm-demo's policy and targets: the policy file, trained first with ``softarm-experiment``
when it is missing, and the held-out targets (SD2 of the workspace it was trained on)."""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from softarm_learner.policy import PolicyError

from .demo_rows import log
from .description import DEFAULT_TRAIN_ARGS, RigError
from .processes import Supervisor


def trained_policy(
    policy: Path, seed: int, env: dict[str, str], modules: int = 1, train_args: str = DEFAULT_TRAIN_ARGS
) -> Path:
    """``policy``, trained first (softarm-experiment ``train_args``) when the file is missing."""
    trainer = Supervisor(env=env)
    try:
        return ensure_policy(
            argparse.Namespace(policy=policy, retrain=False, seed=seed, modules=modules, train_args=train_args), trainer
        )
    finally:
        trainer.stop()


def ensure_policy(args: argparse.Namespace, supervisor: Supervisor) -> Path:
    """The policy path, after training one if needed (output shown live)."""
    policy = args.policy
    if policy.is_file() and not args.retrain:
        return policy
    out = policy.parent
    cmd = [
        sys.executable,
        "-m",
        "softarm_experiment.cli",
        "--out",
        str(out),
        "--seed",
        str(args.seed),
        "--modules",
        str(args.modules),
        *shlex.split(args.train_args),
    ]
    why = "retraining (--retrain)" if policy.is_file() else f"no policy at {policy}"
    log(f"{why}: training one with `softarm-experiment {' '.join(cmd[3:])}`")
    proc = supervisor.start("softarm-experiment", cmd, capture=False)
    code = proc.popen.wait()
    if code != 0:
        raise RigError(f"softarm-experiment failed with exit code {code}")
    if policy.name != "policy.npz":  # the experiment always writes OUT/policy.npz
        os.replace(out / "policy.npz", policy)
    return policy


@dataclass
class Targets:
    indices: np.ndarray  # into SD
    features: np.ndarray  # (n, 5)
    actions: np.ndarray  # (n, 5): the SD actions that produced them


def load_targets(workspace: Path, n: int, seed: int) -> Targets:
    if not workspace.is_file():
        raise PolicyError(f"no {workspace} beside the policy (the SD/SD2 split it was trained on): use --retrain")
    with np.load(workspace) as ws:
        features, actions, test = ws["features"], ws["actions"], ws["test"]
    if n > len(test):
        raise ValueError(f"--targets {n}: the workspace holds only {len(test)} held-out targets")
    chosen = np.sort(np.random.default_rng(seed).choice(test, size=n, replace=False))
    return Targets(chosen, features[chosen], actions[chosen])
