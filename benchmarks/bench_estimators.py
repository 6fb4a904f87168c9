#!/usr/bin/env python3
"""Convergence time and cost of the streaming feature estimators on simulated tip trajectories.

For each of --trials random trajectories, feed every sample to each estimator, read the
features after every sample and find the time from which they stay within --amp-tol
(relative, per axis) and --phase-tol-deg of the exact features of the noise-free periodic
part. Report median and worst, in seconds and periods, beside the paper's ~20 s, and the
per-sample cost.

The trajectory source is `synthetic_trajectory` (a 3-axis periodic signal with a second
harmonic and the trakSTAR noise model of docs/DESIGN.md §11); swap it for the CPG + PCC simulator by
providing a function with the same signature and return type.
"""

from __future__ import annotations

import argparse
import math
import shlex
import time
from collections.abc import Callable
from dataclasses import dataclass

# Run from a checkout: its sources win over an installed (possibly older) copy, and over the
import checkout  # noqa: E402, F401 (the checkout's packages first on sys.path)
import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter

from softarm_core.features import AMPLITUDE_SLICE, PHASE_SLICE, wrap_angle  # noqa: E402 (after the path set-up)
from softarm_estimator.adaptive import AdaptiveFourierEstimator  # noqa: E402 (after the path set-up)
from softarm_estimator.base import StreamingEstimator  # noqa: E402 (after the path set-up)
from softarm_estimator.lockin import LockInEstimator  # noqa: E402 (after the path set-up)

PAPER_CONVERGENCE_S = 20.0
SETTLED = 0.9  # a settledness a learner might wait for
TRAKSTAR_FULL_SCALE_M = 36 * 0.0254  # 36 inch range, 16-bit words
TRAKSTAR_LSB_M = TRAKSTAR_FULL_SCALE_M / 32768
BIAS_CORRELATION_S = 60.0  # "slowly varying" tracker bias: an Ornstein-Uhlenbeck process


@dataclass
class Trajectory:
    t: NDArray[np.float64]  # (n,) sample times, s
    p: NDArray[np.float64]  # (n, 3) measured tip positions, m
    features: NDArray[np.float64]  # (5,) exact features of the periodic part
    frequency_hz: float


def sample_times(rng: np.random.Generator, duration: float, rate: float, jitter: float) -> NDArray[np.float64]:
    """Stamps at `rate` with uniform jitter of +-jitter/2 sample intervals, starting at 0."""
    n = round(duration * rate)
    t = (np.arange(n) + jitter * (rng.random(n) - 0.5)) / rate
    return t - t[0]


def tracker_measurement(
    rng: np.random.Generator, p: NDArray[np.float64], rate: float, noise: float, bias: float
) -> NDArray[np.float64]:
    """What the trakSTAR reports for true positions p (n, 3): white noise (std `noise`), a slowly
    varying bias (OU, std `bias`, correlation 60 s), 16-bit quantisation over 36 inch."""
    n = len(p)
    p = p.copy()
    if bias > 0.0:  # AR(1) at the nominal interval, started in its stationary distribution
        decay = math.exp(-1.0 / (rate * BIAS_CORRELATION_S))
        kick = bias * math.sqrt(1.0 - decay**2) * rng.standard_normal((n, 3))
        kick[0] = bias * rng.standard_normal(3)
        p += lfilter([1.0], [1.0, -decay], kick, axis=0)
    p += noise * rng.standard_normal((n, 3))
    return np.clip(np.round(p / TRAKSTAR_LSB_M), -32768, 32767) * TRAKSTAR_LSB_M


def synthetic_trajectory(
    rng: np.random.Generator,
    *,
    duration: float,
    rate: float,
    frequency: float,
    noise: float,
    bias: float,
    jitter: float,
    amp_range: tuple[float, float],
    harmonic: float,
) -> Trajectory:
    """Random 3-axis periodic tip signal as the trakSTAR would report it.

    Per axis: offset m_k, fundamental A_k ~ U(amp_range) with a phase anywhere, second harmonic
    B_k ~ U(0, harmonic) * A_k; then the tracker's noise, bias and quantisation.
    """
    t = sample_times(rng, duration, rate, jitter)
    w = 2.0 * math.pi * frequency
    offset = np.array([0.3, 0.0, 0.1]) + rng.uniform(-0.05, 0.05, 3)
    amp = rng.uniform(*amp_range, 3)
    phase = rng.uniform(-math.pi, math.pi, 3)
    amp2 = amp * rng.uniform(0.0, harmonic, 3)
    phase2 = rng.uniform(-math.pi, math.pi, 3)
    wt = w * t[:, None]
    p = offset + amp * np.cos(wt + phase) + amp2 * np.cos(2.0 * wt + phase2)
    exact = np.concatenate([amp, wrap_angle(phase[1:] - phase[0])])
    return Trajectory(t=t, p=tracker_measurement(rng, p, rate, noise, bias), features=exact, frequency_hz=frequency)


def arm_trajectory(
    rng: np.random.Generator,
    *,
    duration: float,
    rate: float,
    frequency: float,
    noise: float,
    bias: float,
    jitter: float,
    **_: object,
) -> Trajectory:
    """The simulated arm: a random CPG action from the paper's simulation box at steady state,
    the PCC module's tip at the sample times, then the tracker's noise, bias and quantisation."""
    from softarm_core.layout import ModuleGeometry
    from softarm_cpg.network import CPGConfig, steady_outputs
    from softarm_learner.spaces import SIMULATION_ACTIONS
    from softarm_sim.pcc import tip_position
    from softarm_sim.steady import steady_features

    cfg, geometry = CPGConfig(frequency_hz=frequency), ModuleGeometry()
    action = SIMULATION_ACTIONS.sample(1, rng)[0]
    t = sample_times(rng, duration, rate, jitter)
    p = tip_position(steady_outputs(action, t, cfg), geometry)
    return Trajectory(
        t=t,
        p=tracker_measurement(rng, p, rate, noise, bias),
        features=steady_features(action, cfg, geometry),
        frequency_hz=frequency,
    )


SOURCES = {"synthetic": synthetic_trajectory, "arm": arm_trajectory}


def run(est: StreamingEstimator, traj: Trajectory) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Features ((n, 5), NaN before the first) and settledness (n,) after every sample, and
    the µs per sample of update + features + settledness (what the node does per pose)."""
    feats = np.full((traj.t.size, 5), np.nan)
    settled = np.zeros(traj.t.size)
    start = time.process_time()
    for i, (ti, pi) in enumerate(zip(traj.t, traj.p)):
        est.update(ti, pi)
        f = est.features
        if f is not None:
            feats[i] = f
        settled[i] = est.settledness
    return feats, settled, (time.process_time() - start) / traj.t.size * 1e6


def update_cost_us(est: StreamingEstimator, traj: Trajectory) -> float:
    """µs per update() alone (nobody reading the features)."""
    start = time.process_time()
    for ti, pi in zip(traj.t, traj.p):
        est.update(ti, pi)
    return (time.process_time() - start) / traj.t.size * 1e6


def convergence_time(
    t: NDArray[np.float64],
    feats: NDArray[np.float64],
    exact: NDArray[np.float64],
    amp_tol: float,
    phase_tol: float,
    tol_ref: str = "own",
) -> float:
    """First time from which every later estimate is within tolerance; inf if none.

    tol_ref "own": each amplitude within amp_tol of itself, each phase within phase_tol.
    tol_ref "max": amplitudes within amp_tol of the largest one, and a phase's tolerance widened
    by (largest amplitude / its axes' smaller amplitude): the phase of a near-still axis is noise.
    """
    amps = exact[AMPLITUDE_SLICE]
    ref = amps if tol_ref == "own" else np.full(3, amps.max())
    amp_err = np.abs(feats[:, AMPLITUDE_SLICE] - amps) / ref
    phase_tols = phase_tol if tol_ref == "own" else phase_tol * amps.max() / np.minimum(amps[0], amps[1:])
    phase_err = np.abs(wrap_angle(feats[:, PHASE_SLICE] - exact[PHASE_SLICE]))
    ok = (amp_err <= amp_tol).all(axis=1) & (phase_err <= phase_tols).all(axis=1)  # NaN: False
    bad = np.flatnonzero(~ok)
    if bad.size == 0:
        return float(t[0])
    if bad[-1] == t.size - 1:
        return math.inf
    return float(t[bad[-1] + 1])


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ap.add_argument("--seed", type=int, default=0, help="random seed of the trajectories")
    ap.add_argument(
        "--source",
        choices=tuple(SOURCES),
        default="synthetic",
        help="synthetic: random sinusoids with a 2nd harmonic; arm: random CPG actions driving "
        "the simulated PCC module (amplitude options then do not apply)",
    )
    ap.add_argument("--trials", type=int, default=20, help="number of random trajectories")
    ap.add_argument(
        "--duration",
        type=float,
        default=40.0,
        help="length of each trajectory, s (convergence must hold until its end)",
    )
    ap.add_argument("--rate", type=float, default=80.0, help="tracker sample rate, Hz (trakSTAR: 20-255)")
    ap.add_argument("--frequency", type=float, default=0.5, help="known trajectory (CPG) frequency nu, Hz")
    ap.add_argument("--noise", type=float, default=2e-4, help="std of the white position noise per axis, m")
    ap.add_argument(
        "--bias", type=float, default=3e-4, help="std of the slowly varying position bias per axis, m (0: none)"
    )
    ap.add_argument(
        "--jitter", type=float, default=0.2, help="timestamp jitter, peak-to-peak, in sample intervals (< 1)"
    )
    ap.add_argument("--amp-min", type=float, default=3e-3, help="smallest fundamental amplitude, m")
    ap.add_argument("--amp-max", type=float, default=2e-2, help="largest fundamental amplitude, m")
    ap.add_argument(
        "--harmonic", type=float, default=0.6, help="largest second-harmonic amplitude as a fraction of the fundamental"
    )
    ap.add_argument("--amp-tol", type=float, default=0.02, help="convergence tolerance on each amplitude, relative")
    ap.add_argument(
        "--phase-tol-deg", type=float, default=2.0, help="convergence tolerance on each phase difference, degrees"
    )
    ap.add_argument(
        "--tol-ref",
        choices=("own", "max"),
        default="own",
        help="own: tolerances relative to each feature; max: amplitude tolerance relative to the "
        "largest amplitude, phase tolerance widened for small axes (see convergence_time)",
    )
    ap.add_argument("--lockin-periods", type=float, default=1.0, help="lock-in window length, periods")
    ap.add_argument(
        "--estimators",
        nargs="+",
        choices=("lockin", "adaptive"),
        default=["lockin", "adaptive"],
        help="which estimators to run",
    )
    args = ap.parse_args(argv)
    if not 0.0 <= args.jitter < 1.0:
        ap.error("--jitter must be in [0, 1)")
    if args.trials < 1 or args.duration <= 0 or args.rate <= 0 or args.frequency <= 0:
        ap.error("--trials, --duration, --rate and --frequency must be positive")
    return args


def reproduce_command(args: argparse.Namespace) -> str:
    parts = ["python", "benchmarks/bench_estimators.py"]
    for key, val in sorted(vars(args).items()):
        flag = "--" + key.replace("_", "-")
        parts += [flag, *map(str, val)] if isinstance(val, list) else [flag, str(val)]
    return shlex.join(parts)


def trajectories(args: argparse.Namespace) -> list[Trajectory]:
    """--trials trajectories of --source, one seeded generator for all."""
    rng = np.random.default_rng(args.seed)
    return [
        SOURCES[args.source](
            rng,
            duration=args.duration,
            rate=args.rate,
            frequency=args.frequency,
            noise=args.noise,
            bias=args.bias,
            jitter=args.jitter,
            amp_range=(args.amp_min, args.amp_max),
            harmonic=args.harmonic,
        )
        for _ in range(args.trials)
    ]


def estimator_row(
    name: str, factory: Callable[[float], StreamingEstimator], trajs: list[Trajectory], args: argparse.Namespace
) -> str:
    """One estimator's line of the table: convergence, settling and cost over every trajectory."""
    period = 1.0 / args.frequency
    phase_tol = math.radians(args.phase_tol_deg)
    times, settle_times, costs = [], [], []
    for traj in trajs:
        feats, settled, cost = run(factory(traj.frequency_hz), traj)
        times.append(convergence_time(traj.t, feats, traj.features, args.amp_tol, phase_tol, args.tol_ref))
        above = np.flatnonzero(settled >= SETTLED)
        settle_times.append(traj.t[above[0]] if above.size else math.inf)
        costs.append(cost)
    upd = update_cost_us(factory(trajs[0].frequency_hz), trajs[0])
    arr = np.array(times)
    failed = int(np.count_nonzero(~np.isfinite(arr)))
    med, worst = float(np.median(arr)), float(arr.max())
    return (
        f"{name:<10} {med:9.2f} {worst:9.2f} {med / period:9.2f} {worst / period:9.2f} "
        f"{failed:>7d} {float(np.median(settle_times)):10.2f} {upd:10.1f} "
        f"{float(np.median(costs)):10.1f}"
    )


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    factories: dict[str, Callable[[float], StreamingEstimator]] = {
        "lockin": lambda f: LockInEstimator(f, periods=args.lockin_periods),
        "adaptive": lambda f: AdaptiveFourierEstimator(f),
    }
    trajs = trajectories(args)
    period = 1.0 / args.frequency
    print(
        f"{args.trials} trajectories of {args.duration:g} s at {args.rate:g} Hz, "
        f"nu = {args.frequency:g} Hz (period {period:g} s), noise {args.noise * 1e3:g} mm, "
        f"bias {args.bias * 1e3:g} mm, LSB {TRAKSTAR_LSB_M * 1e6:.1f} um"
    )
    print(
        f"converged = within {100 * args.amp_tol:g} % amplitude and {args.phase_tol_deg:g} deg "
        f"phase until the end; paper: ~{PAPER_CONVERGENCE_S:g} s"
    )
    header = (
        f"{'estimator':<10} {'median s':>9} {'worst s':>9} {'median T':>9} {'worst T':>9} "
        f"{'failed':>7} {'settled s':>10} {'us/update':>10} {'us/sample':>10}"
    )
    print(header)
    print("-" * len(header))
    for name in args.estimators:
        print(estimator_row(name, factories[name], trajs, args))
    print(
        f"\nmedian/worst s, T: time (s, periods) from which the features stay within tolerance;"
        f" failed: trials never converged for good.\nsettled s: median time to the first "
        f"settledness >= {SETTLED:g}. us/update: update() alone; us/sample: update + features "
        f"+ settledness; CPU time of this process."
    )
    print("\nreproduce with:\n  " + reproduce_command(args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
