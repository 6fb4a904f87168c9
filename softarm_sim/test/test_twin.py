"""The MuJoCo physics twin (softarm_sim/twin.py): bends the right way, straight at rest, refuses
bad parameters, and works as a streaming plant."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("mujoco")  # the twin needs the mujoco wheel (requirements.txt)

from softarm_core.layout import ArmLayout  # noqa: E402 (after the skip)
from softarm_cpg.network import CPGConfig  # noqa: E402
from softarm_estimator.lockin import LockInEstimator  # noqa: E402
from softarm_sim.pcc import tip_position  # noqa: E402
from softarm_sim.twin import Twin, TwinArm, TwinPlant  # noqa: E402
from softarm_sim.twin_mjcf import build_mjcf  # noqa: E402
from softarm_sim.twin_params import TwinParams, load_params  # noqa: E402

pytestmark = pytest.mark.unit

LAYOUT = ArmLayout()
L_REST = 0.25 - 0.01  # PCC's straight tip: L0 − b


@pytest.fixture(scope="module")
def twin() -> Twin:
    return Twin(LAYOUT, load_params())


def test_installed_defaults_match_the_dataclass():
    assert load_params() == TwinParams()


@pytest.mark.parametrize("i", [0, 1, 2])
def test_bends_toward_the_shortened_tendon(twin, i):
    x = np.zeros(3)
    x[i] = 0.015
    p = twin.quasi_static_tip(x, seconds=1.0)
    beta = LAYOUT.actuator_angles[i]
    toward = np.array([np.cos(beta), np.sin(beta)])
    assert p[:2] @ toward > 0.015  # well over toward tendon i (PCC: 23.6 mm)
    # and within a few per cent of PCC's bend (the stiffness is calibrated on this)
    np.testing.assert_allclose(p, tip_position(x, LAYOUT), atol=1.5e-3)
    assert twin.shortening()[i] == pytest.approx(0.015, abs=1.5e-3)  # joint_states: measured shortening


def test_tendon_one_bends_along_plus_x(twin):
    p = twin.quasi_static_tip(np.array([0.01, 0.0, 0.0]), seconds=1.0)
    assert p[0] > 0.01 and abs(p[1]) < 1e-6


@pytest.mark.parametrize("mounting", ["standing", "hanging"])
def test_straight_at_rest_within_its_gravity_sag(mounting):
    t = Twin(LAYOUT, dataclasses.replace(TwinParams(), mounting=mounting))
    t.reset()
    t.step_seconds(0.5)
    p, q = t.tip_pose()
    assert np.hypot(p[0], p[1]) < 1e-6  # symmetric: gravity along the axis does not bend it
    assert abs(p[2] - L_REST) < 2e-3  # axial sag (and the servos' finite stiffness) bounded
    np.testing.assert_allclose(np.abs(q), [0, 0, 0, 1], atol=1e-6)
    assert np.all(t.tendon_forces() < 0)  # every tendon pre-tensioned (pulling), none slack


def test_weightless_arm_is_straight_at_pcc_rest():
    t = Twin(LAYOUT, dataclasses.replace(TwinParams(), gravity_m_s2=0.0))
    p, _ = t.tip_pose()
    np.testing.assert_allclose(p, [0, 0, L_REST], atol=1e-3)


def test_tendons_only_pull(twin):
    twin.quasi_static_tip(np.array([0.03, 0.0, 0.0]), seconds=0.5)
    assert np.all(twin.tendon_forces() <= 0.0)
    lo, hi = twin.model.actuator_forcerange[0]
    assert hi == 0.0 and lo < 0.0


def test_model_structure():
    layout = ArmLayout.uniform(2)
    t = Twin(layout, dataclasses.replace(TwinParams(), segments=10))
    assert t.model.ntendon == 6 and t.model.nu == 6
    assert t.model.njnt == 2 * 10 * 4  # per segment: bend x, bend y, twist, axial slide
    p, _ = t.tip_pose()
    assert p[2] == pytest.approx(2 * L_REST, abs=4e-3)
    # module 2's tendons start on module 1's tip disc, not at the base
    path = build_mjcf(layout, TwinParams()).split('<spatial name="tendon_4"')[1].split("</spatial>")[0]
    sites = [part.split('"')[0] for part in path.split('site="')[1:]]
    assert sites == [f"m2_d{k}_t1" for k in range(13)]  # m2_d0: the sites on module 1's tip disc


@pytest.mark.parametrize(
    "name,value",
    [
        ("segments", 5),
        ("segments", 2.5),
        ("tendon_stiffness_n_per_m", -1.0),
        ("timestep_s", 0.1),
        ("gravity_m_s2", float("nan")),
        ("mounting", "sideways"),
        ("tendon_max_force_n", "lots"),
    ],
)
def test_bad_parameters_refused_naming_them(name, value):
    with pytest.raises(ValueError, match=name):
        dataclasses.replace(TwinParams(), **{name: value})


def test_bad_files_refused(tmp_path):
    good = dataclasses.asdict(TwinParams())
    import yaml

    missing = dict(good)
    del missing["axial_stiffness_n_per_m"]
    (tmp_path / "missing.yaml").write_text(yaml.safe_dump(missing))
    with pytest.raises(ValueError, match="missing twin parameter.*axial_stiffness_n_per_m"):
        load_params(tmp_path / "missing.yaml")
    (tmp_path / "unknown.yaml").write_text(yaml.safe_dump({**good, "stiffnes": 1.0}))
    with pytest.raises(ValueError, match="unknown twin parameter.*stiffnes"):
        load_params(tmp_path / "unknown.yaml")
    (tmp_path / "range.yaml").write_text(yaml.safe_dump({**good, "tendon_damping_ns_per_m": -3.0}))
    with pytest.raises(ValueError, match="tendon_damping_ns_per_m"):
        load_params(tmp_path / "range.yaml")
    with pytest.raises(ValueError, match="cannot read"):
        load_params(tmp_path / "nothing.yaml")
    before = sorted(p.name for p in tmp_path.iterdir())
    assert before == ["missing.yaml", "range.yaml", "unknown.yaml"]  # nothing written


def test_arm_streams_samples_at_the_tracker_rate():
    arm = TwinArm(LAYOUT, rng=np.random.default_rng(0))
    samples = []
    for k in range(101):  # 1 s at 100 Hz
        samples += arm.advance(0.01 * k, np.array([0.01, 0.0, 0.0]))
    stamps = np.array([s.stamp for s in samples])
    assert 75 <= len(samples) <= 80  # 80 Hz, released 20 ms late
    assert np.all(np.diff(stamps) > 0)
    assert samples[-1].position[0] > 0.01
    np.testing.assert_allclose(arm.tendons[0], 0.01, atol=1e-3)
    with pytest.raises(ValueError, match="backwards"):
        arm.advance(0.5, np.zeros(3))


def test_plant_returns_finite_features_for_one_action():
    plant = TwinPlant(CPGConfig(), LAYOUT, LockInEstimator, np.random.default_rng(0))
    action = np.array([0.012, 0.015, 0.01, np.radians(120), np.radians(240)])
    features = plant.measure_one(action)
    assert features.shape == (5,) and np.all(np.isfinite(features))
    assert 0.01 < features[0] < 0.05 and 0.01 < features[1] < 0.05  # centimetre circles, like PCC
