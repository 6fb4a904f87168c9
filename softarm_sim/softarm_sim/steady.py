"""Exact steady-state trajectory features of CPG actions on the simulated module.

At steady state the CPG is phase-locked and amplitude-converged, so each tendon signal is
Ai + Ai·cos(ωt + ψi). A first-order actuator lag passes the mean and multiplies the fundamental
by H(ω) = 1/(1 + iωτ), which keeps the steady tendon signals exact. Latency shifts every axis
equally and white/bias noise has zero mean at ω, so neither changes the exact features.

:class:`SteadyState` holds what does not depend on the action (sample phases, lag, actuator
trigonometry, DFT basis) so that a plant evaluating one action per trial pays only for the
action's own arithmetic; the module functions build one per call.
"""

from __future__ import annotations

import numpy as np

from softarm_core.features import fundamental_basis, sampled_features
from softarm_core.layout import ArmLayout, ModuleGeometry, as_layout
from softarm_cpg.network import CPGConfig, locked_outputs, phase_offsets, validate_actions

from .fidelity import KINEMATIC, Fidelity
from .pcc import kinematics

DEFAULT_SAMPLES = 64  # the PCC map is smooth: 64 samples resolve its harmonics far past the 2nd


class SteadyState:
    """Steady tendons, tip path and features of actions for one CPG, arm, fidelity and sampling.

    The methods take actions (..., 2n − 1) and validate them; the ``*_unchecked`` ones take a
    float array already validated for this arm (the plant's hot path validates once)."""

    def __init__(
        self,
        config: CPGConfig,
        arm: ArmLayout | ModuleGeometry | None = None,
        fidelity: Fidelity = KINEMATIC,
        samples: int = DEFAULT_SAMPLES,
    ) -> None:
        self.config, self.fidelity, self.samples = config, fidelity, int(samples)
        self.layout = as_layout(arm) if arm is not None else None
        t = np.arange(self.samples) / (self.samples * config.frequency_hz)
        h = fidelity.lag_response(config.omega)
        # The lag delays the fundamental by arg(H)/ω and scales it by |H|.
        delay = -np.angle(h) / config.omega
        self.gain = abs(h)
        self.phase = config.omega * (t - delay)[:, None]  # oscillator 1's phase ωt at each sample
        self.basis = fundamental_basis(self.samples, self.samples)
        self.kinematics = kinematics(self.layout) if self.layout is not None else None
        # xi(t) = Ai + gain·Ai·cos(ωt + ψi) = [1, gain·cos ωt, −gain·sin ωt] · (Ai, Ai cos ψi, Ai sin ψi):
        # the tip needs only linear maps of the tendons (ArmKinematics.mix), so it takes the
        # three-term form through them instead of the (samples × n) tendon signals.
        self._terms = np.column_stack(
            [np.ones(self.samples), self.gain * np.cos(self.phase[:, 0]), -self.gain * np.sin(self.phase[:, 0])]
        )

    def _check(self, actions: np.ndarray) -> np.ndarray:
        if self.layout is None:
            return validate_actions(actions)
        return validate_actions(actions, self.layout.n_tendons)

    def tendons(self, actions: np.ndarray) -> np.ndarray:
        """Measured tendon shortenings over one period: (..., samples, n)."""
        return self.tendons_unchecked(self._check(actions))

    def tendons_unchecked(self, a: np.ndarray) -> np.ndarray:
        n = (a.shape[-1] + 1) // 2
        mean = a[..., None, :n]
        x = locked_outputs(a, self.phase)
        x -= mean
        x *= self.gain
        x += mean
        return x

    def tip(self, actions: np.ndarray) -> np.ndarray:
        """Tip positions over one steady period: (..., samples, 3)."""
        return self.tip_unchecked(self._check(actions))

    def tip_unchecked(self, a: np.ndarray) -> np.ndarray:
        n = (a.shape[-1] + 1) // 2
        amp = a[..., :n]
        # ψ1 = 0, then ψ2..ψn; for one action a list is cheaper than np.concatenate
        psi = phase_offsets(a) if a.ndim > 1 else np.array([0.0, *a[n:].tolist()])
        coef = np.empty(a.shape[:-1] + (3, n))  # rows Ai, Ai cos ψi, Ai sin ψi
        coef[..., 0, :] = amp
        np.multiply(amp, np.cos(psi), out=coef[..., 1, :])
        np.multiply(amp, np.sin(psi), out=coef[..., 2, :])
        return self.kinematics.tip_position_of_mix(self._terms @ (coef @ self.kinematics.mix))  # type: ignore[union-attr]  # tips need the layout

    def features(self, actions: np.ndarray) -> np.ndarray:
        """Exact features (Ax, Ay, Az, φYX, φZX): (..., 5)."""
        return self.features_unchecked(self._check(actions))

    def features_unchecked(self, a: np.ndarray) -> np.ndarray:
        return sampled_features(self.tip_unchecked(a), self.basis)


def steady_tendons(
    actions: np.ndarray, config: CPGConfig, fidelity: Fidelity = KINEMATIC, samples: int = DEFAULT_SAMPLES
) -> np.ndarray:
    """Measured tendon shortenings over one period: actions (..., 2n − 1) → (..., samples, n)."""
    return SteadyState(config, None, fidelity, samples).tendons(actions)


def steady_tip(
    actions: np.ndarray,
    config: CPGConfig,
    arm: ArmLayout | ModuleGeometry,
    fidelity: Fidelity = KINEMATIC,
    samples: int = DEFAULT_SAMPLES,
) -> np.ndarray:
    """Tip positions over one steady period: (..., samples, 3)."""
    return SteadyState(config, arm, fidelity, samples).tip(actions)


def steady_features(
    actions: np.ndarray,
    config: CPGConfig,
    arm: ArmLayout | ModuleGeometry,
    fidelity: Fidelity = KINEMATIC,
    samples: int = DEFAULT_SAMPLES,
) -> np.ndarray:
    """Exact features (Ax, Ay, Az, φYX, φZX) of actions (..., 2n − 1) → (..., 5), vectorised."""
    return SteadyState(config, arm, fidelity, samples).features(actions)
