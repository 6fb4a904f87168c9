"""bench_reliability's side of the graph: its clients of learner_node, what it records of the
rig (cpg/command stamps, learner/progress), the requests it sends and how it waits for answers.

An answer not back within the timeout is given a grace of twice as long: one that comes then
counts as hung (the node stalled); one that never comes counts as lost if the node still
answers a probe, hung if it answers nothing.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
from reliability_tally import Tally

from softarm_bringup.bringup import Rig, RigError

BURST = 30
GRACE = 2.0  # times the timeout an answer may still come late (then: hung)
PROBE_S = 10.0


class Attacker:
    """Clients made before the GraphClient spins; cpg/command stamps and learner/progress."""

    def __init__(self) -> None:
        self.node: Any = None
        self.burst: list[Any] = []
        self._lock = threading.Lock()
        self.command_ns: list[int] = []  # cpg/command stamps, sim ns: when the CPG was alive
        self.progress: list[dict[str, str]] = []

    def setup(self, node: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticStatus
        from rcl_interfaces.srv import SetParameters
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger

        from softarm_interfaces.srv import SetTarget
        from softarm_ros.contract import (
            CPG_COMMAND,
            LEARNER_PROGRESS,
            LEARNER_RELOAD_POLICY,
            LEARNER_SAVE_POLICY,
            LEARNER_SET_TARGET,
            SERVICE_QOS,
            STREAM_QOS,
        )
        from softarm_ros.stamps import stamp_to_nanoseconds

        self.node = node
        # The server's queue depth on the client side too: each client's reader gets every
        # response of the burst, and at the default depth of 10 a loaded machine loses some.
        self.burst = [node.create_client(SetTarget, LEARNER_SET_TARGET, qos_profile=SERVICE_QOS) for _ in range(BURST)]
        self.probe = node.create_client(SetTarget, LEARNER_SET_TARGET, qos_profile=SERVICE_QOS)
        self.params = node.create_client(SetParameters, "learner_node/set_parameters")
        self.reload = node.create_client(Trigger, LEARNER_RELOAD_POLICY, qos_profile=SERVICE_QOS)
        self.save = node.create_client(Trigger, LEARNER_SAVE_POLICY, qos_profile=SERVICE_QOS)

        def on_command(msg: Any) -> None:
            with self._lock:
                self.command_ns.append(stamp_to_nanoseconds(msg.header.stamp))

        def on_progress(msg: Any) -> None:
            with self._lock:
                self.progress.append({kv.key: kv.value for kv in msg.values})

        node.create_subscription(JointState, CPG_COMMAND, on_command, 1000)
        node.create_subscription(DiagnosticStatus, LEARNER_PROGRESS, on_progress, STREAM_QOS)

    def clients(self) -> list[Any]:
        return [*self.burst, self.probe, self.params, self.reload, self.save]

    def last_command_ns(self) -> int:
        with self._lock:
            return max(self.command_ns, default=0)

    def progress_since(self, n: int) -> list[dict[str, str]]:
        with self._lock:
            return list(self.progress[n:])


def request(target: np.ndarray, **fields: Any) -> Any:
    """A SetTarget request for ``target`` (reproduce, wait=true unless ``fields`` say otherwise)."""
    from softarm_interfaces.srv import SetTarget

    ax, ay, az, pyx, pzx = (float(v) for v in target)
    base = dict(
        amplitude_x=ax,
        amplitude_y=ay,
        amplitude_z=az,
        phase_yx=pyx,
        phase_zx=pzx,
        mode="",
        max_iterations=0,
        tolerance=0.0,
        wait=True,
    )
    base.update(fields)
    return SetTarget.Request(**base)


def absurd() -> Any:
    """A request learner_node refuses at once (amplitude 5 m): a probe that it answers."""
    return request(np.array([0.02, 0.02, 5.0, 1.5, 1.5]))


def _wait(rig: Rig, futures: list[Any], timeout: float) -> None:
    try:
        rig.wait(lambda: all(f.done() for f in futures), timeout, "answers")
    except RigError:
        rig.check()  # a dead node is a crash, raised; a missing answer is counted by the caller


def answers(rig: Rig, attacker: Attacker, futures: list[Any], timeout: float) -> list[str]:
    """For each future: "answered" (within ``timeout``), "hung" or "lost" (see the module docstring)."""
    _wait(rig, futures, timeout)
    late = [f for f in futures if not f.done()]
    if not late:
        return ["answered"] * len(futures)
    _wait(rig, late, GRACE * timeout)
    never = [f for f in late if not f.done()]
    alive = False
    if never:
        probe = attacker.probe.call_async(absurd())
        _wait(rig, [probe], PROBE_S)
        alive = probe.done()
    return ["answered" if f not in late else "hung" if f.done() or not alive else "lost" for f in futures]


def tally(
    t: Tally, rig: Rig, attacker: Attacker, futures: list[tuple[str, Any]], timeout: float, kind: str = "set_target"
) -> list[Any]:
    """Wait for ``futures`` ([(what, future)]) and count them in ``t``; returns the results (None: none in time).

    ``kind``: how a result says it refuses: set_target ("refused: ..."), trigger (success false),
    parameters (successful false, with the reason)."""
    states = answers(rig, attacker, [f for _, f in futures], timeout)
    results = []
    for (what, f), state in zip(futures, states):
        if state != "answered":
            t.unanswered(what, hung=state == "hung")
            results.append(None)
            continue
        r = f.result()
        if kind == "set_target":
            t.answer(what, r.message.startswith("refused"), r.message)
        elif kind == "trigger":
            t.answer(what, not r.success, r.message)
        else:
            t.answer(what, not r.results[0].successful, r.results[0].reason)
        results.append(r)
    return results


def set_param(attacker: Attacker, name: str, value: str | float) -> Any:
    """set_parameters of one string or double parameter of learner_node (a future)."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    if isinstance(value, str):
        v = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    else:
        v = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))
    return attacker.params.call_async(SetParameters.Request(parameters=[Parameter(name=name, value=v)]))
