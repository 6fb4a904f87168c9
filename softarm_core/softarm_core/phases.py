"""The one rule for a phase handed to the arm, whichever way it comes in (a target request, a
``cpg/params`` action, cpg_node's degree parameters).

A phase is an angle: up to one turn either way is a notation (wrapped later); beyond that it is a
unit mistake (degrees for radians) or garbage, and 1e300 rad has no meaningful remainder.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

MAX_PHASE_RAD = 2.0 * math.pi
MAX_PHASE_DEG = 360.0  # the same bound for the human-facing degree parameters


def phase_refusal(phases: Iterable[tuple[str, float]]) -> str:
    """Why these named phases (radians) are refused; '' when every one is acceptable.

    NaN fails the comparison, so it is refused too.
    """
    bad = [f"{name}={value:g}" for name, value in phases if not abs(value) <= MAX_PHASE_RAD]
    if not bad:
        return ""
    return f"{', '.join(bad)}: phases must satisfy |φ| <= 2π (radians, not degrees)"
