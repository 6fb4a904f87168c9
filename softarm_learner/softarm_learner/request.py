"""A target request as both front ends of learner_node carry it (a SetTarget request, a
ReachTarget goal) and the batch experiment builds it: its mode, its validation against the
loaded learner, and what validation leaves of it (:class:`TargetRequest`).

Validation refuses (:class:`Refusal`, whose message goes into the response) what is not a target
of this arm: non-finite numbers, negative or absurd amplitudes, phases beyond a turn, an unknown
mode, a target outside what the learner knows; no learner loaded. A budget above the node's cap
is capped and says so (``TargetRequest.notes``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

import numpy as np

from softarm_core.features import wrap_angle
from softarm_core.phases import phase_refusal

from .learner import Learner


class Mode(StrEnum):
    """What a request does: one noiseless step of the policy, or learn on the arm. The values
    are what the messages' ``mode`` field says ('' reads as reproduce)."""

    REPRODUCE = "reproduce"
    LEARN = "learn"


MODES = tuple(m.value for m in Mode)

MAX_MODE_LENGTH = 32  # longer is garbage: refused, and echoed only this far
MAX_ITERATIONS_CAP = 1_000_000  # learner_node's default_max_iterations range
# A tip amplitude beyond this is a unit mistake (mm for m) or garbage, not a target: the
# simulated module is 0.25 m long, and no soft arm of this kind moves its tip by a metre.
ABSURD_AMPLITUDE_M = 1.0


class Refusal(ValueError):
    """The request is refused; the message says why (it goes into the response)."""


class RequestFields(Protocol):
    """What a SetTarget request or a ReachTarget goal carries (softarm_interfaces), duck-typed. A
    goal has no ``wait``: its result always comes at the end, as with wait = true."""

    amplitude_x: float
    amplitude_y: float
    amplitude_z: float
    phase_yx: float
    phase_zx: float
    mode: str
    max_iterations: int
    tolerance: float
    wait: bool


@dataclass(frozen=True)
class RequestDefaults:
    max_iterations: int = 50
    tolerance: float = 0.05
    known_tolerance: float = 0.1  # how far outside the policy's workspace box, in box widths
    max_iterations_cap: int = MAX_ITERATIONS_CAP  # a larger request budget is capped to this


@dataclass(frozen=True)
class TargetRequest:
    """A validated request: target features (phases wrapped to (−π, π]) and the budget."""

    target: np.ndarray
    mode: Mode  # (a string of one is read as it)
    max_iterations: int
    tolerance: float
    wait: bool
    notes: tuple[str, ...] = ()  # what validation changed (a capped budget), for the response

    def __post_init__(self) -> None:
        object.__setattr__(self, "mode", Mode(self.mode))

    def describe(self) -> str:
        ax, ay, az, pyx, pzx = self.target
        return (
            f"Ax={ax * 1e3:.2f} mm Ay={ay * 1e3:.2f} mm Az={az * 1e3:.2f} mm "
            f"φYX={math.degrees(pyx):.1f}° φZX={math.degrees(pzx):.1f}°"
        )


FIELD_NAMES = ("amplitude_x", "amplitude_y", "amplitude_z", "phase_yx", "phase_zx")


def validate_request(req: RequestFields, policy: Learner | None, defaults: RequestDefaults) -> TargetRequest:
    """Check a request against the loaded policy; raise :class:`Refusal` with the reason."""
    raw_mode = req.mode or ""
    if len(raw_mode) > MAX_MODE_LENGTH:
        raise Refusal(
            f"mode is {len(raw_mode)} characters long (at most {MAX_MODE_LENGTH}): {raw_mode[:MAX_MODE_LENGTH]!r}..."
        )
    mode = raw_mode.strip().lower() or Mode.REPRODUCE
    if mode not in MODES:
        raise Refusal(f"unknown mode {raw_mode!r}: use 'reproduce' (or '') or 'learn'")
    values = [float(getattr(req, name)) for name in FIELD_NAMES]
    bad = [f"{n}={v}" for n, v in zip(FIELD_NAMES, values, strict=True) if not math.isfinite(v)]
    if bad:
        raise Refusal(f"target must be finite numbers, got {', '.join(bad)}")
    negative = [f"{n}={v:g}" for n, v in zip(FIELD_NAMES[:3], values[:3], strict=True) if v < 0.0]
    if negative:
        raise Refusal(f"amplitudes must be >= 0 m, got {', '.join(negative)}")
    absurd = [f"{n}={v:g}" for n, v in zip(FIELD_NAMES[:3], values[:3], strict=True) if v > ABSURD_AMPLITUDE_M]
    if absurd:
        raise Refusal(
            f"amplitudes are absurd for this arm (> {ABSURD_AMPLITUDE_M:g} m; units are metres): {', '.join(absurd)}"
        )
    # One turn either way is a notation, wrapped to (−π, π] below; beyond is refused.
    reason = phase_refusal(zip(FIELD_NAMES[3:], values[3:], strict=True))
    if reason:
        raise Refusal(reason)
    tolerance = float(req.tolerance)
    if not math.isfinite(tolerance) or tolerance < 0.0:
        raise Refusal(f"tolerance must be a finite error >= 0 (0 = node default), got {req.tolerance}")
    if policy is None:
        raise Refusal("no policy loaded: set parameter policy_file and call learner/reload_policy")
    target = np.array(values)
    target[3:] = wrap_angle(target[3:])
    if not bool(policy.knows(target, tolerance=defaults.known_tolerance)):
        raise Refusal(
            f"target outside what the policy knows (its workspace box ± {defaults.known_tolerance:g} "
            f"of each range): {_describe_box(policy, target)}"
        )
    notes: tuple[str, ...] = ()
    if mode == Mode.REPRODUCE:
        budget = 1
    else:
        budget = int(req.max_iterations) if int(req.max_iterations) > 0 else defaults.max_iterations
        if budget > defaults.max_iterations_cap:
            notes = (f"max_iterations {budget} capped to the node's limit {defaults.max_iterations_cap}",)
            budget = defaults.max_iterations_cap
    wait = bool(getattr(req, "wait", True))
    return TargetRequest(target, Mode(mode), budget, tolerance if tolerance > 0.0 else defaults.tolerance, wait, notes)


def _describe_box(policy: Learner, target: np.ndarray) -> str:
    """Which components lie outside the policy's state box, with the box, for the refusal."""
    space = policy.states
    u = space.to_unit(target)
    parts = []
    for k, name in enumerate(FIELD_NAMES):
        if space.periodic[k] or 0.0 <= u[k] <= 1.0:
            continue
        lo, hi = space.low[k], space.low[k] + space.width[k]
        if k < 3:
            parts.append(f"{name}={target[k]:.4g} m not in [{lo:.4g}, {hi:.4g}] m")
        else:
            parts.append(
                f"{name}={math.degrees(target[k]):.1f}° not in [{math.degrees(lo):.1f}°, {math.degrees(hi):.1f}°]"
            )
    return "; ".join(parts) or "outside the box"
