"""Whether the tendons move as an action commands: the evidence that settled features describe
that action's motion, since a still arm looks settled too.

The window judged is the features' own: the CPG period ending at the features' stamp. It is
never an older window: if the newest joint_states sample is older than the features' stamp, the
motion of that window is not known yet and the features are judged again when joint_states catch
up (a loaded machine delivers them late; motion from before the CPG stopped must not vouch for
features after it). In that period every tendon's peak-to-peak must be 2·A within a relative
tolerance, and its last tenth must still show every tendon moving: a CPG that stops late in the
period leaves a full swing but a still tail. Earlier periods are not judged: a CPG that stopped
then left the last period still, and one that is slow to take the action (a restarted cpg_node
whose commands have not reached the arm yet) must not fail features of the motion it has now.
Pure functions, no ROS.
"""

from __future__ import annotations

from collections.abc import Reversible, Sequence
from enum import Enum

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


class Verdict(Enum):
    """What a motion problem means for the features judged."""

    OK = "ok"  # the tendons move as commanded: the features are this action's motion
    WAIT = "wait"  # joint_states have not reached their stamp: judge the same features again
    UNKNOWN = "unknown"  # samples dropped in their window: these cannot tell, judge the next ones
    FAILED = "failed"  # the tendons did not move as commanded


def measured_window(history: Reversible[Sample], stamp_ns: int, period_ns: int) -> tuple[int | None, list[Sample]]:
    """The newest sample's stamp (None: no samples) and, oldest first, the samples of the period
    ending at ``stamp_ns``. ``history`` is in stamp order; it is walked from the newest back, so the
    cost is the window's samples, not all."""
    newest: int | None = None
    window: list[Sample] = []
    for t, x in reversed(history):
        if newest is None:
            newest = t
        if t < stamp_ns - period_ns:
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
    period_ns: int,
    tolerance: float,
    joint_names: Sequence[str],
    topic: str,
) -> tuple[str, Verdict]:
    """Why the tendons' motion in ``window`` (:func:`measured_window`) is not that of tendon
    ``amplitudes`` ('' = it is), and what that means for these features."""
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
        ), Verdict.WAIT
    if not _covered(window, period_ns):
        span = window[-1][0] - window[0][0] if window else 0
        return (
            f"{STILL}: no {topic} covering the CPG period before the features ({len(window)} samples "
            f"over {span / 1e9:.2f} s of {period_ns / 1e9:g} s): the motion cannot be checked "
            f"(samples dropped? motion_check false skips it)"
        ), Verdict.UNKNOWN
    want = 2.0 * np.asarray(amplitudes, dtype=float)
    if problem := _amplitude_problem(window, want, period_ns, tolerance, joint_names):
        return problem, Verdict.FAILED
    tail_samples = [(t, x) for t, x in window if t >= stamp_ns - TAIL * period_ns]
    # Samples dropped there (a stalled executor): the covered period has to do. A shorter span
    # could hold a moving tendon's peak inside TAIL_MOTION.
    if not tail_samples or tail_samples[-1][0] - tail_samples[0][0] < MIN_COVERAGE * TAIL * period_ns:
        return "", Verdict.OK
    tail = np.array([x for _, x in tail_samples])
    ptp = tail.max(axis=0) - tail.min(axis=0)
    still = [j for j in range(len(want)) if want[j] > 0 and ptp[j] < TAIL_MOTION * want[j]]
    if still:
        names = ", ".join(joint_names[j] for j in still[:4])
        return (
            f"{STILL}: {names} not moving over the last {TAIL * period_ns / 1e9:.2f} s before the "
            f"features (the CPG stopped driving the arm)"
        ), Verdict.FAILED
    return "", Verdict.OK


def _covered(chunk: Sequence[Sample], period_ns: int) -> bool:
    return len(chunk) >= MIN_SAMPLES and chunk[-1][0] - chunk[0][0] >= MIN_COVERAGE * period_ns


def _amplitude_problem(
    chunk: Sequence[Sample],
    want: np.ndarray,
    period_ns: int,
    tolerance: float,
    joint_names: Sequence[str],
) -> str:
    x = np.array([x for _, x in chunk])
    ptp = x.max(axis=0) - x.min(axis=0)
    bad = [j for j in range(len(want)) if abs(ptp[j] - want[j]) > tolerance * want[j]]
    if not bad:
        return ""
    what = ", ".join(f"{joint_names[j]} {ptp[j] * 1e3:.2f} mm (2A = {want[j] * 1e3:.2f} mm)" for j in bad[:4])
    return (
        f"{STILL}: the tendons do not move with the commanded amplitude: peak-to-peak over the "
        f"{period_ns / 1e9:g} s before the features {what}, tolerance {tolerance:.0%} (arm still, CPG not "
        f"driving it, or another action running)"
    )
