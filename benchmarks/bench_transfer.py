#!/usr/bin/env python3
"""Transfer to an arm that is not the model (issue 8, item 5): zero-shot error, trials to reach
error 0.03 per held-out target and total arm trials, per plant and method.

Policy: trained on the nominal kinematic arm (``softarm-experiment --quick``, written to
``--policy`` if missing; its workspace.npz beside it holds the held-out SD2 actions).

Plants:
  nominal     the PCC arm the policy was trained on (kinematic)
  mismatched  PCC with L0 +10 % (0.275 m), d −10 % (0.045 m), b = 0.015 m, tendon 2 10 % weak
              (sim_node module_rest_length / module_actuator_radius / module_bias / tendon_gains)
  realistic   the nominal arm at fidelity realistic (actuator lag, tracker latency and noise)
  twin        the MuJoCo physics twin (sim_node fidelity twin, softarm_sim/twin.py)

Methods (every one starts from the same nominal policy):
  cacla       learn mode, learner_node refine:=cacla
  broyden     learn mode, learner_node refine:=broyden
  identify    softarm-identify on a simulated excitation of the plant's arm (its streaming arm,
              seen by the plant's tracker: noise, latency, drift where the plant has them) →
              overlay → softarm-experiment --quick --sim-params overlay → the retrained policy,
              then learn mode with refine:=broyden

Held-out targets: the policy's SD2 actions (never trained on) measured on the plant, kept where
the policy's state box holds them. Learn mode's iteration 1 is the policy's mean: its error is the
zero-shot error. A target that never reaches 0.03 within ``--budget`` counts as budget + 1 ("not
reached"). Every target starts from the method's policy as loaded (graph: learner/reload_policy
between targets), so targets do not help each other.

Arm trials: every plant call (learn iterations, stopped at 0.03), plus for ``identify`` the
excitation as ``duration / --seconds-per-trial`` trials (default 2.5 s: a learn iteration's
settle + measurement on the sim rig; the run also prints the sim seconds per iteration measured
through the graph).

Graph mode (default): sim_node with the plant's parameters + cpg_node + estimator_node +
learner_node on sim time (softarm_bringup's Rig), requests through the learner/reach_target action
(feedback per iteration). ``--core``: the same TargetSession / run_session loop in-process on
ExactPlant / CalibratedExactPlant / StreamingPlant / TwinPlant (fast; exact features on the PCC
plants, lock-in on realistic and twin).

  python benchmarks/bench_transfer.py --core --quick
  python benchmarks/bench_transfer.py --quick
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import os
import shlex
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import checkout  # noqa: E402, F401 (the checkout's packages first on sys.path)
import numpy as np

from softarm_core.layout import ArmLayout, ModuleGeometry  # noqa: E402 (after the path set-up)
from softarm_cpg.network import CPGConfig  # noqa: E402
from softarm_learner.cacla import Exploration  # noqa: E402
from softarm_learner.learner import LearnSettings  # noqa: E402
from softarm_learner.policy import Policy  # noqa: E402
from softarm_learner.target_session import TargetRequest, TargetSession, run_session  # noqa: E402
from softarm_sim.calibration import ArmCalibration, SimModel  # noqa: E402
from softarm_sim.fidelity import PRESETS, REALISTIC  # noqa: E402
from softarm_sim.plant import CalibratedExactPlant  # noqa: E402

TOLERANCE = 0.03
PLANTS = ("nominal", "mismatched", "realistic", "twin")
METHODS = ("cacla", "broyden", "identify")
DEFAULT_POLICY = Path("runs/transfer/policy.npz")
MISMATCHED = SimModel(
    ArmLayout((ModuleGeometry(0.275, 0.045, 0.015),)), ArmCalibration((1.0, 0.9, 1.0), (0.0, 0.0, 0.0))
)
COMMAND_DELAY_S = 0.1  # sim_node's default command_delay_s: the arm follows the stamps this late
# learner_node's learn-mode defaults (its PARAMS): rate 0.2, h 0.1, hindsight on.
NODE_SETTINGS = LearnSettings(rate=0.2, exploration=Exploration(0.1, 0.2, 22.0), hindsight=True)


def sim_overrides(plant: str) -> tuple[str, dict[str, Any]]:
    """(fidelity, sim_node parameter overrides) of a plant."""
    if plant == "mismatched":
        g = MISMATCHED.layout.modules[0]
        c = MISMATCHED.calibration
        return "kinematic", {
            "module_rest_length": [g.rest_length],
            "module_actuator_radius": [g.actuator_radius],
            "module_bias": [g.bias],
            "tendon_gains": list(c.gains),
            "tendon_offsets": list(c.offsets),
        }
    return {"nominal": "kinematic", "realistic": "realistic", "twin": "twin"}[plant], {}


def core_plant(plant: str, rng: np.random.Generator):
    """The in-process plant (anything with measure_one / measure)."""
    from softarm_estimator.lockin import LockInEstimator
    from softarm_sim.plant import ExactPlant, StreamingPlant

    cpg, layout = CPGConfig(), ArmLayout.uniform(1)
    if plant == "nominal":
        return ExactPlant(cpg, layout)
    if plant == "mismatched":
        return CalibratedExactPlant(cpg, MISMATCHED)
    if plant == "realistic":
        return StreamingPlant(cpg, layout, REALISTIC, LockInEstimator, rng, reset_estimator=True)
    from softarm_sim.twin import TwinPlant
    from softarm_sim.twin_params import load_params

    return TwinPlant(cpg, layout, LockInEstimator, rng, load_params())


def measure(plant_obj, actions: np.ndarray) -> np.ndarray:
    if hasattr(plant_obj, "measure") and not hasattr(plant_obj, "arm"):
        return plant_obj.measure(actions)
    return np.array([plant_obj.measure_one(a) for a in actions])


def held_out_targets(plant: str, policy: Policy, workspace: Path, n: int, seed: int) -> np.ndarray:
    """The policy's SD2 actions measured on the plant (its core model), inside the policy's box."""
    with np.load(workspace) as ws:
        actions, test = ws["actions"], ws["test"]
    order = np.random.default_rng(seed).permutation(test)
    chosen: list[np.ndarray] = []
    obj = core_plant(plant, np.random.default_rng(seed + 1))
    for start in range(0, len(order), 2 * n):
        feats = measure(obj, actions[order[start : start + 2 * n]])
        ok = np.isfinite(feats).all(1)
        ok[ok] = policy.knows(feats[ok], 0.0)
        chosen.extend(feats[ok])
        if len(chosen) >= n:
            break
    if len(chosen) < n:
        raise SystemExit(f"only {len(chosen)} held-out targets of {plant} inside the policy's box (asked {n})")
    return np.array(chosen[:n])


# ------------------------------------------------------------------------------ identification


def identify_plant(
    plant: str, duration_s: float, seed: int, work: Path, retrain_args: dict[str, Any]
) -> dict[str, Any]:
    """Excite the plant's streaming arm, identify, write the overlay, retrain on it."""
    from softarm_experiment.config import ExperimentConfig
    from softarm_experiment.experiment import run_experiment
    from softarm_sim.arm import SimulatedArm
    from softarm_sim.identify import identify
    from softarm_sim.identify_excitation import ExcitationDesign, excitation
    from softarm_sim.identify_recording import IdentifyError, Recording
    from softarm_sim.identify_report import write_overlay

    rng = np.random.default_rng(seed + 11)
    layout = ArmLayout.uniform(1)
    if plant == "twin":
        from softarm_sim.twin import TWIN_TRACKER, TwinArm
        from softarm_sim.twin_params import load_params

        arm = TwinArm(layout, load_params(), TWIN_TRACKER, rng)
    elif plant == "mismatched":
        arm = SimulatedArm(MISMATCHED.layout, PRESETS["kinematic"], rng, MISMATCHED.calibration)
    else:
        arm = SimulatedArm(layout, PRESETS[{"nominal": "kinematic", "realistic": "realistic"}[plant]], rng)
    t, x, v = excitation(layout.n_tendons, ExcitationDesign(duration_s=duration_s))
    st, sp, sq = [], [], []
    for k in range(len(t)):
        for s in arm.advance(t[k] + COMMAND_DELAY_S, x[k]):
            st.append(s.stamp)
            sp.append(s.position)
            sq.append(s.orientation)
    rec = Recording(t, x, np.array(st), np.array(sp), v, f"{plant} excitation", np.array(sq))
    cpu0 = time.process_time()
    try:
        result = identify(rec)
    except IdentifyError as exc:
        return {"error": str(exc), "excitation_s": duration_s}
    overlay = write_overlay(result, work / f"identified_{plant}.yaml")
    p = result.parameters
    out: dict[str, Any] = {
        "excitation_s": duration_s,
        "overlay": str(overlay),
        "identify_cpu_s": time.process_time() - cpu0,
        "rest_arc": float(p.rest_arc[0]),
        "radius": float(p.radius[0]),
        "gains": [float(g) for g in p.gains],
    }
    cpu0 = time.process_time()
    config = ExperimentConfig(seed=seed, sim_params=str(overlay), **retrain_args)
    policy = run_experiment(config).policy
    path = work / f"retrained_{plant}" / "policy.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    policy.save(path)
    out |= {"policy": str(path), "retrain_cpu_s": time.process_time() - cpu0}
    return out


# ------------------------------------------------------------------------------ learn sessions


@dataclass
class TargetRun:
    errors: list[float] = field(default_factory=list)  # per iteration, 1-based order
    failed: str = ""

    def trials_to(self, budget: int) -> int:
        for i, e in enumerate(self.errors, 1):
            if e < TOLERANCE:
                return i
        return budget + 1


def core_sessions(
    plant: str, policy_path: Path, refine: str, targets: np.ndarray, budget: int, seed: int
) -> list[TargetRun]:
    base = Policy.load(policy_path)
    settings = replace(NODE_SETTINGS, refine=refine)
    obj = core_plant(plant, np.random.default_rng(seed + 3))
    runs = []
    for i, target in enumerate(targets):
        run = TargetRun()
        session = TargetSession(
            TargetRequest(np.asarray(target, float), "learn", budget, TOLERANCE, False),
            copy.deepcopy(base),
            settings,
            np.random.default_rng(seed + 100 + i),
        )
        run_session(session, obj, after_record=lambda _s, it, r=run: r.errors.append(float(it.error)))
        runs.append(run)
    return runs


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
                runs.append(run)
                continue
            rig.wait(
                lambda w=watch: w.ended() or w.result() is not None, timeout * (1 + budget / 4), f"target {i}'s end"
            )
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
            runs.append(run)
        rig.check()
    except RigError as exc:
        info["error"] = str(exc)[:500]
    finally:
        if graph is not None:
            graph.close()
        rig.stop()
    return runs, info


# ------------------------------------------------------------------------------ report


def summarise(runs: list[TargetRun], budget: int, extra_trials: int) -> dict[str, Any]:
    t = np.array([r.trials_to(budget) for r in runs])
    zero = np.array([r.errors[0] if r.errors else np.nan for r in runs])
    spent = int(sum(min(len(r.errors), budget) for r in runs))
    return {
        "targets": len(runs),
        "zero_shot_mean": float(np.nanmean(zero)),
        "zero_shot_median": float(np.nanmedian(zero)),
        "median_trials": float(np.median(t)),
        "max_trials": int(t.max()),
        "reached": int(np.sum(t <= budget)),
        "within_8": int(np.sum(t <= 8)),
        "not_reached": int(np.sum(t > budget)),
        "learn_trials": spent,
        "identify_trials": extra_trials,
        "total_arm_trials": spent + extra_trials,
        "trials": t.tolist(),
        "failed": [r.failed for r in runs if r.failed],
    }


def plot(rows: dict[str, dict[str, dict]], budget: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plants = list(rows)
    fig, ax = plt.subplots(figsize=(8, 4))
    width = 0.8 / len(METHODS)
    for k, method in enumerate(METHODS):
        xs, med, mx = [], [], []
        for i, p in enumerate(plants):
            r = rows[p].get(method)
            if r and "median_trials" in r:
                xs.append(i + (k - 1) * width)
                med.append(r["median_trials"])
                mx.append(r["max_trials"] - r["median_trials"])
        ax.bar(xs, med, width, yerr=[np.zeros(len(mx)), mx], capsize=3, label=f"{method} (median, bar to max)")
    ax.axhline(8, color="k", ls="--", lw=0.8, label="target: max 8")
    ax.axhline(budget + 1, color="r", ls=":", lw=0.8, label="not reached (budget + 1)")
    ax.set_xticks(range(len(plants)), plants)
    ax.set_ylabel(f"trials to error {TOLERANCE}")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="20 targets, budget 12 (CI-sized)")
    ap.add_argument("--core", action="store_true", help="in-process plants instead of the node graph (fast)")
    ap.add_argument("--targets", type=int, help="held-out targets per plant (default 30, --quick 20)")
    ap.add_argument("--budget", type=int, help="learn iterations per target (default 20, --quick 12)")
    ap.add_argument("--plants", default=",".join(PLANTS), help=f"comma-separated subset of {','.join(PLANTS)}")
    ap.add_argument("--methods", default=",".join(METHODS), help=f"comma-separated subset of {','.join(METHODS)}")
    ap.add_argument(
        "--policy",
        type=Path,
        default=DEFAULT_POLICY,
        help="the nominal policy (workspace.npz beside it); trained with softarm-experiment --quick if missing",
    )
    ap.add_argument(
        "--train-args",
        default="--quick",
        help="softarm-experiment options for a missing --policy (the nominal kinematic arm)",
    )
    ap.add_argument("--excitation-s", type=float, default=40.0, help="identification excitation, s (<= 60)")
    ap.add_argument(
        "--seconds-per-trial",
        type=float,
        default=2.5,
        help="arm seconds one learn trial takes: converts the excitation into trials",
    )
    ap.add_argument("--time-scale", type=float, default=10.0, help="graph: sim s per wall s (PCC plants)")
    ap.add_argument("--twin-time-scale", type=float, default=4.0, help="graph: sim s per wall s on the twin")
    ap.add_argument("--timeout", type=float, default=90.0, help="graph: wall s for start-up and per answer")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("runs/transfer"), help="transfer.json and transfer.png go here")
    args = ap.parse_args(argv)
    n = args.targets or (20 if args.quick else 30)
    budget = args.budget or (12 if args.quick else 20)
    plants = [p for p in args.plants.split(",") if p]
    methods = [m for m in args.methods.split(",") if m]
    bad = [p for p in plants if p not in PLANTS] + [m for m in methods if m not in METHODS]
    if bad:
        ap.error(f"unknown plants/methods: {bad}")
    from softarm_bringup.demo import own_dds_scope, trained_policy

    env = own_dds_scope()
    policy_path = trained_policy(args.policy, args.seed, env, train_args=args.train_args)
    policy = Policy.load(policy_path)
    args.out.mkdir(parents=True, exist_ok=True)
    retrain = {"workspace_size": 600, "epochs": 4, "first_iterations": 200, "later_iterations": 20}  # --quick
    rows: dict[str, dict[str, dict]] = {}
    cpu_start = time.process_time()
    with tempfile.TemporaryDirectory(prefix="bench_transfer_") as tmp:
        work = Path(tmp)
        for plant in plants:
            rows[plant] = {}
            print(f"== {plant}: measuring held-out targets ...", file=sys.stderr, flush=True)
            targets = held_out_targets(plant, policy, policy_path.parent / "workspace.npz", n, args.seed)
            for method in methods:
                print(f"   {plant} / {method} ...", file=sys.stderr, flush=True)
                cpu0, wall0 = time.process_time(), time.monotonic()
                path, extra, ident = policy_path, 0, {}
                if method == "identify":
                    ident = identify_plant(plant, args.excitation_s, args.seed, work, retrain)
                    if "error" in ident:
                        rows[plant][method] = {"identification": ident}
                        print(f"   identification failed: {ident['error']}", file=sys.stderr)
                        continue
                    path = Path(ident["policy"])
                    # the retrained policy outlives the temporary directory
                    keep = args.out / f"retrained_{plant}.npz"
                    keep.write_bytes(path.read_bytes())
                    ident["policy"] = str(keep)
                    extra = int(np.ceil(args.excitation_s / args.seconds_per_trial))
                refine = "broyden" if method == "identify" else method
                if args.core:
                    runs, info = core_sessions(plant, path, refine, targets, budget, args.seed), {}
                else:
                    scale = args.twin_time_scale if plant == "twin" else args.time_scale
                    runs, info = graph_sessions(
                        plant, path, refine, targets, budget, args.seed, scale, args.timeout, work, env
                    )
                row = summarise(runs, budget, extra) if runs else {"targets": 0}
                if info.get("iterations"):
                    info["sim_s_per_iteration"] = info["sim_s"] / info["iterations"]
                row |= {"graph": info} if info else {}
                row |= {"identification": ident} if ident else {}
                row |= {"cpu_s": time.process_time() - cpu0, "wall_s": time.monotonic() - wall0}
                rows[plant][method] = row
                if "median_trials" in row:
                    print(
                        f"   zero-shot {row['zero_shot_mean']:.4f}, median {row['median_trials']:g}, max "
                        f"{row['max_trials']}, not reached {row['not_reached']}",
                        file=sys.stderr,
                        flush=True,
                    )
    mode = "core (in-process plants)" if args.core else "graph (sim_node + cpg_node + estimator_node + learner_node)"
    print(
        f"\ntransfer of a nominal policy ({policy_path}); {mode}; {n} held-out targets per plant; "
        f"tolerance {TOLERANCE}, budget {budget}; {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}"
    )
    head = (
        f"{'plant':11s} {'method':9s} {'zero-shot':>9s} {'median':>7s} {'max':>4s} {'<=8':>6s} "
        f"{'not reached':>11s} {'arm trials':>10s} {'cpu s':>6s}"
    )
    print(head)
    for plant, by in rows.items():
        for method, r in by.items():
            if "median_trials" not in r:
                why = r.get("identification", {}).get("error") or r.get("graph", {}).get("error", "no result")
                print(f"{plant:11s} {method:9s} failed: {why[:120]}")
                continue
            mx = f"{r['max_trials']}" if r["not_reached"] == 0 else f">{budget}"
            print(
                f"{plant:11s} {method:9s} {r['zero_shot_mean']:9.4f} {r['median_trials']:7.1f} {mx:>4s} "
                f"{r['within_8']:3d}/{r['targets']:<2d} {r['not_reached']:11d} {r['total_arm_trials']:10d} "
                f"{r['cpu_s']:6.1f}"
            )
    print(
        f"(zero-shot: mean error of iteration 1, the policy's mean; median/max: trials to < {TOLERANCE}, not reached "
        f"= budget + 1; arm trials: learn iterations + identify's {args.excitation_s:g} s excitation / "
        f"{args.seconds_per_trial:g} s per trial; cpu s: this process only)"
    )
    given = argv if argv is not None else sys.argv[1:]
    rerun = ["python", "benchmarks/bench_transfer.py", *(shlex.quote(a) for a in given)]
    print("rerun: " + " ".join(rerun))
    out = {
        "mode": "core" if args.core else "graph",
        "policy": str(policy_path),
        "tolerance": TOLERANCE,
        "budget": budget,
        "targets": n,
        "seconds_per_trial": args.seconds_per_trial,
        "excitation_s": args.excitation_s,
        "load": os.getloadavg()[0],
        "cpu_s": time.process_time() - cpu_start,
        "argv": rerun,
        "plants": rows,
    }
    (args.out / "transfer.json").write_text(json.dumps(out, indent=2))
    plot(rows, budget, args.out / "transfer.png")
    print(f"wrote {args.out / 'transfer.json'} and {args.out / 'transfer.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
