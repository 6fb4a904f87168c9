"""PNG figures of a merged sweep: per kind, each main metric per cell group, its seeds as dots
and the mean with its 95 % interval."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .plots import _save as save_png  # noqa: E402 (one PNG writer for the package)
from .sweep_results import MAIN_METRICS, labels  # noqa: E402


def save_sweep_figures(out: Path, rows: list[dict[str, Any]]) -> list[Path]:
    paths = []
    for kind in dict.fromkeys(r["kind"] for r in rows):
        mine = [r for r in rows if r["kind"] == kind]
        groups = list(dict.fromkeys(r["group"] for r in mine))
        metrics = [m for m in MAIN_METRICS.get(kind, ()) if any(r["metric"] == m for r in mine)]
        if not metrics:
            continue
        by = {(r["group"], r["metric"]): r for r in mine}
        fig, axes = plt.subplots(
            1, len(metrics), figsize=(4.5 * len(metrics) + 3, 0.5 * len(groups) + 1.5), squeeze=False, sharey=True
        )
        short, shared = labels(rows, kind)
        for ax, metric in zip(axes[0], metrics):
            for y, g in enumerate(groups):
                r = by.get((g, metric))
                if r is None:
                    continue
                ax.plot(r["values"], np.full(len(r["values"]), y), ".", color="0.6", ms=5)
                err = None if r["n"] < 2 else [[r["mean"] - r["ci95_low"]], [r["ci95_high"] - r["mean"]]]
                ax.errorbar([r["mean"]], [y], xerr=err, fmt="o", color="C0", capsize=4)
            ax.set(title=metric, yticks=range(len(groups)), yticklabels=[short[g] for g in groups])
            ax.grid(axis="x", lw=0.3)
        fig.suptitle(f"{kind}: mean and 95 % interval over seeds (grey: each seed)\n{shared}", fontsize=9)
        fig.tight_layout()
        paths.append(out / f"sweep_{kind}.png")
        save_png(fig, paths[-1])
        plt.close(fig)  # pyplot keeps every figure it made until closed
    return paths
