#!/usr/bin/env python3
"""How far the MuJoCo twin is from the PCC model, and how fast it runs (issue 8, item 1).

1. Quasi-static bend: hold a few tendon shortenings for 1.5 s and compare the twin's tip with
   the PCC tip of the same shortenings (what the bending stiffness is calibrated on).
2. Steady 1 Hz response: --actions random actions of the paper's box; each runs as a trial of
   ``softarm-experiment --fidelity twin`` (CPG at 100 Hz into the twin, tip sampled at 80 Hz into
   the lock-in estimator, settledness >= 0.9) and is compared with PCC's exact steady features
   (kinematic). The distance is the paper's |R| (docs/DESIGN.md §7) with D(Ak) from a PCC
   workspace of 3200 actions: mean and max.
3. Speed on one core: CPU seconds per simulated second of physics alone (mj_step batches of 10)
   and of whole trials (CPG + twin + estimator), as real-time factors.

usage: python benchmarks/bench_twin.py [--actions 20] [--modules 1] [--params twin.yaml] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import checkout  # noqa: E402, F401 (the checkout's packages first on sys.path)
import numpy as np

from softarm_core.layout import ArmLayout  # noqa: E402 (after the path set-up)
from softarm_cpg.network import CPGConfig  # noqa: E402 (after the path set-up)
from softarm_estimator.lockin import LockInEstimator  # noqa: E402 (after the path set-up)
from softarm_learner.reward import amplitude_ranges, error  # noqa: E402 (after the path set-up)
from softarm_learner.spaces import ActionSpace  # noqa: E402 (after the path set-up)
from softarm_sim.fidelity import KINEMATIC  # noqa: E402 (after the path set-up)
from softarm_sim.pcc import tip_position  # noqa: E402 (after the path set-up)
from softarm_sim.plant import ExactPlant  # noqa: E402 (after the path set-up)
from softarm_sim.twin import Twin, TwinPlant  # noqa: E402 (after the path set-up)
from softarm_sim.twin_params import TwinParams, load_params  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--actions", type=int, default=20)
    ap.add_argument("--modules", type=int, default=1)
    ap.add_argument("--params", default=None, help="twin YAML (default: softarm_sim/config/twin.yaml)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    layout = ArmLayout.uniform(args.modules)
    params = load_params(args.params)
    rng = np.random.default_rng(args.seed)
    print(
        f"twin: {layout.describe()}, {params.segments} segments/module, dt {params.timestep_s * 1e3:g} ms, "
        f"{params.mounting} at {params.gravity_m_s2:g} m/s^2"
    )
    twin = Twin(layout, params)
    quasi_static_bend(twin, layout)
    sim_s, cpu_s = steady_response(layout, params, args.actions, rng)
    speed(twin, sim_s, cpu_s, args.actions)
    return 0


def quasi_static_bend(twin: Twin, layout: ArmLayout) -> None:
    """1. The twin's tip after a 1.5 s hold against PCC's, for a few shortenings."""
    print("\nquasi-static tip (1.5 s hold) vs PCC, mm:")
    for x in ([0.01, 0, 0], [0, 0.02, 0], [0.03, 0.01, 0.0], [0.04, 0.0, 0.02]):
        xs = np.tile(np.array(x, dtype=float), layout.n_modules)
        p_twin, p_pcc = twin.quasi_static_tip(xs), np.asarray(tip_position(xs, layout))
        lat_t, lat_p = np.hypot(*p_twin[:2]), np.hypot(*p_pcc[:2])
        print(
            f"  x = {np.round(xs * 1e3, 1)} mm: twin {np.round(p_twin * 1e3, 2)}  pcc {np.round(p_pcc * 1e3, 2)}"
            f"  |gap| {np.linalg.norm(p_twin - p_pcc) * 1e3:.2f} mm, lateral ratio {lat_t / lat_p:.3f}"
        )


def steady_response(
    layout: ArmLayout, params: TwinParams, n_actions: int, rng: np.random.Generator
) -> tuple[float, float]:
    """2. Steady 1 Hz features, twin trials against PCC's exact ones; (sim s, CPU s) of the trials."""
    cpg = CPGConfig()
    space = ActionSpace.for_layout(layout)
    exact = ExactPlant(cpg, layout, KINEMATIC)
    ranges = amplitude_ranges(exact.measure(space.sample(3200, rng)))
    actions = space.sample(n_actions, rng)
    pcc = exact.measure(actions)
    plant = TwinPlant(cpg, layout, LockInEstimator, rng, params)
    errors, sim_s, cpu_s = [], 0.0, 0.0
    print(f"\nsteady 1 Hz features, twin vs PCC over {n_actions} random actions of the paper's box:")
    for a, f_pcc in zip(actions, pcc, strict=True):
        t0, c0 = plant.time, time.process_time()
        f_twin = plant.measure_one(a)
        cpu_s += time.process_time() - c0
        sim_s += plant.time - t0
        e = float(error(f_pcc, f_twin, ranges))
        errors.append(e)
        print(
            f"  |R| {e:.4f}  A twin {np.round(f_twin[:3] * 1e3, 2)} pcc {np.round(f_pcc[:3] * 1e3, 2)} mm, "
            f"phases twin {np.round(np.degrees(f_twin[3:]), 1)} pcc {np.round(np.degrees(f_pcc[3:]), 1)} deg"
        )
    err = np.array(errors)
    print(
        f"feature error |R| twin vs PCC: mean {np.nanmean(err):.4f}, max {np.nanmax(err):.4f} "
        f"({np.sum(~np.isfinite(err))} unsettled)"
    )
    return sim_s, cpu_s


def speed(twin: Twin, sim_s: float, cpu_s: float, n_actions: int) -> None:
    """3. Real-time factors on one core: physics alone, and the whole trials of step 2."""
    twin.reset()
    c0 = time.process_time()
    for _ in range(1000):  # 10 s: batches of 10 steps, as the 100 Hz control loop does
        twin.step(round(0.01 / twin.dt))
    phys = time.process_time() - c0
    print(
        f"\nspeed (one core): physics alone {10.0 / phys:.1f}x real time ({phys / 10.0 * 1e3:.1f} ms CPU per "
        f"simulated s); whole trials (CPG + twin + lock-in) {sim_s / cpu_s:.1f}x real time, "
        f"{cpu_s / n_actions:.2f} s CPU per trial ({sim_s / n_actions:.1f} simulated s)"
    )


if __name__ == "__main__":
    raise SystemExit(main())
