"""Whether the tendons move as an action commands: the evidence that settled features describe
that action's motion, since a still arm looks settled too.

Every tendon's peak-to-peak on joint_states over one CPG period must be 2·A within a relative
tolerance. The period judged ends at the features' stamp, or at the newest joint_states sample
if that is older: a loaded machine delivers joint_states late, and any period that ends after
the dead time shows the motion the settled features describe. Pure functions, no ROS.
"""

from __future__ import annotations

from collections.abc import Reversible, Sequence

import numpy as np

Sample = tuple[int, np.ndarray]  # (stamp ns, tendon positions m)

MIN_SAMPLES = 5
# The samples must span this share of a period: a few dropped samples still show the swing.
MIN_COVERAGE = 0.8


def period_window(history: Reversible[Sample], stamp_ns: int, period_ns: int) -> tuple[int | None, list[Sample]]:
    """The newest sample's stamp (None: no samples) and, oldest first, the samples of the period
    that ends at ``stamp_ns``, or at the newest sample if that is older. ``history`` is in stamp
    order; it is walked from the newest back, so the cost is one period's samples, not all."""
    newest: int | None = None
    window: list[Sample] = []
    end = stamp_ns
    for t, x in reversed(history):
        if newest is None:
            newest = t
            end = min(stamp_ns, t)
        if t < end - period_ns:
            break
        if t <= end:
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
    """Why the tendons' motion in ``window`` is not that of tendon ``amplitudes`` ('' = it is), and
    whether to judge the same features again later (joint_states have not yet reached the end of
    the dead time, ``settled_ns``)."""
    if newest is None or newest < settled_ns:
        lag = "none received" if newest is None else f"newest {(stamp_ns - newest) / 1e9:.2f} s before the features"
        return (
            f"no {topic} after the dead time ({lag}): the motion cannot be checked (is sim_node or "
            f"motor_node running? motion_check false skips it)"
        ), True
    span = window[-1][0] - window[0][0] if window else 0
    if len(window) < MIN_SAMPLES or span < MIN_COVERAGE * period_ns:
        return (
            f"no {topic} covering a CPG period before the features ({len(window)} samples over "
            f"{span / 1e9:.2f} s of {period_ns / 1e9:g} s): the motion cannot be checked (samples "
            f"dropped? motion_check false skips it)"
        ), False
    x = np.array([x for _, x in window])
    ptp = x.max(axis=0) - x.min(axis=0)
    want = 2.0 * np.asarray(amplitudes, dtype=float)
    bad = [j for j in range(len(want)) if abs(ptp[j] - want[j]) > tolerance * want[j]]
    if not bad:
        return "", False
    what = ", ".join(f"{joint_names[j]} {ptp[j] * 1e3:.2f} mm (2A = {want[j] * 1e3:.2f} mm)" for j in bad[:4])
    return (
        f"the tendons do not move with the commanded amplitude: peak-to-peak over "
        f"{period_ns / 1e9:g} s {what}, tolerance {tolerance:.0%} (arm still, CPG not driving it, or "
        f"another action running)"
    ), False
