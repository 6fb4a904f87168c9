"""PNG figures of an experiment (paper Figs. 3 and 4, plus the learning curve).

Drawn on bare :class:`~matplotlib.figure.Figure` objects rendered by Agg: files only, so no
pyplot (its import and figure manager cost as much as a figure), a fixed layout instead of
tight_layout (which draws every figure once more to measure it), and log-axis labels in plain
numbers (mathtext's parser is the slowest part of a first draw).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FormatStrFormatter, NullFormatter

from softarm_core.atomic import atomic_open

PAPER = {"repeatability": 0.1508, "generalization": 0.1672}
# Margins (figure fractions) that leave room for the titles and axis labels at these sizes.
TWO_PANELS = {"left": 0.07, "right": 0.98, "bottom": 0.13, "top": 0.92, "wspace": 0.22}
ONE_PANEL = {"left": 0.12, "right": 0.97, "bottom": 0.13, "top": 0.92}


def moving_average(values: np.ndarray, width: int) -> np.ndarray:
    """The paper smooths its curves with a sliding mean of fixed width."""
    v = np.asarray(values, dtype=float)
    width = max(1, min(width, len(v)))
    kernel = np.ones(width) / width
    return np.convolve(v, kernel, mode="valid")


def _log_y(ax) -> None:
    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))  # decades: 0.01, 0.1, 1
    ax.yaxis.set_minor_formatter(NullFormatter())


def _per_target(ax, errors: np.ndarray, title: str, paper: float | None, smooth: int) -> None:
    x = np.arange(len(errors))
    ax.plot(x, errors, ".", ms=2, alpha=0.35, label="per target")
    sm = moving_average(errors, smooth)
    ax.plot(np.arange(len(sm)) + (len(errors) - len(sm)) / 2, sm, lw=1.5, label=f"sliding mean ({smooth})")
    ax.axhline(np.mean(errors), color="k", ls="--", lw=1, label=f"mean {np.mean(errors):.4f}")
    if paper is not None:
        ax.axhline(paper, color="r", ls=":", lw=1, label=f"paper {paper:.4f}")
    ax.set(title=title, xlabel="target", ylabel="error |R|")
    _log_y(ax)
    ax.legend(fontsize=8)


def _figure(width: float, height: float, panels: int) -> tuple[Figure, list]:
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, panels, squeeze=False)[0]
    fig.subplots_adjust(**(TWO_PANELS if panels == 2 else ONE_PANEL))
    return fig, list(axes)


def _save(fig: Figure, path: Path) -> None:
    with atomic_open(path) as fh:
        fig.savefig(fh, format="png", dpi=120)


def save_figures(
    out: Path,
    final_error: np.ndarray,
    repeatability: np.ndarray,
    generalization: np.ndarray,
    test_distance: np.ndarray,
    probe_samples: np.ndarray,
    probe_error: np.ndarray,
) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = []

    fig, axes = _figure(11, 4, 2)
    _per_target(axes[0], final_error, "Error after training (last iteration per target)", None, 50)
    _per_target(axes[1], repeatability, "Repeatability (SD1, one step, no exploration)", PAPER["repeatability"], 50)
    paths.append(out / "fig3_training_repeatability.png")
    _save(fig, paths[-1])

    fig, axes = _figure(11, 4, 2)
    _per_target(axes[0], generalization, "Generalisation (SD2, unseen targets)", PAPER["generalization"], 20)
    axes[1].plot(test_distance, generalization, ".", ms=4)
    axes[1].set(
        title="Generalisation error vs distance to closest SD1 target",
        xlabel="distance |R| to closest training target",
        ylabel="error |R|",
    )
    paths.append(out / "fig4_generalization.png")
    _save(fig, paths[-1])

    fig, (ax,) = _figure(7, 4, 1)
    ax.plot(probe_samples, probe_error, "o-", ms=3)
    ax.axhline(PAPER["repeatability"], color="r", ls=":", lw=1, label="paper repeatability")
    ax.set(
        title="Learning curve: policy error on 200 fixed SD1 targets",
        xlabel="training trials",
        ylabel="mean error |R| of the policy (no exploration)",
    )
    _log_y(ax)
    ax.legend(fontsize=8)
    paths.append(out / "learning_curve.png")
    _save(fig, paths[-1])
    return paths
