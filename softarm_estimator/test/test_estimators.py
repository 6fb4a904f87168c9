"""Tests of the streaming trajectory-feature estimators (docs/DESIGN.md §6).

Expected values are written down from the signal's construction (amplitudes, and phase
differences given as literals already in (-pi, pi]), never taken from the code under test.
Run: PYTHONPATH=softarm_estimator python -m pytest tests/test_estimators.py -q
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softarm_core.features import (
    FEATURE_NAMES,
    fourier_features,
    phasors_to_features,
    wrap_angle,
    wrap_angle_one,
)
from softarm_estimator.adaptive import AdaptiveFourierEstimator
from softarm_estimator.lockin import LockInEstimator

pytestmark = pytest.mark.unit

DEG = math.pi / 180.0
ESTIMATORS = (LockInEstimator, AdaptiveFourierEstimator)


def angle_diff(a, b):
    """Independent wrapped difference, for comparisons only."""
    return np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b))))


@dataclass
class Signal:
    """p_k(t) = m_k + A_k cos(w t + phi_k) + B_k cos(2 w t + chi_k) (+ noise)."""

    freq: float
    amp: tuple[float, float, float]
    phase_x: float
    raw_yx: float  # phi_y - phi_x before wrapping (may lie outside (-pi, pi])
    raw_zx: float
    expected_yx: float  # the same, wrapped by hand
    expected_zx: float
    amp2: tuple[float, float, float] = (0.004, 0.002, 0.006)
    phase2: tuple[float, float, float] = (0.7, -1.9, 2.4)
    mean: tuple[float, float, float] = (0.31, -0.02, 0.18)
    noise: float = 0.0

    @property
    def phases(self) -> np.ndarray:
        return np.array([self.phase_x, self.phase_x + self.raw_yx, self.phase_x + self.raw_zx])

    @property
    def expected(self) -> np.ndarray:
        return np.array([*self.amp, self.expected_yx, self.expected_zx])

    def __call__(self, t: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        wt = 2.0 * math.pi * self.freq * np.asarray(t, dtype=float)[..., None]
        p = (
            np.array(self.mean)
            + np.array(self.amp) * np.cos(wt + self.phases)
            + np.array(self.amp2) * np.cos(2.0 * wt + np.array(self.phase2))
        )
        if self.noise:
            p = p + self.noise * (rng or np.random.default_rng(0)).standard_normal(p.shape)
        return p


BASE = Signal(0.5, (0.012, 0.007, 0.015), 0.4, -2.0, 3.1, -2.0, 3.1)
# phase_zx just inside +pi, and just past +pi (must wrap to just above -pi).
NEAR_PI = Signal(1.0, (0.010, 0.006, 0.009), -2.9, 1.2, math.pi - 0.02, 1.2, math.pi - 0.02)
PAST_PI = Signal(1.0, (0.010, 0.006, 0.009), 2.5, -0.6, math.pi + 0.02, -0.6, -math.pi + 0.02)
MINUS_PI = Signal(0.5, (0.008, 0.015, 0.005), 1.0, -math.pi - 0.5, -math.pi + 0.01, math.pi - 0.5, -math.pi + 0.01)
SIGNALS = {"base": BASE, "near_pi": NEAR_PI, "past_pi": PAST_PI, "minus_pi": MINUS_PI}


def assert_features(f, expected, amp_rel: float, phase_abs: float) -> None:
    assert f is not None, "no features yet"
    f = np.asarray(f)
    assert f.shape == (5,)
    assert np.all(f[:3] >= 0.0)
    np.testing.assert_array_less(np.abs(f[:3] - expected[:3]) / expected[:3], amp_rel)
    np.testing.assert_array_less(np.abs(angle_diff(f[3:], expected[3:])), phase_abs)
    assert np.all(f[3:] > -math.pi) and np.all(f[3:] <= math.pi)


def stream(est, sig: Signal, t: np.ndarray, rng=None, every: int = 1):
    """Feed est; return (times, features) read every `every` samples (None kept)."""
    p = sig(t, rng)
    out = []
    for i, (ti, pi) in enumerate(zip(t, p)):
        est.update(ti, pi)
        if i % every == 0:
            out.append((ti, est.features))
    return out


def uniform_times(duration: float, rate: float, t0: float = 0.0) -> np.ndarray:
    return t0 + np.arange(round(duration * rate)) / rate


def jittered_times(duration: float, rate: float, rng: np.random.Generator) -> np.ndarray:
    """Irregular stamps: intervals uniform in [0.3, 1.7] nominal intervals."""
    n = int(duration * rate * 1.2)
    t = np.cumsum(rng.uniform(0.3, 1.7, n)) / rate
    return t[t < duration]


# -- features.py ---------------------------------------------------------------------------
def test_feature_names_order():
    assert FEATURE_NAMES == ("amplitude_x", "amplitude_y", "amplitude_z", "phase_yx", "phase_zx")


def test_wrap_angle_values():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)  # (-pi, pi]: -pi maps to +pi
    assert wrap_angle(3.0 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(2.0 * math.pi) == pytest.approx(0.0, abs=1e-12)
    assert wrap_angle(7.0) == pytest.approx(7.0 - 2.0 * math.pi)
    assert wrap_angle(-4.0) == pytest.approx(-4.0 + 2.0 * math.pi)
    assert isinstance(wrap_angle(0.5), float)
    out = wrap_angle(np.array([[0.1, -0.1], [math.pi + 0.1, -math.pi - 0.1]]))
    np.testing.assert_allclose(out, [[0.1, -0.1], [-math.pi + 0.1, math.pi - 0.1]])


@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_range_and_congruence(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    k = (a - w) / (2.0 * math.pi)
    assert abs(k - round(k)) < 1e-9


@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_one_is_wrap_angle_bit_for_bit(a):
    assert wrap_angle_one(a) == wrap_angle(a)


def test_one_phasor_triple_gives_the_batch_row_bit_for_bit():
    rng = np.random.default_rng(5)
    c = rng.normal(size=(500, 3)) + 1j * rng.normal(size=(500, 3))
    c[0] = [1.0, -1.0 - 1e-17j, -1.0 + 1e-17j]  # phase differences at ±π
    batch = phasors_to_features(c)
    np.testing.assert_array_equal(np.stack([phasors_to_features(row) for row in c]), batch)


def test_phasors_to_features_known():
    c = np.array([0.01 * np.exp(0.5j), 0.02 * np.exp(-2.5j), 0.004 * np.exp(3.0j)])
    f = phasors_to_features(c)
    # phase_yx = -2.5 - 0.5 = -3.0; phase_zx = 3.0 - 0.5 = 2.5
    np.testing.assert_allclose(f, [0.01, 0.02, 0.004, -3.0, 2.5], atol=1e-12)
    batch = phasors_to_features(np.stack([c, 2 * c]))
    np.testing.assert_allclose(batch[1], [0.02, 0.04, 0.008, -3.0, 2.5], atol=1e-12)


@pytest.mark.parametrize("name", SIGNALS)
def test_fourier_features_known_signals(name):
    sig = SIGNALS[name]
    n = 40
    t = np.arange(n) / (n * sig.freq)  # exactly one period
    assert_features(fourier_features(sig(t), n), sig.expected, 1e-12, 1e-12)


def test_fourier_features_batch_and_whole_periods():
    n = 25
    t = np.arange(3 * n) / (n * BASE.freq)  # three periods
    p = np.stack([BASE(t), NEAR_PI(t * BASE.freq / NEAR_PI.freq)])  # both n per period
    batch = np.stack([p, p[::-1]])  # (2, 2, 75, 3)
    f = fourier_features(batch, n)
    assert f.shape == (2, 2, 5)
    for row, first in ((0, BASE), (1, NEAR_PI)):
        assert_features(f[0, row], first.expected, 1e-12, 1e-12)
    assert_features(f[1, 0], NEAR_PI.expected, 1e-12, 1e-12)


def test_fourier_features_rejects_partial_period():
    with pytest.raises(ValueError, match="whole number of periods"):
        fourier_features(np.zeros((30, 3)), 20)
    with pytest.raises(ValueError, match=r"\(\.\.\., N, 3\)"):
        fourier_features(np.zeros((20, 2)), 20)


@settings(max_examples=150, deadline=None)
@given(
    amp=st.lists(st.floats(1e-4, 0.05), min_size=3, max_size=3),
    phase=st.lists(st.floats(-math.pi, math.pi), min_size=3, max_size=3),
    amp2=st.lists(st.floats(0.0, 0.05), min_size=3, max_size=3),
    phase2=st.lists(st.floats(-math.pi, math.pi), min_size=3, max_size=3),
    mean=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    n=st.integers(5, 300),  # > 4 keeps the second harmonic below Nyquist
    periods=st.integers(1, 3),
)
def test_fourier_features_recovers_random(amp, phase, amp2, phase2, mean, n, periods):
    k = np.arange(n * periods)[:, None]
    arg = 2.0 * math.pi * k / n
    p = (
        np.array(mean)
        + np.array(amp) * np.cos(arg + np.array(phase))
        + np.array(amp2) * np.cos(2.0 * arg + np.array(phase2))
    )
    f = fourier_features(p, n)
    np.testing.assert_allclose(f[:3], amp, rtol=1e-8, atol=1e-12)
    exp_phase = [phase[1] - phase[0], phase[2] - phase[0]]
    np.testing.assert_allclose(angle_diff(f[3:], exp_phase), 0.0, atol=1e-7)
    assert np.all(f[3:] > -math.pi) and np.all(f[3:] <= math.pi)


# -- lock-in ----------------------------------------------------------------------------------
@pytest.mark.parametrize("rate", [20.0, 80.0, 250.0])
@pytest.mark.parametrize("name", ["base", "past_pi"])
def test_lockin_exact_after_one_period(rate, name):
    sig = SIGNALS[name]
    est = LockInEstimator(sig.freq)
    stream(est, sig, uniform_times(1.0 / sig.freq, rate))  # exactly one period of samples
    assert_features(est.features, sig.expected, 1e-9, 1e-9)
    assert est.settledness <= 0.5  # exact, but only just seen: history not yet a period long


def test_lockin_exact_with_irregular_stamps():
    rng = np.random.default_rng(3)
    est = LockInEstimator(NEAR_PI.freq)
    for ti, f in stream(est, NEAR_PI, jittered_times(3.0, 60.0, rng)):
        if ti >= 1.0 / NEAR_PI.freq:
            assert_features(f, NEAR_PI.expected, 1e-9, 1e-9)


def test_lockin_none_before_enough_data():
    est = LockInEstimator(0.5, min_samples=8)
    assert est.features is None and est.settledness == 0.0
    stream(est, BASE, uniform_times(0.3, 100.0))  # 30 samples, less than half a period
    assert est.features is None and est.settledness == 0.0
    with pytest.raises(ValueError):
        LockInEstimator(0.5, min_samples=4)
    for periods in (0.0, 0.4, math.nan):
        with pytest.raises(ValueError):
            LockInEstimator(0.5, periods=periods)


def test_lockin_half_period_window():
    est = LockInEstimator(NEAR_PI.freq, periods=0.5)
    out = stream(est, NEAR_PI, uniform_times(2.0, 100.0))
    assert out[-1][1] is not None
    assert_features(out[-1][1], NEAR_PI.expected, 1e-8, 1e-8)  # the model is exact


def test_lockin_long_run_epoch_stamps():
    """Ten minutes of 20 Hz samples stamped in epoch seconds (the window's buffer compacts and
    rebases its times dozens of times): still exact, window bounded."""
    est = LockInEstimator(BASE.freq)
    t = 1.7e9 + uniform_times(600.0, 20.0)
    p = BASE(t - 1.7e9)  # the signal's own time origin is irrelevant to the features
    for ti, pi in zip(t, p):
        est.update(ti, pi)
    assert_features(est.features, BASE.expected, 1e-7, 1e-7)
    assert len(est._window) <= 20 * 2 + 1


def test_lockin_noise_and_multiple_periods():
    sig = Signal(0.5, (0.012, 0.007, 0.015), 0.4, -2.0, 3.1, -2.0, 3.1, noise=2e-4)
    est = LockInEstimator(sig.freq, periods=2.0)
    out = stream(est, sig, uniform_times(20.0, 250.0), np.random.default_rng(1), every=50)
    for ti, f in out:
        if ti >= 4.0:
            assert_features(f, sig.expected, 0.02, 2 * DEG)


# -- adaptive ---------------------------------------------------------------------------------
@pytest.mark.parametrize("rate", [20.0, 80.0, 250.0])
def test_adaptive_converges_at_any_rate(rate):
    est = AdaptiveFourierEstimator(BASE.freq)
    out = stream(est, BASE, uniform_times(25.0, rate), every=max(1, int(rate / 10)))
    for ti, f in out:
        if ti >= 12.0:  # paper: ~20 s
            assert_features(f, BASE.expected, 0.02, 2 * DEG)
    assert_features(out[-1][1], BASE.expected, 1e-4, 1e-3)  # steady state is exact
    assert est.settledness > 0.95


@pytest.mark.parametrize("name", ["near_pi", "past_pi", "minus_pi"])
def test_adaptive_wraps_near_pi(name):
    sig = SIGNALS[name]
    est = AdaptiveFourierEstimator(sig.freq)
    stream(est, sig, uniform_times(20.0, 100.0), every=100)
    assert_features(est.features, sig.expected, 0.005, 0.5 * DEG)


def test_adaptive_noise_irregular_stamps():
    sig = Signal(1.0, (0.010, 0.006, 0.009), -2.9, 1.2, math.pi - 0.02, 1.2, math.pi - 0.02, noise=2e-4)
    rng = np.random.default_rng(7)
    est = AdaptiveFourierEstimator(sig.freq)
    out = stream(est, sig, jittered_times(20.0, 80.0, rng), rng, every=20)
    for ti, f in out:
        if ti >= 10.0:
            assert_features(f, sig.expected, 0.02, 2 * DEG)


def test_adaptive_survives_dropout():
    est = AdaptiveFourierEstimator(BASE.freq)
    stream(est, BASE, uniform_times(20.0, 80.0))
    before = est.features
    t_after = 27.0 + uniform_times(4.0, 80.0)  # 7 s without data
    out = stream(est, BASE, t_after, every=8)
    assert_features(before, BASE.expected, 1e-3, 0.1 * DEG)
    for _, f in out:  # the oscillators kept time through the gap
        assert_features(f, BASE.expected, 0.02, 2 * DEG)


def test_adaptive_rejects_bad_constants():
    for kw in ({"eps": 0.0}, {"eta": -1.0}, {"dt_max": math.nan}, {"tau": -0.1}, {"smooth_periods": math.inf}):
        with pytest.raises(ValueError):
            AdaptiveFourierEstimator(0.5, **kw)


def test_estimators_agree_with_fourier_features():
    """Same noisy steady signal into both; compare with the exact DFT of its last period."""
    sig = Signal(0.5, (0.009, 0.016, 0.004), 1.1, 2.2, -2.8, 2.2, -2.8, noise=1e-4)
    rate = 100.0
    t = uniform_times(24.0, rate)
    p = sig(t, np.random.default_rng(11))
    lockin, adaptive = LockInEstimator(sig.freq), AdaptiveFourierEstimator(sig.freq)
    for ti, pi in zip(t, p):
        lockin.update(ti, pi)
        adaptive.update(ti, pi)
    n = int(rate / sig.freq)
    reference = fourier_features(replace(sig, noise=0.0)(t[-n:]), n)  # noise-free, exact
    assert_features(reference, sig.expected, 1e-12, 1e-12)
    for est in (lockin, adaptive):
        assert_features(est.features, reference, 0.02, 2 * DEG)
    f_l, f_a = lockin.features, adaptive.features
    np.testing.assert_array_less(np.abs(f_l[:3] - f_a[:3]) / f_l[:3], 0.02)
    np.testing.assert_array_less(np.abs(angle_diff(f_l[3:], f_a[3:])), 2 * DEG)


# -- shared API --------------------------------------------------------------------------------
@pytest.mark.parametrize("cls", ESTIMATORS)
def test_rejects_non_finite_without_corrupting(cls):
    clean, dirty = cls(BASE.freq), cls(BASE.freq)
    t = uniform_times(12.0, 50.0)
    p = BASE(t)
    bad = ([math.nan, 0.0, 0.2], [0.0, math.inf, 0.2], [0.0, 0.0, -math.inf])
    for i, (ti, pi) in enumerate(zip(t, p)):
        clean.update(ti, pi)
        dirty.update(ti, pi)
        if i % 97 == 5:
            n = dirty.n_samples
            for q in bad:
                with pytest.raises(ValueError, match="finite"):
                    dirty.update(ti + 0.001, q)
            with pytest.raises(ValueError, match="finite"):
                dirty.update(math.nan, pi)
            with pytest.raises(ValueError, match="finite"):
                dirty.update(math.inf, pi)
            with pytest.raises(ValueError, match="3 components"):
                dirty.update(ti + 0.001, pi[:2])
            with pytest.raises(ValueError, match="backwards"):
                dirty.update(ti - 1.0, pi)
            assert dirty.n_samples == n
    np.testing.assert_array_equal(clean.features, dirty.features)
    assert clean.settledness == dirty.settledness


@pytest.mark.parametrize("cls", ESTIMATORS)
def test_reset_forgets(cls):
    est = cls(BASE.freq)
    stream(est, BASE, uniform_times(10.0, 50.0))
    assert est.features is not None
    est.reset()
    assert est.features is None and est.settledness == 0.0 and est.n_samples == 0
    other = Signal(0.5, (0.005, 0.018, 0.011), -1.0, 0.9, -1.7, 0.9, -1.7)
    # A restarted stream may begin at an earlier time after reset().
    stream(est, other, uniform_times(20.0, 50.0))
    assert_features(est.features, other.expected, 0.005, 0.5 * DEG)


@pytest.mark.parametrize("cls", ESTIMATORS)
def test_set_frequency_resets_and_validates(cls):
    est = cls(0.5)
    stream(est, BASE, uniform_times(4.0, 50.0))
    est.set_frequency(NEAR_PI.freq)
    assert est.features is None and est.frequency_hz == 1.0
    stream(est, NEAR_PI, uniform_times(15.0, 50.0))
    assert_features(est.features, NEAR_PI.expected, 0.005, 0.5 * DEG)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            est.set_frequency(bad)
        with pytest.raises(ValueError):
            cls(bad)


@pytest.mark.parametrize("cls", ESTIMATORS)
def test_settledness_rises_then_drops_after_step(cls):
    stepped = Signal(0.5, (0.018, 0.007, 0.010), 0.4, -1.0, 2.0, -1.0, 2.0)
    period = 1.0 / BASE.freq
    est = cls(BASE.freq)

    def settledness_along(sig: Signal, t: np.ndarray) -> np.ndarray:
        out = []
        for ti, pi in zip(t, sig(t)):
            est.update(ti, pi)
            out.append((ti, est.settledness))
        return np.array(out)

    s1 = settledness_along(BASE, uniform_times(30.0, 25.0))
    assert np.all((s1[:, 1] >= 0.0) & (s1[:, 1] <= 1.0))
    assert s1[0, 1] == 0.0
    assert s1[-1, 1] > 0.95
    s2 = settledness_along(stepped, 30.0 + uniform_times(30.0, 25.0))
    assert s2[s2[:, 0] < 30.0 + period, 1].min() < 0.5  # drops within a period
    assert s2[-1, 1] > 0.95  # and recovers
    assert_features(est.features, stepped.expected, 0.005, 0.5 * DEG)


def test_a_short_settledness_history_recovers_sooner_after_a_step():
    """The lock-in features stop moving one window after a step of the signal; settledness over a
    quarter-period history is back one quarter period after that, one period with the default."""
    stepped = Signal(0.5, (0.018, 0.007, 0.010), 0.4, -1.0, 2.0, -1.0, 2.0)
    recovered = {}
    for history in (1.0, 0.25):
        est = LockInEstimator(BASE.freq, settle_history_periods=history)
        for ti, pi in zip(uniform_times(10.0, 80.0), BASE(uniform_times(10.0, 80.0))):
            est.update(ti, pi)
        t = 10.0 + uniform_times(5.0, 80.0)
        ok = []
        for ti, pi in zip(t, stepped(t)):
            est.update(ti, pi)
            ok.append(est.settledness >= 0.8)
        recovered[history] = t[np.nonzero(~np.array(ok))[0][-1] + 1] - 10.0
    period = 1.0 / BASE.freq
    assert period < recovered[0.25] <= 1.3 * period + 0.05
    assert recovered[1.0] >= recovered[0.25] + 0.6 * period


def test_the_settledness_history_must_be_positive():
    with pytest.raises(ValueError, match="settle_history_periods"):
        LockInEstimator(1.0, settle_history_periods=0.0)


def test_sampled_features_equal_fourier_features():
    from softarm_core.features import fundamental_basis, sampled_features

    p = np.random.default_rng(3).normal(size=(6, 32, 3))
    basis = fundamental_basis(32, 32)
    assert not basis.flags.writeable
    np.testing.assert_array_equal(sampled_features(p, basis), fourier_features(p, 32))
    np.testing.assert_array_equal(sampled_features(p[2], basis), fourier_features(p[2], 32))
    with pytest.raises(ValueError):
        fundamental_basis(30, 20)
