"""ROS 2 learner node: serves ``learner/set_target`` and the ``learner/reach_target`` action, and
runs CACLA through the node graph.

One iteration: publish the action on ``cpg/params``; wait ``settle_time_s`` of node-clock time
(the CPG and the arm settle in ~1 s, the estimator needs one period of the new motion); take
the first ``estimator/features`` message received after that dead time whose settledness is at
least ``settle_threshold``; reward; in learn mode a CACLA update. The request logic (validation,
stop criteria, pre-emption) is the ROS-free :mod:`softarm_learner.target_session`.

Threading (no executor deadlock, sim-time safe):

* Each accepted request runs in its own worker thread, never in an executor callback.
* ``learner/set_target`` and the action server are in a ReentrantCallbackGroup: a ``wait=true``
  call or a goal's execute callback blocks one executor thread until its session ends, and a
  second request, goal or cancel can still come in. ``estimator/features`` has a group of its
  own, the Trigger services another, and the MultiThreadedExecutor has spare threads, so features
  and /clock keep flowing meanwhile.
* Waits compare ``self.get_clock().now()`` (ROS time: with ``use_sim_time`` it follows /clock)
  and sleep on a condition variable with short wall timeouts; ``iteration_timeout_s`` is a
  wall-clock safety net for a graph that has stopped (no estimator, no /clock).

A new request pre-empts the running one: the old session is told to stop, its waiting aborts
within ~50 ms, the half-finished iteration is dropped (no update from stale features), its
progress says "pre-empted", and only then does the new request publish its first action.
A refused request (NaN, out of the workspace, ...) leaves a running one alone.

Two front ends, one start path (``_start``) and one worker loop (``_drive``): a SetTarget request
and a ReachTarget goal are the same kind of request, so either pre-empts the other. The action
(after ros2/examples ``server_single_goal.py``): a goal is validated like a request when it
arrives and rejected with the reason logged; a newly accepted goal aborts the running one; every
measured iteration is published as feedback; a cancel stops at the next iteration boundary (the
iteration in flight is dropped, as in a pre-emption), re-publishes the best action found so far,
waits for cpg_node to confirm it, and the result reports that action.

What counts as a measurement (a still arm looks settled too): cpg_node's /parameter_events must
confirm the action *after* this iteration published it (a dead CPG's last events do not count), its
parameters must still hold it when the features arrive (a restarted CPG starts from its defaults),
and, with ``motion_check``, every tendon's peak-to-peak on ``joint_states`` over a CPG period
that ends after the dead time, at the features' stamp or at the newest joint_states sample if they
lag, must be 2·A within ``motion_check_tolerance``. Otherwise the iteration
fails with a message that says which.

Robustness: every request gets an answer (a service queue of SERVICE_QOS_DEPTH, request ids and
hand-overs under one lock so the newest of simultaneous requests wins); a corrupt, non-finite or
mis-shaped policy file is refused with the reason and the node runs on without a policy; a learn
update that leaves non-finite weights is undone and fails its session. Policy files are read and
written only inside ``policy_dir`` (symlinks and ``..`` resolved; default: the directories of the
start-up ``policy_file`` and ``save_file``, which the operator chose), so a DDS peer that sets
``save_file`` cannot write elsewhere; no directory below it is created. Temporaries an interrupted
save left beside the policy files are removed at start-up.

Responses: reproduce = one noiseless step, no update; learn ends when the error is below the
tolerance or the budget is spent, and both count as success (the message says which). A learn
request's first trial explores with the largest σ = h (no reward is known yet for it); the
node's h = 0.1 is half the batch experiment's because it refines an already trained policy.
Policy saves are atomic; on shutdown the policy is saved only if a learn request changed it.
"""

from __future__ import annotations

import itertools
import math
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterEvent, ParameterType, SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_parameter_events
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from threadpoolctl import threadpool_limits

from softarm_core.atomic import remove_orphans
from softarm_core.layout import ArmLayout
from softarm_interfaces.action import ReachTarget
from softarm_interfaces.srv import SetTarget
from softarm_ros.arrays import array_labels, labelled_array
from softarm_ros.contract import action_params
from softarm_ros.node import run_node
from softarm_ros.params import Param, ParameterError, accept_integers_for_doubles, declare_parameters

from .cacla import Exploration
from .learner import REFINERS
from .policy import Policy, PolicyError
from .target_session import (
    BUDGET_SPENT,
    CONVERGED,
    FAILED,
    PREEMPTED,
    Iteration,
    LearnSettings,
    MeasurementAborted,
    MeasurementFailed,
    Refusal,
    RequestDefaults,
    RequestFields,
    SessionSlot,
    TargetSession,
    run_session,
    validate_request,
)

# docs/DESIGN.md §10: every publisher of a topic offers reliable, volatile, keep-last.
QOS = QoSProfile(
    depth=10,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
POLL_S = 0.05  # wall-clock granularity of every wait (pre-emption, clock and shutdown checks)
REPUBLISH_S = 0.5  # wall time between re-publications of an action the CPG has not confirmed
HANDOVER_TIMEOUT_S = 10.0  # a pre-empted session stops within ~POLL_S; this is a safety net
# Requests wait in DDS until an executor thread takes them; the default depth of 10 dropped all
# but 10 of a burst. Keep-last (not keep-all) so a flood is bounded in memory.
SERVICE_QOS_DEPTH = 1000
SERVICE_QOS = QoSProfile(
    depth=SERVICE_QOS_DEPTH,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
# joint_states come at 100 Hz x time_scale (500 a wall second at 5x): a queue of 10 overflows in a
# 20 ms stall of this process's executor on a loaded machine. The C++ reader keeps 500 meanwhile.
JOINT_QOS = QoSProfile(
    depth=500,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
JOINT_HISTORY = 20000  # joint_states samples kept: > one CPG period at 1 kHz x time_scale 10
DEFAULT_CPG_FREQUENCY_HZ = 1.0  # until cpg_node's frequency_hz shows on /parameter_events


PARAMS = [
    Param(
        "modules",
        1,
        "modules of the arm in series (three tendons each): a policy for another layout is refused",
        (1, 100),
        read_only=True,
    ),
    Param(
        "policy_dir",
        "",
        "the only directory policy files are read from and written to (symlinks and .. "
        "resolved; no directory below it is created); '' = the directories of policy_file and save_file as "
        "given at start-up",
        read_only=True,
    ),
    Param(
        "policy_file",
        "",
        "policy .npz loaded at start and by learner/reload_policy ('' = none, ~ expands); must lie in policy_dir",
    ),
    Param(
        "save_file",
        "",
        "where learner/save_policy and shutdown write the policy ('' = policy_file); must lie in policy_dir",
    ),
    Param("save_on_shutdown", True, "save the policy on shutdown if a learn request updated it"),
    Param(
        "settle_time_s",
        2.0,
        "dead time after publishing an action before features count, node-clock s "
        "(CPG and arm ~1 s, plus one estimator period)",
        (0.0, 600.0),
    ),
    Param("settle_threshold", 0.8, "settledness the estimator must report for features to count", (0.0, 1.0)),
    Param(
        "iteration_timeout_s",
        30.0,
        "wall-clock safety: fail a request when one iteration gets no settled "
        "features (or no CPG subscriber, or no clock) within this, s",
        (0.1, 3600.0),
    ),
    Param("default_max_iterations", 50, "learn budget of a request with max_iterations = 0", (1, 1000000)),
    Param(
        "default_tolerance", 0.05, "learning stops below this error |R| when a request says tolerance = 0", (1e-6, 5.0)
    ),
    Param("learning_rate", 0.2, "CACLA rate of critic and actors (normalised step, see cacla.py)", (1e-6, 1.0)),
    Param(
        "known_tolerance",
        0.1,
        "targets may lie this far outside the policy's workspace box, in box widths",
        (0.0, 10.0),
    ),
    Param(
        "explore_h",
        0.1,
        "exploration σ(R) = h/(1+exp(c(R+b))): h, the largest σ (unit action box); "
        "smaller than the batch experiment's 0.2 because the node refines a trained policy",
        (1e-6, 1.0),
    ),
    Param("explore_b", 0.2, "exploration bias b: σ = h/2 at error b", (1e-6, 5.0)),
    Param("explore_c", 22.0, "exploration steepness c", (1e-3, 1000.0)),
    Param("hindsight", True, "also teach the actors the achieved features as a target (see cacla.py)"),
    Param(
        "refine",
        "cacla",
        f"how learn mode refines an action: {' | '.join(REFINERS)} (cacla: CACLA's Gaussian "
        "exploration; broyden: Broyden/Levenberg-Marquardt steps in the action box from the policy's own "
        "Jacobian, no arm trials for it); every trial also teaches the policy",
    ),
    Param("seed", -1, "exploration random seed (-1 = from the OS)", (-1, 2**31 - 1), read_only=True),
    Param(
        "motion_check",
        True,
        "count features only if every tendon on joint_states moved with about the "
        "commanded amplitude over the CPG period before them (a still arm looks settled too)",
    ),
    Param(
        "motion_check_tolerance", 0.3, "allowed relative deviation of each tendon's peak-to-peak from 2·A", (0.01, 10.0)
    ),
    Param(
        "cpg_node",
        "cpg_node",
        "CPG node whose /parameter_events confirm that it applies a published action "
        "(relative to this node's namespace, or absolute)",
        read_only=True,
    ),
]


@dataclass
class _FeatureSample:
    stamp_ns: int  # data time: the message's "stamp" component, else node clock at reception
    features: np.ndarray
    settledness: float
    seq: int


@dataclass
class _Run:
    """One accepted request as its worker drives it, whichever front end started it."""

    session: TargetSession
    note: str = ""  # for the response: a pre-empted request, a capped budget
    on_iteration: Callable[[TargetSession, Iteration], None] | None = None  # after each measured iteration
    cancel: threading.Event = field(default_factory=threading.Event)  # stop, then hold the best action
    held: str = ""  # what holding the best action after a cancel did (for the result)
    worker: threading.Thread | None = None


class PolicyPathError(ValueError):
    """A policy path outside policy_dir (or a directory that would have to be created)."""


class _WeightGuard:
    """The weights before a learn update, to undo one that left them non-finite."""

    def __init__(self, policy: Any) -> None:
        agent = getattr(policy, "agent", None)
        self._arrays = [] if agent is None else [agent.actor_weights, agent.critic_weights]
        self._saved = [a.copy() for a in self._arrays]

    def snapshot(self) -> None:
        for saved, a in zip(self._saved, self._arrays):
            np.copyto(saved, a)

    def finite(self) -> bool:
        return all(bool(np.all(np.isfinite(a))) for a in self._arrays)

    def restore(self) -> None:
        for saved, a in zip(self._saved, self._arrays):
            np.copyto(a, saved)


class _GraphPlant:
    """The running graph as a plant: one trial publishes the action on cpg/params and waits for
    settled features of the motion it makes (LearnerNode._measure)."""

    def __init__(self, node: LearnerNode, session: TargetSession) -> None:
        self.node, self.session, self.layout = node, session, node._layout

    def measure_one(self, action: np.ndarray) -> np.ndarray:
        return self.node._measure(action, self.session)


class LearnerNode(Node):
    def __init__(self) -> None:
        super().__init__("learner_node", namespace="softarm")
        declare_parameters(self, PARAMS)
        if self._param("refine") not in REFINERS:
            raise ParameterError(
                f"parameter 'refine' must be one of {', '.join(REFINERS)}, got {str(self._param('refine'))[:32]!r}"
            )
        accept_integers_for_doubles(self)  # `ros2 param set ... settle_time_s 3` means 3.0
        self._layout = ArmLayout.uniform(int(self._param("modules")))
        # cpg_node's parameters that hold the action in force (amplitudes in m, phases in degrees).
        self._cpg_action_params = action_params(self._layout)
        seed = int(self._param("seed"))
        self._rng = np.random.default_rng(None if seed < 0 else seed)

        self._request_group = ReentrantCallbackGroup()
        admin_group = MutuallyExclusiveCallbackGroup()
        features_group = MutuallyExclusiveCallbackGroup()
        self._cpg_pub = self.create_publisher(Float64MultiArray, "cpg/params", QOS)
        self._progress_pub = self.create_publisher(DiagnosticStatus, "learner/progress", QOS)
        # The same status as a DiagnosticArray: what rqt_robot_monitor, PlotJuggler and Foxglove parse.
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", QOS)
        self._features_cond = threading.Condition()
        self._latest: _FeatureSample | None = None
        self._feature_seq = 0
        self._features_sub = self.create_subscription(
            Float64MultiArray, "estimator/features", self._on_features, QOS, callback_group=features_group
        )
        # Delivery check for cpg/params. A volatile sample sent while the CPG's subscription has not
        # yet matched this publisher (discovery is not symmetric: get_subscription_count() can
        # already be 1) is silently lost. cpg_node routes every accepted cpg/params message through
        # its own parameters, and ROS announces each change on /parameter_events.
        name = str(self._param("cpg_node"))
        self._cpg_fqn = name if name.startswith("/") else f"{self.get_namespace().rstrip('/')}/{name}"
        # name -> (value, event number): a confirmation counts only if it came after the publication.
        self._cpg_applied: dict[str, tuple[float, int]] = {}
        self._cpg_events = 0
        self._cpg_frequency_hz = DEFAULT_CPG_FREQUENCY_HZ
        self.create_subscription(
            ParameterEvent,
            "/parameter_events",
            self._on_parameter_event,
            qos_profile_parameter_events,
            callback_group=features_group,
        )
        # What the tendons do (sim_node / motor_node): the motion check's evidence.
        self._joints_lock = threading.Lock()
        self._joints: deque[tuple[int, np.ndarray]] = deque(maxlen=JOINT_HISTORY)
        self._joint_names = [f"tendon_{j + 1}" for j in range(self._layout.n_tendons)]
        self._joint_index: tuple[tuple[str, ...], list[int] | None] = ((), None)
        self._joints_sub = self.create_subscription(
            JointState,
            "joint_states",
            self._on_joint_states,
            JOINT_QOS,
            callback_group=MutuallyExclusiveCallbackGroup(),
        )

        self._policy: Policy | None = None
        self._policy_path: Path | None = None
        self._policy_lock = threading.Lock()  # weights: CACLA updates vs saving
        self._dirty = False  # learned since the last load/save
        self._start_lock = threading.Lock()  # serialises request hand-overs and reloads
        self._slot = SessionSlot()
        self._goal_lock = threading.Lock()  # goal state changes: abort-previous vs a goal's own end
        self._goal_handle: ServerGoalHandle | None = None  # the newest accepted ReachTarget goal
        self._ids = itertools.count(1)
        self._stopping = threading.Event()
        self._policy_roots = self._start_up_roots()
        self.add_on_set_parameters_callback(self._check_policy_paths)
        self._remove_orphans()
        self._load_policy()

        self.create_service(
            SetTarget,
            "learner/set_target",
            self._on_set_target,
            qos_profile=SERVICE_QOS,
            callback_group=self._request_group,
        )
        # Not destroyed explicitly (unlike ros2/examples' destroy()): jazzy's MultiThreadedExecutor
        # may still run a handler it queued before shutdown, and one that takes from a destroyed
        # server leaves "exception was never retrieved" on stderr. It goes with the process.
        self._reach_server = ActionServer(
            self,
            ReachTarget,
            "learner/reach_target",
            execute_callback=self._execute_goal,
            goal_callback=self._on_goal,
            handle_accepted_callback=self._on_goal_accepted,
            cancel_callback=self._on_cancel,
            goal_service_qos_profile=SERVICE_QOS,
            callback_group=self._request_group,
        )
        self.create_service(
            Trigger, "learner/save_policy", self._on_save, qos_profile=SERVICE_QOS, callback_group=admin_group
        )
        self.create_service(
            Trigger, "learner/reload_policy", self._on_reload, qos_profile=SERVICE_QOS, callback_group=admin_group
        )
        policy = f"policy {self._policy_path}" if self._policy else "NO POLICY (requests are refused)"
        self.get_logger().info(
            f"learner_node ready with {policy} for {self._layout.describe()}; "
            f"serving {self.resolve_service_name('learner/set_target')} and the action "
            f"{self.resolve_service_name('learner/reach_target')}, "
            f"publishing {self._cpg_pub.topic_name} and {self._progress_pub.topic_name}, "
            f"reading {self._features_sub.topic_name} (settle {self._param('settle_time_s')} s, "
            f"settledness >= {self._param('settle_threshold')}, "
            f"{'sim' if self._param('use_sim_time') else 'wall'} time)"
        )

    # --- parameters and policy file --------------------------------------------------------
    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _policy_file(self) -> Path | None:
        value = str(self._param("policy_file")).strip()
        return Path(value).expanduser() if value else None

    def _save_path(self) -> Path | None:
        value = str(self._param("save_file")).strip()
        return Path(value).expanduser() if value else self._policy_file()

    # --- policy_dir: where policy files may be read and written ------------------------------
    def _start_up_roots(self) -> list[Path]:
        explicit = str(self._param("policy_dir")).strip()
        if explicit:
            roots = [Path(os.path.realpath(Path(explicit).expanduser()))]
        else:  # the operator's start-up choice is trusted; later changes by DDS peers are not
            roots = []
            for p in (self._policy_file(), self._save_path()):
                if p is not None and (root := Path(os.path.realpath(p)).parent) not in roots:
                    roots.append(root)
        self.get_logger().info(
            f"policy files confined to {', '.join(map(str, roots)) or 'nothing'} "
            f"(policy_dir{'' if explicit else ' unset: the start-up paths'})"
        )
        return roots

    def _confine(self, path: Path) -> Path:
        """``path`` with symlinks and .. resolved; PolicyPathError unless it lies inside policy_dir."""
        resolved = Path(os.path.realpath(path.expanduser()))
        if not any(resolved != root and resolved.is_relative_to(root) for root in self._policy_roots):
            where = ", ".join(map(str, self._policy_roots)) or "nowhere (policy_file was empty at start-up)"
            raise PolicyPathError(f"{path} (resolved {resolved}) is outside policy_dir {where}")
        return resolved

    def _check_policy_paths(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name == "refine" and p.value not in REFINERS:
                return SetParametersResult(
                    successful=False, reason=f"refine must be one of {', '.join(REFINERS)}, got {str(p.value)[:32]!r}"
                )
            if p.name in ("policy_file", "save_file") and isinstance(p.value, str) and p.value.strip():
                try:
                    self._confine(Path(p.value.strip()))
                except PolicyPathError as exc:
                    return SetParametersResult(successful=False, reason=f"{p.name}: {exc}")
        return SetParametersResult(successful=True)

    def _remove_orphans(self) -> None:
        """Temporaries an interrupted (killed) save left beside the policy files."""
        for path in {self._policy_file(), self._save_path()} - {None}:
            try:
                resolved = self._confine(path)
            except PolicyPathError:
                continue
            for orphan in remove_orphans(resolved):
                self.get_logger().warning(f"removed {orphan}: a temporary left by an interrupted policy save")

    def _load_policy(self) -> tuple[bool, str]:
        """(Re)load ``policy_file``. On failure the node keeps what it had (possibly nothing)."""
        path = self._policy_file()
        if path is None:
            msg = "parameter policy_file is empty: no policy loaded (set it, then call learner/reload_policy)"
            self.get_logger().error(msg)
            return False, msg
        try:
            try:
                policy = Policy.load(self._confine(path))
                policy.check_layout(self._layout)
            except PolicyError:
                raise
            except PolicyPathError as exc:
                raise PolicyError(str(exc)) from exc
            except ValueError as exc:
                raise PolicyError(f"{path}: {exc} (parameter modules = {self._layout.n_modules})") from exc
            except Exception as exc:  # noqa: BLE001 - a file's content must never stop the node
                raise PolicyError(f"{path} cannot be read as a policy: {exc!r}") from exc
        except PolicyError as exc:
            keep = "keeping the previous policy" if self._policy else "no policy loaded, requests are refused"
            msg = f"cannot load policy: {exc} ({keep}; fix it, then call learner/reload_policy)"
            self.get_logger().error(msg)
            return False, msg
        with self._policy_lock:
            discarded = self._dirty
            self._policy, self._policy_path, self._dirty = policy, path, False
        enc = policy.agent.encoder
        msg = f"loaded policy {path}: {enc.size} RBF features ({enc.centers}/dim), metadata {policy.metadata}" + (
            "; unsaved learning discarded" if discarded else ""
        )
        self.get_logger().info(msg)
        return True, msg

    def _save_policy(self, why: str) -> tuple[bool, str]:
        path = self._save_path()
        with self._policy_lock:
            policy = self._policy
            if policy is None:
                return False, "no policy loaded: nothing to save"
            if path is None:
                return False, "parameters save_file and policy_file are both empty: nowhere to save"
            try:
                target = self._confine(path)
                if not target.parent.is_dir():
                    if target.parent not in self._policy_roots:
                        raise PolicyPathError(
                            f"directory {target.parent} does not exist (learner_node creates "
                            f"no directories below policy_dir)"
                        )
                    target.parent.mkdir(parents=True, exist_ok=True)  # the configured root itself
                policy.save(target)  # atomic: a crash leaves the previous file intact
            except (OSError, ValueError) as exc:  # PolicyPathError, PolicyError (non-finite weights)
                msg = f"saving the policy to {path} failed: {exc}"
                self.get_logger().error(msg)
                return False, msg
            self._dirty = False
        msg = f"saved policy to {path} ({why})"
        self.get_logger().info(msg)
        return True, msg

    # --- requests: one start path for both front ends -------------------------------------------
    def _defaults(self) -> RequestDefaults:
        return RequestDefaults(
            int(self._param("default_max_iterations")),
            float(self._param("default_tolerance")),
            float(self._param("known_tolerance")),
        )

    def _start(
        self,
        fields: RequestFields,
        origin: str,
        admit: Callable[[], str] | None = None,
        on_iteration: Callable[[TargetSession, Iteration], None] | None = None,
    ) -> _Run:
        """Validate ``fields``, pre-empt the running request, wait until it lets go, and start a worker
        on the new one. Raises :class:`Refusal` (logged), also when ``admit()`` names a reason: it is
        asked under the start lock, so nothing can be installed between its answer and this start."""
        with self._start_lock:
            # Numbered under the lock: among simultaneous requests the highest id is installed last and wins.
            rid = next(self._ids)
            try:
                request = validate_request(fields, self._policy, self._defaults())
                if admit is not None and (why := admit()):
                    raise Refusal(why)
            except Refusal as exc:
                self.get_logger().warning(f"request #{rid} ({origin}) refused: {exc}")
                raise
            settings = LearnSettings(
                rate=float(self._param("learning_rate")),
                exploration=Exploration(
                    float(self._param("explore_h")), float(self._param("explore_b")), float(self._param("explore_c"))
                ),
                hindsight=bool(self._param("hindsight")),
                refine=str(self._param("refine")),
            )
            run = _Run(TargetSession(request, self._policy, settings, self._rng, rid), on_iteration=on_iteration)
            old, preempted = self._slot.install(run.session)
            if old is not None:
                if preempted:
                    self.get_logger().info(
                        f"request #{rid} pre-empts request #{old.request_id}; waiting for it to stop"
                    )
                # Never two sessions publishing cpg/params: the old one lets go within ~POLL_S.
                if not old.done.wait(HANDOVER_TIMEOUT_S):
                    self.get_logger().error(
                        f"request #{old.request_id} did not stop within "
                        f"{HANDOVER_TIMEOUT_S:g} s; starting #{rid} anyway"
                    )
            budget = (
                "1 step"
                if request.mode == "reproduce"
                else (f"<= {request.max_iterations} iterations, tolerance {request.tolerance:g}")
            )
            self.get_logger().info(f"request #{rid}: {request.mode} {request.describe()} ({budget}, {origin})")
            run.worker = threading.Thread(target=self._drive, args=(run,), name=f"learner-request-{rid}", daemon=True)
            run.worker.start()
        run.note = f"; pre-empted request #{old.request_id}" if old is not None and preempted else ""
        run.note += "".join(f"; {n}" for n in request.notes)
        if request.notes:
            self.get_logger().warning(f"request #{rid}: {'; '.join(request.notes)}")
        return run

    def _wait_done(self, run: _Run, poll: Callable[[], None] | None = None) -> None:
        """Block (an executor thread of the reentrant group) until ``run``'s worker lets go of it."""
        while not run.session.done.wait(POLL_S):
            if poll is not None:
                poll()
            if not self.context.ok() or run.worker is None or not run.worker.is_alive():
                break

    # --- learner/set_target ------------------------------------------------------------------
    def _on_set_target(self, req: SetTarget.Request, resp: SetTarget.Response) -> SetTarget.Response:
        resp.achieved, resp.cpg_params, resp.error = [math.nan] * 5, [math.nan] * self._layout.action_size, math.nan
        try:
            run = self._start(req, f"learner/set_target, wait={bool(req.wait)}")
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
        self._wait_done(run)
        out = session.outcome()
        resp.success, resp.message = out.success, out.message + run.note
        resp.achieved, resp.error, resp.iterations, resp.cpg_params = (
            out.achieved,
            out.error,
            out.iterations,
            out.cpg_params,
        )
        return resp

    # --- learner/reach_target ------------------------------------------------------------------
    def _on_goal(self, goal: ReachTarget.Goal) -> GoalResponse:
        """Accept or reject at arrival, by the checks a SetTarget request gets."""
        try:
            request = validate_request(goal, self._policy, self._defaults())
        except Refusal as exc:
            self.get_logger().warning(f"learner/reach_target goal rejected: {exc}")
            return GoalResponse.REJECT
        self.get_logger().info(f"learner/reach_target goal accepted: {request.mode} {request.describe()}")
        return GoalResponse.ACCEPT

    def _on_goal_accepted(self, goal_handle: ServerGoalHandle) -> None:
        with self._goal_lock:
            previous = self._goal_handle
            if previous is not None and previous.is_active:
                # Its session is pre-empted when this goal starts; its result follows once it stops.
                self.get_logger().info("learner/reach_target: a new goal aborts the running one")
                previous.abort()
            self._goal_handle = goal_handle
        goal_handle.execute()

    def _on_cancel(self, _goal_handle: ServerGoalHandle) -> CancelResponse:
        # The execute callback sees the goal canceling and stops its session at the next boundary.
        self.get_logger().info("learner/reach_target: cancel requested")
        return CancelResponse.ACCEPT

    def _execute_goal(self, goal_handle: ServerGoalHandle) -> ReachTarget.Result:
        result = ReachTarget.Result(
            success=False, achieved=[math.nan] * 5, error=math.nan, cpg_params=[math.nan] * self._layout.action_size
        )

        def admit() -> str:  # a goal aborted or canceled while queued must not pre-empt anything
            if goal_handle.is_cancel_requested:
                return "canceled before it started"
            return "" if goal_handle.is_active else "aborted by a newer goal before it started"

        def feedback(session: TargetSession, it: Iteration) -> None:
            best = session.best
            goal_handle.publish_feedback(
                ReachTarget.Feedback(
                    iteration=it.index,
                    error=float(it.error),
                    best_error=float(best.error if best else it.error),
                    sigma=float(it.sigma),
                    action=[float(v) for v in it.action],
                    achieved=[float(v) for v in it.achieved],
                )
            )

        try:
            run = self._start(goal_handle.request, "learner/reach_target", admit, feedback)
        except Refusal as exc:
            result.message = f"refused: {exc}"
            self._end_goal(goal_handle, canceled=goal_handle.is_cancel_requested, success=False)
            return result
        session = run.session

        def poll() -> None:
            if not goal_handle.is_active:  # aborted for a newer goal (whose start normally pre-empts it first)
                if not session.preempt_requested:
                    session.preempt("a newer goal")
            elif goal_handle.is_cancel_requested and not run.cancel.is_set() and not session.preempt_requested:
                run.cancel.set()  # before preempt: the worker reads it once the session has stopped
                session.preempt("a cancel request")

        self._wait_done(run, poll)
        out = session.outcome()
        canceled = run.cancel.is_set() and session.state == PREEMPTED
        result.success, result.message = out.success, out.message + run.note
        result.achieved, result.error, result.iterations, result.cpg_params = (
            out.achieved,
            out.error,
            out.iterations,
            out.cpg_params,
        )
        if canceled:
            best = session.best
            if best is not None:  # the arm is (or should be) on the best action: report that one
                result.achieved, result.error = [float(v) for v in best.achieved], float(best.error)
                result.cpg_params = [float(v) for v in best.action]
            result.message = f"canceled after {out.iterations} iteration(s): {run.held}{run.note}"
        self._end_goal(goal_handle, canceled=canceled, success=out.success)
        return result

    def _end_goal(self, goal_handle: ServerGoalHandle, canceled: bool, success: bool) -> None:
        with self._goal_lock:
            if not goal_handle.is_active:
                return  # a newer goal aborted it already
            if canceled and goal_handle.is_cancel_requested:
                goal_handle.canceled()
            elif success:
                goal_handle.succeed()
            else:
                goal_handle.abort()

    # --- services --------------------------------------------------------------------------
    def _on_save(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.success, resp.message = self._save_policy("learner/save_policy")
        return resp

    def _on_reload(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        with self._start_lock:
            current = self._slot.current
            if self._slot.busy() and current is not None:
                resp.success = False
                resp.message = (
                    f"request #{current.request_id} is running: wait for it (or pre-empt it with a "
                    f"reproduce request) before reloading the policy"
                )
                return resp
            resp.success, resp.message = self._load_policy()
        return resp

    # --- the graph -------------------------------------------------------------------------
    def _on_features(self, msg: Float64MultiArray) -> None:
        data = np.asarray(msg.data, dtype=float)
        if data.size < 6:
            self.get_logger().warning(
                f"ignoring {self._features_sub.topic_name} with {data.size} values "
                f"(need Ax, Ay, Az, φYX, φZX, settledness)",
                throttle_duration_sec=5.0,
            )
            return
        stamp = self.get_clock().now().nanoseconds
        # Float64MultiArray has no header: receipt time stands in for the data time unless the
        # estimator appends a component labelled "stamp" (s, the newest pose's stamp). A lagging
        # estimator makes receipt time too late: features of the previous action would pass.
        labels = array_labels(msg)
        k = labels.index("stamp") if "stamp" in labels else -1
        if 0 <= k < data.size and math.isfinite(data[k]):
            stamp = int(round(data[k] * 1e9))
        with self._features_cond:
            self._feature_seq += 1
            self._latest = _FeatureSample(stamp, data[:5].copy(), float(data[5]), self._feature_seq)
            self._features_cond.notify_all()

    def _on_parameter_event(self, msg: ParameterEvent) -> None:
        if msg.node != self._cpg_fqn:
            return
        self._cpg_events += 1
        for p in (*msg.new_parameters, *msg.changed_parameters):
            if p.value.type != ParameterType.PARAMETER_DOUBLE:
                continue
            if p.name in self._cpg_action_params:
                self._cpg_applied[p.name] = (p.value.double_value, self._cpg_events)
            elif p.name == "frequency_hz" and p.value.double_value > 0.0:
                self._cpg_frequency_hz = p.value.double_value

    def _on_joint_states(self, msg: JointState) -> None:
        # Not softarm_ros.joint_state.ordered: at 10x sim time this runs ~1000 times a wall second,
        # and the cached name index keeps it cheap (with ordered, the motion check's window lost
        # coverage in 2 of 6 loaded runs, against 0 of 3 with this).
        names = tuple(msg.name)
        cached_names, index = self._joint_index
        if names != cached_names:
            index = [names.index(j) for j in self._joint_names] if set(self._joint_names) <= set(names) else None
            self._joint_index = (names, index)
        if index is None or len(msg.position) < len(names):
            return
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec or self._now_ns()
        position = np.asarray(msg.position, dtype=float)[index]
        with self._joints_lock:
            self._joints.append((stamp, position))

    def _cpg_applies(self, action: np.ndarray, since: int = -1) -> bool:
        """Whether the CPG's parameters hold ``action`` (phases compared modulo a turn), each as
        announced by an event numbered above ``since``."""
        applied, names, n = self._cpg_applied, self._cpg_action_params, self._layout.n_tendons
        if any(name not in applied or applied[name][1] <= since for name in names):
            return False
        amp_ok = all(abs(applied[name][0] - a) <= 1e-9 for name, a in zip(names[:n], action[:n]))
        phase_ok = all(
            abs((applied[name][0] - math.degrees(a) + 180.0) % 360.0 - 180.0) <= 1e-6
            for name, a in zip(names[n:], action[n:])
        )
        return amp_ok and phase_ok

    def _motion_problem(self, action: np.ndarray, stamp_ns: int, settled_ns: int) -> tuple[str, bool]:
        """Why the tendons' motion over one CPG period is not ``action``'s ('' = it is), and whether
        to judge the same features again later (joint_states have not yet reached ``settled_ns``).

        The period judged ends at the features' stamp, or at the newest joint_states sample if that
        is older: a loaded machine delivers joint_states late, and any period that ends after the
        dead time (``settled_ns``) shows the motion the settled features describe."""
        if not bool(self._param("motion_check")):
            return "", False
        tol = float(self._param("motion_check_tolerance"))
        period_ns = int(1e9 / self._cpg_frequency_hz)
        topic = self._joints_sub.topic_name
        window: list[tuple[int, np.ndarray]] = []
        # From the newest back: a pass over the whole history held the lock for milliseconds per
        # check, long enough for the joint_states callback to drop samples and fail the next check.
        with self._joints_lock:
            newest = self._joints[-1][0] if self._joints else None
            end = stamp_ns if newest is None else min(stamp_ns, newest)
            for t, x in reversed(self._joints):
                if t < end - period_ns:
                    break
                if t <= end:
                    window.append((t, x))
        window.reverse()
        if newest is None or newest < settled_ns:
            lag = "none received" if newest is None else f"newest {(stamp_ns - newest) / 1e9:.2f} s before the features"
            return (
                f"no {topic} after the dead time ({lag}): the motion cannot be checked (is sim_node or "
                f"motor_node running? motion_check false skips it)"
            ), True
        span = window[-1][0] - window[0][0] if window else 0
        if len(window) < 5 or span < 0.8 * period_ns:
            return (
                f"no {topic} covering a CPG period before the features ({len(window)} samples over "
                f"{span / 1e9:.2f} s of {period_ns / 1e9:g} s): the motion cannot be checked (samples "
                f"dropped? motion_check false skips it)"
            ), False
        x = np.array([x for _, x in window])
        ptp = x.max(axis=0) - x.min(axis=0)
        want = 2.0 * np.asarray(action[: self._layout.n_tendons])
        bad = [j for j in range(len(want)) if abs(ptp[j] - want[j]) > tol * want[j]]
        if not bad:
            return "", False
        what = ", ".join(f"{self._joint_names[j]} {ptp[j] * 1e3:.2f} mm (2A = {want[j] * 1e3:.2f} mm)" for j in bad[:4])
        return (
            f"the tendons do not move with the commanded amplitude: peak-to-peak over "
            f"{period_ns / 1e9:g} s {what}, tolerance {tol:.0%} (arm still, CPG not driving it, or "
            f"another action running)"
        ), False

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _check_abort(self, session: TargetSession) -> None:
        if session.preempt_requested or self._stopping.is_set() or not self.context.ok():
            raise MeasurementAborted

    def _apply(self, action: np.ndarray, check: Callable[[], None], deadline: float, timeout: float) -> None:
        """Publish ``action`` on cpg/params until cpg_node's /parameter_events confirm it. ``check``
        raises MeasurementAborted to give up; MeasurementFailed after ``deadline`` (monotonic)."""

        def wait_until(ready: Any, what: str) -> None:
            while not ready():
                check()
                if time.monotonic() > deadline:
                    raise MeasurementFailed(f"{what} within {timeout:g} s")
                time.sleep(POLL_S)

        # A volatile message published before the CPG's subscription matched would be lost.
        wait_until(
            lambda: self._cpg_pub.get_subscription_count() > 0,
            f"no subscriber on {self._cpg_pub.topic_name} (is cpg_node running?)",
        )
        # With use_sim_time the clock reads 0 until the first /clock message.
        wait_until(lambda: self._now_ns() > 0, "node clock still at 0 (use_sim_time is true: is /clock published?)")

        msg = labelled_array(action, self._layout.action_label)
        published_after = self._cpg_events  # a confirmation must come after this publication
        self._cpg_pub.publish(msg)
        last_sent = time.monotonic()

        def applied() -> bool:
            nonlocal last_sent
            if self._cpg_applies(action, since=published_after):
                return True
            if time.monotonic() - last_sent > REPUBLISH_S:  # lost or not yet matched: send again
                self._cpg_pub.publish(msg)
                last_sent = time.monotonic()
            return False

        wait_until(
            applied,
            f"{self._cpg_fqn} did not confirm the action {np.round(action, 5).tolist()} "
            f"(no matching /parameter_events since it was published: is cpg_node running?)",
        )

    def _measure(self, action: np.ndarray, session: TargetSession) -> np.ndarray:
        """Publish ``action``, then wait for settled features of the motion it makes."""
        settle_ns = int(float(self._param("settle_time_s")) * 1e9)
        threshold = float(self._param("settle_threshold"))
        timeout = float(self._param("iteration_timeout_s"))
        deadline = time.monotonic() + timeout
        self._apply(action, lambda: self._check_abort(session), deadline, timeout)
        # The dead time starts when the CPG is known to run the action, not when it was sent.
        with self._features_cond:
            seq0 = self._feature_seq
        t_pub = self._now_ns()
        motion = ""  # why the latest settled features were not this action's motion
        with self._features_cond:
            while True:
                self._check_abort(session)
                if not self._cpg_applies(action):
                    raise MeasurementFailed(
                        f"{self._cpg_fqn}'s parameters no longer hold the action during its "
                        f"measurement (cpg_node restarted, or another cpg/params publisher)"
                    )
                now = self._now_ns()
                if now < t_pub:  # the clock jumped back (sim reset, bag loop): restart the dead time
                    t_pub, seq0 = now, self._feature_seq
                s = self._latest
                if (
                    s is not None
                    and s.seq > seq0
                    and s.stamp_ns >= t_pub + settle_ns
                    and s.settledness >= threshold
                    and np.all(np.isfinite(s.features))
                ):
                    motion, again = self._motion_problem(action, s.stamp_ns, t_pub + settle_ns)
                    if not motion:
                        return s.features.copy()
                    if not again:
                        seq0 = s.seq  # judge the next sample
                if time.monotonic() > deadline:
                    raise MeasurementFailed(
                        f"{motion} (within {timeout:g} s)"
                        if motion
                        else self._describe_wait(s, seq0, t_pub, settle_ns, threshold, timeout)
                    )
                self._features_cond.wait(POLL_S)

    def _describe_wait(
        self, s: _FeatureSample | None, seq0: int, t_pub: int, settle_ns: int, threshold: float, timeout: float
    ) -> str:
        topic = self._features_sub.topic_name
        waited = (self._now_ns() - t_pub) / 1e9
        if s is None or s.seq <= seq0:
            return f"no message on {topic} within {timeout:g} s (is estimator_node running?)"
        if waited * 1e9 < settle_ns:
            return (
                f"node clock advanced only {waited:.2f} s of the {settle_ns / 1e9:g} s dead time within "
                f"{timeout:g} s wall (sim time stalled, or settle_time_s too long for iteration_timeout_s?)"
            )
        return (
            f"no settled features on {topic} within {timeout:g} s: last settledness {s.settledness:.3f} "
            f"< settle_threshold {threshold:g}"
        )

    def _drive(self, run: _Run) -> None:
        """Worker thread: run the session's iterations through the graph (the same loop as the batch
        experiment: target_session.run_session, with the graph as the plant); after a cancel, hold
        the best action."""
        session = run.session
        rid, log = session.request_id, self.get_logger()
        learn = session.request.mode == "learn"
        guard = _WeightGuard(session.policy) if learn else None

        def before_measure(s: TargetSession) -> None:
            if guard is not None:
                with self._policy_lock:
                    guard.snapshot()
            self._publish_progress(s)

        def after_record(s: TargetSession, it: Iteration) -> None:
            if guard is not None:
                with self._policy_lock:
                    bad = not guard.finite()
                    if bad:
                        guard.restore()
                if bad:  # an overflow must neither steer the arm nor be saved
                    s.fail(
                        f"iteration {it.index}'s update made the policy's weights non-finite; they are restored "
                        f"to before it",
                        even_if_finished=True,
                    )
                    log.error(f"request #{rid}: update gave non-finite weights (error {it.error:.4g}); undone")
                    return
            self._dirty = self._dirty or s.updates > 0
            log.info(
                f"request #{rid} {s.request.mode} iteration {it.index}/{s.request.max_iterations}: "
                f"error {it.error:.4f} σ {it.sigma:.3g} action {np.round(it.action, 5).tolist()}"
            )
            self._publish_progress(s)
            if run.on_iteration is not None:
                try:
                    run.on_iteration(s, it)
                except Exception as exc:  # noqa: BLE001 - a front end's failure must not stop the session
                    log.warning(f"request #{rid}: iteration {it.index} not reported: {exc!r}")

        try:
            with threadpool_limits(limits=1):  # tiny vector ops: BLAS threads only cost here
                run_session(
                    session,
                    _GraphPlant(self, session),
                    self._policy_lock,
                    before_measure=before_measure,
                    after_record=after_record,
                )
        except Exception as exc:  # noqa: BLE001 - a worker must never die silently
            log.error(f"request #{rid}: internal error: {exc!r}")
            session.fail(f"internal error: {exc!r}")
        finally:
            try:
                session.fail("stopped")  # no-op unless something left it unfinished
                if run.cancel.is_set() and session.state == PREEMPTED:
                    run.held = self._hold_best(session)
                    log.info(f"request #{rid} canceled: {run.held}")
                elif learn and session.state in (CONVERGED, BUDGET_SPENT) and session.best is not session.last:
                    # A learn request never leaves the arm worse than the best it found, and answers
                    # once the arm runs it steadily (the same dead time as an iteration's).
                    run.held = self._hold_best(session, settle=True)
                    run.note += f"; {run.held}"
                    log.info(f"request #{rid}: {run.held}")
                self._publish_progress(session)
                done = f"request #{rid} done: {session.outcome().message}"
                # (one severity per call site: rclpy refuses a call whose severity changes)
                if session.state == FAILED:
                    log.error(done)
                else:
                    log.info(done)
            finally:
                session.done.set()  # whatever happened above, nobody may wait for it forever

    def _hold_best(self, session: TargetSession, settle: bool = False) -> str:
        """After a cancel or a learn request whose last trial was not its best: re-publish the best
        action and wait for cpg_node to confirm it (and, with ``settle``, for the dead time
        settle_time_s after that). Gives up when a newer request takes over."""
        best = session.best
        if best is None:
            return "no iteration was measured, so there is no best action to return to"
        where = f"the best action (iteration {best.index}, error {best.error:.4f})"

        def check() -> None:
            if self._slot.current is not session or self._stopping.is_set() or not self.context.ok():
                raise MeasurementAborted

        timeout = float(self._param("iteration_timeout_s"))
        deadline = time.monotonic() + timeout
        try:
            self._apply(best.action, check, deadline, timeout)
            if settle:
                t_confirmed, dead_ns = self._now_ns(), int(float(self._param("settle_time_s")) * 1e9)
                while t_confirmed <= self._now_ns() < t_confirmed + dead_ns:  # (a clock jump back ends it)
                    check()
                    if time.monotonic() > deadline:
                        raise MeasurementFailed(f"the node clock did not advance the dead time within {timeout:g} s")
                    time.sleep(POLL_S)
        except MeasurementAborted:
            return f"a newer request took over before {where} was back on the arm"
        except MeasurementFailed as exc:
            return f"could not return the arm to {where}: {exc}"
        return f"the arm is left on {where}, confirmed by {self._cpg_fqn}"

    def _publish_progress(self, session: TargetSession) -> None:
        values = session.progress()
        state = values["state"]
        level = {
            FAILED: DiagnosticStatus.ERROR,
            PREEMPTED: DiagnosticStatus.WARN,
            BUDGET_SPENT: DiagnosticStatus.WARN,
        }.get(state, DiagnosticStatus.OK)
        status = DiagnosticStatus(
            level=level,
            name="softarm/learner_node",
            hardware_id="learner",
            message=session.outcome().message,
            values=[KeyValue(key=k, value=v) for k, v in values.items()],
        )
        if not self.context.ok():
            return  # shutting down: nobody to tell
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        try:
            self._progress_pub.publish(status)
            self._diagnostics_pub.publish(array)
        except Exception as exc:  # noqa: BLE001 - a shutdown race must not kill the worker
            self.get_logger().debug(f"progress not published: {exc!r}")

    # --- shutdown --------------------------------------------------------------------------
    def close(self) -> None:
        """Stop a running request, then save what was learned (param save_on_shutdown)."""
        self._stopping.set()
        session = self._slot.current
        if session is not None and not session.done.is_set():
            session.preempt("node shutdown")
            session.done.wait(2.0)  # it lets go within ~POLL_S; don't hold up a supervisor's SIGTERM
        if self._dirty and bool(self._param("save_on_shutdown")):
            _, msg = self._save_policy("shutdown")
            print(f"[learner_node] {msg}", file=sys.stderr, flush=True)


def main(args: list[str] | None = None) -> int:
    # Threads: blocking wait=true service calls, features, joint_states, /clock and the Trigger
    # services must all be able to run at once. A wait=true call holds a thread until its session
    # ends, but each new request pre-empts the running one (whose call then returns within
    # ~POLL_S), so a burst holds threads only briefly; requests beyond the threads wait in the
    # service queue (SERVICE_QOS_DEPTH), not lost.
    return run_node(
        LearnerNode,
        "learner_node",
        args,
        executor=lambda: MultiThreadedExecutor(num_threads=16),
        cleanup=LearnerNode.close,
    )


if __name__ == "__main__":
    sys.exit(main())
