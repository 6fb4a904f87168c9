"""softarm-demo's output files: summary.json (the table and one entry per request), trajectories.npz
(every recorded pose and each request's window) and the PNGs of every request that succeeded."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from softarm_core.atomic import atomic_open, write_json
from softarm_learner.policy import Policy
from softarm_learner.reward import error as feature_error

from .demo_plots import plot_row, reference_fidelity, twin_picture
from .demo_rows import Row, format_table, log, row_json
from .processes import Rig

Poses = tuple[np.ndarray, np.ndarray]  # stamps (n,), positions (n, 3)
JointLog = list[tuple[float, list[float]]]  # (stamp, tendon shortenings) of each joint_states


def write_outputs(
    out: Path,
    args: argparse.Namespace,
    rows: list[Row],
    segments: list[Poses],
    everything: Poses,
    frequency: float,
    policy_path: Path,
    policy: Policy,
    rig: Rig,
    codes: dict[str, int],
    wall_s: float,
    joints: JointLog | None = None,
) -> int:
    """Write the run's files and print the table; 0 when every request succeeded, else 1."""
    table, arrays = [], {"all_t": everything[0], "all_p": everything[1]}
    for k, (row, (t, p)) in enumerate(zip(rows, segments), 1):
        arrays[f"row{k:02d}_t"], arrays[f"row{k:02d}_p"] = t, p
        extra = request_outputs(out, args, k, row, (t, p), frequency, policy, joints or [], rig.config.fidelity)
        table.append(row_json(row, extra))
    with atomic_open(out / "trajectories.npz") as fh:
        np.savez(fh, **arrays)
    text = format_table(rows)
    print(text, flush=True)
    summary = {
        "rows": table,
        "table": text.splitlines(),
        "policy": str(policy_path),
        "time_scale": args.time_scale,
        "frequency_hz": frequency,
        "seed": args.seed,
        "targets": args.targets,
        "wall_time_s": wall_s,
        "processes": [{**d, "exit_code": codes.get(d["name"])} for d in rig.describe()],
        "bag": None if args.no_bag else "bag",
        "learned_policy": "policy_after_learn.npz" if (out / "policy_after_learn.npz").is_file() else None,
    }
    write_json(out / "summary.json", summary)
    log(
        f"wrote {out}/summary.json, trajectories.npz, {sum('plot' in r for r in table)} PNGs"
        + ("" if args.no_bag else ", bag/ (rosbag2 MCAP)")
        + f"; {wall_s:.1f} s in all"
    )
    return 0 if all(r.success for r in rows) else 1


def request_outputs(
    out: Path,
    args: argparse.Namespace,
    k: int,
    row: Row,
    poses: Poses,
    frequency: float,
    policy: Policy,
    joints: JointLog,
    back_end: str = "kinematic",
) -> dict[str, Any]:
    """Request k's PNGs (when it succeeded and its steady window was recorded) and the figures
    summary.json adds to its row; ``back_end``: the rig's fidelity."""
    from softarm_cpg.network import CPGConfig
    from softarm_sim.steady import steady_features

    t, p = poses
    fidelity = reference_fidelity(back_end)
    extra: dict[str, Any] = {"samples": int(len(t))}
    if np.all(np.isfinite(row.cpg_params)):
        # What a perfect graph would have measured for the applied action: separates the
        # policy's error from the graph's.
        exact = steady_features(row.cpg_params, CPGConfig(frequency), policy.layout, fidelity)
        extra["exact_error_of_applied_action"] = float(feature_error(row.target, exact, policy.amplitude_ranges))
    steady = t >= row.t_end - args.record_periods / frequency
    if row.success and np.count_nonzero(steady) > 20:
        name = f"target_{k:02d}_{row.mode}.png"
        clock = "sim" if args.time_scale > 0 else "wall"
        extra |= plot_row(row, t[steady], p[steady], frequency, out / name, clock, fidelity)
        extra["plot"] = name
        extra |= twin_picture(row, joints, p[steady], policy, out / f"target_{k:02d}_{row.mode}_twin.png")
    return extra
