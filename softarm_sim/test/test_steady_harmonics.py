"""The PCC plant's response to a K-harmonic CPG action (softarm_sim.steady, softarm_sim.plant):
K = 1 unchanged, K = 2 the features of the tip that the K-harmonic tendons draw."""

import numpy as np
import pytest

from softarm_core.cpg_action import ActionLayout
from softarm_core.features import fourier_features
from softarm_core.harmonics import harmonic_features
from softarm_core.layout import ArmLayout
from softarm_cpg.network import CPGConfig, harmonic_steady_outputs
from softarm_sim.calibration import ArmCalibration, SimModel
from softarm_sim.fidelity import REALISTIC
from softarm_sim.pcc import tip_position
from softarm_sim.plant import CalibratedExactPlant, ExactPlant
from softarm_sim.steady import SteadyState, steady_features

pytestmark = pytest.mark.unit

BASE = np.array([0.012, 0.008, 0.016, np.deg2rad(120.0), np.deg2rad(240.0)])
HARMONIC = np.array([0.004, 0.0, 0.006, 0.5, -1.0, 2.0])
ACTION_2 = np.concatenate([BASE, HARMONIC])


@pytest.mark.parametrize("modules", [1, 2])
def test_k1_is_unchanged_and_k2_with_no_harmonics_has_the_same_five(modules: int) -> None:
    layout = ArmLayout.uniform(modules)
    rng = np.random.default_rng(2)
    actions = np.concatenate(
        [rng.uniform(0.005, 0.02, (6, layout.n_tendons)), rng.uniform(1.0, 5.0, (6, layout.n_tendons - 1))], axis=1
    )
    plant = ExactPlant(CPGConfig(), layout)
    k1 = ExactPlant(CPGConfig(), layout, harmonics=1)
    assert np.array_equal(plant.measure(actions), k1.measure(actions))
    assert np.array_equal(plant.measure_one(actions[0]), k1.measure_one(actions[0]))
    padded = ActionLayout.for_arm(layout, 2).extend(actions, 1)
    k2 = ExactPlant(CPGConfig(), layout, harmonics=2).measure(padded)
    assert k2.shape == (6, 11)
    assert np.allclose(k2[:, :5], plant.measure(actions), atol=1e-15)


def test_k2_features_are_those_of_the_tip_the_tendons_draw() -> None:
    cfg, layout = CPGConfig(), ArmLayout.uniform(1)
    steady = SteadyState(cfg, layout, samples=64, harmonics=2)
    x = harmonic_steady_outputs(ACTION_2, np.arange(64) / 64, cfg, ActionLayout(3, 2))
    assert np.allclose(steady.tendons(ACTION_2), x, atol=1e-15)
    tip = tip_position(x, layout)
    assert np.allclose(steady.tip(ACTION_2), tip, atol=1e-15)
    assert np.allclose(steady.features(ACTION_2), harmonic_features(tip, 64, 2), atol=1e-12)
    assert np.allclose(steady.features(ACTION_2)[:5], fourier_features(tip, 64), atol=1e-15)


def test_the_lag_acts_on_each_harmonic_with_its_own_response() -> None:
    cfg, layout = CPGConfig(), ArmLayout.uniform(1)
    steady = SteadyState(cfg, layout, REALISTIC, samples=64, harmonics=2)
    x = steady.tendons(ACTION_2)
    raw = harmonic_steady_outputs(ACTION_2, np.arange(64) / 64, cfg, ActionLayout(3, 2))
    spec_raw, spec = np.fft.rfft(raw, axis=0), np.fft.rfft(x, axis=0)
    for k in (1, 2):
        assert np.allclose(spec[k], spec_raw[k] * REALISTIC.lag_response(k * cfg.omega), atol=1e-12)
    assert np.allclose(steady.features(ACTION_2), harmonic_features(tip_position(x, layout), 64, 2), atol=1e-12)


def test_plants_and_module_functions_take_harmonics() -> None:
    cfg, layout = CPGConfig(), ArmLayout.uniform(1)
    f = ExactPlant(cfg, layout, harmonics=2).measure_one(ACTION_2)
    assert f.shape == (11,) and f[5] > 0.0
    assert np.allclose(steady_features(ACTION_2, cfg, layout, samples=32, harmonics=2), f, atol=1e-12)
    with pytest.raises(ValueError, match="11 components"):
        ExactPlant(cfg, layout, harmonics=2).measure_one(BASE)
    with pytest.raises(ValueError, match="needs the arm's layout"):
        SteadyState(cfg, None, harmonics=2)
    model = SimModel(layout, ArmCalibration((1.0, 0.9, 1.0), (0.0, 0.0, 0.0)))
    identity = SimModel(layout, ArmCalibration.identity(3))
    assert np.allclose(CalibratedExactPlant(cfg, identity, harmonics=2).measure_one(ACTION_2), f, atol=1e-12)
    mismatched = CalibratedExactPlant(cfg, model, harmonics=2)
    assert mismatched.measure(ACTION_2[None]).shape == (1, 11)
    k1 = CalibratedExactPlant(cfg, model)
    assert np.allclose(
        mismatched.measure_one(np.concatenate([BASE, np.zeros(6)]))[:5], k1.measure_one(BASE), atol=1e-15
    )


def test_features_can_carry_more_harmonics_than_the_action() -> None:
    cfg, layout = CPGConfig(), ArmLayout.uniform(1)
    plant = ExactPlant(cfg, layout, harmonics=2, feature_harmonics=4)
    f = plant.measure_one(ACTION_2)
    assert f.shape == (23,) and np.allclose(
        f[:11], ExactPlant(cfg, layout, harmonics=2).measure_one(ACTION_2), atol=1e-15
    )
    assert f[17] > 0.0  # the PCC map adds a 4th harmonic of its own
    k1 = ExactPlant(cfg, layout, feature_harmonics=3)
    assert np.array_equal(k1.measure_one(BASE)[:5], ExactPlant(cfg, layout).measure_one(BASE))
    model = SimModel(layout, ArmCalibration((1.0, 0.9, 1.0), (0.0, 0.0, 0.0)))
    assert CalibratedExactPlant(cfg, model, harmonics=2, feature_harmonics=3).measure_one(ACTION_2).shape == (17,)
    with pytest.raises(ValueError, match="feature_harmonics 1 <"):
        SteadyState(cfg, layout, harmonics=2, feature_harmonics=1)


class _WindowEstimator:
    """K-harmonic least squares over the last period at the actual stamps (a test stand-in for a
    K-harmonic streaming estimator): settled once a whole period is in the window."""

    def __init__(self, frequency_hz: float, harmonics: int = 2) -> None:
        self.period, self.harmonics = 1.0 / frequency_hz, harmonics
        self.reset()

    def reset(self) -> None:
        self.t: list[float] = []
        self.p: list[np.ndarray] = []

    def update(self, t: float, p: np.ndarray) -> None:
        self.t.append(t)
        self.p.append(np.asarray(p, dtype=float))
        while self.t[-1] - self.t[0] > self.period * (1 - 1e-9) - 1e-6:
            self.t.pop(0)
            self.p.pop(0)

    @property
    def settledness(self) -> float:
        return 1.0 if len(self.t) >= 99 else 0.0

    @property
    def features(self):
        if len(self.t) < 99:
            return None
        from softarm_core.harmonics import phasors_to_harmonic_features
        from softarm_core.trajectory import fit_phasors

        tau = np.asarray(self.t) - self.t[0]
        _, c, _ = fit_phasors(tau, np.asarray(self.p), 2 * np.pi / self.period, self.harmonics)
        return phasors_to_harmonic_features(c)


def test_the_streaming_k_harmonic_cpg_draws_what_the_closed_form_says() -> None:
    from softarm_sim.fidelity import KINEMATIC
    from softarm_sim.plant import StreamingPlant

    cfg, layout = CPGConfig(), ArmLayout.uniform(1)
    plant = StreamingPlant(
        cfg, layout, KINEMATIC, _WindowEstimator, np.random.default_rng(0), settle_s=4.0, harmonics=2
    )
    # ψ off the exact splay (0°, 120°, 240°): from a fresh network's equal phases that splay is
    # balanced (every coupling sum is 0) and the oscillators would never leave synchrony.
    action = ACTION_2.copy()
    action[3:5] = np.deg2rad([110.0, 250.0])
    streamed = plant.measure_one(action)
    exact = ExactPlant(cfg, layout, harmonics=2).measure_one(action)
    assert streamed.shape == (11,)
    assert np.allclose(streamed[[0, 1, 2, 5, 6, 7]], exact[[0, 1, 2, 5, 6, 7]], atol=2e-6)
    d = np.angle(np.exp(1j * (streamed[[3, 4, 8, 10]] - exact[[3, 4, 8, 10]])))  # A2h2 is 0: no phase 9
    assert np.max(np.abs(d)) < 1e-3
