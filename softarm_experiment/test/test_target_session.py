"""The ROS-free state machine of one SetTarget request: validation, iterations, pre-emption."""

from __future__ import annotations

import math
import threading
from types import SimpleNamespace

import numpy as np
import pytest

from softarm_core.layout import ModuleGeometry
from softarm_cpg.network import CPGConfig
from softarm_experiment.config import ExperimentConfig
from softarm_experiment.experiment import build_workspace, new_policy
from softarm_learner.cacla import Exploration
from softarm_learner.policy import Policy
from softarm_learner.reward import error
from softarm_learner.target_session import (
    BUDGET_SPENT,
    CONVERGED,
    FAILED,
    PREEMPTED,
    REPRODUCED,
    LearnSettings,
    Refusal,
    RequestDefaults,
    SessionSlot,
    TargetSession,
    validate_request,
)
from softarm_sim.plant import ExactPlant

pytestmark = pytest.mark.unit

DEFAULTS = RequestDefaults(max_iterations=7, tolerance=0.04, known_tolerance=0.1)


@pytest.fixture(scope="module")
def plant() -> ExactPlant:
    return ExactPlant(CPGConfig(frequency_hz=1.0), ModuleGeometry())


@pytest.fixture(scope="module")
def workspace(plant: ExactPlant):
    config = ExperimentConfig(workspace_size=300, rbf_centers=4)
    return config, build_workspace(config, plant, np.random.default_rng(1))


@pytest.fixture
def policy(workspace) -> Policy:
    """An untrained policy (actors at the box centre) over a small exact workspace."""
    config, ws = workspace
    return new_policy(config, ws)


@pytest.fixture
def target(workspace) -> np.ndarray:
    _, ws = workspace
    return ws.features[ws.test[0]].copy()


def request(target: np.ndarray, **overrides) -> SimpleNamespace:
    fields = dict(
        zip(("amplitude_x", "amplitude_y", "amplitude_z", "phase_yx", "phase_zx"), map(float, target), strict=True)
    )
    fields.update(mode="", max_iterations=0, tolerance=0.0, wait=True)
    fields.update(overrides)
    return SimpleNamespace(**fields)


def session(policy: Policy, target: np.ndarray, seed: int = 0, **overrides) -> TargetSession:
    req = validate_request(request(target, **overrides), policy, DEFAULTS)
    return TargetSession(
        req, policy, LearnSettings(rate=0.3, exploration=Exploration(h=0.1)), np.random.default_rng(seed), request_id=3
    )


# --- validation ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("overrides", "reason"),
    [
        ({"amplitude_x": math.nan}, "finite"),
        ({"phase_zx": math.inf}, "finite"),
        ({"amplitude_y": -math.inf}, "finite"),
        ({"amplitude_z": -0.001}, ">= 0"),
        ({"amplitude_x": 12.0}, "absurd"),
        ({"amplitude_x": 0.3}, "outside what the policy knows"),
        ({"mode": "dance"}, "unknown mode"),
        ({"tolerance": -0.1}, "tolerance"),
        ({"tolerance": math.nan}, "tolerance"),
    ],
)
def test_refusals_say_why(policy: Policy, target: np.ndarray, overrides: dict, reason: str) -> None:
    with pytest.raises(Refusal, match=reason):
        validate_request(request(target, **overrides), policy, DEFAULTS)


@pytest.mark.parametrize("phase", [1e17, 1e300, -100.0, 2 * math.pi + 1e-6, -7.0])
@pytest.mark.parametrize("field", ["phase_yx", "phase_zx"])
def test_absurd_phases_are_refused_with_the_bound(policy: Policy, target: np.ndarray, field: str, phase: float) -> None:
    with pytest.raises(Refusal, match=rf"{field}=.* \|φ\| <= 2π"):
        validate_request(request(target, **{field: phase}), policy, DEFAULTS)


def test_phases_within_a_turn_either_way_are_wrapped_not_refused(policy: Policy, target: np.ndarray) -> None:
    for phase in (2 * math.pi, -2 * math.pi, target[4] - 2 * math.pi):
        validate_request(request(target, phase_zx=phase), policy, DEFAULTS)


def test_a_budget_above_the_cap_is_capped_and_says_so(policy: Policy, target: np.ndarray) -> None:
    capped = validate_request(
        request(target, mode="learn", max_iterations=2**32 - 1), policy, RequestDefaults(max_iterations_cap=1000)
    )
    assert capped.max_iterations == 1000
    assert capped.notes == ("max_iterations 4294967295 capped to the node's limit 1000",)
    exact = validate_request(
        request(target, mode="learn", max_iterations=1000), policy, RequestDefaults(max_iterations_cap=1000)
    )
    assert exact.max_iterations == 1000 and exact.notes == ()
    assert RequestDefaults().max_iterations_cap == 1_000_000


def test_a_long_mode_is_refused_without_echoing_it_whole(policy: Policy, target: np.ndarray) -> None:
    mode = "learn" + "x" * 100_000
    with pytest.raises(Refusal) as info:
        validate_request(request(target, mode=mode), policy, DEFAULTS)
    message = str(info.value)
    assert "100005 characters" in message and "at most 32" in message and len(message) < 200, message
    with pytest.raises(Refusal, match="unknown mode"):  # 32 characters: an ordinary unknown mode
        validate_request(request(target, mode="d" * 32), policy, DEFAULTS)


def test_no_policy_is_refused(target: np.ndarray) -> None:
    with pytest.raises(Refusal, match="no policy loaded"):
        validate_request(request(target), None, DEFAULTS)


def test_outside_refusal_names_the_component_and_box(policy: Policy, target: np.ndarray) -> None:
    with pytest.raises(Refusal, match=r"amplitude_x=0\.3 m not in \["):
        validate_request(request(target, amplitude_x=0.3), policy, DEFAULTS)


def test_known_tolerance_widens_the_box(policy: Policy, target: np.ndarray) -> None:
    box_hi = policy.states.low[0] + policy.states.width[0]
    just_outside = request(target, amplitude_x=box_hi + 0.05 * policy.states.width[0])
    with pytest.raises(Refusal):
        validate_request(just_outside, policy, RequestDefaults(known_tolerance=0.0))
    validate_request(just_outside, policy, RequestDefaults(known_tolerance=0.1))


def test_defaults_modes_and_phase_wrapping(policy: Policy, target: np.ndarray) -> None:
    rep = validate_request(request(target, max_iterations=99), policy, DEFAULTS)
    assert (rep.mode, rep.max_iterations, rep.tolerance) == ("reproduce", 1, DEFAULTS.tolerance)
    learn = validate_request(request(target, mode=" Learn "), policy, DEFAULTS)
    assert (learn.mode, learn.max_iterations) == ("learn", DEFAULTS.max_iterations)
    custom = validate_request(request(target, mode="learn", max_iterations=3, tolerance=0.2), policy, DEFAULTS)
    assert (custom.max_iterations, custom.tolerance) == (3, 0.2)
    turned = target[4] - math.copysign(2 * math.pi, target[4])  # a turn away, within |φ| <= 2π
    shifted = validate_request(request(target, phase_zx=turned), policy, DEFAULTS)
    np.testing.assert_allclose(shifted.target, target, atol=1e-9)
    assert -math.pi < shifted.target[4] <= math.pi


# --- iterations ------------------------------------------------------------------------------
def test_reproduce_is_one_noiseless_step_without_update(policy: Policy, target: np.ndarray, plant: ExactPlant) -> None:
    before = policy.agent.actor_weights.copy(), policy.agent.critic_weights.copy()
    s = session(policy, target)
    assert s.begin_iteration()
    action = s.propose()
    np.testing.assert_allclose(action, policy.predict(target))
    it = s.record(plant.measure(action))
    assert it.sigma == 0.0 and s.state == REPRODUCED and not s.begin_iteration()
    assert it.error == pytest.approx(float(error(target, plant.measure(action), policy.amplitude_ranges)))
    np.testing.assert_array_equal(policy.agent.actor_weights, before[0])
    np.testing.assert_array_equal(policy.agent.critic_weights, before[1])
    out = s.outcome()
    assert out.success and out.iterations == 1 and out.message.startswith("reproduced")
    np.testing.assert_allclose(out.cpg_params, action)


def test_learn_stops_on_tolerance(policy: Policy, target: np.ndarray) -> None:
    s = session(policy, target, mode="learn")
    assert s.begin_iteration()
    s.propose()
    s.record(target)  # a perfect trial
    assert s.state == CONVERGED and s.outcome().success and "converged" in s.outcome().message


def test_learn_stops_on_budget_and_updates(policy: Policy, target: np.ndarray) -> None:
    before = policy.agent.critic_weights.copy()
    s = session(policy, target, mode="learn", max_iterations=3)
    far = target + np.array([0.01, 0.01, 0.0, 2.0, 2.0])
    n = 0
    while s.begin_iteration():
        s.propose()
        s.record(far)
        n += 1
    assert n == 3 and s.state == BUDGET_SPENT and s.updates == 3
    out = s.outcome()
    assert out.success and out.iterations == 3 and "budget exhausted" in out.message
    assert not np.array_equal(policy.agent.critic_weights, before)


def test_learn_improves_an_untrained_policy_on_the_exact_plant(
    policy: Policy, target: np.ndarray, plant: ExactPlant
) -> None:
    before = float(error(target, plant.measure(policy.predict(target)), policy.amplitude_ranges))
    s = session(policy, target, mode="learn", max_iterations=60, tolerance=0.02)
    sigmas, errors = [], []
    while s.begin_iteration():
        s.record(plant.measure(s.propose()))
        sigmas.append(s.last.sigma)
        errors.append(s.last.error)
    after = float(error(target, plant.measure(policy.predict(target)), policy.amplitude_ranges))
    assert after < 0.6 * before, (before, after, s.outcome().message)
    # Iteration 1 is the reproduce trial (σ = 0); then σ of the best reward so far, not the largest σ.
    best = np.minimum.accumulate(errors)
    assert sigmas[0] == 0.0
    assert sigmas[1:] == pytest.approx([s.settings.exploration.sigma(-e) for e in best[:-1]])


def test_record_checks_its_input(policy: Policy, target: np.ndarray) -> None:
    s = session(policy, target, mode="learn")
    s.begin_iteration()
    with pytest.raises(RuntimeError):
        s.record(target)
    s.propose()
    with pytest.raises(ValueError, match="finite"):
        s.record(np.full(5, np.nan))


def test_fail_ends_unsuccessfully(policy: Policy, target: np.ndarray) -> None:
    s = session(policy, target, mode="learn")
    s.begin_iteration()
    s.propose()
    s.fail("no settled features")
    out = s.outcome()
    assert s.state == FAILED and not out.success and "no settled features" in out.message
    assert not s.begin_iteration()


# --- pre-emption -----------------------------------------------------------------------------
def test_preempt_stops_at_the_next_boundary(policy: Policy, target: np.ndarray) -> None:
    s = session(policy, target, mode="learn")
    assert s.begin_iteration()
    s.propose()
    s.record(target + 0.001)
    s.propose()
    assert s.preempt("request #9")
    s.abandon_iteration()  # the in-flight trial's features never come
    assert not s.begin_iteration()
    out = s.outcome()
    assert s.state == PREEMPTED and not out.success
    assert "pre-empted by request #9 after 1 iteration" in out.message
    assert s.progress()["state"] == "pre-empted"


def test_preempting_a_finished_session_is_a_no_op(policy: Policy, target: np.ndarray) -> None:
    s = session(policy, target)
    s.begin_iteration()
    s.propose()
    s.record(target)
    assert not s.preempt()
    assert s.state == REPRODUCED


def test_slot_preempts_the_running_session(policy: Policy, target: np.ndarray) -> None:
    slot = SessionSlot()
    first, second = session(policy, target, mode="learn"), session(policy, target)
    second.request_id = 4
    assert slot.install(first) == (None, False)
    first.begin_iteration()
    old, preempted = slot.install(second)
    assert old is first and preempted and first.preempt_requested
    assert not first.begin_iteration() and "request #4" in first.outcome().message
    first.done.set()
    assert slot.current is second and slot.busy()
    second.done.set()
    assert slot.install(session(policy, target)) == (None, False)


def test_slot_waits_for_a_session_that_finished_but_is_not_released(policy: Policy, target: np.ndarray) -> None:
    slot = SessionSlot()
    first = session(policy, target)
    slot.install(first)
    first.begin_iteration()
    first.propose()
    first.record(target)  # finished; its driver still publishes the final progress
    old, preempted = slot.install(session(policy, target))
    assert old is first and not preempted


def test_preempt_from_another_thread_reaches_a_waiting_worker(policy: Policy, target: np.ndarray) -> None:
    s = session(policy, target, mode="learn", max_iterations=1000)
    waiting = threading.Event()

    def worker() -> None:
        while s.begin_iteration():
            s.propose()
            waiting.set()
            while not s.preempt_requested:  # what the node's wait loop does between polls
                threading.Event().wait(0.001)
            s.abandon_iteration()
        s.done.set()

    t = threading.Thread(target=worker)
    t.start()
    assert waiting.wait(5.0)
    assert s.preempt("request #2")
    assert s.done.wait(5.0)
    t.join(5.0)
    assert s.state == PREEMPTED and s.iterations == 0 and s.updates == 0
