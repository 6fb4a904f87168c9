"""The model-based inverse (softarm_learner.model_inverse) on a model injected by the test: a
linear arm, tip = M·x(t) of the K-harmonic CPG's tendons, so no simulator is imported."""

import numpy as np
import pytest

from softarm_core.cpg_action import ActionLayout
from softarm_core.harmonics import feature_count, harmonic_features
from softarm_core.layout import SINGLE_MODULE
from softarm_cpg.network import CPGConfig, harmonic_steady_outputs
from softarm_learner.action_coordinates import CartesianCoordinates, UnitCoordinates, coordinates_for
from softarm_learner.learner import LearnSettings
from softarm_learner.model_inverse import ModelInverse, ModelInverseError
from softarm_learner.path_residual import PathResidual, batch_model
from softarm_learner.spaces import MAX_TENDON_M, SIMULATION_ACTIONS, ActionSpace

pytestmark = pytest.mark.unit

SAMPLES = 32
T = np.arange(SAMPLES) / SAMPLES
BETA = 2 * np.pi * np.arange(3) / 3
MIX = 0.8 * np.array([np.cos(BETA), np.sin(BETA), [-0.3, -0.3, -0.3]])  # tendons → tip, m/m


def linear_arm(harmonics: int, mix: np.ndarray = MIX):
    layout = ActionLayout(3, harmonics)

    def model(actions: np.ndarray) -> np.ndarray:
        x = harmonic_steady_outputs(actions, T, CPGConfig(), layout)  # (..., N, 3)
        tip = x @ mix.T
        # a little curvature, so the map is not linear in the tendons
        tip[..., 2] += 2.0 * (tip[..., 0] ** 2 + tip[..., 1] ** 2)
        return harmonic_features(tip, SAMPLES, harmonics)

    return model


def test_drawing_box_bounds_every_command_and_k1_box_is_unchanged():
    box = ActionSpace.for_drawing(SINGLE_MODULE, 2)
    assert box.size == 11 and box.harmonics == 2 and box.fits(SINGLE_MODULE)
    assert not ActionSpace.for_drawing(SINGLE_MODULE, 3).fits(SINGLE_MODULE.uniform(2))
    corner = np.asarray(box.high)
    assert np.all(box.layout.peak_command(corner) <= MAX_TENDON_M + 1e-12)
    assert list(np.flatnonzero(box.periodic)) == [3, 4, 8, 9, 10]
    assert ActionSpace.for_layout(SINGLE_MODULE) == SIMULATION_ACTIONS and SIMULATION_ACTIONS.harmonics == 1
    with pytest.raises(ValueError, match="2nK - 1"):
        ActionSpace(box.low[:-1], box.high[:-1], 2)


def test_cartesian_coordinates_round_trip_and_stay_in_the_box():
    box = ActionSpace.for_drawing(SINGLE_MODULE, 2)
    coords = coordinates_for(box)
    assert isinstance(coords, CartesianCoordinates)
    assert isinstance(coordinates_for(SIMULATION_ACTIONS), UnitCoordinates)
    rng = np.random.default_rng(0)
    actions = box.sample(20, rng)
    assert np.allclose(coords.to_action(coords.from_action(actions)), actions)
    wild = coords.to_action(rng.random((50, box.size)))  # square corners: the radius is clipped
    unit = box.to_unit(wild)
    assert np.all((unit >= -1e-12) & (unit <= 1.0 + 1e-12))


def test_zero_shot_solves_a_reachable_target_without_trials():
    model = linear_arm(2)
    box = ActionSpace.for_drawing(SINGLE_MODULE, 2)
    truth = np.array([0.012, 0.006, 0.015, 2.0, -2.5, 0.004, 0.0, 0.003, 0.5, 0.0, -2.0])
    target = model(truth[None])[0]
    inverse = ModelInverse(model, box, SINGLE_MODULE, starts=4)
    sol = inverse.solve(target)
    assert sol.rms_m < 1e-6 and sol.at_bounds == ()
    assert PathResidual(target).rms(model(sol.action[None])[0]) < 1e-6
    assert inverse.predict(np.stack([target, target])).shape == (2, 11)
    assert inverse.knows(target) and not inverse.knows(target[:5])
    assert float(inverse.reward(target, target)) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="harmonics"):
        inverse.solve(target[:5])


def test_a_target_too_big_is_drawn_as_closely_as_the_box_allows_and_says_why():
    model = linear_arm(1)
    box = ActionSpace.for_drawing(SINGLE_MODULE, 1)
    target = np.array([0.2, 0.2, 0.0, np.pi / 2, 0.0])  # a 400 mm circle
    sol = ModelInverse(model, box, SINGLE_MODULE, starts=2).solve(target)
    assert sol.rms_m > 0.05 and {"A1", "A2", "A3"} & set(sol.at_bounds)
    assert sol.harmonic_rms_m.shape == (1,)


def test_learn_episode_refines_on_a_mismatched_arm_with_few_trials():
    model, arm = linear_arm(2), linear_arm(2, MIX * np.array([[1.1], [0.9], [1.0]]))
    box = ActionSpace.for_drawing(SINGLE_MODULE, 2)
    truth = np.array([0.012, 0.006, 0.015, 2.0, -2.5, 0.004, 0.001, 0.003, 0.5, 0.0, -2.0])
    target = arm(truth[None])[0]
    inverse = ModelInverse(model, box, SINGLE_MODULE, starts=4)
    episode = inverse.episode(target, LearnSettings())
    rng = np.random.default_rng(1)
    errors = []
    for _ in range(6):
        proposal = episode.propose(rng)
        errors.append(-episode.observe(proposal, arm(proposal.action[None])[0]))
    assert errors[0] > 0.1  # mm: the model is not the arm
    assert min(errors) < 0.05 * errors[0]
    assert inverse.snapshot() is None and inverse.weights_finite()


def test_save_and_load_need_the_model(tmp_path):
    model = linear_arm(2)
    inverse = ModelInverse(model, ActionSpace.for_drawing(SINGLE_MODULE, 2), SINGLE_MODULE, starts=3, seed=5)
    path = inverse.save(tmp_path / "inverse.json")
    back = ModelInverse.load(path, model=model)
    assert back.actions == inverse.actions and back.starts == 3 and back.seed == 5
    with pytest.raises(ModelInverseError, match="needs its model"):
        ModelInverse.load(path)
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ModelInverseError, match="not a valid"):
        ModelInverse.load(tmp_path / "bad.json", model=model)


def test_batch_model_of_a_plant_with_only_measure_one():
    class OneAtATime:
        def measure_one(self, action):
            return linear_arm(1)(np.asarray(action)[None])[0]

    out = batch_model(OneAtATime())(SIMULATION_ACTIONS.sample(3, np.random.default_rng(2)))
    assert out.shape == (3, feature_count(1))


def test_plan_a_drawing_report_what_cannot_be_drawn_and_refuse_what_is_far_out_of_reach():
    from softarm_core.shapes import shape_path
    from softarm_learner.draw import aligned_path, drawn_error_mm, plan_drawing

    model = linear_arm(2)
    inverse = ModelInverse(model, ActionSpace.for_drawing(SINGLE_MODULE, 2), SINGLE_MODULE, starts=4)
    points, stamps = shape_path("figure-eight", 0.02, samples=40, centre=(0.0, 0.0, 0.2))
    plan = plan_drawing(points, stamps, inverse, tolerance_mm=0.5)
    assert plan.reachable and plan.reasons == () and plan.error_mm < 0.01
    assert plan.asked_path.shape == plan.predicted_path.shape == (64, 3)
    assert np.allclose(plan.asked_path.mean(axis=0), [0.0, 0.0, 0.2])
    assert np.sqrt(np.mean(np.sum((plan.asked_path - plan.predicted_path) ** 2, axis=1))) < 1e-5
    assert drawn_error_mm(plan.target, plan.solution.features) == pytest.approx(plan.error_mm, abs=1e-6)
    assert any("K = 2" in line for line in plan.summary())
    # A lemniscate leaves harmonics above K: drawn as closely as possible, and said so.
    lem = plan_drawing(*shape_path("lemniscate", 0.03, samples=64), inverse, tolerance_mm=0.5)
    assert not lem.reachable and any("harmonics above 2" in r for r in lem.reasons)
    assert aligned_path(lem.target, lem.solution.features).shape == (64, 3)
    with pytest.raises(ValueError, match="beyond the workspace"):
        plan_drawing(*shape_path("circle", 2.0), inverse)
    with pytest.raises(ValueError, match="not one period"):
        plan_drawing(points[:25], stamps[:25], inverse)


def test_the_fit_can_compare_more_harmonics_than_the_action_has():
    layout3 = ActionLayout(3, 2)

    def model(actions: np.ndarray) -> np.ndarray:  # K = 2 actions, K' = 3 features
        tip = harmonic_steady_outputs(actions, T, CPGConfig(), layout3) @ MIX.T
        tip[..., 2] += 2.0 * (tip[..., 0] ** 2 + tip[..., 1] ** 2)
        return harmonic_features(tip, SAMPLES, 3)

    box = ActionSpace.for_drawing(SINGLE_MODULE, 2)
    inverse = ModelInverse(model, box, SINGLE_MODULE, starts=3, feature_harmonics=3)
    truth = np.array([0.012, 0.006, 0.015, 2.0, -2.5, 0.004, 0.0, 0.003, 0.5, 0.0, -2.0])
    target = model(truth[None])[0]
    assert target.shape == (17,) and inverse.solve(target).rms_m < 1e-6
    with pytest.raises(ValueError, match="compares 3"):
        inverse.solve(target[:11])
    with pytest.raises(ValueError, match="feature_harmonics 1 <"):
        ModelInverse(model, box, SINGLE_MODULE, feature_harmonics=1)
