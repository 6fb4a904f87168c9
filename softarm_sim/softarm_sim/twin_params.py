"""The physics twin's parameters: :class:`TwinParams` (every module the same, SI units) and the
YAML file they come from (``config/twin.yaml``, installed to share/softarm_sim/config). No ROS,
no mujoco.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

MOUNTINGS = ("standing", "hanging")


@dataclass(frozen=True)
class TwinParams:
    """Physical parameters of one module (every module of the arm gets the same), SI units.

    Stiffness and damping are those of the whole module (a tip moment per tip rotation for
    bending and torsion, a force per length change for the axial spring); each of the
    ``segments`` joints in series gets ``segments`` times that value.
    """

    segments: int = 12
    timestep_s: float = 0.001
    module_mass_kg: float = 0.10
    disc_mass_kg: float = 0.005
    tip_mass_kg: float = 0.01
    backbone_radius_m: float = 0.01
    bending_stiffness_nm_per_rad: float = 1.2
    torsion_stiffness_nm_per_rad: float = 0.8
    axial_stiffness_n_per_m: float = 1500.0
    bending_damping_nms_per_rad: float = 0.02
    torsion_damping_nms_per_rad: float = 0.01
    axial_damping_ns_per_m: float = 5.0
    tendon_stiffness_n_per_m: float = 20000.0
    tendon_damping_ns_per_m: float = 20.0
    tendon_max_force_n: float = 100.0
    tendon_friction_n: float = 0.0
    gravity_m_s2: float = 9.81
    mounting: str = "standing"

    # name -> (low, high) inclusive; what a physically sensible and numerically stable twin needs.
    RANGES = {
        "segments": (10, 100),
        "timestep_s": (1e-4, 2e-3),
        "module_mass_kg": (1e-3, 10.0),
        "disc_mass_kg": (0.0, 1.0),
        "tip_mass_kg": (0.0, 1.0),
        "backbone_radius_m": (1e-4, 0.1),
        "bending_stiffness_nm_per_rad": (1e-3, 1e3),
        "torsion_stiffness_nm_per_rad": (1e-3, 1e3),
        "axial_stiffness_n_per_m": (1.0, 1e6),
        "bending_damping_nms_per_rad": (0.0, 10.0),
        "torsion_damping_nms_per_rad": (0.0, 10.0),
        "axial_damping_ns_per_m": (0.0, 1e4),
        "tendon_stiffness_n_per_m": (10.0, 1e6),
        "tendon_damping_ns_per_m": (0.0, 1e4),
        "tendon_max_force_n": (1e-3, 1e4),
        "tendon_friction_n": (0.0, 100.0),
        "gravity_m_s2": (0.0, 100.0),
    }

    def __post_init__(self) -> None:
        for name, (lo, hi) in self.RANGES.items():
            value = getattr(self, name)
            if name == "segments":
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
                    raise ValueError(f"twin parameter segments must be an integer in [{lo}, {hi}], got {value!r}")
                continue
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float, np.number))
                or not math.isfinite(value)
                or not lo <= value <= hi
            ):
                raise ValueError(f"twin parameter {name} must be a number in [{lo:g}, {hi:g}], got {value!r}")
        if self.mounting not in MOUNTINGS:
            raise ValueError(f"twin parameter mounting must be one of {', '.join(MOUNTINGS)}, got {self.mounting!r}")

    @classmethod
    def from_dict(cls, values: Any, source: str = "twin parameters") -> TwinParams:
        """Every field required, no unknown keys: a twin file states all of its physics."""
        if not isinstance(values, dict):
            raise ValueError(f"{source}: expected a mapping of twin parameters, got {type(values).__name__}")
        names = [f.name for f in fields(cls)]
        missing = [n for n in names if n not in values]
        if missing:
            raise ValueError(f"{source}: missing twin parameter(s) {', '.join(missing)}")
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise ValueError(f"{source}: unknown twin parameter(s) {', '.join(map(str, unknown))}")
        try:
            return cls(**{n: values[n] for n in names})
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from None


def default_params_path() -> Path:
    """The installed share/softarm_sim/config/twin.yaml (prefix/lib/python3.x/site-packages/
    softarm_sim/twin_params.py -> prefix/share), else the source tree's config/twin.yaml."""
    here = Path(__file__)
    installed = here.parents[4] / "share" / "softarm_sim" / "config" / "twin.yaml" if len(here.parents) > 4 else None
    if installed is not None and installed.is_file():
        return installed
    return here.resolve().parent.parent / "config" / "twin.yaml"


def load_params(path: str | os.PathLike | None = None) -> TwinParams:
    """Read a twin YAML file (None: the installed default); ValueError naming what is wrong."""
    import yaml

    p = Path(path) if path else default_params_path()
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ValueError(f"cannot read twin parameters {p}: {e.strerror or e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ValueError(f"twin parameters {p} are not valid YAML: {e}") from None
    return TwinParams.from_dict(data, str(p))
