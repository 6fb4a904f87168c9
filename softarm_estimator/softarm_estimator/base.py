"""What every streaming feature estimator shares: input validation, the streaming API,
the settledness measure and a sliding time-window sample buffer.

Settledness (published beside the features so the learner can decide when to read them)::

    settledness = fill * 1 / (1 + d^2)

- ``fill`` in [0, 1]: the fraction of the settledness history H present (times the
  estimator's own data fill, e.g. how much of the lock-in window holds samples). It is 0 until
  the features exist and reaches 1 one history later at the earliest.
- ``d``: the largest change of any feature over the last history H, each in units of its own
  tolerance: max over snapshots s taken during it (20 per period, at least 5) and k of
  |f_k(now) - f_k(s)| / tol_k, with phase differences wrapped and

      tol(A_k)      = rel_tol * A_k + abs_tol
      tol(phase_kx) = phase_tol + abs_tol / min(A_x, A_k)   (an amplitude uncertainty abs_tol
                                                            is a phase uncertainty abs_tol/A)

  so d = 1 means "moved by one tolerance during the last history": settledness 0.5 at full fill.
  Defaults rel_tol = 2 %, abs_tol = 0.2 mm (tracker noise level), phase_tol = 2 deg, the
  agreement bounds of docs/DESIGN.md §6. Steady signal: ~1 (0.2 mm tracker noise costs a few %); after
  a change of the signal it falls as soon as the features move by more than a tolerance and
  recovers one history after they stop moving. Computed lazily, at most once per sample.

H = ``settle_history_periods`` periods (default 1). A history of one period adds a period to
every measurement after a change (the features stop moving one window after the motion does,
and settledness one history after that); a short one (estimator_node uses a quarter period)
checks that the features are not moving now, and leaves the proof that the window holds no
transient to whoever knows when the motion changed (learner_node's dead time,
docs/DESIGN.md §10).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque

import numpy as np
from numpy.typing import ArrayLike, NDArray

from softarm_core.features import AMPLITUDE_SLICE, PHASE_SLICE, wrap_angle

SNAPSHOTS_PER_PERIOD = 20
MIN_SNAPSHOTS = 5  # per history: a short history still compares several past estimates


def validate_frequency(frequency_hz: float) -> float:
    f = float(frequency_hz)
    if not math.isfinite(f) or f <= 0.0:
        raise ValueError(f"frequency_hz must be finite and > 0, got {frequency_hz!r}")
    return f


def validate_sample(t: float, p: ArrayLike) -> tuple[float, NDArray[np.float64]]:
    """Check one sample before it touches any state: a bad sample must not corrupt it."""
    try:
        tf = float(t)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"timestamp must be a real number, got {t!r}") from exc
    if not math.isfinite(tf):
        raise ValueError(f"timestamp must be finite, got {t!r}")
    try:
        pa = np.array(p, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"position must be 3 real numbers, got {p!r}") from exc
    if pa.shape != (3,):
        raise ValueError(f"position must have exactly 3 components (x, y, z), got {pa.size}")
    if not np.all(np.isfinite(pa)):
        raise ValueError(f"position must be finite, got {pa.tolist()} (sample rejected)")
    return tf, pa


class SampleWindow:
    """Rows (t, v[0..w-1]) over a sliding time window, contiguous for vectorised use.

    Append is amortised O(1): rows go to the end of a linear buffer and, when it is full, the
    live rows are moved to the front (growing it if the window really needs more room, so any
    sample rate works). Times are stored relative to a reference that is rebased at every
    compaction, so the stored values stay small over runs of any length.
    """

    def __init__(self, width: int, capacity: int = 256) -> None:
        self._width = width
        self._capacity0 = max(16, capacity)
        self.clear()

    def clear(self) -> None:
        self._t = np.empty(self._capacity0)
        self._v = np.empty((self._capacity0, self._width))
        self._start = 0
        self._end = 0
        self.t_ref = 0.0

    def __len__(self) -> int:
        return self._end - self._start

    def append(self, t: float, v: NDArray[np.float64]) -> None:
        if self._end == self._t.size:
            self._compact()
        if self._end == self._start:  # empty: rebase on the first row
            self.t_ref = t
        self._t[self._end] = t - self.t_ref
        self._v[self._end] = v
        self._end += 1

    def drop_until(self, t_keep_after: float) -> None:
        """Drop rows with time <= t_keep_after (absolute time)."""
        rel = t_keep_after - self.t_ref
        live = self._t[self._start : self._end]
        self._start += int(np.searchsorted(live, rel, side="right"))

    def drop_first(self, n: int) -> None:
        """Drop the n oldest rows."""
        self._start = min(self._end, self._start + max(0, n))

    @property
    def t_rel(self) -> NDArray[np.float64]:
        """Live times relative to `t_ref` (a view)."""
        return self._t[self._start : self._end]

    @property
    def values(self) -> NDArray[np.float64]:
        """Live rows (a view)."""
        return self._v[self._start : self._end]

    def span(self) -> float:
        n = len(self)
        return float(self._t[self._end - 1] - self._t[self._start]) if n > 1 else 0.0

    def _compact(self) -> None:
        n = len(self)
        if n > self._t.size // 2:  # mostly live: the window needs more room
            t_new, v_new = np.empty(2 * self._t.size), np.empty((2 * self._t.size, self._width))
        else:
            t_new, v_new = self._t, self._v
        shift = self._t[self._start] if n else 0.0
        t_new[:n] = self._t[self._start : self._end] - shift
        v_new[:n] = self._v[self._start : self._end]
        self._t, self._v = t_new, v_new
        self._start, self._end = 0, n
        self.t_ref += shift


class StreamingEstimator(ABC):
    """Streaming API shared by the estimators: update / features / settledness / reset."""

    def __init__(
        self,
        frequency_hz: float,
        *,
        min_samples: int = 8,
        settle_rel_tol: float = 0.02,
        settle_abs_tol: float = 2e-4,
        settle_phase_tol: float = math.radians(2.0),
        settle_history_periods: float = 1.0,
    ) -> None:
        if int(min_samples) < 1:
            raise ValueError(f"min_samples must be >= 1, got {min_samples}")
        for name, val in (
            ("settle_rel_tol", settle_rel_tol),
            ("settle_abs_tol", settle_abs_tol),
            ("settle_phase_tol", settle_phase_tol),
            ("settle_history_periods", settle_history_periods),
        ):
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {val!r}")
        self.min_samples = int(min_samples)
        self._rel_tol = float(settle_rel_tol)
        self._abs_tol = float(settle_abs_tol)
        self._phase_tol = float(settle_phase_tol)
        self.settle_history_periods = float(settle_history_periods)
        self._set_frequency(frequency_hz)
        self.reset()

    # -- public API ------------------------------------------------------------------------
    @property
    def frequency_hz(self) -> float:
        return self._frequency_hz

    @property
    def period(self) -> float:
        return 1.0 / self._frequency_hz

    @property
    def omega(self) -> float:
        return 2.0 * math.pi * self._frequency_hz

    @property
    def n_samples(self) -> int:
        """Samples accepted since the last reset."""
        return self._n_samples

    def update(self, t: float, p: ArrayLike) -> None:
        """Feed one sample: time t (s, any origin) and tip position p (3,), metres.

        Raises ValueError (state untouched) for non-finite values, a wrong shape, or a time
        earlier than the previous sample. Equal stamps are accepted.
        """
        tf, pa = validate_sample(t, p)
        if self._t_last is not None and tf < self._t_last:
            raise ValueError(
                f"timestamps must not go backwards: {tf!r} < previous {self._t_last!r} "
                "(call reset() when the stream restarts)"
            )
        self._ingest(tf, pa, None if self._t_last is None else tf - self._t_last)
        self._t_last = tf
        self._n_samples += 1
        self._cache = None
        self._settle_cache = None
        self._record_snapshot(tf)

    @property
    def features(self) -> NDArray[np.float64] | None:
        """(Ax, Ay, Az, phi_yx, phi_zx) (m, rad), or None before enough data."""
        f = self._cached_features()
        return None if f is None else f.copy()

    @property
    def settledness(self) -> float:
        """In [0, 1]; 1 = steady. See the module docstring for the definition."""
        if self._settle_cache is None:
            self._settle_cache = self._compute_settledness()
        return self._settle_cache

    def _compute_settledness(self) -> float:
        f = self._cached_features()
        if f is None or not self._snapshots:
            return 0.0
        fill = min(1.0, (self._t_last - self._t_first_features) / self._history_s)
        fill *= self._data_fill()
        hist = np.array([s for _, s in self._snapshots])
        amp = f[AMPLITUDE_SLICE]
        tol_amp = self._rel_tol * amp + self._abs_tol
        a_ref = np.maximum(np.minimum(amp[0], amp[1:]), 1e-12)
        tol_phase = np.minimum(self._phase_tol + self._abs_tol / a_ref, np.pi)
        d_amp = np.abs(hist[:, AMPLITUDE_SLICE] - amp) / tol_amp
        d_phase = np.abs(wrap_angle(hist[:, PHASE_SLICE] - f[PHASE_SLICE])) / tol_phase
        d = max(float(d_amp.max()), float(d_phase.max()))
        return float(fill / (1.0 + d * d))

    def reset(self) -> None:
        """Forget all data (the frequency and constants stay)."""
        self._t_last: float | None = None
        self._n_samples = 0
        self._cache: NDArray[np.float64] | None = None
        self._settle_cache: float | None = None
        self._snapshots: deque[tuple[float, NDArray[np.float64]]] = deque()
        self._t_next_snapshot = -math.inf
        self._t_first_features = math.nan
        self._reset_state()

    def set_frequency(self, frequency_hz: float) -> None:
        """Change the known signal frequency; everything learned so far is dropped."""
        self._set_frequency(frequency_hz)
        self.reset()

    # -- for subclasses --------------------------------------------------------------------
    @abstractmethod
    def _reset_state(self) -> None:
        """Clear the estimator-specific state."""

    @abstractmethod
    def _ingest(self, t: float, p: NDArray[np.float64], dt: float | None) -> None:
        """Consume one validated sample; dt is None for the first one after a reset."""

    @abstractmethod
    def _compute_features(self) -> NDArray[np.float64] | None:
        """Current features, or None before enough data."""

    def _data_fill(self) -> float:
        """How complete the estimator's own data is, in [0, 1] (default: complete)."""
        return 1.0

    def _on_frequency_change(self) -> None:
        """Hook for subclasses whose constants depend on the frequency (default: none)."""
        return None

    # -- internals -------------------------------------------------------------------------
    def _set_frequency(self, frequency_hz: float) -> None:
        self._frequency_hz = validate_frequency(frequency_hz)
        self._on_frequency_change()

    def _cached_features(self) -> NDArray[np.float64] | None:
        # Features are computed lazily and at most once per sample: update() stays cheap when
        # nobody reads them, and several readers of one sample share the work.
        if self._cache is None and self._t_last is not None:
            self._cache = self._compute_features()
        return self._cache

    def _record_snapshot(self, t: float) -> None:
        if t < self._t_next_snapshot:
            return
        f = self._cached_features()
        if f is None:
            return
        if not self._snapshots:
            self._t_first_features = t
        self._snapshots.append((t, f.copy()))
        history = self._history_s
        self._t_next_snapshot = t + min(self.period / SNAPSHOTS_PER_PERIOD, history / MIN_SNAPSHOTS)
        while self._snapshots[0][0] < t - history:
            self._snapshots.popleft()

    @property
    def _history_s(self) -> float:
        return self.settle_history_periods * self.period
