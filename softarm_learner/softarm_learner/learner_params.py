"""learner_node's parameters: their declarations (``ros2 param describe`` shows each), and the
ROS-free settings a request and a trial take from their current values."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from softarm_ros.params import Param

from .cacla import Exploration
from .graph_plant import PlantSettings
from .learner import REFINERS, LearnSettings, Refine
from .policy_limits import MAX_MODULES
from .request import RequestDefaults

Get = Callable[[str], Any]  # a parameter's current value by name

PARAMS = [
    Param(
        "modules",
        1,
        "modules of the arm in series (three tendons each): a policy for another layout is refused",
        (1, MAX_MODULES),
        read_only=True,
    ),
    Param(
        "policy_dir",
        "",
        "the only directory policy files are read from and written to (symlinks and .. "
        "resolved; no directory below it is created); '' = the directories of policy_file and save_file as "
        "given at start-up",
        read_only=True,
    ),
    Param(
        "policy_file",
        "",
        "policy .npz loaded at start and by learner/reload_policy ('' = none, ~ expands); must lie in policy_dir",
    ),
    Param(
        "save_file",
        "",
        "where learner/save_policy and shutdown write the policy ('' = policy_file); must lie in policy_dir "
        "and be a new *.npz or a policy file (never another file: docs/security.md)",
    ),
    Param("save_on_shutdown", True, "save the policy on shutdown if a learn request updated it"),
    Param(
        "settle_time_s",
        0.0,
        "fixed dead time after cpg_node confirms an action before features count, node-clock s; 0 = from "
        "the CPG's own settling from the action it held (its alpha, coupling, frequency_hz) + arm_lag_s + "
        "one CPG period (2 s when the held action is not known to have settled)",
        (0.0, 600.0),
    ),
    Param(
        "arm_lag_s",
        0.17,
        "with settle_time_s 0: how long after a CPG command the tracker's stamps show its effect, s "
        "(sim_node's command_delay_s 0.1 + the realistic preset's 0.05 s actuator lag and 0.02 s latency; "
        "on the rig softarm-identify's delay + lag, plus the tracker's latency)",
        (0.0, 10.0),
    ),
    Param("settle_threshold", 0.8, "settledness the estimator must report for features to count", (0.0, 1.0)),
    Param(
        "iteration_timeout_s",
        30.0,
        "wall-clock safety: fail a request when one iteration gets no settled "
        "features (or no CPG subscriber, or no clock) within this, s",
        (0.1, 3600.0),
    ),
    Param("default_max_iterations", 50, "learn budget of a request with max_iterations = 0", (1, 1000000)),
    Param(
        "default_tolerance", 0.05, "learning stops below this error |R| when a request says tolerance = 0", (1e-6, 5.0)
    ),
    Param("learning_rate", 0.2, "CACLA rate of critic and actors (normalised step, see cacla.py)", (1e-6, 1.0)),
    Param(
        "known_tolerance",
        0.1,
        "targets may lie this far outside the policy's workspace box, in box widths",
        (0.0, 10.0),
    ),
    Param(
        "explore_h",
        0.1,
        "exploration σ(R) = h/(1+exp(c(R+b))): h, the largest σ (unit action box); "
        "smaller than the batch experiment's 0.2 because the node refines a trained policy",
        (1e-6, 1.0),
    ),
    Param("explore_b", 0.2, "exploration bias b: σ = h/2 at error b", (1e-6, 5.0)),
    Param("explore_c", 22.0, "exploration steepness c", (1e-3, 1000.0)),
    Param("hindsight", True, "also teach the actors the achieved features as a target (see cacla.py)"),
    Param(
        "refine",
        Refine.BROYDEN.value,
        f"how learn mode refines an action: {' | '.join(REFINERS)} (broyden, the default: Broyden/"
        "Levenberg-Marquardt steps in the action box from the policy's own Jacobian, no arm trials for it, "
        "the fewest trials to a target; cacla: CACLA's Gaussian exploration); every trial also teaches the policy",
    ),
    Param("seed", -1, "exploration random seed (-1 = from the OS)", (-1, 2**31 - 1), read_only=True),
    Param(
        "motion_check",
        True,
        "count features only if every tendon on joint_states moved with about the "
        "commanded amplitude over the CPG period before them (a still arm looks settled too)",
    ),
    Param(
        "motion_check_tolerance", 0.3, "allowed relative deviation of each tendon's peak-to-peak from 2·A", (0.01, 10.0)
    ),
    Param(
        "cpg_node",
        "cpg_node",
        "CPG node whose /parameter_events confirm that it applies a published action "
        "(relative to this node's namespace, or absolute)",
        read_only=True,
    ),
]


def refine_problem(value: object) -> str:
    """Why ``value`` cannot be the refine parameter ('' = it can)."""
    if value in REFINERS:
        return ""
    return f"refine must be one of {', '.join(REFINERS)}, got {str(value)[:32]!r}"


def request_settings(get: Get) -> tuple[RequestDefaults, LearnSettings]:
    """What a new request takes from the parameters: its defaults and how it learns."""
    defaults = RequestDefaults(
        int(get("default_max_iterations")), float(get("default_tolerance")), float(get("known_tolerance"))
    )
    settings = LearnSettings(
        rate=float(get("learning_rate")),
        exploration=Exploration(float(get("explore_h")), float(get("explore_b")), float(get("explore_c"))),
        hindsight=bool(get("hindsight")),
        refine=Refine(str(get("refine"))),
    )
    return defaults, settings


def plant_settings(get: Get) -> PlantSettings:
    """How a trial through the graph is judged."""
    return PlantSettings(
        settle_ns=int(float(get("settle_time_s")) * 1e9),
        threshold=float(get("settle_threshold")),
        timeout_s=float(get("iteration_timeout_s")),
        motion_check=bool(get("motion_check")),
        motion_tolerance=float(get("motion_check_tolerance")),
        arm_lag_ns=int(float(get("arm_lag_s")) * 1e9),
    )
