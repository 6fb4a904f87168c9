"""The graph as a plant without ROS: apply (publish until cpg_node confirms), wait for settled
features after the dead time, the motion check; and the motion check's pure functions.

A fake graph stands in for the nodes: a sim clock that a thread advances, a CPG that confirms
what it receives through its parameter events, tendons that swing with the confirmed amplitudes
and an estimator that reports features.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterator

import numpy as np
import pytest

from softarm_core.layout import ArmLayout
from softarm_learner.graph_plant import GraphNames, GraphPlant, PlantSettings
from softarm_learner.motion_check import motion_problem, period_window
from softarm_learner.target_session import MeasurementAborted, MeasurementFailed

pytestmark = pytest.mark.unit

LAYOUT = ArmLayout.uniform(1)
PARAMS = ["amplitude_1", "amplitude_2", "amplitude_3", "phase_21_deg", "phase_31_deg"]
NAMES = GraphNames("/softarm/cpg_node", "/softarm/cpg/params", "/softarm/estimator/features", "/softarm/joint_states")
ACTION = np.array([0.006, 0.012, 0.018, math.radians(120), math.radians(240)])
FEATURES = np.array([0.03, 0.03, 0.005, 2.5, 0.3])
TICK_NS = 10_000_000  # sim time per tick of the fake graph
MS = 1_000_000


def settings(settle_s: float = 1.2, timeout_s: float = 10.0, **kwargs) -> PlantSettings:
    return PlantSettings(settle_ns=int(settle_s * 1e9), threshold=0.8, timeout_s=timeout_s, **kwargs)


def no_abort() -> None:
    pass


class FakeGraph:
    """Sim time that advances TICK_NS every 2 ms of wall time, and the nodes on it."""

    def __init__(self, *, cpg_alive: bool = True, moving: bool = True, settledness: float = 1.0) -> None:
        self.cpg_alive, self.moving, self.settledness = cpg_alive, moving, settledness
        self.features = True
        self.subscribers = 1
        self.now = 1_000_000_000
        self.published: list[np.ndarray] = []
        self.joint_names = ("tendon_3", "other", "tendon_1", "tendon_2")  # not in tendon order
        self.restart_at: int | None = None  # sim time at which the CPG comes back on its defaults
        self._amplitudes = np.zeros(3)
        self.plant = GraphPlant(
            LAYOUT,
            PARAMS,
            NAMES,
            publish=self._publish,
            subscribers=lambda: self.subscribers,
            now_ns=lambda: self.now,
        )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _publish(self, action: np.ndarray) -> None:
        self.published.append(action.copy())
        if self.cpg_alive:
            self._amplitudes = action[:3].copy()
            values = [*action[:3], *np.degrees(action[3:])]
            self.plant.on_cpg_event(zip(PARAMS, map(float, values)))

    def _run(self) -> None:
        while not self._stop.wait(0.002):
            self.now += TICK_NS
            if self.restart_at is not None and self.now >= self.restart_at:
                self.restart_at = None
                self._amplitudes = np.zeros(3)
                self.plant.on_cpg_event(zip(PARAMS, [0.0] * 5))
            t = self.now / 1e9
            swing = self._amplitudes * np.sin(2 * math.pi * t + np.array([0.0, 2.1, 4.2])) if self.moving else 0 * t
            by_name = dict(zip(("tendon_1", "tendon_2", "tendon_3"), np.broadcast_to(swing, (3,))))
            self.plant.on_joint_states(self.joint_names, [by_name.get(n, 9.9) for n in self.joint_names], self.now)
            if self.features and self.now % (100 * MS) == 0:
                self.plant.on_features(np.array([*FEATURES, self.settledness]), [], self.now)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


@pytest.fixture
def graph() -> Iterator[FakeGraph]:
    g = FakeGraph()
    yield g
    g.stop()


def test_a_trial_gives_the_settled_features_of_the_confirmed_action(graph: FakeGraph) -> None:
    start = graph.now
    features = graph.plant.measure(ACTION, settings(), no_abort)
    np.testing.assert_array_equal(features, FEATURES)
    np.testing.assert_array_equal(graph.published[0], ACTION)
    assert graph.now - start >= 1.2e9  # not before the dead time had passed on the node clock


def test_hold_confirms_the_action_and_waits_the_dead_time(graph: FakeGraph) -> None:
    start = graph.now
    assert graph.plant.hold(ACTION, settings(settle_s=0.5), no_abort, settle=True) == "confirmed by /softarm/cpg_node"
    assert graph.now - start >= 0.5e9 and graph.plant.applies(ACTION)


def test_an_abort_gives_up_the_trial(graph: FakeGraph) -> None:
    def abort() -> None:
        raise MeasurementAborted

    with pytest.raises(MeasurementAborted):
        graph.plant.measure(ACTION, settings(), abort)


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        ("dead CPG", "/softarm/cpg_node did not confirm the action"),
        ("no subscriber", "no subscriber on /softarm/cpg/params (is cpg_node running?) within 0.7 s"),
        ("still arm", "the tendons do not move with the commanded amplitude"),
        ("unsettled", "last settledness 0.300 < settle_threshold 0.8"),
        ("no estimator", "no message on /softarm/estimator/features within 0.7 s"),
        ("CPG restarted", "parameters no longer hold the action during its measurement"),
    ],
)
def test_a_trial_without_a_measurement_fails_and_says_why(fault: str, message: str) -> None:
    graph = FakeGraph(
        cpg_alive=fault != "dead CPG", moving=fault != "still arm", settledness=0.3 if fault == "unsettled" else 1.0
    )
    graph.subscribers = 0 if fault == "no subscriber" else 1
    graph.features = fault != "no estimator"
    graph.restart_at = graph.now + 300 * MS if fault == "CPG restarted" else None
    try:
        with pytest.raises(MeasurementFailed) as failed:
            graph.plant.measure(ACTION, settings(settle_s=0.2, timeout_s=0.7), no_abort)
    finally:
        graph.stop()
    assert message in str(failed.value), str(failed.value)
    if fault == "dead CPG":
        assert len(graph.published) >= 2  # re-published while unconfirmed


def test_without_the_motion_check_a_still_arm_counts() -> None:
    graph = FakeGraph(moving=False)
    try:
        features = graph.plant.measure(ACTION, settings(settle_s=0.2, motion_check=False), no_abort)
    finally:
        graph.stop()
    np.testing.assert_array_equal(features, FEATURES)


def test_features_need_six_values_and_take_their_stamp_label() -> None:
    plant = GraphPlant(LAYOUT, PARAMS, NAMES, publish=lambda a: None, subscribers=lambda: 1, now_ns=lambda: 5)
    assert not plant.on_features(np.arange(5.0), [], 7)
    assert plant.on_features(np.array([*FEATURES, 1.0, 2.5]), ["Ax", "Ay", "Az", "pyx", "pzx", "s", "stamp"], 7)
    assert plant.applies(ACTION) is False  # nothing confirmed yet


def test_phases_are_compared_modulo_a_turn() -> None:
    plant = GraphPlant(LAYOUT, PARAMS, NAMES, publish=lambda a: None, subscribers=lambda: 1, now_ns=lambda: 5)
    plant.on_cpg_event(zip(PARAMS, [*ACTION[:3], 120.0 - 360.0, 240.0 + 360.0]))
    assert plant.applies(ACTION) and not plant.applies(ACTION, since=1)
    plant.on_cpg_event([("amplitude_1", 0.007)])
    assert not plant.applies(ACTION)


# --- the motion check's pure functions -----------------------------------------------------------
def swing(amplitudes: np.ndarray, start_ns: int, end_ns: int, step_ns: int = 10 * MS) -> list:
    return [
        (t, np.asarray(amplitudes) * np.sin(2 * math.pi * t / 1e9 + np.array([0.0, 2.1, 4.2])))
        for t in range(start_ns, end_ns + 1, step_ns)
    ]


def judge(history: list, amplitudes: np.ndarray, stamp_ns: int, settled_ns: int) -> tuple[str, bool]:
    newest, window = period_window(history, stamp_ns, 1_000_000_000)
    return motion_problem(
        window,
        newest,
        amplitudes,
        stamp_ns=stamp_ns,
        settled_ns=settled_ns,
        period_ns=1_000_000_000,
        tolerance=0.3,
        joint_names=["tendon_1", "tendon_2", "tendon_3"],
        topic="joint_states",
    )


def test_the_window_is_the_period_before_the_features_or_the_newest_sample() -> None:
    history = swing(ACTION[:3], 0, 3_000 * MS)
    newest, window = period_window(history, 2_500 * MS, 1_000 * MS)
    assert newest == 3_000 * MS and window[0][0] == 1_500 * MS and window[-1][0] == 2_500 * MS
    newest, window = period_window(history, 9_000 * MS, 1_000 * MS)  # joint_states lag the features
    assert window[0][0] == 2_000 * MS and window[-1][0] == 3_000 * MS
    assert period_window([], 1, 1) == (None, [])


def test_the_commanded_swing_passes() -> None:
    assert judge(swing(ACTION[:3], 0, 3_000 * MS), ACTION[:3], 2_900 * MS, 2_000 * MS) == ("", False)


def test_a_weaker_swing_fails_naming_the_tendons() -> None:
    problem, again = judge(swing(ACTION[:3] * [1.0, 0.5, 0.0], 0, 3_000 * MS), ACTION[:3], 2_900 * MS, 2_000 * MS)
    assert not again and problem.startswith("the tendons do not move with the commanded amplitude")
    assert "tendon_2 12.00 mm (2A = 24.00 mm), tendon_3 0.00 mm (2A = 36.00 mm)" in problem
    assert "tendon_1" not in problem


def test_joint_states_that_end_before_the_dead_time_are_judged_again_later() -> None:
    problem, again = judge(swing(ACTION[:3], 0, 1_500 * MS), ACTION[:3], 2_900 * MS, 2_000 * MS)
    assert again and "after the dead time (newest 1.40 s before the features)" in problem
    problem, again = judge([], ACTION[:3], 2_900 * MS, 2_000 * MS)
    assert again and "none received" in problem


def test_too_few_samples_cannot_show_a_period() -> None:
    sparse = swing(ACTION[:3], 0, 3_000 * MS, step_ns=300 * MS)
    problem, again = judge(sparse, ACTION[:3], 2_900 * MS, 2_000 * MS)
    assert not again and "covering a CPG period" in problem and "3 samples over 0.60 s of 1 s" in problem
