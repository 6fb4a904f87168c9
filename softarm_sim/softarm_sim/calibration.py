"""An arm that is not the nominal model: the calibration between the tendon command and the arm,
and where the tracker sees it from (docs/DESIGN.md §5). ROS-free, numpy only.

The chain, for each tendon j and tracker sample::

    x_cmd ──(actuator lag τ, Fidelity)──> x_motor ──(gain, offset)──> x_arm = g_j·x_motor + o_j
    x_arm ──(PCC chain of the layout's per-module L0, d, b)──> tip (p, q) in softarm_base
    (p, q) ──(tracker frame)──> p_tracker = R·p + t,  q_tracker = q_R ⊗ q

``joint_states`` reports x_motor (what a motor encoder measures); only the arm sees the gains and
offsets. R and t are the pose of ``softarm_base`` in the tracker's own frame, R given as roll,
pitch, yaw in degrees, R = Rz(yaw)·Ry(pitch)·Rx(roll) (the ROS fixed-axis convention).

:class:`SimModel` is what sim_node's parameters say about the arm (layout, calibration, lag);
it reads both the node's declared values and a parameter file such as the overlay that
``softarm-identify`` writes. The closed-form steady state of such an arm is
:class:`softarm_sim.plant.CalibratedExactPlant`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from softarm_core.frames import matrix_quaternion, quat_multiply, rpy_matrix
from softarm_core.layout import ArmLayout, ModuleGeometry

from .fidelity import KINEMATIC, Fidelity
from .pcc import tip_pose

# Plausibility bounds: a calibration outside them is a unit mistake or a failed fit, not an arm.
GAIN_RANGE = (0.05, 20.0)
MAX_OFFSET_M = 0.1
MAX_TRANSLATION_M = 100.0


def _floats(name: str, values: Any, n: int | None = None) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a list of numbers, got {values!r}") from exc
    if n is not None and len(out) != n:
        raise ValueError(f"{name} needs {n} values, got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be finite numbers, got {list(out)}")
    return out


@dataclass(frozen=True)
class ArmCalibration:
    """Per-tendon gain and offset (x_arm = gain·x_motor + offset, m) and the tracker frame
    (``tracker_translation`` m, ``tracker_rpy_deg``: softarm_base's pose in the tracker frame)."""

    gains: tuple[float, ...]
    offsets: tuple[float, ...]
    tracker_translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tracker_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        gains = _floats("tendon_gains", self.gains)
        offsets = _floats("tendon_offsets", self.offsets)
        if not gains or len(gains) != len(offsets):
            raise ValueError(
                f"tendon_gains and tendon_offsets need one value per tendon each, got {len(gains)} and {len(offsets)}"
            )
        lo, hi = GAIN_RANGE
        if not all(lo <= g <= hi for g in gains):
            raise ValueError(f"tendon_gains must lie in [{lo:g}, {hi:g}], got {list(gains)}")
        if not all(abs(o) <= MAX_OFFSET_M for o in offsets):
            raise ValueError(f"tendon_offsets must lie in ±{MAX_OFFSET_M:g} m, got {list(offsets)}")
        t = _floats("tracker_translation", self.tracker_translation, 3)
        if not all(abs(v) <= MAX_TRANSLATION_M for v in t):
            raise ValueError(f"tracker_translation must lie in ±{MAX_TRANSLATION_M:g} m, got {list(t)}")
        rpy = _floats("tracker_rpy_deg", self.tracker_rpy_deg, 3)
        if not all(abs(v) <= 360.0 for v in rpy):
            raise ValueError(f"tracker_rpy_deg must lie in ±360 deg (degrees, not radians?), got {list(rpy)}")
        for name, value in (
            ("gains", gains),
            ("offsets", offsets),
            ("tracker_translation", t),
            ("tracker_rpy_deg", rpy),
        ):
            object.__setattr__(self, name, value)

    @classmethod
    def identity(cls, n_tendons: int) -> ArmCalibration:
        return cls((1.0,) * int(n_tendons), (0.0,) * int(n_tendons))

    @property
    def n_tendons(self) -> int:
        return len(self.gains)

    @property
    def is_identity(self) -> bool:
        return self == ArmCalibration.identity(self.n_tendons)

    @property
    def moves_tracker(self) -> bool:
        return any(self.tracker_translation) or any(self.tracker_rpy_deg)

    @cached_property
    def rotation(self) -> np.ndarray:
        return rpy_matrix(self.tracker_rpy_deg)

    @cached_property
    def quaternion(self) -> np.ndarray:
        return matrix_quaternion(self.rotation)

    @cached_property
    def _gain_array(self) -> np.ndarray:
        return np.array(self.gains)

    @cached_property
    def _offset_array(self) -> np.ndarray:
        return np.array(self.offsets)

    def check_layout(self, layout: ArmLayout) -> None:
        if self.n_tendons != layout.n_tendons:
            raise ValueError(
                f"tendon_gains/tendon_offsets need {layout.n_tendons} values each for "
                f"{layout.describe()}, got {self.n_tendons}"
            )

    def apply(self, x_motor: np.ndarray) -> np.ndarray:
        """Tendon shortenings the arm sees, (..., n): gain·x + offset."""
        return np.asarray(x_motor, dtype=float) * self._gain_array + self._offset_array

    def to_tracker(self, position: np.ndarray, orientation: np.ndarray | None = None):
        """Positions (..., 3) in softarm_base → the tracker frame (and quaternions (..., 4) if given)."""
        p = np.asarray(position, dtype=float) @ self.rotation.T + np.array(self.tracker_translation)
        if orientation is None:
            return p
        return p, quat_multiply(self.quaternion, orientation)

    def tip_pose(self, x_motor: np.ndarray, layout: ArmLayout) -> tuple[np.ndarray, np.ndarray]:
        """The tracker's view of the tip for motor positions (..., n)."""
        position, orientation = tip_pose(self.apply(x_motor), layout)
        return self.to_tracker(position, orientation)


# ------------------------------------------------------------------ sim_node parameters

GEOMETRY_PARAMS = ("rest_length", "actuator_radius", "bias")
MODULE_PARAMS = {name: f"module_{name}" for name in GEOMETRY_PARAMS}  # per-module lists


@dataclass(frozen=True)
class SimModel:
    """What sim_node's parameters say about the arm: the layout with each module's geometry, the
    calibration, and the actuator lag (None: the fidelity preset's)."""

    layout: ArmLayout
    calibration: ArmCalibration
    actuator_lag_s: float | None = None

    def __post_init__(self) -> None:
        self.calibration.check_layout(self.layout)
        lag = self.actuator_lag_s
        if lag is not None and not (math.isfinite(lag) and 0.0 <= lag <= 10.0):
            raise ValueError(f"actuator_lag_s must lie in [0, 10] s, got {lag!r}")

    @classmethod
    def nominal(cls, layout: ArmLayout | None = None) -> SimModel:
        layout = layout or ArmLayout()
        return cls(layout, ArmCalibration.identity(layout.n_tendons))

    def fidelity(self, base: Fidelity = KINEMATIC) -> Fidelity:
        return base if self.actuator_lag_s is None else replace(base, actuator_lag_s=self.actuator_lag_s)

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> SimModel:
        """From sim_node parameter values ({name: value}; a missing or None value is unset).

        ``modules`` (default 1); per module ``module_rest_length`` etc. (N values) or else the
        scalar ``rest_length`` etc. for every module; ``tendon_gains``/``tendon_offsets`` (3N,
        default 1.0/0.0), ``tracker_translation`` (3, m), ``tracker_rpy_deg`` (3), ``actuator_lag_s``.
        Raises ValueError naming the parameter and the layout.
        """

        def get(name: str) -> Any:
            v = values.get(name)
            return None if v is None or (isinstance(v, (list, tuple)) and len(v) == 0 and name in LISTS) else v

        modules = get("modules")
        modules = 1 if modules is None else modules
        if isinstance(modules, bool) or not isinstance(modules, (int, np.integer)) or modules < 1:
            raise ValueError(f"parameter 'modules' must be an integer >= 1, got {modules!r}")
        n = int(modules) * 3
        shape = f"{modules} module{'s' if modules > 1 else ''} x 3 tendons"
        nominal = ModuleGeometry()
        per_module: dict[str, tuple[float, ...]] = {}
        for name in GEOMETRY_PARAMS:
            listed = get(MODULE_PARAMS[name])
            if listed is not None:
                per_module[name] = _param_list(MODULE_PARAMS[name], listed, int(modules), f"one per module of {shape}")
            else:
                scalar = get(name)
                value = getattr(nominal, name) if scalar is None else _param_float(name, scalar)
                per_module[name] = (value,) * int(modules)
        try:
            geometries = tuple(
                ModuleGeometry(*(per_module[g][m] for g in GEOMETRY_PARAMS)) for m in range(int(modules))
            )
        except ValueError as exc:
            raise ValueError(f"module geometry: {exc}") from exc
        layout = ArmLayout(geometries)
        gains = get("tendon_gains")
        offsets = get("tendon_offsets")
        what = f"one per tendon of {shape} (tendon_1..tendon_{n})"
        gains = (1.0,) * n if gains is None else _param_list("tendon_gains", gains, n, what)
        offsets = (0.0,) * n if offsets is None else _param_list("tendon_offsets", offsets, n, what)
        t = get("tracker_translation")
        rpy = get("tracker_rpy_deg")
        t = (0.0, 0.0, 0.0) if t is None else _param_list("tracker_translation", t, 3, "x, y, z in m")
        rpy = (0.0, 0.0, 0.0) if rpy is None else _param_list("tracker_rpy_deg", rpy, 3, "roll, pitch, yaw in deg")
        lag = get("actuator_lag_s")
        lag = None if lag is None else _param_float("actuator_lag_s", lag)
        try:
            calibration = ArmCalibration(gains, offsets, t, rpy)  # type: ignore[arg-type]  # _param_list checked n = 3
        except ValueError as exc:
            raise ValueError(f"{exc} ({layout.describe()})") from exc
        return cls(layout, calibration, lag)

    def to_parameters(self) -> dict[str, Any]:
        """sim_node parameters that reproduce this model (for a parameter-file overlay)."""
        c = self.calibration
        out: dict[str, Any] = {"modules": self.layout.n_modules}
        for name in GEOMETRY_PARAMS:
            out[MODULE_PARAMS[name]] = [float(getattr(g, name)) for g in self.layout.modules]
        out.update(
            tendon_gains=list(c.gains),
            tendon_offsets=list(c.offsets),
            tracker_translation=list(c.tracker_translation),
            tracker_rpy_deg=list(c.tracker_rpy_deg),
        )
        if self.actuator_lag_s is not None:
            out["actuator_lag_s"] = float(self.actuator_lag_s)
        return out


LISTS = {*MODULE_PARAMS.values(), "tendon_gains", "tendon_offsets", "tracker_translation", "tracker_rpy_deg"}


def _param_float(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"parameter '{name}' must be a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise ValueError(f"parameter '{name}' must be finite, got {value!r}")
    return float(value)


def _param_list(name: str, values: Any, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(values, (list, tuple, np.ndarray)):
        raise ValueError(f"parameter '{name}' must be a list of {n} numbers ({what}), got {values!r}")
    if len(values) != n:
        raise ValueError(f"parameter '{name}' needs {n} values ({what}), got {len(values)}")
    return tuple(_param_float(name, v) for v in values)


def read_parameter_file(path: str | Path, node: str = "sim_node") -> dict[str, Any]:
    """The ``ros__parameters`` a ROS 2 parameter file gives ``node`` (``/**``, ``node``, ``/…/node``
    sections, merged in file order). Raises ValueError with the path on anything else."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"cannot read {path}: {exc.strerror or exc}") from exc
    except yaml.YAMLError as exc:
        raise ValueError(f"{path} is not YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{path} is not a ROS 2 parameter file ('/**: ros__parameters: {{...}}')")
    out: dict[str, Any] = {}
    found = False
    for key, section in data.items():
        name = str(key).strip("/").split("/")[-1]
        if key not in ("/**", "**") and name != node:
            continue
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
            raise ValueError(f"{path}: section {key!r} has no 'ros__parameters' mapping")
        out.update(section["ros__parameters"])
        found = True
    if not found:
        raise ValueError(f"{path} has no '/**' or '{node}' section with ros__parameters")
    return out


def load_sim_model(path: str | Path) -> SimModel:
    """The arm a sim_node parameter file (e.g. softarm-identify's overlay) describes."""
    try:
        return SimModel.from_parameters(read_parameter_file(path))
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
