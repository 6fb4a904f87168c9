"""softarm-demo's requests as rows: what each request filled in, the table printed at the end, a
row as summary.json holds it, and the progress lines on stderr."""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Row:
    """One request of the demo."""

    label: str
    mode: str
    sd_index: int
    target: np.ndarray
    sd_action: np.ndarray
    success: bool = False
    message: str = ""
    achieved: np.ndarray = field(default_factory=lambda: np.full(5, np.nan))
    cpg_params: np.ndarray = field(default_factory=lambda: np.full(5, np.nan))
    error: float = math.nan
    iterations: int = 0
    wall_s: float = math.nan
    sim_s: float = math.nan
    t_start: float = math.nan  # pose stamps (node clock: sim time on a sim-time rig)
    t_response: float = math.nan
    t_end: float = math.nan


def log(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _mm(v: np.ndarray) -> str:
    return " ".join(f"{1e3 * x:5.2f}" for x in v)


def _deg(v: np.ndarray) -> str:
    return " ".join(f"{math.degrees(x):7.1f}" for x in v)


def format_table(rows: list[Row]) -> str:
    head = (
        f"{'#':>2} {'request':<26} {'SD':>5}  {'target Ax Ay Az mm':<17} {'φYX φZX °':<15}  "
        f"{'achieved Ax Ay Az':<17} {'φYX φZX °':<15}  {'error':>6} {'iters':>5} {'wall s':>6} {'sim s':>6}"
    )
    lines = [head, "-" * len(head)]
    for i, r in enumerate(rows, 1):
        lines.append(
            f"{i:>2} {r.label:<26} {r.sd_index:>5}  {_mm(r.target[:3]):<17} {_deg(r.target[3:]):<15}  "
            f"{_mm(r.achieved[:3]):<17} {_deg(r.achieved[3:]):<15}  {r.error:6.4f} {r.iterations:>5} "
            f"{r.wall_s:6.2f} {r.sim_s:6.2f}" + ("" if r.success else f"  FAILED: {r.message}")
        )
    repro = [r.error for r in rows if r.mode == "reproduce" and "after learn" not in r.label and r.success]
    if repro:
        lines.append(f"mean reproduce error over {len(repro)} held-out targets: {np.mean(repro):.4f}")
    return "\n".join(lines)


def row_json(row: Row, extra: dict[str, Any]) -> dict[str, Any]:
    def floats(v: np.ndarray) -> list[float | None]:
        return [float(x) if math.isfinite(x) else None for x in v]

    def num(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    return {
        "label": row.label,
        "mode": row.mode,
        "sd_index": row.sd_index,
        "target": floats(row.target),
        "achieved": floats(row.achieved),
        "error": num(row.error),
        "iterations": row.iterations,
        "success": row.success,
        "message": row.message,
        "cpg_params": floats(row.cpg_params),
        "sd_action": floats(row.sd_action),
        "wall_s": num(row.wall_s),
        "sim_s": num(row.sim_s),
        **extra,
    }
