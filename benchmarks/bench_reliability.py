#!/usr/bin/env python3
"""Attacks on learner_node in a live simulated rig (issue 10), and a short soak.

Against the sim rig of softarm_bringup (sim_node on sim time, cpg_node, estimator_node,
learner_node, each its own process):

* a burst: 30 clients call ``learner/set_target`` at once (wait=true, half of them absurd);
* bad SetTarget inputs: NaN/inf, negative and absurd amplitudes, targets outside the policy,
  phases of 1e17, 1e300 and −100 rad, a 100 kB mode, bad tolerances, max_iterations = 2³²−1;
* bad policy files through ``learner/reload_policy``: truncated, a flipped byte, a header that
  is no object, string ranges, NaN actor, inf critic, zero amplitude ranges;
* paths outside ``policy_dir`` for ``policy_file`` / ``save_file`` (set_parameters);
* a soak: reproduce requests for ``--soak-s`` wall seconds, learner_node's RSS before and after.

Prints: inputs sent, answered, refused; crashes (processes that died: must be 0); lost requests
(no answer within the timeout: must be 0); RSS growth over the soak. Needs a built and sourced
workspace; DDS stays on this machine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import checkout  # noqa: E402, F401 (the checkout's packages first on sys.path)
import numpy as np

from softarm_bringup.bringup import Rig, RigConfig, RigError  # noqa: E402
from softarm_bringup.demo import DEFAULT_POLICY, GraphClient, load_targets, own_dds_scope, trained_policy  # noqa: E402

BURST = 30


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


class Attacker:
    """Clients made before the GraphClient spins: a burst of set_target clients, parameters, reload."""

    def __init__(self) -> None:
        self.node: Any = None
        self.burst: list[Any] = []

    def setup(self, node: Any) -> None:
        from rcl_interfaces.srv import SetParameters
        from std_srvs.srv import Trigger

        from softarm_interfaces.srv import SetTarget
        from softarm_ros.contract import SERVICE_QOS

        self.node = node
        # The server's queue depth on the client side too: each client's reader gets every
        # response of the burst, and at the default depth of 10 a loaded machine loses some.
        self.burst = [
            node.create_client(SetTarget, "learner/set_target", qos_profile=SERVICE_QOS) for _ in range(BURST)
        ]
        self.params = node.create_client(SetParameters, "learner_node/set_parameters")
        self.reload = node.create_client(Trigger, "learner/reload_policy")


class Tally:
    def __init__(self) -> None:
        self.sent = self.answered = self.refused = self.lost = 0
        self.examples: list[str] = []

    def add(self, future: Any, refused: bool | None, what: str) -> None:
        self.sent += 1
        if future is None or not future.done():
            self.lost += 1
            return
        self.answered += 1
        self.refused += bool(refused)
        if len(self.examples) < 3:
            self.examples.append(f"{what}: {str(getattr(future.result(), 'message', ''))[:100]}")

    def row(self) -> dict[str, Any]:
        return {"sent": self.sent, "answered": self.answered, "refused": self.refused, "lost": self.lost}


def wait_all(rig: Rig, futures: list[Any], timeout: float) -> None:
    try:
        rig.wait(lambda: all(f.done() for f in futures), timeout, "answers")
    except RigError:
        pass  # counted as lost


def request(target: np.ndarray, **fields: Any) -> Any:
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


def corrupt_policies(good: Path, out: Path) -> dict[str, Path]:
    data = good.read_bytes()
    files = {}

    def write(name: str, content: bytes) -> None:
        files[name] = out / f"{name}.npz"
        files[name].write_bytes(content)

    write("truncated", data[: len(data) // 2])
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0xFF
    write("flipped byte", bytes(flipped))
    with np.load(good) as z:
        header, actor, critic = json.loads(str(z["header"])), z["actor"], z["critic"]

    def variant(name: str, h: Any, a: np.ndarray = actor, c: np.ndarray = critic) -> None:
        files[name] = out / f"{name}.npz"
        np.savez(files[name], header=np.array(json.dumps(h)), actor=a, critic=c)

    variant("header a list", [header])
    variant("string ranges", header | {"amplitude_ranges": "0.03"})
    variant("zero amplitude range", header | {"amplitude_ranges": [0.0, 0.01, 0.01]})
    nan_actor = actor.copy()
    nan_actor[0, 0] = np.nan
    variant("NaN actor", header, a=nan_actor)
    inf_critic = critic.copy()
    inf_critic[0] = np.inf
    variant("inf critic", header, c=inf_critic)
    return files


def set_string(attacker: Attacker, name: str, value: str) -> Any:
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    req = SetParameters.Request(
        parameters=[Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value))]
    )
    return attacker.params.call_async(req)


def run(args: argparse.Namespace, env: dict[str, str], policy: Path, work: Path) -> dict[str, Any]:
    pdir = work / "policies"
    pdir.mkdir()
    shutil.copy(policy, pdir / "policy.npz")
    config = RigConfig(
        time_scale=args.time_scale, policy_file=pdir / "policy.npz", save_file=pdir / "saved.npz", seed=args.seed
    )
    rig = Rig(config, work / "logs", env)
    attacker = Attacker()
    graph = None
    out: dict[str, Any] = {}
    targets = load_targets(policy.parent / "workspace.npz", BURST, args.seed).features
    try:
        rig.start_nodes(args.timeout)
        graph = GraphClient(None, True, setup=attacker.setup)
        graph.wait_ready(rig, args.timeout)
        learner = next(m for m in rig.procs if m.name == "learner_node")
        for c in [*attacker.burst, attacker.params, attacker.reload]:
            rig.wait(c.service_is_ready, args.timeout, "the learner's services")
        good = attacker.burst[0].call_async(request(targets[0]))  # warm-up: the CPG matched the learner
        wait_all(rig, [good], args.timeout)
        out["burst"] = attack_burst(rig, attacker, targets, args.timeout)
        out["bad_inputs"] = attack_inputs(rig, attacker, targets[1], args.timeout)
        out["bad_policies"] = attack_policies(rig, attacker, pdir, args.timeout)
        out["paths_outside_policy_dir"] = attack_paths(rig, attacker, pdir, args.timeout)
        out["soak"] = soak(rig, attacker, learner.pid, targets, args.soak_s, args.timeout)
        rig.check()
        out["crashes"] = 0
    except RigError as exc:
        out["error"] = str(exc)
    finally:
        alive = {m.name: m.popen.poll() is None for m in rig.procs}
        out["crashes"] = sum(not a for a in alive.values())
        out["dead"] = [k for k, a in alive.items() if not a]
        if graph is not None:
            graph.close()
        rig.stop()
    return out


def attack_burst(rig: Rig, attacker: Attacker, targets: np.ndarray, timeout: float) -> dict[str, Any]:
    """1. Every burst client calls set_target at once, half of them with an absurd amplitude."""
    burst = Tally()
    reqs = [request(t) for t in targets]
    for r in reqs[::2]:
        r.amplitude_z = 5.0
    futures = [c.call_async(r) for c, r in zip(attacker.burst, reqs)]
    wait_all(rig, futures, timeout * 3)
    for f in futures:
        burst.add(f, f.done() and f.result().message.startswith("refused"), "burst")
    return burst.row() | {"reproduced": sum(f.done() and f.result().success for f in futures)}


def attack_inputs(rig: Rig, attacker: Attacker, t: np.ndarray, timeout: float) -> dict[str, Any]:
    """2. Bad SetTarget inputs, one at a time: each must be answered, briefly."""
    bad = [
        ("NaN amplitude", {"amplitude_x": math.nan}),
        ("inf phase", {"phase_zx": math.inf}),
        ("-inf amplitude", {"amplitude_y": -math.inf}),
        ("negative amplitude", {"amplitude_y": -0.002}),
        ("absurd amplitude", {"amplitude_z": 5.0}),
        ("outside the policy", {"amplitude_x": 0.5}),
        ("phase 1e17", {"phase_zx": 1e17}),
        ("phase 1e300", {"phase_yx": 1e300}),
        ("phase -100", {"phase_zx": -100.0}),
        ("unknown mode", {"mode": "dance"}),
        ("100 kB mode", {"mode": "x" * 100_000}),
        ("negative tolerance", {"tolerance": -0.1}),
        ("NaN tolerance", {"tolerance": math.nan}),
    ]
    inputs = Tally()
    for what, fields in bad:
        f = attacker.burst[0].call_async(request(t, **fields))
        wait_all(rig, [f], timeout)
        inputs.add(f, f.done() and f.result().message.startswith("refused"), what)
        if f.done() and len(f.result().message) > 300:
            raise RigError(f"{what}: a {len(f.result().message)}-character response")
    f = attacker.burst[0].call_async(request(t, mode="learn", max_iterations=2**32 - 1, wait=False))
    wait_all(rig, [f], timeout)
    capped = f.done() and "capped" in f.result().message
    inputs.add(f, False, "max_iterations 2^32-1")
    stop = attacker.burst[1].call_async(request(t))  # pre-empts the capped learn request
    wait_all(rig, [stop], timeout)
    return inputs.row() | {"budget_capped": bool(capped)}


def attack_policies(rig: Rig, attacker: Attacker, pdir: Path, timeout: float) -> dict[str, Any]:
    """3. Bad policy files through reload_policy, then the good one back."""
    from std_srvs.srv import Trigger

    files = corrupt_policies(pdir / "policy.npz", pdir)
    policies = Tally()
    for what, path in files.items():
        p = set_string(attacker, "policy_file", str(path))
        wait_all(rig, [p], timeout)
        f = attacker.reload.call_async(Trigger.Request())
        wait_all(rig, [f], timeout)
        policies.add(f, f.done() and not f.result().success, what)
    p = set_string(attacker, "policy_file", str(pdir / "policy.npz"))
    wait_all(rig, [p], timeout)
    f = attacker.reload.call_async(Trigger.Request())
    wait_all(rig, [f], timeout)
    return policies.row() | {"good_reloaded": bool(f.done() and f.result().success)}


def attack_paths(rig: Rig, attacker: Attacker, pdir: Path, timeout: float) -> dict[str, Any]:
    """4. policy_file / save_file outside policy_dir: every one refused."""
    paths = Tally()
    for name in ("policy_file", "save_file"):
        for value in ("/etc/softarm.npz", str(pdir / ".." / "outside.npz"), "/tmp/elsewhere/policy.npz"):
            p = set_string(attacker, name, value)
            wait_all(rig, [p], timeout)
            refused = p.done() and not p.result().results[0].successful
            paths.sent += 1
            paths.answered += p.done()
            paths.refused += bool(refused)
            paths.lost += not p.done()
    return paths.row()


def soak(
    rig: Rig, attacker: Attacker, learner_pid: int, targets: np.ndarray, soak_s: float, timeout: float
) -> dict[str, Any]:
    """5. Reproduce requests for soak_s wall seconds; learner_node's RSS before and after."""
    rss0, t_end, n, failed, lost = rss_kib(learner_pid), time.monotonic() + soak_s, 0, 0, 0
    while time.monotonic() < t_end:
        f = attacker.burst[n % BURST].call_async(request(targets[n % len(targets)]))
        wait_all(rig, [f], timeout)
        n += 1
        if not f.done():
            lost += 1
        elif not f.result().success:
            failed += 1
    rss1 = rss_kib(learner_pid)
    return {
        "wall_s": soak_s,
        "requests": n,
        "failed": failed,
        "lost": lost,
        "rss_start_mib": rss0 / 1024,
        "rss_end_mib": rss1 / 1024,
        "rss_growth_mib": (rss1 - rss0) / 1024,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    ap.add_argument(
        "--policy",
        type=Path,
        default=DEFAULT_POLICY,
        help="trained policy (workspace.npz beside it); trained with softarm-experiment --quick if missing",
    )
    ap.add_argument("--soak-s", type=float, default=60.0, help="soak duration, wall s")
    ap.add_argument("--time-scale", type=float, default=10.0, help="sim s per wall s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=60.0, help="wall s for start-up and per answer")
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = ap.parse_args(argv)
    env = own_dds_scope()
    policy = trained_policy(args.policy, args.seed, env)
    with tempfile.TemporaryDirectory(prefix="bench_reliability_") as tmp:
        out = run(args, env, policy, Path(tmp))
    print(
        f"\nlearner_node under attack on the simulated rig ({os.cpu_count()} cores, load "
        f"{os.getloadavg()[0]:.1f}, time scale {args.time_scale:g}):"
    )
    for key in ("burst", "bad_inputs", "bad_policies", "paths_outside_policy_dir", "soak"):
        if key in out:
            print(f"  {key:26s} {json.dumps(out[key])}")
    print(f"  crashes {out['crashes']} {out.get('dead', [])}" + (f"; error: {out['error']}" if "error" in out else ""))
    lost = sum(
        out.get(k, {}).get("lost", 0)
        for k in ("burst", "bad_inputs", "bad_policies", "paths_outside_policy_dir", "soak")
    )
    print(f"  lost requests {lost}")
    rerun = ["python", "benchmarks/bench_reliability.py", *(shlex.quote(a) for a in (argv or sys.argv[1:]))]
    print(f"\nrerun: {' '.join(rerun)}")
    if args.json:
        args.json.write_text(json.dumps(out | {"argv": rerun}, indent=2))
    return 0 if out["crashes"] == 0 and lost == 0 and "error" not in out else 1


if __name__ == "__main__":
    sys.exit(main())
