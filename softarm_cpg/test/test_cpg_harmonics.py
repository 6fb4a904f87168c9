"""The K-harmonic CPG (docs/DESIGN.md §3): K = 1 is the paper's CPG exactly, harmonics lock to
k·θi + χk,i, and every command stays inside [0, 2·Σ_k Ak,i]."""

import numpy as np
import pytest

from softarm_core.cpg_action import ActionLayout, harmonic_box_high
from softarm_cpg.network import CPGConfig, CPGNetwork, harmonic_steady_outputs, steady_outputs

pytestmark = pytest.mark.unit

DT = 0.01
BASE = np.array([0.012, 0.008, 0.016, np.deg2rad(120.0), np.deg2rad(240.0)])
HARMONIC = np.array([0.004, 0.0, 0.006, 0.5, -1.0, 2.0])  # A1h2..A3h2, chi1h2..chi3h2
ACTION_2 = np.concatenate([BASE, HARMONIC])


def run(net, seconds):
    return np.array([net.step(DT)[0] for _ in range(int(round(seconds / DT)))])


def test_one_harmonic_is_the_papers_cpg_bit_for_bit():
    a, b = CPGNetwork(CPGConfig(), BASE), CPGNetwork(CPGConfig(), BASE, harmonics=1)
    b.set_action(BASE * 1.1)
    a.set_action(BASE * 1.1)
    assert np.array_equal(run(a, 1.0), run(b, 1.0))
    t = np.linspace(0.0, 1.0, 17)
    assert np.array_equal(
        steady_outputs(BASE, t, CPGConfig()), harmonic_steady_outputs(BASE, t, CPGConfig(), ActionLayout(3))
    )


def test_layout_names_sizes_and_extension():
    layout = ActionLayout(3, 2)
    assert layout.size == 11 and layout.label.startswith("A1,A2,A3,phi21,phi31,A1h2,A2h2,A3h2,chi1h2")
    assert list(np.flatnonzero(layout.amplitude_mask)) == [0, 1, 2, 5, 6, 7]
    assert np.array_equal(layout.extend(BASE, 1), np.concatenate([BASE, np.zeros(6)]))
    assert np.allclose(layout.peak_command(ACTION_2), 2 * (BASE[:3] + HARMONIC[:3]))
    with pytest.raises(ValueError, match="11 components"):
        layout.check(BASE)
    with pytest.raises(ValueError, match=">= 0"):
        layout.check(np.concatenate([BASE, -HARMONIC]))
    with pytest.raises(ValueError, match="cannot fit"):
        ActionLayout(3, 1).extend(ACTION_2, 2)
    assert harmonic_box_high(0.02, 2, 0.06) == pytest.approx(0.01)


def test_streaming_harmonics_lock_and_match_the_steady_outputs():
    cfg = CPGConfig()
    layout = ActionLayout(3, 2)
    net = CPGNetwork(cfg, ACTION_2, harmonics=2)
    run(net, 4.0)
    x, _ = net.step(DT)
    t = np.array([net.theta[0] / cfg.omega])  # steady_outputs has θ1 = 0 at t = 0
    assert np.allclose(x, harmonic_steady_outputs(ACTION_2, t, cfg, layout)[0], atol=1e-7)
    assert np.allclose(net.action, ACTION_2)


def test_a_new_action_moves_the_command_smoothly_and_within_the_bounds():
    cfg = CPGConfig()
    net = CPGNetwork(cfg, ACTION_2, harmonics=2)
    run(net, 2.0)
    other = ACTION_2.copy()
    other[8:] += 2.5  # every harmonic phase turned: no jump, only the locking dynamics
    other[5:8] = 0.009
    net.set_action(other)
    x = run(net, 3.0)
    assert np.max(np.abs(np.diff(x, axis=0))) < 0.01  # per 10 ms step: no jump
    assert x.min() >= 0.0 and np.all(x.max(axis=0) <= 2 * (other[:3] + other[5:8]) + 1e-9)
    t = np.array([net.theta[0] / cfg.omega])
    assert np.allclose(x[-1], harmonic_steady_outputs(other, t, cfg, ActionLayout(3, 2))[0], atol=1e-5)


def test_steady_outputs_stay_inside_zero_and_the_peak_for_random_actions():
    layout = ActionLayout(6, 3)
    rng = np.random.default_rng(4)
    actions = rng.uniform(0.0, 0.01, (50, layout.size))
    actions[:, ~layout.amplitude_mask] = rng.uniform(-np.pi, np.pi, (50, int((~layout.amplitude_mask).sum())))
    x = harmonic_steady_outputs(actions, np.linspace(0.0, 1.0, 200), CPGConfig(), layout)
    assert x.min() >= 0.0
    assert np.all(x.max(axis=-2) <= layout.peak_command(actions) + 1e-12)
