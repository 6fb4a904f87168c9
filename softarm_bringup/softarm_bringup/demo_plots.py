"""softarm-demo's pictures: the recorded tip path against the target's ideal one (aligned in
phase, since the features' phases are relative), one PNG per request, and the MuJoCo twin posed
as the arm was at the end of the request."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from softarm_core.atomic import atomic_open
from softarm_learner.policy import Policy
from softarm_sim.fidelity import KINEMATIC, PRESETS, Fidelity

from .demo_rows import Row, log


def reference_fidelity(back_end: str) -> Fidelity:
    """The closed-form arm a back end's recorded motion is compared with: the PCC simulator with
    the back end's actuator lag (which scales and delays the motion); the twin has no closed form,
    and its bend is calibrated to PCC's."""
    return PRESETS.get(back_end, KINEMATIC)


def fundamental_phase(t: np.ndarray, y: np.ndarray, omega: float) -> float:
    """ϕ of y(t) ≈ m + A cos(ωt + ϕ) + second harmonic (least squares over whole periods)."""
    design = np.column_stack(
        [np.ones_like(t), np.cos(omega * t), np.sin(omega * t), np.cos(2 * omega * t), np.sin(2 * omega * t)]
    )
    coef = np.linalg.lstsq(design, y, rcond=None)[0]
    return float(np.angle(coef[1] - 1j * coef[2]))


def align_axis(target: np.ndarray) -> int:
    """x, the reference of both phase features, unless x barely moves."""
    return 0 if target[0] > 2e-4 else int(np.argmax(target[:3]))


def aligned_ideal(
    action: np.ndarray,
    t: np.ndarray,
    recorded: np.ndarray,
    frequency_hz: float,
    axis: int,
    fidelity: Fidelity = KINEMATIC,
) -> np.ndarray:
    """The exact steady tip trajectory of ``action`` (on the PCC arm with ``fidelity``'s lag) at
    times t, shifted so that its phase on ``axis`` matches the recording's (the features' phases
    are all relative to one axis)."""
    from softarm_core.layout import ArmLayout
    from softarm_cpg.network import CPGConfig
    from softarm_sim.steady import steady_tip

    samples, period, omega = 256, 1.0 / frequency_hz, 2 * math.pi * frequency_hz
    arm = ArmLayout.for_action_size(len(action))  # the demo's simulated arm: default modules
    ideal = steady_tip(action, CPGConfig(frequency_hz), arm, fidelity, samples=samples)  # (samples, 3)
    grid = np.arange(samples) * period / samples
    shift = (fundamental_phase(t, recorded[:, axis], omega) - fundamental_phase(grid, ideal[:, axis], omega)) / omega
    s = np.mod(t + shift, period)
    return np.column_stack([np.interp(s, grid, ideal[:, k], period=period) for k in range(3)])


def plot_row(
    row: Row,
    t: np.ndarray,
    p: np.ndarray,
    frequency_hz: float,
    path: Path,
    clock: str = "sim",
    fidelity: Fidelity = KINEMATIC,
) -> dict[str, float]:
    """One PNG: x/y/z against time over the steady window and a 3-D view; returns the RMS gaps.
    The ideal is the target's own trajectory (its SD action on the arm the policy's workspace was
    measured on); the applied action's steady state is on the arm with ``fidelity``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axis = align_axis(row.target)
    ideal = aligned_ideal(row.sd_action, t, p, frequency_hz, axis)
    applied = (
        aligned_ideal(row.cpg_params, t, p, frequency_hz, axis, fidelity)
        if np.all(np.isfinite(row.cpg_params))
        else None
    )
    tt = t - t[0]
    fig = plt.figure(figsize=(12, 6.5))
    grid = fig.add_gridspec(3, 2, width_ratios=(1.5, 1))
    for k, name in enumerate("xyz"):
        ax = fig.add_subplot(grid[k, 0])
        ax.plot(tt, 1e3 * p[:, k], "-", lw=1.6, label="recorded (tracker/pose)")
        ax.plot(tt, 1e3 * ideal[:, k], "--", lw=1.4, label="ideal: SD action of the target")
        if applied is not None:
            ax.plot(tt, 1e3 * applied[:, k], "k:", lw=1.0, label="exact steady state of the applied action")
        ax.set_ylabel(f"{name} (mm)")
        if k == 0:
            ax.legend(fontsize=7, loc="upper right")
            ax.set_title(f"{row.label}: error {row.error:.4f} after {row.iterations} iteration(s)", fontsize=10)
        if k == 2:
            ax.set_xlabel(f"time (s, {clock} clock), aligned by the phase of {'xyz'[axis]}")
    ax3 = fig.add_subplot(grid[:, 1], projection="3d")
    ax3.plot(*(1e3 * p.T), "-", lw=1.6, label="recorded")
    ax3.plot(*(1e3 * ideal.T), "--", lw=1.4, label="ideal")
    ax3.set(xlabel="x (mm)", ylabel="y (mm)", zlabel="z (mm)", title="tip path")
    ax3.legend(fontsize=7)
    fig.tight_layout()
    with atomic_open(path) as fh:
        fig.savefig(fh, format="png", dpi=100)
    plt.close(fig)
    gaps = {"rms_to_ideal_m": float(np.sqrt(np.mean(np.sum((p - ideal) ** 2, axis=1))))}
    if applied is not None:
        gaps["rms_to_applied_m"] = float(np.sqrt(np.mean(np.sum((p - applied) ** 2, axis=1))))
    return gaps


_GL: list[bool] = []  # whether offscreen GL works, found out once per run


def twin_picture(
    row: Row, joints: list[tuple[float, list[float]]], tip_path: np.ndarray, policy: Policy, path: Path
) -> dict[str, Any]:
    """A PNG of the MuJoCo twin held at the tendon shortenings of the request's last recorded
    joint_states, with the recorded steady tip path as a red line (MUJOCO_GL=egl, or osmesa);
    where no GL can be had, one log line and nothing else."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from softarm_sim.twin import gl_available, render_pose

    if not _GL:
        ok, why = gl_available()
        _GL.append(ok)
        if not ok:
            log(f"no offscreen GL ({why}): skipping the twin pictures")
    frames = [x for t, x in joints if t <= row.t_end and len(x) == policy.layout.n_tendons]
    if not _GL[0] or not frames:
        return {}
    import matplotlib.image

    image = render_pose(policy.layout, np.array(frames[-1]), tip_path)
    with atomic_open(path) as fh:
        matplotlib.image.imsave(fh, image, format="png")
    return {"twin_picture": path.name}
