"""The phase rule every way into the arm shares (softarm_core.phases)."""

import math

import pytest

from softarm_core.phases import MAX_PHASE_DEG, MAX_PHASE_RAD, phase_refusal


def test_one_turn_either_way_is_accepted() -> None:
    assert phase_refusal([("a", 0.0), ("b", 6.0), ("c", -6.0)]) == ""
    assert phase_refusal([("a", MAX_PHASE_RAD), ("b", -MAX_PHASE_RAD)]) == ""
    assert phase_refusal([]) == ""


@pytest.mark.parametrize("value", [7.0, -7.0, 1e300, math.inf, math.nan, 360.0])
def test_beyond_a_turn_or_not_a_number_is_refused_with_the_name(value: float) -> None:
    reason = phase_refusal([("ok", 1.0), ("psi2", value)])
    assert reason.startswith("psi2=") and "2π" in reason and "ok" not in reason


def test_the_degree_bound_is_the_same_turn() -> None:
    assert math.radians(MAX_PHASE_DEG) == pytest.approx(MAX_PHASE_RAD, abs=0.0)
