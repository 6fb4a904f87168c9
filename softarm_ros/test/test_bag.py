"""softarm_ros.bag: a bag written with BagWriter reads back with its metadata, messages and stamps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from softarm_ros.bag import BagWriter, bag_info, read_bag
from softarm_ros.stamps import NS_PER_S, stamp_to_nanoseconds

pytestmark = pytest.mark.unit

POSE = "geometry_msgs/msg/PoseStamped"
ARRAY = "std_msgs/msg/Float64MultiArray"


def write_example(path: Path) -> list[int]:
    stamps = [1_734_800_000 * NS_PER_S + k * 12_500_000 for k in range(5)]
    with BagWriter(path) as writer:
        T = writer.store.types
        poses = writer.add_topic("/softarm/tracker/pose", POSE)
        arrays = writer.add_topic("/softarm/estimator/features", ARRAY)
        for k, ns in enumerate(stamps):
            stamp = T["builtin_interfaces/msg/Time"](sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)
            pose = T[POSE](
                header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="softarm_base"),
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=0.01 * k, y=0.0, z=0.24),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                ),
            )
            writer.write_message(poses, ns + 1000, pose)
        layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
        writer.write_message(arrays, stamps[-1] + 2000, T[ARRAY](layout=layout, data=np.array([1.0, 2.0])))
    return stamps


def test_written_bag_reads_back(tmp_path: Path) -> None:
    stamps = write_example(tmp_path / "bag")
    info = bag_info(tmp_path / "bag")
    assert info.topics == (("/softarm/estimator/features", ARRAY, 1), ("/softarm/tracker/pose", POSE, 5))
    assert info.messages == 6 and info.start_ns == stamps[0] + 1000
    assert info.types() == {"/softarm/estimator/features": {ARRAY}, "/softarm/tracker/pose": {POSE}}
    data = read_bag(tmp_path / "bag", ["/softarm/tracker/pose", "/softarm/missing"])
    assert list(data) == ["/softarm/tracker/pose"]
    assert [t for t, _ in data["/softarm/tracker/pose"]] == [ns + 1000 for ns in stamps]
    assert [stamp_to_nanoseconds(m.header.stamp) for _, m in data["/softarm/tracker/pose"]] == stamps
    assert data["/softarm/tracker/pose"][3][1].pose.position.x == pytest.approx(0.03)
    assert set(read_bag(tmp_path / "bag")) == {"/softarm/tracker/pose", "/softarm/estimator/features"}
    assert read_bag(tmp_path / "bag", []) == {}


def test_an_empty_bag_has_no_times(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "empty") as writer:
        writer.add_topic("/softarm/tracker/pose", POSE)
    info = bag_info(tmp_path / "empty")
    assert (info.messages, info.start_ns, info.end_ns, info.duration_s) == (0, None, None, 0.0)
