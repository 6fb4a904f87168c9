"""The arm as a parameter: how many modules, how many tendons each, and each module's geometry.

Everything that is sized by the arm — the CPG (one oscillator per tendon), the PCC chain, the
action vector and its box, joint names, the learner's actors, the nodes, the emulators — takes
its sizes from one :class:`ArmLayout` (docs/DESIGN.md §2).

Indexing: tendon (and oscillator) j = T·(m − 1) + i for module m = 1..N, tendon i = 1..T, named
``tendon_j``. The action is the T·N amplitudes A1..A_TN (m) followed by the T·N − 1 phase offsets
ψ_j of oscillator j relative to oscillator 1 (rad), labels ``phi21, phi31, …``.

The package holding this is the root of the core (no ROS, numpy only): the CPG needs the
oscillator count, the simulator the geometry, the learner the action size.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

DEFAULT_TENDONS = 3


@dataclass(frozen=True)
class ModuleGeometry:
    """One module: rest length L0, actuator distance d from the backbone, bias shortening b (m)."""

    rest_length: float = 0.25
    actuator_radius: float = 0.05
    bias: float = 0.01

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rest_length) and self.rest_length > 0):
            raise ValueError(f"rest_length must be > 0 m, got {self.rest_length!r}")
        if not (np.isfinite(self.actuator_radius) and self.actuator_radius > 0):
            raise ValueError(f"actuator_radius must be > 0 m, got {self.actuator_radius!r}")
        if not (np.isfinite(self.bias) and 0 <= self.bias < self.rest_length):
            raise ValueError(f"bias must be in [0, rest_length), got {self.bias!r}")


@dataclass(frozen=True)
class ArmLayout:
    """N modules in series; module m's base frame is module m − 1's tip frame."""

    modules: tuple[ModuleGeometry, ...] = (ModuleGeometry(),)
    tendons_per_module: int = DEFAULT_TENDONS

    def __post_init__(self) -> None:
        modules = tuple(self.modules)
        object.__setattr__(self, "modules", modules)
        if not modules or not all(isinstance(g, ModuleGeometry) for g in modules):
            raise ValueError(f"an arm needs at least one module (ModuleGeometry), got {self.modules!r}")
        t = self.tendons_per_module
        if isinstance(t, bool) or not isinstance(t, (int, np.integer)) or t < 3:
            # Fewer than three tendons cannot bend a module in every direction.
            raise ValueError(f"tendons_per_module must be an integer >= 3, got {t!r}")

    @classmethod
    def uniform(
        cls, n_modules: int, geometry: ModuleGeometry | None = None, tendons_per_module: int = DEFAULT_TENDONS
    ) -> ArmLayout:
        """``n_modules`` identical modules (the ``modules`` parameter of every node)."""
        if isinstance(n_modules, bool) or not isinstance(n_modules, (int, np.integer)) or n_modules < 1:
            raise ValueError(f"modules must be an integer >= 1, got {n_modules!r}")
        return cls((geometry or ModuleGeometry(),) * int(n_modules), tendons_per_module)

    @classmethod
    def for_action_size(cls, size: int, geometry: ModuleGeometry | None = None) -> ArmLayout:
        """The uniform arm of three-tendon modules whose action has ``size`` components (6N − 1)."""
        tendons, rest = divmod(int(size) + 1, 2)
        if rest or tendons % DEFAULT_TENDONS or tendons == 0:
            raise ValueError(f"no arm of {DEFAULT_TENDONS}-tendon modules has an action of {size} components")
        return cls.uniform(tendons // DEFAULT_TENDONS, geometry)

    # --- sizes and names ------------------------------------------------------------------
    @property
    def n_modules(self) -> int:
        return len(self.modules)

    @property
    def n_tendons(self) -> int:
        """Tendons = oscillators = motors."""
        return self.n_modules * int(self.tendons_per_module)

    @property
    def action_size(self) -> int:
        """T·N amplitudes + T·N − 1 phase offsets."""
        return 2 * self.n_tendons - 1

    @property
    def actuator_angles(self) -> np.ndarray:
        """βi of one module's tendons around its backbone, rad (tendon 1 on +x)."""
        t = int(self.tendons_per_module)
        return 2.0 * np.pi * np.arange(t) / t

    @property
    def joint_names(self) -> list[str]:
        return [f"tendon_{j}" for j in range(1, self.n_tendons + 1)]

    @property
    def action_names(self) -> list[str]:
        n = self.n_tendons
        return [f"A{j}" for j in range(1, n + 1)] + [f"phi{j}1" for j in range(2, n + 1)]

    @property
    def action_label(self) -> str:
        """The dim label of cpg/params: ``A1,A2,A3,phi21,phi31`` for one module."""
        return ",".join(self.action_names)

    def nominal_phases(self) -> np.ndarray:
        """ψj of the symmetric gait: tendon i of every module at (i − 1)·360°/T, rad, (T·N − 1,)."""
        t = int(self.tendons_per_module)
        return 2.0 * np.pi * (np.arange(1, self.n_tendons) % t) / t

    def module_of(self, tendon_index: int) -> int:
        """0-based module of a 0-based tendon index."""
        return tendon_index // int(self.tendons_per_module)

    # --- actions ---------------------------------------------------------------------------
    def check_action(self, actions: Any) -> np.ndarray:
        """Actions as a float array (..., 2·T·N − 1); refuse wrong length, NaN/inf, negative amplitudes."""
        a = np.asarray(actions, dtype=float)
        if a.shape[-1:] != (self.action_size,):
            raise ValueError(
                f"an action for {self.describe()} has {self.action_size} components "
                f"({self.action_label}), got shape {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError("CPG action contains NaN or inf")
        if np.any(a[..., : self.n_tendons] < 0.0):
            raise ValueError(f"CPG amplitudes A1..A{self.n_tendons} must be >= 0 (tendon shortening, metres)")
        return a

    # --- description and files -------------------------------------------------------------
    def describe(self) -> str:
        """One line for logs and refusals, e.g. ``2 modules x 3 tendons (L0 0.25 m, d 0.05 m, b 0.01 m)``."""
        geoms = sorted({(g.rest_length, g.actuator_radius, g.bias) for g in self.modules})
        if len(geoms) == 1:
            l0, d, b = geoms[0]
            geom = f"L0 {l0:g} m, d {d:g} m, b {b:g} m"
        else:
            geom = "; ".join(f"L0 {g.rest_length:g} d {g.actuator_radius:g} b {g.bias:g}" for g in self.modules)
        plural = "module" if self.n_modules == 1 else "modules"
        return f"{self.n_modules} {plural} x {self.tendons_per_module} tendons ({geom})"

    def to_dict(self) -> dict[str, Any]:
        return {"modules": [asdict(g) for g in self.modules], "tendons_per_module": int(self.tendons_per_module)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ArmLayout:
        try:
            modules = tuple(ModuleGeometry(**{k: float(v) for k, v in g.items()}) for g in d["modules"])
            return cls(modules, int(d.get("tendons_per_module", DEFAULT_TENDONS)))
        except (KeyError, TypeError, AttributeError) as exc:
            raise ValueError(f"not an arm layout: {d!r} ({exc})") from exc

    def same_structure(self, other: ArmLayout) -> bool:
        """Same modules and tendons (what a policy's action depends on); geometry may differ."""
        return self.n_modules == other.n_modules and self.tendons_per_module == other.tendons_per_module


SINGLE_MODULE = ArmLayout()


def phase_range_deg(layout: ArmLayout, tendon_index: int, halfwidth_deg: float) -> tuple[float, float]:
    """Nominal ψ of a 0-based oscillator index (> 0) ± halfwidth, degrees."""
    nominal = math.degrees(float(layout.nominal_phases()[tendon_index - 1]))
    return nominal - halfwidth_deg, nominal + halfwidth_deg


def as_layout(arm: ArmLayout | ModuleGeometry) -> ArmLayout:
    """A single ModuleGeometry stands for the one-module arm."""
    return arm if isinstance(arm, ArmLayout) else ArmLayout((arm,))
