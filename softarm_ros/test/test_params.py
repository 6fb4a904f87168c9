"""softarm_ros.params: declaration, ranges, read_only, integers for doubles, validated live updates."""

from __future__ import annotations

import pytest
from rclpy.parameter import Parameter

from softarm_ros.params import (
    Param,
    ParameterError,
    accept_integers_for_doubles,
    declare_parameters,
    float_list,
    watch_parameters,
)

pytestmark = pytest.mark.unit

PARAMS = [
    Param("speed", 0.25, "m/s", (0.001, 10.0)),
    Param("count", 3, "how many", (1, 10)),
    Param("scale", 36, "36 or 72", (36, 72), step=36),
    Param("port", "/dev/ttyUSB0", "serial device", read_only=True),
    Param("limits", [0.0, 0.04], "lo, hi"),
    Param("lag", Parameter.Type.DOUBLE, "unset unless given", (0.0, 1.0)),
]


def test_declare_returns_defaults_and_overrides(make_node) -> None:
    node = make_node({"speed": 1.5, "lag": 0.2})
    v = declare_parameters(node, PARAMS)
    assert v == {"speed": 1.5, "count": 3, "scale": 36, "port": "/dev/ttyUSB0", "limits": [0.0, 0.04], "lag": 0.2}
    assert make_node() and declare_parameters(make_node(), PARAMS)["lag"] is None
    d = node.describe_parameter("speed")
    assert d.description == "m/s" and d.floating_point_range[0].to_value == 10.0
    assert node.describe_parameter("count").integer_range[0].from_value == 1
    assert node.describe_parameter("port").read_only and not d.read_only


@pytest.mark.parametrize(
    ("overrides", "needles"),
    [
        ({"speed": 20.0}, ["'speed'", "out of range (0.001, 10.0)"]),
        ({"speed": float("nan")}, ["'speed'", "out of range"]),
        ({"count": 0}, ["'count'", "out of range"]),
        ({"scale": 50}, ["'scale'", "out of range"]),
        ({"speed": 1}, ["'speed'", "must be of type double (e.g. 0.25)", "decimal point"]),
        ({"count": "three"}, ["'count'", "must be of type integer (e.g. 3)"]),
        ({"limits": [0, 1]}, ["'limits'", "double array", "decimal point"]),
    ],
)
def test_declare_refuses_bad_overrides_naming_the_parameter(make_node, overrides, needles) -> None:
    with pytest.raises(ParameterError) as info:
        declare_parameters(make_node(overrides), PARAMS)
    assert isinstance(info.value, ValueError)  # run_node: "bad parameters, not starting", exit 2
    for needle in needles:
        assert needle in str(info.value)


def test_read_only_refused_at_runtime(make_node) -> None:
    node = make_node()
    declare_parameters(node, PARAMS)
    result = node.set_parameters([Parameter("port", value="/dev/ttyACM0")])[0]
    assert not result.successful and "read-only" in result.reason
    assert node.get_parameter("port").value == "/dev/ttyUSB0"


def test_runtime_range_still_enforced(make_node) -> None:
    node = make_node()
    declare_parameters(node, PARAMS)
    assert not node.set_parameters([Parameter("speed", value=11.0)])[0].successful
    assert node.get_parameter("speed").value == 0.25


def test_accept_integers_for_doubles(make_node) -> None:
    node = make_node()
    declare_parameters(node, PARAMS)
    assert not node.set_parameters([Parameter("speed", value=2)])[0].successful  # rclpy alone refuses
    accept_integers_for_doubles(node)
    assert node.set_parameters([Parameter("speed", value=2)])[0].successful
    assert node.get_parameter("speed").value == 2.0 and isinstance(node.get_parameter("speed").value, float)
    assert node.set_parameters([Parameter("limits", value=[0, 1])])[0].successful
    assert node.get_parameter("limits").value == [0.0, 1.0]
    assert node.set_parameters([Parameter("count", value=4)])[0].successful  # integers stay integers
    assert node.get_parameter("count").value == 4


def test_float_list() -> None:
    assert float_list({"x": [1, 2.5]}, "x", 2) == [1.0, 2.5]
    with pytest.raises(ParameterError, match=r"parameter 'x' needs 3 values, got 2"):
        float_list({"x": [1, 2.5]}, "x", 3)


class Applied:
    def __init__(self) -> None:
        self.calls: list[dict] = []
        self.seen: list[dict] = []

    def validate(self, v: dict) -> str:
        self.seen.append(dict(v))
        lo, hi = v["limits"]
        if lo > hi:
            return f"limits: lower {lo:g} above upper {hi:g}"
        if v["speed"] * v["count"] > 5.0:
            return "speed x count above 5"
        return ""

    def apply(self, changed: dict) -> None:
        self.calls.append(changed)


def watched_node(make_node) -> tuple:
    node = make_node()
    declare_parameters(node, PARAMS)
    accept_integers_for_doubles(node)
    spy = Applied()
    watch_parameters(node, ["speed", "count", "limits"], spy.validate, spy.apply)
    return node, spy


def test_watch_applies_valid_changes(make_node) -> None:
    node, spy = watched_node(make_node)
    assert node.set_parameters([Parameter("speed", value=1.0)])[0].successful
    assert spy.calls == [{"speed": 1.0}]
    # validate saw the proposal merged with the current values
    assert spy.seen[-1] == {"speed": 1.0, "count": 3, "limits": [0.0, 0.04]}
    assert node.set_parameters_atomically(
        [Parameter("count", value=2), Parameter("limits", value=[0.01, 0.02])]
    ).successful
    assert spy.calls[-1] == {"count": 2, "limits": [0.01, 0.02]}


def test_watch_refuses_with_reason_and_applies_nothing(make_node) -> None:
    node, spy = watched_node(make_node)
    result = node.set_parameters([Parameter("limits", value=[0.05, 0.01])])[0]
    assert not result.successful and result.reason == "limits: lower 0.05 above upper 0.01"
    # checked together with the current values: count 3 x speed 2 > 5
    result = node.set_parameters([Parameter("speed", value=2.0)])[0]
    assert not result.successful and "speed x count" in result.reason
    assert spy.calls == []
    assert node.get_parameter("speed").value == 0.25 and node.get_parameter("limits").value == [0.0, 0.04]


def test_watch_ignores_other_parameters(make_node) -> None:
    node, spy = watched_node(make_node)
    assert node.set_parameters([Parameter("scale", value=72)])[0].successful
    assert spy.calls == [] and spy.seen == []
    # a range failure is rclpy's: validate and apply are not reached
    assert not node.set_parameters([Parameter("speed", value=99.0)])[0].successful
    assert spy.calls == [] and spy.seen == []
