#!/usr/bin/env python3
"""Drawing named shapes with K = 2 harmonics: zero-shot error in millimetres on the nominal PCC arm,
beside the K = 1 baseline (the ellipse fitted to each curve) and the two-module PCC arm, then
Broyden refinement trials on the mismatched PCC arm of bench_transfer.

Every shape is one period of 128 samples (softarm_core.shapes) at 1 Hz. Its K-harmonic features
come from softarm_core.trajectory, the action from the model-based inverse on the arm's PCC model
(softarm_learner.model_inverse, no arm trials), in the drawing box (ActionSpace.for_drawing); the
fit compares K + 2 harmonics of shape and model, so the arm's own harmonics above K count. The
error is the RMS distance of the centred paths at the best time shift over one period
(softarm_core.harmonics.path_rms_error): the shape's own samples against the arm's steady tip path
(closed form, 64 samples), so harmonics above K on either side count.

A shape is *reachable* when its zero-shot error on the nominal arm is <= ``--tolerance-mm``
(0.5); otherwise the table says why: components of the action at a limit of the box ("out of
reach"), the shape's own harmonics above K ("needs more harmonics": then K = 3..5 are tried, up
to the first that reaches the tolerance), or the arm's ("the arm adds harmonics above K").

Mismatched arm (bench_transfer's: L0 +10 %, d −10 %, b 0.015 m, tendon 2 10 % weak): the learn
episode of the same inverse (zero-shot first, then Broyden/LM steps on the measured features),
trials until the error is <= 1 mm, at most ``--budget`` (a shape never reaching it counts budget + 1).

usage: python benchmarks/bench_shapes.py [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import checkout  # noqa: F401 (the checkout's packages first on sys.path)
import numpy as np
from transfer_arms import MISMATCHED

from softarm_core.harmonics import path_rms_error
from softarm_core.layout import ArmLayout
from softarm_core.shapes import shape_path
from softarm_core.trajectory import periodic_path_features
from softarm_cpg.network import CPGConfig
from softarm_learner.learner import LearnSettings
from softarm_learner.model_inverse import ModelInverse
from softarm_learner.spaces import ActionSpace
from softarm_sim.plant import CalibratedExactPlant, ExactPlant
from softarm_sim.steady import SteadyState

SAMPLES = 128
MAX_K = 5  # a shape that needs more harmonics is tried with K = 3..MAX_K
EXTRA = 2  # the fit and the episode compare K + EXTRA harmonics of target and arm
LAYOUT = ArmLayout.uniform(1)
# (name, size mm, roll, pitch, yaw deg, aspect or None): 20 in --quick, all of them otherwise
QUICK_SHAPES: list[tuple[str, float, float, float, float, float | None]] = [
    ("circle", 30.0, 0, 0, 0, None),
    ("circle", 60.0, 0, 0, 0, None),
    ("ellipse", 20.0, 0, 0, 0, 0.5),
    ("ellipse", 40.0, 0, 0, 45, 0.5),
    ("ellipse", 60.0, 0, 0, 90, 0.3),
    ("ellipse", 50.0, 20, 0, 0, 0.6),
    ("ellipse", 40.0, 0, 30, 30, 0.4),
    ("line", 40.0, 0, 0, 0, None),
    ("line", 50.0, 0, 0, 60, None),
    ("figure-eight", 20.0, 0, 0, 0, None),
    ("figure-eight", 40.0, 0, 0, 0, None),
    ("figure-eight", 60.0, 0, 0, 90, None),
    ("figure-eight", 40.0, 15, 0, 45, 0.6),
    ("lemniscate", 30.0, 0, 0, 0, None),
    ("lemniscate", 50.0, 0, 0, 45, None),
    ("lemniscate", 40.0, 0, 20, 90, None),
    ("limacon", 30.0, 0, 0, 0, 1.5),
    ("limacon", 50.0, 0, 0, 120, 2.0),
    ("limacon", 40.0, 0, 0, 0, 0.7),
    ("limacon", 40.0, 20, 0, 200, 1.2),
]
MORE_SHAPES: list[tuple[str, float, float, float, float, float | None]] = [
    ("circle", 80.0, 0, 0, 0, None),
    ("ellipse", 80.0, 0, 0, 135, 0.5),
    ("ellipse", 30.0, 40, 0, 0, 0.8),
    ("figure-eight", 80.0, 0, 0, 30, None),
    ("figure-eight", 30.0, 30, 0, 0, None),
    ("lemniscate", 70.0, 0, 0, 0, None),
    ("limacon", 70.0, 0, 0, 0, 1.5),
    ("line", 80.0, 0, 0, 0, None),
]


def shape_label(shape: tuple) -> str:
    name, size, roll, pitch, yaw, aspect = shape
    rot = f" rpy({roll:g},{pitch:g},{yaw:g})" if (roll, pitch, yaw) != (0, 0, 0) else ""
    asp = f" a{aspect:g}" if aspect is not None else ""
    return f"{name} {size:g}mm{asp}{rot}"


class Arm:
    """One closed-form arm drawing K harmonics: K + EXTRA-harmonic features of actions (the arm's
    own harmonics above K count in the fit as in the error), and the tip path of one action."""

    def __init__(self, harmonics: int, layout: ArmLayout = LAYOUT, mismatched: bool = False) -> None:
        cpg, k = CPGConfig(), harmonics
        self.layout = layout
        if mismatched:
            self.plant: ExactPlant = CalibratedExactPlant(cpg, MISMATCHED, harmonics=k, feature_harmonics=k + EXTRA)
            self._tip = self.plant.tip  # type: ignore[attr-defined]
        else:
            self.plant = ExactPlant(cpg, layout, harmonics=k, feature_harmonics=k + EXTRA)
            self._tip = SteadyState(cpg, layout, samples=64, harmonics=k).tip

    def tip(self, action: np.ndarray) -> np.ndarray:
        return np.asarray(self._tip(action))

    def inverse(self) -> ModelInverse:
        k = self.plant.harmonics
        box = ActionSpace.for_drawing(self.layout, k)
        return ModelInverse(self.plant.measure, box, self.layout, feature_harmonics=k + EXTRA)


def why_unreachable(error_mm: float, solver_mm: float, floor_mm: float, at_bounds: tuple[str, ...]) -> str:
    """The largest reason a shape's zero-shot error is what it is."""
    if at_bounds and solver_mm >= max(floor_mm, 0.5 * error_mm):
        return "out of reach: " + ",".join(at_bounds) + " at the box's limit"
    if floor_mm >= 0.5 * error_mm:
        return f"needs more harmonics ({floor_mm:.2f} mm above K)"
    if solver_mm >= 0.5 * error_mm:
        return f"no action of the box draws it ({solver_mm:.2f} mm in harmonics 1..K)"
    return "the arm adds harmonics above K"


def zero_shot(
    shape: tuple, inverses: dict[int, ModelInverse], arms: dict[int, Arm], tolerance_mm: float
) -> dict[str, Any]:
    """One shape on the nominal arm: K = 2 and the K = 1 baseline."""
    name, size, roll, pitch, yaw, aspect = shape
    points, stamps = shape_path(name, size * 1e-3, SAMPLES, 1.0, (roll, pitch, yaw), aspect)
    row: dict[str, Any] = {"shape": shape_label(shape)}
    for key in inverses:
        k = int(key[1])
        t0 = time.process_time()
        sol = inverses[key].solve(periodic_path_features(points, stamps, harmonics=k + EXTRA).features)
        row[key] = {
            "error_mm": 1e3 * path_rms_error(arms[key].tip(sol.action), points),
            "solver_mm": 1e3 * sol.rms_m,
            "floor_mm": 1e3 * periodic_path_features(points, stamps, harmonics=k).unmodelled_rms_m,
            "at_bounds": list(sol.at_bounds),
            "cpu_s": time.process_time() - t0,
            "action": [float(v) for v in sol.action],
        }
    k2 = row["k2"]
    row["reachable"] = k2["error_mm"] <= tolerance_mm
    if not row["reachable"]:
        row["why"] = why_unreachable(k2["error_mm"], k2["solver_mm"], k2["floor_mm"], tuple(k2["at_bounds"]))
        if k2["floor_mm"] > tolerance_mm:
            row["more_harmonics"] = more_harmonics(points, stamps, tolerance_mm)
    return row


MORE: dict[int, tuple[Arm, ModelInverse]] = {}  # K = 3..MAX_K, built when a shape needs them


def more_harmonics(points: np.ndarray, stamps: np.ndarray, tolerance_mm: float) -> dict[str, float]:
    """The zero-shot error with K = 3.. MAX_K harmonics, up to the first K that reaches the tolerance."""
    for k in range(3, MAX_K + 1):
        if k not in MORE:
            arm = Arm(k)
            MORE[k] = (arm, arm.inverse())
        arm, inverse = MORE[k]
        sol = inverse.solve(periodic_path_features(points, stamps, harmonics=k + EXTRA).features)
        err = 1e3 * path_rms_error(arm.tip(sol.action), points)
        if err <= tolerance_mm:
            break
    return {"k": k, "error_mm": err}


def refine(shape: tuple, inverse: ModelInverse, arm: Arm, budget: int, goal_mm: float) -> dict[str, Any]:
    """Trials of the learn episode on the mismatched arm until the error is <= goal_mm."""
    name, size, roll, pitch, yaw, aspect = shape
    points, stamps = shape_path(name, size * 1e-3, SAMPLES, 1.0, (roll, pitch, yaw), aspect)
    path = periodic_path_features(points, stamps, harmonics=inverse.harmonics + EXTRA)
    episode = inverse.episode(path.features, LearnSettings())
    rng = np.random.default_rng(0)
    errors: list[float] = []
    while len(errors) < budget:
        proposal = episode.propose(rng)
        episode.observe(proposal, arm.plant.measure_one(proposal.action))
        errors.append(1e3 * path_rms_error(arm.tip(proposal.action), points))
        if errors[-1] <= goal_mm:
            break
    reached = errors[-1] <= goal_mm
    return {"errors_mm": errors, "trials": len(errors) if reached else budget + 1, "reached": reached}


def note(row: dict[str, Any]) -> str:
    more = row.get("more_harmonics")
    extra = f"; K={more['k']}: {more['error_mm']:.3f} mm" if more else ""
    return row.get("why", "") + extra


def summary(values: list[float]) -> str:
    return f"median {np.median(values):.3f}, max {np.max(values):.3f}" if values else "n/a"


def report(rows: list[dict[str, Any]], args: argparse.Namespace) -> str:
    lines = [
        "| shape | K=2 zero-shot mm | K=1 baseline mm | two modules K=2 mm | above-K floor mm "
        "| mismatched: trials to 1 mm | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        mm = r.get("mismatched")
        trials = "—" if mm is None else (str(mm["trials"]) if mm["reached"] else f"not in {args.budget}")
        lines.append(
            f"| {r['shape']} | {r['k2']['error_mm']:.3f} | {r['k1']['error_mm']:.3f} | {r['k2x2']['error_mm']:.3f} | "
            f"{r['k2']['floor_mm']:.3f} | {trials} | {note(r)} |"
        )
    reach = [r for r in rows if r["reachable"]]
    lines += [
        "",
        f"- shapes: {len(rows)}; reachable (K=2 zero-shot <= {args.tolerance_mm:g} mm): {len(reach)}; "
        f"unreachable: {len(rows) - len(reach)}",
        f"- K=2 zero-shot mm, reachable shapes: {summary([r['k2']['error_mm'] for r in reach])}",
        f"- K=1 baseline mm, same shapes: {summary([r['k1']['error_mm'] for r in reach])}",
        f"- two modules K=2 mm, same shapes: {summary([r['k2x2']['error_mm'] for r in reach])}",
    ]
    trials = [r["mismatched"]["trials"] for r in reach if "mismatched" in r]
    if trials:
        lines.append(
            f"- mismatched arm, reachable shapes, trials to {args.goal_mm:g} mm: median {np.median(trials):g}, "
            f"max {max(trials)} (budget {args.budget}; not reached counts budget + 1)"
        )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="the 20 quick shapes only (CI-sized)")
    p.add_argument("--out", type=Path, default=Path("runs/bench_shapes"), help="output directory")
    p.add_argument("--tolerance-mm", type=float, default=0.5, help="zero-shot error that counts as reachable")
    p.add_argument("--goal-mm", type=float, default=1.0, help="refinement goal on the mismatched arm")
    p.add_argument("--budget", type=int, default=8, help="refinement trials per shape")
    p.add_argument("--no-mismatched", action="store_true", help="skip the mismatched arm")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    shapes = QUICK_SHAPES + ([] if args.quick else MORE_SHAPES)
    arms = {"k2": Arm(2), "k1": Arm(1), "k2x2": Arm(2, ArmLayout.uniform(2))}
    inverses = {key: arm.inverse() for key, arm in arms.items()}
    mismatched = None if args.no_mismatched else Arm(2, mismatched=True)
    t0 = time.time()
    rows = []
    for shape in shapes:
        row = zero_shot(shape, inverses, arms, args.tolerance_mm)
        if mismatched is not None:
            row["mismatched"] = refine(shape, inverses["k2"], mismatched, args.budget, args.goal_mm)
        rows.append(row)
        print(f"{row['shape']:<40} " + "  ".join(f"{key} {row[key]['error_mm']:7.3f} mm" for key in arms), flush=True)
    table = report(rows, args)
    args.out.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/bench_shapes.py" + (" --quick" if args.quick else "")
    payload = {"command": command, "wall_s": time.time() - t0, "rows": rows, "args": {"budget": args.budget}}
    (args.out / "bench_shapes.json").write_text(json.dumps(payload, indent=1))
    print(table)
    print(f"\n{command}: {len(rows)} shapes in {time.time() - t0:.0f} s; {args.out / 'bench_shapes.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
