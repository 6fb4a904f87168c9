"""CPG (docs/DESIGN.md §3) against closed-form expectations."""

import numpy as np
import pytest

from softarm_cpg.network import CPGConfig, CPGNetwork, steady_outputs

pytestmark = pytest.mark.unit

DT = 0.01
ACTION = np.array([0.012, 0.008, 0.016, np.deg2rad(120.0), np.deg2rad(240.0)])


def wrap(a):
    return np.angle(np.exp(1j * np.asarray(a)))


def run(net, seconds):
    out = [net.step(DT) for _ in range(int(round(seconds / DT)))]
    return np.array([o[0] for o in out]), np.array([o[1] for o in out])


def test_phases_lock_to_commanded_biases_from_random_start():
    net = CPGNetwork(CPGConfig())
    net.set_action(ACTION)
    net.theta = np.random.default_rng(3).uniform(0, 2 * np.pi, 3)
    run(net, 5.0)
    assert abs(wrap(net.theta[1] - net.theta[0] - ACTION[3])) < 1e-6
    assert abs(wrap(net.theta[2] - net.theta[0] - ACTION[4])) < 1e-6


def test_locked_phase_advances_at_the_cpg_frequency():
    cfg = CPGConfig(frequency_hz=0.7)
    net = CPGNetwork(cfg, ACTION)
    run(net, 2.0)
    before = net.theta[0]
    run(net, 1.0)
    assert abs(wrap(net.theta[0] - before - 2 * np.pi * 0.7)) < 1e-9


def test_amplitude_follows_the_critically_damped_step_response():
    cfg = CPGConfig(alpha=20.0)
    net = CPGNetwork(cfg)
    net.set_action(ACTION)
    t = DT * np.arange(1, 201)
    r = np.array([(net.step(DT), net.r.copy())[1] for _ in t])
    # d²r/dt² = α(α/4 (R − r) − dr/dt) from rest: r(t) = R(1 − (1 + αt/2) e^{−αt/2}).
    expected = ACTION[:3] * (1 - (1 + 10.0 * t[:, None]) * np.exp(-10.0 * t[:, None]))
    np.testing.assert_allclose(r, expected, atol=1e-7)
    # Settling time: within 1 % of the commanded amplitude after 0.66 s.
    assert np.all(np.abs(r[66] - ACTION[:3]) < 0.01 * ACTION[:3])


def test_steady_output_matches_the_streaming_network_at_lock():
    cfg = CPGConfig()
    net = CPGNetwork(cfg, ACTION)
    run(net, 3.0)
    x, _ = net.step(DT)
    # steady_outputs is referenced to θ1 = 0 at t = 0: evaluate it at t = θ1/ω.
    t1 = np.array([net.theta[0] / cfg.omega])
    np.testing.assert_allclose(x, steady_outputs(ACTION, t1, cfg)[0], atol=1e-9)
    assert np.all(x >= 0) and np.all(x <= 2 * ACTION[:3] + 1e-12)


def test_parameter_change_is_continuous_and_velocity_is_consistent():
    net = CPGNetwork(CPGConfig(), ACTION)
    x1, v1 = run(net, 2.0)
    net.set_action([0.02, 0.005, 0.01, np.deg2rad(100.0), np.deg2rad(260.0)])
    x2, v2 = run(net, 2.0)
    x, v = np.vstack([x1, x2]), np.vstack([v1, v2])
    steps = np.abs(np.diff(x, axis=0))
    # No jump: each step moves by about |dx/dt|·dt, including the step after the change.
    bound = DT * np.maximum(np.abs(v[:-1]), np.abs(v[1:])) * 1.5 + 1e-6
    assert np.all(steps <= bound)


def test_reported_velocity_is_the_derivative_of_the_output():
    net = CPGNetwork(CPGConfig())
    net.set_action(ACTION)  # from rest: amplitude transient, then a phase change
    h = 1e-3
    out = [net.step(h) for _ in range(1500)]
    net.set_action([0.02, 0.005, 0.01, np.deg2rad(100.0), np.deg2rad(260.0)])
    out += [net.step(h) for _ in range(1500)]
    x, v = np.array([o[0] for o in out]), np.array([o[1] for o in out])
    central = (x[2:] - x[:-2]) / (2 * h)
    # dx/dt itself may step when the biases change (θ̇ responds at once); skip the two central
    # differences that straddle the change.
    keep = np.ones(len(central), bool)
    keep[1497:1499] = False
    np.testing.assert_allclose(central[keep], v[1:-1][keep], atol=5e-5)


def test_phase_state_stays_wrapped_over_long_runs():
    net = CPGNetwork(CPGConfig(frequency_hz=5.0), ACTION)
    run(net, 60.0)  # 300 cycles: unwrapped phases would be ~1900 rad
    assert np.all((net.theta >= 0) & (net.theta < 2 * np.pi))
    assert abs(wrap(net.theta[1] - net.theta[0] - ACTION[3])) < 1e-6


@pytest.mark.parametrize(
    "bad",
    [
        [np.nan, 0.01, 0.01, 2.0, 4.0],
        [0.01, np.inf, 0.01, 2.0, 4.0],
        [-0.01, 0.01, 0.01, 2.0, 4.0],
        [0.01, 0.01],
    ],
)
def test_bad_actions_are_refused(bad):
    net = CPGNetwork(CPGConfig(), ACTION)
    with pytest.raises(ValueError):
        net.set_action(bad)
    np.testing.assert_allclose(net.action, ACTION)  # unchanged


@pytest.mark.parametrize("kwargs", [{"frequency_hz": 0.0}, {"alpha": -1.0}, {"coupling": np.nan}])
def test_bad_configuration_is_refused(kwargs):
    with pytest.raises(ValueError, match="must be a finite positive"):
        CPGConfig(**kwargs)
