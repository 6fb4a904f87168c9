"""Whether the tendons move as an action commands: the evidence that settled features describe
that action's motion, since a still arm looks settled too.

The window judged is the features' own: from the end of the dead time (or one CPG period before
the features' stamp, if that is earlier) to the features' stamp. It is never an older window: if
the newest joint_states sample is older than the features' stamp, the motion of that window is
not known yet and the features are judged again when joint_states catch up (a loaded machine
delivers them late; motion from before the CPG stopped must not vouch for features after it).
Each CPG period of the window, counted back from the stamp, must show every tendon's
peak-to-peak at 2·A within a relative tolerance, and its last tenth must still show every tendon
moving: a CPG that stops late in a period leaves a full swing in that period but a still tail.
Pure functions, no ROS.
"""

from __future__ import annotations

from collections.abc import Reversible, Sequence

import numpy as np

Sample = tuple[int, np.ndarray]  # (stamp ns, tendon positions m)

MIN_SAMPLES = 5
# The samples must span this share of a period: a few dropped samples still show the swing.
MIN_COVERAGE = 0.8
# The tail that must still move, as a share of a period, and how much: over a tenth of a period a
# sine moves at least 1 - cos(0.1π) ≈ 4.9 % of A (at its peak), so 1 % of 2·A is a still tendon.
TAIL = 0.1
TAIL_MOTION = 0.01

# What failed, the first word of a failure message: the learner's answer says which.
STILL = "still"


def measured_window(
    history: Reversible[Sample], stamp_ns: int, settled_ns: int, period_ns: int
) -> tuple[int | None, list[Sample]]:
    """The newest sample's stamp (None: no samples) and, oldest first, the samples from
    ``min(settled_ns, stamp_ns - period_ns)`` to ``stamp_ns``. ``history`` is in stamp order; it is
    walked from the newest back, so the cost is the window's samples, not all."""
    newest: int | None = None
    start = min(settled_ns, stamp_ns - period_ns)
    window: list[Sample] = []
    for t, x in reversed(history):
        if newest is None:
            newest = t
        if t < start:
            break
        if t <= stamp_ns:
            window.append((t, x))
    window.reverse()
    return newest, window


def motion_problem(
    window: Sequence[Sample],
    newest: int | None,
    amplitudes: np.ndarray,
    *,
    stamp_ns: int,
    settled_ns: int,
    period_ns: int,
    tolerance: float,
    joint_names: Sequence[str],
    topic: str,
) -> tuple[str, bool]:
    """Why the tendons' motion in ``window`` (:func:`measured_window`) is not that of tendon
    ``amplitudes`` ('' = it is), and whether to judge the same features again later (joint_states
    have not yet reached the features' stamp)."""
    if newest is None or newest < stamp_ns:
        lag = (
            "none received"
            if newest is None
            else f"newest {newest / 1e9:.2f} s, {(stamp_ns - newest) / 1e9:.2f} s before the features' "
            f"{stamp_ns / 1e9:.2f} s"
        )
        return (
            f"{STILL}: {topic} stale ({lag}): the motion of the features' window cannot be checked "
            f"(is sim_node or motor_node running? motion_check false skips it)"
        ), True
    want = 2.0 * np.asarray(amplitudes, dtype=float)
    start, end = min(settled_ns, stamp_ns - period_ns), stamp_ns
    while True:  # each period back from the stamp; the oldest one may overlap the next
        chunk = [(t, x) for t, x in window if max(end - period_ns, start) <= t <= end]
        # The period ending at the features' stamp must be covered; an earlier one with samples
        # dropped (a stalled executor) is skipped: a dead CPG cannot move the arm again later.
        if end == stamp_ns or _covered(chunk, period_ns):
            if problem := _period_problem(chunk, want, stamp_ns - end, period_ns, tolerance, joint_names, topic):
                return problem, False
        if end - period_ns <= start:
            break
        end = max(end - period_ns, start + period_ns)
    tail = np.array([x for t, x in window if t >= stamp_ns - TAIL * period_ns])
    ptp = tail.max(axis=0) - tail.min(axis=0) if len(tail) else np.zeros_like(want)
    still = [j for j in range(len(want)) if want[j] > 0 and ptp[j] < TAIL_MOTION * want[j]]
    if still:
        names = ", ".join(joint_names[j] for j in still[:4])
        return (
            f"{STILL}: {names} not moving over the last {TAIL * period_ns / 1e9:.2f} s before the "
            f"features (the CPG stopped driving the arm)"
        ), False
    return "", False


def _covered(chunk: Sequence[Sample], period_ns: int) -> bool:
    return len(chunk) >= MIN_SAMPLES and chunk[-1][0] - chunk[0][0] >= MIN_COVERAGE * period_ns


def _period_problem(
    chunk: Sequence[Sample],
    want: np.ndarray,
    before_ns: int,
    period_ns: int,
    tolerance: float,
    joint_names: Sequence[str],
    topic: str,
) -> str:
    span = chunk[-1][0] - chunk[0][0] if chunk else 0
    where = "before the features" if before_ns == 0 else f"{before_ns / 1e9:.2f} s before the features"
    if not _covered(chunk, period_ns):
        return (
            f"{STILL}: no {topic} covering the CPG period {where} ({len(chunk)} samples over "
            f"{span / 1e9:.2f} s of {period_ns / 1e9:g} s): the motion cannot be checked (samples "
            f"dropped? motion_check false skips it)"
        )
    x = np.array([x for _, x in chunk])
    ptp = x.max(axis=0) - x.min(axis=0)
    bad = [j for j in range(len(want)) if abs(ptp[j] - want[j]) > tolerance * want[j]]
    if not bad:
        return ""
    what = ", ".join(f"{joint_names[j]} {ptp[j] * 1e3:.2f} mm (2A = {want[j] * 1e3:.2f} mm)" for j in bad[:4])
    return (
        f"{STILL}: the tendons do not move with the commanded amplitude: peak-to-peak over the "
        f"{period_ns / 1e9:g} s {where} {what}, tolerance {tolerance:.0%} (arm still, CPG not "
        f"driving it, or another action running)"
    )
