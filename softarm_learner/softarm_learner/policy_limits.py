"""What a policy file may hold: its sizes, capped before it is read, and the range of its outputs,
checked once it is.

The sizes come from the largest policy this project drives: learner_node takes up to
:data:`MAX_MODULES` modules, and softarm-experiment trains :data:`REFERENCE_CENTERS` RBF centres per
state dimension. Finer grids fit as long as the weights fit the same bytes.

A file whose weights are finite but absurd (scaled by 1e300, of another unit) is refused by what
the policy would do: its actors' outputs on a grid of states spanning its own state box must stay
within :data:`OUTPUT_MARGIN` box widths of the action box, and its critic's within as many reward
ranges of the rewards it predicts.
"""

from __future__ import annotations

import numpy as np

from softarm_core.layout import ArmLayout

from .cacla import CACLA
from .header_npz import NpzLimits
from .reward import WORST_REWARD

MAX_MODULES = 100  # the most modules learner_node drives (its modules parameter's range)
REFERENCE_CENTERS = 5  # RBF centres per dimension of the policies softarm-experiment trains
SIZE_MARGIN = 2  # room above the largest policy for finer grids and other layouts of the same size
FLOAT_BYTES = 8  # float64, what a policy saves
# The largest array is the actor: (centres⁵ RBF features, actions) weights, 15 MB for the
# reference grid on MAX_MODULES (3125 x 599 float64); the critic is one column of the same length.
MAX_ARRAY_BYTES = SIZE_MARGIN * REFERENCE_CENTERS**5 * ArmLayout.uniform(MAX_MODULES).action_size * FLOAT_BYTES
# The JSON header grows with the modules (the layout and the action box: ~23 kB of text for
# MAX_MODULES at full float precision); the rest is a few numbers and the run's metadata, a handful
# of settings. numpy stores the text as UCS-4, 4 bytes a character, behind a .npy header of < 1 kB.
MAX_HEADER_CHARS = 64 * 1024
NPY_HEADER_BYTES = 1024
MAX_HEADER_BYTES = 4 * MAX_HEADER_CHARS + NPY_HEADER_BYTES
ZIP_OVERHEAD_BYTES = 64 * 1024  # local and central directory entries of a few members, generously
MAX_FILE_BYTES = 2 * MAX_ARRAY_BYTES + MAX_HEADER_BYTES + ZIP_OVERHEAD_BYTES  # actor, critic, header

POLICY_LIMITS = NpzLimits(file_bytes=MAX_FILE_BYTES, header_bytes=MAX_HEADER_BYTES, array_bytes=MAX_ARRAY_BYTES)

# A trained actor extrapolates a few box widths past the box at grid corners no target lies near
# (normalised steps of φ/‖φ‖² are large where φ is small); actions are clipped to the box, so an
# overshoot costs nothing there. Outputs beyond this many widths are not a trained policy.
OUTPUT_MARGIN = 20.0


def grid_outputs(agent: CACLA) -> np.ndarray:
    """The actors' (unit box) and the critic's outputs, (centres⁵, actions + 1), on the grid of
    states with as many evenly spaced points per dimension as RBF centres (around the circle for a
    phase): one point at each centre.

    The features are a tensor product of one normalised row per dimension, so the outputs on a
    product grid are the weights contracted with each dimension's rows at the grid points:
    n⁶·actions operations, where encoding every grid point would take n¹⁰."""
    enc = agent.encoder
    n, space = int(enc.centers), enc.space
    unit = np.stack([np.linspace(0.0, 1.0, n, endpoint=not p) for p in space.periodic], axis=1)  # (n, 5)
    states = np.asarray(space.low) + unit * np.asarray(space.width)
    rows = np.empty((5, n, n))  # rows[d, i, j]: feature row j of dimension d at grid point i
    for i, state in enumerate(states):  # point i in every dimension at once; one n⁵ vector at a time
        phi = enc.encode(state).reshape((n,) * 5)
        for d in range(5):
            rows[d, i] = phi.sum(axis=tuple(a for a in range(5) if a != d))  # each row sums to 1
    weights = np.column_stack([agent.actor_weights, agent.critic_weights])  # (n⁵, actions + 1)
    for d in range(5):  # one dimension at a time, in the C-order layout (no transposes)
        weights = np.einsum("ij,ajb->aib", rows[d], weights.reshape(n**d, n, -1))
    return weights.reshape(n**5, -1)


def output_problem(agent: CACLA) -> str:
    """Why the policy's outputs on its own state box are absurd ('' = they are not)."""
    with np.errstate(over="ignore", invalid="ignore"):  # weights near the float limit: reported below
        out = grid_outputs(agent)
    actors, critic = out[:, :-1], out[:, -1]
    low, high = -OUTPUT_MARGIN, 1.0 + OUTPUT_MARGIN
    bad = ~((actors >= low) & (actors <= high))  # NaN (inf - inf) counts as outside
    if bad.any():
        worst = float(np.max(np.abs(np.nan_to_num(actors, nan=np.inf))))
        return (
            f"its actors' outputs leave the action box by more than {OUTPUT_MARGIN:g} box widths at "
            f"{int(bad.any(axis=1).sum())} of {len(out)} grid states (|output| up to {worst:.3g} "
            f"in unit-box coordinates, where the box is [0, 1])"
        )
    span = -WORST_REWARD
    low, high = WORST_REWARD - OUTPUT_MARGIN * span, OUTPUT_MARGIN * span
    bad_v = ~((critic >= low) & (critic <= high))
    if bad_v.any():
        return (
            f"its critic's values leave the reward range [{WORST_REWARD:g}, 0] by more than {OUTPUT_MARGIN:g} "
            f"ranges at {int(bad_v.sum())} of {len(out)} grid states"
        )
    return ""
