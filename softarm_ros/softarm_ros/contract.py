"""The graph's names as every node and client uses them (docs/DESIGN.md §10).

cpg_node holds the action in force as parameters; learner_node confirms an applied action
through ``/parameter_events`` by these same names, so they live here rather than in either node.
"""

from __future__ import annotations

from softarm_core.layout import ArmLayout


def amplitude_params(layout: ArmLayout) -> list[str]:
    """``amplitude_j``: the amplitude of tendon j = 1..3N, m."""
    return [f"amplitude_{j}" for j in range(1, layout.n_tendons + 1)]


def phase_params(layout: ArmLayout) -> list[str]:
    """``phase_j1_deg``: oscillator j relative to oscillator 1 (j = 2..3N), degrees."""
    return [f"phase_{j}1_deg" for j in range(2, layout.n_tendons + 1)]


def action_params(layout: ArmLayout) -> list[str]:
    """cpg_node's parameters that hold the action in force, in action order."""
    return amplitude_params(layout) + phase_params(layout)
