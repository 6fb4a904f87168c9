"""sim_node's loop without the graph, for one action change: what an arm's tracker reports after
the CPG switches from a settled action to another (the dead-time rule's test and benchmark)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from softarm_core.layout import ArmLayout
from softarm_core.plant import TrackerSample
from softarm_cpg.network import CPGNetwork

from .arm import SimulatedArm
from .fidelity import Fidelity


def samples_after_change(
    held: np.ndarray,
    action: np.ndarray,
    layout: ArmLayout,
    fidelity: Fidelity,
    seed: int,
    *,
    t_change: float = 4.0,
    dt: float = 0.01,
    command_delay_s: float = 0.1,
) -> Iterator[tuple[float, TrackerSample]]:
    """The CPG stepped every ``dt`` on ``held``, switched to ``action`` at ``t_change``; its
    commands ``command_delay_s`` late into a SimulatedArm of ``fidelity`` (rest before the first).
    Yields (sim time of the step, tracker sample) for every sample, without end."""
    cpg = CPGNetwork(action=held, n_oscillators=layout.n_tendons)
    arm = SimulatedArm(layout, fidelity, np.random.default_rng(seed))
    commands: list[tuple[float, np.ndarray]] = []
    t = 0.0
    while True:
        if abs(t - t_change) < 1e-9:
            cpg.set_action(action)
        x, _ = cpg.step(dt)
        t += dt
        commands.append((t, x))
        while len(commands) > 1 and commands[1][0] <= t - command_delay_s + 1e-9:
            commands.pop(0)
        due = commands[0][0] <= t - command_delay_s + 1e-9
        for sample in arm.advance(t, commands[0][1] if due else np.zeros(layout.n_tendons)):
            yield t, sample
