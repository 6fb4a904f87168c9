"""bench_reliability's kills: learner_node killed while it saves, cpg_node killed during learn goals.

* Save kills: learner/save_policy is called back to back (a learn request changing the policy
  meanwhile) and learner_node gets SIGKILL after a random delay, so some kills land inside a
  write. Then: the save_file still loads as a policy (the previous content or a newer one),
  the restarted learner removed the temporaries the kill left, and no other file in the policy
  directory changed.
* CPG kills: cpg_node gets SIGKILL at a random moment of a learn goal's second trial. The goal
  must fail naming why (``still:``, ``stale:`` or cpg_node), no iteration may count features
  stamped after the arm stopped being driven (the last cpg/command, plus the arm's delay and the
  motion check's still tail), and once cpg_node is restarted a request succeeds again.
"""

from __future__ import annotations

import hashlib
import re
import time
from pathlib import Path
from typing import Any

import numpy as np
from bad_policies import directory_fingerprint
from reliability_client import Attacker, absurd, answers, request
from reliability_tally import Tally, has_reason
from rig_nodes import kill_node, managed, restart_node, until_answered

from softarm_bringup.bringup import Rig, RigError
from softarm_core.atomic import orphans

# CPG kills land this much sim time at most after the second trial began: inside its ~2.3 s of
# arm time (a later kill meets the next trial's confirmation instead, a weaker test).
KILL_WITHIN_S = 2.0
# The arm follows a command sim_node's command_delay_s (0.1 s) after its stamp, and the motion
# check's still tail is a tenth of the CPG's 1 s period: features stamped later than both after
# the CPG's last command describe a window the CPG did not drive.
ARM_FOLLOWS_S = 0.1
STILL_TAIL_S = 0.1
STILL_ARM_ERROR = 2.0
MEASURED = re.compile(r"trial measured: features stamped (\S+) s")
NAMED_FAILURE = re.compile(r"\b(still|stale): |cpg_node")


def policy_content(path: Path) -> str | None:
    """A digest of the policy's weights and header as learner_node reads them (None: does not load)."""
    from softarm_learner.policy import Policy, PolicyError

    try:
        p = Policy.load(path)
    except (PolicyError, OSError):
        return None
    h = hashlib.sha256(p.agent.actor_weights.tobytes() + p.agent.critic_weights.tobytes())
    return h.hexdigest()[:16]


def warm_up(rig: Rig, attacker: Attacker, clients: list[Any]) -> None:
    """A restarted server must match each client's response reader before its answers arrive."""
    for c in clients:
        if c is attacker.params:
            until_answered(rig, c, _bad_parameter)
        else:
            until_answered(rig, c, absurd if c in (*attacker.burst, attacker.probe) else _trigger)


def _bad_parameter() -> Any:
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    v = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="/nowhere/policy.npz")
    return SetParameters.Request(parameters=[Parameter(name="save_file", value=v)])


def _trigger() -> Any:
    from std_srvs.srv import Trigger

    return Trigger.Request()


def attack_save_kills(
    rig: Rig, attacker: Attacker, pdir: Path, save_path: Path, target: np.ndarray, n: int, rng: Any, timeout: float
) -> Tally:
    """n kills of learner_node while it saves (module docstring)."""
    from std_srvs.srv import Trigger

    t = Tally("kill -9 of learner_node while it saves", bogus=None, files_lost=0, files_overwritten=0)
    first = attacker.save.call_async(Trigger.Request())  # the file exists before the first kill
    if answers(rig, attacker, [first], timeout) != ["answered"] or not first.result().success:
        raise RigError(f"learner/save_policy failed before the kills: {first.result().message if first.done() else ''}")
    stats = {"saves_answered": 0, "kills_mid_write": 0, "temporaries_removed": 0, "temporaries_left": 0}
    stats |= {"content_same": 0, "content_newer": 0, "kill_codes": [], "delays_s": []}
    for _ in range(n):
        skip = {save_path.name} | {p.name for p in orphans(save_path)}
        before, previous = directory_fingerprint(pdir, skip), policy_content(save_path)
        attacker.burst[1].call_async(request(target, mode="learn", max_iterations=50, tolerance=1e-9, wait=False))
        delay = float(rng.uniform(0.05, 2.0))
        deadline, pending = time.monotonic() + delay, None
        while time.monotonic() < deadline:  # save after save until the kill
            if pending is None or pending.done():
                stats["saves_answered"] += pending is not None and pending.result().success
                pending = attacker.save.call_async(Trigger.Request())
            time.sleep(0.001)
        stats["kill_codes"].append(kill_node(rig, "learner_node"))
        stats["delays_s"].append(round(delay, 3))
        left_by_kill = orphans(save_path)
        stats["kills_mid_write"] += bool(left_by_kill)
        restart_node(rig, "learner_node", timeout)
        warm_up(rig, attacker, [attacker.save, attacker.burst[1], attacker.probe])
        t.tried += 1
        t.accepted += 1  # the restarted learner serves
        remaining = orphans(save_path)
        stats["temporaries_removed"] += len([p for p in left_by_kill if p not in remaining])
        stats["temporaries_left"] += len(remaining)
        content = policy_content(save_path)
        t.files_lost = (t.files_lost or 0) + (content is None)
        stats["content_same" if content == previous else "content_newer"] += content is not None
        after = directory_fingerprint(pdir, skip | {p.name for p in remaining})
        changed = [k for k in before.keys() | after.keys() if before.get(k) != after.get(k)]
        t.files_overwritten = (t.files_overwritten or 0) + len(changed)
        if changed:
            t.examples.append(f"changed by a kill and restart: {sorted(changed)}")
    warmed = (attacker.save, attacker.burst[1], attacker.probe)
    warm_up(rig, attacker, [c for c in attacker.clients() if c not in warmed])
    t.extra = stats
    return t


def attack_cpg_kills(rig: Rig, attacker: Attacker, targets: np.ndarray, n: int, rng: Any, timeout: float) -> Tally:
    """n learn goals, each with cpg_node killed in its second trial (module docstring)."""
    t = Tally(f"kill -9 of cpg_node during a learn goal, {n} in a row", bogus=0)
    stats: dict[str, Any] = {"recovered": 0, "recovery_requests": [], "kill_codes": [], "messages": []}
    stats["late_stamps"], stats["max_iteration_error"] = [], []
    for i in range(n):
        _cpg_kill_round(
            t, stats, rig, attacker, targets[i % len(targets)], float(rng.uniform(0.1, KILL_WITHIN_S)), timeout
        )
    t.extra = stats
    return t


def _cpg_kill_round(
    t: Tally, stats: dict[str, Any], rig: Rig, attacker: Attacker, target: np.ndarray, delay_s: float, timeout: float
) -> None:
    log_mark, progress_mark = len(managed(rig, "learner_node").output()), len(attacker.progress)
    goal = attacker.burst[2].call_async(request(target, mode="learn", max_iterations=20, tolerance=1e-9))

    def second_trial() -> bool:
        return any(
            p.get("mode") == "learn" and p.get("iteration") == "1" and p.get("state") == "running"
            for p in attacker.progress_since(progress_mark)
        )

    rig.wait(second_trial, timeout, "a learn goal's first iteration")
    kill_after = attacker.last_command_ns() + int(delay_s * 1e9)
    rig.wait(lambda: attacker.last_command_ns() >= kill_after, timeout, f"sim time {delay_s:.2f} s into the trial")
    stats["kill_codes"].append(kill_node(rig, "cpg_node"))
    state = answers(rig, attacker, [goal], 2 * timeout)[0]
    last_command_s = attacker.last_command_ns() / 1e9  # the CPG is dead: no newer command comes
    stamps = [float(x) for x in MEASURED.findall(managed(rig, "learner_node").output()[log_mark:])]
    if not stamps:  # iteration 1 was measured: without its log line the bench sees no iteration at all
        t.unexplained += 1
        t.examples.append("no 'trial measured' line in learner_node's log: iterations cannot be checked")
    late = [x for x in stamps if x > last_command_s + ARM_FOLLOWS_S + STILL_TAIL_S]
    stats["late_stamps"].append([round(x - last_command_s, 3) for x in late])
    errors = [float(p["error"]) for p in attacker.progress_since(progress_mark) if p.get("error") not in (None, "nan")]
    stats["max_iteration_error"].append(round(max(errors, default=float("nan")), 4))
    # The other witness: a still arm's error is ~4, a driven one's a few hundredths.
    still_errors = len({e for e in errors if e > STILL_ARM_ERROR})
    t.bogus = (t.bogus or 0) + max(len(late), still_errors)
    if state != "answered":
        t.unanswered(f"learn goal, CPG killed {delay_s:.2f} s into a trial", hung=state == "hung")
    else:
        msg, failed = goal.result().message, not goal.result().success
        t.answer(f"CPG killed {delay_s:.2f} s into a trial", failed, msg)
        # A success, or a failure that names a reason but not the dead CPG, is wrong too.
        t.unexplained += not failed or (has_reason(msg) and not NAMED_FAILURE.search(msg))
        stats["messages"].append(msg[:160])
    restart_node(rig, "cpg_node", timeout)
    tries = 0
    while tries < 3:  # a new cpg_node is discovered by the learner only after a while
        tries += 1
        again = attacker.burst[3].call_async(request(target))
        if answers(rig, attacker, [again], timeout) == ["answered"] and again.result().success:
            stats["recovered"] += 1
            break
    stats["recovery_requests"].append(tries)
