"""Adaptive estimator: the paper's dynamic Fourier series (docs/DESIGN.md §6 eqs. 2-5, after Righetti,
Buchli & Ijspeert 2006 and Gams et al. 2009), at a known frequency.

Per axis k two Hopf oscillators i = 0, 1 at w_i = (i + 1) w, written as z = x + i y:

    dz/dt     = (gamma (mu - r^2) + i w_i) z + eps_k F_k + tau c_i     (F, c act on x only)
    dalpha/dt = eta x F_k
    dphi/dt   = phase_gain sin(R_i - theta_i - phi_i)
    F_k       = P_k - sum_i alpha_i x_i,    P_k = p_k - (mean of p_k over the last period)
    theta     = sgn(x) arccos(-y / r)   (= arg(i z): e^{i theta} = i z / r, computed so)

Reference phases R: for the second-harmonic oscillator of each axis R = 2 theta_0 (Gams'
R_i = (w_i / w_0) theta_0), so phi_1 learns its phase relative to the axis' fundamental; for
the fundamentals of y and z (paper eq. 4) R = theta_0 of the x axis, so phi_0,y and phi_0,z
learn the inter-axis phase differences. The x fundamental is the reference (no coupling,
phi = 0): a star rather than a chain, so each published phase comes from one learned variable
(paper eq. 5, phi_YX = phi_0,X - phi_0,Y with phi_0,X = 0).

Published features: alpha_0,k x_0,k reproduces the fundamental of axis k, so its phasor is
c_k = alpha_0,k r_0,k e^{-i phi_0,k} (x = r cos psi and phi_0,k -> psi_x - psi_k); then
`phasors_to_features` gives A_k = |alpha| r and phase_kx = phi_k - phi_x in docs/DESIGN.md
convention, a negative alpha showing up as the pi it means. The published phasors are
averaged over the last `smooth_periods` period(s): the oscillators' ripple while a harmonic
is still unlearned is periodic, so this removes it (and averages noise) at the cost of one
period of delay. In the sweep below it about halved the time to stay within 2 % / 2 deg
without noise, and with 0.25 mm noise made it possible at all.

Departures from the paper, for a known frequency, a metre-valued sampled input and accuracy:
- coupling: c_i = sin(R_i - phi_i) - sin(theta_i), the paper's term minus its value at phase
  lock. The literal term keeps forcing the locked oscillator and biased A by ~3.5 % per unit
  tau (measured); the difference pulls the phase alike and vanishes at lock.
- the entrainment gain is normalised per axis, eps_k = eps / s_k with s_k = sqrt(2 var_k)
  over the last period (about the axis' oscillation amplitude, floored at `scale_floor`), so
  phase locking takes the same time for a 3 mm and a 2 cm oscillation.
- the frequencies are not adapted (w is known from the CPG).
- the input is the samples themselves: the F-driven terms are applied at each sample as a jump
  for the time it stands for (its interval, at most MAX_SAMPLE_WEIGHT), and the oscillators'
  own flow is integrated between samples with RK4 in equal sub-steps <= `dt_max`. A zero-order
  hold would attenuate the fundamental by sinc(pi nu / f_s) (0.4 % at 20 Hz and 1 Hz, 1.6 % at
  2 Hz); the sampled input leaves it untouched, so the steady state is exact at any rate.
  Intervals beyond `max_gap` free-run exactly (a rotation) and the input windows restart.

Constants (defaults), chosen by a sweep over eps, eta, phase_gain, tau on random 3-axis
signals at nu = 0.5 Hz, 80 Hz, with and without 0.25 mm noise:
- mu = 1: unit oscillator radius, so alpha is in metres.
- gamma = 8 (as Gams et al.): the radius relaxes at 2 gamma mu = 16 /s, fast against learning.
- eps = 6: with the normalised input the phase locks at ~eps / 2 = 3 /s; larger eps made the
  ripple from unlearned harmonics worse, smaller was slower.
- eta = 3: amplitude learning rate eta mu / 2 = 1.5 /s; eta = 1 took about twice as long and
  eta = 8 was slower again.
- tau = 1: coupling strength; it cut the worst case by ~25 % against tau = 0 in the sweep.
- phase_gain = 4: phi follows the oscillator phase differences with a 0.25 s time constant
  (the paper's gain is 1).
- dt_max = 5 ms: RK4 at 5 ms changes the features by < 1e-6 relative against 1 ms (measured
  at 20-250 Hz, nu = 0.5-2 Hz), at a fifth of the cost.
These converge to within 2 % / 2 deg in ~2.5 periods plus the one-period smoothing
(benchmarks/bench_estimators.py), against the paper's ~20 s. Long runs: the state is bounded
(limit cycle, wrapped phases) and time only enters as intervals.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from softarm_core.features import phasors_to_features

from .base import SampleWindow, StreamingEstimator

_ONES2 = np.ones(2)
MIN_SPAN_PERIODS = 0.5  # publish once half a period has passed (settledness says the rest)
# One sample stands for at most this much signal (s): keeps the learning jumps small
# (eta * w, eps * w << 1) when samples are sparse; 50 ms = the trakSTAR's slowest rate.
MAX_SAMPLE_WEIGHT = 0.05


class MovingAverage:
    """Time average of a vector signal over the last `window` seconds, from running integrals.

    Rows hold the trapezoid integral of the signal; the average is a difference of two
    integrals, the older one interpolated at exactly t - window: exact for periodic content of
    period window / n at any sample rate (irregular too), O(log n) per sample. Before a full
    window it averages what there is. A gap longer than `max_gap` is not bridged: the window
    restarts, and until it is full again the last full-window average is returned (a dropout
    should not turn into a garbage mean). `origin` is subtracted before integrating so that a
    large constant part does not swamp small variations (0.2 m offsets vs 3 mm motion).
    """

    def __init__(self, width: int) -> None:
        self._rows = SampleWindow(width=width)
        self._width = width
        self.clear()

    def clear(self) -> None:
        self._rows.clear()
        self.origin = np.zeros(self._width)
        self._v_last = np.zeros(self._width)
        self._integral = np.zeros(self._width)
        self._t_last = math.nan
        self._held: NDArray[np.float64] | None = None  # last full-window average

    def update(self, t: float, v: NDArray[np.float64], window: float, max_gap: float = math.inf) -> NDArray[np.float64]:
        """Add a sample; return the average over the last `window` (see the class doc)."""
        if not len(self._rows):
            self.origin = v.copy()
        elif t - self._t_last > max_gap:
            self._rows.clear()
            self._integral = np.zeros(self._width)
        v = v - self.origin
        if len(self._rows):
            self._integral = self._integral + 0.5 * (self._v_last + v) * (t - self._t_last)
        self._v_last, self._t_last = v, t
        self._rows.append(t, self._integral)
        t_rel, vals = self._rows.t_rel, self._rows.values
        start_rel = t_rel[-1] - window
        k = int(np.searchsorted(t_rel, start_rel, side="right")) - 1  # last row <= t - window
        if k < 0:
            if self._held is not None:
                return self._held
            span = t_rel[-1] - t_rel[0]
            avg = v if span <= 0.0 else (vals[-1] - vals[0]) / span
            return avg + self.origin
        frac = (start_rel - t_rel[k]) / (t_rel[k + 1] - t_rel[k])
        older = vals[k] + frac * (vals[k + 1] - vals[k])
        self._rows.drop_first(k)  # keep row k for the next interpolation
        self._held = (vals[-1] - older) / window + self.origin
        return self._held


class AdaptiveFourierEstimator(StreamingEstimator):
    """Streaming dynamic-Fourier-series estimator (two Hopf oscillators per axis, known w).

    Args:
        frequency_hz: the known signal (CPG) frequency, Hz.
        gamma, mu, eps, eta, tau, phase_gain: dynamics constants (module docstring).
        dt_max: largest RK4 sub-step of the oscillator flow between samples, s.
        max_gap: sample intervals longer than this are free-run exactly (a rotation) for the
            excess instead of integrated, s.
        scale_floor: floor (m) of the per-axis input scale that normalises the entrainment.
        smooth_periods: the published phasors are averaged over this many periods (0: off).
        min_samples: fewest samples before features are published.
        **settle: settle_rel_tol, settle_abs_tol, settle_phase_tol (see `base`).
    """

    def __init__(
        self,
        frequency_hz: float,
        gamma: float = 8.0,
        mu: float = 1.0,
        eps: float = 6.0,
        eta: float = 3.0,
        tau: float = 1.0,
        phase_gain: float = 4.0,
        dt_max: float = 0.005,
        max_gap: float = 0.5,
        scale_floor: float = 5e-4,
        smooth_periods: float = 1.0,
        min_samples: int = 8,
        **settle: float,
    ) -> None:
        positive = {
            "gamma": gamma,
            "mu": mu,
            "eps": eps,
            "eta": eta,
            "phase_gain": phase_gain,
            "dt_max": dt_max,
            "max_gap": max_gap,
            "scale_floor": scale_floor,
        }
        for name, val in positive.items():
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {val!r}")
        for name, val in (("tau", tau), ("smooth_periods", smooth_periods)):
            if not (math.isfinite(val) and val >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {val!r}")
        self.gamma, self.mu, self.eps, self.eta = float(gamma), float(mu), float(eps), float(eta)
        self.tau, self.phase_gain = float(tau), float(phase_gain)
        self.dt_max, self.max_gap = float(dt_max), float(max_gap)
        self.scale_floor, self.smooth_periods = float(scale_floor), float(smooth_periods)
        # Every oscillator but the x fundamental (the phase reference) is coupled.
        coupled = np.ones((3, 2))
        coupled[0, 0] = 0.0
        self._tau_c = self.tau * coupled
        self._gain_c = self.phase_gain * coupled
        self._e_ref = np.empty((3, 2), dtype=complex)  # scratch for _flow_derivatives
        # Input: mean and second moment over the last period; output: smoothed phasors.
        self._input_stats = MovingAverage(width=6)
        self._output_avg = MovingAverage(width=6)
        super().__init__(frequency_hz, min_samples=min_samples, **settle)

    # -- state -----------------------------------------------------------------------------
    def _on_frequency_change(self) -> None:
        self._w = self.omega * np.array([1.0, 2.0])  # w_0, w_1, broadcast over the axes
        self._lin = self.gamma * self.mu + 1j * self._w  # linear part of the Hopf flow

    def _reset_state(self) -> None:
        self._input_stats.clear()
        self._output_avg.clear()
        self._p_ref = np.zeros(3)
        self._c_pub = np.zeros(3, dtype=complex)
        self._z = np.full((3, 2), math.sqrt(self.mu), dtype=complex)  # on the limit cycle
        self._alpha = np.zeros((3, 2))
        self._phi = np.zeros((3, 2))
        self._t_first = math.nan

    @property
    def oscillator_state(self) -> dict[str, NDArray[np.float64]]:
        """Copies of the internal state (rows: axes x, y, z; columns: w, 2w) for plots."""
        return {
            "x": self._z.real.copy(),
            "y": self._z.imag.copy(),
            "alpha": self._alpha.copy(),
            "phi": self._phi.copy(),
        }

    # -- dynamics --------------------------------------------------------------------------
    def _flow_derivatives(
        self,
        z: NDArray[np.complex128],
        phi: NDArray[np.float64],
    ) -> tuple[NDArray[np.complex128], NDArray[np.float64]]:
        """The oscillators' own dynamics: Hopf flow, coupling, phase learning."""
        # Written for few numpy calls: on (3, 2) arrays the per-call overhead is the cost.
        r = np.abs(z)
        e_theta = z * (1j / r)  # e^{i theta}
        e_ref = self._e_ref
        e_ref[:, 0] = e_theta[0, 0]  # fundamentals: the x-axis fundamental
        e_ref[:, 1] = e_theta[:, 0] * e_theta[:, 0]  # 2nd harmonics: R = 2 theta_0
        e_ref_phi = e_ref * np.exp(-1j * phi)  # e^{i (R - phi)}
        # Paper coupling tau sin(R - phi) minus its value at phase lock, sin(theta) = x / r:
        # the literal term keeps forcing the locked oscillator, distorting its orbit and
        # biasing A by ~3.5 % per unit tau (measured); the difference pulls the phase alike
        # and vanishes at lock.
        dz = (self._lin - self.gamma * r * r) * z + self._tau_c * (e_ref_phi.imag - e_theta.imag)
        dphi = self._gain_c * (e_ref_phi * e_theta.conj()).imag
        return dz, dphi

    def _flow(self, dt: float) -> None:
        """Integrate the oscillators over dt with RK4 in equal sub-steps <= dt_max."""
        if dt > self.max_gap:  # a dropout: on the locked limit cycle the flow is a rotation
            self._z = self._z * np.exp(1j * self._w * (dt - self.max_gap))
            dt = self.max_gap
        n = max(1, math.ceil(dt / self.dt_max - 1e-9))
        h = dt / n
        z, ph = self._z, self._phi
        f = self._flow_derivatives
        for _ in range(n):  # sequential by nature; each stage is vectorised over 6 oscillators
            kz1, kp1 = f(z, ph)
            kz2, kp2 = f(z + 0.5 * h * kz1, ph + 0.5 * h * kp1)
            kz3, kp3 = f(z + 0.5 * h * kz2, ph + 0.5 * h * kp2)
            kz4, kp4 = f(z + h * kz3, ph + h * kp3)
            z = z + (h / 6.0) * (kz1 + 2.0 * (kz2 + kz3) + kz4)
            ph = ph + (h / 6.0) * (kp1 + 2.0 * (kp2 + kp3) + kp4)
        self._z = z
        self._phi = np.angle(np.exp(1j * ph))  # wrapped: the state must not grow over hours

    def _learn(self, u: NDArray[np.float64], eps_k: NDArray[np.float64], weight: float) -> None:
        """The input-driven terms, for one sample standing for `weight` seconds of signal."""
        x = self._z.real
        f = u - (self._alpha * x) @ _ONES2  # residual F per axis
        self._alpha = self._alpha + (self.eta * weight * f)[:, None] * x
        self._z = self._z + (eps_k * weight * f)[:, None]

    def _fundamental_phasors(self) -> NDArray[np.complex128]:
        z0 = self._z[:, 0]
        return self._alpha[:, 0] * np.abs(z0) * np.exp(-1j * self._phi[:, 0])

    def _ingest(self, t: float, p: NDArray[np.float64], dt: float | None) -> None:
        if dt is None:
            self._t_first = t
            self._p_ref = p.copy()
        d = p - self._p_ref
        avg = self._input_stats.update(t, np.concatenate([p, d * d]), self.period, self.max_gap)
        mean = avg[:3]
        var = np.maximum(avg[3:] - (mean - self._p_ref) ** 2, 0.0)
        eps_k = self.eps / np.maximum(np.sqrt(2.0 * var), self.scale_floor)
        if dt is not None and dt > 0.0:
            self._flow(dt)
            self._learn(p - mean, eps_k, min(dt, MAX_SAMPLE_WEIGHT))
        c = self._fundamental_phasors()
        if self.smooth_periods > 0.0:
            cs = self._output_avg.update(
                t, np.concatenate([c.real, c.imag]), self.smooth_periods * self.period, self.max_gap
            )
            c = cs[:3] + 1j * cs[3:]
        self._c_pub = c

    def _compute_features(self) -> NDArray[np.float64] | None:
        if self.n_samples < self.min_samples or self._t_last - self._t_first < MIN_SPAN_PERIODS * self.period:
            return None
        return phasors_to_features(self._c_pub)
