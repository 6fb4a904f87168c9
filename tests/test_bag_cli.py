"""softarm-bag info|features (issue 9, item 8) on real MCAP bags.

One bag is recorded by BagRecorder from the graph: synthetic tip poses (a known ellipse,
published by the test) and the features of a real estimator_node process fed with them. The
other is written with rosbags directly and holds no poses.
"""

from __future__ import annotations

import math
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from helpers import spin_until
from softarm_bringup import bag_cli
from softarm_bringup.bag import BagRecorder
from softarm_ros.bag import offered_qos as _offered_qos
from softarm_ros.bag import typestore as _typestore

pytest.importorskip("rclpy")
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from softarm_ros.stamps import seconds_to_stamp

NS = "/softarm"
AMPLITUDES = (0.01, 0.02, 0.003)  # m
PHASES = (-0.5, 1.0)  # φYX, φZX, rad


def pose(t: float) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = seconds_to_stamp(t)
    msg.header.frame_id = "softarm_base"
    w = 2.0 * math.pi * t
    msg.pose.position.x = AMPLITUDES[0] * math.cos(w)
    msg.pose.position.y = AMPLITUDES[1] * math.cos(w + PHASES[0])
    msg.pose.position.z = 0.2 + AMPLITUDES[2] * math.cos(w + PHASES[1])
    return msg


@pytest.fixture
def recorded_bag(
    tmp_path: Path, rclpy_node: Node, start_process: Callable[..., Any], ros_env: dict, install_dir: Path
) -> Path:
    node = rclpy_node
    exe = install_dir / "softarm_estimator" / "lib" / "softarm_estimator" / "estimator_node"
    start_process(
        [str(exe), "--ros-args", "-p", "frequency_hz:=1.0", "-p", "publish_rate_hz:=20.0"],
        ros_env,
        name="estimator_node",
    )
    bag = tmp_path / "run1"
    pub = node.create_publisher(PoseStamped, f"{NS}/tracker/pose", 500)
    with BagRecorder(
        node, bag, {f"{NS}/tracker/pose": PoseStamped, f"{NS}/estimator/features": Float64MultiArray}
    ) as recorder:
        spin_until(node, lambda: pub.get_subscription_count() >= 2, 30.0, "estimator_node and the recorder")
        spin_until(node, lambda: node.count_publishers(f"{NS}/estimator/features") > 0, 10.0, "estimator publisher")
        for i in range(300):  # 3 s of stamp time at 100 Hz
            pub.publish(pose(50.0 + 0.01 * i))
            if i % 10 == 0:
                spin_until(node, lambda: True, 1.0)
        spin_until(
            node,
            lambda: recorder.counts[f"{NS}/tracker/pose"] >= 300 and recorder.counts[f"{NS}/estimator/features"] >= 30,
            20.0,
            "poses and features recorded",
        )
    return bag


def run_cli(*argv: str) -> tuple[int, str, str]:
    """The installed console script, as a user runs it."""
    p = subprocess.run(["softarm-bag", *argv], capture_output=True, text=True, timeout=120)
    return p.returncode, p.stdout, p.stderr


def test_info_and_features_of_a_recorded_bag(
    recorded_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = recorded_bag
    assert any(bag.glob("*.mcap"))
    assert bag_cli.main(["info", str(bag)]) == 0
    out = capsys.readouterr().out
    lines = {line.split()[0]: line.split() for line in out.splitlines() if line.startswith("/")}
    assert lines[f"{NS}/tracker/pose"][1:] == [str(300), "geometry_msgs/msg/PoseStamped"]
    assert lines[f"{NS}/estimator/features"][2] == "std_msgs/msg/Float64MultiArray"
    assert int(lines[f"{NS}/estimator/features"][1]) >= 30
    summary = bag_cli.bag_summary(bag)
    assert summary["messages"] == sum(n for _, _, n in summary["topics"])
    assert 0.0 < summary["duration_s"] < 600.0
    assert "duration:" in out and "messages:" in out

    plot = tmp_path / "plots" / "features.png"
    assert bag_cli.main(["features", str(bag), "--plot", str(plot), "--step", "0.5"]) == 0
    out = capsys.readouterr().out
    assert plot.is_file() and plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "300 poses" in out and "published" in out
    rows = [line for line in out.splitlines() if line.strip()[:1].isdigit()]
    assert len(rows) >= 3  # 2 s of features at one line per 0.5 s
    last = rows[-1].replace("|", " ").split()
    recomputed, published = [float(v) for v in last[1:6]], [float(v) for v in last[7:12]]
    want = [1e3 * a for a in AMPLITUDES] + [math.degrees(p) for p in PHASES]
    np.testing.assert_allclose(recomputed, want, atol=0.06)  # printed to 0.01 mm / 0.1 deg
    np.testing.assert_allclose(published, recomputed, atol=0.06)

    # The console script: default plot beside the bag; --no-plot; --help for every command.
    code, out, err = run_cli("features", str(bag))
    assert code == 0, err
    assert (bag.parent / f"{bag.name}-features.png").is_file()
    code, out, err = run_cli("features", str(bag / next(bag.glob("*.mcap")).name), "--no-plot")
    assert code == 0 and "plot:" not in out, err
    for args in (["--help"], ["info", "--help"], ["features", "--help"]):
        code, out, err = run_cli(*args)
        assert code == 0 and "usage: softarm-bag" in out, (args, err)
    code, out, _ = run_cli("features", "--help")
    for option in ("--frequency", "--periods", "--step", "--plot", "--no-plot", "--namespace"):
        assert option in out


def test_clear_errors(tmp_path: Path) -> None:
    code, out, err = run_cli("info", str(tmp_path / "nothing"))
    assert code == 1 and f"no bag at {tmp_path / 'nothing'}" in err and "Traceback" not in err
    code, _, err = run_cli("features", str(tmp_path))
    assert code == 1 and "not a rosbag2 directory" in err

    # A bag without poses, written with rosbags directly.
    from rosbags.rosbag2 import StoragePlugin, Writer

    bag = tmp_path / "no_poses"
    store = _typestore()
    params = store.types["std_msgs/msg/Float64MultiArray"]
    layout = store.types["std_msgs/msg/MultiArrayLayout"]
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection(
            f"{NS}/cpg/params", "std_msgs/msg/Float64MultiArray", typestore=store, offered_qos_profiles=_offered_qos()
        )
        msg = params(layout=layout(dim=[], data_offset=0), data=np.array([0.01, 0.01, 0.01, 2.0, 4.0]))
        writer.write(conn, 1_000_000_000, store.serialize_cdr(msg, "std_msgs/msg/Float64MultiArray"))
    code, out, err = run_cli("info", str(bag))
    assert code == 0 and f"{NS}/cpg/params" in out and "std_msgs/msg/Float64MultiArray" in out
    code, _, err = run_cli("features", str(bag))
    assert code == 1 and f"has no {NS}/tracker/pose messages" in err and f"{NS}/cpg/params" in err
    assert "Traceback" not in err
    code, _, err = run_cli("features", str(bag), "--frequency", "0")
    assert code == 2 and "--frequency must be a positive number" in err
