"""learner_node's ``learner/reach_target`` action: a ReachTarget goal as a request of the
:class:`~softarm_learner.request_server.RequestServer`, so a goal and a SetTarget request
pre-empt each other.

After ros2/examples ``server_single_goal.py``: a goal is validated like a request when it
arrives and rejected with the reason logged; a newly accepted goal aborts the running one; every
measured iteration is published as feedback; a cancel stops at the next iteration boundary (the
iteration in flight is dropped, as in a pre-emption), re-publishes the best action found so far,
waits for cpg_node to confirm it, and the result reports that action.
"""

from __future__ import annotations

import math
import threading

from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node

from softarm_interfaces.action import ReachTarget
from softarm_ros.contract import LEARNER_REACH_TARGET, SERVICE_QOS

from .request import Refusal
from .request_server import RequestServer, Run
from .target_session import Iteration, TargetSession


def feedback(session: TargetSession, it: Iteration) -> ReachTarget.Feedback:
    best = session.best
    return ReachTarget.Feedback(
        iteration=it.index,
        error=float(it.error),
        best_error=float(best.error if best else it.error),
        sigma=float(it.sigma),
        action=[float(v) for v in it.action],
        achieved=[float(v) for v in it.achieved],
    )


def fill_result(result: ReachTarget.Result, run: Run) -> None:
    """The finished run's outcome; after a cancel, the best action the arm was returned to."""
    out = run.session.outcome()
    result.success, result.message = out.success, out.message + run.note
    result.achieved, result.error, result.iterations, result.cpg_params = (
        out.achieved,
        out.error,
        out.iterations,
        out.cpg_params,
    )
    if run.canceled:
        best = run.session.best
        if best is not None:  # the arm is (or should be) on the best action: report that one
            result.achieved, result.error = [float(v) for v in best.achieved], float(best.error)
            result.cpg_params = [float(v) for v in best.action]
        result.message = f"canceled after {out.iterations} iteration(s): {run.held}{run.note}"


class ReachTargetAction:
    """The action server and the newest accepted goal."""

    def __init__(self, node: Node, server: RequestServer, action_size: int, group: CallbackGroup) -> None:
        self._node, self._server, self._action_size = node, server, action_size
        self._log = node.get_logger()
        self._goal_lock = threading.Lock()  # goal state changes: abort-previous vs a goal's own end
        self._goal_handle: ServerGoalHandle | None = None
        self._executing = 0  # execute callbacks that have not returned yet
        # Not destroyed explicitly (unlike ros2/examples' destroy()): jazzy's MultiThreadedExecutor
        # may still run a handler it queued before shutdown, and one that takes from a destroyed
        # server leaves "exception was never retrieved" on stderr. It goes with the process.
        self._action = ActionServer(
            node,
            ReachTarget,
            LEARNER_REACH_TARGET,
            execute_callback=self._execute,
            goal_callback=self._on_goal,
            handle_accepted_callback=self._on_accepted,
            cancel_callback=self._on_cancel,
            goal_service_qos_profile=SERVICE_QOS,
            callback_group=group,
        )

    def _on_goal(self, goal: ReachTarget.Goal) -> GoalResponse:
        """Accept or reject at arrival, by the checks a SetTarget request gets."""
        try:
            request = self._server.validate(goal)
        except Refusal as exc:
            self._log.warning(f"learner/reach_target goal rejected: {exc}")
            return GoalResponse.REJECT
        self._log.info(f"learner/reach_target goal accepted: {request.mode} {request.describe()}")
        return GoalResponse.ACCEPT

    def _on_accepted(self, goal_handle: ServerGoalHandle) -> None:
        with self._goal_lock:
            previous = self._goal_handle
            if previous is not None and previous.is_active:
                # Its session is pre-empted when this goal starts; its result follows once it stops.
                self._log.info("learner/reach_target: a new goal aborts the running one")
                previous.abort()
            self._goal_handle = goal_handle
        goal_handle.execute()

    def _on_cancel(self, _goal_handle: ServerGoalHandle) -> CancelResponse:
        # The execute callback sees the goal canceling and stops its session at the next boundary.
        self._log.info("learner/reach_target: cancel requested")
        return CancelResponse.ACCEPT

    def idle(self) -> bool:
        """No goal is being executed and each one so far has its result (rclpy sets a goal's result
        future after the execute callback returns; sending it to the client is an executor task)."""
        with self._goal_lock:
            if self._executing:
                return False
        return all(f.done() for f in list(getattr(self._action, "_result_futures", {}).values()))

    def _execute(self, goal_handle: ServerGoalHandle) -> ReachTarget.Result:
        with self._goal_lock:
            self._executing += 1
        try:
            return self._run_goal(goal_handle)
        finally:
            with self._goal_lock:
                self._executing -= 1

    def _run_goal(self, goal_handle: ServerGoalHandle) -> ReachTarget.Result:
        result = ReachTarget.Result(
            success=False, achieved=[math.nan] * 5, error=math.nan, cpg_params=[math.nan] * self._action_size
        )

        def admit() -> str:  # a goal aborted or canceled while queued must not pre-empt anything
            if goal_handle.is_cancel_requested:
                return "canceled before it started"
            return "" if goal_handle.is_active else "aborted by a newer goal before it started"

        try:
            run = self._server.start(
                goal_handle.request,
                LEARNER_REACH_TARGET,
                admit,
                lambda session, it: goal_handle.publish_feedback(feedback(session, it)),
            )
        except Refusal as exc:
            result.message = f"refused: {exc}"
            self._end(goal_handle, canceled=goal_handle.is_cancel_requested, success=False)
            return result

        def poll() -> None:
            if not goal_handle.is_active:  # aborted for a newer goal (whose start normally pre-empts it first)
                if not run.session.preempt_requested:
                    run.session.preempt("a newer goal")
            elif goal_handle.is_cancel_requested:
                self._server.cancel(run)

        self._server.wait_done(run, poll)
        fill_result(result, run)
        self._end(goal_handle, canceled=run.canceled, success=result.success)
        return result

    def _end(self, goal_handle: ServerGoalHandle, canceled: bool, success: bool) -> None:
        with self._goal_lock:
            if not goal_handle.is_active:
                return  # a newer goal aborted it already
            if canceled and goal_handle.is_cancel_requested:
                goal_handle.canceled()
            elif success:
                goal_handle.succeed()
            else:
                goal_handle.abort()
