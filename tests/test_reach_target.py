"""learner/reach_target (softarm_interfaces/action/ReachTarget) on the running simulated rig, seen
through rclpy's ActionClient (issue 9, items 1 and 6).

The graph, the trained policy, the probe and the shared learner process are tests/conftest.py's
(sim_node owning sim time at time scale 5, cpg_node, estimator_node, learner_node on use_sim_time).
Checked: feedback once per measured iteration with consistent fields, cancel (the goal ends
CANCELED on the best action, and cpg_node holds it), a new goal aborts the running one, bad goals
are rejected at acceptance with the reason logged, SetTarget and the action pre-empt each other,
and the learner's status also arrives as a DiagnosticArray on /diagnostics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from graph_support import NS, STARTUP, Probe, held_out, target_request

import helpers
from softarm_core.layout import ArmLayout

pytestmark = pytest.mark.graph

try:
    from action_msgs.msg import GoalStatus
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.action import ActionClient

    from softarm_interfaces.action import ReachTarget
    from softarm_interfaces.srv import SetTarget
    from softarm_ros.contract import action_params
except ImportError as exc:  # not a skip: these tests must run wherever the workspace is built
    pytest.fail(
        f"{exc}: build and source the workspace (bash scripts/setup_env.sh, then "
        "source .venv/bin/activate && source ros_ws/install/setup.bash)",
        pytrace=False,
    )

ACTION = f"{NS}/learner/reach_target"
RESULT_TIMEOUT = 90.0  # s wall: a few iterations of ~1 s wall each on a loaded 2-core machine
LONG = 100_000  # a learn budget no test waits for: such goals end by cancel or pre-emption


@dataclass
class Goal:
    """One sent goal: its handle, the feedback it received, its result once it has one."""

    handle: object
    feedback: list[ReachTarget.Feedback] = field(default_factory=list)
    result_future: object = None

    def result(self, probe: Probe, timeout: float = RESULT_TIMEOUT) -> tuple[int, ReachTarget.Result]:
        if self.result_future is None:
            self.result_future = self.handle.get_result_async()
        probe.spin_until(self.result_future.done, timeout, "the goal's result")
        response = self.result_future.result()
        # Feedback and result travel on different DDS entities: the last feedback may come second.
        probe.spin_until(
            lambda: len(self.feedback) >= response.result.iterations,
            5.0,
            lambda: f"{response.result.iterations} feedback messages (got {len(self.feedback)})",
        )
        return response.status, response.result


@pytest.fixture(scope="class")
def client(learner: object, probe: Probe) -> ActionClient:
    c = ActionClient(probe.node, ReachTarget, ACTION)
    probe.spin_until(c.server_is_ready, STARTUP, f"action server {ACTION}")
    yield c
    c.destroy()


def goal_of(target: np.ndarray, mode: str = "", max_iterations: int = 0, tolerance: float = 0.0) -> ReachTarget.Goal:
    ax, ay, az, pyx, pzx = (float(v) for v in target)
    return ReachTarget.Goal(
        amplitude_x=ax,
        amplitude_y=ay,
        amplitude_z=az,
        phase_yx=pyx,
        phase_zx=pzx,
        mode=mode,
        max_iterations=max_iterations,
        tolerance=tolerance,
    )


def send(probe: Probe, client: ActionClient, goal: ReachTarget.Goal) -> Goal:
    sent = Goal(handle=None)
    future = client.send_goal_async(goal, feedback_callback=lambda m: sent.feedback.append(m.feedback))
    probe.spin_until(future.done, 10.0, "the goal response")
    sent.handle = future.result()
    return sent


def ours(diagnostics: list[DiagnosticArray]) -> list[tuple[DiagnosticArray, object, dict[str, str]]]:
    """The learner's statuses of the 3-iteration request among /diagnostics messages."""
    found = []
    for msg in diagnostics:
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            if st.name == "softarm/learner_node" and values.get("max_iterations") == "3":
                found.append((msg, st, values))
    return found


def wait_feedback(probe: Probe, goal: Goal, n: int) -> None:
    probe.spin_until(
        lambda: len(goal.feedback) >= n, RESULT_TIMEOUT, lambda: f"{n} feedback messages (got {len(goal.feedback)})"
    )


def cpg_action(probe: Probe) -> np.ndarray:
    """The action cpg_node's parameters hold (m, rad)."""
    names = action_params(ArmLayout.uniform(1))
    resp = probe.call(GetParameters, f"{NS}/cpg_node/get_parameters", GetParameters.Request(names=names))
    values = np.array([v.double_value for v in resp.values])
    values[3:] = np.radians(values[3:])
    return values


def set_string_param(probe: Probe, name: str, value: str) -> None:
    req = SetParameters.Request(
        parameters=[Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value))]
    )
    resp = probe.call(SetParameters, f"{NS}/learner_node/set_parameters", req)
    assert resp.results[0].successful, resp.results[0].reason


def same_action(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    dphi = (a[3:] - b[3:] + math.pi) % (2 * math.pi) - math.pi
    return bool(np.allclose(a[:3], b[:3], atol=1e-9) and np.allclose(dphi, 0.0, atol=1e-6))


class TestReachTarget:
    """All on the one shared learner process (conftest's ``learner`` fixture)."""

    def test_feedback_once_per_iteration_and_diagnostics(
        self, learner, probe: Probe, client: ActionClient, workspace: dict[str, np.ndarray]
    ) -> None:
        diagnostics: list[DiagnosticArray] = []
        sub = probe.node.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 100)
        try:
            goal = send(probe, client, goal_of(held_out(workspace, 1)[0], "learn", max_iterations=3, tolerance=1e-9))
            assert goal.handle.accepted
            status, result = goal.result(probe)
            probe.spin_until(
                lambda: any(v.get("state") == "budget exhausted" for _, _, v in ours(diagnostics)),
                5.0,
                "the learner's final status on /diagnostics",
            )
        finally:
            probe.node.destroy_subscription(sub)
        assert status == GoalStatus.STATUS_SUCCEEDED, result.message
        assert result.success and result.message.startswith("budget exhausted") and result.iterations == 3
        fb = goal.feedback
        assert [f.iteration for f in fb] == [1, 2, 3]
        errors = [f.error for f in fb]
        assert [f.best_error for f in fb] == pytest.approx(np.minimum.accumulate(errors).tolist())
        for f in fb:
            assert len(f.action) == 5 and np.all(np.isfinite(f.action)) and f.sigma >= 0.0
            assert np.all(np.isfinite(f.achieved)) and math.isfinite(f.error)
        # learn mode tries other actions than the mean (iteration 1): CACLA with σ > 0, Broyden by its steps
        assert all(not np.array_equal(f.action, fb[0].action) for f in fb[1:])
        # The result holds what SetTarget's response would: one of these iterations, whole.
        reported = [f for f in fb if np.allclose(f.action, result.cpg_params, rtol=1e-12, atol=0.0)]
        assert len(reported) == 1, (result.cpg_params, [f.action for f in fb])
        np.testing.assert_allclose(result.achieved, reported[0].achieved, rtol=1e-12)
        assert result.error == pytest.approx(reported[0].error)
        # Item 6: the learner's status as a DiagnosticArray, stamped with the node clock (sim time).
        msg, st, values = ours(diagnostics)[-1]
        assert msg.header.stamp.sec > 0 or msg.header.stamp.nanosec > 0
        assert values["mode"] == "learn" and values["iteration"] == "3" and st.message.startswith("budget exhausted")
        for key in ("target", "error", "best_error", "sigma", "action", "achieved"):
            assert key in values

    def test_cancel_leaves_the_arm_on_the_best_action(
        self,
        learner,
        probe: Probe,
        client: ActionClient,
        procs: helpers.ProcessManager,
        workspace: dict[str, np.ndarray],
    ) -> None:
        goal = send(probe, client, goal_of(held_out(workspace, 2)[1], "learn", max_iterations=LONG, tolerance=1e-9))
        assert goal.handle.accepted
        wait_feedback(probe, goal, 3)
        cancel = goal.handle.cancel_goal_async()
        probe.spin_until(cancel.done, 10.0, "the cancel response")
        assert len(cancel.result().goals_canceling) == 1
        status, result = goal.result(probe)
        assert status == GoalStatus.STATUS_CANCELED, (status, result.message)
        assert not result.success and result.message.startswith("canceled after"), result.message
        assert "left on the best action" in result.message, result.message + procs.output(learner)
        assert result.iterations == len(goal.feedback) >= 3
        best = min(goal.feedback, key=lambda f: f.error)
        np.testing.assert_allclose(result.cpg_params, best.action, rtol=1e-12)
        np.testing.assert_allclose(result.achieved, best.achieved, rtol=1e-12)
        assert result.error == pytest.approx(best.error)
        assert f"iteration {best.iteration}," in result.message, result.message
        held = cpg_action(probe)
        assert same_action(held, best.action), (held, best.action)

    @pytest.mark.parametrize("refine", ["cacla", "broyden"])
    def test_a_learn_request_ends_on_its_best_action(
        self,
        learner,
        probe: Probe,
        client: ActionClient,
        procs: helpers.ProcessManager,
        workspace: dict[str, np.ndarray],
        refine: str,
    ) -> None:
        """Issue 8: learn mode never leaves things worse: iteration 1 is the policy's mean, the best
        error so far never rises, the result is the best iteration and cpg_node is left on it."""
        set_string_param(probe, "refine", refine)
        try:
            goal = send(probe, client, goal_of(held_out(workspace, 3)[2], "learn", max_iterations=4, tolerance=1e-9))
            assert goal.handle.accepted
            status, result = goal.result(probe)
        finally:
            set_string_param(probe, "refine", "broyden")
        assert status == GoalStatus.STATUS_SUCCEEDED and result.iterations == 4, (status, result.message)
        assert goal.feedback[0].sigma == 0.0  # the reproduce trial
        bests = [f.best_error for f in goal.feedback]
        assert bests == sorted(bests, reverse=True)  # never increases
        best = min(goal.feedback, key=lambda f: f.error)
        np.testing.assert_allclose(result.cpg_params, best.action, rtol=1e-12)
        assert result.error == pytest.approx(best.error) == pytest.approx(bests[-1])
        held = cpg_action(probe)
        assert same_action(held, best.action), (held, best.action, result.message + procs.output(learner))

    def test_refine_must_be_known(self, learner, probe: Probe) -> None:
        req = SetParameters.Request(
            parameters=[
                Parameter(
                    name="refine", value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="newton")
                )
            ]
        )
        resp = probe.call(SetParameters, f"{NS}/learner_node/set_parameters", req)
        assert not resp.results[0].successful and "cacla" in resp.results[0].reason

    def test_a_new_goal_aborts_the_running_one(
        self, learner, probe: Probe, client: ActionClient, workspace: dict[str, np.ndarray]
    ) -> None:
        first_target, second_target = held_out(workspace, 4)[2:4]
        first = send(probe, client, goal_of(first_target, "learn", max_iterations=LONG, tolerance=1e-9))
        assert first.handle.accepted
        wait_feedback(probe, first, 1)
        second = send(probe, client, goal_of(second_target))
        assert second.handle.accepted
        status, result = first.result(probe)
        assert status == GoalStatus.STATUS_ABORTED, (status, result.message)
        # (by the new goal's request, or, should the old goal see its abort first, by "a newer goal")
        assert not result.success and "pre-empted by " in result.message, result.message
        assert result.iterations >= 1
        status, result = second.result(probe)
        assert status == GoalStatus.STATUS_SUCCEEDED, result.message
        assert result.success and result.message.startswith("reproduced") and result.iterations == 1
        assert [f.iteration for f in second.feedback] == [1] and second.feedback[0].sigma == 0.0
        np.testing.assert_allclose(result.cpg_params, second.feedback[0].action, rtol=1e-12)

    @pytest.mark.parametrize(
        ("overrides", "reason"),
        [
            ({"amplitude_x": math.nan}, "finite"),
            ({"phase_zx": math.inf}, "finite"),
            ({"amplitude_y": -0.002}, ">= 0"),
            ({"amplitude_x": 0.5}, "outside what the policy knows"),
            ({"phase_yx": 90.0}, "radians, not degrees"),
            ({"mode": "dance"}, "unknown mode"),
        ],
    )
    def test_a_bad_goal_is_rejected_at_acceptance(
        self,
        learner,
        probe: Probe,
        client: ActionClient,
        procs: helpers.ProcessManager,
        workspace: dict[str, np.ndarray],
        overrides: dict,
        reason: str,
    ) -> None:
        goal = goal_of(held_out(workspace, 1)[0])
        for k, v in overrides.items():
            setattr(goal, k, v)
        logged = procs.output(learner).count("learner/reach_target goal rejected")
        sent = send(probe, client, goal)
        assert not sent.handle.accepted
        helpers.wait_for(
            lambda: procs.output(learner).count("learner/reach_target goal rejected") > logged,
            5.0,
            message=lambda: "the rejection in the learner's log",
        )
        line = [ln for ln in procs.output(learner).splitlines() if "learner/reach_target goal rejected" in ln][-1]
        assert reason in line, line
        assert learner.poll() is None

    def test_set_target_and_the_action_pre_empt_each_other(
        self, learner, probe: Probe, client: ActionClient, workspace: dict[str, np.ndarray]
    ) -> None:
        targets = held_out(workspace, 6)[4:6]
        # A SetTarget request pre-empts a running goal: the goal ends ABORTED and says by whom.
        goal = send(probe, client, goal_of(targets[0], "learn", max_iterations=LONG, tolerance=1e-9))
        assert goal.handle.accepted
        wait_feedback(probe, goal, 1)
        resp = probe.set_target(targets[1])
        assert resp.success and resp.message.startswith("reproduced") and "pre-empted request #" in resp.message, (
            resp.message
        )
        status, result = goal.result(probe)
        assert status == GoalStatus.STATUS_ABORTED and "pre-empted by request #" in result.message, result.message
        # A goal pre-empts a waiting SetTarget request.
        before = len(probe.progress)
        call = probe.call_async(
            SetTarget,
            f"{NS}/learner/set_target",
            target_request(targets[0], "learn", max_iterations=LONG, tolerance=1e-9),
        )
        probe.spin_until(
            lambda: any(
                p.get("max_iterations") == str(LONG) and p["iteration"] == "1" for p in probe.progress[before:]
            ),
            RESULT_TIMEOUT,
            "the request's first iteration",
        )
        goal = send(probe, client, goal_of(targets[1]))
        assert goal.handle.accepted
        probe.spin_until(call.done, 10.0, "the pre-empted request's response")
        assert not call.result().success and "pre-empted by request #" in call.result().message
        status, result = goal.result(probe)
        assert status == GoalStatus.STATUS_SUCCEEDED and result.success, result.message
        # And SetTarget on its own still works beside the action server.
        assert probe.set_target(targets[1]).success
