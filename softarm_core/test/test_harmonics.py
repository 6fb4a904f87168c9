"""K-harmonic features, the path they describe, the RMS distance of two paths and the trajectory
check (softarm_core.harmonics, softarm_core.trajectory, softarm_core.shapes)."""

import numpy as np
import pytest

from softarm_core.features import fourier_features, wrap_angle
from softarm_core.harmonics import (
    feature_count,
    feature_names,
    features_to_phasors,
    harmonic_features,
    harmonic_phasors,
    harmonics_of,
    path_of_features,
    path_phasors,
    path_rms_error,
    phase_mask,
    phasor_rms_error,
)
from softarm_core.shapes import SHAPES, shape_path
from softarm_core.trajectory import periodic_path_features


def _signal(n: int, periods: int = 1, shift: float = 0.0) -> np.ndarray:
    t = (np.arange(n * periods) / n + shift) * 2.0 * np.pi
    return np.stack(
        [
            0.1 + 0.02 * np.cos(t + 0.3) + 0.004 * np.cos(2 * t - 1.0) + 0.001 * np.cos(3 * t),
            -0.01 * np.sin(t) + 0.006 * np.cos(2 * t + 2.0),
            0.24 + 0.003 * np.cos(t + 2.5) + 0.002 * np.sin(2 * t),
        ],
        axis=1,
    )


def test_one_harmonic_is_the_papers_five_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    p = rng.normal(size=(4, 96, 3))
    for k in (1, 2, 3):
        assert np.array_equal(harmonic_features(p, 32, k)[..., :5], fourier_features(p, 32))
    assert harmonic_features(p, 32, 1).shape == (4, 5)


def test_features_of_a_known_signal_and_names() -> None:
    f = harmonic_features(_signal(64), 64, 2)
    assert f.shape == (11,) and feature_count(2) == 11 and harmonics_of(11) == 2
    assert len(feature_names(3)) == 17 and feature_names(2)[5] == "amplitude_x_2"
    assert np.allclose(f[:3], [0.02, 0.01, 0.003])
    assert np.allclose(f[5:8], [0.004, 0.006, 0.002])
    # phase of x's 2nd harmonic: −1.0 − 2·0.3
    assert np.isclose(f[8], wrap_angle(-1.0 - 0.6))
    assert list(np.flatnonzero(phase_mask(2))) == [3, 4, 8, 9, 10]


def test_features_do_not_change_with_a_time_shift() -> None:
    a = harmonic_features(_signal(64), 64, 3)
    b = harmonic_features(_signal(64, shift=0.37), 64, 3)
    d = a - b
    d[phase_mask(3)] = wrap_angle(d[phase_mask(3)])
    assert np.max(np.abs(d[:15])) < 1e-12  # harmonic 3 of y and z is zero: no phase to compare
    assert np.allclose(features_to_phasors(a), features_to_phasors(b), atol=1e-15)


def test_path_of_features_round_trips_and_the_rms_sees_no_shift() -> None:
    p = _signal(64)
    f = harmonic_features(p, 64, 3)
    back = path_of_features(f, 64)
    assert np.allclose(features_to_phasors(harmonic_features(back, 64, 3)), features_to_phasors(f), atol=1e-15)
    centred = p - p.mean(axis=0)
    assert path_rms_error(back, centred) < 1e-12  # the same path, shifted in time
    assert phasor_rms_error(features_to_phasors(f), harmonic_phasors(p, 64, 3)) < 1e-12


def test_rms_error_is_the_distance_in_metres() -> None:
    t = 2 * np.pi * np.arange(64) / 64
    a = np.stack([0.01 * np.cos(t), 0.01 * np.sin(t), 0 * t], axis=1)
    b = a.copy()
    b[:, 2] += 0.002 * np.cos(3 * t)  # a wiggle of RMS 0.002/√2
    assert np.isclose(path_rms_error(a, b), 0.002 / np.sqrt(2))
    # A different number of samples describes the same curve.
    t2 = 2 * np.pi * np.arange(40) / 40
    c = np.stack([0.01 * np.cos(t2 + 1.0), 0.01 * np.sin(t2 + 1.0), 0 * t2], axis=1)
    assert path_rms_error(a, c) < 1e-12
    assert np.allclose(path_phasors(a, 1), [[0.01, -0.01j, 0]])


def test_a_shapes_features_and_frequency_from_stamps() -> None:
    points, stamps = shape_path("figure-eight", 0.03, samples=50, frequency_hz=0.5)
    path = periodic_path_features(points, stamps, harmonics=2)
    assert np.isclose(path.frequency_hz, 0.5) and path.samples == 50 and not path.closed
    assert path.unmodelled_rms_m < 1e-12  # a figure-eight is two harmonics exactly
    assert np.isclose(path.features[0], 0.015) and path.features[1] < 1e-12
    # closed (the first point repeated at t0 + T), irregular stamps, one period: the same features
    rng = np.random.default_rng(1)
    t = np.sort(np.concatenate([[0.0, 2.0], rng.uniform(0.0, 2.0, 60)]))
    th = np.pi * t
    closed = np.stack([0.015 * np.sin(th), 0.0075 * np.sin(2 * th), 0 * th], axis=1)
    other = periodic_path_features(closed, t + 5.0, harmonics=2)
    assert other.closed and np.isclose(other.frequency_hz, 0.5)
    assert phasor_rms_error(other.phasors, path.phasors) < 1e-9


def test_more_harmonics_than_the_fit_are_reported_as_unmodelled() -> None:
    points, stamps = shape_path("lemniscate", 0.04, samples=128)
    one = periodic_path_features(points, stamps, harmonics=2)
    assert 1e-4 < one.unmodelled_rms_m < one.rms_m
    assert len(SHAPES) == 6


@pytest.mark.parametrize(
    "points, stamps, message",
    [
        (np.zeros((10, 2)), np.arange(10.0), "(N, 3)"),
        (np.zeros((10, 3)), np.arange(9.0), "one stamp per point"),
        (np.full((10, 3), np.nan), np.arange(10.0), "not finite"),
        (np.eye(3)[np.arange(10) % 3], np.r_[np.arange(9.0), np.nan], "stamp 9 is not finite"),
        (np.eye(3)[np.arange(10) % 3], np.r_[0.0, 2.0, np.arange(2.0, 10.0)], "must increase"),
        (np.zeros((10, 3)), np.arange(10.0), "does not move"),
    ],
)
def test_bad_samples_are_refused_with_the_reason(points, stamps, message) -> None:
    with pytest.raises(ValueError, match=None) as err:
        periodic_path_features(points, stamps)
    assert message in str(err.value)


def test_not_one_period_too_few_samples_gaps_and_frequency_are_refused() -> None:
    points, stamps = shape_path("circle", 0.02, samples=64)
    with pytest.raises(ValueError, match="not one period"):
        periodic_path_features(points[:40], stamps[:40])
    assert periodic_path_features(*shape_path("circle", 0.02, samples=8)).samples == 8
    th = 2 * np.pi * np.arange(7) / 7
    seven = np.stack([np.cos(th), np.sin(th), 0 * th], axis=1)
    with pytest.raises(ValueError, match="at least 8"):
        periodic_path_features(seven, np.arange(7.0))
    keep = np.r_[0:20, 40:64]
    with pytest.raises(ValueError, match="gap"):
        periodic_path_features(points[keep], stamps[keep], harmonics=2)
    with pytest.raises(ValueError, match="outside the CPG"):
        periodic_path_features(points, stamps, frequency_range_hz=(0.1, 0.5))
    assert periodic_path_features(points, stamps, frequency_range_hz=(0.1, 2.0)).frequency_hz == pytest.approx(1.0)


def test_shape_options_are_checked() -> None:
    with pytest.raises(ValueError, match="unknown shape"):
        shape_path("square", 0.02)
    p, _ = shape_path("ellipse", 0.04, rpy_deg=(90.0, 0.0, 0.0), centre=(0.0, 0.0, 0.2))
    assert np.allclose(np.ptp(p, axis=0)[[0, 2]], [0.04, 0.02], atol=1e-4) and np.ptp(p[:, 1]) < 1e-12


def test_a_csv_of_one_period(tmp_path) -> None:
    from softarm_core.trajectory import read_csv

    points, stamps = shape_path("limacon", 0.03, samples=20)
    rows = "\n".join(f"{z:.9f},{x:.9f},{t:.6f},{y:.9f}" for (x, y, z), t in zip(points, stamps))
    (tmp_path / "a.csv").write_text("z, x, t, y\n" + rows + "\n")
    p, t = read_csv(tmp_path / "a.csv")
    assert np.allclose(p, points, atol=1e-9) and np.allclose(t, stamps)
    (tmp_path / "b.csv").write_text("x,y,z\n" + "\n".join(",".join(map(str, q)) for q in points))
    p, t = read_csv(tmp_path / "b.csv", frequency_hz=0.5)
    assert np.isclose(periodic_path_features(p, t, 2).frequency_hz, 0.5)
    for text, message in [
        ("a,b,c\n1,2,3\n", "need columns"),
        ("x,y,z\n1,2\n", "row 2 has 2 values"),
        ("x,y,z\n1,2,zz\n", "row 2: not a number"),
        ("", "empty"),
    ]:
        (tmp_path / "c.csv").write_text(text)
        with pytest.raises(ValueError, match=message):
            read_csv(tmp_path / "c.csv", frequency_hz=1.0)
    with pytest.raises(ValueError, match="a frequency"):
        read_csv(tmp_path / "b.csv")
