"""ROS 2 learner node: serves ``learner/set_target`` and the ``learner/reach_target`` action, and
runs the learning loop through the node graph.

The node wires ROS-free parts to topics, services and the action, and reads their settings from
its parameters (:mod:`~softarm_learner.learner_params`) per request and per trial:

* :mod:`~softarm_learner.request_server`: the one running request, pre-emption, cancel, holding
  the best action, a worker thread per request;
* :mod:`~softarm_learner.policy_store`: the policy, its file confined to ``policy_dir``;
* :mod:`~softarm_learner.graph_plant`: one trial publishes the action on ``cpg/params``, confirms
  it through ``/parameter_events`` and waits for settled ``estimator/features`` of the motion it
  makes (:mod:`~softarm_learner.motion_check` on ``joint_states``);
* :mod:`~softarm_learner.reach_target_action`: the action's goals as requests.

Threading (no executor deadlock, sim-time safe): ``learner/set_target`` and the action server are
in a ReentrantCallbackGroup: a ``wait=true`` call or a goal's execute callback blocks one executor
thread until its session ends, and a second request, goal or cancel can still come in.
``estimator/features`` and ``/parameter_events`` have a group of their own, joint_states another,
the Trigger services another, and the MultiThreadedExecutor has spare threads, so the graph's
messages and /clock keep flowing meanwhile.

Responses follow :mod:`~softarm_learner.target_session`. Learn mode refines with Broyden steps by
default (``refine``); the node's exploration h = 0.1 is half the batch experiment's because it
refines an already trained policy. On shutdown the policy is saved only if a learn request
changed it.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import ParameterEvent, ParameterType, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from softarm_core.layout import ArmLayout
from softarm_interfaces.srv import SetTarget
from softarm_ros import diagnostics
from softarm_ros.arrays import array_labels, labelled_array
from softarm_ros.contract import (
    CPG_PARAMS,
    DIAGNOSTICS,
    ESTIMATOR_FEATURES,
    JOINT_STATES,
    LEARNER_PROGRESS,
    LEARNER_REACH_TARGET,
    LEARNER_RELOAD_POLICY,
    LEARNER_SAVE_POLICY,
    LEARNER_SET_TARGET,
    PARAMETER_EVENTS,
    PARAMETER_EVENTS_QOS,
    SERVICE_QOS,
    TOPIC_QOS,
    action_params,
)
from softarm_ros.node import run_node
from softarm_ros.params import ParameterError, accept_integers_for_doubles, declare_parameters
from softarm_ros.stamps import stamp_to_nanoseconds

from .graph_plant import GraphNames, GraphPlant
from .learner_params import PARAMS, plant_settings, refine_problem, request_settings
from .policy_store import PolicyStore, confinement_roots
from .reach_target_action import ReachTargetAction
from .request import Refusal
from .request_server import RequestServer
from .target_session import SessionState, TargetSession

# Blocking wait=true calls, features, joint_states, /clock and the Trigger services must all be
# able to run at once. A wait=true call holds a thread until its session ends, but each new request
# pre-empts the running one (whose call then returns within ~POLL_S), so a burst holds threads only
# briefly; requests beyond the threads wait in the service queue (SERVICE_QOS), not lost.
EXECUTOR_THREADS = 16
JOINT_STATES_DEPTH = 200  # two periods of a 1 Hz CPG at sim_node's 100 Hz joint_states
PROGRESS_LEVEL = {
    SessionState.FAILED: diagnostics.ERROR,
    SessionState.PREEMPTED: diagnostics.WARN,
    SessionState.BUDGET_SPENT: diagnostics.WARN,
}


class LearnerNode(Node):
    def __init__(self) -> None:
        super().__init__("learner_node", namespace="softarm")
        declare_parameters(self, PARAMS)
        if why := refine_problem(self._param("refine")):
            raise ParameterError(f"parameter {why}")
        accept_integers_for_doubles(self)  # `ros2 param set ... settle_time_s 3` means 3.0
        self._layout = ArmLayout.uniform(int(self._param("modules")))
        seed = int(self._param("seed"))
        self._graph = self._connect_graph()

        explicit = str(self._param("policy_dir")).strip()
        roots = confinement_roots(explicit, (self._policy_file(), self._save_path()))
        self.get_logger().info(
            f"policy files confined to {', '.join(map(str, roots)) or 'nothing'} "
            f"(policy_dir{'' if explicit else ' unset: the start-up paths'})"
        )
        self._store = PolicyStore(roots, self._layout, self.get_logger())
        self.add_on_set_parameters_callback(self._check_parameters)
        self._store.remove_orphans((self._policy_file(), self._save_path()))
        self._store.load(self._policy_file())

        self._server = RequestServer(
            self._store,
            self.get_logger(),
            np.random.default_rng(None if seed < 0 else seed),
            measure=lambda action, session: self._measure(action, session),
            hold=lambda action, check, settle: self._graph.hold(action, plant_settings(self._param), check, settle),
            configure=lambda: request_settings(self._param),
            progress=self._publish_progress,
            alive=self.context.ok,
        )
        self._serve()

    # --- wiring --------------------------------------------------------------------------------
    def _connect_graph(self) -> GraphPlant:
        self._cpg_pub = self.create_publisher(Float64MultiArray, CPG_PARAMS, TOPIC_QOS)
        self._progress_pub = self.create_publisher(DiagnosticStatus, LEARNER_PROGRESS, TOPIC_QOS)
        # The same status as a DiagnosticArray: what rqt_robot_monitor, PlotJuggler and Foxglove parse.
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, TOPIC_QOS)
        graph_group = MutuallyExclusiveCallbackGroup()
        self._features_sub = self.create_subscription(
            Float64MultiArray, ESTIMATOR_FEATURES, self._on_features, TOPIC_QOS, callback_group=graph_group
        )
        self.create_subscription(
            ParameterEvent, PARAMETER_EVENTS, self._on_parameter_event, PARAMETER_EVENTS_QOS, callback_group=graph_group
        )
        # What the tendons do (sim_node / motor_node): the motion check's evidence. A group of its
        # own, so requests, features and /clock never wait behind it nor it behind them. The depth
        # bounds how far behind a busy executor can fall (depth / 100 Hz of sim time): keep-last
        # drops the oldest samples, so what is processed stays recent, and two periods' depth
        # lets a stalled reader catch up without a gap in the newest period. A window the samples
        # have not reached yet is waited for, never judged from older samples (motion_check), so
        # a lag costs time, not a bogus measurement.
        joints_sub = self.create_subscription(
            JointState,
            JOINT_STATES,
            self._on_joint_states,
            JOINT_STATES_DEPTH,
            callback_group=MutuallyExclusiveCallbackGroup(),
        )
        name = str(self._param("cpg_node"))
        self._cpg_fqn = name if name.startswith("/") else f"{self.get_namespace().rstrip('/')}/{name}"
        names = GraphNames(
            self._cpg_fqn, self._cpg_pub.topic_name, self._features_sub.topic_name, joints_sub.topic_name
        )
        label = self._layout.action_label
        return GraphPlant(
            self._layout,
            action_params(self._layout),
            names,
            publish=lambda action: self._cpg_pub.publish(labelled_array(action, label)),
            subscribers=self._cpg_pub.get_subscription_count,
            now_ns=lambda: self.get_clock().now().nanoseconds,
        )

    def _serve(self) -> None:
        requests = ReentrantCallbackGroup()
        admin = MutuallyExclusiveCallbackGroup()
        self.create_service(
            SetTarget, LEARNER_SET_TARGET, self._on_set_target, qos_profile=SERVICE_QOS, callback_group=requests
        )
        self._reach = ReachTargetAction(self, self._server, self._layout.action_size, requests)
        self.create_service(Trigger, LEARNER_SAVE_POLICY, self._on_save, qos_profile=SERVICE_QOS, callback_group=admin)
        self.create_service(
            Trigger, LEARNER_RELOAD_POLICY, self._on_reload, qos_profile=SERVICE_QOS, callback_group=admin
        )
        policy = f"policy {self._store.path}" if self._store.policy else "NO POLICY (requests are refused)"
        self.get_logger().info(
            f"learner_node ready with {policy} for {self._layout.describe()}; "
            f"serving {self.resolve_service_name(LEARNER_SET_TARGET)} and the action "
            f"{self.resolve_service_name(LEARNER_REACH_TARGET)}, "
            f"publishing {self._cpg_pub.topic_name} and {self._progress_pub.topic_name}, "
            f"reading {self._features_sub.topic_name} ({self._dead_time()}, "
            f"settledness >= {self._param('settle_threshold')}, "
            f"{'sim' if self._param('use_sim_time') else 'wall'} time)"
        )

    def _dead_time(self) -> str:
        fixed = float(self._param("settle_time_s"))
        if fixed > 0.0:
            return f"dead time {fixed:g} s"
        return f"dead time: the CPG's settling + arm_lag_s {float(self._param('arm_lag_s')):g} s + one period"

    # --- parameters ----------------------------------------------------------------------------
    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _policy_file(self) -> Path | None:
        value = str(self._param("policy_file")).strip()
        return Path(value).expanduser() if value else None

    def _save_path(self) -> Path | None:
        value = str(self._param("save_file")).strip()
        return Path(value).expanduser() if value else self._policy_file()

    def _check_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name == "refine" and (why := refine_problem(p.value)):
                return SetParametersResult(successful=False, reason=why)
            if p.name in ("policy_file", "save_file") and isinstance(p.value, str):
                if why := self._store.path_problem(p.value, writing=p.name == "save_file"):
                    return SetParametersResult(successful=False, reason=f"{p.name}: {why}")
        return SetParametersResult(successful=True)

    # The parts as the node's in-process tests reach them.
    _ids = property(lambda self: self._server.ids, lambda self, ids: setattr(self._server, "ids", ids))
    _slot = property(lambda self: self._server.slot)
    _policy = property(lambda self: self._store.policy)
    _dirty = property(lambda self: self._store.dirty)

    # --- services ------------------------------------------------------------------------------
    def _on_set_target(self, req: SetTarget.Request, resp: SetTarget.Response) -> SetTarget.Response:
        resp.achieved, resp.cpg_params, resp.error = [math.nan] * 5, [math.nan] * self._layout.action_size, math.nan
        try:
            run = self._server.start(req, f"{LEARNER_SET_TARGET}, wait={bool(req.wait)}")
        except Refusal as exc:
            resp.success, resp.message = False, f"refused: {exc}"
            return resp
        session = run.session
        if not session.request.wait:
            resp.success = True
            resp.message = (
                f"accepted as request #{session.request_id}{run.note}; progress on {self._progress_pub.topic_name}"
            )
            return resp
        self._server.wait_done(run)
        out = session.outcome()
        resp.success, resp.message = out.success, out.message + run.note
        resp.achieved, resp.error, resp.iterations, resp.cpg_params = (
            out.achieved,
            out.error,
            out.iterations,
            out.cpg_params,
        )
        return resp

    def _on_save(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.success, resp.message = self._store.save(self._save_path(), LEARNER_SAVE_POLICY)
        return resp

    def _on_reload(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        # The file is read and checked first, outside every lock a request needs; only the swap
        # waits for no request to run.
        resp.success, resp.message = self._store.load(
            self._policy_file(), when=lambda swap: self._server.when_idle(swap, "reloading the policy")
        )
        return resp

    # --- the graph -----------------------------------------------------------------------------
    def _measure(self, action: np.ndarray, session: TargetSession) -> np.ndarray:
        """One trial of ``session`` through the graph."""
        trial = self._graph.trial(action, plant_settings(self._param), lambda: self._server.check(session))
        # Which window counted (what an operator, or a test, compares with when the arm moved), and
        # the arm time the trial cost.
        self.get_logger().info(
            f"trial measured: features stamped {trial.stamp_ns / 1e9:.3f} s, "
            f"{(trial.stamp_ns - trial.published_ns) / 1e9:.2f} s of arm time "
            f"({(trial.confirmed_ns - trial.published_ns) / 1e9:.2f} s to cpg_node's confirmation)"
        )
        return trial.features

    def _on_features(self, msg: Float64MultiArray) -> None:
        data = np.asarray(msg.data, dtype=float)
        if not self._graph.on_features(data, array_labels(msg), self.get_clock().now().nanoseconds):
            self.get_logger().warning(
                f"ignoring {self._features_sub.topic_name} with {data.size} values "
                f"(need Ax, Ay, Az, φYX, φZX, settledness)",
                throttle_duration_sec=5.0,
            )

    def _on_parameter_event(self, msg: ParameterEvent) -> None:
        if msg.node != self._cpg_fqn:
            return
        self._graph.on_cpg_event(
            (
                (p.name, p.value.double_value)
                for p in (*msg.new_parameters, *msg.changed_parameters)
                if p.value.type == ParameterType.PARAMETER_DOUBLE
            ),
            stamp_to_nanoseconds(msg.stamp),
        )

    def _on_joint_states(self, msg: JointState) -> None:
        self._graph.on_joint_states(tuple(msg.name), msg.position, stamp_to_nanoseconds(msg.header.stamp))

    def _publish_progress(self, session: TargetSession) -> None:
        if not self.context.ok():
            return  # shutting down: nobody to tell
        values = session.progress()
        level = PROGRESS_LEVEL.get(SessionState(values["state"]), diagnostics.OK)
        array = diagnostics.diagnostics(
            self, "softarm/learner_node", "learner", level, session.outcome().message, values
        )
        try:
            self._progress_pub.publish(array.status[0])
            self._diagnostics_pub.publish(array)
        except Exception as exc:  # noqa: BLE001 - a shutdown race must not kill the worker
            self.get_logger().debug(f"progress not published: {exc!r}")

    # --- shutdown ------------------------------------------------------------------------------
    def drain(self) -> Callable[[], bool]:
        """At a stop, while the executor still runs: end the running request, so that a goal gets
        its result (sent by an executor task) before the node goes. Returns "drained"."""
        self._server.stop()
        return lambda: self._server.idle() and self._reach.idle()

    def close(self) -> None:
        """Stop a running request, then save what was learned (param save_on_shutdown)."""
        self._server.close()
        if self._store.dirty and bool(self._param("save_on_shutdown")):
            _, msg = self._store.save(self._save_path(), "shutdown")
            print(f"[learner_node] {msg}", file=sys.stderr, flush=True)


def main(args: list[str] | None = None) -> int:
    return run_node(
        LearnerNode,
        "learner_node",
        args,
        executor=lambda: MultiThreadedExecutor(num_threads=EXECUTOR_THREADS),
        drain=LearnerNode.drain,
        cleanup=LearnerNode.close,
    )


if __name__ == "__main__":
    sys.exit(main())
