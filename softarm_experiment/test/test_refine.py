"""Using every workspace trial (the actor fit, the local-linear inverse) and a learn mode
that never leaves things worse (the best iteration reported, Broyden/LM refinement)."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from softarm_core.layout import ArmLayout, ModuleGeometry
from softarm_cpg.network import CPGConfig
from softarm_experiment.config import ExperimentConfig
from softarm_experiment.experiment import (
    build_workspace,
    evaluate,
    learn_target,
    new_policy,
    run_experiment,
)
from softarm_learner.cacla import Exploration
from softarm_learner.learner import LearnSettings
from softarm_learner.local_linear import LocalLinearError, LocalLinearInverse
from softarm_learner.policy import Policy
from softarm_learner.refine import BroydenEpisode, box_lm_step, start_episode
from softarm_learner.target_session import TargetRequest, TargetSession
from softarm_learner.workspace_fit import fit_actor
from softarm_sim.plant import ExactPlant

pytestmark = pytest.mark.unit

MISMATCHED = ModuleGeometry(rest_length=0.275, actuator_radius=0.045, bias=0.015)
NODE_EXPLORATION = Exploration(0.1, 0.2, 22.0)  # learner_node's defaults


@pytest.fixture(scope="module")
def nominal() -> ExactPlant:
    return ExactPlant(CPGConfig(frequency_hz=1.0), ArmLayout.uniform(1))


@pytest.fixture(scope="module")
def mismatched() -> ExactPlant:
    return ExactPlant(CPGConfig(frequency_hz=1.0), ArmLayout.uniform(1, MISMATCHED))


@pytest.fixture(scope="module")
def workspace(nominal: ExactPlant):
    config = ExperimentConfig(workspace_size=800, rbf_centers=4)
    return config, build_workspace(config, nominal, np.random.default_rng(3))


@pytest.fixture(scope="module")
def fitted(workspace) -> Policy:
    """A policy of the nominal arm: the actors fitted to its workspace pairs."""
    config, ws = workspace
    policy = new_policy(config, ws)
    fit_actor(policy, ws.actions[ws.train], ws.features[ws.train])
    return policy


@pytest.fixture(scope="module")
def held_out(fitted: Policy, mismatched: ExactPlant) -> np.ndarray:
    """Targets the mismatched arm reaches (its own random actions) inside the policy's box."""
    config = ExperimentConfig()
    features = mismatched.measure(config.actions.sample(80, np.random.default_rng(11)))
    return features[fitted.knows(features, 0.0)][:12]


def learn(policy, plant, target, refine: str, seed: int, budget: int = 30, tolerance: float = 0.03):
    settings = LearnSettings(rate=0.2, exploration=NODE_EXPLORATION, refine=refine)
    return learn_target(copy.deepcopy(policy), plant, target, np.random.default_rng(seed), budget, settings, tolerance)


def trials_to(session: TargetSession, tolerance: float = 0.03) -> int:
    return session.best.index if session.best.error < tolerance else 10**6


# --- using every trial -----------------------------------------------------------------------
def test_the_workspace_fit_improves_the_untrained_policy(workspace, nominal: ExactPlant, fitted: Policy) -> None:
    config, ws = workspace
    untrained = new_policy(config, ws)
    before, _ = evaluate(untrained, nominal, ws.features[ws.test])
    after, _ = evaluate(fitted, nominal, ws.features[ws.test])
    assert after.mean() < 0.1 * before.mean() and after.mean() < 0.03, (before.mean(), after.mean())


def test_the_fit_refuses_mismatched_pairs(workspace) -> None:
    config, ws = workspace
    with pytest.raises(ValueError, match="actions"):
        fit_actor(new_policy(config, ws), ws.actions[:, :3], ws.features)
    with pytest.raises(ValueError, match="ridge"):
        fit_actor(new_policy(config, ws), ws.actions, ws.features, ridge=0.0)


def test_local_linear_inverse_predicts_workspace_targets(workspace, nominal: ExactPlant, tmp_path) -> None:
    config, ws = workspace
    ranges = new_policy(config, ws).amplitude_ranges
    inverse = LocalLinearInverse.from_workspace(
        ws.actions[ws.train], ws.features[ws.train], config.actions, ranges, config.layout
    )
    errors, _ = evaluate(inverse, nominal, ws.features[ws.test])
    assert errors.mean() < 0.03 and np.median(errors) < 0.02, (errors.mean(), np.median(errors))
    loaded = LocalLinearInverse.load(inverse.save(tmp_path / "ll.npz"))
    np.testing.assert_array_equal(loaded.predict(ws.features[ws.test[:5]]), inverse.predict(ws.features[ws.test[:5]]))
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(LocalLinearError, match="not a readable"):
        LocalLinearInverse.load(tmp_path / "bad.npz")


def test_local_linear_learn_episode_keeps_every_trial(workspace, mismatched: ExactPlant, held_out) -> None:
    config, ws = workspace
    ranges = new_policy(config, ws).amplitude_ranges
    inverse = LocalLinearInverse.from_workspace(
        ws.actions[ws.train], ws.features[ws.train], config.actions, ranges, config.layout
    )
    n = len(inverse.pairs_actions)
    session = learn_target(
        inverse,
        mismatched,
        held_out[0],
        np.random.default_rng(0),
        30,
        LearnSettings(exploration=NODE_EXPLORATION),
        0.03,
    )  # its own episode is Broyden's
    assert isinstance(session._episode, BroydenEpisode)
    assert len(inverse.pairs_actions) == n + session.iterations
    assert session.best.error < 0.03, session.outcome().message


# --- learn mode that never leaves things worse -------------------------------------------------
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**16), refine=st.sampled_from(["cacla", "broyden"]), which=st.integers(0, 11))
def test_in_learn_mode_the_best_error_never_increases(
    fitted: Policy, mismatched: ExactPlant, held_out, seed: int, refine: str, which: int
) -> None:
    target = held_out[which % len(held_out)]
    request = TargetRequest(target, "learn", 10, 1e-9, False)  # tolerance never met: the whole budget
    session = TargetSession(
        request,
        copy.deepcopy(fitted),
        LearnSettings(rate=0.2, exploration=NODE_EXPLORATION, refine=refine),
        np.random.default_rng(seed),
    )
    errors, best = [], []
    while session.begin_iteration():
        it = session.record(mismatched.measure_one(session.propose()))
        errors.append(it.error)
        best.append(session.outcome().error)
    assert len(errors) == 10
    assert all(b <= a for a, b in zip(best, best[1:])), best
    out = session.outcome()
    k = int(np.argmin(errors))
    assert out.error == min(errors) <= errors[0]  # never worse than the reproduce trial
    assert out.best_iteration == k + 1
    np.testing.assert_array_equal(out.cpg_params, session.best_action())
    np.testing.assert_array_equal(out.achieved, mismatched.measure_one(session.best_action()))


def test_iteration_one_is_the_reproduce_trial(fitted: Policy, mismatched: ExactPlant, held_out) -> None:
    """The policy's mean with σ = 0; the next trial's σ comes from that (best) reward, not σ = h."""
    s = TargetSession(
        TargetRequest(held_out[1], "learn", 3, 1e-9, False),
        copy.deepcopy(fitted),
        LearnSettings(exploration=NODE_EXPLORATION),
        np.random.default_rng(0),
    )
    s.begin_iteration()
    np.testing.assert_allclose(s.propose(), fitted.predict(held_out[1]))
    first = s.record(mismatched.measure_one(fitted.predict(held_out[1])))
    assert first.index == 1 and first.sigma == 0.0
    s.begin_iteration()
    s.propose()
    second = s.record(mismatched.measure_one(s._pending.action))
    assert second.sigma == pytest.approx(NODE_EXPLORATION.sigma(-first.error))
    assert second.sigma < NODE_EXPLORATION.h


def test_the_outcome_reports_the_best_iteration(fitted: Policy, held_out) -> None:
    target = held_out[0]
    s = TargetSession(
        TargetRequest(target, "learn", 3, 1e-9, False), copy.deepcopy(fitted), LearnSettings(), np.random.default_rng(0)
    )
    far = target + np.array([0.01, 0.0, 0.0, 1.0, 0.0])
    near = target + np.array([0.001, 0.0, 0.0, 0.0, 0.0])
    for achieved in (far, near, far):
        s.begin_iteration()
        s.propose()
        s.record(achieved)
    out = s.outcome()
    assert out.best_iteration == 2 and out.iterations == 3
    np.testing.assert_array_equal(out.achieved, near)
    assert out.error == pytest.approx(s.best.error) and out.error < s.last.error
    assert "best" in out.message


def test_broyden_reaches_the_tolerance_in_fewer_iterations_than_cacla(
    fitted: Policy, mismatched: ExactPlant, held_out
) -> None:
    cacla = [trials_to(learn(fitted, mismatched, t, "cacla", i)) for i, t in enumerate(held_out)]
    broyden = [trials_to(learn(fitted, mismatched, t, "broyden", i)) for i, t in enumerate(held_out)]
    assert np.median(broyden) < np.median(cacla), (broyden, cacla)
    assert np.median(broyden) <= 5 and sum(b <= c for b, c in zip(broyden, cacla)) >= 0.8 * len(held_out)


def test_broyden_teaches_the_policy_through_its_own_episode(fitted: Policy, mismatched: ExactPlant, held_out) -> None:
    policy = copy.deepcopy(fitted)
    episode = start_episode(policy, held_out[2], LearnSettings(refine="broyden"))
    assert isinstance(episode, BroydenEpisode) and episode.teacher is not None
    before = policy.agent.actor_weights.copy()
    proposal = episode.propose(np.random.default_rng(0), explore=False)
    episode.observe(proposal, mismatched.measure_one(proposal.action))
    assert not np.array_equal(policy.agent.actor_weights, before)  # the hindsight step


def test_box_lm_step_stays_in_the_box() -> None:
    rng = np.random.default_rng(4)
    for _ in range(50):
        j = rng.normal(size=(5, 5))
        u = rng.random(5)
        delta = box_lm_step(j, rng.normal(size=5) * 3, u, 1e-3)
        assert np.all(u + delta >= -1e-12) and np.all(u + delta <= 1 + 1e-12)
    # Unconstrained, with little damping it is the Gauss-Newton step.
    j = np.eye(5) * 2.0
    np.testing.assert_allclose(box_lm_step(j, np.full(5, 0.1), np.full(5, 0.5), 1e-9), np.full(5, 0.05), rtol=1e-6)


def test_unknown_refiner_is_refused() -> None:
    with pytest.raises(ValueError, match="refine"):
        LearnSettings(refine="newton")


def test_init_workspace_starts_training_from_the_fit() -> None:
    base = ExperimentConfig(
        seed=2, workspace_size=200, epochs=2, first_iterations=50, later_iterations=10, rbf_centers=4
    )
    plain = run_experiment(base)
    fitted_run = run_experiment(replace(base, init="workspace"))
    assert fitted_run.policy.metadata["init"] == "workspace"
    assert fitted_run.generalization.mean() < plain.generalization.mean()
    # The fit's guesses mostly meet the threshold at once: far fewer training trials.
    assert fitted_run.log.samples < 0.5 * plain.log.samples
    assert fitted_run.metrics()["workspace_trials"] == plain.metrics()["workspace_trials"] == 200
    with pytest.raises(ValueError, match="init"):
        ExperimentConfig(init="everything")
