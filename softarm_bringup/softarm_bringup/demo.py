"""``softarm-demo``: the main job. A trained policy draws held-out target rhythms on the simulated
rig, through the ROS 2 node graph.

1. Makes sure a policy exists (``--policy``; trains one with ``softarm-experiment`` when it is
   missing or with ``--retrain``; its progress bar shows).
2. Brings up the simulated rig (:mod:`softarm_bringup.bringup`: sim_node owning sim time at
   ``--time-scale``, cpg_node, estimator_node, learner_node, separate processes).
3. Sends ``--targets`` held-out targets (SD2 of the policy's workspace.npz) to
   ``/softarm/learner/set_target`` in reproduce mode (what ``ros2 service call`` does), then one
   learn request on the worst of them and a reproduce of it afterwards (``--learn-iterations``),
   recording ``/softarm/tracker/pose`` throughout (and a rosbag2 MCAP of the run).
4. Prints and saves a summary table (``summary.json``), the trajectories (``trajectories.npz``)
   and one PNG per request: the recorded tip trajectory against the target's ideal trajectory
   (the exact steady state of the CPG action that produced the target in SD).

Every process it starts is stopped on exit, on Ctrl-C, on SIGTERM and on error.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import shlex
import shutil
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from softarm_core.atomic import atomic_open, write_json
from softarm_learner.policy import Policy, PolicyError
from softarm_learner.reward import error as feature_error

from .bringup import (
    DEFAULT_POLICY,
    NAMESPACE,
    Rig,
    RigConfig,
    RigError,
    Supervisor,
    dds_environment,
    graph_missing,
)

DEFAULT_TRAIN_ARGS = "--quick"  # ~12 s of CPU; the default protocol is ~1.5 min on a free core
POSE_TOPIC = "tracker/pose"
# The recorded steady motion must be the applied action's exact steady state (kinematic
# simulator: within micrometres); much further off, the action never reached the arm.
MOTION_TOLERANCE_M = 2e-3
SERVICE = f"{NAMESPACE}/learner/set_target"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="softarm-demo",
        description="The main job: bring up the simulated rig (four ROS 2 nodes, sim time), have a trained policy "
        "reproduce held-out targets through the learner_node's SetTarget service, learn one of them a little "
        "further, record the tip trajectories, and write a summary table and plots.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("runs/demo"),
        help="output directory: summary.json, trajectories.npz, PNGs, bag/, logs/",
    )
    p.add_argument(
        "--modules",
        type=int,
        default=1,
        choices=range(1, 11),
        metavar="N",
        help="arm modules in series, three tendons each (1..10)",
    )
    p.add_argument(
        "--policy",
        type=Path,
        help=f"policy file; its directory must also hold the workspace.npz it was trained on. Trained "
        f"(softarm-experiment --modules N) when missing (default: {DEFAULT_POLICY} for one module, "
        f"runs/policy-Nmodules/policy.npz for N)",
    )
    p.add_argument("--retrain", action="store_true", help="train the policy even if the file exists")
    p.add_argument(
        "--train-args",
        default=DEFAULT_TRAIN_ARGS,
        help="options for softarm-experiment when training, as one word: --train-args='--quick --epochs 2'; "
        "--train-args='' for the paper's default budget (~1.5 min on a free core)",
    )
    p.add_argument("--targets", type=int, default=5, help="number of held-out (SD2) targets to reproduce")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed for choosing targets, for training, for the simulator and the learner's exploration",
    )
    p.add_argument(
        "--time-scale",
        type=float,
        default=10.0,
        help="sim seconds per wall second (sim_node owns /clock); 0 = real time on the wall clock",
    )
    p.add_argument(
        "--learn-iterations",
        type=int,
        default=10,
        help="budget of one learn request on the worst reproduced target (0 = no learn request)",
    )
    p.add_argument(
        "--learn-tolerance",
        type=float,
        default=0.02,
        help="the learn request stops below this error (or half the error it starts from, if lower)",
    )
    p.add_argument(
        "--record-periods",
        type=float,
        default=2.0,
        help="keep recording this many CPG periods after each response (the plotted steady window)",
    )
    p.add_argument("--request-timeout", type=float, default=120.0, help="wall seconds allowed per request")
    p.add_argument("--startup-timeout", type=float, default=60.0, help="wall seconds allowed for the rig to come up")
    p.add_argument("--no-bag", action="store_true", help="do not write the rosbag2 (MCAP) recording OUT/bag")
    p.add_argument(
        "--domain-id",
        type=int,
        help="ROS_DOMAIN_ID of the rig (default: the environment's, else one derived from the pid, so "
        "two demos on one machine do not meet)",
    )
    p.add_argument(
        "--network",
        action="store_true",
        help="keep the environment's DDS discovery range (default: LOCALHOST, this machine only)",
    )
    return p


# ------------------------------------------------------------------------------------ the policy


def own_dds_scope(domain_id: int | None = None, localhost_only: bool = True) -> dict[str, str]:
    """Give this process (and what it starts) a DDS scope: ``domain_id``, else the environment's
    ROS_DOMAIN_ID, else one derived from the pid (two runs on one machine do not meet); discovery
    on this machine unless ``localhost_only`` is false. Returns the environment for children."""
    domain = domain_id
    if domain is None and "ROS_DOMAIN_ID" not in os.environ:
        domain = 1 + os.getpid() % 101
    env = dds_environment(os.environ, domain, localhost_only)
    os.environ.update(env)  # this process's own nodes join the same domain
    return env


def trained_policy(policy: Path, seed: int, env: dict[str, str], modules: int = 1, train_args: str = "--quick") -> Path:
    """``policy``, trained first (softarm-experiment ``train_args``) when the file is missing."""
    trainer = Supervisor(env=env)
    try:
        return ensure_policy(
            argparse.Namespace(policy=policy, retrain=False, seed=seed, modules=modules, train_args=train_args), trainer
        )
    finally:
        trainer.stop()


def ensure_policy(args: argparse.Namespace, supervisor: Supervisor) -> Path:
    """The policy path, after training one if needed (output shown live)."""
    policy = args.policy
    if policy.is_file() and not args.retrain:
        return policy
    out = policy.parent
    cmd = [
        sys.executable,
        "-m",
        "softarm_experiment.cli",
        "--out",
        str(out),
        "--seed",
        str(args.seed),
        "--modules",
        str(args.modules),
        *shlex.split(args.train_args),
    ]
    why = "retraining (--retrain)" if policy.is_file() else f"no policy at {policy}"
    log(f"{why}: training one with `softarm-experiment {' '.join(cmd[3:])}`")
    proc = supervisor.start("softarm-experiment", cmd, capture=False)
    code = proc.popen.wait()
    if code != 0:
        raise RigError(f"softarm-experiment failed with exit code {code}")
    if policy.name != "policy.npz":  # the experiment always writes OUT/policy.npz
        os.replace(out / "policy.npz", policy)
    return policy


@dataclass
class Targets:
    indices: np.ndarray  # into SD
    features: np.ndarray  # (n, 5)
    actions: np.ndarray  # (n, 5): the SD actions that produced them


def load_targets(workspace: Path, n: int, seed: int) -> Targets:
    if not workspace.is_file():
        raise PolicyError(f"no {workspace} beside the policy (the SD/SD2 split it was trained on): use --retrain")
    with np.load(workspace) as ws:
        features, actions, test = ws["features"], ws["actions"], ws["test"]
    if n > len(test):
        raise ValueError(f"--targets {n}: the workspace holds only {len(test)} held-out targets")
    chosen = np.sort(np.random.default_rng(seed).choice(test, size=n, replace=False))
    return Targets(chosen, features[chosen], actions[chosen])


# --------------------------------------------------------------------------------- the ROS side


@dataclass
class Row:
    """One request of the demo."""

    label: str
    mode: str
    sd_index: int
    target: np.ndarray
    sd_action: np.ndarray
    success: bool = False
    message: str = ""
    achieved: np.ndarray = field(default_factory=lambda: np.full(5, np.nan))
    cpg_params: np.ndarray = field(default_factory=lambda: np.full(5, np.nan))
    error: float = math.nan
    iterations: int = 0
    wall_s: float = math.nan
    sim_s: float = math.nan
    t_start: float = math.nan  # pose stamps (node clock: sim time on a sim-time rig)
    t_response: float = math.nan
    t_end: float = math.nan


class GraphClient:
    """The demo's rclpy node, spun in a background thread: SetTarget client, pose recording, progress."""

    def __init__(self, bag_path: Path | None, sim_time: bool, setup: Callable[[Any], None] | None = None) -> None:
        """``setup(node)``: extra subscriptions etc., made before the spinning starts."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter import Parameter
        from rclpy.serialization import deserialize_message
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import Float64MultiArray

        from softarm_interfaces.srv import SetTarget

        from .bag import BagRecorder

        # Python's own SIGINT handling (KeyboardInterrupt in the main thread) drives the cleanup.
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        self._rclpy = rclpy
        # On sim time the node clock follows /clock: "now" stays right even when the pose queue
        # runs behind, and the bag's timestamps are sim time (ros2 bag record --use-sim-time).
        self.node = rclpy.create_node(
            f"softarm_demo_{os.getpid()}",
            namespace=NAMESPACE,
            parameter_overrides=[Parameter("use_sim_time", value=sim_time)],
        )
        self._lock = threading.Lock()
        self._stamps: list[float] = []
        self._positions: list[tuple[float, float, float]] = []
        self._last_progress: tuple[str | None, str | None] = (None, None)
        self._deserialize = lambda raw: deserialize_message(raw, PoseStamped)
        topics = {POSE_TOPIC: PoseStamped}
        if bag_path is not None:  # the rest of what `ros2 bag record` would take in the demo
            topics |= {
                "cpg/params": Float64MultiArray,
                "estimator/features": Float64MultiArray,
                "learner/progress": DiagnosticStatus,
            }
        self.recorder = BagRecorder(self.node, bag_path, topics, on_message={POSE_TOPIC: self._on_pose})
        self.node.create_subscription(DiagnosticStatus, "learner/progress", self._on_progress, 100)
        self.client = self.node.create_client(SetTarget, "learner/set_target")
        self._srv = SetTarget
        if setup is not None:
            setup(self.node)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name="demo-spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            self.executor.spin()
        except (ExternalShutdownException, KeyboardInterrupt):
            pass

    def _on_pose(self, raw: bytes, _recv_ns: int) -> None:
        msg = self._deserialize(raw)
        p = msg.pose.position
        with self._lock:
            self._stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
            self._positions.append((p.x, p.y, p.z))

    def _on_progress(self, msg: Any) -> None:
        v = {kv.key: kv.value for kv in msg.values}
        key = (v.get("request"), v.get("iteration"))
        # One line per finished learn iteration (the next one's start repeats its error).
        if v.get("mode") == "learn" and v.get("error") not in (None, "", "nan") and key != self._last_progress:
            self._last_progress = key
            log(
                f"    learn request #{v.get('request')} iteration {v.get('iteration')}/{v.get('max_iterations')}: "
                f"error {float(v['error']):.4f}, σ {float(v.get('sigma', 'nan')):.3g} ({v.get('state')})"
            )

    def now(self) -> float:
        """The node clock, s (sim time on a sim-time rig; 0 before the first /clock)."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def latest_stamp(self) -> float:
        with self._lock:
            return self._stamps[-1] if self._stamps else math.nan

    def poses(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            t = np.array(self._stamps)
            p = np.array(self._positions).reshape(-1, 3)
        keep = (t >= t0) & (t <= t1)
        return t[keep], p[keep]

    def all_poses(self) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            return np.array(self._stamps), np.array(self._positions).reshape(-1, 3)

    def wait_ready(self, rig: Rig, timeout: float) -> None:
        rig.wait(
            lambda: (
                self.client.service_is_ready()
                and not graph_missing(self.node, rig.config)
                and self._stamps
                and self.now() > 0
            ),
            timeout,
            lambda: f"the rig to come up (missing: {', '.join(graph_missing(self.node, rig.config)) or 'poses'})",
        )

    def call(self, row: Row, rig: Rig, timeout: float, *, max_iterations: int = 0, tolerance: float = 0.0) -> None:
        """Send row's target in row.mode, wait for the response, fill in the row."""
        ax, ay, az, pyx, pzx = (float(v) for v in row.target)
        req = self._srv.Request(
            amplitude_x=ax,
            amplitude_y=ay,
            amplitude_z=az,
            phase_yx=pyx,
            phase_zx=pzx,
            mode=row.mode,
            max_iterations=max_iterations,
            tolerance=tolerance,
            wait=True,
        )
        row.t_start = self.now()
        wall0 = time.monotonic()
        future = self.client.call_async(req)
        rig.wait(future.done, timeout, f"the response to {row.label}")
        row.wall_s = time.monotonic() - wall0
        row.t_response = self.now()
        row.sim_s = row.t_response - row.t_start
        resp = future.result()
        row.success, row.message = bool(resp.success), resp.message
        row.achieved, row.cpg_params = np.array(resp.achieved, float), np.array(resp.cpg_params, float)
        row.error, row.iterations = float(resp.error), int(resp.iterations)

    def close(self) -> None:
        self.recorder.close()
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown()
        self._thread.join(timeout=2.0)


# ------------------------------------------------------------------------------------ outputs


def log(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _mm(v: np.ndarray) -> str:
    return " ".join(f"{1e3 * x:5.2f}" for x in v)


def _deg(v: np.ndarray) -> str:
    return " ".join(f"{math.degrees(x):7.1f}" for x in v)


def format_table(rows: list[Row]) -> str:
    head = (
        f"{'#':>2} {'request':<26} {'SD':>5}  {'target Ax Ay Az mm':<17} {'φYX φZX °':<15}  "
        f"{'achieved Ax Ay Az':<17} {'φYX φZX °':<15}  {'error':>6} {'iters':>5} {'wall s':>6} {'sim s':>6}"
    )
    lines = [head, "-" * len(head)]
    for i, r in enumerate(rows, 1):
        lines.append(
            f"{i:>2} {r.label:<26} {r.sd_index:>5}  {_mm(r.target[:3]):<17} {_deg(r.target[3:]):<15}  "
            f"{_mm(r.achieved[:3]):<17} {_deg(r.achieved[3:]):<15}  {r.error:6.4f} {r.iterations:>5} "
            f"{r.wall_s:6.2f} {r.sim_s:6.2f}" + ("" if r.success else f"  FAILED: {r.message}")
        )
    repro = [r.error for r in rows if r.mode == "reproduce" and "after learn" not in r.label and r.success]
    if repro:
        lines.append(f"mean reproduce error over {len(repro)} held-out targets: {np.mean(repro):.4f}")
    return "\n".join(lines)


def fundamental_phase(t: np.ndarray, y: np.ndarray, omega: float) -> float:
    """ϕ of y(t) ≈ m + A cos(ωt + ϕ) + second harmonic (least squares over whole periods)."""
    design = np.column_stack(
        [np.ones_like(t), np.cos(omega * t), np.sin(omega * t), np.cos(2 * omega * t), np.sin(2 * omega * t)]
    )
    coef = np.linalg.lstsq(design, y, rcond=None)[0]
    return float(np.angle(coef[1] - 1j * coef[2]))


def align_axis(target: np.ndarray) -> int:
    """x, the reference of both phase features, unless x barely moves."""
    return 0 if target[0] > 2e-4 else int(np.argmax(target[:3]))


def aligned_ideal(
    action: np.ndarray, t: np.ndarray, recorded: np.ndarray, frequency_hz: float, axis: int
) -> np.ndarray:
    """The exact steady tip trajectory of ``action`` at times t, shifted so that its phase on
    ``axis`` matches the recording's (the features' phases are all relative to one axis)."""
    from softarm_core.layout import ArmLayout
    from softarm_cpg.network import CPGConfig
    from softarm_sim.steady import steady_tip

    samples, period, omega = 256, 1.0 / frequency_hz, 2 * math.pi * frequency_hz
    arm = ArmLayout.for_action_size(len(action))  # the demo's simulated arm: default modules
    ideal = steady_tip(action, CPGConfig(frequency_hz), arm, samples=samples)  # (samples, 3)
    grid = np.arange(samples) * period / samples
    shift = (fundamental_phase(t, recorded[:, axis], omega) - fundamental_phase(grid, ideal[:, axis], omega)) / omega
    s = np.mod(t + shift, period)
    return np.column_stack([np.interp(s, grid, ideal[:, k], period=period) for k in range(3)])


def plot_row(
    row: Row, t: np.ndarray, p: np.ndarray, frequency_hz: float, path: Path, clock: str = "sim"
) -> dict[str, float]:
    """One PNG: x/y/z against time over the steady window and a 3-D view; returns the RMS gaps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axis = align_axis(row.target)
    ideal = aligned_ideal(row.sd_action, t, p, frequency_hz, axis)
    applied = aligned_ideal(row.cpg_params, t, p, frequency_hz, axis) if np.all(np.isfinite(row.cpg_params)) else None
    tt = t - t[0]
    fig = plt.figure(figsize=(12, 6.5))
    grid = fig.add_gridspec(3, 2, width_ratios=(1.5, 1))
    for k, name in enumerate("xyz"):
        ax = fig.add_subplot(grid[k, 0])
        ax.plot(tt, 1e3 * p[:, k], "-", lw=1.6, label="recorded (tracker/pose)")
        ax.plot(tt, 1e3 * ideal[:, k], "--", lw=1.4, label="ideal: SD action of the target")
        if applied is not None:
            ax.plot(tt, 1e3 * applied[:, k], "k:", lw=1.0, label="exact steady state of the applied action")
        ax.set_ylabel(f"{name} (mm)")
        if k == 0:
            ax.legend(fontsize=7, loc="upper right")
            ax.set_title(f"{row.label}: error {row.error:.4f} after {row.iterations} iteration(s)", fontsize=10)
        if k == 2:
            ax.set_xlabel(f"time (s, {clock} clock), aligned by the phase of {'xyz'[axis]}")
    ax3 = fig.add_subplot(grid[:, 1], projection="3d")
    ax3.plot(*(1e3 * p.T), "-", lw=1.6, label="recorded")
    ax3.plot(*(1e3 * ideal.T), "--", lw=1.4, label="ideal")
    ax3.set(xlabel="x (mm)", ylabel="y (mm)", zlabel="z (mm)", title="tip path")
    ax3.legend(fontsize=7)
    fig.tight_layout()
    with atomic_open(path) as fh:
        fig.savefig(fh, format="png", dpi=100)
    plt.close(fig)
    gaps = {"rms_to_ideal_m": float(np.sqrt(np.mean(np.sum((p - ideal) ** 2, axis=1))))}
    if applied is not None:
        gaps["rms_to_applied_m"] = float(np.sqrt(np.mean(np.sum((p - applied) ** 2, axis=1))))
    return gaps


def record_joint_states(node: Any, log_to: list[tuple[float, list[float]]]) -> None:
    """Keep (stamp, tendon shortenings) of every joint_states message (the twin pictures pose the arm so)."""
    from sensor_msgs.msg import JointState

    def on_joints(msg: JointState) -> None:
        log_to.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, list(msg.position)))

    node.create_subscription(JointState, f"{NAMESPACE}/joint_states", on_joints, 100)


_GL: list[bool] = []  # whether offscreen GL works, found out once per run


def twin_picture(
    row: Row, joints: list[tuple[float, list[float]]], tip_path: np.ndarray, policy: Policy, path: Path
) -> dict[str, Any]:
    """A PNG of the MuJoCo twin held at the tendon shortenings of the request's last recorded
    joint_states, with the recorded steady tip path as a red line (MUJOCO_GL=egl, or osmesa);
    where no GL can be had, one log line and nothing else."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from softarm_sim.twin import gl_available, render_pose

    if not _GL:
        ok, why = gl_available()
        _GL.append(ok)
        if not ok:
            log(f"no offscreen GL ({why}): skipping the twin pictures")
    frames = [x for t, x in joints if t <= row.t_end and len(x) == policy.layout.n_tendons]
    if not _GL[0] or not frames:
        return {}
    import matplotlib.image

    image = render_pose(policy.layout, np.array(frames[-1]), tip_path)
    with atomic_open(path) as fh:
        matplotlib.image.imsave(fh, image, format="png")
    return {"twin_picture": path.name}


def row_json(row: Row, extra: dict[str, Any]) -> dict[str, Any]:
    def floats(v: np.ndarray) -> list[float | None]:
        return [float(x) if math.isfinite(x) else None for x in v]

    def num(x: float) -> float | None:
        return float(x) if math.isfinite(x) else None

    return {
        "label": row.label,
        "mode": row.mode,
        "sd_index": row.sd_index,
        "target": floats(row.target),
        "achieved": floats(row.achieved),
        "error": num(row.error),
        "iterations": row.iterations,
        "success": row.success,
        "message": row.message,
        "cpg_params": floats(row.cpg_params),
        "sd_action": floats(row.sd_action),
        "wall_s": num(row.wall_s),
        "sim_s": num(row.sim_s),
        **extra,
    }


# --------------------------------------------------------------------------------------- main


def _raise_exit(signum: int, _frame: Any) -> None:
    raise SystemExit(128 + signum)  # SIGTERM → the same cleanup as Ctrl-C


def run(args: argparse.Namespace) -> int:
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    env = own_dds_scope(args.domain_id, not args.network)
    wall0 = time.monotonic()
    trainer = Supervisor(env=env)
    rig: Rig | None = None
    graph: GraphClient | None = None
    rows: list[Row] = []
    scratch = out / f".demo-{os.getpid()}.tmp"  # the bag grows here; moved to OUT/bag when complete
    try:
        policy_path = ensure_policy(args, trainer)
        policy = Policy.load(policy_path)
        targets = load_targets(policy_path.parent / "workspace.npz", args.targets, args.seed)
        frequency = float(policy.metadata.get("frequency_hz", 1.0))
        if policy.layout.n_modules != args.modules:
            raise RigError(
                f"{policy_path} is a policy for {policy.layout.describe()}, not {args.modules} module(s): "
                f"--retrain, or give --policy of a {args.modules}-module policy"
            )
        config = RigConfig(
            time_scale=args.time_scale,
            policy_file=policy_path,
            save_file=out / "policy_after_learn.npz",
            frequency_hz=frequency,
            seed=args.seed,
            modules=args.modules,
        )
        rig = Rig(config, out / "logs", env)
        rig.start_nodes(args.startup_timeout)
        write_json(out / "processes.json", {"demo_pid": os.getpid(), "processes": rig.describe()})
        log(
            f"rig starting on ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0')}: "
            + ", ".join(f"{m.name} (pid {m.pid})" for m in rig.procs)
            + (f"; sim time at up to {args.time_scale:g}x" if config.sim_time else "; real time")
            + f"; logs in {out / 'logs'}"
        )
        shutil.rmtree(scratch, ignore_errors=True)
        scratch.mkdir()
        (out / "policy_after_learn.npz").unlink(missing_ok=True)  # only this run's learning counts
        for old in out.glob("target_*.png"):
            old.unlink()
        joint_log: list[tuple[float, list[float]]] = []  # joint_states, for the twin pictures
        graph = GraphClient(
            None if args.no_bag else scratch / "bag",
            config.sim_time,
            setup=lambda node: record_joint_states(node, joint_log),
        )
        graph.wait_ready(rig, args.startup_timeout)
        log(f"rig up after {time.monotonic() - wall0:.1f} s; {args.targets} held-out targets, policy {policy_path}")
        warm_up(graph, rig, targets, args, frequency)

        n = len(targets.indices)
        for i, (j, target, action) in enumerate(zip(targets.indices, targets.features, targets.actions), 1):
            row = Row(f"reproduce target {i}", "reproduce", int(j), target, action)
            run_request(graph, rig, row, args, frequency)
            rows.append(row)
            log(
                f"[{i}/{n}] {row.label}: error {row.error:.4f} ({row.message}; {row.wall_s:.2f} s wall, "
                f"{row.sim_s:.2f} s {'sim' if config.sim_time else 'wall'})"
            )
        done = [r for r in rows if r.success]
        if args.learn_iterations > 0 and done:
            worst = max(done, key=lambda r: r.error)
            k = rows.index(worst) + 1
            # Below the error it starts from, or there is nothing to learn.
            tolerance = min(args.learn_tolerance, 0.5 * worst.error)
            row = Row(
                f"learn target {k} (≤{args.learn_iterations} it.)",
                "learn",
                worst.sd_index,
                worst.target,
                worst.sd_action,
            )
            log(
                f"learn mode on target {k} (error {worst.error:.4f}): up to {args.learn_iterations} iterations, "
                f"tolerance {tolerance:.4g}"
            )
            run_request(graph, rig, row, args, frequency, max_iterations=args.learn_iterations, tolerance=tolerance)
            rows.append(row)
            log(f"    {row.message}")
            again = Row(f"reproduce {k} after learn", "reproduce", worst.sd_index, worst.target, worst.sd_action)
            run_request(graph, rig, again, args, frequency)
            rows.append(again)
            log(f"    reproduce after learning: error {worst.error:.4f} → {again.error:.4f}")
        # Everything recorded: stop the graph before the plotting (it needs the CPU more).
        t_all, p_all = graph.all_poses()
        segments = [graph.poses(r.t_start, r.t_end) for r in rows]
        graph.close()
        graph = None
        codes = rig.stop()
        if not args.no_bag:
            final = out / "bag"
            if final.exists():
                shutil.rmtree(final)
            os.replace(scratch / "bag", final)
        return write_outputs(
            out,
            args,
            rows,
            segments,
            (t_all, p_all),
            frequency,
            policy_path,
            policy,
            rig,
            codes,
            time.monotonic() - wall0,
            joints=joint_log,
        )
    except KeyboardInterrupt:
        log("interrupted: stopping every process")
        return 130
    except (RigError, PolicyError, ValueError) as exc:
        log(f"softarm-demo: error: {exc}")
        return 1
    finally:
        if graph is not None:
            graph.close()
        for sup in (rig, trainer):
            if sup is not None:
                sup.stop()
        shutil.rmtree(scratch, ignore_errors=True)


def run_request(
    graph: GraphClient, rig: Rig, row: Row, args: argparse.Namespace, frequency: float, **fields: Any
) -> None:
    for attempt in (1, 2):
        graph.call(row, rig, args.request_timeout, **fields)
        # The arm keeps the last action: record a steady window of it after the response.
        until = row.t_response + args.record_periods / frequency
        rig.wait(
            lambda u=until: graph.latest_stamp() >= u, args.request_timeout, f"{args.record_periods:g} periods of poses"
        )
        row.t_end = until
        gap, how = motion_gap(row, graph, args.record_periods, frequency)
        if not row.success or gap <= MOTION_TOLERANCE_M:
            return
        why = f"the recorded motion is {how}: its cpg/params never reached cpg_node?"
        if row.mode != "reproduce" or attempt == 2:
            row.success, row.message = False, f"{row.message}; {why}"
            return
        log(f"    warning: {why} Sending the request again.")


def warm_up(graph: GraphClient, rig: Rig, targets: Targets, args: argparse.Namespace, frequency: float) -> None:
    """Reproduce the first target until the arm follows the learner's action.

    learner_node sees cpg_node's subscription (and publishes) before cpg_node's DDS participant
    has matched the learner's writer; volatile cpg/params sent meanwhile are lost, for up to a
    few seconds after start-up. Not a demo row: only once this works are requests measured.
    """
    deadline = time.monotonic() + args.startup_timeout
    for attempt in itertools.count(1):
        row = Row("warm-up", "reproduce", int(targets.indices[0]), targets.features[0], targets.actions[0])
        graph.call(row, rig, args.request_timeout)
        if not row.success:
            raise RigError(f"warm-up request failed: {row.message}")
        row.t_end = row.t_response + args.record_periods / frequency
        rig.wait(lambda r=row: graph.latest_stamp() >= r.t_end, args.request_timeout, "poses after the warm-up")
        gap, how = motion_gap(row, graph, args.record_periods, frequency)
        if gap <= MOTION_TOLERANCE_M:
            log(f"warm-up: the arm follows the learner's actions (after {attempt} request(s))")
            return
        if time.monotonic() > deadline:
            raise RigError(
                f"the arm does not follow learner_node's actions ({how}) after {attempt} warm-up "
                "requests: is cpg_node receiving cpg/params?"
            )
        log(
            f"warm-up: request {attempt}'s action did not reach the arm ({how}; DDS discovery still in "
            "progress?); again"
        )


def motion_gap(row: Row, graph: GraphClient, periods: float, frequency: float) -> tuple[float, str]:
    """RMS distance (m) of the recorded steady window from the applied action's exact steady
    state, and a phrase saying how far off it is (for messages)."""
    t0 = row.t_end - periods / frequency
    t, p = graph.poses(t0, row.t_end)
    if len(t) < 20 or not np.all(np.isfinite(row.cpg_params)):
        return math.inf, f"only {len(t)} poses recorded in the steady window [{t0:.2f}, {row.t_end:.2f}] s"
    exact = aligned_ideal(row.cpg_params, t, p, frequency, align_axis(row.target))
    gap = float(np.sqrt(np.mean(np.sum((p - exact) ** 2, axis=1))))
    return gap, f"{1e3 * gap:.1f} mm RMS off the exact steady state of the applied action"


def write_outputs(
    out: Path,
    args: argparse.Namespace,
    rows: list[Row],
    segments: list[tuple[np.ndarray, np.ndarray]],
    everything: tuple[np.ndarray, np.ndarray],
    frequency: float,
    policy_path: Path,
    policy: Policy,
    rig: Rig,
    codes: dict[str, int],
    wall_s: float,
    joints: list[tuple[float, list[float]]] | None = None,
) -> int:
    from softarm_cpg.network import CPGConfig
    from softarm_sim.steady import steady_features

    ranges = policy.amplitude_ranges
    table, arrays = [], {"all_t": everything[0], "all_p": everything[1]}
    for k, (row, (t, p)) in enumerate(zip(rows, segments), 1):
        arrays[f"row{k:02d}_t"], arrays[f"row{k:02d}_p"] = t, p
        extra: dict[str, Any] = {"samples": int(len(t))}
        if np.all(np.isfinite(row.cpg_params)):
            # What a perfect graph would have measured for the applied action: separates the
            # policy's error from the graph's.
            exact = steady_features(row.cpg_params, CPGConfig(frequency), policy.layout)
            extra["exact_error_of_applied_action"] = float(feature_error(row.target, exact, ranges))
        steady = t >= row.t_end - args.record_periods / frequency
        if row.success and np.count_nonzero(steady) > 20:
            name = f"target_{k:02d}_{row.mode}.png"
            extra |= plot_row(
                row, t[steady], p[steady], frequency, out / name, "sim" if args.time_scale > 0 else "wall"
            )
            extra["plot"] = name
            extra |= twin_picture(row, joints or [], p[steady], policy, out / f"target_{k:02d}_{row.mode}_twin.png")
        table.append(row_json(row, extra))
    with atomic_open(out / "trajectories.npz") as fh:
        np.savez(fh, **arrays)
    text = format_table(rows)
    print(text, flush=True)
    summary = {
        "rows": table,
        "table": text.splitlines(),
        "policy": str(policy_path),
        "time_scale": args.time_scale,
        "frequency_hz": frequency,
        "seed": args.seed,
        "targets": args.targets,
        "wall_time_s": wall_s,
        "processes": [{**d, "exit_code": codes.get(d["name"])} for d in rig.describe()],
        "bag": None if args.no_bag else "bag",
        "learned_policy": "policy_after_learn.npz" if (out / "policy_after_learn.npz").is_file() else None,
    }
    write_json(out / "summary.json", summary)
    log(
        f"wrote {out}/summary.json, trajectories.npz, {sum('plot' in r for r in table)} PNGs"
        + ("" if args.no_bag else ", bag/ (rosbag2 MCAP)")
        + f"; {wall_s:.1f} s in all"
    )
    return 0 if all(r.success for r in rows) else 1


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.targets < 1:
        parser.error("--targets must be >= 1")
    if args.time_scale < 0:
        parser.error("--time-scale must be >= 0")
    if args.policy is None:
        args.policy = DEFAULT_POLICY if args.modules == 1 else Path(f"runs/policy-{args.modules}modules/policy.npz")
    signal.signal(signal.SIGTERM, _raise_exit)
    # A shell that starts a command in the background (`cmd &`, CI runners) leaves SIGINT ignored,
    # and Python then installs no KeyboardInterrupt handler: Ctrl-C must always stop the demo.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
