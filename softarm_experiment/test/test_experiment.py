"""The experiment protocol (docs/DESIGN.md §9) and the softarm-experiment command."""

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from softarm_core.layout import ModuleGeometry
from softarm_cpg.network import CPGConfig
from softarm_experiment.cli import main
from softarm_experiment.config import ExperimentConfig
from softarm_experiment.experiment import (
    build_workspace,
    evaluate,
    make_plant,
    nearest_training_distance,
    new_policy,
    run_experiment,
    train,
)
from softarm_learner.reward import error
from softarm_learner.spaces import ActionSpace
from softarm_sim.calibration import load_sim_model
from softarm_sim.fidelity import PRESETS
from softarm_sim.plant import CalibratedExactPlant
from softarm_sim.steady import steady_features

pytestmark = pytest.mark.unit

# Enough to learn with a wide margin on every test's criterion (after/before ~0.06 against 0.25,
# ~0.15 against 0.6 without hindsight), small enough for a unit test.
TINY = dict(workspace_size=120, epochs=2, first_iterations=60, later_iterations=5)


def test_workspace_split_is_nine_to_one_and_disjoint():
    cfg = ExperimentConfig(workspace_size=400)
    rng = np.random.default_rng(0)
    ws = build_workspace(cfg, make_plant(cfg, rng), rng)
    assert len(ws.test) == 40 and len(ws.train) == 360
    assert not set(ws.train) & set(ws.test)
    lo, hi = np.array(cfg.actions.low), np.array(cfg.actions.high)
    assert np.all((ws.actions >= lo) & (ws.actions <= hi))
    np.testing.assert_allclose(ws.features, steady_features(ws.actions, CPGConfig(), ModuleGeometry()), atol=1e-12)


def test_training_improves_the_policy_and_is_reproducible():
    cfg = ExperimentConfig(seed=5, **TINY)
    run = run_experiment(cfg)
    ws, log = run.workspace, run.log
    # The untrained policy the run started from (new_policy is deterministic), on the same targets.
    before, _ = evaluate(new_policy(cfg, ws), make_plant(cfg, np.random.default_rng(0)), ws.features[ws.train])
    assert run.repeatability.mean() < 0.25 * before.mean()
    assert log.samples == log.curve_samples[-1] and len(log.curve_error) == cfg.epochs * len(ws.train)
    assert log.cpu_time_s > log.probe_cpu_s > 0.0 and log.cpu_us_per_trial > 0.0
    a, b = run.metrics(), run_experiment(cfg).metrics()
    for key in ("repeatability", "generalization", "samples"):
        assert a[key] == b[key]


def test_training_without_a_probe_spends_no_probe_time():
    cfg = ExperimentConfig(seed=0, workspace_size=20, epochs=1, first_iterations=5, later_iterations=1)
    rng = np.random.default_rng(cfg.seed)
    plant = make_plant(cfg, rng)
    ws = build_workspace(cfg, plant, rng)
    log = train(cfg, new_policy(cfg, ws), plant, ws, rng)
    assert log.samples > 0 and log.cpu_time_s > 0.0 and log.probe_cpu_s == 0.0 and log.cpu_us_per_trial > 0.0


def test_plain_cacla_without_hindsight_also_learns():
    cfg = ExperimentConfig(seed=1, hindsight=False, **{**TINY, "first_iterations": 60})
    rng = np.random.default_rng(cfg.seed)
    plant = make_plant(cfg, rng)
    ws = build_workspace(cfg, plant, rng)
    policy = new_policy(cfg, ws)
    before, _ = evaluate(policy, plant, ws.features[ws.train])
    train(cfg, policy, plant, ws, rng)
    after, _ = evaluate(policy, plant, ws.features[ws.train])
    assert after.mean() < 0.6 * before.mean()


def test_nearest_distance_is_the_error_to_the_closest_training_target():
    rng = np.random.default_rng(0)
    train_f, test_f, d = rng.random((50, 5)), rng.random((7, 5)), np.array([1.0, 1.0, 1.0])
    expected = [min(error(t, s, d) for s in train_f) for t in test_f]
    np.testing.assert_allclose(nearest_training_distance(test_f, train_f, d, chunk=3), expected)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"workspace_size": 0},
        {"first_rate": -0.1},
        {"threshold": np.nan},
        {"features": "magic"},
        {"fidelity": "perfect"},
        {"test_fraction": 1.0},
        {"explore_h": 0.0},
    ],
)
def test_bad_configuration_is_refused(kwargs):
    with pytest.raises(ValueError):
        ExperimentConfig(**kwargs)


def test_command_writes_metrics_policy_datasets_and_plots(tmp_path):
    out = tmp_path / "run"
    args = [
        "--out",
        str(out),
        "--seed",
        "3",
        "--workspace-size",
        "100",
        "--epochs",
        "2",
        "--first-iterations",
        "30",
        "--later-iterations",
        "5",
        "--no-progress",
    ]
    assert main(args) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("mean", "median"):
        assert 0 <= metrics["repeatability"][key] < 0.5 and 0 <= metrics["generalization"][key] < 0.5
    assert metrics["samples"] > 0 and metrics["wall_time_s"] > 0 and metrics["seed"] == 3
    assert metrics["config"]["workspace_size"] == 100 and metrics["config"]["epochs"] == 2
    for name in (
        "policy.npz",
        "workspace.npz",
        "training.npz",
        "fig3_training_repeatability.png",
        "fig4_generalization.png",
        "learning_curve.png",
    ):
        assert (out / name).stat().st_size > 0, name
    assert (out / "fig4_generalization.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with np.load(out / "workspace.npz") as ws:
        assert len(ws["train"]) + len(ws["test"]) == len(ws["features"]) == 100
    # Same seed, same metrics.
    out2 = tmp_path / "run2"
    assert main(args[:1] + [str(out2)] + args[2:] + ["--no-plots"]) == 0
    again = json.loads((out2 / "metrics.json").read_text())
    assert again["repeatability"] == metrics["repeatability"] and again["samples"] == metrics["samples"]


def test_command_help_and_bad_options():
    from softarm_experiment.cli import build_parser

    text = build_parser().format_help()
    for option in (
        "--seed",
        "--workspace-size",
        "--epochs",
        "--first-iterations",
        "--later-iterations",
        "--first-rate",
        "--later-rate",
        "--threshold",
        "--rbf-centers",
        "--explore-h",
        "--features",
        "--fidelity",
        "--quick",
        "--out",
    ):
        assert option in text
    with pytest.raises(SystemExit) as exc:
        main(["--first-rate", "-1"])
    assert exc.value.code == 2
    proc = subprocess.run(
        [sys.executable, "-m", "softarm_experiment.cli", "--epochs", "0"], capture_output=True, text=True
    )
    assert proc.returncode == 2 and "epochs must be >= 1" in proc.stderr


# kinematic: only the CPG transient left after the 1 s settling time (~1e-5); realistic: tracker noise.
@pytest.mark.parametrize("fidelity, tolerance", [("kinematic", 1e-4), ("realistic", 0.03)])
def test_streaming_plant_measures_the_exact_steady_state(fidelity, tolerance):
    """CPG → arm (lag, latency, noise) → tracker samples → lock-in estimator, as on the rig."""
    cfg = ExperimentConfig(features="lockin", fidelity=fidelity)
    rng = np.random.default_rng(4)
    plant = make_plant(cfg, rng)
    actions = cfg.actions.sample(4, rng)
    exact = steady_features(actions, CPGConfig(), ModuleGeometry(), PRESETS[fidelity])
    measured = plant.measure(actions)
    d = np.array([0.035, 0.037, 0.0094])  # typical workspace ranges
    assert np.all(error(exact, measured, d) < tolerance)
    assert plant.time < 4 * 5.0  # each trial settles in a few seconds of arm time


def test_training_continues_from_a_saved_policy(tmp_path):
    cfg = ExperimentConfig(seed=2, **TINY)
    first = run_experiment(cfg)
    path = first.policy.save(tmp_path / "p.npz")
    # What is checked is the first probe, before any training: the continued run's budget is minimal.
    short = {**TINY, "epochs": 1, "first_iterations": 1, "later_iterations": 1}
    cont = run_experiment(ExperimentConfig(seed=2, init_policy=str(path), **short))
    assert cont.policy.metadata["init_policy"] == str(path)
    # Starting from a trained policy, the first probe is already as good as the end of the first run.
    assert cont.log.probe_error[0] < 0.5 * first.log.probe_error[0]
    bad = ExperimentConfig(
        seed=2, init_policy=str(path), actions=ActionSpace.for_layout(amplitude=(0.001, 0.01)), **TINY
    )
    with pytest.raises(ValueError, match="action ranges"):
        run_experiment(bad)


def test_sim_params_overlay_builds_the_calibrated_plant(tmp_path: Path) -> None:
    """softarm-experiment --sim-params trains on the arm an overlay (e.g. softarm-identify's) describes."""
    path = tmp_path / "identified.yaml"
    path.write_text(
        "/**:\n  ros__parameters:\n    tendon_gains: [1.1, 0.9, 1.0]\n"
        "    tendon_offsets: [0.001, 0.0, -0.001]\n    actuator_lag_s: 0.03\n"
    )
    model = load_sim_model(path)
    config = ExperimentConfig(workspace_size=20, sim_params=str(path))
    plant = make_plant(config, np.random.default_rng(0))
    assert isinstance(plant, CalibratedExactPlant)
    actions = np.array([[0.01, 0.015, 0.012, 2.1, 4.2], [0.018, 0.006, 0.01, 1.9, 4.3]])
    np.testing.assert_allclose(plant.measure(actions), CalibratedExactPlant(CPGConfig(), model).measure(actions))
    streaming = make_plant(replace(config, features="lockin"), np.random.default_rng(0))
    assert streaming.arm.calibration == model.calibration
    with pytest.raises(ValueError, match="2 modules"):
        ExperimentConfig(workspace_size=20, sim_params=str(path), modules=2)
