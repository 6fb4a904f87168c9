"""softarm_ros.joint_state.ordered: JointState -> arrays in a fixed joint order."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from softarm_ros.joint_state import ordered

pytestmark = pytest.mark.unit

NAMES = ["tendon_1", "tendon_2", "tendon_3"]


def js(position, velocity=(), name=()) -> JointState:
    return JointState(name=list(name), position=[float(x) for x in position], velocity=[float(x) for x in velocity])


def test_named_in_any_order_with_extras() -> None:
    x, v = ordered(js([3, 1, 9, 2], [30, 10, 90, 20], ["tendon_3", "tendon_1", "other", "tendon_2"]), NAMES)
    assert x.tolist() == [1.0, 2.0, 3.0] and v.tolist() == [10.0, 20.0, 30.0]


def test_velocities_only_when_one_per_position() -> None:
    x, v = ordered(js([1, 2, 3], [], NAMES), NAMES)
    assert x.tolist() == [1, 2, 3] and v is None
    assert ordered(js([1, 2, 3], [1, 2], NAMES), NAMES)[1] is None
    assert ordered(js([1, 2, 3], [1, 2, 3], NAMES), NAMES, velocities=False)[1] is None


def test_without_names_needs_exactly_n_positions() -> None:
    x, v = ordered(js([1, 2, 3], [4, 5, 6]), NAMES)
    assert x.tolist() == [1, 2, 3] and v.tolist() == [4, 5, 6]
    with pytest.raises(ValueError, match=r"no names and 2 positions \(need 3"):
        ordered(js([1, 2]), NAMES)


@pytest.mark.parametrize(
    ("msg", "pattern"),
    [
        (
            js([1, 2], name=["tendon_1", "tendon_2"]),
            r"lack \['tendon_3'\] \(need \['tendon_1', 'tendon_2', 'tendon_3'\]",
        ),
        (js([1, 2], name=NAMES), r"3 names .* but 2 positions"),
        (js([1, math.nan, 3], name=NAMES), r"non-finite positions"),
        (js([1, 2, 3], [0, math.inf, 0], NAMES), r"non-finite velocities"),
    ],
)
def test_refusals_say_why(msg, pattern) -> None:
    with pytest.raises(ValueError, match=pattern):
        ordered(msg, NAMES)


def test_non_finite_velocity_ignored_when_not_read() -> None:
    x, v = ordered(js([1, 2, 3], [0, math.nan, 0], NAMES), NAMES, velocities=False)
    assert np.array_equal(x, [1, 2, 3]) and v is None
