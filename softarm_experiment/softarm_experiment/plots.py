"""PNG figures of an experiment (paper Figs. 3 and 4, plus the learning curve)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from softarm_core.atomic import atomic_open  # noqa: E402

PAPER = {"repeatability": 0.1508, "generalization": 0.1672}


def moving_average(values: np.ndarray, width: int) -> np.ndarray:
    """The paper smooths its curves with a sliding mean of fixed width."""
    v = np.asarray(values, dtype=float)
    width = max(1, min(width, len(v)))
    kernel = np.ones(width) / width
    return np.convolve(v, kernel, mode="valid")


def _per_target(ax, errors: np.ndarray, title: str, paper: float | None, smooth: int) -> None:
    x = np.arange(len(errors))
    ax.plot(x, errors, ".", ms=2, alpha=0.35, label="per target")
    sm = moving_average(errors, smooth)
    ax.plot(np.arange(len(sm)) + (len(errors) - len(sm)) / 2, sm, lw=1.5, label=f"sliding mean ({smooth})")
    ax.axhline(np.mean(errors), color="k", ls="--", lw=1, label=f"mean {np.mean(errors):.4f}")
    if paper is not None:
        ax.axhline(paper, color="r", ls=":", lw=1, label=f"paper {paper:.4f}")
    ax.set(title=title, xlabel="target", ylabel="error |R|")
    ax.set_yscale("log")
    ax.legend(fontsize=8)


def _save(fig, path: Path) -> None:
    with atomic_open(path) as fh:
        fig.savefig(fh, format="png", dpi=120)
    plt.close(fig)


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

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    _per_target(axes[0], final_error, "Error after training (last iteration per target)", None, 50)
    _per_target(axes[1], repeatability, "Repeatability (SD1, one step, no exploration)", PAPER["repeatability"], 50)
    fig.tight_layout()
    paths.append(out / "fig3_training_repeatability.png")
    _save(fig, paths[-1])

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    _per_target(axes[0], generalization, "Generalisation (SD2, unseen targets)", PAPER["generalization"], 20)
    axes[1].plot(test_distance, generalization, ".", ms=4)
    axes[1].set(
        title="Generalisation error vs distance to closest SD1 target",
        xlabel="distance |R| to closest training target",
        ylabel="error |R|",
    )
    fig.tight_layout()
    paths.append(out / "fig4_generalization.png")
    _save(fig, paths[-1])

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(probe_samples, probe_error, "o-", ms=3)
    ax.axhline(PAPER["repeatability"], color="r", ls=":", lw=1, label="paper repeatability")
    ax.set(
        title="Learning curve: policy error on 200 fixed SD1 targets",
        xlabel="training trials",
        ylabel="mean error |R| of the policy (no exploration)",
    )
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "learning_curve.png")
    _save(fig, paths[-1])
    return paths
