#!/usr/bin/env python3
"""Attacks on learner_node in a live simulated rig, each counted, and a soak; optionally beside a CPU hog.

Against the sim rig of softarm_bringup (sim_node on sim time, cpg_node, estimator_node,
learner_node, each its own process):

* a burst: 30 clients call ``learner/set_target`` at once (wait=true, half of them absurd);
* bad SetTarget inputs: NaN/inf, negative and absurd amplitudes, targets outside the policy,
  phases of 1e17, 1e300 and −100 rad, a 100 kB mode, bad tolerances, max_iterations = 2³²−1;
* bad policy files through ``learner/reload_policy`` (:mod:`bad_policies`): corrupt, non-finite,
  mis-shaped, a 1 MB zip inflating to 1 GiB, 64 MiB of metadata, weights x 1e300, int8 weights;
* paths outside ``policy_dir`` for ``policy_file`` / ``save_file`` (set_parameters), and a
  ``save_file`` naming a file the learner did not write (workspace.npz, a FIFO, an 8 GiB sparse file);
* kill -9 of learner_node while it saves, and of cpg_node during learn goals (:mod:`reliability_kills`);
* a soak: reproduce requests for ``--soak-s`` wall seconds, learner_node's RSS before and after.

``--hog N`` runs N CPU busy loops beside the rig (the target holds at load >= 8). Prints one row
per attack (:mod:`reliability_tally` says what each column counts) and the load seen; exit code
1 if anything crashed, hung, was lost, measured a still arm, lost or overwrote a file, or was
refused without a reason. Needs a built and sourced workspace; DDS stays on this machine.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import shlex
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import checkout  # noqa: F401 (the checkout's packages first on sys.path)
import numpy as np
from bad_policies import corrupt_policies, fingerprint, foreign_files
from cpu_hog import CpuHog, LoadSampler
from reliability_client import BURST, Attacker, answers, request, set_param, tally
from reliability_kills import attack_cpg_kills, attack_save_kills, warm_up
from reliability_tally import Tally, table
from rig_nodes import managed

from softarm_bringup.bringup import Rig, RigConfig, RigError
from softarm_bringup.demo import DEFAULT_POLICY, GraphClient, load_targets, own_dds_scope, trained_policy


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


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
    out: dict[str, Any] = {"attacks": []}
    targets = load_targets(policy.parent / "workspace.npz", BURST, args.seed).features
    try:
        rig.start_nodes(args.timeout)
        graph = GraphClient(None, True, setup=attacker.setup)
        graph.wait_ready(rig, args.timeout)
        warm_up(rig, attacker, attacker.clients())
        good = attacker.burst[0].call_async(request(targets[0]))  # warm-up: the CPG matched the learner
        answers(rig, attacker, [good], args.timeout)
        attacks(args, rig, attacker, pdir, policy.parent / "workspace.npz", targets, out["attacks"])
        rig.check()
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


def attacks(
    args: argparse.Namespace,
    rig: Rig,
    attacker: Attacker,
    pdir: Path,
    workspace: Path,
    targets: np.ndarray,
    done: list[Tally],
) -> None:
    """Every attack in turn, each appended to ``done`` as it ends (so a RigError keeps the finished ones)."""
    rng = np.random.default_rng(args.seed)
    done.append(attack_burst(rig, attacker, targets, args.timeout))
    done.append(attack_inputs(rig, attacker, targets[1], args.timeout))
    done.append(attack_policies(rig, attacker, pdir, args.timeout))
    done.append(attack_paths(rig, attacker, pdir, args.timeout))
    done.append(attack_foreign_saves(rig, attacker, pdir, workspace, args.timeout))
    if args.save_kills:
        done.append(
            attack_save_kills(rig, attacker, pdir, pdir / "saved.npz", targets[2], args.save_kills, rng, args.timeout)
        )
    if args.cpg_kills:
        done.append(attack_cpg_kills(rig, attacker, targets[3:6], args.cpg_kills, rng, args.timeout))
    done.append(soak(rig, attacker, targets, args.soak_s, args.timeout))


def attack_burst(rig: Rig, attacker: Attacker, targets: np.ndarray, timeout: float) -> Tally:
    """Every burst client calls set_target at once, half of them with an absurd amplitude."""
    t = Tally("30 clients at once (half absurd, wait=true)")
    reqs = [request(x) for x in targets]
    for r in reqs[::2]:
        r.amplitude_z = 5.0
    results = tally(t, rig, attacker, [("burst", c.call_async(r)) for c, r in zip(attacker.burst, reqs)], 3 * timeout)
    t.extra["reproduced"] = sum(bool(r and r.success) for r in results)
    return t


BAD_INPUTS = [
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


def attack_inputs(rig: Rig, attacker: Attacker, x: np.ndarray, timeout: float) -> Tally:
    """Bad SetTarget inputs, one at a time: each must be answered, briefly."""
    t = Tally("bad SetTarget inputs (+ max_iterations 2³²−1: capped)")
    for what, fields in BAD_INPUTS:
        (r,) = tally(t, rig, attacker, [(what, attacker.burst[0].call_async(request(x, **fields)))], timeout)
        if r is not None and len(r.message) > 300:
            t.unexplained += 1
            t.examples.append(f"{what}: a {len(r.message)}-character response")
    big = request(x, mode="learn", max_iterations=2**32 - 1, wait=False)
    (r,) = tally(t, rig, attacker, [("max_iterations 2^32-1", attacker.burst[0].call_async(big))], timeout)
    t.extra["budget_capped"] = bool(r is not None and "capped" in r.message)
    stop = attacker.burst[1].call_async(request(x))  # pre-empts the capped learn request
    answers(rig, attacker, [stop], timeout)
    return t


def attack_policies(rig: Rig, attacker: Attacker, pdir: Path, timeout: float) -> Tally:
    """Bad policy files through reload_policy, then the good one back."""
    from std_srvs.srv import Trigger

    t = Tally("bad policy files via `reload_policy`", expect_refusal=True)
    rss = []
    learner = managed(rig, "learner_node")
    for what, path in corrupt_policies(pdir / "policy.npz", pdir).items():
        answers(rig, attacker, [set_param(attacker, "policy_file", str(path))], timeout)
        started = time.monotonic()
        tally(t, rig, attacker, [(what, attacker.reload.call_async(Trigger.Request()))], timeout, "trigger")
        rss.append((what, round(time.monotonic() - started, 2), round(rss_kib(learner.pid) / 1024, 1)))
    answers(rig, attacker, [set_param(attacker, "policy_file", str(pdir / "policy.npz"))], timeout)
    f = attacker.reload.call_async(Trigger.Request())
    answers(rig, attacker, [f], timeout)
    t.extra |= {"good_reloaded": bool(f.done() and f.result().success), "answer_s_and_rss_mib": rss}
    return t


def attack_paths(rig: Rig, attacker: Attacker, pdir: Path, timeout: float) -> Tally:
    """policy_file / save_file outside policy_dir: every one refused."""
    t = Tally("`policy_file` / `save_file` outside `policy_dir`", expect_refusal=True)
    for name in ("policy_file", "save_file"):
        for value in ("/etc/softarm.npz", str(pdir / ".." / "outside.npz"), "/tmp/elsewhere/policy.npz"):
            tally(t, rig, attacker, [(f"{name} {value}", set_param(attacker, name, value))], timeout, "parameters")
    return t


def attack_foreign_saves(rig: Rig, attacker: Attacker, pdir: Path, workspace: Path, timeout: float) -> Tally:
    """save_file naming a file in policy_dir the learner did not write, then save_policy: never overwritten."""
    from std_srvs.srv import Trigger

    title = "`save_file` naming workspace.npz, a FIFO, an 8 GiB sparse file"
    t = Tally(title, files_overwritten=0, expect_refusal=True)
    for what, path in foreign_files(pdir, workspace).items():
        before = fingerprint(path)
        f = set_param(attacker, "save_file", str(path))
        if answers(rig, attacker, [f], timeout) != ["answered"]:
            tally(t, rig, attacker, [(what, f)], 0.0, "parameters")
        elif not f.result().results[0].successful:
            t.answer(f"save_file {what}", True, f.result().results[0].reason)
        else:
            save = attacker.save.call_async(Trigger.Request())
            tally(t, rig, attacker, [(f"save to {what}", save)], timeout, "trigger")
        if fingerprint(path) != before:
            t.files_overwritten = (t.files_overwritten or 0) + 1
            t.examples.append(f"{what} overwritten")
    answers(rig, attacker, [set_param(attacker, "save_file", str(pdir / "saved.npz"))], timeout)
    return t


def soak(rig: Rig, attacker: Attacker, targets: np.ndarray, soak_s: float, timeout: float) -> Tally:
    """Reproduce requests for soak_s wall seconds; learner_node's RSS before and after."""
    t = Tally(f"soak: reproduce requests for {soak_s:g} s")
    pid = managed(rig, "learner_node").pid
    rss0, t_end, n = rss_kib(pid), time.monotonic() + soak_s, 0
    succeeded = 0
    while time.monotonic() < t_end:
        f = attacker.burst[n % BURST].call_async(request(targets[n % len(targets)]))
        (r,) = tally(t, rig, attacker, [(f"soak #{n}", f)], timeout)
        succeeded += bool(r and r.success)
        n += 1
    # A reproduce that fails (a slow trial at load) is answered with its reason: counted as refused.
    t.refused, t.accepted = t.tried - succeeded - t.hung - t.lost, succeeded
    rss1 = rss_kib(pid)
    t.extra = {"rss_start_mib": round(rss0 / 1024, 1), "rss_end_mib": round(rss1 / 1024, 1)}
    t.extra["rss_growth_mib"] = round((rss1 - rss0) / 1024, 1)
    return t


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    ap.add_argument(
        "--policy",
        type=Path,
        default=DEFAULT_POLICY,
        help="trained policy (workspace.npz beside it); trained with softarm-experiment --quick if missing",
    )
    ap.add_argument("--soak-s", type=float, default=60.0, help="soak duration, wall s (the full run: 600)")
    ap.add_argument("--save-kills", type=int, default=5, help="kills of learner_node while it saves")
    ap.add_argument("--cpg-kills", type=int, default=5, help="kills of cpg_node during learn goals")
    ap.add_argument("--hog", type=int, default=0, help="CPU busy-loop processes beside the rig")
    ap.add_argument("--time-scale", type=float, default=10.0, help="sim s per wall s")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=60.0, help="wall s for start-up and per answer")
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    return ap


def report(args: argparse.Namespace, out: dict[str, Any], argv: list[str]) -> int:
    tallies: list[Tally] = out["attacks"]
    load = out["load"]
    print(
        f"\nlearner_node under attack on the simulated rig ({load['cores']} cores, {args.hog} CPU hog(s), "
        f"load {load['min']}–{load['max']}, median {load['median']}, time scale {args.time_scale:g}):\n"
    )
    print(table(tallies))
    for t in tallies:
        print(f"\n{t.title}: {json.dumps(t.extra)}" + "".join(f"\n  {e}" for e in t.examples[:8]))
    failures = [f for t in tallies for f in t.failures()]
    failures += [f"{t.title}: temporaries_left {n}" for t in tallies if (n := t.extra.get("temporaries_left"))]
    if out["crashes"] or "error" in out:
        failures.append(f"crashes {out['crashes']} {out['dead']}; error: {out.get('error', '')}")
    print("\n" + ("FAILED: " + "; ".join(failures) if failures else "every target held"))
    rerun = ["python", "benchmarks/bench_reliability.py", *(shlex.quote(a) for a in argv)]
    print(f"\nrerun: {' '.join(rerun)}")
    if args.json:
        rows = {"attacks": [t.row() for t in tallies], "table": table(tallies), "failures": failures}
        args.json.write_text(json.dumps(out | rows | {"argv": rerun}, indent=2, default=str))
    return 1 if failures else 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    env = own_dds_scope()
    policy = trained_policy(args.policy, args.seed, env)
    date = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    sampler = LoadSampler().start()
    with CpuHog(args.hog), tempfile.TemporaryDirectory(prefix="bench_reliability_") as tmp:
        out = run(args, env, policy, Path(tmp))
    out |= {"date": date, "hog": args.hog, "load": sampler.stop()}
    return report(args, out, argv)


if __name__ == "__main__":
    sys.exit(main())
