"""The experiment's configuration: the paper's protocol as defaults, checked on construction."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from softarm_core.layout import ArmLayout
from softarm_learner.cacla import Exploration
from softarm_learner.spaces import ActionSpace
from softarm_learner.workspace_fit import INIT_CHOICES
from softarm_sim.calibration import SimModel, load_sim_model
from softarm_sim.fidelity import PRESETS

FEATURE_SOURCES = ("exact", "lockin", "adaptive")
# The PCC presets, and the MuJoCo twin (softarm_sim.twin): no closed form, lock-in features only.
FIDELITIES = (*PRESETS, "twin")


@dataclass
class ExperimentConfig:
    seed: int = 0
    workspace_size: int = 3200
    test_fraction: float = 0.1
    epochs: int = 12
    first_iterations: int = 1000
    later_iterations: int = 50
    first_rate: float = 0.1
    later_rate: float = 0.01
    threshold: float = 0.02
    rbf_centers: int = 5
    rbf_width: float = 0.8
    explore_h: float = 0.2
    explore_b: float = 0.2
    explore_c: float = 22.0
    hindsight: bool = True
    features: str = "exact"
    fidelity: str = "kinematic"
    frequency_hz: float = 1.0
    modules: int = 1
    # None: the paper's ranges for every module (ActionSpace.for_layout).
    actions: ActionSpace | None = None
    # Start from this policy file instead of an untrained one (e.g. pretrained in simulation).
    init_policy: str | None = None
    # "workspace": fit the actors to the SD1 (action, features) pairs before CACLA starts.
    init: str = "none"
    # A sim_node parameter file (softarm-identify's overlay): train on that arm's geometry,
    # tendon gains/offsets, tracker rotation and lag instead of the nominal layout.
    sim_params: str | None = None

    def __post_init__(self) -> None:
        positive_ints = ("workspace_size", "epochs", "first_iterations", "later_iterations", "rbf_centers", "modules")
        for name in positive_ints:
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("first_rate", "later_rate", "threshold", "rbf_width", "frequency_hz"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not 0.0 < self.test_fraction < 1.0:
            raise ValueError(f"test_fraction must be in (0, 1), got {self.test_fraction!r}")
        if self.workspace_size * self.test_fraction < 1 or self.workspace_size * (1 - self.test_fraction) < 2:
            raise ValueError("workspace_size too small to split into training and test targets")
        if self.features not in FEATURE_SOURCES:
            raise ValueError(f"features must be one of {FEATURE_SOURCES}, got {self.features!r}")
        if self.init not in INIT_CHOICES:
            raise ValueError(f"init must be one of {INIT_CHOICES}, got {self.init!r}")
        if self.fidelity not in FIDELITIES:
            raise ValueError(f"fidelity must be one of {FIDELITIES}, got {self.fidelity!r}")
        if self.fidelity == "twin" and self.features != "lockin":
            raise ValueError(
                f"fidelity twin has no closed-form ('exact') features: use features lockin "
                f"(--features lockin), got {self.features!r}"
            )
        if self.fidelity == "twin" and self.sim_params is not None:
            raise ValueError("sim_params describes a PCC arm; it does not apply to fidelity twin")
        Exploration(self.explore_h, self.explore_b, self.explore_c)  # raises on bad h, b, c
        if self.sim_params is not None:
            sim_model(self)  # raises on a bad overlay or one of another number of modules
        if self.actions is None:
            self.actions = ActionSpace.for_layout(self.layout)
        elif not self.actions.fits(self.layout):
            raise ValueError(
                f"an action box of {self.actions.size} components does not fit "
                f"{self.layout.describe()} ({self.layout.action_size} components)"
            )

    @property
    def layout(self) -> ArmLayout:
        return ArmLayout.uniform(int(self.modules))

    @property
    def exploration(self) -> Exploration:
        return Exploration(self.explore_h, self.explore_b, self.explore_c)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["actions"] = {"low": list(self.actions.low), "high": list(self.actions.high)}
        return d


def sim_model(config: ExperimentConfig) -> SimModel:
    """The arm of ``config.sim_params`` (ValueError naming the file if it does not fit the config)."""
    model = load_sim_model(config.sim_params)
    if not model.layout.same_structure(config.layout):
        raise ValueError(
            f"{config.sim_params} describes {model.layout.describe()}, the experiment "
            f"{config.layout.describe()} (--modules)"
        )
    return model
