"""Coupled phase/amplitude oscillators driving the tendon motors (docs/DESIGN.md §3, paper eq. 1).

One oscillator per tendon of the arm (3N for N modules of three tendons, docs/DESIGN.md §3):

    dθi/dt  = 2πν + Σ_{j≠i} w·sin(θj − θi − Φij),   Φij = ψj − ψi,  ψ = (0, ψ2, …, ψn)
    d²ri/dt² = α·((α/4)·(Ri − ri) − dri/dt),         Ri = Ai
    xi      = ri·(1 + cos θi)

All oscillators are coupled to all others. The coupling is not multiplied by rj (the paper
drops Ijspeert's rj factor). An action is (A1..An, ψ2..ψn): length 2n − 1.

With K > 1 harmonics (softarm_core.cpg_action) each oscillator also drives K − 1 phase-locked
harmonic oscillators, each with its own amplitude dynamics and a phase locked to k·θi + χk,i:

    dθk,i/dt = k·dθi/dt + n·w·sin(k·θi + χk,i − θk,i)
    xi       = ri·(1 + cos θi) + Σ_{k≥2} rk,i·(1 + cos θk,i)     ∈ [0, 2·Σ_k Ak,i]

K = 1 runs exactly the code of the paper's CPG.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from softarm_core.cpg_action import ActionLayout
from softarm_core.layout import SINGLE_MODULE

N_OSCILLATORS = SINGLE_MODULE.n_tendons  # of the default one-module arm
ACTION_LABEL = SINGLE_MODULE.action_label  # "A1,A2,A3,phi21,phi31"
TWO_PI = 2.0 * np.pi
_ZERO = np.zeros(1)


@dataclass(frozen=True)
class CPGConfig:
    """Shared CPG constants.

    alpha = 20 s⁻¹ makes the amplitude dynamics critically damped with a double pole at −α/2,
    i.e. a 0.1 s time constant (99 % of an amplitude step within ~0.66 s). With all-to-all
    coupling of three oscillators a phase error decays at rate 3w, so w = 3 s⁻¹ locks the phases
    in ~0.33 s (1/(3w)) per e-fold, slow enough that a new φ21/φ31 bends the command smoothly.
    """

    frequency_hz: float = 1.0
    alpha: float = 20.0
    coupling: float = 3.0

    def __post_init__(self) -> None:
        for name in ("frequency_hz", "alpha", "coupling"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0.0:
                raise ValueError(f"CPGConfig.{name} must be a finite positive number, got {value!r}")

    @property
    def omega(self) -> float:
        return TWO_PI * self.frequency_hz


def oscillator_count(action_size: int) -> int:
    """n for an action of 2n − 1 components (n >= 1)."""
    if action_size < 1 or action_size % 2 == 0:
        raise ValueError(f"a CPG action has 2n - 1 components (n amplitudes, n - 1 phases), got {action_size}")
    return (action_size + 1) // 2


def validate_actions(actions: np.ndarray, n_oscillators: int | None = None) -> np.ndarray:
    """Return actions as float array (..., 2n − 1); refuse NaN/inf and negative amplitudes.

    ``n_oscillators`` None: n from the last axis (any odd length).
    """
    a = np.asarray(actions, dtype=float)
    if a.ndim == 0:
        raise ValueError("CPG action must be a vector (A1..An, ψ2..ψn)")
    size = a.shape[-1]
    if n_oscillators is not None and size != 2 * n_oscillators - 1:
        raise ValueError(
            f"CPG action for {n_oscillators} oscillators must have {2 * n_oscillators - 1} "
            f"components (A1..A{n_oscillators}, ψ2..ψ{n_oscillators}), got shape {a.shape}"
        )
    n = oscillator_count(size)
    if not np.all(np.isfinite(a)):
        raise ValueError("CPG action contains NaN or inf")
    if np.any(a[..., :n] < 0.0):
        raise ValueError(f"CPG amplitudes A1..A{n} must be >= 0 (tendon shortening, metres)")
    return a


def phase_offsets(actions: np.ndarray) -> np.ndarray:
    """ψ = (0, ψ2, …, ψn) for actions (..., 2n − 1) → (..., n)."""
    a = np.asarray(actions, dtype=float)
    n = oscillator_count(a.shape[-1])
    return np.concatenate([np.zeros(a.shape[:-1] + (1,)), a[..., n:]], axis=-1)


def steady_outputs(actions: np.ndarray, t: np.ndarray, config: CPGConfig) -> np.ndarray:
    """Phase-locked, amplitude-converged tendon commands for a batch of actions.

    actions (..., 2n − 1), t (N,) → x (..., N, n) with xi = Ai·(1 + cos(ωt + ψi)).
    """
    return locked_outputs(validate_actions(actions), config.omega * np.asarray(t, dtype=float)[:, None])


def locked_outputs(actions: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """:func:`steady_outputs` for validated float actions (..., 2n − 1) at oscillator-1 phases
    ωt given as a column (N, 1): callers that evaluate many actions at the same times
    precompute the column and skip the validation (the simulator's single-trial hot path)."""
    n = (actions.shape[-1] + 1) // 2
    # ψ = (0, ψ2, …, ψn); one vector (a trial's action) without phase_offsets' general path.
    psi = np.concatenate((_ZERO, actions[n:])) if actions.ndim == 1 else phase_offsets(actions)
    theta = phase + psi[..., None, :]
    np.cos(theta, out=theta)
    theta += 1.0
    theta *= actions[..., None, :n]
    return theta


def harmonic_steady_outputs(actions: np.ndarray, t: np.ndarray, config: CPGConfig, layout: ActionLayout) -> np.ndarray:
    """:func:`steady_outputs` of K-harmonic actions (..., 2nK − 1) → x (..., N, n) with
    xi = Σ_k Ak,i·(1 + cos(k(ωt + ψi) + χk,i)); K = 1 is :func:`steady_outputs` itself."""
    if layout.harmonics == 1:
        return steady_outputs(layout.check(actions), t, config)
    amp, phase = layout.split(layout.check(actions))
    wt = config.omega * np.asarray(t, dtype=float)[:, None]  # (N, 1)
    x = np.zeros(amp.shape[:-2] + (wt.shape[0], layout.n_tendons))
    for k in range(1, layout.harmonics + 1):
        theta = k * (wt + phase[..., None, 0, :]) + (phase[..., None, k - 1, :] if k > 1 else 0.0)
        x += amp[..., None, k - 1, :] * (1.0 + np.cos(theta))
    return x


class CPGNetwork:
    """Streaming integrator: call :meth:`step` at the control rate, change parameters any time.

    New parameters act through the oscillator dynamics, so the outputs never jump. The state
    is one vector y = (θ1..n, r1..n, dr1..n) so an RK4 step is a handful of array operations.
    """

    def __init__(
        self,
        config: CPGConfig | None = None,
        action: np.ndarray | None = None,
        n_oscillators: int = N_OSCILLATORS,
        harmonics: int = 1,
    ) -> None:
        if n_oscillators < 1:
            raise ValueError(f"a CPG needs at least one oscillator, got {n_oscillators}")
        self.config = config or CPGConfig()
        self.n = n = int(n_oscillators)
        self.layout = ActionLayout(n, harmonics)
        self.harmonics = h = self.layout.harmonics
        # Harmonics 2..K: phases, amplitudes and amplitude rates, (K − 1)·n each, after (θ, r, ṙ).
        self._y = np.zeros(3 * n * h)
        self._target_amplitude = np.zeros(n)
        self._bias = np.zeros((n, n))
        self._harmonic_amplitude = np.zeros((h - 1, n))
        self._harmonic_phase = np.zeros((h - 1, n))  # χk,i
        self._k = np.arange(2, h + 1)[:, None]  # (K − 1, 1)
        self.time = 0.0
        if action is not None:
            self.set_action(action)
            # Start phase-locked so a fresh network needs no phase transient.
            self.theta = phase_offsets(self.action[: 2 * n - 1]) % TWO_PI
            if h > 1:
                locked = self._k * self.theta[None, :] + self._harmonic_phase
                self._y[3 * n : 3 * n + (h - 1) * n] = np.mod(locked, TWO_PI).ravel()

    theta = property(lambda self: self._y[: self.n], lambda self, v: self._y.__setitem__(slice(0, self.n), v))
    r = property(
        lambda self: self._y[self.n : 2 * self.n], lambda self, v: self._y.__setitem__(slice(self.n, 2 * self.n), v)
    )
    dr = property(
        lambda self: self._y[2 * self.n : 3 * self.n],
        lambda self, v: self._y.__setitem__(slice(2 * self.n, 3 * self.n), v),
    )

    @property
    def action(self) -> np.ndarray:
        base = np.concatenate([self._target_amplitude, self._bias[0, 1:]])
        if self.harmonics == 1:
            return base
        blocks = np.concatenate([self._harmonic_amplitude, self._harmonic_phase], axis=1).ravel()
        return np.concatenate([base, blocks])

    def set_action(self, action: np.ndarray) -> None:
        n = self.n
        if self.harmonics == 1:
            a = validate_actions(action, n)
        else:
            a = self.layout.check(action)
            if a.ndim != 1:
                raise ValueError(f"one CPG action at a time, got shape {a.shape}")
            blocks = a[2 * n - 1 :].reshape(self.harmonics - 1, 2 * n)
            self._harmonic_amplitude = blocks[:, :n].copy()
            self._harmonic_phase = blocks[:, n:].copy()
            a = a[: 2 * n - 1]
        psi = phase_offsets(a)
        self._target_amplitude = a[:n].copy()
        self._bias = psi[None, :] - psi[:, None]  # Φij = ψj − ψi

    def set_frequency(self, frequency_hz: float) -> None:
        self.config = CPGConfig(frequency_hz, self.config.alpha, self.config.coupling)

    def reset(self) -> None:
        self._y[:] = 0.0
        self.time = 0.0

    def _derivative(self, y: np.ndarray) -> np.ndarray:
        cfg, n = self.config, self.n
        theta, r, dr = y[:n], y[n : 2 * n], y[2 * n :]
        # [i, j] = θj − θi − Φij; the j = i term is sin(0) = 0.
        coupling = np.sin(theta[None, :] - theta[:, None] - self._bias).sum(axis=1)
        ddr = cfg.alpha * (0.25 * cfg.alpha * (self._target_amplitude - r) - dr)
        return np.concatenate([cfg.omega + cfg.coupling * coupling, dr, ddr])

    def _harmonic_derivative(self, y: np.ndarray) -> np.ndarray:
        """d/dt of the whole state with harmonics: the oscillators' own derivative, then the
        harmonic phases (locked to k·θi + χk,i at rate n·w) and amplitudes (the same dynamics)."""
        cfg, n, m = self.config, self.n, (self.harmonics - 1) * self.n
        base = self._derivative(y[: 3 * n])
        theta_h = y[3 * n : 3 * n + m].reshape(-1, n)
        r_h, dr_h = y[3 * n + m : 3 * n + 2 * m], y[3 * n + 2 * m :]
        lock = np.sin(self._k * y[:n] + self._harmonic_phase - theta_h)
        dtheta_h = self._k * base[:n] + (n * cfg.coupling) * lock
        ddr_h = cfg.alpha * (0.25 * cfg.alpha * (self._harmonic_amplitude.ravel() - r_h) - dr_h)
        return np.concatenate([base, dtheta_h.ravel(), dr_h, ddr_h])

    def step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance by dt seconds with classic RK4; return (x, dx/dt)."""
        if not np.isfinite(dt) or dt <= 0.0:
            raise ValueError(f"CPG step dt must be a finite positive number, got {dt!r}")
        y = self._y
        f = self._derivative if self.harmonics == 1 else self._harmonic_derivative
        k1 = f(y)
        k2 = f(y + 0.5 * dt * k1)
        k3 = f(y + 0.5 * dt * k2)
        k4 = f(y + dt * k3)
        y = y + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        # Wrapping each phase by whole turns leaves every sin(θj − θi − Φij) unchanged (and
        # every sin(k·θi + χ − θk,i): k is a whole number).
        y[: self.n] = np.mod(y[: self.n], TWO_PI)
        if self.harmonics > 1:
            m = (self.harmonics - 1) * self.n
            y[3 * self.n : 3 * self.n + m] = np.mod(y[3 * self.n : 3 * self.n + m], TWO_PI)
        self._y = y
        self.time += dt
        return self.outputs()

    def outputs(self) -> tuple[np.ndarray, np.ndarray]:
        """Current tendon commands x (m) and their rates dx/dt (m/s)."""
        n = self.n
        if self.harmonics > 1:
            return self._harmonic_outputs()
        dtheta = self._derivative(self._y)[:n]
        theta, r, dr = self._y[:n], self._y[n : 2 * n], self._y[2 * n :]
        cos_t = np.cos(theta)
        return r * (1.0 + cos_t), dr * (1.0 + cos_t) - r * np.sin(theta) * dtheta

    def _harmonic_outputs(self) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`outputs` with harmonics: every raised cosine summed per tendon."""
        n, m, y = self.n, (self.harmonics - 1) * self.n, self._y
        d = self._harmonic_derivative(y)
        theta = np.concatenate([y[:n], y[3 * n : 3 * n + m]]).reshape(-1, n)
        r = np.concatenate([y[n : 2 * n], y[3 * n + m : 3 * n + 2 * m]]).reshape(-1, n)
        dr = np.concatenate([y[2 * n : 3 * n], y[3 * n + 2 * m :]]).reshape(-1, n)
        dtheta = np.concatenate([d[:n], d[3 * n : 3 * n + m]]).reshape(-1, n)
        cos_t = np.cos(theta)
        x = (r * (1.0 + cos_t)).sum(axis=0)
        dx = (dr * (1.0 + cos_t) - r * np.sin(theta) * dtheta).sum(axis=0)
        return x, dx


def settling_time(
    old_action: np.ndarray,
    new_action: np.ndarray,
    config: CPGConfig,
    tolerance_m: float,
    window_s: float,
    dt: float = 0.01,
    horizon_s: float = 3.0,
) -> float:
    """Time after a change from ``old_action`` (phase-locked and amplitude-converged) to
    ``new_action`` from which a window of ``window_s`` averages the command error to at most
    ``tolerance_m``; ``horizon_s`` if it never does within it.

    The error at a time is the worst tendon's max_i |ri − Ai| + Ai·|wrap(θi − θ1 − ψi)|, metres
    of tendon command: what the CPG's own dynamics have still to converge. A window average,
    not the instantaneous error, because a feature estimate over the window sees the transient
    through that average; the critically damped amplitude tail would otherwise take ~0.7 s to
    reach 1 % of a step where the average gets there in ~0.4 s. ``dt`` is cpg_node's step at its
    default 100 Hz; K = 1 actions only.
    """
    old, new = validate_actions(old_action), validate_actions(new_action)
    if old.shape != new.shape or old.ndim != 1:
        raise ValueError(f"two actions of one CPG, got shapes {old.shape} and {new.shape}")
    n = oscillator_count(new.size)
    psi, target = phase_offsets(new), new[:n]
    steps = int(round(horizon_s / dt))
    window = max(1, int(round(window_s / dt)))
    # Amplitudes in closed form: from rest at the old amplitude the critically damped error is
    # (A_old − A)(1 + αt/2)·e^(−αt/2). Phases integrated (RK4) from the old locked offsets.
    x = 0.5 * config.alpha * dt * np.arange(steps + 1)
    amplitude_error = np.abs(old[:n] - target)[None, :] * ((1.0 + x) * np.exp(-x))[:, None]
    bias = psi[None, :] - psi[:, None]

    def rate(theta: np.ndarray) -> np.ndarray:  # ω drops out of the offsets θi − θ1
        return config.coupling * np.sin(theta[None, :] - theta[:, None] - bias).sum(axis=1)

    theta = phase_offsets(old).astype(float)
    phase_error = np.empty((steps + 1, n))
    for k in range(steps + 1):
        if k:
            k1 = rate(theta)
            k2 = rate(theta + 0.5 * dt * k1)
            k3 = rate(theta + 0.5 * dt * k2)
            theta = theta + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + rate(theta + dt * k3))
        phase_error[k] = np.abs((theta - theta[0] - psi + np.pi) % TWO_PI - np.pi)
    error = np.max(amplitude_error + target[None, :] * phase_error, axis=1)
    if steps < window:
        return horizon_s
    area = np.concatenate(([0.0], np.cumsum(0.5 * (error[1:] + error[:-1]) * dt)))
    mean = (area[window:] - area[:-window]) / (window * dt)
    late = np.nonzero(mean > tolerance_m)[0]  # the last window start still above the tolerance
    if late.size == 0:
        return 0.0
    return horizon_s if late[-1] + 1 >= mean.size else float((late[-1] + 1) * dt)
