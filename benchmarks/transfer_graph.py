"""bench_transfer's graph mode: learn sessions through learner/reach_target on a sim-time rig
(sim_node with the plant's parameters + cpg_node + estimator_node + learner_node)."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import checkout  # noqa: F401 (the checkout's packages first on sys.path)
import numpy as np
from transfer_arms import sim_overrides
from transfer_sessions import TOLERANCE, TargetRun


class ActionProbe:
    """A learner/reach_target ActionClient and a reload_policy client on the GraphClient's node."""

    def setup(self, node: Any) -> None:
        from rclpy.action import ActionClient
        from std_srvs.srv import Trigger

        from softarm_interfaces.action import ReachTarget

        self.action = ActionClient(node, ReachTarget, "learner/reach_target")
        self.reload = node.create_client(Trigger, "learner/reload_policy")
        self.goal_type = ReachTarget.Goal


class GoalWatch:
    """One reach_target goal. Under load a goal response can be lost (seen: the node accepted, the
    client never heard): the feedback alone says when the session ended (an error < tolerance, or
    the whole budget), so the count does not depend on the result arriving."""

    def __init__(self, budget: int) -> None:
        self.sent: Any = None  # the send_goal_async future
        self.budget = budget
        self.feedback: dict[int, float] = {}
        self._result: Any = None

    def on_feedback(self, msg: Any) -> None:
        self.feedback[int(msg.feedback.iteration)] = float(msg.feedback.error)

    def started(self) -> bool:
        return self.sent.done() or bool(self.feedback)

    def rejected(self) -> bool:
        return self.sent.done() and not self.sent.result().accepted

    def ended(self) -> bool:
        errors = list(self.feedback.values())  # the spin thread may be adding one
        return any(e < TOLERANCE for e in errors) or len(errors) >= self.budget

    def result(self) -> Any:
        if self._result is None and self.sent.done() and self.sent.result().accepted:
            self._result = self.sent.result().get_result_async()
        return self._result.result().result if self._result is not None and self._result.done() else None


def reload_policy(rig: Any, probe: ActionProbe, timeout: float, tries: int = 3) -> None:
    """learner/reload_policy, retried: a service reply can be lost under load."""
    from std_srvs.srv import Trigger

    from softarm_bringup.bringup import RigError

    for k in range(tries):
        f = probe.reload.call_async(Trigger.Request())
        try:
            rig.wait(f.done, timeout / tries, "reload_policy")
        except RigError:
            if k == tries - 1:
                raise
            continue
        if f.result().success:
            return
        raise RigError(f"reload_policy failed: {f.result().message}")


def graph_sessions(
    plant: str,
    policy_path: Path,
    refine: str,
    targets: np.ndarray,
    budget: int,
    seed: int,
    time_scale: float,
    timeout: float,
    work: Path,
    env: dict[str, str],
) -> tuple[list[TargetRun], dict]:
    from softarm_bringup.bringup import Rig, RigConfig, RigError
    from softarm_bringup.demo import GraphClient

    fidelity, sim = sim_overrides(plant)
    logs = work / f"logs_{plant}_{refine}_{policy_path.parent.name}"
    config = RigConfig(
        time_scale=time_scale,
        policy_file=policy_path,
        save_file=work / f"saved_{plant}_{refine}.npz",
        fidelity=fidelity,
        seed=seed,
        overrides={"sim_node": sim, "learner_node": {"refine": refine}},
    )
    rig = Rig(config, logs, env)
    probe = ActionProbe()
    graph = None
    runs: list[TargetRun] = []
    info: dict[str, Any] = {"sim_s": 0.0, "iterations": 0}
    try:
        rig.start_nodes(timeout)
        graph = GraphClient(None, config.sim_time, setup=probe.setup)
        graph.wait_ready(rig, timeout)
        rig.wait(probe.action.server_is_ready, timeout, "learner/reach_target")
        rig.wait(probe.reload.service_is_ready, timeout, "learner/reload_policy")
        for i, target in enumerate(targets):
            if i:  # each target from the loaded policy: undo the previous target's updates
                reload_policy(rig, probe, timeout)
            runs.append(graph_target(rig, graph, probe, i, target, budget, timeout, info))
        rig.check()
    except RigError as exc:
        info["error"] = str(exc)[:500]
    finally:
        if graph is not None:
            graph.close()
        rig.stop()
    return runs, info


def graph_target(
    rig: Any,
    graph: Any,
    probe: ActionProbe,
    i: int,
    target: np.ndarray,
    budget: int,
    timeout: float,
    info: dict[str, Any],
) -> TargetRun:
    """Target ``i``'s learn session through the reach_target action (``info`` adds its sim time
    and iterations, and a lost result)."""
    from softarm_bringup.bringup import RigError

    run = TargetRun()
    ax, ay, az, pyx, pzx = (float(v) for v in target)
    goal = probe.goal_type(
        amplitude_x=ax,
        amplitude_y=ay,
        amplitude_z=az,
        phase_yx=pyx,
        phase_zx=pzx,
        mode="learn",
        max_iterations=budget,
        tolerance=TOLERANCE,
    )
    t0 = graph.now()
    watch = GoalWatch(budget)
    watch.sent = probe.action.send_goal_async(goal, feedback_callback=watch.on_feedback)
    rig.wait(watch.started, timeout, "the goal response or feedback")
    if watch.rejected():
        run.failed = "goal rejected"
        return run
    rig.wait(lambda w=watch: w.ended() or w.result() is not None, timeout * (1 + budget / 4), f"target {i}'s end")
    info["sim_s"] += graph.now() - t0  # sim time of the session's iterations
    with contextlib.suppress(RigError):  # best effort: the node applies the best action, then answers
        rig.wait(lambda w=watch: w.result() is not None, 10.0, "the result")
    result = watch.result()
    if result is not None:
        with contextlib.suppress(RigError):  # the last feedback may come after the result
            rig.wait(lambda w=watch, k=int(result.iterations): len(w.feedback) >= k, 5.0, "the last feedback")
        if not result.success and result.iterations == 0:
            run.failed = result.message[:200]
    else:
        info["lost_results"] = info.get("lost_results", 0) + 1
    feedback = dict(watch.feedback)
    info["iterations"] += len(feedback)
    run.errors = [feedback[k] for k in sorted(feedback)]
    return run
