"""Constant-curvature kinematics of extensible soft-arm modules in series (docs/DESIGN.md §4).

Tendon shortening xi gives actuator length li = L0 − b − xi; the arc length is s = mean(li) and
ci = (s − li)/s = κ·d·cos(βi − φ). We work with the curvature vector (u, v) = κ(cos φ, sin φ),
so every expression is a smooth function of (u, v, s) with no division by κ:

    tip = [u·s²·f(κs), v·s²·f(κs), s·sinc(κs)],   f(θ) = (1 − cos θ)/θ²,  sinc(θ) = sin θ/θ
    orientation = Rz(φ)·Ry(κs)·Rz(−φ) = rotation by κs about (−sin φ, cos φ, 0)

The base is the origin, z points along the straight module, actuator 1 sits on the +x side.
A chain of modules (:class:`ArmLayout`) puts module m's base frame at module m − 1's tip pose.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from softarm_core.frames import quat_multiply
from softarm_core.layout import ArmLayout, ModuleGeometry, as_layout

ACTUATOR_ANGLES = np.array([0.0, 2.0 * np.pi / 3.0, 4.0 * np.pi / 3.0])  # one module of three tendons
_SERIES_LIMIT = 1e-3  # below this bend angle the Taylor series is exact to machine precision


def one_minus_cos_over_sq(theta: np.ndarray) -> np.ndarray:
    """(1 − cos θ)/θ², continuous through θ = 0."""
    t2 = theta * theta
    small = np.abs(theta) < _SERIES_LIMIT
    if not small.any():  # the usual bent arm: the same values without the two np.where
        return (1.0 - np.cos(theta)) / t2
    safe = np.where(small, 1.0, t2)
    return np.where(small, 0.5 - t2 / 24.0 + t2 * t2 / 720.0, (1.0 - np.cos(theta)) / safe)


def sinc(theta: np.ndarray) -> np.ndarray:
    """sin θ/θ, continuous through θ = 0 (unnormalised, unlike np.sinc)."""
    small = np.abs(theta) < _SERIES_LIMIT
    if not small.any():
        return np.sin(theta) / theta
    t2 = theta * theta
    safe = np.where(small, 1.0, theta)
    return np.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, np.sin(theta) / safe)


def configuration(
    x: np.ndarray, geometry: ModuleGeometry, angles: np.ndarray = ACTUATOR_ANGLES
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One module's tendon shortenings (..., T) → curvature vector (u, v) and arc length s, each (...).

    ci = (s − li)/s = κ·d·cos(βi − φ) with T evenly spaced βi gives κ(cos φ, sin φ) = (2/(T·d))·Σ ci (cos βi, sin βi).
    """
    return _configuration(np.asarray(x, dtype=float), geometry, np.cos(angles), np.sin(angles))


def _configuration(
    x: np.ndarray, geometry: ModuleGeometry, cos_b: np.ndarray, sin_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`configuration` with the actuators' cos βi, sin βi precomputed."""
    lengths = geometry.rest_length - geometry.bias - x
    s = np.add.reduce(lengths, axis=-1) / lengths.shape[-1]  # the mean, without np.mean's overhead
    s_col = s[..., None]
    c = (s_col - lengths) / s_col
    k = 2.0 / (len(cos_b) * geometry.actuator_radius)
    u = k * (c @ cos_b)
    v = k * (c @ sin_b)
    return u, v, s


def _bend(x: np.ndarray, geometry: ModuleGeometry, cos_b: np.ndarray, sin_b: np.ndarray):
    """Bend vector κs·(cos φ, sin φ) and arc length s of one module's shortenings (..., T).

    With T evenly spaced actuators Σ cos βi = Σ sin βi = 0, so κs·(cos φ, sin φ) =
    (2/(T·d))·Σ xi (cos βi, sin βi): :func:`configuration`'s (u, v)·s without dividing by s."""
    k = 2.0 / (len(cos_b) * geometry.actuator_radius)
    s = (geometry.rest_length - geometry.bias) - np.add.reduce(x, axis=-1) / x.shape[-1]
    return k * (x @ cos_b), k * (x @ sin_b), s


def _arc(wx: np.ndarray, wy: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """κs and the tip position (..., 3) in the module's base frame for bend vector (wx, wy) = κs·(cos φ, sin φ)
    and arc length s: [u·s²·f(κs), v·s²·f(κs), s·sinc(κs)] with u·s = wx, v·s = wy."""
    bend = np.hypot(wx, wy)
    # Bent everywhere: both ratios directly (count_nonzero is cheaper than .min() for a trial's 32)
    if not np.count_nonzero(bend < _SERIES_LIMIT):
        f, g = (1.0 - np.cos(bend)) / (bend * bend), np.sin(bend) / bend
    else:
        f, g = one_minus_cos_over_sq(bend), sinc(bend)
    lateral = s * f
    position = np.empty(bend.shape + (3,))
    np.multiply(wx, lateral, out=position[..., 0])
    np.multiply(wy, lateral, out=position[..., 1])
    np.multiply(s, g, out=position[..., 2])
    return bend, position


def _quaternion(wx: np.ndarray, wy: np.ndarray, bend: np.ndarray) -> np.ndarray:
    """Rz(φ)·Ry(κs)·Rz(−φ) as (x, y, z, w): sin(κs/2)·(−sin φ, cos φ) = ½·sinc(κs/2)·(−wy, wx)."""
    half = 0.5 * sinc(0.5 * bend)
    return np.stack([-wy * half, wx * half, np.zeros_like(wx), np.cos(0.5 * bend)], axis=-1)


def _rotation(wx: np.ndarray, wy: np.ndarray, bend: np.ndarray) -> np.ndarray:
    """The same rotation as a matrix (..., 3, 3), by Rodrigues with K = skew((−wy, wx, 0)):
    R = I + sinc(κs)·K + ((1 − cos κs)/(κs)²)·K², no division by κ."""
    rx, ry = -wy, wx
    zero = np.zeros_like(rx)
    k = np.stack([np.stack([zero, zero, ry], -1), np.stack([zero, zero, -rx], -1), np.stack([-ry, rx, zero], -1)], -2)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + sinc(bend)[..., None, None] * k + one_minus_cos_over_sq(bend)[..., None, None] * (k @ k)


def module_tip(
    x: np.ndarray, geometry: ModuleGeometry, angles: np.ndarray = ACTUATOR_ANGLES
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One module in its own base frame: tip position (..., 3), rotation (..., 3, 3), quaternion (..., 4)."""
    return _module_tip(np.asarray(x, dtype=float), geometry, np.cos(angles), np.sin(angles))


def _module_tip(x: np.ndarray, geometry: ModuleGeometry, cos_b: np.ndarray, sin_b: np.ndarray):
    wx, wy, s = _bend(x, geometry, cos_b, sin_b)
    bend, position = _arc(wx, wy, s)
    return position, _rotation(wx, wy, bend), _quaternion(wx, wy, bend)


class ArmKinematics:
    """The PCC chain of one layout with its constants (actuator cos βi, sin βi) computed once.

    :meth:`tip_pose` and :meth:`tip_position` take float shortenings (..., T·N) of the right
    size unchecked: the module functions of the same names check and then call these.
    """

    def __init__(self, arm: ArmLayout | ModuleGeometry) -> None:
        self.layout = layout = as_layout(arm)
        angles = layout.actuator_angles
        self.cos_b, self.sin_b = np.cos(angles), np.sin(angles)
        t, n = int(layout.tendons_per_module), layout.n_modules
        self._slices = [slice(t * m, t * (m + 1)) for m in range(n)]
        # x @ mix = every module's bend vector (wx | wy) and mean shortening (columns m, N + m,
        # 2N + m): _bend for all modules in one product, which the steady state shares.
        self.mix = np.zeros((t * n, 3 * n))
        for m, (part, g) in enumerate(zip(self._slices, layout.modules)):
            k = 2.0 / (t * g.actuator_radius)
            self.mix[part, m], self.mix[part, n + m] = k * self.cos_b, k * self.sin_b
            self.mix[part, 2 * n + m] = 1.0 / t
        self.free_length = np.array([g.rest_length - g.bias for g in layout.modules])  # s at x = 0

    def tip_pose(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        modules, cos_b, sin_b = self.layout.modules, self.cos_b, self.sin_b
        if len(modules) == 1:  # the common case without matrices
            wx, wy, s = _bend(x, modules[0], cos_b, sin_b)
            bend, position = _arc(wx, wy, s)
            return position, _quaternion(wx, wy, bend)
        position, rotation, quat = _module_tip(x[..., self._slices[0]], modules[0], cos_b, sin_b)
        for part, geometry in zip(self._slices[1:], modules[1:]):
            p, r, q = _module_tip(x[..., part], geometry, cos_b, sin_b)
            position = position + (rotation @ p[..., None])[..., 0]
            rotation, quat = rotation @ r, quat_multiply(quat, q)
        return position, quat

    def tip_position(self, x: np.ndarray) -> np.ndarray:
        return self.tip_position_of_mix(x @ self.mix)

    def tip_position_of_mix(self, mixed: np.ndarray) -> np.ndarray:
        """Tip positions (..., 3) from x @ :attr:`mix` (..., 3N) (the steady state computes it
        without the tendon signals): positions and rotations only, no quaternions, and not the
        last module's rotation."""
        n = self.layout.n_modules
        position = rotation = None
        for m in range(n):
            wx, wy = mixed[..., m], mixed[..., n + m]
            s = self.free_length[m] - mixed[..., 2 * n + m]
            bend, p = _arc(wx, wy, s)
            position = p if position is None else position + (rotation @ p[..., None])[..., 0]
            if m < n - 1:
                r = _rotation(wx, wy, bend)
                rotation = r if rotation is None else rotation @ r
        return position  # type: ignore[return-value]  # a layout has >= 1 module: the loop set it


@lru_cache(maxsize=32)
def kinematics(arm: ArmLayout | ModuleGeometry) -> ArmKinematics:
    """The (cached) :class:`ArmKinematics` of a layout."""
    return ArmKinematics(arm)


def _check(x: np.ndarray, layout: ArmLayout) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.shape[-1] != layout.n_tendons:
        raise ValueError(f"{layout.describe()} has {layout.n_tendons} tendons, got shortenings of shape {x.shape}")
    return x


def tip_pose(x: np.ndarray, arm: ArmLayout | ModuleGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Tip position (..., 3) and orientation quaternion (..., 4) in ROS order (x, y, z, w) of the
    last module, for all tendon shortenings x (..., T·N). Module m's base is module m − 1's tip."""
    k = kinematics(arm)
    return k.tip_pose(_check(x, k.layout))


def tip_position(x: np.ndarray, arm: ArmLayout | ModuleGeometry) -> np.ndarray:
    """Tip position (..., 3) in metres for tendon shortenings x (..., T·N)."""
    k = kinematics(arm)
    return k.tip_position(_check(x, k.layout))


def backbone(x: np.ndarray, arm: ArmLayout | ModuleGeometry, points_per_module: int = 10) -> np.ndarray:
    """Points along the PCC backbone of the whole chain, in the base frame: (..., N·P + 1, 3).

    The base (the origin) first, then for each module m its P points at arc lengths s_m·k/P,
    k = 1..P (the last one is module m's tip, and module m + 1's base). The arc of partial length
    σ is the module's own formula with s → σ at the same curvature, so the chord between
    neighbours is ≈ s_m/P and the final point is :func:`tip_pose`'s position.
    """
    k = kinematics(arm)
    layout, x = k.layout, _check(x, k.layout)
    p = int(points_per_module)
    if p < 1:
        raise ValueError(f"points_per_module must be >= 1, got {points_per_module}")
    fractions = np.arange(1, p + 1) / p
    lead = x.shape[:-1]
    out = np.empty(lead + (len(layout.modules) * p + 1, 3))
    out[..., 0, :] = 0.0
    position = np.zeros(lead + (3,))
    rotation = np.broadcast_to(np.eye(3), lead + (3, 3))
    for m, (part, geometry) in enumerate(zip(k._slices, layout.modules)):
        u, v, s = _configuration(x[..., part], geometry, k.cos_b, k.sin_b)
        sigma = s[..., None] * fractions  # (..., P)
        bend = np.hypot(u, v)[..., None] * sigma
        lateral = sigma * sigma * one_minus_cos_over_sq(bend)
        local = np.stack([u[..., None] * lateral, v[..., None] * lateral, sigma * sinc(bend)], axis=-1)
        out[..., 1 + m * p : 1 + (m + 1) * p, :] = position[..., None, :] + local @ np.swapaxes(rotation, -1, -2)
        tip, r, _ = _module_tip(x[..., part], geometry, k.cos_b, k.sin_b)
        position = position + (rotation @ tip[..., None])[..., 0]
        rotation = rotation @ r
    return out
