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
from softarm_learner.motion_check import Verdict, measured_window, motion_problem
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
        self.feature_lag_ns = 0  # features stamped this long before now (an estimator that stopped)
        self.joint_states = True
        self.joint_lag_ns = 0  # joint_states delivered this much sim time late (a busy executor)
        # From this sim time on, one joint_states sample in 500 ms gets through (a stalled executor).
        self.joint_sparse_after: int | None = None
        self._joint_queue: list[tuple[int, list[float]]] = []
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
            sparse = self.joint_sparse_after is not None and self.now >= self.joint_sparse_after
            dropped = sparse and self.now % (500 * MS) != 0
            if (self.joint_states or self.now < 1_100 * MS) and not dropped:
                self._joint_queue.append((self.now, [by_name.get(n, 9.9) for n in self.joint_names]))
            while self._joint_queue and self._joint_queue[0][0] <= self.now - self.joint_lag_ns:
                stamp, positions = self._joint_queue.pop(0)
                self.plant.on_joint_states(self.joint_names, positions, stamp)
            if self.features and self.now % (100 * MS) == 0:
                stamp = self.now - self.feature_lag_ns
                self.plant.on_features(
                    np.array([*FEATURES, self.settledness, stamp / 1e9]), [*"abcdef", "stamp"], self.now
                )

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


def test_joint_states_that_lag_steadily_are_waited_for(graph: FakeGraph) -> None:
    graph.joint_lag_ns = 500 * MS  # newer features keep coming: the first settled ones are judged
    features = graph.plant.measure(ACTION, settings(), no_abort)
    np.testing.assert_array_equal(features, FEATURES)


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
        ("still arm", "still: the tendons do not move with the commanded amplitude"),
        # Periods with samples dropped cannot tell; the answer is what the others showed.
        ("still arm, samples dropped", "still: the tendons do not move with the commanded amplitude"),
        ("samples dropped", "still: no /softarm/joint_states covering the CPG period before the features"),
        (
            "unsettled",
            "unsettled: no settled features on /softarm/estimator/features within 0.7 s: last settledness 0.300",
        ),
        ("no estimator", "stale: no message on /softarm/estimator/features within 0.7 s"),
        ("stale features", "stale: no features on /softarm/estimator/features newer than the action's dead time"),
        ("stale joint_states", "still: /softarm/joint_states stale (newest"),
        ("CPG restarted", "parameters no longer hold the action during its measurement"),
    ],
)
def test_a_trial_without_a_measurement_fails_and_says_why(fault: str, message: str) -> None:
    graph = FakeGraph(
        cpg_alive=fault != "dead CPG",
        moving=not fault.startswith("still arm"),
        settledness=0.3 if fault == "unsettled" else 1.0,
    )
    # Sparse joint_states from the start, or from 2.5 s on (the sim clock starts at 1 s): windows
    # stamped up to 2.5 s showed the still arm, later ones cannot tell. The wait is longer so that a
    # loaded machine's slower fake clock gets past 2.5 s too.
    timeout_s = 0.7
    if "samples dropped" in fault:
        graph.joint_sparse_after = 0 if fault == "samples dropped" else 2_500 * MS
        timeout_s = 2.0
    graph.subscribers = 0 if fault == "no subscriber" else 1
    graph.features = fault != "no estimator"
    graph.feature_lag_ns = 60_000 * MS if fault == "stale features" else 0
    graph.joint_states = fault != "stale joint_states"
    graph.restart_at = graph.now + 300 * MS if fault == "CPG restarted" else None
    try:
        with pytest.raises(MeasurementFailed) as failed:
            graph.plant.measure(ACTION, settings(settle_s=0.2, timeout_s=timeout_s), no_abort)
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


def judge(history: list, amplitudes: np.ndarray, stamp_ns: int) -> tuple[str, Verdict]:
    newest, window = measured_window(history, stamp_ns, 1_000_000_000)
    return motion_problem(
        window,
        newest,
        amplitudes,
        stamp_ns=stamp_ns,
        period_ns=1_000_000_000,
        tolerance=0.3,
        joint_names=["tendon_1", "tendon_2", "tendon_3"],
        topic="joint_states",
    )


def still_after(history: list, stop_ns: int) -> list:
    """The tendons held where they were at ``stop_ns`` (a CPG killed then), samples still coming."""
    held = next(x for t, x in reversed(history) if t <= stop_ns)
    return [(t, x if t <= stop_ns else held) for t, x in history]


def test_the_window_is_the_period_ending_at_the_features_stamp() -> None:
    history = swing(ACTION[:3], 0, 3_000 * MS)
    newest, window = measured_window(history, 2_500 * MS, 1_000 * MS)
    assert newest == 3_000 * MS and window[0][0] == 1_500 * MS and window[-1][0] == 2_500 * MS
    newest, window = measured_window(history, 9_000 * MS, 1_000 * MS)  # joint_states lag the features
    assert newest == 3_000 * MS and window == []
    assert measured_window([], 1, 1) == (None, [])


def test_the_commanded_swing_passes() -> None:
    assert judge(swing(ACTION[:3], 0, 3_000 * MS), ACTION[:3], 2_900 * MS) == ("", Verdict.OK)
    assert judge(swing(ACTION[:3], 0, 5_000 * MS), ACTION[:3], 4_900 * MS) == ("", Verdict.OK)


def test_a_weaker_swing_fails_naming_the_tendons() -> None:
    problem, verdict = judge(swing(ACTION[:3] * [1.0, 0.5, 0.0], 0, 3_000 * MS), ACTION[:3], 2_900 * MS)
    assert verdict is Verdict.FAILED and problem.startswith(
        "still: the tendons do not move with the commanded amplitude"
    )
    assert "tendon_2 12.00 mm (2A = 24.00 mm), tendon_3 0.00 mm (2A = 36.00 mm)" in problem
    assert "tendon_1" not in problem


def test_joint_states_that_do_not_reach_the_features_stamp_are_waited_for_never_judged() -> None:
    # The motion before the CPG stopped (1.5 s) must not vouch for features stamped after it.
    problem, verdict = judge(swing(ACTION[:3], 0, 1_500 * MS), ACTION[:3], 2_900 * MS)
    assert verdict is Verdict.WAIT and problem.startswith(
        "still: joint_states stale (newest 1.50 s, 1.40 s before the features' 2.90 s)"
    )
    problem, verdict = judge(swing(ACTION[:3], 0, 2_899 * MS), ACTION[:3], 2_900 * MS)
    assert verdict is Verdict.WAIT and "stale" in problem
    problem, verdict = judge([], ACTION[:3], 2_900 * MS)
    assert verdict is Verdict.WAIT and "none received" in problem


def test_a_stop_before_or_inside_the_period_fails_as_still() -> None:
    history = swing(ACTION[:3], 0, 5_000 * MS)
    for stop_ns in (2_000 * MS, 3_500 * MS, 4_600 * MS, 4_850 * MS):  # an earlier period, or late in the last
        problem, verdict = judge(still_after(history, stop_ns), ACTION[:3], 4_950 * MS)
        assert verdict is Verdict.FAILED and problem.startswith("still: "), (stop_ns, problem)
    problem, _ = judge(still_after(history, 4_850 * MS), ACTION[:3], 4_950 * MS)
    assert "not moving over the last 0.10 s" in problem
    assert judge(still_after(history, 4_960 * MS), ACTION[:3], 4_950 * MS) == ("", Verdict.OK)


def test_a_slow_start_before_the_features_period_does_not_count() -> None:
    # A restarted cpg_node confirms the action before its commands reach the arm: the arm is still
    # for a while after the dead time, then moves. Features of the period after that are its motion.
    history = still_after(swing(ACTION[:3], 0, 6_000 * MS), 0)[:300] + swing(ACTION[:3], 3_010 * MS, 6_000 * MS)
    assert judge(history, ACTION[:3], 5_900 * MS) == ("", Verdict.OK)


def test_too_few_samples_cannot_show_a_period() -> None:
    sparse = swing(ACTION[:3], 0, 3_000 * MS, step_ns=300 * MS)
    problem, verdict = judge(sparse, ACTION[:3], 2_700 * MS)
    assert verdict is Verdict.UNKNOWN and "covering the CPG period before the features" in problem
    assert "4 samples over 0.90 s of 1 s" in problem


def test_a_tail_with_samples_dropped_is_not_judged_still() -> None:
    # A stalled executor dropped the last tenth's samples but one: the covered period has to do.
    history = [(t, x) for t, x in swing(ACTION[:3], 0, 3_000 * MS) if not 2_820 * MS <= t < 2_900 * MS]
    assert judge(history, ACTION[:3], 2_900 * MS) == ("", Verdict.OK)
