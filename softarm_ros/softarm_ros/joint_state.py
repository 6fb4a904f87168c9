"""sensor_msgs/JointState -> arrays in a fixed joint order (cpg/command for the sim and the motors)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from sensor_msgs.msg import JointState


def ordered(msg: JointState, names: Sequence[str], *, velocities: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """Positions (and velocities, when the message has one per position) in ``names`` order.

    A message with names may list extra joints and any order; every joint of ``names`` must be
    there, with one position per name. A message without names is accepted only when it has
    exactly ``len(names)`` positions, taken in ``names`` order. Raises ValueError saying why
    (names seen vs needed, counts, non-finite values). ``velocities=False``: a reader of
    positions only; velocities are neither returned nor checked.
    """
    n = len(msg.position)
    if msg.name:
        if n != len(msg.name):
            raise ValueError(f"{len(msg.name)} names {list(msg.name)} but {n} positions")
        index = {name: i for i, name in enumerate(msg.name)}
        missing = [j for j in names if j not in index]
        if missing:
            raise ValueError(f"names {list(msg.name)} lack {missing} (need {list(names)})")
        order = [index[j] for j in names]
    elif n == len(names):
        order = list(range(n))
    else:
        raise ValueError(f"no names and {n} positions (need {len(names)}: {list(names)})")
    x = np.array([msg.position[i] for i in order], dtype=float)
    v = np.array([msg.velocity[i] for i in order], dtype=float) if velocities and len(msg.velocity) == n else None
    if not np.all(np.isfinite(x)):
        raise ValueError(f"non-finite positions {x.tolist()}")
    if v is not None and not np.all(np.isfinite(v)):
        raise ValueError(f"non-finite velocities {v.tolist()}")
    return x, v
