"""Identification of a mismatched arm from a short excitation: the fit. ROS-free.

The excitation is :mod:`.identify_excitation`, the recording and its checks
:mod:`.identify_recording`, the parameters and what they predict :mod:`.identify_model` (which
also says what is observable), the overlay and the table :mod:`.identify_report`.

The fit (``scipy.optimize.least_squares``) starts from the nominal arm with the dead time and the
tracker frame found first, then fits everything to the tracker's poses, residuals weighted by the
tracker's noise.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from softarm_core.frames import matrix_rpy
from softarm_core.layout import ArmLayout, ModuleGeometry

from .calibration import ArmCalibration, SimModel
from .identify_model import Parameters, PoseModel, bounds, kabsch, pack, rotation_error, scales, unpack
from .identify_recording import IdentifyError, Recording, check_recording
from .pcc import tip_position

MAX_RMS_FRACTION = 0.2  # a fit that leaves more than this share of the pose motion unexplained failed
# Dead times tried on the nominal arm before the local fit: sim_node's command delay (0.1 s) plus a
# tracker's latency lies well inside; the local fit refines the step.
MAX_DELAY_S = 0.5
DELAY_STEP_S = 0.01
# The lag the local fit starts from, between none and a servo's tens of ms. The grid, run without
# a lag, finds delay + lag together, so the delay starts that much below the grid's best.
INITIAL_LAG_S = 0.02
# Poses averaged for the sensor's rest orientation on the tip: the excitation fades in from the
# straight arm, and 20 poses (0.25 s at 80 Hz) lie well inside the fade-in.
REST_POSES = 20
INTERIOR = 1e-9  # the start is moved this far inside the bounds (the trust-region method needs it)
# The fit's bounds: a fit that converges takes a few dozen evaluations per parameter and seconds of
# wall time on a 60 s excitation; one still running past these is not converging, and the user
# gets a refusal rather than a process that never ends.
MAX_NFEV_PER_PARAMETER = 200
FIT_BUDGET_S = 120.0


class _OutOfTime(Exception):
    """Raised from the residual when the fit has run FIT_BUDGET_S (least_squares has no time bound)."""


@dataclass
class Identification:
    model: SimModel  # the overlay's arm (L0 for the assumed bias)
    parameters: Parameters
    stderr: Parameters  # one standard error per parameter (from the Jacobian at the optimum)
    rms_m: float
    pose_spread_m: float
    duration_s: float
    poses: int
    source: str
    bias: tuple[float, ...]
    nfev: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def tracker_rpy_deg(self) -> tuple[float, float, float]:
        return self.model.calibration.tracker_rpy_deg


@dataclass(frozen=True)
class _Noise:
    """The residual weights: the tracker's position noise (m) and, when orientations are fitted,
    its orientation noise (rad)."""

    position_m: float
    orientation_rad: float | None

    @property
    def orient(self) -> bool:
        return self.orientation_rad is not None


def identify(
    rec: Recording,
    bias: float | Sequence[float] = ModuleGeometry().bias,
    initial: ArmLayout | None = None,
    position_noise_m: float = 3e-4,
    orientation_noise_deg: float | None = 0.2,
) -> Identification:
    """Fit the model to a recording; IdentifyError on bad input or a fit that does not explain it.

    Residuals are weighted by the tracker's noise: positions by ``position_noise_m``, orientations
    (when the recording has them and ``orientation_noise_deg`` is not None) by that angle. The
    orientation pins the bend angle directly, which decorrelates the rest length from the
    tracker's z offset (positions alone see it only through the arc's second-order shape)."""
    rec = check_recording(rec)
    n_mod = rec.n_tendons // 3
    biases = _biases(bias, n_mod)
    start = initial or ArmLayout.uniform(n_mod)
    if start.n_tendons != rec.n_tendons:
        raise IdentifyError(f"the recording has {rec.n_tendons} tendons, the initial arm is {start.describe()}")
    noise = _noise(rec, position_noise_m, orientation_noise_deg)
    model = PoseModel(rec, biases)
    init = initial_guess(model, rec, start, biases, mount=noise.orient)
    fit, lo, hi = _least_squares(model, rec, init, noise)
    params, rms, spread = _checked(fit, rec, lo, hi, n_mod, noise)
    try:
        calibration = ArmCalibration(
            tuple(params.gains), tuple(params.offsets), tuple(params.translation), matrix_rpy(params.rotation())
        )
        sim_model = SimModel(params.layout(biases), calibration, params.lag_s)
    except ValueError as exc:
        raise IdentifyError(f"{rec.source}: identified values out of range: {exc}") from exc
    duration = float(min(rec.command_t[-1], rec.pose_t[-1]) - rec.command_t[0])
    return Identification(
        sim_model,
        params,
        _stderr(fit, n_mod),
        rms,
        spread,
        duration,
        len(rec.pose_t),
        rec.source,
        biases,
        int(fit.nfev),
    )


def _biases(bias: float | Sequence[float], n_mod: int) -> tuple[float, ...]:
    biases = tuple(float(b) for b in (bias if isinstance(bias, Sequence) else [bias] * n_mod))
    if len(biases) != n_mod or not all(math.isfinite(b) and 0 <= b < 1 for b in biases):
        raise IdentifyError(f"bias: need {n_mod} values in [0, 1) m (one per module), got {list(biases)}")
    return biases


def _noise(rec: Recording, position_noise_m: float, orientation_noise_deg: float | None) -> _Noise:
    orient = rec.pose_q is not None and orientation_noise_deg is not None
    if not (math.isfinite(position_noise_m) and position_noise_m > 0):
        raise IdentifyError(f"position noise must be > 0 m, got {position_noise_m!r}")
    if not orient:
        return _Noise(position_noise_m, None)
    assert orientation_noise_deg is not None
    if not (math.isfinite(orientation_noise_deg) and orientation_noise_deg > 0):
        raise IdentifyError(f"orientation noise must be > 0 deg, got {orientation_noise_deg!r}")
    return _Noise(position_noise_m, math.radians(orientation_noise_deg))


def initial_guess(
    model: PoseModel, rec: Recording, start: ArmLayout, biases: tuple[float, ...], mount: bool
) -> Parameters:
    """Dead time and tracker frame on the ``start`` arm: a grid over δ, the rigid fit in closed form
    (any rotation, even upside down), so the local fit starts in the right basin. With ``mount``
    also the sensor's mount on the tip: the measured rest orientation against the frame's rotation."""
    from scipy.spatial.transform import Rotation

    n = rec.n_tendons
    rest0 = np.array([g.rest_length - g.bias for g in start.modules])
    radius0 = np.array([g.actuator_radius for g in start.modules])
    best = None
    for delay in np.arange(0.0, MAX_DELAY_S + 0.1 * DELAY_STEP_S, DELAY_STEP_S):  # MAX_DELAY_S included
        x = model.motor(0.0, float(delay))
        p0 = Parameters(rest0, radius0, np.ones(n), np.zeros(n), 0.0, float(delay), np.zeros(3), np.zeros(3))
        base = tip_position(x, p0.layout(biases))
        r, t, rms = kabsch(base, rec.pose_p)
        if best is None or rms < best[0]:
            best = (rms, float(delay), r, t)
    assert best is not None
    _, delay0, r0, t0 = best
    frame = Rotation.from_matrix(r0)
    init = Parameters(
        rest0,
        radius0,
        np.ones(n),
        np.zeros(n),
        INITIAL_LAG_S,
        max(0.0, delay0 - INITIAL_LAG_S),
        frame.as_rotvec(),
        t0,
    )
    if not mount:
        return init
    assert rec.pose_q is not None
    rest = Rotation.from_quat(rec.pose_q[:REST_POSES]).mean()
    return replace(init, mount_rotvec=(frame.inv() * rest).as_rotvec())


def _least_squares(model: PoseModel, rec: Recording, init: Parameters, noise: _Noise) -> tuple[Any, Any, Any]:
    """The local fit from ``init``: scipy's result and the bounds it ran in."""
    from scipy.optimize import least_squares

    n_mod = rec.n_tendons // 3
    lo, hi = bounds(n_mod, noise.orient)
    x0 = np.clip(pack(init, noise.orient), lo + INTERIOR, hi - INTERIOR)
    deadline = time.monotonic() + FIT_BUDGET_S

    def residual(v: np.ndarray) -> np.ndarray:
        if time.monotonic() > deadline:
            raise _OutOfTime
        p = unpack(v, n_mod)
        if noise.orientation_rad is None:
            return ((model.predict(p) - rec.pose_p) / noise.position_m).ravel()
        assert rec.pose_q is not None
        pos, q = model.predict_pose(p)
        ang = rotation_error(q, rec.pose_q) / noise.orientation_rad
        return np.concatenate([((pos - rec.pose_p) / noise.position_m).ravel(), ang.ravel()])

    try:
        fit = least_squares(
            residual,
            x0,
            bounds=(lo, hi),
            x_scale=scales(n_mod, noise.orient),
            method="trf",
            xtol=1e-10,
            ftol=1e-10,
            gtol=1e-10,
            max_nfev=int(MAX_NFEV_PER_PARAMETER * len(x0)),
        )
    except _OutOfTime:
        raise IdentifyError(f"{rec.source}: the fit did not converge within {FIT_BUDGET_S:g} s") from None
    return fit, lo, hi


def _checked(
    fit: Any, rec: Recording, lo: np.ndarray, hi: np.ndarray, n_mod: int, noise: _Noise
) -> tuple[Parameters, float, float]:
    """The fitted parameters, the RMS position residual and the pose motion (m); IdentifyError
    for a fit that did not converge, does not explain the poses or ran into a bound."""
    m = len(rec.pose_t)
    params = unpack(fit.x, n_mod)
    rms = float(np.sqrt(np.mean(np.sum((fit.fun[: 3 * m].reshape(-1, 3) * noise.position_m) ** 2, axis=1))))
    spread = float(np.sqrt(np.mean(np.sum((rec.pose_p - rec.pose_p.mean(0)) ** 2, axis=1))))
    if not fit.success and fit.status <= 0:
        raise IdentifyError(f"{rec.source}: the fit did not converge ({fit.message})")
    if rms > MAX_RMS_FRACTION * spread:
        raise IdentifyError(
            f"{rec.source}: the PCC model does not explain the poses: {rms * 1e3:.2f} mm RMS left "
            f"of {spread * 1e3:.2f} mm RMS motion (wrong topics, tendon order, or not this arm)"
        )
    stuck = np.isclose(fit.x, lo, rtol=0, atol=1e-6 * (hi - lo)) | np.isclose(fit.x, hi, rtol=0, atol=1e-6 * (hi - lo))
    stuck[7 * n_mod] = False  # the lag (after rest arcs, radii, gains and free offsets): 0 is plausible
    if stuck.any():
        raise IdentifyError(
            f"{rec.source}: the fit ran into the bounds of parameters {np.flatnonzero(stuck).tolist()}"
            " (out of range): not identifiable from this recording"
        )
    return params, rms, spread


def _stderr(fit: Any, n_mod: int) -> Parameters:
    """One standard error per parameter from J at the optimum (residuals scaled by the noise, the
    scale then estimated from what is left); tendon 1's offset
    (minus the sum of the module's others, the gauge) from their covariance."""
    j = fit.jac
    dof = max(1, fit.fun.size - j.shape[1])
    cov = np.linalg.pinv(j.T @ j) * (float(fit.fun @ fit.fun) / dof)
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    p = unpack(se, n_mod)
    offsets = p.offsets.reshape(n_mod, 3).copy()
    first = 5 * n_mod  # the free offsets follow rest arcs, radii and gains
    for k in range(n_mod):
        block = cov[first + 2 * k : first + 2 * k + 2, first + 2 * k : first + 2 * k + 2]
        offsets[k, 0] = math.sqrt(max(0.0, float(block.sum())))
        offsets[k, 1:] = se[first + 2 * k : first + 2 * k + 2]
    return replace(p, offsets=offsets.ravel())
