"""softarm-identify: the excitation, the fit on a simulated mismatched arm, the
overlay and softarm-experiment's use of it, bags, and the bad inputs that must write nothing."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from softarm_core.layout import ArmLayout, ModuleGeometry
from softarm_cpg.network import CPGConfig
from softarm_ros.bag import BagWriter
from softarm_ros.stamps import NS_PER_S, seconds_to_nanoseconds
from softarm_sim import identify_cli
from softarm_sim.arm import SimulatedArm
from softarm_sim.calibration import ArmCalibration, SimModel, load_sim_model
from softarm_sim.fidelity import REALISTIC, Fidelity
from softarm_sim.identify import identify
from softarm_sim.identify_excitation import ExcitationDesign, excitation
from softarm_sim.identify_model import gauge
from softarm_sim.identify_recording import IdentifyError, Recording
from softarm_sim.identify_report import overlay_text, write_overlay
from softarm_sim.plant import CalibratedExactPlant

pytestmark = pytest.mark.unit

DELAY_S = 0.1  # sim_node's command_delay_s
# The hidden arm: bench_transfer's mismatch (L0 +10 %, d -10 %, b = 0.015 m, a weak actuator) plus
# offsets, a 50 ms lag and a tracker frame turned and shifted.
TRUTH = SimModel(
    ArmLayout((ModuleGeometry(0.275, 0.045, 0.015),)),
    ArmCalibration((1.0, 0.9, 1.05), (0.001, -0.0005, 0.0), (0.05, -0.02, 0.3), (5.0, -3.0, 30.0)),
    0.05,
)
DEFAULT_S = ExcitationDesign().duration_s  # the hidden arm is identified from the default excitation


def simulate(
    truth: SimModel,
    duration_s: float,
    seed: int = 1,
    orientation: bool = True,
    still: bool = False,
    tracker: Fidelity = REALISTIC,
) -> Recording:
    """The excitation through the streaming SimulatedArm (realistic tracker: 80 Hz, 20 ms latency,
    0.3 mm noise, 0.5 mm drifting bias, quantisation) with the arm following DELAY_S behind."""
    fidelity = truth.fidelity(tracker)
    arm = SimulatedArm(truth.layout, fidelity, np.random.default_rng(seed), truth.calibration)
    t, x, v = excitation(truth.layout.n_tendons, ExcitationDesign(duration_s=duration_s))
    stamps, positions, quats = [], [], []
    for k in range(len(t)):
        for s in arm.advance(t[k] + DELAY_S, np.zeros_like(x[k]) if still else x[k]):
            stamps.append(s.stamp)
            positions.append(s.position)
            quats.append(s.orientation)
    return Recording(
        t + 1000.0,
        x,
        np.array(stamps) + 1000.0,
        np.array(positions),
        v,
        "simulation",
        np.array(quats) if orientation else None,
    )


@pytest.fixture(scope="module")
def fitted():
    return identify(simulate(TRUTH, DEFAULT_S))


def test_excitation_lines_are_distinct_per_tendon_and_cover_the_range() -> None:
    design = ExcitationDesign(duration_s=20.0)
    t, x, v = excitation(3, design)
    assert t[-1] == pytest.approx(20.0) and x.shape == (len(t), 3)
    assert x[0].tolist() == [0.0, 0.0, 0.0]  # fades in from the straight arm
    steady = x[t >= design.fade_s]
    assert steady.min() >= design.low_m - 1e-12 and steady.max() <= design.high_m + 1e-12
    assert np.all(np.ptp(steady, axis=0) > 0.9 * (design.high_m - design.low_m))
    # Without the fade the signal is periodic over the record: each line is one DFT bin.
    _, periodic, _ = excitation(3, replace(design, fade_s=0.0))
    spectra = np.abs(np.fft.rfft(periodic[:-1] - periodic[:-1].mean(0), axis=0))
    lines = [set(np.flatnonzero(s > 0.2 * s.max())) for s in spectra.T]
    assert all(lines) and not (lines[0] & lines[1] or lines[0] & lines[2] or lines[1] & lines[2])
    np.testing.assert_allclose(np.gradient(x, t, axis=0)[5:-5], v[5:-5], rtol=0.01, atol=1e-3)  # velocities
    with pytest.raises(ValueError, match="duration"):
        ExcitationDesign(duration_s=61.0)


def test_recovers_the_hidden_arm(fitted) -> None:
    p = fitted.parameters
    arcs, offsets = gauge(TRUTH)
    # Geometry within 2 % (L0 - b - mean offset: what the poses determine; see identify.py).
    assert p.rest_arc[0] == pytest.approx(arcs[0], rel=0.02)
    assert p.radius[0] == pytest.approx(0.045, rel=0.02)
    np.testing.assert_allclose(p.gains, TRUTH.calibration.gains, rtol=0.02)
    # The tracker's drifting bias (0.5 mm, 30 s) looks like a slowly tilting, pre-bent arm: it, not
    # the white noise, sets the errors of the offsets and the tilt (the fit's s.e. assumes white noise).
    np.testing.assert_allclose(p.offsets, offsets, atol=2e-3)  # m, 5 % of the working range
    assert p.lag_s == pytest.approx(0.05, abs=0.005)
    # command delay - half a step (the arm holds each command over the step before it) + latency
    assert p.delay_s == pytest.approx(DELAY_S - 0.005 + REALISTIC.latency_s, abs=0.005)
    np.testing.assert_allclose(fitted.tracker_rpy_deg, TRUTH.calibration.tracker_rpy_deg, atol=1.5)
    np.testing.assert_allclose(p.translation, TRUTH.calibration.tracker_translation, atol=2e-3)
    assert fitted.rms_m < 1.5e-3 and fitted.duration_s == pytest.approx(DEFAULT_S, abs=0.1)


def test_positions_only_identify_without_drift() -> None:
    # Positions alone see L0 - b only through the arc's second-order shape, so a drifting tracker
    # bias moves it by several %; with white noise only they also recover the arm.
    tracker = replace(REALISTIC, bias_std_m=0.0)
    result = identify(simulate(TRUTH, DEFAULT_S, seed=2, orientation=False, tracker=tracker))
    arcs, _ = gauge(TRUTH)
    assert result.parameters.rest_arc[0] == pytest.approx(arcs[0], rel=0.03)
    assert result.parameters.radius[0] == pytest.approx(0.045, rel=0.03)
    np.testing.assert_allclose(result.parameters.gains, TRUTH.calibration.gains, rtol=0.03)


def test_overlay_trains_the_identified_model(fitted, tmp_path: Path) -> None:
    path = write_overlay(fitted, tmp_path / "identified.yaml")
    assert path.read_text() == overlay_text(fitted) and "/**:" in path.read_text()
    model = load_sim_model(path)
    np.testing.assert_allclose(model.calibration.gains, fitted.model.calibration.gains, rtol=1e-8)
    assert model.actuator_lag_s == pytest.approx(fitted.parameters.lag_s, rel=1e-6)
    # The written arm predicts the hidden arm's steady features (b assumed, yet the same poses).
    cpg = CPGConfig()
    actions = np.array([[0.01, 0.015, 0.012, 2.1, 4.2], [0.018, 0.006, 0.01, 1.9, 4.3]])
    want = CalibratedExactPlant(cpg, TRUTH).measure(actions)
    got = CalibratedExactPlant(cpg, model).measure(actions)
    np.testing.assert_allclose(got[:, :3], want[:, :3], rtol=0.03, atol=3e-4)
    np.testing.assert_allclose(got[:, 3:], want[:, 3:], atol=0.03)


def test_bad_input_is_refused_and_nothing_is_written(tmp_path: Path) -> None:
    with pytest.raises(IdentifyError, match="does not move"):
        identify(_still())
    rec = simulate(TRUTH, 10.0)
    flat = Recording(rec.command_t, np.full_like(rec.command_x, 0.01), rec.pose_t, rec.pose_p)
    with pytest.raises(IdentifyError, match="nothing was excited"):
        identify(flat)
    with pytest.raises(IdentifyError, match="no tracker/pose"):
        identify(Recording(rec.command_t, rec.command_x, [], np.zeros((0, 3))))
    with pytest.raises(IdentifyError, match="bias"):
        identify(rec, bias=1.5)
    with pytest.raises(ValueError, match="tendon_gains must lie"):
        ArmCalibration((0.0, 1.0, 1.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"'tendon_offsets' needs 6 values .*2 modules"):
        SimModel.from_parameters({"modules": 2, "tendon_offsets": [0.0, 0.0, 0.0]})
    assert not list(tmp_path.iterdir())


def _still() -> Recording:
    """The excitation was commanded, but the arm never moved (motors off): a resting tip."""
    rec = simulate(TRUTH, 10.0, still=True)
    t, x, v = excitation(3, ExcitationDesign(duration_s=10.0))
    return Recording(t + 1000.0, x, rec.pose_t, rec.pose_p, v, "still arm", rec.pose_q)


# ------------------------------------------------------------------ bags


def write_bag(path: Path, rec: Recording | None, poses: bool = True) -> Path:
    with BagWriter(path) as w:
        T = w.store.types

        def stamp(s: float):
            ns = seconds_to_nanoseconds(s)
            return T["builtin_interfaces/msg/Time"](sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)

        cmd = w.add_topic("/softarm/cpg/command", "sensor_msgs/msg/JointState")
        pose = w.add_topic("/softarm/tracker/pose", "geometry_msgs/msg/PoseStamped") if poses else None
        events = [(t, "c", k) for k, t in enumerate(rec.command_t)]
        if poses:
            events += [(t, "p", k) for k, t in enumerate(rec.pose_t)]
        for t, kind, k in sorted(events):
            if kind == "c":
                msg = T["sensor_msgs/msg/JointState"](
                    header=T["std_msgs/msg/Header"](stamp=stamp(t), frame_id=""),
                    name=["tendon_2", "tendon_1", "tendon_3"],  # any order: the reader sorts by name
                    position=rec.command_x[k][[1, 0, 2]],
                    velocity=rec.command_v[k][[1, 0, 2]],
                    effort=np.zeros(0),
                )
                w.write_message(cmd, seconds_to_nanoseconds(t), msg)
            else:
                p, q = rec.pose_p[k], rec.pose_q[k]
                msg = T["geometry_msgs/msg/PoseStamped"](
                    header=T["std_msgs/msg/Header"](stamp=stamp(t), frame_id="softarm_base"),
                    pose=T["geometry_msgs/msg/Pose"](
                        position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                        orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                    ),
                )
                w.write_message(pose, seconds_to_nanoseconds(t), msg)
    return path


def test_identify_from_a_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = write_bag(tmp_path / "excitation", simulate(TRUTH, DEFAULT_S, seed=3))
    out = tmp_path / "identified.yaml"
    assert identify_cli.main(["bag", str(bag), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "gain tendon_2" in printed and f"wrote {out}" in printed
    model = load_sim_model(out)
    assert model.layout.modules[0].actuator_radius == pytest.approx(0.045, rel=0.02)
    np.testing.assert_allclose(model.calibration.gains, TRUTH.calibration.gains, rtol=0.02)


def test_bad_bags_write_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "identified.yaml"
    no_poses = write_bag(tmp_path / "no_poses", simulate(TRUTH, 6.0), poses=False)
    assert identify_cli.main(["bag", str(no_poses), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "has no /softarm/tracker/pose messages" in err and "nothing written" in err
    still = write_bag(tmp_path / "still", _still())
    assert identify_cli.main(["bag", str(still), "--out", str(out)]) == 1
    assert "the arm does not move" in capsys.readouterr().err
    assert identify_cli.main(["bag", str(tmp_path / "missing"), "--out", str(out)]) == 1
    assert "no bag at" in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.glob(".identified.yaml.*"))


def _flipped(bag: Path) -> Path:
    """The bag with one byte flipped in the middle of its .mcap: the high byte of a joint name's
    CDR length, so the damage is one rosbags cannot decode (a flipped float would just read back)."""
    mcap = next(bag.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    k = data.index(b"tendon_2", len(data) // 2)
    data[k - 1] ^= 0xFF
    mcap.write_bytes(bytes(data))
    return bag


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str], match: str) -> None:
    """Exit 2 with one line on stderr that names the problem."""
    assert identify_cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err and "nothing written" in err, err


def test_bad_input_exits_2_with_one_line_before_any_fit(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = simulate(TRUTH, 6.0)
    bags = tmp_path / "bags"
    bags.mkdir()
    good = write_bag(bags / "good", rec)
    work = tmp_path / "work"
    work.mkdir()
    out = work / "identified.yaml"
    corrupt = _flipped(write_bag(bags / "corrupt", rec))
    _refused(["bag", str(corrupt), "--out", str(out)], capsys, f"{corrupt}: unreadable bag (SerdeError")
    nan = write_bag(bags / "nan", replace(rec, command_x=np.full_like(rec.command_x, np.nan)))
    _refused(["bag", str(nan), "--out", str(out)], capsys, "cpg/command messages are not finite")
    wide = write_bag(bags / "wide", replace(rec, command_x=rec.command_x + 1.0))
    _refused(["bag", str(wide), "--out", str(out)], capsys, "outside the tendon range")
    far = write_bag(bags / "far", replace(rec, pose_p=rec.pose_p * 1e300))
    _refused(["bag", str(far), "--out", str(out)], capsys, "tracker poses lie beyond 10 m")
    _refused(["bag", str(good), "--out", str(work)], capsys, "is a directory")
    missing = work / "no" / "such" / "identified.yaml"
    _refused(["bag", str(good), "--out", str(missing)], capsys, f"no directory {missing.parent}")
    _refused(["excitation", "--out", str(missing)], capsys, f"no directory {missing.parent}")
    assert not list(work.iterdir())


def test_the_fit_has_a_time_budget(monkeypatch: pytest.MonkeyPatch) -> None:
    import softarm_sim.identify as fit

    monkeypatch.setattr(fit, "FIT_BUDGET_S", -1.0)  # the budget already spent
    with pytest.raises(IdentifyError, match=r"did not converge within -1 s"):
        identify(simulate(TRUTH, 6.0))
