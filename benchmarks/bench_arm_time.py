#!/usr/bin/env python3
"""Arm time per trial against the features' error, in-process (no ROS), on the simulated arm.

sim_node's loop without the graph: the CPG at 100 Hz settled on one action, then another; its
commands ``command_delay_s`` (0.1 s) late into the arm of a fidelity preset; every tracker sample
into lock-in estimators. Per action change and rule, the first features whose stamp is past the
rule's dead time (from the change) and whose settledness is >= 0.8, against the exact steady
state (ExactPlant) as |R|:

* ``fixed 2 s``: the fixed dead time with a one-period settledness history (before);
* ``model, history H``: learner_node's dead time (softarm_learner.graph_plant.dead_time_s plus
  ``--arm-lag``) with a settledness history of H periods.

``--small`` makes each change a tenth of the action box (a refinement's step) instead of a new
random action. Prints the arm time from the change (median, p95, max) and the mean |R|.
"""

from __future__ import annotations

import argparse

import checkout  # noqa: F401 (the checkout's packages first on sys.path)
import numpy as np

from softarm_core.layout import ArmLayout
from softarm_cpg.network import CPGConfig
from softarm_estimator.lockin import LockInEstimator
from softarm_learner.graph_plant import dead_time_s
from softarm_learner.reward import amplitude_ranges, error
from softarm_learner.spaces import ActionSpace
from softarm_sim.fidelity import PRESETS
from softarm_sim.plant import ExactPlant
from softarm_sim.step_response import samples_after_change

T_CHANGE, DT, COMMAND_DELAY_S, THRESHOLD = 4.0, 0.01, 0.1, 0.8


def one_change(held, action, rules: dict, seed: int, fidelity, layout) -> dict:
    """{rule: (arm time from the change, features)} for one action change."""
    ests = {name: LockInEstimator(1.0, settle_history_periods=h) for name, (_, h) in rules.items()}
    got: dict = {}
    samples = samples_after_change(
        held, action, layout, fidelity, seed, t_change=T_CHANGE, dt=DT, command_delay_s=COMMAND_DELAY_S
    )
    for t, sample in samples:
        if len(got) == len(rules) or t >= T_CHANGE + 30.0:
            break
        for name, est in ests.items():
            est.update(sample.stamp, sample.position)
            after = sample.stamp - T_CHANGE
            if t > T_CHANGE and name not in got and after >= rules[name][0] and est.settledness >= THRESHOLD:
                got[name] = (after, est.features)
    return got


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--fidelity", default="realistic", choices=sorted(PRESETS))
    ap.add_argument("--changes", type=int, default=100, help="action changes")
    ap.add_argument("--small", action="store_true", help="changes of a tenth of the box (refinement steps)")
    ap.add_argument("--arm-lag", type=float, default=0.17, help="learner_node's arm_lag_s, s")
    ap.add_argument("--histories", default="1,0.5,0.25,0.1", help="settledness histories tried, periods")
    ap.add_argument("--seed", type=int, default=5)
    args = ap.parse_args()
    layout, config = ArmLayout.uniform(1), CPGConfig()
    space, rng = ActionSpace.for_layout(layout), np.random.default_rng(args.seed)
    fidelity = PRESETS[args.fidelity]
    exact = ExactPlant(config, layout, fidelity)
    ranges = amplitude_ranges(exact.measure(space.sample(300, rng)))
    histories = [float(h) for h in args.histories.split(",")]
    results: dict[str, list[tuple[float, float]]] = {}
    for k in range(args.changes):
        held, action = space.sample(2, rng)
        if args.small:
            action = held + 0.1 * (action - held)
        dead = dead_time_s(held, action, config) + args.arm_lag
        rules = {"fixed 2 s": (2.0, 1.0), **{f"model, history {h:g}": (dead, h) for h in histories}}
        want = exact.measure_one(action)
        for name, (after, features) in one_change(held, action, rules, k, fidelity, layout).items():
            results.setdefault(name, []).append((after, float(error(want, features, ranges))))
    base = np.mean([e for _, e in results["fixed 2 s"]])
    steps = "a tenth of the box" if args.small else "random actions"
    print(f"{args.fidelity}, {args.changes} changes ({steps}), arm_lag {args.arm_lag:g} s")
    print("| rule | arm time median / p95 / max (s) | mean abs(R) | vs fixed 2 s |")
    print("|---|---|---|---|")
    for name, rows in results.items():
        t, e = np.array(rows).T
        print(
            f"| {name} | {np.median(t):.2f} / {np.percentile(t, 95):.2f} / {t.max():.2f} | {e.mean():.5f} | "
            f"{100 * (e.mean() / base - 1):+.1f} % |"
        )


if __name__ == "__main__":
    main()
