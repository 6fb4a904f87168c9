"""The CPG's command ahead (softarm_cpg.lookahead): the same command as the node's own network,
published once per half horizon, and a cut that restarts at the change."""

import copy

import numpy as np
import pytest

from softarm_cpg.lookahead import Lookahead
from softarm_cpg.network import CPGConfig, CPGNetwork

pytestmark = pytest.mark.unit

PERIOD = 10_000_000  # ns
HORIZON = 100_000_000
T0 = 5_000_000_000
ACTION = np.array([0.012, 0.008, 0.016, np.deg2rad(120.0), np.deg2rad(240.0)])


def network() -> CPGNetwork:
    net = CPGNetwork(CPGConfig(), ACTION)
    for _ in range(30):  # mid-transient: the amplitudes still rising
        net.step(PERIOD * 1e-9)
    return net


def straight(net: CPGNetwork, steps: int) -> np.ndarray:
    """Positions of a copy integrated step by step (what cpg_node's ticks give)."""
    net = copy.deepcopy(net)
    return np.array([net.outputs()[0]] + [net.step(PERIOD * 1e-9)[0] for _ in range(steps)])


def test_restart_is_the_network_integrated_ahead_and_leaves_it_alone() -> None:
    net = network()
    before = net.outputs()[0].copy()
    pts = Lookahead(PERIOD, HORIZON).restart(net, T0)
    assert pts.stamps_ns.tolist() == [T0 + k * PERIOD for k in range(11)]
    np.testing.assert_allclose(pts.positions, straight(net, 10), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(net.outputs()[0], before)


def test_extend_refills_once_half_the_horizon_is_used() -> None:
    net = network()
    ahead = Lookahead(PERIOD, HORIZON)
    first = ahead.restart(net, T0)
    assert ahead.extend(T0 + 4 * PERIOD) is None  # 60 ms of 100 still ahead
    assert ahead.extend(T0 + 4 * PERIOD + 1) is None
    more = ahead.extend(T0 + 6 * PERIOD)  # 40 ms ahead: refill up to now + horizon
    assert more is not None
    assert more.stamps_ns.tolist() == [T0 + k * PERIOD for k in range(11, 17)]
    assert ahead.end_ns == T0 + 16 * PERIOD
    both = np.vstack([first.positions, more.positions])
    np.testing.assert_allclose(both, straight(net, 16), rtol=0, atol=1e-15)


def test_a_cut_starts_at_the_change_and_follows_the_new_action() -> None:
    net = network()
    ahead = Lookahead(PERIOD, HORIZON)
    old = ahead.restart(net, T0)
    net.step(PERIOD * 1e-9)
    net.step(PERIOD * 1e-9)
    net.set_action(np.array([0.02, 0.02, 0.02, 0.0, 0.0]))
    cut = ahead.restart(net, T0 + 2 * PERIOD)
    assert cut.stamps_ns[0] == T0 + 2 * PERIOD < old.stamps_ns[-1]
    np.testing.assert_allclose(cut.positions[0], old.positions[2], rtol=0, atol=1e-15)  # no jump at the cut
    assert np.abs(cut.positions[-1] - old.positions[-1]).max() > 1e-4  # the new action acts
    np.testing.assert_allclose(cut.positions, straight(net, 10), rtol=0, atol=1e-15)


def test_extend_without_a_lead_or_behind_the_clock_is_refused() -> None:
    ahead = Lookahead(PERIOD, HORIZON)
    with pytest.raises(RuntimeError, match="restart it first"):
        ahead.extend(T0)
    ahead.restart(network(), T0)
    with pytest.raises(RuntimeError):
        ahead.extend(T0 + HORIZON + PERIOD)
    with pytest.raises(ValueError, match="positive"):
        Lookahead(PERIOD, 0)
