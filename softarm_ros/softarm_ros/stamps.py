"""builtin_interfaces/Time <-> seconds / nanoseconds: the one conversion every node and tool uses.

Seconds are always integer nanoseconds × 1e-9. ``sec + nanosec * 1e-9`` differs from that in the
last bit for wall-clock stamps, and stamps are matched exactly downstream (the estimator
publishes a pose's stamp in its features, the bag tools find the pose by it).

Reading a stamp needs only its ``sec`` and ``nanosec`` fields, so it works on rclpy messages and on
rosbags dataclasses alike, without rclpy (the bag reader and the identification run without it).
Making a stamp goes through rclpy.time, which refuses negative and out-of-range times.
"""

from __future__ import annotations

from typing import Any, Protocol

NS_PER_S = 1_000_000_000


class Stamp(Protocol):
    """builtin_interfaces/Time as rclpy and rosbags both give it."""

    sec: int
    nanosec: int


def stamp_to_nanoseconds(stamp: Stamp) -> int:
    """What ``rclpy.time.Time.from_msg(stamp).nanoseconds`` gives, for any message with the fields."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def nanoseconds_to_seconds(ns: int) -> float:
    return ns * 1e-9


def seconds_to_nanoseconds(t: float) -> int:
    """Rounded to the nearest nanosecond (float seconds carry no more)."""
    return round(t * 1e9)


def stamp_to_seconds(stamp: Stamp) -> float:
    return nanoseconds_to_seconds(stamp_to_nanoseconds(stamp))


def nanoseconds_to_stamp(ns: int) -> Any:
    """A builtin_interfaces.msg.Time (rclpy's message class)."""
    from rclpy.time import Time

    return Time(nanoseconds=ns).to_msg()


def seconds_to_stamp(t: float) -> Any:
    """A builtin_interfaces.msg.Time, rounded to the nearest nanosecond."""
    return nanoseconds_to_stamp(seconds_to_nanoseconds(t))
