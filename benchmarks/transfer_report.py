"""bench_transfer's report: a method's row of figures per plant, the printed table and the figure."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

import numpy as np
from transfer_sessions import METHODS, TOLERANCE, TargetRun


def summarise(runs: list[TargetRun], budget: int, extra_trials: int) -> dict[str, Any]:
    t = np.array([r.trials_to(budget) for r in runs])
    zero = np.array([r.errors[0] if r.errors else np.nan for r in runs])
    spent = int(sum(min(len(r.errors), budget) for r in runs))
    return {
        "targets": len(runs),
        "zero_shot_mean": float(np.nanmean(zero)),
        "zero_shot_median": float(np.nanmedian(zero)),
        "median_trials": float(np.median(t)),
        "max_trials": int(t.max()),
        "reached": int(np.sum(t <= budget)),
        "within_8": int(np.sum(t <= 8)),
        "not_reached": int(np.sum(t > budget)),
        "learn_trials": spent,
        "identify_trials": extra_trials,
        "total_arm_trials": spent + extra_trials,
        "trials": t.tolist(),
        "failed": [r.failed for r in runs if r.failed],
    }


def plot(rows: dict[str, dict[str, dict]], budget: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plants = list(rows)
    fig, ax = plt.subplots(figsize=(8, 4))
    width = 0.8 / len(METHODS)
    for k, method in enumerate(METHODS):
        xs, med, mx = [], [], []
        for i, p in enumerate(plants):
            r = rows[p].get(method)
            if r and "median_trials" in r:
                xs.append(i + (k - 1) * width)
                med.append(r["median_trials"])
                mx.append(r["max_trials"] - r["median_trials"])
        ax.bar(xs, med, width, yerr=[np.zeros(len(mx)), mx], capsize=3, label=f"{method} (median, bar to max)")
    ax.axhline(8, color="k", ls="--", lw=0.8, label="target: max 8")
    ax.axhline(budget + 1, color="r", ls=":", lw=0.8, label="not reached (budget + 1)")
    ax.set_xticks(range(len(plants)), plants)
    ax.set_ylabel(f"trials to error {TOLERANCE}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def print_table(
    rows: dict[str, dict[str, dict]], args: argparse.Namespace, policy_path: Path, n: int, budget: int
) -> None:
    mode = "core (in-process plants)" if args.core else "graph (sim_node + cpg_node + estimator_node + learner_node)"
    print(
        f"\ntransfer of a nominal policy ({policy_path}); {mode}; {n} held-out targets per plant; "
        f"tolerance {TOLERANCE}, budget {budget}; {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}"
    )
    head = (
        f"{'plant':11s} {'method':9s} {'zero-shot':>9s} {'median':>7s} {'max':>4s} {'<=8':>6s} "
        f"{'not reached':>11s} {'arm trials':>10s} {'cpu s':>6s}"
    )
    print(head)
    for plant, by in rows.items():
        for method, r in by.items():
            if "median_trials" not in r:
                why = r.get("identification", {}).get("error") or r.get("graph", {}).get("error", "no result")
                print(f"{plant:11s} {method:9s} failed: {why[:120]}")
                continue
            mx = f"{r['max_trials']}" if r["not_reached"] == 0 else f">{budget}"
            print(
                f"{plant:11s} {method:9s} {r['zero_shot_mean']:9.4f} {r['median_trials']:7.1f} {mx:>4s} "
                f"{r['within_8']:3d}/{r['targets']:<2d} {r['not_reached']:11d} {r['total_arm_trials']:10d} "
                f"{r['cpu_s']:6.1f}"
            )
    print(
        f"(zero-shot: mean error of iteration 1, the policy's mean; median/max: trials to < {TOLERANCE}, not reached "
        f"= budget + 1; arm trials: learn iterations + identify's {args.excitation_s:g} s excitation / "
        f"{args.seconds_per_trial:g} s per trial; cpu s: this process only)"
    )
