#!/usr/bin/env python3
"""Identification of a hidden mismatched arm from a short excitation (issue 8, item 4).

The hidden arm is the issue's mismatch (L0 +10 %, d -10 %, b = 0.015 m, one actuator 10 % weak)
plus tendon offsets, a 50 ms actuator lag and a tracker frame turned by (5, -3, 30) deg and
shifted by (5, -2, 30) cm. The multisine excitation of softarm-identify drives it through the
streaming SimulatedArm 0.1 s behind the command stamps (sim_node's command_delay_s), seen by the
realistic tracker (80 Hz, 20 ms latency, 0.3 mm noise, 0.5 mm drifting bias, 16-bit quantisation).
Prints, per seed, true vs identified values with errors, the excitation length, and the steady
feature error of the identified model against the hidden arm on random CPG actions.

  python benchmarks/bench_identify.py                 # 20 s excitation (the default design), seeds 0..4
  python benchmarks/bench_identify.py --duration 60 --positions-only
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import checkout  # noqa: E402, F401 (the checkout's packages first on sys.path)
import numpy as np

from softarm_core.layout import ArmLayout, ModuleGeometry  # noqa: E402 (after the path set-up)
from softarm_cpg.network import CPGConfig  # noqa: E402
from softarm_learner.spaces import ActionSpace  # noqa: E402
from softarm_sim.arm import SimulatedArm  # noqa: E402
from softarm_sim.calibration import ArmCalibration, SimModel  # noqa: E402
from softarm_sim.fidelity import REALISTIC  # noqa: E402
from softarm_sim.identify import identify  # noqa: E402
from softarm_sim.identify_excitation import ExcitationDesign, excitation  # noqa: E402
from softarm_sim.identify_model import gauge  # noqa: E402
from softarm_sim.identify_recording import Recording  # noqa: E402
from softarm_sim.identify_report import table  # noqa: E402
from softarm_sim.plant import CalibratedExactPlant  # noqa: E402

DELAY_S = 0.1
HIDDEN = SimModel(
    ArmLayout((ModuleGeometry(0.275, 0.045, 0.015),)),
    ArmCalibration((1.0, 0.9, 1.0), (0.001, -0.0005, 0.0005), (0.05, -0.02, 0.3), (5.0, -3.0, 30.0)),
    0.05,
)


def simulate(truth: SimModel, duration_s: float, seed: int, drift: bool) -> Recording:
    tracker = REALISTIC if drift else replace(REALISTIC, bias_std_m=0.0)
    fidelity = truth.fidelity(tracker)
    arm = SimulatedArm(truth.layout, fidelity, np.random.default_rng(seed), truth.calibration)
    t, x, v = excitation(truth.layout.n_tendons, ExcitationDesign(duration_s=duration_s))
    st, sp, sq = [], [], []
    for k in range(len(t)):
        for s in arm.advance(t[k] + DELAY_S, x[k]):
            st.append(s.stamp)
            sp.append(s.position)
            sq.append(s.orientation)
    return Recording(t, x, np.array(st), np.array(sp), v, f"simulated arm, seed {seed}", np.array(sq))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--duration", type=float, default=ExcitationDesign().duration_s, help="excitation length, s (<= 60)"
    )
    ap.add_argument("--seeds", type=int, default=5, help="tracker noise seeds")
    ap.add_argument("--positions-only", action="store_true", help="fit without the tracker's orientation")
    ap.add_argument("--no-drift", action="store_true", help="tracker without its drifting bias")
    args = ap.parse_args()
    cpg = CPGConfig()
    actions = ActionSpace.for_layout(HIDDEN.layout).sample(500, np.random.default_rng(7))
    want = CalibratedExactPlant(cpg, HIDDEN).measure(actions)
    arcs, _ = gauge(HIDDEN)
    worst = {"L0-b-ō": 0.0, "d": 0.0, "gain": 0.0}
    worst_lag_ms = 0.0
    for seed in range(args.seeds):
        rec = simulate(HIDDEN, args.duration, seed, not args.no_drift)
        if args.positions_only:
            rec.pose_q = None
        start = time.process_time()
        result = identify(rec)
        cpu = time.process_time() - start
        p = result.parameters
        worst["L0-b-ō"] = max(worst["L0-b-ō"], abs(p.rest_arc[0] / arcs[0] - 1))
        worst["d"] = max(worst["d"], abs(p.radius[0] / 0.045 - 1))
        worst["gain"] = max(worst["gain"], float(np.max(np.abs(p.gains / np.array(HIDDEN.calibration.gains) - 1))))
        worst_lag_ms = max(worst_lag_ms, 1e3 * abs(p.lag_s - HIDDEN.actuator_lag_s))
        got = CalibratedExactPlant(cpg, result.model).measure(actions)
        amp = np.abs(got[:, :3] - want[:, :3]).max(1) * 1e3
        # A phase is defined only where both of its axes move: those with amplitudes >= 1 mm.
        moving = np.stack([want[:, 0] >= 1e-3, want[:, 0] >= 1e-3], 1) & (want[:, [1, 2]] >= 1e-3)
        phase = np.degrees(np.abs(np.angle(np.exp(1j * (got[:, 3:] - want[:, 3:])))))[moving]
        print(f"\n== seed {seed}: {args.duration:g} s excitation, {result.poses} poses, fit {cpu:.1f} s CPU")
        print(table(result, HIDDEN, DELAY_S - 0.005 + REALISTIC.latency_s))
        print(
            f"steady features of 500 random actions, identified vs hidden arm: amplitude error median "
            f"{np.median(amp):.3f} mm, max {amp.max():.3f} mm; phase error (axes moving >= 1 mm) median "
            f"{np.median(phase):.2f} deg, max {phase.max():.2f} deg"
        )
    print(
        f"\nworst over {args.seeds} seeds ({args.duration:g} s each, "
        f"{'positions only' if args.positions_only else 'positions + orientation'}, "
        f"{'no drift' if args.no_drift else 'drifting tracker bias'}): "
        + ", ".join(f"{k} {100 * v:.2f} %" for k, v in worst.items())
        + f", lag {worst_lag_ms:.2f} ms"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
