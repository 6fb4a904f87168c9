"""Recording the node graph without rosbag2: rclpy in, a rosbag2 MCAP directory out.

The venv has no ``ros2 bag`` (rosbag2 is not on PyPI). :class:`BagRecorder` does what
``ros2 bag record -s mcap TOPIC...`` does for a few topics: it subscribes with ``raw=True`` (the
CDR bytes exactly as they came off the wire, no decode/encode round trip), and writes them with
:class:`softarm_ros.bag.BagWriter` under the receive time of the recording node's clock, with the
message definitions and the offered QoS of docs/DESIGN.md §10 (reliable, volatile, keep-last). The
result is a normal rosbag2 directory (``metadata.yaml`` + ``.mcap``) that ``ros2 bag info/play``
reads on a full Jazzy install. :func:`softarm_ros.bag.read_bag` reads one back.

The offline helpers at the end recompute the estimator's features from recorded poses and
match them to what the estimator node published (whose Float64MultiArray has no stamp).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from softarm_core.features import wrap_angle
from softarm_estimator.lockin import LockInEstimator
from softarm_ros.bag import BagWriter
from softarm_ros.contract import RECORD_QOS
from softarm_ros.stamps import stamp_to_seconds

if TYPE_CHECKING:
    from rclpy.node import Node
    from rclpy.qos import QoSProfile


def type_name(msg_type: type) -> str:
    """'geometry_msgs/msg/PoseStamped' for the rclpy class (the rosbag2/ROS 2 interface name)."""
    return f"{msg_type.__module__.split('.')[0]}/msg/{msg_type.__name__}"


class BagRecorder:
    """Raw subscriptions to ``topics`` ({name: rclpy message class}) written to a bag at ``path``.

    ``path`` None: nothing is written (only ``on_message`` callbacks and ``counts``).
    ``on_message``: {topic: f(raw_bytes, receive_ns)}, called in the executor thread after the
    message is written. Names may be relative (``tracker/pose``): they resolve in the node's
    namespace like any subscription; the bag stores the resolved name. ``close()`` (or leaving
    the ``with`` block) destroys the subscriptions, then finishes the bag.
    """

    def __init__(
        self,
        node: Node,
        path: str | Path | None,
        topics: Mapping[str, type],
        *,
        on_message: Mapping[str, Callable[[bytes, int], None]] | None = None,
        qos: QoSProfile = RECORD_QOS,
    ) -> None:
        self._node = node
        self._lock = threading.Lock()  # callbacks (executor thread) vs close() (caller)
        self.path = None if path is None else Path(path)
        self._writer = None if self.path is None else BagWriter(self.path)
        self.counts: dict[str, int] = {}
        callbacks = dict(on_message or {})
        self._subs = []
        connections: dict[str, Any] = {}
        for topic, msg_type in topics.items():
            sub = node.create_subscription(msg_type, topic, lambda raw, t=topic: self._on_raw(t, raw), qos, raw=True)
            self.counts[topic] = 0
            if self._writer is not None:
                connections[topic] = self._writer.add_topic(sub.topic_name, type_name(msg_type))
            self._subs.append(sub)
        self._connections = connections
        self._callbacks = callbacks

    def _on_raw(self, topic: str, raw: bytes) -> None:
        now = self._node.get_clock().now().nanoseconds
        with self._lock:
            if self._subs is None:  # closed meanwhile
                return
            if self._writer is not None:
                self._writer.write(self._connections[topic], now, raw)
            self.counts[topic] += 1
        callback = self._callbacks.get(topic)
        if callback is not None:
            callback(raw, now)

    def close(self) -> None:
        with self._lock:
            subs, self._subs = self._subs, None
            if subs is None:
                return
            for sub in subs:
                self._node.destroy_subscription(sub)
            if self._writer is not None:
                self._writer.close()

    def __enter__(self) -> BagRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------- offline analysis of a recording


def poses_array(messages: Iterable[Any]) -> tuple[np.ndarray, np.ndarray]:
    """PoseStamped messages → (stamps (n,), positions (n, 3))."""
    msgs = list(messages)
    t = np.array([stamp_to_seconds(m.header.stamp) for m in msgs], dtype=float)
    p = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for m in msgs], dtype=float)
    return t, p.reshape(-1, 3)


def recompute_features(
    stamps: np.ndarray, positions: np.ndarray, frequency_hz: float, periods: float = 1.0
) -> np.ndarray:
    """What a lock-in estimator_node publishes after each pose: (n, 6) features + settledness,
    NaN rows where it publishes nothing yet. Fed with the header stamps, like the node."""
    est = LockInEstimator(frequency_hz, periods=periods)
    out = np.full((len(stamps), 6), np.nan)
    for i, (t, p) in enumerate(zip(stamps, positions)):
        est.update(float(t), p)
        f = est.features
        if f is not None:
            out[i, :5] = f
            out[i, 5] = est.settledness
    return out


@dataclass(frozen=True)
class FeatureMatch:
    """Published features message j ↔ recorded pose ``pose_index[j]`` (-1: that pose is not in the recording)."""

    pose_index: np.ndarray
    close: np.ndarray  # bool per message: offline features equal within the tolerances
    max_amplitude_error: float  # m, over the messages with a pose
    max_phase_error: float  # rad, over the messages with a pose


def features_close(a: np.ndarray, b: np.ndarray, amp_tol: float, phase_tol: float) -> np.ndarray:
    """Row-wise: amplitudes within amp_tol (m) and wrapped phases within phase_tol (rad)."""
    amp = np.all(np.abs(a[..., :3] - b[..., :3]) <= amp_tol, axis=-1)
    phase = np.all(np.abs(wrap_angle(a[..., 3:5] - b[..., 3:5])) <= phase_tol, axis=-1)
    return amp & phase


def match_published(
    published: np.ndarray, stamps: np.ndarray, offline: np.ndarray, amp_tol: float = 1e-9, phase_tol: float = 1e-7
) -> FeatureMatch:
    """Pair each published features message with the pose it was computed after and compare.

    ``published`` rows are what estimator_node sends: (Ax, Ay, Az, φYX, φZX, settledness, stamp),
    the stamp being that of the newest pose used (s, computed from the header exactly as here).
    ``stamps``/``offline``: the recorded poses' stamps and :func:`recompute_features` of them.
    """
    pub = np.asarray(published, dtype=float)
    if pub.ndim != 2 or pub.shape[1] < 7:
        raise ValueError(f"published features need 7 columns (…, settledness, stamp), got shape {pub.shape}")
    where = {float(t): i for i, t in enumerate(stamps)}
    index = np.array([where.get(float(t), -1) for t in pub[:, 6]], dtype=int)
    found = index >= 0
    close = np.zeros(len(pub), dtype=bool)
    amp_err = phase_err = math.nan
    if found.any():
        a, b = pub[found, :5], np.asarray(offline, dtype=float)[index[found], :5]
        close[found] = features_close(a, b, amp_tol, phase_tol)
        with np.errstate(invalid="ignore"):
            amp_err = float(np.nanmax(np.abs(a[:, :3] - b[:, :3])))
            phase_err = float(np.nanmax(np.abs(wrap_angle(a[:, 3:5] - b[:, 3:5]))))
    return FeatureMatch(index, close, amp_err, phase_err)
