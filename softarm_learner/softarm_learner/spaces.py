"""The learner's boxes: the action box of the CPG and the state (feature) box of the workspace.

Both map to unit boxes that the RBF encoder and the actors work in: [0, 1]^(2n − 1) for the
action of an arm with n tendons (sized by its :class:`ArmLayout`), [0, 1]^5 for the tip
features. Phase dimensions are angles: their ranges may straddle ±π, and a range that covers
most of the circle is treated as periodic.

With K harmonics (softarm_core.cpg_action) the drawing box (:meth:`ActionSpace.for_drawing`) is
[0, 1]^(2nK − 1): fundamental amplitudes [0, 0.02] m, every phase on the whole circle, per harmonic
k >= 2 amplitudes in [0, (max − 2·A1max)/(2(K − 1))], so 2·Σ_k Ak,i ≤ the tendon's
``MAX_TENDON_M`` at every corner: tendons only pull and never pass their range.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from softarm_core.cpg_action import ActionLayout, harmonic_box_high
from softarm_core.features import N_FEATURES, wrap_angle_one
from softarm_core.features import wrap_angle as wrap_pi
from softarm_core.layout import SINGLE_MODULE, ArmLayout
from softarm_cpg.network import oscillator_count

TWO_PI = 2.0 * np.pi
# The paper's simulation ranges (§IV-A, docs/DESIGN.md §8), for every module: amplitudes, and the phases of
# a module's tendons 2 and 3 relative to oscillator 1; later modules' tendon 1 (the inter-module
# offset) within INTER_MODULE_DEG of oscillator 1 (docs/DESIGN.md §3).
AMPLITUDE_M = (0.005, 0.02)
PHASE_21_DEG = (100.0, 140.0)
PHASE_31_DEG = (220.0, 260.0)
INTER_MODULE_DEG = (-20.0, 20.0)
MAX_TENDON_M = 0.06  # sim_node's max_tendon: the command's range is [0, MAX_TENDON_M]


def _check_finite(name: str, values: np.ndarray | tuple[float, ...], size: int | None = None) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1 or (size is not None and arr.shape != (size,)) or not np.all(np.isfinite(arr)):
        what = f"{size} finite numbers" if size is not None else "a vector of finite numbers"
        raise ValueError(f"{name} must be {what}, got {values!r}")
    return arr


@dataclass(frozen=True)
class ActionSpace:
    """CPG action box: n amplitudes (m or motor units) then n − 1 phases relative to oscillator 1
    (rad); with ``harmonics`` K > 1, then per harmonic k >= 2 n amplitudes and n phases χk,i."""

    low: tuple[float, ...]
    high: tuple[float, ...]
    harmonics: int = 1

    def __post_init__(self) -> None:
        lo = _check_finite("action low", self.low)
        hi = _check_finite("action high", self.high, lo.size)
        if self.harmonics != 1:
            k = int(self.harmonics)
            n, rest = divmod(lo.size + 1, 2 * k) if k >= 1 else (0, 1)
            if rest or n < 1:
                raise ValueError(f"action box: a {k}-harmonic CPG action has 2nK - 1 components, got {lo.size}")
            amplitudes = ActionLayout(n, k).amplitude_mask
        else:
            try:
                n = oscillator_count(lo.size)
            except ValueError as exc:
                raise ValueError(f"action box: {exc}") from exc
            amplitudes = np.arange(lo.size) < n
        if np.any(hi <= lo):
            raise ValueError(f"action ranges must be non-empty (low < high), got low={lo}, high={hi}")
        if np.any(lo[amplitudes] < 0.0):
            raise ValueError(f"action amplitudes must be >= 0, got low={lo[amplitudes]}")

    @property
    def size(self) -> int:
        return len(self.low)

    @property
    def n_tendons(self) -> int:
        if self.harmonics != 1:
            return (self.size + 1) // (2 * self.harmonics)
        return oscillator_count(self.size)

    @property
    def layout(self) -> ActionLayout:
        """Where each component sits (K harmonics of n oscillators)."""
        return ActionLayout(self.n_tendons, self.harmonics)

    @classmethod
    def for_layout(
        cls,
        layout: ArmLayout = SINGLE_MODULE,
        amplitude: tuple[float, float] = AMPLITUDE_M,
        tendon_phases_deg: tuple[tuple[float, float], ...] | None = None,
        inter_module_deg: tuple[float, float] = INTER_MODULE_DEG,
    ) -> ActionSpace:
        """The same ranges for every module: ``tendon_phases_deg`` for its tendons 2..T relative to
        oscillator 1 (default: the paper's for three tendons, else nominal ± 20°), and
        ``inter_module_deg`` for the tendon 1 of modules 2..N."""
        t = int(layout.tendons_per_module)
        if tendon_phases_deg is None:
            tendon_phases_deg = (
                (PHASE_21_DEG, PHASE_31_DEG)
                if t == 3
                else tuple((360.0 * i / t - 20.0, 360.0 * i / t + 20.0) for i in range(1, t))
            )
        if len(tendon_phases_deg) != t - 1:
            raise ValueError(f"need {t - 1} phase ranges (tendons 2..{t}), got {len(tendon_phases_deg)}")
        per_module = [tuple(inter_module_deg), *map(tuple, tendon_phases_deg)]
        phases = [per_module[j % t] for j in range(1, layout.n_tendons)]
        lo = [amplitude[0]] * layout.n_tendons + [np.deg2rad(r[0]) for r in phases]
        hi = [amplitude[1]] * layout.n_tendons + [np.deg2rad(r[1]) for r in phases]
        return cls(tuple(float(v) for v in lo), tuple(float(v) for v in hi))

    @classmethod
    def for_drawing(
        cls,
        layout: ArmLayout = SINGLE_MODULE,
        harmonics: int = 1,
        amplitude: tuple[float, float] = (0.0, AMPLITUDE_M[1]),
        max_tendon: float = MAX_TENDON_M,
    ) -> ActionSpace:
        """The box a drawing is solved in: fundamental amplitudes in ``amplitude``, every phase (ψj
        and χk,i) on the whole circle [−π, π], per harmonic k >= 2 amplitudes in
        [0, :func:`~softarm_core.cpg_action.harmonic_box_high`]. Wider than the paper's box, whose
        ψ2, ψ3 (120° apart ± 20°) always turn the tip round: no line or figure-eight there."""
        k = ActionLayout.for_arm(layout, harmonics).harmonics
        n = layout.n_tendons
        lo = [float(amplitude[0])] * n + [-np.pi] * (n - 1)
        hi = [float(amplitude[1])] * n + [np.pi] * (n - 1)
        if k > 1:
            top = harmonic_box_high(float(amplitude[1]), k, max_tendon)
            lo += ([0.0] * n + [-np.pi] * n) * (k - 1)
            hi += ([top] * n + [np.pi] * n) * (k - 1)
        return cls(tuple(lo), tuple(hi), k)

    @property
    def periodic(self) -> np.ndarray:
        """True where a component is a phase whose range is the whole circle (wrap, never clip)."""
        span = np.asarray(self.high) - np.asarray(self.low)
        return ~self.layout.amplitude_mask & (span >= TWO_PI - 1e-9)

    def fits(self, layout: ArmLayout) -> bool:
        if self.harmonics != 1:
            return self.size == ActionLayout.for_arm(layout, self.harmonics).size
        return self.size == layout.action_size

    @cached_property
    def _box(self) -> tuple[np.ndarray, np.ndarray]:
        """low and high − low as arrays, computed once (from_unit runs every trial)."""
        lo = np.asarray(self.low)
        return lo, np.asarray(self.high) - lo

    def to_unit(self, action: np.ndarray) -> np.ndarray:
        lo, span = self._box
        return (np.asarray(action, dtype=float) - lo) / span

    def from_unit(self, unit: np.ndarray) -> np.ndarray:
        lo, span = self._box
        u = np.maximum(unit, 0.0)  # np.clip's values, without its per-call overhead
        np.minimum(u, 1.0, out=u)
        u *= span
        u += lo
        return u

    def from_unit_one(self, unit: list[float]) -> np.ndarray:
        """:meth:`from_unit` of one unit action in [0, 1] given as floats: the same numbers."""
        dims = self._box_floats  # the clip as a conditional: ~4x cheaper than min(max()) on a float
        return np.array([lo + (0.0 if u < 0.0 else 1.0 if u > 1.0 else u) * span for u, (lo, span) in zip(unit, dims)])

    @cached_property
    def _box_floats(self) -> tuple[tuple[float, float], ...]:
        lo, span = self._box
        return tuple(zip(lo.tolist(), span.tolist()))

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self.from_unit(rng.random((n, self.size)))


# Simulation ranges of the paper (§IV-A) and docs/DESIGN.md §8 for the one-module arm.
SIMULATION_ACTIONS = ActionSpace.for_layout(SINGLE_MODULE)


@dataclass(frozen=True)
class StateSpace:
    """Feature box: for amplitudes [low, high]; for phases a start angle and a width (rad).

    A phase dimension is periodic when its width is 2π. Non-periodic phases are measured as a
    wrapped offset from the range's centre, so a range crossing ±π needs no special case.
    """

    low: tuple[float, ...]
    width: tuple[float, ...]

    def __post_init__(self) -> None:
        _check_finite("state low", self.low, N_FEATURES)
        w = _check_finite("state width", self.width, N_FEATURES)
        if np.any(w <= 0.0) or np.any(w[3:] > TWO_PI + 1e-9):
            raise ValueError(f"state widths must be > 0 (phases at most 2π), got {w}")

    @property
    def periodic(self) -> np.ndarray:
        return self._periodic.copy()

    @cached_property
    def _periodic(self) -> np.ndarray:
        return np.array([False, False, False, *(w >= TWO_PI - 1e-9 for w in self.width[3:])])

    @cached_property
    def _unit_constants(self) -> tuple:
        """Per dimension (low, width, periodic, centre) as floats, and low/width as arrays."""
        dims = tuple((lo, w, bool(p), lo + 0.5 * w) for lo, w, p in zip(self.low, self.width, self._periodic))
        return dims, np.asarray(self.low), np.asarray(self.width)

    @classmethod
    def from_features(
        cls, features: np.ndarray, margin: float = 0.02, periodic_gap: float = np.deg2rad(45.0)
    ) -> StateSpace:
        """Smallest box holding a workspace dataset (N, 5), widened by ``margin`` of each range.

        A phase whose largest empty arc is below ``periodic_gap`` is treated as periodic.
        """
        f = np.asarray(features, dtype=float)
        if f.ndim != 2 or f.shape[1] != 5 or len(f) < 2 or not np.all(np.isfinite(f)):
            raise ValueError(f"workspace features must be a finite (N>=2, 5) array, got shape {f.shape}")
        lo, hi = f[:, :3].min(axis=0), f[:, :3].max(axis=0)
        pad = margin * (hi - lo)
        low, width = list(lo - pad), list(hi - lo + 2 * pad)
        for k in (3, 4):
            angles = np.sort(np.mod(f[:, k], TWO_PI))
            gaps = np.diff(np.concatenate([angles, angles[:1] + TWO_PI]))
            g = int(np.argmax(gaps))
            if gaps[g] < periodic_gap:
                low.append(-np.pi)
                width.append(TWO_PI)
            else:
                span = TWO_PI - gaps[g]
                pad_k = margin * span
                low.append(float(wrap_pi(angles[(g + 1) % len(angles)] - pad_k)))
                width.append(float(min(span + 2 * pad_k, TWO_PI - 1e-6)))
        return cls(tuple(float(v) for v in low), tuple(float(v) for v in width))

    def to_unit(self, state: np.ndarray) -> np.ndarray:
        """Normalised coordinates; periodic dims in [0, 1) mod 1, others unclipped."""
        s = np.asarray(state, dtype=float)
        dims, lo, w = self._unit_constants
        u = (s - lo) / w
        for k in (3, 4):
            low, width, periodic, centre = dims[k]
            if periodic:
                u[..., k] = np.mod(s[..., k] - low, TWO_PI) / TWO_PI
            else:
                u[..., k] = 0.5 + wrap_pi(s[..., k] - centre) / width
        return u

    def unit_one(self, state: np.ndarray) -> list[float]:
        """:meth:`to_unit` of one state (5,) in plain float arithmetic, as a list: the same
        numbers (Python's float % is np.mod's), at a fraction of the cost for five values."""
        values = state.tolist() if isinstance(state, np.ndarray) else [float(v) for v in state]
        dims = self._unit_constants[0]
        u = [(v - low) / width for v, (low, width, _, _) in zip(values[:3], dims[:3])]
        for v, (low, width, periodic, centre) in zip(values[3:], dims[3:]):
            if periodic:
                u.append(((v - low) % TWO_PI) / TWO_PI)
            else:
                u.append(0.5 + wrap_angle_one(v - centre) / width)
        return u

    def contains(self, state: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
        """Whether states lie in the box, each linear side widened by ``tolerance`` of its range."""
        u = self.to_unit(state)
        inside = (u >= -tolerance) & (u <= 1.0 + tolerance)
        return np.all(inside | self._periodic, axis=-1)

    def contains_unit(self, unit: list[float], tolerance: float = 0.0) -> bool:
        """:meth:`contains` for the :meth:`unit_one` coordinates of one state."""
        hi = 1.0 + tolerance
        for u, (_, _, periodic, _) in zip(unit, self._unit_constants[0]):  # a loop: no generator per call
            if not (periodic or -tolerance <= u <= hi):
                return False
        return True
