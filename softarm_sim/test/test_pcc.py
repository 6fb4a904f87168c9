"""PCC module kinematics (docs/DESIGN.md §4) against geometry worked out independently."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softarm_core.layout import ModuleGeometry
from softarm_sim.pcc import ACTUATOR_ANGLES, tip_pose, tip_position

pytestmark = pytest.mark.unit

G = ModuleGeometry(rest_length=0.25, actuator_radius=0.05, bias=0.01)
tendons = st.lists(st.floats(0.0, 0.04), min_size=3, max_size=3).map(np.array)


def rotate(q, v):
    """Rotate v by the unit quaternion q = (x, y, z, w)."""
    u, w = q[:3], q[3]
    return v + 2 * np.cross(u, np.cross(u, v) + w * v)


@pytest.mark.parametrize("c", [0.0, 0.01, 0.03])
def test_equal_shortening_keeps_the_arm_straight(c):
    p, q = tip_pose(np.full(3, c), G)
    np.testing.assert_allclose(p, [0, 0, G.rest_length - G.bias - c], atol=1e-15)
    np.testing.assert_allclose(q, [0, 0, 0, 1], atol=1e-15)


@pytest.mark.parametrize("i", [0, 1, 2])
def test_arm_bends_toward_the_shortened_actuator(i):
    x = np.zeros(3)
    x[i] = 0.02
    p = tip_position(x, G)
    direction = np.arctan2(p[1], p[0])
    assert abs(np.angle(np.exp(1j * (direction - ACTUATOR_ANGLES[i])))) < 1e-12
    assert np.hypot(p[0], p[1]) > 0.01


@given(tendons)
@settings(max_examples=200, deadline=None)
def test_cyclic_tendon_shift_rotates_the_tip_by_120_degrees(x):
    p = tip_position(x, G)
    p_shifted = tip_position(np.roll(x, 1), G)  # actuator i's shortening moves to actuator i+1
    c, s = np.cos(2 * np.pi / 3), np.sin(2 * np.pi / 3)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    np.testing.assert_allclose(p_shifted, rz @ p, atol=1e-12)


@given(tendons)
@settings(max_examples=200, deadline=None)
def test_tip_lies_on_a_circular_arc_that_reproduces_the_actuator_lengths(x):
    """Recover κ and φ from the tip alone, then check li = s·(1 − κ·d·cos(βi − φ))."""
    p = tip_position(x, G)
    lengths = G.rest_length - G.bias - x
    s = lengths.mean()
    rho = np.hypot(p[0], p[1])
    # A circular arc of length s through the origin, tangent to z: chord c = |p|, bend θ with
    # tan(θ/2) = ρ/z, and κ = θ/s.
    theta = 2 * np.arctan2(rho, p[2])
    kappa = theta / s
    phi = np.arctan2(p[1], p[0])
    np.testing.assert_allclose(s * (1 - kappa * G.actuator_radius * np.cos(ACTUATOR_ANGLES - phi)), lengths, atol=1e-12)
    # and the chord has the arc's length: 2 sin(θ/2)/κ.
    if kappa > 1e-9:
        np.testing.assert_allclose(np.linalg.norm(p), 2 * np.sin(theta / 2) / kappa, rtol=1e-9)


def test_tip_is_continuous_through_zero_curvature():
    eps = np.geomspace(1e-12, 1e-2, 200)
    x = np.stack([eps, np.zeros_like(eps), np.zeros_like(eps)], axis=1)
    p, q = tip_pose(x, G)
    assert np.all(np.isfinite(p)) and np.all(np.isfinite(q))
    # Near κ = 0 the lateral tip offset is linear in the shortening: p_x ≈ s·x1/(3d)·… to first order.
    s = G.rest_length - G.bias - eps / 3
    np.testing.assert_allclose(
        p[:20, 0], s[:20] ** 2 * (2 / (3 * G.actuator_radius)) * (eps[:20] / s[:20]) / 2, rtol=1e-4
    )  # ci = (s − li)/s loses digits to cancellation at 1e-12
    # No jump where the implementation switches from the series to the closed form.
    assert np.all(np.abs(np.diff(p, axis=0)) <= np.abs(np.diff(eps))[:, None] * 2 + 1e-15)


@given(tendons)
@settings(max_examples=200, deadline=None)
def test_orientation_maps_z_onto_the_arc_tangent(x):
    p, q = tip_pose(x, G)
    assert abs(np.linalg.norm(q) - 1) < 1e-12
    lengths = G.rest_length - G.bias - x
    s = lengths.mean()
    # The tangent of the arc at its tip, by finite differences of the arc p(σ) at σ = s: points on the
    # arc with the same curvature are obtained by scaling its bend angle with σ/s.
    theta = 2 * np.arctan2(np.hypot(p[0], p[1]), p[2])
    phi = np.arctan2(p[1], p[0])

    def arc(sig):
        th = theta * sig / s
        if theta < 1e-12:
            return np.array([0, 0, sig])
        r = s / theta
        lateral = r * 2 * np.sin(th / 2) ** 2  # = r(1 − cos θ) without cancellation at small θ
        return np.array([np.cos(phi) * lateral, np.sin(phi) * lateral, r * np.sin(th)])

    h = 1e-6
    tangent = (arc(s + h) - arc(s - h)) / (2 * h)
    np.testing.assert_allclose(arc(s), p, atol=1e-9)  # θ recovered from p loses digits near 0
    np.testing.assert_allclose(rotate(q, np.array([0.0, 0.0, 1.0])), tangent / np.linalg.norm(tangent), atol=1e-7)


def test_vectorised_over_batches():
    x = np.random.default_rng(0).uniform(0, 0.04, (4, 7, 3))
    p, q = tip_pose(x, G)
    assert p.shape == (4, 7, 3) and q.shape == (4, 7, 4)
    np.testing.assert_allclose(p[2, 3], tip_position(x[2, 3], G))


@pytest.mark.parametrize("kwargs", [{"rest_length": -1}, {"actuator_radius": 0}, {"bias": np.nan}, {"bias": 0.3}])
def test_bad_geometry_is_refused(kwargs):
    with pytest.raises(ValueError):
        ModuleGeometry(**kwargs)


# --- the simulator's single-trial fast path, pinned to the batched reference ---------------


def _reference_tip(x, layout):
    """The PCC chain written out with the public per-module functions (no cached constants)."""
    from softarm_sim.pcc import module_tip

    t = layout.tendons_per_module
    position, rotation = np.zeros(x.shape[:-1] + (3,)), np.broadcast_to(np.eye(3), x.shape[:-1] + (3, 3))
    for m, geometry in enumerate(layout.modules):
        p, r, _ = module_tip(x[..., t * m : t * (m + 1)], geometry, layout.actuator_angles)
        position = position + (rotation @ p[..., None])[..., 0]
        rotation = rotation @ r
    return position


@pytest.mark.parametrize("modules", [1, 2])
def test_cached_kinematics_match_the_module_chain(modules):
    from softarm_core.layout import ArmLayout

    layout = ArmLayout.uniform(modules)
    x = np.random.default_rng(modules).uniform(0, 0.04, (64, 3 * modules))
    x[0] = 0.01  # a straight arm takes the series branch
    np.testing.assert_allclose(tip_position(x, layout), _reference_tip(x, layout), atol=1e-14)
    batch = tip_position(x, layout)
    for i in range(8):
        np.testing.assert_allclose(tip_position(x[i], layout), batch[i], atol=1e-15)


@pytest.mark.parametrize("modules", [1, 2])
@pytest.mark.parametrize("fidelity", ["kinematic", "realistic"])
def test_exact_plant_single_trial_matches_the_batched_steady_state(modules, fidelity):
    from softarm_core.layout import ArmLayout
    from softarm_cpg.network import CPGConfig
    from softarm_sim.fidelity import PRESETS
    from softarm_sim.plant import ExactPlant
    from softarm_sim.steady import steady_features

    layout = ArmLayout.uniform(modules)
    rng = np.random.default_rng(4)  # the paper's box: A in [5, 20] mm, phases nominal ± 20°
    amplitudes = rng.uniform(0.005, 0.02, (50, layout.n_tendons))
    phases = layout.nominal_phases() + np.deg2rad(rng.uniform(-20.0, 20.0, (50, layout.n_tendons - 1)))
    actions = np.concatenate([amplitudes, phases], axis=1)
    actions[0, : 3 * modules] = 0.01  # equal amplitudes: the tip circles, bends stay non-zero
    plant = ExactPlant(CPGConfig(), layout, PRESETS[fidelity])
    batch = steady_features(actions, CPGConfig(), layout, PRESETS[fidelity], samples=ExactPlant.SAMPLES)
    np.testing.assert_allclose(plant.measure(actions), batch, rtol=0, atol=1e-12)
    single = np.stack([plant.measure_one(a) for a in actions])
    np.testing.assert_allclose(single, batch, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="NaN"):
        plant.measure_one(np.where(np.arange(actions.shape[1]) == 0, np.nan, actions[0]))
    with pytest.raises(ValueError, match=">= 0"):
        plant.measure_one(np.where(np.arange(actions.shape[1]) == 0, -0.01, actions[0]))
    with pytest.raises(ValueError):
        plant.measure_one(actions[0, :-1])


@pytest.mark.parametrize("modules", [1, 2])
@pytest.mark.parametrize("fidelity", ["kinematic", "realistic"])
def test_steady_tip_through_the_mix_equals_the_chain_of_its_tendon_signals(modules, fidelity):
    """SteadyState's tip skips the tendon signals (three terms through ArmKinematics.mix):
    the same tips as the PCC chain of steady_tendons, to rounding."""
    from softarm_core.layout import ArmLayout
    from softarm_cpg.network import CPGConfig
    from softarm_sim.fidelity import PRESETS
    from softarm_sim.steady import SteadyState

    layout = ArmLayout.uniform(modules)
    steady = SteadyState(CPGConfig(), layout, PRESETS[fidelity], samples=32)
    rng = np.random.default_rng(5)
    n = layout.n_tendons
    actions = np.concatenate([rng.uniform(0.005, 0.02, (40, n)), rng.uniform(-np.pi, np.pi, (40, n - 1))], axis=1)
    expected = _reference_tip(steady.tendons(actions), layout)
    np.testing.assert_allclose(steady.tip(actions), expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(steady.tip(actions[3]), expected[3], rtol=0, atol=1e-15)
