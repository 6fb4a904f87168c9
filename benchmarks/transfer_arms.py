"""bench_transfer's plants: the arms a nominal policy is transferred to, in-process (core) or as
sim_node parameters (graph), their held-out targets, and identification of each arm."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import checkout  # noqa: F401 (the checkout's packages first on sys.path)
import numpy as np

from softarm_core.layout import ArmLayout, ModuleGeometry
from softarm_cpg.network import CPGConfig
from softarm_learner.policy import Policy
from softarm_sim.calibration import ArmCalibration, SimModel
from softarm_sim.fidelity import PRESETS, REALISTIC
from softarm_sim.plant import CalibratedExactPlant

PLANTS = ("nominal", "mismatched", "realistic", "twin")
MISMATCHED = SimModel(
    ArmLayout((ModuleGeometry(0.275, 0.045, 0.015),)), ArmCalibration((1.0, 0.9, 1.0), (0.0, 0.0, 0.0))
)
COMMAND_DELAY_S = 0.1  # sim_node's default command_delay_s: the arm follows the stamps this late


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
