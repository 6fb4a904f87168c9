"""Coupled phase/amplitude oscillators driving the tendon motors (docs/DESIGN.md §3, paper eq. 1).

One oscillator per tendon of the arm (3N for N modules of three tendons, docs/DESIGN.md §3):

    dθi/dt  = 2πν + Σ_{j≠i} w·sin(θj − θi − Φij),   Φij = ψj − ψi,  ψ = (0, ψ2, …, ψn)
    d²ri/dt² = α·((α/4)·(Ri − ri) − dri/dt),         Ri = Ai
    xi      = ri·(1 + cos θi)

All oscillators are coupled to all others. The coupling is not multiplied by rj (the paper
drops Ijspeert's rj factor). An action is (A1..An, ψ2..ψn): length 2n − 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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


class CPGNetwork:
    """Streaming integrator: call :meth:`step` at the control rate, change parameters any time.

    New parameters act through the oscillator dynamics, so the outputs never jump. The state
    is one vector y = (θ1..n, r1..n, dr1..n) so an RK4 step is a handful of array operations.
    """

    def __init__(
        self, config: CPGConfig | None = None, action: np.ndarray | None = None, n_oscillators: int = N_OSCILLATORS
    ) -> None:
        if n_oscillators < 1:
            raise ValueError(f"a CPG needs at least one oscillator, got {n_oscillators}")
        self.config = config or CPGConfig()
        self.n = n = int(n_oscillators)
        self._y = np.zeros(3 * n)
        self._target_amplitude = np.zeros(n)
        self._bias = np.zeros((n, n))
        self.time = 0.0
        if action is not None:
            self.set_action(action)
            # Start phase-locked so a fresh network needs no phase transient.
            self.theta = phase_offsets(self.action) % TWO_PI

    theta = property(lambda self: self._y[: self.n], lambda self, v: self._y.__setitem__(slice(0, self.n), v))
    r = property(
        lambda self: self._y[self.n : 2 * self.n], lambda self, v: self._y.__setitem__(slice(self.n, 2 * self.n), v)
    )
    dr = property(
        lambda self: self._y[2 * self.n :], lambda self, v: self._y.__setitem__(slice(2 * self.n, 3 * self.n), v)
    )

    @property
    def action(self) -> np.ndarray:
        return np.concatenate([self._target_amplitude, self._bias[0, 1:]])

    def set_action(self, action: np.ndarray) -> None:
        a = validate_actions(action, self.n)
        psi = phase_offsets(a)
        self._target_amplitude = a[: self.n].copy()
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

    def step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance by dt seconds with classic RK4; return (x, dx/dt)."""
        if not np.isfinite(dt) or dt <= 0.0:
            raise ValueError(f"CPG step dt must be a finite positive number, got {dt!r}")
        y = self._y
        k1 = self._derivative(y)
        k2 = self._derivative(y + 0.5 * dt * k1)
        k3 = self._derivative(y + 0.5 * dt * k2)
        k4 = self._derivative(y + dt * k3)
        y = y + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        # Wrapping each phase by whole turns leaves every sin(θj − θi − Φij) unchanged.
        y[: self.n] = np.mod(y[: self.n], TWO_PI)
        self._y = y
        self.time += dt
        return self.outputs()

    def outputs(self) -> tuple[np.ndarray, np.ndarray]:
        """Current tendon commands x (m) and their rates dx/dt (m/s)."""
        n = self.n
        dtheta = self._derivative(self._y)[:n]
        theta, r, dr = self._y[:n], self._y[n : 2 * n], self._y[2 * n :]
        cos_t = np.cos(theta)
        return r * (1.0 + cos_t), dr * (1.0 + cos_t) - r * np.sin(theta) * dtheta
