"""learner_node's dead time on the realistic arm, in-process (no ROS): features taken at the CPG's
settling time + the arm's lag + one period, with estimator_node's quarter-period settledness
history, against the exact steady state and against the fixed 2 s dead time with a one-period
history (softarm_learner.graph_plant.dead_time_s, softarm_estimator.base).
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from softarm_core.layout import ArmLayout
from softarm_cpg.network import CPGConfig
from softarm_estimator.base import StreamingEstimator
from softarm_estimator.lockin import LockInEstimator
from softarm_learner.graph_plant import PlantSettings, dead_time_s
from softarm_learner.reward import amplitude_ranges, error
from softarm_learner.spaces import ActionSpace
from softarm_sim.fidelity import REALISTIC
from softarm_sim.plant import ExactPlant
from softarm_sim.step_response import samples_after_change

pytestmark = pytest.mark.unit

LAYOUT = ArmLayout.uniform(1)
COMMAND_DELAY_S = 0.1  # sim_node's command_delay_s
T_CHANGE = 4.0  # the held action runs this long first


def stamps_after_change(
    held: np.ndarray, action: np.ndarray, seed: int, estimators: dict[str, StreamingEstimator]
) -> Iterator[float]:
    """sim_node in-process: the CPG at 100 Hz settled on ``held``, then ``action``; its commands
    COMMAND_DELAY_S late into the realistic arm (lag, latency, noise, bias, quantisation); every
    tracker sample into each estimator. Yields each sample's stamp after the change, relative to it."""
    for t, sample in samples_after_change(
        held, action, LAYOUT, REALISTIC, seed, t_change=T_CHANGE, command_delay_s=COMMAND_DELAY_S
    ):
        for est in estimators.values():
            est.update(sample.stamp, sample.position)
        if t > T_CHANGE:
            yield sample.stamp - T_CHANGE


def test_the_dead_time_keeps_the_features_error_of_the_long_wait_on_the_realistic_arm() -> None:
    """The same error against the exact steady state (within 10 %) as the fixed 2 s dead time with
    a one-period history, at less arm time, for large steps and a refinement's small ones."""
    config, space, rng = CPGConfig(), ActionSpace.for_layout(LAYOUT), np.random.default_rng(5)
    exact = ExactPlant(config, LAYOUT, REALISTIC)
    ranges = amplitude_ranges(exact.measure(space.sample(300, rng)))
    arm_lag_s = PlantSettings(0, 0.8, 1.0).arm_lag_ns / 1e9
    errors: dict[str, list[float]] = {"new": [], "old": []}
    times: dict[str, list[float]] = {"new": [], "old": []}
    for k in range(12):
        held, action = space.sample(2, rng)
        if k % 2:  # a refinement's step: a tenth of the box
            action = held + 0.1 * (action - held)
        rules = {"new": dead_time_s(held, action, config) + arm_lag_s, "old": 2.0}
        estimators: dict[str, StreamingEstimator] = {
            "new": LockInEstimator(1.0, settle_history_periods=0.25),
            "old": LockInEstimator(1.0),
        }
        taken: dict[str, np.ndarray] = {}
        for stamp in stamps_after_change(held, action, k, estimators):
            for rule, est in estimators.items():
                features = est.features
                if rule not in taken and stamp >= rules[rule] and est.settledness >= 0.8 and features is not None:
                    taken[rule] = features
                    times[rule].append(stamp)
            if len(taken) == len(rules):
                break
        want = exact.measure_one(action)
        for rule, f in taken.items():
            errors[rule].append(float(error(want, f, ranges)))
    new, old = np.mean(errors["new"]), np.mean(errors["old"])
    assert new <= 1.1 * old, f"mean |R| {new:.5f} at the dead time against {old:.5f} after 2 s"
    assert np.median(times["new"]) < np.median(times["old"]) - 0.4
    assert max(times["new"]) < 2.1


def test_the_cpg_settles_at_once_on_its_own_action_and_later_after_a_larger_step() -> None:
    from softarm_cpg.network import settling_time

    config, held = CPGConfig(), np.array([0.01, 0.012, 0.008, 2.0, 4.0])
    step = np.array([0.008, -0.006, 0.004, 0.4, 0.4])
    assert settling_time(held, held, config, 1e-5, 1.0) == 0.0
    small, large = (settling_time(held, held + f * step, config, 1e-5, 1.0) for f in (0.1, 1.0))
    assert 0.0 < small < large < 1.0
    with pytest.raises(ValueError, match="two actions of one CPG"):
        settling_time(held, np.ones(7), config, 1e-5, 1.0)
