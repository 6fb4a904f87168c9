"""bench_transfer's learn sessions: what one held-out target's session records, and the sessions
run in-process (``--core``) through the same TargetSession / run_session loop learner_node runs."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace
from pathlib import Path

import checkout  # noqa: F401 (the checkout's packages first on sys.path)
import numpy as np
from transfer_arms import core_plant

from softarm_learner.cacla import Exploration
from softarm_learner.learner import LearnSettings
from softarm_learner.policy import Policy
from softarm_learner.target_session import TargetRequest, TargetSession, run_session

TOLERANCE = 0.03
METHODS = ("cacla", "broyden", "identify")
# learner_node's learn-mode defaults (its PARAMS): rate 0.2, h 0.1, hindsight on.
NODE_SETTINGS = LearnSettings(rate=0.2, exploration=Exploration(0.1, 0.2, 22.0), hindsight=True)


@dataclass
class TargetRun:
    errors: list[float] = field(default_factory=list)  # per iteration, 1-based order
    failed: str = ""

    def trials_to(self, budget: int) -> int:
        for i, e in enumerate(self.errors, 1):
            if e < TOLERANCE:
                return i
        return budget + 1


def core_sessions(
    plant: str, policy_path: Path, refine: str, targets: np.ndarray, budget: int, seed: int
) -> list[TargetRun]:
    base = Policy.load(policy_path)
    settings = replace(NODE_SETTINGS, refine=refine)
    obj = core_plant(plant, np.random.default_rng(seed + 3))
    runs = []
    for i, target in enumerate(targets):
        run = TargetRun()
        session = TargetSession(
            TargetRequest(np.asarray(target, float), "learn", budget, TOLERANCE, False),
            copy.deepcopy(base),
            settings,
            np.random.default_rng(seed + 100 + i),
        )
        run_session(session, obj, after_record=lambda _s, it, r=run: r.errors.append(float(it.error)))
        runs.append(run)
    return runs
