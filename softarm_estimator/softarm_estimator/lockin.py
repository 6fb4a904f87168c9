"""Lock-in estimator: sliding-window least squares at the known frequency (docs/DESIGN.md §6, beyond the
paper).

Over the samples of the last `periods` periods, fit per axis

    p_k(t) = m_k + a_k cos(w tau) + b_k sin(w tau) + a2_k cos(2 w tau) + b2_k sin(2 w tau),

tau = t - t_newest, using the actual stamps (so irregular sampling costs nothing but noise).
The three axes share one design matrix D: one least-squares solve with three right-hand
sides.
The fundamental phasor at the newest sample is c_k = a_k - i b_k (A cos(w tau + phi) =
A cos(phi) cos(w tau) - A sin(phi) sin(w tau)). The model is exact for a steady signal with
harmonics up to the second, so the features are exact once one period of data is in the
window, whatever the sample times; a window of whole periods also rejects higher harmonics
best.

Cost: update() is an amortised O(1) append; the O(window) solve runs when the features are
read (at most once per sample) and at the 20 settledness snapshots per period.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from softarm_core.features import phasors_to_features

from .base import SampleWindow, StreamingEstimator

# Features are published once the data span this fraction of a period (or 90 % of a shorter
# window): the five-term model is well determined from half a period on (cond(D) < ~25);
# settledness still reports the window as incomplete until it is full.
MIN_SPAN_PERIODS = 0.5


class LockInEstimator(StreamingEstimator):
    """Streaming sliding-window least-squares fit at a known frequency.

    Args:
        frequency_hz: the known signal (CPG) frequency, Hz.
        periods: window length in periods (>= 0.5; whole numbers reject harmonics >= 3 best).
        min_samples: fewest samples in the window before features are published (>= 5).
        **settle: settle_rel_tol, settle_abs_tol, settle_phase_tol (see `base`).
    """

    def __init__(
        self,
        frequency_hz: float,
        periods: float = 1.0,
        min_samples: int = 8,
        **settle: float,
    ) -> None:
        periods = float(periods)
        if not (math.isfinite(periods) and periods >= MIN_SPAN_PERIODS):
            raise ValueError(f"periods must be finite and >= {MIN_SPAN_PERIODS}, got {periods!r}")
        if int(min_samples) < 5:
            raise ValueError(f"min_samples must be >= 5 (five model terms), got {min_samples}")
        self.periods = periods
        self._min_fill = min(0.9, MIN_SPAN_PERIODS / periods)
        self._window = SampleWindow(width=3)
        super().__init__(frequency_hz, min_samples=min_samples, **settle)

    @property
    def window_s(self) -> float:
        """Window length, seconds."""
        return self.periods * self.period

    def _reset_state(self) -> None:
        self._window.clear()

    def _ingest(self, t: float, p: NDArray[np.float64], dt: float | None) -> None:
        self._window.append(t, p)
        # A hair of slack so that exactly N = rate * window uniform samples stay in, not N + 1,
        # whatever the rounding of the stamps.
        self._window.drop_until(t - self.window_s * (1.0 - 1e-9))

    def _data_fill(self) -> float:
        n = len(self._window)
        if n < 2:
            return 0.0
        # The window holds n samples spanning n-1 intervals; count the last interval too.
        span = self._window.span() * n / (n - 1)
        return min(1.0, span / self.window_s)

    def _compute_features(self) -> NDArray[np.float64] | None:
        w = self._window
        if len(w) < self.min_samples or self._data_fill() < self._min_fill:
            return None
        tau = w.t_rel - w.t_rel[-1]
        # Five distinct stamps within a period make the five-term design full rank (a degree-2
        # trigonometric polynomial has at most four zeros per period); duplicates do not count.
        if np.count_nonzero(np.diff(tau) > 0.0) < 4:
            return None
        wt = self.omega * tau
        c1, s1 = np.cos(wt), np.sin(wt)
        design = np.empty((tau.size, 5))
        design[:, 0] = 1.0
        design[:, 1] = c1
        design[:, 2] = s1
        design[:, 3] = c1 * c1 - s1 * s1  # cos 2wt, sin 2wt without two more trig calls
        design[:, 4] = 2.0 * s1 * c1
        # Normal equations from one product D^T [D | P]: the window spans >= half a period, where
        # cond(D) < ~25, so squaring it costs nothing in float64 and is ~4x faster than an SVD.
        # Centring on the newest sample keeps the solve on the oscillation, not ~0.2 m offsets.
        vals = w.values
        gram = design.T @ np.hstack([design, vals - vals[-1]])
        try:
            coef = np.linalg.solve(gram[:, :5], gram[:, 5:])
        except np.linalg.LinAlgError:  # degenerate stamps (e.g. all equal): wait for more
            return None
        return phasors_to_features(coef[1] - 1j * coef[2])
