"""The identification's model: the parameters of an arm as the fit sees them, and the tracker
positions (and orientations) they predict for a recording's commands. ROS-free.

What is fitted (tip positions as the tracker reports them):

* per module the PCC geometry: the rest arc length L0 − b and the actuator distance d;
* per tendon the gain g and offset o between motor position and arm (x_arm = g·x + o);
* the actuator lag τ (first order) and the dead time δ from a command's stamp to the pose stamps
  it shows in (sim_node's ``command_delay_s`` + the tracker latency; not a geometry parameter);
* the tracker frame: rotation R and offset t with p_tracker = R·p_base + t.

Not every parameter is observable: in the PCC model a module's actuator lengths are
li = L0 − b − (gi·xi + oi), so L0, b and a common offset of its three tendons enter only as
L0 − b − ō. The fit therefore uses the gauge "offsets have zero mean per module", identifies
L0 − b − ō, and reports L0 for an assumed bias b (``--bias``, default the nominal 0.01 m). The
model so written predicts exactly the poses of the true arm.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from softarm_core.frames import quat_multiply
from softarm_core.layout import ArmLayout, ModuleGeometry

from .calibration import SimModel
from .identify_recording import Recording
from .pcc import tip_pose, tip_position

GRID_S = 0.005  # the lag is integrated on this grid (first-order hold; smooth inputs up to a few Hz)


@dataclass(frozen=True)
class Parameters:
    """One point of the fit (the gauge: offsets of zero mean per module)."""

    rest_arc: np.ndarray  # (N,) L0 − b − ō per module, m
    radius: np.ndarray  # (N,) d, m
    gains: np.ndarray  # (n,)
    offsets: np.ndarray  # (n,) m, zero mean per module
    lag_s: float
    delay_s: float
    rotvec: np.ndarray  # (3,) rad: R = exp(rotvec)
    translation: np.ndarray  # (3,) m
    # The tracker sensor's rotation on the tip (fitted only with orientations): q = q_R ⊗ q_tip ⊗ q_mount.
    mount_rotvec: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def rotation(self) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        return Rotation.from_rotvec(self.rotvec).as_matrix()

    def layout(self, bias: Sequence[float]) -> ArmLayout:
        return ArmLayout(
            tuple(ModuleGeometry(float(s + b), float(d), float(b)) for s, d, b in zip(self.rest_arc, self.radius, bias))
        )


def pack(p: Parameters, orient: bool) -> np.ndarray:
    """The fit's free vector: rest arcs, radii, gains, offsets of tendons 2 and 3 per module,
    lag, delay, tracker rotation and translation (and the mount, with orientations)."""
    n_mod = len(p.rest_arc)
    free_offsets = p.offsets.reshape(n_mod, 3)[:, 1:].ravel()  # tendon 1's offset is minus the others'
    parts: list[Any] = [p.rest_arc, p.radius, p.gains, free_offsets, [p.lag_s, p.delay_s], p.rotvec, p.translation]
    return np.concatenate(parts + ([p.mount_rotvec] if orient else []))


def unpack(v: np.ndarray, n_mod: int) -> Parameters:
    """The inverse of :func:`pack` (tendon 1's offset from the gauge)."""
    n = 3 * n_mod
    i = 0

    def take(k: int) -> np.ndarray:
        nonlocal i
        out = v[i : i + k]
        i += k
        return out

    rest, radius, gains, free = take(n_mod), take(n_mod), take(n), take(2 * n_mod).reshape(n_mod, 2)
    offsets = np.concatenate([-free.sum(1, keepdims=True), free], axis=1).ravel()
    lag, delay = take(2)
    rot, trans = take(3), take(3)
    mount = take(3) if len(v) > i else np.zeros(3)
    return Parameters(rest, radius, gains, offsets, float(lag), float(delay), rot, trans, mount)


def bounds(n_mod: int, orient: bool) -> tuple[np.ndarray, np.ndarray]:
    """Box of the packed vector: wide, so that hitting a bound means out of range, not a limit."""
    n = 3 * n_mod
    lo = np.concatenate(
        [[0.02] * n_mod, [0.002] * n_mod, [0.1] * n, [-0.05] * 2 * n_mod, [0.0, 0.0], [-4 * np.pi] * 3, [-10.0] * 3]
        + ([[-4 * np.pi] * 3] if orient else [])
    )
    hi = np.concatenate(
        [[5.0] * n_mod, [1.0] * n_mod, [10.0] * n, [0.05] * 2 * n_mod, [2.0, 2.0], [4 * np.pi] * 3, [10.0] * 3]
        + ([[4 * np.pi] * 3] if orient else [])
    )
    return lo, hi


def scales(n_mod: int, orient: bool) -> np.ndarray:
    """Typical size of each packed parameter (the fit's x_scale)."""
    n = 3 * n_mod
    return np.concatenate(
        [[0.01] * n_mod, [0.005] * n_mod, [0.05] * n, [0.001] * 2 * n_mod, [0.01, 0.01], [0.01] * 3, [0.005] * 3]
        + ([[0.01] * 3] if orient else [])
    )


class PoseModel:
    """Predicted tracker positions at the pose stamps for a parameter vector."""

    def __init__(self, rec: Recording, bias: Sequence[float]) -> None:
        from scipy.interpolate import CubicHermiteSpline

        self.t0 = float(rec.command_t[0])
        ct = rec.command_t - self.t0
        self.cmd_range = (ct[0], ct[-1])
        if rec.command_v is not None:  # what sim_node reconstructs between commands
            spline = CubicHermiteSpline(ct, rec.command_x, rec.command_v, axis=0)
            self.command = lambda t: spline(np.clip(t, *self.cmd_range))
        else:
            self.command = lambda t: np.stack(
                [np.interp(t, ct, rec.command_x[:, j]) for j in range(rec.n_tendons)], axis=1
            )
        self.pose_t = rec.pose_t - self.t0
        self.grid = np.arange(min(ct[0], self.pose_t.min()) - GRID_S, self.pose_t.max() + 2 * GRID_S, GRID_S)
        k = np.clip(np.searchsorted(self.grid, self.pose_t, side="right") - 1, 0, len(self.grid) - 2)
        self.index, self.weight = k, ((self.pose_t - self.grid[k]) / GRID_S)[:, None]
        self.bias = tuple(bias)
        self.n_mod = rec.n_tendons // 3

    def motor(self, lag_s: float, delay_s: float) -> np.ndarray:
        """Lagged motor positions at the pose stamps (M, n): exact first-order lag of the delayed
        command, linear between grid points (first-order hold)."""
        from scipy.signal import lfilter

        u = self.command(self.grid - delay_s)
        a = math.exp(-GRID_S / lag_s) if lag_s > 0 else 0.0
        c = lag_s * (1.0 - a) / GRID_S
        b0, b1 = 1.0 - c, c - a
        y, _ = lfilter([b0, b1], [1.0, -a], u, axis=0, zi=(u[0] * (1.0 - b0))[None, :])  # at rest on u[0]
        return y[self.index] * (1.0 - self.weight) + y[self.index + 1] * self.weight

    def predict(self, p: Parameters) -> np.ndarray:
        x = self.motor(p.lag_s, p.delay_s) * p.gains + p.offsets
        base = tip_position(x, p.layout(self.bias))
        return base @ p.rotation().T + p.translation

    def predict_pose(self, p: Parameters) -> tuple[np.ndarray, np.ndarray]:
        from scipy.spatial.transform import Rotation

        x = self.motor(p.lag_s, p.delay_s) * p.gains + p.offsets
        base, q = tip_pose(x, p.layout(self.bias))
        q_r = Rotation.from_rotvec(p.rotvec).as_quat()
        q = quat_multiply(quat_multiply(q_r, q), Rotation.from_rotvec(p.mount_rotvec).as_quat())
        return base @ p.rotation().T + p.translation, q


def rotation_error(q_model: np.ndarray, q_meas: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) of q_model⁻¹ ⊗ q_meas, rad (small-angle exact to 2nd order)."""
    conj = q_model * np.array([-1.0, -1.0, -1.0, 1.0])
    d = quat_multiply(conj, q_meas)
    return 2.0 * d[..., :3] * np.sign(d[..., 3:4] + 1e-300)


def kabsch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """R, t minimising |R a + t − b| over rows, and the RMS left."""
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    s = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    r = vt.T @ s @ u.T
    t = cb - r @ ca
    return r, t, float(np.sqrt(np.mean(np.sum((a @ r.T + t - b) ** 2, axis=1))))


def gauge(model: SimModel) -> tuple[np.ndarray, np.ndarray]:
    """A model's observable rest arc lengths L0 − b − ō (N,) and zero-mean offsets (3N,)."""
    o = np.array(model.calibration.offsets).reshape(-1, 3)
    arcs = np.array([g.rest_length - g.bias for g in model.layout.modules]) - o.mean(1)
    return arcs, (o - o.mean(1, keepdims=True)).ravel()
