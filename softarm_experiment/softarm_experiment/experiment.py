"""The paper's simulation experiment (docs/DESIGN.md §9): workspace, split, training, evaluation.

Plain numpy; the configuration is :mod:`softarm_experiment.config`, the command-line front end
:mod:`softarm_experiment.cli`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from softarm_core.plant import Plant
from softarm_cpg.network import CPGConfig
from softarm_learner.cacla import CACLA
from softarm_learner.learner import Learner, LearnSettings
from softarm_learner.policy import Policy
from softarm_learner.rbf import RBFEncoder
from softarm_learner.reward import WORST_REWARD, amplitude_ranges, error
from softarm_learner.spaces import StateSpace
from softarm_learner.target_session import TargetRequest, TargetSession, run_session
from softarm_learner.workspace_fit import fit_actor
from softarm_sim.arm import SimulatedArm
from softarm_sim.fidelity import PRESETS
from softarm_sim.plant import CalibratedExactPlant, ExactPlant, StreamingPlant

from .config import ExperimentConfig, sim_model


def exact_plant(config: ExperimentConfig) -> ExactPlant:
    """The closed-form plant of the config's arm (the identified one with ``sim_params``)."""
    cpg = CPGConfig(frequency_hz=config.frequency_hz)
    if config.sim_params:
        return CalibratedExactPlant(cpg, sim_model(config), PRESETS[config.fidelity])
    return ExactPlant(cpg, config.layout, PRESETS[config.fidelity])


def make_plant(config: ExperimentConfig, rng: np.random.Generator) -> ExactPlant | StreamingPlant:
    cpg = CPGConfig(frequency_hz=config.frequency_hz)
    if config.fidelity == "twin":  # the MuJoCo twin with its installed config/twin.yaml
        from softarm_estimator.lockin import LockInEstimator
        from softarm_sim.twin import TwinPlant
        from softarm_sim.twin_params import load_params

        return TwinPlant(cpg, config.layout, LockInEstimator, rng, load_params())
    fidelity = PRESETS[config.fidelity]
    if config.features == "exact":
        return exact_plant(config)
    from softarm_estimator.adaptive import AdaptiveFourierEstimator
    from softarm_estimator.lockin import LockInEstimator

    factory = LockInEstimator if config.features == "lockin" else AdaptiveFourierEstimator
    # The lock-in fit restarts on a new action; the adaptive estimator tracks continuously.
    if not config.sim_params:
        return StreamingPlant(cpg, config.layout, fidelity, factory, rng, reset_estimator=config.features == "lockin")
    model = sim_model(config)
    fidelity = model.fidelity(fidelity)
    plant = StreamingPlant(cpg, model.layout, fidelity, factory, rng, reset_estimator=config.features == "lockin")
    plant.arm = SimulatedArm(model.layout, fidelity, rng, model.calibration)  # the calibrated arm
    return plant


def measure_all(plant, actions: np.ndarray, progress: Callable[[int], None] | None = None) -> np.ndarray:
    """Features of many actions: one batch on the exact plant, trial by trial on a streaming one."""
    if isinstance(plant, ExactPlant):
        features = plant.measure(actions)
        if progress:
            progress(len(actions))
        return features
    features = np.empty((len(actions), 5))
    for i, a in enumerate(actions):
        features[i] = plant.measure_one(a)
        if progress:
            progress(1)
    return features


@dataclass
class Workspace:
    actions: np.ndarray  # (N, 2n − 1) SI
    features: np.ndarray  # (N, 5)
    train: np.ndarray  # indices of SD1
    test: np.ndarray  # indices of SD2


def build_workspace(
    config: ExperimentConfig, plant, rng: np.random.Generator, progress: Callable[[int], None] | None = None
) -> Workspace:
    """SD: uniformly random actions and the features they produce; then the 9:1 split."""
    actions = config.actions.sample(config.workspace_size, rng)
    features = measure_all(plant, actions, progress)
    ok = np.all(np.isfinite(features), axis=1)  # a trial whose estimator never settled
    actions, features = actions[ok], features[ok]
    order = rng.permutation(len(actions))
    n_test = max(1, int(round(config.test_fraction * len(actions))))
    return Workspace(actions, features, np.sort(order[n_test:]), np.sort(order[:n_test]))


@dataclass
class TrainingLog:
    samples: int = 0
    curve_samples: list[int] = field(default_factory=list)  # cumulative trials at each presentation end
    curve_error: list[float] = field(default_factory=list)  # error of that presentation's last trial
    final_error: dict[int, float] = field(default_factory=dict)  # target index → error after its last visit
    # Learning curve: the policy's noiseless mean error on a fixed probe set of SD1 targets.
    probe_samples: list[int] = field(default_factory=list)
    probe_error: list[float] = field(default_factory=list)
    # CPU seconds of train() (this process, one core) and of its probes: the cost of a trial
    # is (cpu_time_s − probe_cpu_s) / samples (benchmarks/bench_learning.py prints it).
    cpu_time_s: float = 0.0
    probe_cpu_s: float = 0.0

    @property
    def cpu_us_per_trial(self) -> float:
        return (self.cpu_time_s - self.probe_cpu_s) / max(1, self.samples) * 1e6


def new_policy(config: ExperimentConfig, workspace: Workspace) -> Policy:
    """An untrained policy over this workspace, or ``config.init_policy`` to continue from.

    The reward's amplitude ranges always come from this workspace: it is the plant at hand.
    """
    metadata = {
        "frequency_hz": config.frequency_hz,
        "fidelity": config.fidelity,
        "features": config.features,
        "seed": config.seed,
    }
    ranges = amplitude_ranges(workspace.features)
    if config.init_policy:
        base = Policy.load(config.init_policy)
        base.check_layout(config.layout)
        if base.actions != config.actions:
            raise ValueError(f"{config.init_policy} was trained for action ranges {base.actions}, not {config.actions}")
        return Policy(
            base.agent, base.actions, ranges, {**metadata, "init_policy": str(config.init_policy)}, config.layout
        )
    train_features = workspace.features[workspace.train]
    encoder = RBFEncoder(StateSpace.from_features(train_features), config.rbf_centers, config.rbf_width)
    return Policy(CACLA(encoder, config.actions.size), config.actions, ranges, metadata, config.layout)


def init_from_workspace(config: ExperimentConfig, policy: Policy, workspace: Workspace) -> None:
    """``--init workspace``: the actors fitted to the SD1 pairs (never SD2's: those are the
    generalisation targets). Those trials are counted already, as workspace_trials. Training
    then starts each presentation with the policy's mean (see _train)."""
    if config.init == "workspace":
        fit_actor(policy, workspace.actions[workspace.train], workspace.features[workspace.train])
        policy.metadata["init"] = "workspace"


def learn_target(
    learner: Learner,
    plant: Plant,
    target: np.ndarray,
    rng: np.random.Generator,
    max_iterations: int,
    settings: LearnSettings,
    threshold: float,
    last_reward: float = WORST_REWARD,
) -> TargetSession:
    """Learn-mode iterations on one target until its error drops below ``threshold`` or the
    budget is spent: the same session and loop as a learn request to learner_node."""
    session = TargetSession(
        TargetRequest(np.asarray(target, dtype=float), "learn", max_iterations, threshold, False),
        learner,
        settings,
        rng,
        last_reward=last_reward,
    )
    run_session(session, plant)
    return session


def train(
    config: ExperimentConfig,
    policy: Learner,
    plant,
    workspace: Workspace,
    rng: np.random.Generator,
    on_presentation: Callable[[int, int, float, int], None] | None = None,
    probe: Callable[[], float] | None = None,
    probes_per_epoch: int = 10,
) -> TrainingLog:
    """The paper's schedule: every SD1 target once per epoch in random order.

    ``probe`` (if given) measures the policy without spending trials; it is called
    ``probes_per_epoch`` times per epoch for the learning curve.
    """
    # The training loop is a long chain of tiny vector ops: BLAS threads only add spin-wait
    # overhead (a 3125×5 rank-1 update takes ~7 µs on one thread, ~800 µs with two on a busy box).
    start = time.process_time()
    with threadpool_limits(limits=1):
        log = _train(config, policy, plant, workspace, rng, on_presentation, probe, probes_per_epoch)
    log.cpu_time_s = time.process_time() - start
    return log


def _train(
    config: ExperimentConfig,
    policy: Learner,
    plant,
    workspace: Workspace,
    rng: np.random.Generator,
    on_presentation: Callable[[int, int, float, int], None] | None,
    probe: Callable[[], float] | None,
    probes_per_epoch: int,
) -> TrainingLog:
    log = TrainingLog()
    last_reward: dict[int, float] = {}
    probe_every = max(1, len(workspace.train) // probes_per_epoch)

    def record_probe() -> None:
        if probe is not None:
            start = time.process_time()
            log.probe_samples.append(log.samples)
            log.probe_error.append(probe())
            log.probe_cpu_s += time.process_time() - start

    record_probe()
    for epoch in range(config.epochs):
        first = epoch == 0
        budget = config.first_iterations if first else config.later_iterations
        # The paper's σ is of the target's last R (σ = h before its first trial). A policy fitted
        # to the workspace has a guess worth measuring: each presentation starts with it, and σ
        # follows the best R (as a learn request does); the paper's rule would explore the fit away.
        settings = LearnSettings(
            config.first_rate if first else config.later_rate,
            config.exploration,
            config.hindsight,
            reproduce_first=config.init == "workspace",
        )
        for j in rng.permutation(workspace.train):
            session = learn_target(
                policy,
                plant,
                workspace.features[j],
                rng,
                budget,
                settings,
                config.threshold,
                last_reward.get(int(j), WORST_REWARD),
            )
            r, n = session.last_reward, session.iterations
            last_reward[int(j)] = r
            log.samples += n
            log.curve_samples.append(log.samples)
            log.curve_error.append(-r)
            log.final_error[int(j)] = -r
            if on_presentation:
                on_presentation(epoch, int(j), -r, n)
            if len(log.curve_samples) % probe_every == 0:
                record_probe()
    return log


def evaluate(
    policy: Learner, plant, targets: np.ndarray, progress: Callable[[int], None] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """One noiseless policy step per target, no update (repeatability / generalisation)."""
    achieved = measure_all(plant, policy.predict(targets), progress)
    return error(targets, achieved, policy.amplitude_ranges), achieved


def nearest_training_distance(test: np.ndarray, train: np.ndarray, ranges: np.ndarray, chunk: int = 256) -> np.ndarray:
    """|R| between each test target and its closest training target (paper Fig. 4 right)."""
    out = np.empty(len(test))
    for s in range(0, len(test), chunk):
        block = error(test[s : s + chunk, None, :], train[None, :, :], ranges)
        out[s : s + chunk] = block.min(axis=1)
    return out


def summary(errors: np.ndarray) -> dict:
    e = np.asarray(errors, dtype=float)
    e = e[np.isfinite(e)]
    return {
        "mean": float(e.mean()),
        "median": float(np.median(e)),
        "p90": float(np.percentile(e, 90)),
        "max": float(e.max()),
        "count": int(len(e)),
    }


@dataclass
class ExperimentResult:
    config: ExperimentConfig
    workspace: Workspace
    policy: Policy
    log: TrainingLog
    repeatability: np.ndarray
    generalization: np.ndarray
    test_distance: np.ndarray
    wall_time_s: float

    def metrics(self) -> dict:
        return {
            "repeatability": summary(self.repeatability),
            "generalization": summary(self.generalization),
            "samples": self.log.samples,
            "learning_curve": {"samples": self.log.probe_samples, "error": self.log.probe_error},
            "workspace_trials": int(len(self.workspace.actions)),
            "wall_time_s": self.wall_time_s,
            "config": self.config.to_dict(),
            "seed": self.config.seed,
            "paper": {"repeatability_mean": 0.1508, "generalization_mean": 0.1672, "samples": 35000},
        }


def run_experiment(config: ExperimentConfig, hooks: dict[str, Callable] | None = None) -> ExperimentResult:
    """Run docs/DESIGN.md §9 end to end. ``hooks`` may hold progress callbacks named
    ``workspace``, ``presentation``, ``evaluate`` (see :func:`build_workspace` etc.)."""
    hooks = hooks or {}
    start = time.perf_counter()
    rng = np.random.default_rng(config.seed)
    plant = make_plant(config, rng)
    workspace = build_workspace(config, plant, rng, hooks.get("workspace"))
    policy = new_policy(config, workspace)
    init_from_workspace(config, policy, workspace)
    # The probe uses the simulator's exact steady state (same fidelity), so it costs no trials
    # and no estimator noise; it exists only in simulation, for the learning curve. The twin has
    # no exact steady state (and PCC's is not the twin's): no learning curve there.
    truth = exact_plant(config) if config.fidelity != "twin" else None
    probe_targets = workspace.features[
        np.random.default_rng(config.seed + 1).choice(
            workspace.train, size=min(200, len(workspace.train)), replace=False
        )
    ]
    log = train(
        config,
        policy,
        plant,
        workspace,
        rng,
        hooks.get("presentation"),
        probe=None if truth is None else lambda: float(evaluate(policy, truth, probe_targets)[0].mean()),
    )
    rep, _ = evaluate(policy, plant, workspace.features[workspace.train], hooks.get("evaluate"))
    gen, _ = evaluate(policy, plant, workspace.features[workspace.test], hooks.get("evaluate"))
    dist = nearest_training_distance(
        workspace.features[workspace.test], workspace.features[workspace.train], policy.amplitude_ranges
    )
    return ExperimentResult(config, workspace, policy, log, rep, gen, dist, time.perf_counter() - start)
