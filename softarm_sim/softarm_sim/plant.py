"""Simulated plants: ``ExactPlant`` evaluates the steady state in closed form (vectorised over
batches of actions), ``CalibratedExactPlant`` the same for an arm that is not the nominal model
(softarm_sim.calibration); ``StreamingPlant`` runs the loop as the rig does: the streaming CPG
drives the simulated arm, the tracker samples feed a streaming estimator, and the trial ends when
it has settled. The interface they implement is :class:`softarm_core.plant.Plant`.

The closed-form plants take ``harmonics`` K: actions of the K-harmonic CPG (softarm_core.cpg_action)
in, K-harmonic features (6K − 1, softarm_core.harmonics) out; K = 1 is the paper's five.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from softarm_core.cpg_action import ActionLayout
from softarm_core.features import fundamental_basis, sampled_features
from softarm_core.harmonics import sampled_harmonic_features
from softarm_core.layout import ArmLayout, ModuleGeometry, as_layout
from softarm_core.plant import FeatureEstimator, StreamingArm
from softarm_cpg.network import CPGConfig, CPGNetwork, validate_actions

from .arm import SimulatedArm
from .calibration import SimModel
from .fidelity import KINEMATIC, Fidelity
from .pcc import kinematics
from .steady import SteadyState


class ExactPlant:
    """The closed-form steady state; its constants (sample phases, lag, DFT basis, actuator
    trigonometry) are computed once, so a single trial costs only its own arithmetic."""

    SAMPLES = 32

    def __init__(
        self,
        cpg: CPGConfig,
        arm: ArmLayout | ModuleGeometry,
        fidelity: Fidelity = KINEMATIC,
        harmonics: int = 1,
        feature_harmonics: int | None = None,
    ) -> None:
        """``harmonics`` K of the action; ``feature_harmonics`` K' >= K of the features (default K)."""
        self.cpg, self.layout, self.fidelity = cpg, as_layout(arm), fidelity
        self._steady = SteadyState(cpg, self.layout, fidelity, self.SAMPLES, harmonics, feature_harmonics)
        self.harmonics, self.feature_harmonics = self._steady.harmonics, self._steady.feature_harmonics
        self.action_layout = ActionLayout.for_arm(self.layout, self.harmonics)

    def measure(self, actions: np.ndarray) -> np.ndarray:
        """Features (..., 5) for actions (..., 2n − 1), in one vectorised batch (K harmonics:
        (..., 6K − 1) for (..., 2nK − 1))."""
        return self._steady.features(actions)

    def measure_one(self, action: np.ndarray) -> np.ndarray:
        """Features (5,) of one action (2n − 1,): the same maths as :meth:`measure`."""
        if self.harmonics > 1:
            return self._steady.features_unchecked(self.action_layout.check(action))
        return self._steady.features_unchecked(check_action(action, self.layout))


def check_action(action: np.ndarray, layout: ArmLayout) -> np.ndarray:
    """One action as a float vector of the layout's size with finite values and amplitudes
    >= 0 (the messages of :func:`~softarm_cpg.network.validate_actions`), checked in plain Python:
    a trial's action is a handful of numbers."""
    a = np.asarray(action, dtype=float)
    n = layout.n_tendons  # once: the layout's sizes are properties computed per call
    if a.shape != (2 * n - 1,):  # = (layout.action_size,)
        return validate_actions(a, n)  # raises with the full message
    values = a.tolist()
    if not all(map(math.isfinite, values)) or min(values[:n]) < 0.0:
        return validate_actions(a, n)
    return a


class CalibratedExactPlant(ExactPlant):
    """The closed-form steady state of a calibrated arm: the steady lagged CPG tendons
    (:class:`~softarm_sim.steady.SteadyState`), then gains/offsets, the per-module PCC chain and
    the tracker rotation (the translation does not change the features). An ExactPlant, so the
    experiment measures it in vectorised batches."""

    def __init__(
        self,
        cpg: CPGConfig,
        model: SimModel,
        fidelity: Fidelity = KINEMATIC,
        harmonics: int = 1,
        feature_harmonics: int | None = None,
    ) -> None:
        fidelity = model.fidelity(fidelity)
        super().__init__(cpg, model.layout, fidelity, harmonics, feature_harmonics)
        self.model = model
        # K = 1: the tendons need no layout (and are computed as they always were).
        tendon_arm = None if self.harmonics == 1 else self.layout
        self._tendons = SteadyState(cpg, tendon_arm, fidelity, self.SAMPLES, self.harmonics, self.feature_harmonics)
        self._kinematics = kinematics(as_layout(model.layout))
        self._basis = fundamental_basis(self.SAMPLES, self.SAMPLES)

    def tip(self, actions: np.ndarray) -> np.ndarray:
        """Tip positions over one steady period as the tracker sees them: (..., samples, 3)."""
        x = self.model.calibration.apply(self._tendons.tendons(actions))
        return self.model.calibration.to_tracker(self._kinematics.tip_position(x))

    def measure(self, actions: np.ndarray) -> np.ndarray:
        if self.harmonics == 1:
            self.layout.check_action(actions)  # (K > 1: the tendons check the K-harmonic layout)
        tip = self.tip(actions)
        if self.feature_harmonics > 1:
            return sampled_harmonic_features(tip, self._basis, self._tendons.upper)
        return sampled_features(tip, self._basis)

    def measure_one(self, action: np.ndarray) -> np.ndarray:
        if self.harmonics > 1:
            return self.measure(self.action_layout.check(action))
        return self.measure(check_action(action, self.layout))


class StreamingPlant:
    """Simulated time runs only inside :meth:`measure`; the CPG keeps its state between trials,
    so each new action takes effect through the oscillator dynamics, as on the rig."""

    def __init__(
        self,
        cpg: CPGConfig,
        arm: ArmLayout | ModuleGeometry,
        fidelity: Fidelity,
        estimator: Callable[[float], FeatureEstimator],
        rng: np.random.Generator,
        control_rate_hz: float = 100.0,
        settle_s: float = 1.0,
        settled_threshold: float = 0.9,
        timeout_s: float = 30.0,
        reset_estimator: bool = True,
        arm_model: StreamingArm | None = None,
        harmonics: int = 1,
    ) -> None:
        """``harmonics``: K of the CPG (its actions); the estimator's features are what it reports."""
        self.layout = as_layout(arm)
        self.cpg = CPGNetwork(cpg, n_oscillators=self.layout.n_tendons, harmonics=harmonics)
        # Any arm with SimulatedArm's advance(t, command) -> samples (e.g. twin.TwinArm).
        self.arm = arm_model if arm_model is not None else SimulatedArm(self.layout, fidelity, rng)
        self.estimator = estimator(cpg.frequency_hz)
        self.dt = 1.0 / control_rate_hz
        self.settle_s, self.threshold, self.timeout_s = settle_s, settled_threshold, timeout_s
        self.reset_estimator = reset_estimator
        self.time = 0.0
        self.samples = 0  # tracker samples consumed, for cost accounting

    def _run_until(self, done: Callable[[], bool], limit_s: float) -> bool:
        end = self.time + limit_s
        # Reading the estimate costs a fit; ten looks per period are plenty to stop promptly.
        check_every = max(1, round(0.1 / (self.cpg.config.frequency_hz * self.dt)))
        step = 0
        while self.time < end - 1e-9:
            x, _ = self.cpg.step(self.dt)
            self.time += self.dt
            for sample in self.arm.advance(self.time, x):
                self.estimator.update(sample.stamp, sample.position)
                self.samples += 1
            step += 1
            if step % check_every == 0 and done():
                return True
        return False

    def measure_one(self, action: np.ndarray) -> np.ndarray:
        """Apply an action, let CPG and arm settle, return the estimator's settled features."""
        self.cpg.set_action(action)
        self._run_until(lambda: False, self.settle_s)
        if self.reset_estimator:
            self.estimator.reset()
        est = self.estimator
        settled = self._run_until(
            lambda: est.features is not None and est.settledness >= self.threshold, self.timeout_s
        )
        if not settled or est.features is None:
            return np.full(len(est.features) if est.features is not None else 5, np.nan)
        return np.array(est.features, dtype=float)

    def measure(self, actions: np.ndarray) -> np.ndarray:
        a = np.asarray(actions, dtype=float)
        flat = a.reshape(-1, a.shape[-1])
        rows = np.stack([self.measure_one(row) for row in flat])
        return rows.reshape(a.shape[:-1] + rows.shape[-1:])
