"""Exact steady-state trajectory features of CPG actions on the simulated module.

At steady state the CPG is phase-locked and amplitude-converged, so each tendon signal is
Ai + Ai·cos(ωt + ψi). A first-order actuator lag passes the mean and multiplies the fundamental
by H(ω) = 1/(1 + iωτ), which keeps the steady tendon signals exact. Latency shifts every axis
equally and white/bias noise has zero mean at ω, so neither changes the exact features.

:class:`SteadyState` holds what does not depend on the action (sample phases, lag, actuator
trigonometry, DFT basis) so that a plant evaluating one action per trial pays only for the
action's own arithmetic; the module functions build one per call.

With K harmonics (softarm_core.cpg_action) each tendon is Σ_k Ak,i + Σ_k Ak,i·cos(k(ωt + ψi) + χk,i)
and the lag acts on each harmonic with its own H(kω); the tip is reduced to K-harmonic features
(softarm_core.harmonics), or to ``feature_harmonics`` K' >= K of them (the arm's own harmonics
above K, which a drawing is judged on too). K = K' = 1 runs exactly the code above.
"""

from __future__ import annotations

import numpy as np

from softarm_core.cpg_action import ActionLayout
from softarm_core.features import fundamental_basis, sampled_features
from softarm_core.harmonics import check_harmonics, sampled_harmonic_features, upper_basis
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
        harmonics: int = 1,
        feature_harmonics: int | None = None,
    ) -> None:
        self.config, self.fidelity, self.samples = config, fidelity, int(samples)
        self.layout = as_layout(arm) if arm is not None else None
        self.harmonics = check_harmonics(harmonics)
        self.feature_harmonics = check_harmonics(self.harmonics if feature_harmonics is None else feature_harmonics)
        if self.feature_harmonics < self.harmonics:
            raise ValueError(f"feature_harmonics {self.feature_harmonics} < the action's {self.harmonics} harmonics")
        if self.feature_harmonics > 1:
            self.upper = upper_basis(self.samples, self.samples, self.feature_harmonics)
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
        if self.harmonics > 1:
            self._init_harmonics(t)

    def _init_harmonics(self, t: np.ndarray) -> None:
        """The K-harmonic constants: the action layout, each harmonic's lagged phase kωt + arg H(kω)
        and gain |H(kω)|, the terms [1, g_k cos, −g_k sin] and the DFT basis of harmonics 2..K."""
        if self.layout is None:
            raise ValueError("a K-harmonic steady state needs the arm's layout: an action's size does not tell K")
        self.action_layout = ActionLayout.for_arm(self.layout, self.harmonics)
        columns = [np.ones(self.samples)]
        phases = []
        for k in range(1, self.harmonics + 1):
            h = self.fidelity.lag_response(k * self.config.omega)
            phase = k * self.config.omega * t + np.angle(h)
            columns += [abs(h) * np.cos(phase), -abs(h) * np.sin(phase)]
            phases.append((abs(h), phase[:, None]))
        self._harmonic_phases = phases
        self._harmonic_terms = np.column_stack(columns)

    def _check(self, actions: np.ndarray) -> np.ndarray:
        if self.harmonics > 1:
            return self.action_layout.check(actions)
        if self.layout is None:
            return validate_actions(actions)
        return validate_actions(actions, self.layout.n_tendons)

    def tendons(self, actions: np.ndarray) -> np.ndarray:
        """Measured tendon shortenings over one period: (..., samples, n)."""
        return self.tendons_unchecked(self._check(actions))

    def tendons_unchecked(self, a: np.ndarray) -> np.ndarray:
        if self.harmonics > 1:
            return self._harmonic_tendons(a)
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

    def _harmonic_tendons(self, a: np.ndarray) -> np.ndarray:
        amp, phase = self.action_layout.split(a)  # (..., K, n) each
        x = np.broadcast_to(amp.sum(axis=-2)[..., None, :], a.shape[:-1] + (self.samples, amp.shape[-1])).copy()
        for k, (gain, lagged) in enumerate(self._harmonic_phases, start=1):
            theta = lagged + k * phase[..., None, 0, :] + (phase[..., None, k - 1, :] if k > 1 else 0.0)
            x += gain * amp[..., None, k - 1, :] * np.cos(theta)
        return x

    def _harmonic_coefficients(self, a: np.ndarray) -> np.ndarray:
        """Rows Σ_k Ak,i, then Ak,i cos βk,i and Ak,i sin βk,i per k, βk,i = k·ψi + χk,i: (..., 1 + 2K, n)."""
        amp, phase = self.action_layout.split(a)
        beta = np.arange(1, self.harmonics + 1)[:, None] * phase[..., :1, :]
        beta[..., 1:, :] += phase[..., 1:, :]
        coef = np.empty(a.shape[:-1] + (1 + 2 * self.harmonics, amp.shape[-1]))
        coef[..., 0, :] = amp.sum(axis=-2)
        coef[..., 1::2, :] = amp * np.cos(beta)
        coef[..., 2::2, :] = amp * np.sin(beta)
        return coef

    def tip_unchecked(self, a: np.ndarray) -> np.ndarray:
        if self.harmonics > 1:
            mixed = self._harmonic_terms @ (self._harmonic_coefficients(a) @ self.kinematics.mix)  # type: ignore[union-attr]  # K > 1 has the layout
            return self.kinematics.tip_position_of_mix(mixed)  # type: ignore[union-attr]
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
        """Exact features (Ax, Ay, Az, φYX, φZX): (..., 5); with K' feature harmonics (..., 6K' − 1)."""
        return self.features_unchecked(self._check(actions))

    def features_unchecked(self, a: np.ndarray) -> np.ndarray:
        if self.feature_harmonics > 1:
            return sampled_harmonic_features(self.tip_unchecked(a), self.basis, self.upper)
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
    harmonics: int = 1,
) -> np.ndarray:
    """Tip positions over one steady period: (..., samples, 3)."""
    return SteadyState(config, arm, fidelity, samples, harmonics).tip(actions)


def steady_features(
    actions: np.ndarray,
    config: CPGConfig,
    arm: ArmLayout | ModuleGeometry,
    fidelity: Fidelity = KINEMATIC,
    samples: int = DEFAULT_SAMPLES,
    harmonics: int = 1,
    feature_harmonics: int | None = None,
) -> np.ndarray:
    """Exact features (Ax, Ay, Az, φYX, φZX) of actions (..., 2n − 1) → (..., 5), vectorised;
    with K harmonics actions (..., 2nK − 1) → features (..., 6K' − 1), K' = feature_harmonics or K."""
    return SteadyState(config, arm, fidelity, samples, harmonics, feature_harmonics).features(actions)
