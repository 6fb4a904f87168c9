"""softarm_ros.arrays and softarm_ros.stamps."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
from builtin_interfaces.msg import Time as TimeMsg
from rclpy.time import Time
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from softarm_ros.arrays import array_labels, labelled_array, named_array
from softarm_ros.stamps import (
    nanoseconds_to_seconds,
    nanoseconds_to_stamp,
    seconds_to_nanoseconds,
    seconds_to_stamp,
    stamp_to_nanoseconds,
    stamp_to_seconds,
)

pytestmark = pytest.mark.unit


def test_labelled_array_round_trip() -> None:
    msg = labelled_array([1, 2.5, -3], "a,b,c")
    assert list(msg.data) == [1.0, 2.5, -3.0] and all(isinstance(x, float) for x in msg.data)
    (dim,) = msg.layout.dim
    assert (dim.label, dim.size, dim.stride) == ("a,b,c", 3, 3)
    assert array_labels(msg) == ["a", "b", "c"]


def test_array_labels_without_a_label() -> None:
    assert array_labels(Float64MultiArray(data=[1.0])) == []
    assert array_labels(labelled_array([1.0], "")) == []


def test_stamps() -> None:
    stamp = nanoseconds_to_stamp(12_345_678_901)
    assert (stamp.sec, stamp.nanosec) == (12, 345_678_901)
    assert stamp_to_nanoseconds(stamp) == 12_345_678_901
    assert stamp_to_seconds(TimeMsg(sec=3, nanosec=500_000_000)) == 3.5
    assert stamp_to_seconds(seconds_to_stamp(1234.56789)) == pytest.approx(1234.56789, abs=1e-9)
    s = seconds_to_stamp(0.0100000004)  # rounded, not truncated
    assert (s.sec, s.nanosec) == (0, 10_000_000)
    assert stamp_to_nanoseconds(nanoseconds_to_stamp(0)) == 0
    assert seconds_to_nanoseconds(0.0100000004) == 10_000_000
    assert nanoseconds_to_seconds(1_500_000_000) == 1.5


def test_a_stamp_reads_as_rclpy_reads_it_and_from_any_message_with_the_fields() -> None:
    # A wall-clock stamp, where sec + nanosec * 1e-9 is off in the last bit.
    stamp = TimeMsg(sec=1_734_800_000, nanosec=123_456_789)
    assert stamp_to_nanoseconds(stamp) == Time.from_msg(stamp).nanoseconds
    assert stamp_to_seconds(stamp) == Time.from_msg(stamp).nanoseconds * 1e-9
    assert stamp_to_seconds(stamp) != stamp.sec + stamp.nanosec * 1e-9
    bag_message_stamp = SimpleNamespace(sec=stamp.sec, nanosec=stamp.nanosec)  # a rosbags dataclass
    assert stamp_to_seconds(bag_message_stamp) == stamp_to_seconds(stamp)
    with pytest.raises(ValueError):
        nanoseconds_to_stamp(-1)


def test_named_array_keeps_the_labelled_form_and_names_each_component() -> None:
    msg = named_array([1.0, 2.0, 3.0], ["a", "b", "c"])
    first, *each = msg.layout.dim
    assert (first.label, first.size, first.stride) == ("a,b,c", 3, 3)  # what old readers read
    assert [(d.label, d.size, d.stride) for d in each] == [("a", 1, 1), ("b", 1, 1), ("c", 1, 1)]
    sizes = 1
    for d in msg.layout.dim:
        sizes *= d.size
    assert sizes == len(msg.data)  # still a valid n x 1 x 1 x 1 layout
    assert array_labels(msg) == ["a", "b", "c"]
    with pytest.raises(ValueError, match="names"):
        named_array([1.0], ["a", "b"])
    with pytest.raises(ValueError, match="commas"):
        named_array([1.0], ["a,b"])


def test_array_labels_reads_per_component_dims_alone() -> None:
    msg = Float64MultiArray(data=[1.0, 2.0])
    msg.layout.dim = [
        MultiArrayDimension(label="x", size=1, stride=1),
        MultiArrayDimension(label="stamp", size=1, stride=1),
    ]
    assert array_labels(msg) == ["x", "stamp"]
    one = Float64MultiArray(data=[5.0])
    one.layout.dim = [MultiArrayDimension(label="stamp", size=1, stride=1)]
    assert array_labels(one) == ["stamp"]
    # A genuinely multi-dimensional array is not a list of names: only its first label.
    grid = Float64MultiArray(data=[0.0] * 6)
    grid.layout.dim = [
        MultiArrayDimension(label="rows", size=2, stride=6),
        MultiArrayDimension(label="cols", size=3, stride=3),
    ]
    assert array_labels(grid) == ["rows"]
