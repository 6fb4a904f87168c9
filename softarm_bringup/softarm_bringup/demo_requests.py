"""softarm-demo's requests through the graph: one request with the steady window
recorded after it and the check that the arm made the applied action's motion, and the demo's
sequence (the held-out targets reproduced, then one learn request on the worst of them).
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np

from softarm_sim.fidelity import KINEMATIC, Fidelity

from .demo_graph import GraphClient
from .demo_plots import align_axis, aligned_ideal, reference_fidelity
from .demo_policy import Targets
from .demo_rows import Row, log
from .processes import Rig

# The recorded steady motion must be the applied action's exact steady state (kinematic
# simulator: within micrometres; lag, tracker noise and the twin's physics add a millimetre or
# less); much further off, the action never reached the arm.
MOTION_TOLERANCE_M = 2e-3


def reproduce_targets(
    graph: GraphClient, rig: Rig, targets: Targets, args: argparse.Namespace, frequency: float, clock: str
) -> list[Row]:
    """One reproduce request per held-out target, in order."""
    rows: list[Row] = []
    n = len(targets.indices)
    for i, (j, target, action) in enumerate(zip(targets.indices, targets.features, targets.actions), 1):
        row = Row(f"reproduce target {i}", "reproduce", int(j), target, action)
        run_request(graph, rig, row, args, frequency)
        rows.append(row)
        log(
            f"[{i}/{n}] {row.label}: error {row.error:.4f} ({row.message}; {row.wall_s:.2f} s wall, "
            f"{row.sim_s:.2f} s {clock})"
        )
    return rows


def learn_worst(graph: GraphClient, rig: Rig, rows: list[Row], args: argparse.Namespace, frequency: float) -> list[Row]:
    """A learn request on the worst reproduced target, then a reproduce of it ([] when
    ``--learn-iterations 0`` or nothing was reproduced)."""
    done = [r for r in rows if r.success]
    if args.learn_iterations <= 0 or not done:
        return []
    worst = max(done, key=lambda r: r.error)
    k = rows.index(worst) + 1
    # Below the error it starts from, or there is nothing to learn.
    tolerance = min(args.learn_tolerance, 0.5 * worst.error)
    row = Row(
        f"learn target {k} (≤{args.learn_iterations} it.)", "learn", worst.sd_index, worst.target, worst.sd_action
    )
    log(
        f"learn mode on target {k} (error {worst.error:.4f}): up to {args.learn_iterations} iterations, "
        f"tolerance {tolerance:.4g}"
    )
    run_request(graph, rig, row, args, frequency, max_iterations=args.learn_iterations, tolerance=tolerance)
    log(f"    {row.message}")
    again = Row(f"reproduce {k} after learn", "reproduce", worst.sd_index, worst.target, worst.sd_action)
    run_request(graph, rig, again, args, frequency)
    log(f"    reproduce after learning: error {worst.error:.4f} → {again.error:.4f}")
    return [row, again]


def run_request(
    graph: GraphClient, rig: Rig, row: Row, args: argparse.Namespace, frequency: float, **fields: Any
) -> None:
    graph.call(row, rig, args.request_timeout, **fields)
    # The arm keeps the last action: record a steady window of it after the response.
    until = row.t_response + args.record_periods / frequency
    rig.wait(lambda: graph.latest_stamp() >= until, args.request_timeout, f"{args.record_periods:g} periods of poses")
    row.t_end = until
    # learner_node confirms every action through cpg_node's parameters before it measures, so a
    # recorded motion far from the action's is a fault of the graph, reported, not retried.
    gap, how = motion_gap(row, graph, args.record_periods, frequency, reference_fidelity(rig.config.fidelity))
    if row.success and gap > MOTION_TOLERANCE_M:
        row.success, row.message = False, f"{row.message}; the recorded motion is {how}"


def motion_gap(
    row: Row, graph: GraphClient, periods: float, frequency: float, fidelity: Fidelity = KINEMATIC
) -> tuple[float, str]:
    """RMS distance (m) of the recorded steady window from the applied action's exact steady
    state, and a phrase saying how far off it is (for messages)."""
    t0 = row.t_end - periods / frequency
    t, p = graph.poses(t0, row.t_end)
    if len(t) < 20 or not np.all(np.isfinite(row.cpg_params)):
        return math.inf, f"only {len(t)} poses recorded in the steady window [{t0:.2f}, {row.t_end:.2f}] s"
    exact = aligned_ideal(row.cpg_params, t, p, frequency, align_axis(row.target), fidelity)
    gap = float(np.sqrt(np.mean(np.sum((p - exact) ** 2, axis=1))))
    return gap, f"{1e3 * gap:.1f} mm RMS off the exact steady state of the applied action"
