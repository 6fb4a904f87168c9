"""Rotations and rigid transforms, with quaternions in ROS order (x, y, z, w) everywhere.

Devices that order the scalar first (the trakSTAR) convert at their protocol edge with
:func:`from_wxyz` / :func:`to_wxyz`; nothing past that edge sees another order. Roll, pitch and
yaw are fixed-axis angles: R = Rz(yaw)·Ry(pitch)·Rx(roll).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

IDENTITY_QUATERNION = (0.0, 0.0, 0.0, 1.0)


def quat_multiply(a: np.ndarray | Sequence[float], b: np.ndarray | Sequence[float]) -> np.ndarray:
    """Hamilton product of (x, y, z, w) quaternions (..., 4): the rotation a, then b in a's frame."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_conjugate(q: np.ndarray | Sequence[float]) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def rotate(q: np.ndarray | Sequence[float], v: np.ndarray | Sequence[float]) -> np.ndarray:
    """v (3,) rotated by the unit quaternion q (x, y, z, w)."""
    pure = np.concatenate([np.asarray(v, dtype=float), [0.0]])
    return quat_multiply(quat_multiply(q, pure), quat_conjugate(q))[:3]


def from_wxyz(q: Sequence[float]) -> np.ndarray:
    """A scalar-first quaternion (w, x, y, z), as devices send it, in ROS order."""
    w, x, y, z = q
    return np.array([x, y, z, w], dtype=float)


def to_wxyz(q: Sequence[float]) -> np.ndarray:
    """A ROS-order quaternion as a scalar-first device expects it."""
    x, y, z, w = q
    return np.array([w, x, y, z], dtype=float)


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Fixed-axis roll (x), pitch (y), yaw (z) in radians → (x, y, z, w)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def rpy_matrix(rpy_deg: Sequence[float]) -> np.ndarray:
    """R = Rz(yaw)·Ry(pitch)·Rx(roll) of roll, pitch, yaw in degrees."""
    r, p, y = np.radians(np.asarray(rpy_deg, dtype=float))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_rpy(rotation: np.ndarray) -> tuple[float, float, float]:
    """The inverse of :func:`rpy_matrix` (pitch in [−90°, 90°]), degrees."""
    m = np.asarray(rotation, dtype=float)
    pitch = math.asin(max(-1.0, min(1.0, -m[2, 0])))
    if abs(m[2, 0]) < 1.0 - 1e-12:
        roll, yaw = math.atan2(m[2, 1], m[2, 2]), math.atan2(m[1, 0], m[0, 0])
    else:  # gimbal lock: only roll ∓ yaw is defined; put it all in yaw
        roll, yaw = 0.0, math.atan2(-m[0, 1], m[1, 1])
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


def matrix_quaternion(m: np.ndarray) -> np.ndarray:
    """Rotation matrix → unit quaternion (x, y, z, w), w >= 0."""
    m = np.asarray(m, dtype=float)
    w = math.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2.0
    x = math.copysign(math.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2.0, m[2, 1] - m[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2.0, m[0, 2] - m[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2.0, m[1, 0] - m[0, 1])
    q = np.array([x, y, z, w])
    unit: np.ndarray = q / np.linalg.norm(q)
    return unit


@dataclass(frozen=True)
class Transform:
    """p_parent = R p_child + t, R given as a quaternion (x, y, z, w)."""

    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[float, float, float, float] = IDENTITY_QUATERNION

    @classmethod
    def from_rpy_degrees(cls, translation: Sequence[float], rpy_deg: Sequence[float]) -> Transform:
        q = quat_from_rpy(*(math.radians(a) for a in rpy_deg))
        t = tuple(float(x) for x in translation)
        return cls((t[0], t[1], t[2]), (float(q[0]), float(q[1]), float(q[2]), float(q[3])))

    def apply(self, position: Sequence[float], quaternion: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """A pose in the child frame, (position, quaternion (x, y, z, w)), in the parent frame."""
        p = rotate(self.rotation, position) + np.asarray(self.translation)
        q = quat_multiply(self.rotation, quaternion)
        return p, q / np.linalg.norm(q)

    def inverse(self) -> Transform:
        qi = quat_conjugate(self.rotation)
        t = -rotate(qi, self.translation)
        return Transform(
            (float(t[0]), float(t[1]), float(t[2])), (float(qi[0]), float(qi[1]), float(qi[2]), float(qi[3]))
        )
