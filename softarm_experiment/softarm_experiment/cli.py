"""``softarm-experiment``: the paper's simulation experiment (docs/DESIGN.md §9) on the simulated arm."""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from softarm_core.atomic import atomic_open, write_json
from softarm_core.layout import ArmLayout
from softarm_learner.spaces import AMPLITUDE_M, INTER_MODULE_DEG, PHASE_21_DEG, PHASE_31_DEG, ActionSpace
from softarm_learner.workspace_fit import INIT_CHOICES

from .config import FEATURE_SOURCES, FIDELITIES, ExperimentConfig
from .experiment import ExperimentResult, run_experiment

# --quick: the same protocol on a smaller workspace and budget; well under a minute here.
QUICK = {"workspace_size": 600, "epochs": 4, "first_iterations": 200, "later_iterations": 20}


def build_parser() -> argparse.ArgumentParser:
    d = ExperimentConfig()
    p = argparse.ArgumentParser(
        prog="softarm-experiment",
        description="Reproduce the simulation experiment of 'Periodic movement learning in a soft-robotic "
        "arm' (§IV-A): build the workspace dataset SD from random CPG actions, split it 9:1, train CACLA "
        "on SD1, then measure repeatability (SD1) and generalisation (SD2). Writes metrics.json, the "
        "policy, the datasets and PNG plots to --out. The defaults are the paper's protocol, since this is "
        "its reproduction (with hindsight relabelling unless --no-hindsight); options that generalise better "
        "stay opt-in (softarm-demo trains its policy with --quick --init workspace).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=Path("runs/experiment"), help="output directory")
    p.add_argument("--seed", type=int, default=d.seed, help="random seed; the same seed gives the same metrics")
    p.add_argument(
        "--quick",
        action="store_true",
        help=f"reduced budget for a fast check ({', '.join(f'{k}={v}' for k, v in QUICK.items())}); "
        "explicit options override it",
    )
    add_protocol_arguments(p.add_argument_group("protocol"), d)
    add_learner_arguments(p.add_argument_group("learner"), d)
    simulator = p.add_argument_group("simulator")
    add_arm_arguments(simulator, d)
    add_action_range_arguments(simulator)
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    return p


def add_protocol_arguments(g: argparse._ArgumentGroup, d: ExperimentConfig) -> None:
    """The workspace, split and training schedule (unset budgets: --quick's or the paper's)."""
    g.add_argument("--workspace-size", type=int, help=f"number of random actions in SD (default {d.workspace_size})")
    g.add_argument("--test-fraction", type=float, default=d.test_fraction, help="share of SD held out as SD2")
    g.add_argument("--epochs", type=int, help=f"presentations of every SD1 target (default {d.epochs})")
    g.add_argument(
        "--first-iterations",
        type=int,
        help=f"iteration budget per target in the first epoch (default {d.first_iterations})",
    )
    g.add_argument(
        "--later-iterations",
        type=int,
        help=f"iteration budget per target in later epochs (default {d.later_iterations})",
    )
    g.add_argument("--first-rate", type=float, default=d.first_rate, help="learning rate of the first epoch")
    g.add_argument("--later-rate", type=float, default=d.later_rate, help="learning rate of later epochs")
    g.add_argument(
        "--threshold", type=float, default=d.threshold, help="a target ends early once its error |R| falls below this"
    )


def add_learner_arguments(g: argparse._ArgumentGroup, d: ExperimentConfig) -> None:
    """The policy's features, exploration and starting point."""
    g.add_argument(
        "--rbf-centers",
        type=int,
        default=d.rbf_centers,
        help="Gaussian RBF centres per state dimension (the grid has centers^5 features)",
    )
    g.add_argument("--rbf-width", type=float, default=d.rbf_width, help="RBF σ in units of the centre spacing")
    g.add_argument(
        "--explore-h",
        type=float,
        default=d.explore_h,
        help="exploration σ(R) = h/(1+exp(c(R+b))): h, the largest σ (unit action box)",
    )
    g.add_argument("--explore-b", type=float, default=d.explore_b, help="exploration bias b (error where σ = h/2)")
    g.add_argument("--explore-c", type=float, default=d.explore_c, help="exploration steepness c")
    g.add_argument(
        "--init-policy",
        type=Path,
        help="continue training from this policy file (e.g. pretrained on the kinematic simulator) "
        "instead of an untrained policy",
    )
    g.add_argument(
        "--init",
        choices=INIT_CHOICES,
        default=d.init,
        help="workspace: before CACLA starts, fit the actors by ridge least squares to the SD1 "
        "(action, features) pairs the workspace measurement produced (no extra trials)",
    )
    g.add_argument(
        "--no-hindsight", action="store_true", help="disable hindsight relabelling (the paper's plain CACLA)"
    )


def add_arm_arguments(g: argparse._ArgumentGroup, d: ExperimentConfig) -> None:
    """Which simulated arm a trial runs on and what measures it."""
    g.add_argument(
        "--sim-params",
        type=Path,
        help="train on the arm a sim_node parameter file describes (e.g. softarm-identify's overlay: "
        "per-module geometry, tendon gains/offsets, tracker rotation, actuator_lag_s over --fidelity)",
    )
    g.add_argument(
        "--features",
        choices=FEATURE_SOURCES,
        default=d.features,
        help="what measures a trial: exact steady-state features, or a streaming estimator "
        "(lockin, adaptive) run on simulated tracker samples",
    )
    g.add_argument(
        "--fidelity",
        choices=FIDELITIES,
        default=d.fidelity,
        help="kinematic: the paper's instant PCC model; realistic: 50 ms actuator lag, 20 ms latency, "
        "80 Hz tracker with noise, drift and 16-bit quantisation; twin: the MuJoCo physics twin "
        "(softarm_sim config/twin.yaml; needs --features lockin)",
    )
    g.add_argument("--frequency", type=float, default=d.frequency_hz, help="CPG frequency ν in Hz")
    g.add_argument(
        "--modules",
        type=int,
        default=d.modules,
        help="modules of the arm in series (three tendons each): the CPG has 3N oscillators and "
        "the action 6N-1 components",
    )


def add_action_range_arguments(g: argparse._ArgumentGroup) -> None:
    """The action box every random workspace action is drawn from."""
    g.add_argument(
        "--amplitude-range",
        type=float,
        nargs=2,
        metavar=("MIN", "MAX"),
        default=AMPLITUDE_M,
        help="amplitude range of every tendon (m)",
    )
    g.add_argument(
        "--phase21-range",
        type=float,
        nargs=2,
        metavar=("MIN", "MAX"),
        default=PHASE_21_DEG,
        help="phase of each module's tendon 2 relative to oscillator 1 (degrees)",
    )
    g.add_argument(
        "--phase31-range",
        type=float,
        nargs=2,
        metavar=("MIN", "MAX"),
        default=PHASE_31_DEG,
        help="phase of each module's tendon 3 relative to oscillator 1 (degrees)",
    )
    g.add_argument(
        "--inter-module-range",
        type=float,
        nargs=2,
        metavar=("MIN", "MAX"),
        default=INTER_MODULE_DEG,
        help="with --modules > 1: phase of each later module's tendon 1 relative to oscillator 1 (degrees)",
    )


def config_from_args(args: argparse.Namespace) -> ExperimentConfig:
    base = ExperimentConfig(**QUICK) if args.quick else ExperimentConfig()
    overrides = {
        "workspace_size": args.workspace_size,
        "epochs": args.epochs,
        "first_iterations": args.first_iterations,
        "later_iterations": args.later_iterations,
    }
    return replace(
        base,
        **{k: v for k, v in overrides.items() if v is not None},
        seed=args.seed,
        test_fraction=args.test_fraction,
        first_rate=args.first_rate,
        later_rate=args.later_rate,
        threshold=args.threshold,
        rbf_centers=args.rbf_centers,
        rbf_width=args.rbf_width,
        explore_h=args.explore_h,
        explore_b=args.explore_b,
        explore_c=args.explore_c,
        hindsight=not args.no_hindsight,
        features=args.features,
        fidelity=args.fidelity,
        frequency_hz=args.frequency,
        modules=args.modules,
        init_policy=str(args.init_policy) if args.init_policy else None,
        init=args.init,
        sim_params=str(args.sim_params) if args.sim_params else None,
        actions=ActionSpace.for_layout(
            base_layout(args.modules),
            tuple(args.amplitude_range),
            (tuple(args.phase21_range), tuple(args.phase31_range)),
            tuple(args.inter_module_range),
        ),
    )


def base_layout(modules: int) -> ArmLayout:
    try:
        return ArmLayout.uniform(modules)
    except ValueError as exc:
        raise SystemExit(f"softarm-experiment: error: --modules: {exc}") from exc


def write_outputs(result: ExperimentResult, out: Path, plots: bool) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    ws, log = result.workspace, result.log
    written = [result.policy.save(out / "policy.npz")]
    with atomic_open(out / "workspace.npz") as fh:
        np.savez(fh, actions=ws.actions, features=ws.features, train=ws.train, test=ws.test)
    written.append(out / "workspace.npz")
    final = np.array([log.final_error[int(j)] for j in ws.train])
    with atomic_open(out / "training.npz") as fh:
        np.savez(
            fh,
            curve_samples=np.array(log.curve_samples),
            curve_error=np.array(log.curve_error),
            final_error=final,
            repeatability=result.repeatability,
            generalization=result.generalization,
            test_distance=result.test_distance,
            probe_samples=np.array(log.probe_samples),
            probe_error=np.array(log.probe_error),
        )
    written.append(out / "training.npz")
    if plots:
        from .plots import save_figures

        written += save_figures(
            out,
            final,
            result.repeatability,
            result.generalization,
            result.test_distance,
            np.array(log.probe_samples),
            np.array(log.probe_error),
        )
    write_json(out / "metrics.json", result.metrics())
    written.append(out / "metrics.json")
    return written


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        config = config_from_args(args)
    except ValueError as exc:
        parser.error(str(exc))
    n_train = round(config.workspace_size * (1 - config.test_fraction))
    bar_opts = {"disable": args.no_progress, "mininterval": 0.5 if sys.stderr.isatty() else 15.0, "dynamic_ncols": True}
    streaming = config.features != "exact"
    bars: dict[str, tqdm] = {}

    def bar(name: str, total: int, desc: str) -> tqdm:
        if name not in bars:
            bars[name] = tqdm(total=total, desc=desc, unit="trial" if name != "train" else "target", **bar_opts)
        return bars[name]

    def on_presentation(epoch: int, _j: int, err: float, _n: int) -> None:
        b = bar("train", config.epochs * n_train, "training")
        # Only when the bar may print: set_postfix costs ~15x an update, and runs once a target.
        if not b.disable and time.time() - b.last_print_t >= b.mininterval:
            b.set_postfix(epoch=epoch + 1, err=f"{err:.3f}", refresh=False)
        b.update(1)

    hooks = {
        "workspace": (lambda n: bar("ws", config.workspace_size, "workspace").update(n)) if streaming else None,
        "presentation": on_presentation,
        "evaluate": (lambda n: bar("eval", config.workspace_size, "evaluating").update(n)) if streaming else None,
    }
    print(
        f"softarm-experiment: features={config.features} fidelity={config.fidelity} "
        f"workspace={config.workspace_size} epochs={config.epochs} seed={config.seed} → {args.out}",
        file=sys.stderr,
    )
    result = run_experiment(config, {k: v for k, v in hooks.items() if v is not None})
    for b in bars.values():
        b.close()
    write_outputs(result, args.out, plots=not args.no_plots)
    m = result.metrics()
    print(
        f"repeatability  mean {m['repeatability']['mean']:.4f}  median {m['repeatability']['median']:.4f}"
        f"   (paper 0.1508)"
    )
    print(
        f"generalisation mean {m['generalization']['mean']:.4f}  median {m['generalization']['median']:.4f}"
        f"   (paper 0.1672)"
    )
    print(f"trials {m['samples']} (+{m['workspace_trials']} workspace)   wall time {m['wall_time_s']:.1f} s")
    print(f"wrote {args.out}/metrics.json, policy.npz, workspace.npz, training.npz and plots")
    return 0


if __name__ == "__main__":
    sys.exit(main())
