"""softarm-bag: look into a recorded rosbag2 (MCAP or sqlite3) without ros2 bag.

    softarm-bag info BAG                 topics, types, message counts, start, end, duration
    softarm-bag features BAG [--plot P]  replay the estimator over the recorded poses; a table and a PNG
                                         of the features over time (published vs recomputed when the bag
                                         also holds estimator/features)

The offline estimator is :func:`.bag.recompute_features` (a lock-in estimator fed with the poses'
header stamps, as estimator_node does), so for a bag of the lock-in estimator the two agree to
rounding. Bags come from ``ros2 bag record`` (README, "Recording") or :class:`.bag.BagRecorder`.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from softarm_ros.bag import bag_info, read_bag
from softarm_ros.contract import ESTIMATOR_FEATURES, TRACKER_POSE
from softarm_ros.stamps import nanoseconds_to_seconds

from .bag import poses_array, recompute_features
from .description import NAMESPACE

FEATURE_COLUMNS = ("Ax", "Ay", "Az", "phiYX", "phiZX", "settledness")


class BagError(RuntimeError):
    """The bag is missing, unreadable or lacks what was asked for (exit code 1, no traceback)."""


def bag_directory(path: Path) -> Path:
    """The rosbag2 directory of ``path`` (the directory itself, or the one holding a given .mcap/.db3)."""
    if path.is_file() and (path.parent / "metadata.yaml").is_file():
        return path.parent
    if not path.exists():
        raise BagError(f"no bag at {path}")
    if not (path / "metadata.yaml").is_file():
        raise BagError(f"{path} is not a rosbag2 directory (no metadata.yaml)")
    return path


def bag_summary(path: Path) -> dict[str, Any]:
    """{topics: [(name, type, count)], start_ns, end_ns, duration_s, messages}."""
    directory = bag_directory(path)
    try:
        info = bag_info(directory)
    except Exception as exc:  # rosbags raises its own ReaderError and friends
        raise BagError(f"cannot read {path}: {exc}") from exc
    return {
        "topics": list(info.topics),
        "start_ns": info.start_ns,
        "end_ns": info.end_ns,
        "duration_s": info.duration_s,
        "messages": info.messages,
    }


def print_info(path: Path, out: Any = None) -> None:
    out = sys.stdout if out is None else out
    s = bag_summary(path)
    print(f"bag:      {bag_directory(path)}", file=out)
    if s["start_ns"] is None:
        print("messages: 0", file=out)
    else:
        start, end = nanoseconds_to_seconds(s["start_ns"]), nanoseconds_to_seconds(s["end_ns"])
        print(f"duration: {s['duration_s']:.3f} s ({start:.3f} .. {end:.3f} s)", file=out)
        print(f"messages: {s['messages']}", file=out)
    width = max([len(t) for t, _, _ in s["topics"]] + [5])
    print(f"{'topic':<{width}}  {'count':>7}  type", file=out)
    for topic, msgtype, count in s["topics"]:
        print(f"{topic:<{width}}  {count:>7}  {msgtype}", file=out)


def published_features(messages: Sequence[tuple[int, Any]]) -> np.ndarray:
    """estimator/features messages → (n, 7) rows (..., settledness, stamp); the stamp column NaN
    for messages of an estimator that did not append one (then the bag time stands in)."""
    rows = []
    for t_ns, msg in messages:
        d = [float(v) for v in msg.data]
        if len(d) < 6:
            continue
        stamp = d[6] if len(d) > 6 and math.isfinite(d[6]) else nanoseconds_to_seconds(t_ns)
        rows.append([*d[:6], stamp])
    return np.array(rows, dtype=float).reshape(-1, 7)


def feature_table(t: np.ndarray, offline: np.ndarray, published: np.ndarray | None, step_s: float) -> list[str]:
    """One line per ``step_s`` of stamp time: the recomputed features (and the published ones
    nearest in stamp, when there are any). Amplitudes in mm, phases in degrees."""
    head = f"{'t (s)':>9}  {'Ax mm':>7} {'Ay mm':>7} {'Az mm':>7} {'φYX°':>7} {'φZX°':>7} {'settl':>5}"
    if published is not None and len(published):
        head += "  | published: Ax mm   Ay mm   Az mm   φYX°    φZX°"
    lines = [head]
    valid = np.isfinite(offline[:, 0])
    if not valid.any():
        return [*lines, "(no features: the bag holds less than one period of poses)"]
    next_t = -math.inf
    for i in np.flatnonzero(valid):
        if t[i] < next_t:
            continue
        next_t = t[i] + step_s
        f = offline[i]
        line = (
            f"{t[i]:9.3f}  {1e3 * f[0]:7.2f} {1e3 * f[1]:7.2f} {1e3 * f[2]:7.2f} "
            f"{math.degrees(f[3]):7.1f} {math.degrees(f[4]):7.1f} {f[5]:5.2f}"
        )
        if published is not None and len(published):
            j = int(np.argmin(np.abs(published[:, 6] - t[i])))
            p = published[j]
            line += (
                f"  | {' ' * 10}{1e3 * p[0]:7.2f} {1e3 * p[1]:7.2f} {1e3 * p[2]:7.2f} "
                f"{math.degrees(p[3]):7.1f} {math.degrees(p[4]):7.1f}"
            )
        lines.append(line)
    return lines


def plot_features(t: np.ndarray, offline: np.ndarray, published: np.ndarray | None, path: Path, title: str) -> None:
    """Amplitudes (mm), phases (deg) and settledness over stamp time: recomputed lines, published dots."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    t0 = t[0] if len(t) else 0.0
    colours = ("tab:blue", "tab:orange", "tab:green")
    for k, name in enumerate(("Ax", "Ay", "Az")):
        axes[0].plot(t - t0, 1e3 * offline[:, k], "-", color=colours[k], lw=1.2, label=f"{name} recomputed")
    for k, name in enumerate(("φYX", "φZX")):
        axes[1].plot(t - t0, np.degrees(offline[:, 3 + k]), "-", color=colours[k], lw=1.2, label=f"{name} recomputed")
    axes[2].plot(t - t0, offline[:, 5], "-", color="tab:gray", lw=1.2, label="settledness recomputed")
    if published is not None and len(published):
        tp = published[:, 6] - t0
        for k in range(3):
            axes[0].plot(
                tp, 1e3 * published[:, k], ".", color=colours[k], ms=3, label=f"{('Ax', 'Ay', 'Az')[k]} published"
            )
        for k in range(2):
            axes[1].plot(
                tp, np.degrees(published[:, 3 + k]), ".", color=colours[k], ms=3, label=f"{('φYX', 'φZX')[k]} published"
            )
        axes[2].plot(tp, published[:, 5], ".", color="k", ms=3, label="settledness published")
    axes[0].set_ylabel("amplitude (mm)")
    axes[1].set_ylabel("phase (deg)")
    axes[2].set_ylabel("settledness")
    axes[2].set_xlabel(f"stamp time − {t0:.3f} s")
    axes[0].set_title(title, fontsize=10)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=2)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run_features(args: argparse.Namespace, out: Any = None) -> Path | None:
    out = sys.stdout if out is None else out
    directory = bag_directory(args.bag)
    ns = args.namespace.rstrip("/")
    pose_topic, feature_topic = f"{ns}/{TRACKER_POSE}", f"{ns}/{ESTIMATOR_FEATURES}"
    try:
        data = read_bag(directory, [pose_topic, feature_topic])
    except Exception as exc:
        raise BagError(f"cannot read {directory}: {exc}") from exc
    pose_msgs = [m for _, m in data.get(pose_topic, [])]
    if not pose_msgs:
        topics = ", ".join(t for t, _, _ in bag_summary(directory)["topics"]) or "none"
        raise BagError(
            f"{directory} has no {pose_topic} messages (geometry_msgs/PoseStamped) to replay the "
            f"estimator over (its topics: {topics})"
        )
    t, positions = poses_array(pose_msgs)
    # The estimator needs strictly increasing stamps; receipt order may differ, and a pose
    # received twice (two recorders, a bag of bags) counts once.
    t, first = np.unique(t, return_index=True)
    positions = positions[first]
    offline = recompute_features(t, positions, args.frequency, periods=args.periods)
    published = published_features(data.get(feature_topic, [])) if feature_topic in data else None
    print(
        f"{directory}: {len(t)} poses over {t[-1] - t[0]:.3f} s of stamp time, lock-in at {args.frequency:g} Hz "
        f"over {args.periods:g} period(s); "
        + (
            f"{len(published)} published {feature_topic} messages"
            if published is not None and len(published)
            else f"no {feature_topic} in the bag"
        ),
        file=out,
    )
    for line in feature_table(t, offline, published, args.step):
        print(line, file=out)
    if args.no_plot:
        return None
    plot = args.plot if args.plot is not None else directory.parent / f"{directory.name}-features.png"
    dots = "; dots: published" if published is not None and len(published) else ""
    plot_features(
        t, offline, published, plot, f"{directory.name}: features over time (lines: recomputed offline{dots})"
    )
    print(f"plot: {plot}", file=out)
    return plot


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="softarm-bag", description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="{info,features}")
    info = sub.add_parser(
        "info",
        help="topics, types, message counts and duration",
        description="Print the bag's topics with their types and message counts, and its "
        "start, end and duration (bag receive time).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    info.add_argument("bag", type=Path, help="rosbag2 directory (or the .mcap/.db3 inside it)")
    feat = sub.add_parser(
        "features",
        help="replay the estimator over the recorded poses: table and plot",
        description="Recompute the features (Ax, Ay, Az, φYX, φZX, settledness) from the bag's "
        "tracker/pose with the lock-in estimator, print them every --step seconds of stamp "
        "time next to the published estimator/features (when recorded), and plot both.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    feat.add_argument("bag", type=Path, help="rosbag2 directory (or the .mcap/.db3 inside it)")
    feat.add_argument("--frequency", type=float, default=1.0, help="CPG frequency the arm ran at, Hz")
    feat.add_argument(
        "--periods", type=float, default=1.0, help="lock-in window, periods (estimator_node's lockin_periods)"
    )
    feat.add_argument("--step", type=float, default=1.0, help="table: one line per this much stamp time, s")
    feat.add_argument("--plot", type=Path, help="PNG to write (default: <bag>-features.png beside the bag)")
    feat.add_argument("--no-plot", action="store_true", help="print the table only")
    feat.add_argument("--namespace", default=NAMESPACE, help="namespace of the recorded topics")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "features":
        for name in ("frequency", "periods", "step"):
            value = getattr(args, name)
            if not (math.isfinite(value) and value > 0):
                parser.error(f"--{name} must be a positive number, got {value}")
    try:
        if args.command == "info":
            print_info(args.bag)
        else:
            run_features(args)
    except BagError as exc:
        print(f"softarm-bag: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
