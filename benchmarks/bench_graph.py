#!/usr/bin/env python3
"""Timing of the ROS 2 node graph on the simulated rig (the four nodes as separate processes).

Phase 1, real time (wall clock, estimator publishing per pose):
  * loop period jitter at 100 Hz: inter-arrival times of ``cpg/command`` and ``tracker/pose``
    at a subscriber in this process (p50/p99/max), and the intervals of their header stamps
    (what the nodes' timers achieved, without this process's scheduling);
  * tip-pose-to-features latency: receipt of an ``estimator/features`` message minus the stamp
    of the newest pose it used (the message's last value);
  * wall time of a reproduce request.
Phase 2, sim time (sim_node publishes /clock at up to --time-scale, the others use_sim_time):
  * wall and sim time of reproduce requests and of one learn request until it converges
    (or spends its budget);
  * the sim-time speed-up: /clock advance per wall second, and real-time over sim-time wall
    time of a reproduce request.
``--speed``, instead of both: the graph asked as fast as it goes (``--time-scale``, 1000 by
default) on each of ``--arms`` (pcc, twin: one module; twin-2, pcc-2: two), the CPG driving a
fixed action, with ``--horizon`` (cpg_node's horizon_s; 0 is the old lock-step on cpg/command
alone) and ``--clock-period`` (sim_node's clock_period_s): sim seconds per wall second over
``--speed-s`` of wall time after a warm-up, the CPU seconds each node spent per sim second,
the load average seen; and the share of wall time sim_node spent waiting for the CPG.

Needs a built and sourced workspace. DDS stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE
=LOCALHOST) on $ROS_DOMAIN_ID, else a pid-derived domain. All numbers depend on the machine's
load: the nodes are Python processes competing for the same cores.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import checkout  # noqa: E402, F401 (the checkout's packages first on sys.path)
import numpy as np

from softarm_bringup.bringup import Rig, RigConfig, RigError  # noqa: E402 (after the path set-up)
from softarm_bringup.demo import (  # noqa: E402 (after the path set-up)
    DEFAULT_POLICY,
    GraphClient,
    Row,
    load_targets,
    own_dds_scope,
    trained_policy,
)
from softarm_bringup.demo_policy import Targets  # noqa: E402 (after the path set-up)
from softarm_learner.policy import Policy  # noqa: E402 (after the path set-up)
from softarm_ros.stamps import stamp_to_seconds  # noqa: E402 (after the path set-up)


def percentiles(values: list[float] | np.ndarray, scale: float = 1e3) -> dict[str, float]:
    v = np.asarray(values, dtype=float) * scale
    if v.size == 0:
        return {"n": 0, "p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {
        "n": int(v.size),
        "p50": float(np.percentile(v, 50)),
        "p99": float(np.percentile(v, 99)),
        "max": float(v.max()),
    }


class Timing:
    """Receipt times (wall, s) and header stamps of the topics being timed."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.active = False
        self.recv: dict[str, list[float]] = {"cpg/command": [], "tracker/pose": []}
        self.stamps: dict[str, list[float]] = {"cpg/command": [], "tracker/pose": []}
        self.latency: list[float] = []

    def setup(self, node: Any) -> None:
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        for topic, msg_type in (("cpg/command", JointState), ("tracker/pose", PoseStamped)):
            node.create_subscription(msg_type, topic, lambda m, t=topic: self._on_stamped(t, m), 1000)
        node.create_subscription(Float64MultiArray, "estimator/features", self._on_features, 1000)

    def _on_stamped(self, topic: str, msg: Any) -> None:
        now = time.time()  # the wall-clock ROS time the real-time nodes stamp with
        if self.active:
            with self.lock:
                self.recv[topic].append(now)
                self.stamps[topic].append(stamp_to_seconds(msg.header.stamp))

    def _on_features(self, msg: Any) -> None:
        now = time.time()
        if self.active and len(msg.data) >= 7:
            with self.lock:
                self.latency.append(now - msg.data[6])

    def summary(self) -> dict[str, Any]:
        with self.lock:
            out: dict[str, Any] = {}
            for topic in self.recv:
                out[topic] = {
                    "inter_arrival_ms": percentiles(np.diff(self.recv[topic])),
                    "stamp_interval_ms": percentiles(np.diff(self.stamps[topic])),
                }
            out["pose_to_features_latency_ms"] = percentiles(self.latency)
            return out


def run_phase(
    args: argparse.Namespace, env: dict[str, str], policy: Path, time_scale: float, log_dir: Path, frequency: float
) -> dict[str, Any]:
    sim = time_scale > 0
    # Real time: one features message per pose, so every pose's latency is seen.
    config = RigConfig(
        time_scale=time_scale,
        policy_file=policy,
        save_file=log_dir / "learned.npz",
        frequency_hz=frequency,
        seed=args.seed,
        estimator_rate_hz=20.0 if sim else 0.0,
    )
    timing = Timing()
    rig = Rig(config, log_dir, env)
    graph = None
    results: dict[str, Any] = {"time_scale": time_scale}
    targets = load_targets(policy.parent / "workspace.npz", args.repeats, args.seed)
    try:
        rig.start_nodes(args.timeout)
        graph = GraphClient(None, sim, setup=None if sim else timing.setup)
        graph.wait_ready(rig, args.timeout)
        if not sim:
            print(f"real time: timing the loops for {args.duration:g} s ...", file=sys.stderr, flush=True)
            timing.active = True
            end = time.monotonic() + args.duration
            rig.wait(lambda: time.monotonic() >= end, args.duration + 10.0, "the timing window")
        wall0, sim0 = time.monotonic(), graph.now()
        rows = reproduce_rows(graph, rig, targets, args.timeout)
        timing.active = False
        results["reproduce"] = {
            "wall_s": [r.wall_s for r in rows],
            "sim_s": [r.sim_s for r in rows],
            "error": [r.error for r in rows],
        }
        if sim and args.learn_iterations > 0:
            results["learn"] = learn_request(graph, rig, rows, args)
        if sim:
            results["clock_speed"] = (graph.now() - sim0) / (time.monotonic() - wall0)
        else:
            results |= timing.summary()
    finally:
        if graph is not None:
            graph.close()
        rig.stop()
    return results


def reproduce_rows(graph: GraphClient, rig: Rig, targets: Targets, timeout: float) -> list[Row]:
    """A reproduce request per target, in order (RigError on the first that fails)."""
    rows = []
    for j, target, action in zip(targets.indices, targets.features, targets.actions):
        row = Row("reproduce", "reproduce", int(j), target, action)
        graph.call(row, rig, timeout)
        if not row.success:
            raise RigError(f"reproduce request failed: {row.message}")
        rows.append(row)
    return rows


def learn_request(graph: GraphClient, rig: Rig, rows: list[Row], args: argparse.Namespace) -> dict[str, Any]:
    """One learn request on the worst-reproduced target, until it converges or spends its budget."""
    worst = max(rows, key=lambda r: r.error)
    tolerance = min(args.learn_tolerance, 0.5 * worst.error)  # as softarm-demo: something to learn
    row = Row("learn", "learn", worst.sd_index, worst.target, worst.sd_action)
    print(
        f"sim time: a learn request (error {worst.error:.4f}, tolerance {tolerance:.4g}, "
        f"<= {args.learn_iterations} iterations) ...",
        file=sys.stderr,
        flush=True,
    )
    graph.call(
        row,
        rig,
        args.timeout * args.learn_iterations,
        max_iterations=args.learn_iterations,
        tolerance=tolerance,
    )
    return {
        "wall_s": row.wall_s,
        "sim_s": row.sim_s,
        "iterations": row.iterations,
        "tolerance": tolerance,
        "error_before": worst.error,
        "error": row.error,
        "message": row.message,
        "converged": row.message.startswith("converged"),
    }


# --speed: (fidelity, modules) of each arm
ARMS = {"pcc": ("kinematic", 1), "twin": ("twin", 1), "pcc-2": ("kinematic", 2), "twin-2": ("twin", 2)}


def cpu_seconds(pid: int) -> float:
    """User + system CPU of a process so far (Linux /proc), s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def speed_phase(args: argparse.Namespace, env: dict[str, str], arm: str, log_dir: Path) -> dict[str, Any]:
    """The graph of one arm as fast as it goes: sim s per wall s and CPU s per sim s per node."""
    fidelity, modules = ARMS[arm]
    policy = trained_policy(
        args.policy if modules == 1 else Path(f"runs/policy-{modules}modules/policy.npz"), args.seed, env, modules
    )
    n = 3 * modules
    cpg = {f"amplitude_{j}": 0.01 for j in range(1, n + 1)} | {"horizon_s": float(args.horizon)}
    config = RigConfig(
        time_scale=args.time_scale,
        policy_file=policy,
        save_file=log_dir / "learned.npz",
        fidelity=fidelity,
        modules=modules,
        seed=args.seed,
        overrides={"cpg_node": cpg, "sim_node": {"clock_period_s": float(args.clock_period)}},
    )
    rig = Rig(config, log_dir, env)
    graph = None
    try:
        rig.start_nodes(args.timeout)
        graph = GraphClient(None, True)
        graph.wait_ready(rig, args.timeout)
        start = graph.now()
        rig.wait(lambda: graph.now() > start + args.warmup_s, args.timeout, "the warm-up")
        procs = {m.name: m.pid for m in rig.procs}
        cpu0 = {name: cpu_seconds(pid) for name, pid in procs.items()}
        wall0, sim0, load0 = time.monotonic(), graph.now(), os.getloadavg()[0]
        end = wall0 + args.speed_s
        rig.wait(lambda: time.monotonic() >= end, args.speed_s + 10.0, "the speed window")
        wall, sim = time.monotonic() - wall0, graph.now() - sim0
        cpu = {name: cpu_seconds(pid) - cpu0[name] for name, pid in procs.items()}
        sim_log = next(m for m in rig.procs if m.name == "sim_node").output()
        waits = re.findall(r"(\d+) % of it waiting for the CPG", sim_log)
        return {
            "arm": arm,
            "fidelity": fidelity,
            "modules": modules,
            "horizon_s": args.horizon,
            "clock_period_s": args.clock_period,
            "time_scale": args.time_scale,
            "speed": sim / wall,
            "sim_s": sim,
            "wall_s": wall,
            "cpu_s_per_sim_s": {name: c / max(sim, 1e-9) for name, c in cpu.items()},
            # sim_node's own figure over its last 10 s status period
            "waiting_for_cpg_pct": int(waits[-1]) if waits else None,
            "load": [load0, os.getloadavg()[0]],
        }
    finally:
        if graph is not None:
            graph.close()
        rig.stop()


def print_speed(rows: list[dict[str, Any]], env: dict[str, str]) -> None:
    print(f"\nROS 2 graph as fast as it goes (ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, {os.cpu_count()} cores)")
    for r in rows:
        cpu = ", ".join(f"{k.removesuffix('_node')} {v:.3f}" for k, v in r["cpu_s_per_sim_s"].items())
        print(
            f"  {r['arm']:7s} horizon {r['horizon_s']:g} s, /clock every {r['clock_period_s']:g} s: "
            f"{r['speed']:6.2f}x real time "
            f"({r['sim_s']:.1f} s sim in {r['wall_s']:.1f} s wall, asked {r['time_scale']:g}x), "
            f"{r['waiting_for_cpg_pct']} % waiting for the CPG, load {r['load'][0]:.1f}->{r['load'][1]:.1f}; "
            f"CPU s per sim s: {cpu}"
        )


def fmt(p: dict[str, float]) -> str:
    return f"p50 {p['p50']:7.2f}  p99 {p['p99']:7.2f}  max {p['max']:7.2f}  (n={p['n']})"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    ap.add_argument(
        "--policy",
        type=Path,
        default=DEFAULT_POLICY,
        help="trained policy (its workspace.npz beside it); trained with softarm-experiment --quick when missing",
    )
    ap.add_argument("--duration", type=float, default=10.0, help="real-time jitter/latency window, wall s")
    ap.add_argument(
        "--time-scale",
        type=float,
        help="sim-time phase: sim s per wall s (default 10; with --speed 1000, sim_node's largest: as fast as it goes)",
    )
    ap.add_argument("--repeats", type=int, default=5, help="reproduce requests per phase (held-out targets)")
    ap.add_argument("--learn-iterations", type=int, default=30, help="learn request budget (0: no learn request)")
    ap.add_argument(
        "--learn-tolerance",
        type=float,
        default=0.02,
        help="the learn request converges below this (or half its starting error, if lower)",
    )
    ap.add_argument("--seed", type=int, default=0, help="targets, simulator and exploration seed")
    ap.add_argument("--timeout", type=float, default=60.0, help="wall s allowed for start-up and per request")
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    ap.add_argument("--speed", action="store_true", help="only the as-fast-as-it-goes speed of each of --arms")
    ap.add_argument("--arms", default="pcc,twin,twin-2", help=f"--speed: arms, comma-separated ({', '.join(ARMS)})")
    ap.add_argument("--horizon", type=float, default=0.1, help="--speed: cpg_node's horizon_s (0: cpg/command only)")
    ap.add_argument(
        "--clock-period", type=float, default=0.0, help="--speed: sim_node's clock_period_s (0: /clock every step)"
    )
    ap.add_argument("--speed-s", type=float, default=20.0, help="--speed: wall s measured per arm")
    ap.add_argument("--warmup-s", type=float, default=3.0, help="--speed: sim s run before measuring")
    return ap


def print_report(real: dict[str, Any], simt: dict[str, Any], args: argparse.Namespace, env: dict[str, str]) -> None:
    print(
        f"\nROS 2 graph on the simulated rig (ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, {os.cpu_count()} cores, "
        f"load {os.getloadavg()[0]:.1f})"
    )
    print("real time, 100 Hz loops, times in ms:")
    for topic in ("cpg/command", "tracker/pose"):
        print(f"  {topic:14s} inter-arrival  {fmt(real[topic]['inter_arrival_ms'])}")
        print(f"  {'':14s} stamp interval {fmt(real[topic]['stamp_interval_ms'])}")
    print(f"  pose → features latency       {fmt(real['pose_to_features_latency_ms'])}")
    rw = np.median(real["reproduce"]["wall_s"])
    sw, ss = np.median(simt["reproduce"]["wall_s"]), np.median(simt["reproduce"]["sim_s"])
    print(
        f"reproduce request (median of {args.repeats}): real time {rw:.2f} s; sim time {sw:.2f} s wall = {ss:.2f} s sim"
    )
    if "learn" in simt:
        ln = simt["learn"]
        print(
            f"learn request (tolerance {ln['tolerance']:.4f}): {ln['iterations']} iterations, error "
            f"{ln['error_before']:.4f} → {ln['error']:.4f} "
            f"({'converged' if ln['converged'] else 'not converged'}), {ln['wall_s']:.2f} s wall = "
            f"{ln['sim_s']:.2f} s sim ({ln['sim_s'] / max(ln['iterations'], 1):.2f} s sim per iteration)"
        )
    print(
        f"sim-time speed-up: /clock at {simt['clock_speed']:.2f}x real time (asked {args.time_scale:g}x); "
        f"reproduce wall time {rw / sw:.1f}x shorter than in real time"
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    env = own_dds_scope()
    rerun = ["python", "benchmarks/bench_graph.py", *(shlex.quote(a) for a in (argv or sys.argv[1:]))]
    if args.time_scale is None:
        args.time_scale = 1000.0 if args.speed else 10.0
    if args.speed:
        return speed_main(args, env, rerun)
    policy = trained_policy(args.policy, args.seed, env)
    frequency = float(Policy.load(policy).metadata.get("frequency_hz", 1.0))
    with tempfile.TemporaryDirectory(prefix="bench_graph_") as tmp:
        real = run_phase(args, env, policy, 0.0, Path(tmp) / "real", frequency)
        simt = run_phase(args, env, policy, args.time_scale, Path(tmp) / "sim", frequency)
    print_report(real, simt, args, env)
    print(f"\nrerun: {' '.join(rerun)}")
    if args.json:
        args.json.write_text(json.dumps({"real_time": real, "sim_time": simt, "argv": rerun}, indent=2))
    return 0


def speed_main(args: argparse.Namespace, env: dict[str, str], rerun: list[str]) -> int:
    arms = args.arms.split(",")
    unknown = [a for a in arms if a not in ARMS]
    if unknown:
        print(f"bench_graph: unknown arms {unknown} (arms: {', '.join(ARMS)})", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="bench_graph_") as tmp:
        rows = [speed_phase(args, env, arm, Path(tmp) / arm) for arm in arms]
    print_speed(rows, env)
    print(f"\nrerun: {' '.join(rerun)}")
    if args.json:
        args.json.write_text(json.dumps({"speed": rows, "argv": rerun}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
