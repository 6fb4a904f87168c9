"""softarm_ros.contract: the graph's names and QoS profiles."""

from __future__ import annotations

import pytest
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from softarm_core.layout import ArmLayout
from softarm_ros import contract

pytestmark = pytest.mark.unit

PROFILES = {
    "TOPIC_QOS": 10,
    "STREAM_QOS": 100,
    "SENSOR_QOS": 500,
    "RECORD_QOS": 1000,
    "SERVICE_QOS": 1000,
}
GLOBAL_NAMES = {"/diagnostics", "/clock", "/parameter_events"}


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_each_profile_is_what_a_plain_depth_gives(name: str) -> None:
    # rclpy turns create_publisher(..., 10) into QoSProfile(depth=10): a named profile must not
    # change anything on the wire compared with the bare depth it replaces.
    profile = getattr(contract, name)
    assert profile == QoSProfile(depth=PROFILES[name])
    assert (profile.history, profile.reliability, profile.durability) == (
        HistoryPolicy.KEEP_LAST,
        ReliabilityPolicy.RELIABLE,
        DurabilityPolicy.VOLATILE,
    )


def test_names_are_unique_and_relative_unless_ros_wide() -> None:
    names = {k: v for k, v in vars(contract).items() if k.isupper() and isinstance(v, str)}
    assert len(set(names.values())) == len(names)
    assert {v for v in names.values() if v.startswith("/")} == GLOBAL_NAMES
    assert contract.TRACKER_POSE == "tracker/pose" and contract.CPG_PARAMS == "cpg/params"


def test_action_parameter_names() -> None:
    layout = ArmLayout.uniform(2)
    assert contract.action_params(layout)[:2] == ["amplitude_1", "amplitude_2"]
    assert contract.action_params(layout)[6:8] == ["phase_21_deg", "phase_31_deg"]
    assert len(contract.action_params(layout)) == layout.action_size
