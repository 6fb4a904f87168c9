"""Identification of a mismatched arm from a short excitation (issue 8, item 4). ROS-free.

What is fitted (``scipy.optimize.least_squares``, tip positions as the tracker reports them):

* per module the PCC geometry: the rest arc length L0 − b and the actuator distance d;
* per tendon the gain g and offset o between motor position and arm (x_arm = g·x + o);
* the actuator lag τ (first order) and the dead time δ from a command's stamp to the pose stamps
  it shows in (sim_node's ``command_delay_s`` + the tracker latency; not a geometry parameter);
* the tracker frame: rotation R and offset t with p_tracker = R·p_base + t.

Not every parameter is observable: in the PCC model a module's actuator lengths are
li = L0 − b − (gi·xi + oi), so L0, b and a common offset of its three tendons enter only as
L0 − b − ō. The fit therefore uses the gauge "offsets have zero mean per module", identifies
L0 − b − ō, and reports L0 for an assumed bias b (``--bias``, default the nominal 0.01 m). The
model so written predicts exactly the poses of the true arm.

Excitation (:func:`excitation`): a multisine per tendon. The frequency lines k·f0 of the band
[f_min, f_max] are dealt round-robin to the tendons, so each line is driven by one tendon only
and every tendon has lines across the whole band: the gains of different tendons are not
confounded, the low lines see the arm's static map (geometry, gains, offsets), the high ones
the lag (at 2 Hz ωτ = 0.63 for τ = 50 ms: a 15 % drop and 0.56 rad of phase, against a pure
delay's phase only). Schroeder phases keep the crest factor low; each tendon's signal is
scaled to span the working range [low, high] (the CPG's x = A(1 + cos) covers [0, 0.04] m), so
the axial shortening (which separates gain from d) and the PCC nonlinearity are visible. A
raised-cosine fade-in starts it from the straight arm without a step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from softarm_core.atomic import atomic_open
from softarm_core.frames import matrix_rpy, quat_multiply
from softarm_core.layout import ArmLayout, ModuleGeometry

from .calibration import ArmCalibration, SimModel
from .pcc import tip_pose, tip_position

MAX_EXCITATION_S = 60.0
MIN_EXCITATION_S = 5.0
MIN_COMMAND_SPREAD_M = 1e-3  # peak-to-peak of the tendon commands below this: nothing was excited
# RMS tip motion below this under the excitation (which moves a working arm's tip by tens of mm):
# the arm does not move, what the poses show is tracker noise and drift.
MIN_POSE_RMS_M = 2e-3
MAX_RMS_FRACTION = 0.2  # a fit that leaves more than this share of the pose motion unexplained failed
GRID_S = 0.005  # the lag is integrated on this grid (first-order hold; smooth inputs up to a few Hz)


class IdentifyError(ValueError):
    """Bad input or a failed fit: the message says why; nothing is written."""


# ------------------------------------------------------------------ excitation


@dataclass(frozen=True)
class ExcitationDesign:
    duration_s: float = 40.0
    rate_hz: float = 100.0
    f_min_hz: float = 0.1
    f_max_hz: float = 2.0
    low_m: float = 0.002
    high_m: float = 0.038
    fade_s: float = 2.0

    def __post_init__(self) -> None:
        if not (MIN_EXCITATION_S <= self.duration_s <= MAX_EXCITATION_S):
            raise ValueError(
                f"excitation duration must lie in [{MIN_EXCITATION_S:g}, {MAX_EXCITATION_S:g}] s, "
                f"got {self.duration_s!r}"
            )
        if not (10.0 <= self.rate_hz <= 1000.0):
            raise ValueError(f"command rate must lie in [10, 1000] Hz, got {self.rate_hz!r}")
        if not (0.0 < self.f_min_hz < self.f_max_hz <= self.rate_hz / 10.0):
            raise ValueError(f"need 0 < f_min < f_max <= rate/10, got {self.f_min_hz!r}, {self.f_max_hz!r}")
        if not (0.0 <= self.low_m < self.high_m <= 0.06):
            raise ValueError(
                f"need 0 <= low < high <= 0.06 m (sim_node's max_tendon), got {self.low_m!r}, {self.high_m!r}"
            )
        if not (0.0 <= self.fade_s < self.duration_s / 2):
            raise ValueError(f"fade_s must lie in [0, duration/2), got {self.fade_s!r}")


def excitation(
    n_tendons: int, design: ExcitationDesign = ExcitationDesign()
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times (K,), tendon positions (K, n) and velocities (K, n) of the multisine excitation."""
    d = design
    t = np.arange(round(d.duration_s * d.rate_hz) + 1) / d.rate_hz
    f0 = 1.0 / d.duration_s
    lines = np.arange(math.ceil(d.f_min_hz / f0), math.floor(d.f_max_hz / f0) + 1)
    if len(lines) < 2 * n_tendons:
        raise ValueError(
            f"the band [{d.f_min_hz:g}, {d.f_max_hz:g}] Hz holds {len(lines)} lines of "
            f"{f0:g} Hz: too few for {n_tendons} tendons (lengthen the excitation)"
        )
    x = np.empty((len(t), n_tendons))
    v = np.empty_like(x)
    for j in range(n_tendons):
        k = lines[j::n_tendons].astype(float)
        m = np.arange(1, len(k) + 1)
        phase = -np.pi * m * (m - 1) / len(k)  # Schroeder
        w = 2 * np.pi * f0 * k
        arg = np.outer(t, w) + phase
        s, ds = np.cos(arg).sum(1), -(np.sin(arg) * w).sum(1)
        lo, hi = s.min(), s.max()
        scale = (d.high_m - d.low_m) / (hi - lo)
        x[:, j] = d.low_m + (s - lo) * scale
        v[:, j] = ds * scale
    if d.fade_s > 0:  # raised-cosine fade-in from the straight arm (x = 0)
        r = np.clip(t / d.fade_s, 0.0, 1.0)
        fade, dfade = 0.5 - 0.5 * np.cos(np.pi * r), np.where(r < 1.0, 0.5 * np.pi / d.fade_s * np.sin(np.pi * r), 0.0)
        v = v * fade[:, None] + x * dfade[:, None]
        x = x * fade[:, None]
    return t, x, v


# ------------------------------------------------------------------ recordings


@dataclass
class Recording:
    """Commanded tendons (cpg/command) and tracker poses, stamps in seconds (header stamps)."""

    command_t: np.ndarray  # (K,)
    command_x: np.ndarray  # (K, n) m
    pose_t: np.ndarray  # (M,)
    pose_p: np.ndarray  # (M, 3) m
    command_v: np.ndarray | None = None  # (K, n) m/s, when every command carried velocities
    source: str = "recording"
    pose_q: np.ndarray | None = None  # (M, 4) quaternions (x, y, z, w), when the tracker reports them

    def __post_init__(self) -> None:
        self.command_t = np.asarray(self.command_t, dtype=float).reshape(-1)
        self.command_x = np.asarray(self.command_x, dtype=float)
        self.pose_t = np.asarray(self.pose_t, dtype=float).reshape(-1)
        self.pose_p = np.asarray(self.pose_p, dtype=float).reshape(-1, 3)
        if self.command_v is not None:
            self.command_v = np.asarray(self.command_v, dtype=float)
        if self.pose_q is not None:
            self.pose_q = np.asarray(self.pose_q, dtype=float).reshape(-1, 4)

    @property
    def n_tendons(self) -> int:
        return self.command_x.shape[1] if self.command_x.ndim == 2 else 0


def _stamp(stamp: Any) -> float:
    return (int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)) * 1e-9


def read_bag(path: str | Path, namespace: str = "/softarm") -> Recording:
    """cpg/command and tracker/pose of a rosbag2 directory (MCAP or sqlite3), read with rosbags."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    command_topic, pose_topic = f"{ns}/cpg/command", f"{ns}/tracker/pose"
    if not path.exists():
        raise IdentifyError(f"no bag at {path}")
    store = get_typestore(Stores.ROS2_JAZZY)
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises its own error types for a missing metadata.yaml etc.
        raise IdentifyError(f"{path} is not a rosbag2 directory: {exc}") from exc
    try:
        topics = sorted({c.topic for c in reader.connections})
        by_topic = {c.topic: c for c in reader.connections}
        for topic, kind in (
            (pose_topic, "geometry_msgs/msg/PoseStamped"),
            (command_topic, "sensor_msgs/msg/JointState"),
        ):
            if topic not in by_topic:
                raise IdentifyError(f"{path} has no {topic} messages (topics: {', '.join(topics) or 'none'})")
            if by_topic[topic].msgtype != kind:
                raise IdentifyError(f"{path}: {topic} is {by_topic[topic].msgtype}, not {kind}")
        commands: list[tuple[float, list[str], np.ndarray, np.ndarray]] = []
        poses: list[tuple[float, tuple[float, ...]]] = []
        conns = [by_topic[command_topic], by_topic[pose_topic]]
        for conn, _, raw in reader.messages(connections=conns):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == pose_topic:
                p, q = msg.pose.position, msg.pose.orientation
                poses.append((_stamp(msg.header.stamp), (p.x, p.y, p.z, q.x, q.y, q.z, q.w)))
            else:
                commands.append(
                    (
                        _stamp(msg.header.stamp),
                        list(msg.name),
                        np.asarray(msg.position, dtype=float),
                        np.asarray(msg.velocity, dtype=float),
                    )
                )
    finally:
        reader.close()
    if not poses:
        raise IdentifyError(f"{path} has no {pose_topic} messages (topics: {', '.join(topics)})")
    if not commands:
        raise IdentifyError(f"{path} has no {command_topic} messages (topics: {', '.join(topics)})")
    return recording_from_messages(commands, poses, f"{path}")


def recording_from_messages(
    commands: Sequence[tuple[float, list[str], np.ndarray, np.ndarray]],
    poses: Sequence[tuple[float, Sequence[float]]],
    source: str,
) -> Recording:
    """Commands ordered by joint name (tendon_1..tendon_3N) and both streams by stamp; commands are
    (stamp, names, positions, velocities), poses (stamp, (x, y, z[, qx, qy, qz, qw])), as read
    from a bag or received live."""
    names = commands[0][1]
    n = len(names)
    if n == 0 or n % 3:
        raise IdentifyError(f"{source}: cpg/command names {names}: need tendon_1..tendon_3N")
    want = [f"tendon_{j}" for j in range(1, n + 1)]
    if sorted(names, key=_natural) != want:
        raise IdentifyError(f"{source}: cpg/command names {names} are not tendon_1..tendon_{n}")
    t, x, v = [], [], []
    for stamp, msg_names, pos, vel in commands:
        if msg_names != names or len(pos) != n:
            raise IdentifyError(f"{source}: cpg/command changes its joints ({msg_names} after {names})")
        order = [msg_names.index(w) for w in want]
        t.append(stamp)
        x.append(pos[order])
        v.append(vel[order] if len(vel) == n else None)
    velocities = None if any(row is None for row in v) else np.array(v)
    pose = np.array([p for _, p in poses], dtype=float).reshape(len(poses), -1)
    quats = pose[:, 3:7] if pose.shape[1] == 7 else None
    if quats is not None and not np.all(np.abs(np.linalg.norm(quats, axis=1) - 1.0) < 1e-3):
        quats = None  # a tracker without orientation (zeros) or garbage: positions only
    return Recording(np.array(t), np.array(x), np.array([s for s, _ in poses]), pose[:, :3], velocities, source, quats)


def _natural(name: str) -> tuple[str, int]:
    head, _, tail = name.rpartition("_")
    return (head, int(tail)) if tail.isdigit() else (name, 0)


# ------------------------------------------------------------------ the model


@dataclass(frozen=True)
class Parameters:
    """One point of the fit (the gauge: offsets of zero mean per module)."""

    rest_arc: np.ndarray  # (N,) L0 − b − ō per module, m
    radius: np.ndarray  # (N,) d, m
    gains: np.ndarray  # (n,)
    offsets: np.ndarray  # (n,) m, zero mean per module
    lag_s: float
    delay_s: float
    rotvec: np.ndarray  # (3,) rad: R = exp(rotvec)
    translation: np.ndarray  # (3,) m
    # The tracker sensor's rotation on the tip (fitted only with orientations): q = q_R ⊗ q_tip ⊗ q_mount.
    mount_rotvec: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def rotation(self) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        return Rotation.from_rotvec(self.rotvec).as_matrix()

    def layout(self, bias: Sequence[float]) -> ArmLayout:
        return ArmLayout(
            tuple(ModuleGeometry(float(s + b), float(d), float(b)) for s, d, b in zip(self.rest_arc, self.radius, bias))
        )


def _pack(p: Parameters, orient: bool) -> np.ndarray:
    n_mod = len(p.rest_arc)
    free_offsets = p.offsets.reshape(n_mod, 3)[:, 1:].ravel()  # tendon 1's offset is minus the others'
    return np.concatenate(
        [p.rest_arc, p.radius, p.gains, free_offsets, [p.lag_s, p.delay_s], p.rotvec, p.translation]
        + ([p.mount_rotvec] if orient else [])
    )


def _unpack(v: np.ndarray, n_mod: int) -> Parameters:
    n = 3 * n_mod
    i = 0

    def take(k: int) -> np.ndarray:
        nonlocal i
        out = v[i : i + k]
        i += k
        return out

    rest, radius, gains, free = take(n_mod), take(n_mod), take(n), take(2 * n_mod).reshape(n_mod, 2)
    offsets = np.concatenate([-free.sum(1, keepdims=True), free], axis=1).ravel()
    lag, delay = take(2)
    rot, trans = take(3), take(3)
    mount = take(3) if len(v) > i else np.zeros(3)
    return Parameters(rest, radius, gains, offsets, float(lag), float(delay), rot, trans, mount)


def _bounds(n_mod: int, orient: bool) -> tuple[np.ndarray, np.ndarray]:
    n = 3 * n_mod
    lo = np.concatenate(
        [[0.02] * n_mod, [0.002] * n_mod, [0.1] * n, [-0.05] * 2 * n_mod, [0.0, 0.0], [-4 * np.pi] * 3, [-10.0] * 3]
        + ([[-4 * np.pi] * 3] if orient else [])
    )
    hi = np.concatenate(
        [[5.0] * n_mod, [1.0] * n_mod, [10.0] * n, [0.05] * 2 * n_mod, [2.0, 2.0], [4 * np.pi] * 3, [10.0] * 3]
        + ([[4 * np.pi] * 3] if orient else [])
    )
    return lo, hi


def _scales(n_mod: int, orient: bool) -> np.ndarray:
    n = 3 * n_mod
    return np.concatenate(
        [[0.01] * n_mod, [0.005] * n_mod, [0.05] * n, [0.001] * 2 * n_mod, [0.01, 0.01], [0.01] * 3, [0.005] * 3]
        + ([[0.01] * 3] if orient else [])
    )


class _Model:
    """Predicted tracker positions at the pose stamps for a parameter vector."""

    def __init__(self, rec: Recording, bias: Sequence[float]) -> None:
        from scipy.interpolate import CubicHermiteSpline

        self.t0 = float(rec.command_t[0])
        ct = rec.command_t - self.t0
        self.cmd_range = (ct[0], ct[-1])
        if rec.command_v is not None:  # what sim_node reconstructs between commands
            spline = CubicHermiteSpline(ct, rec.command_x, rec.command_v, axis=0)
            self.command = lambda t: spline(np.clip(t, *self.cmd_range))
        else:
            self.command = lambda t: np.stack(
                [np.interp(t, ct, rec.command_x[:, j]) for j in range(rec.n_tendons)], axis=1
            )
        self.pose_t = rec.pose_t - self.t0
        self.grid = np.arange(min(ct[0], self.pose_t.min()) - GRID_S, self.pose_t.max() + 2 * GRID_S, GRID_S)
        k = np.clip(np.searchsorted(self.grid, self.pose_t, side="right") - 1, 0, len(self.grid) - 2)
        self.index, self.weight = k, ((self.pose_t - self.grid[k]) / GRID_S)[:, None]
        self.bias = tuple(bias)
        self.n_mod = rec.n_tendons // 3

    def motor(self, lag_s: float, delay_s: float) -> np.ndarray:
        """Lagged motor positions at the pose stamps (M, n): exact first-order lag of the delayed
        command, linear between grid points (first-order hold)."""
        from scipy.signal import lfilter

        u = self.command(self.grid - delay_s)
        a = math.exp(-GRID_S / lag_s) if lag_s > 0 else 0.0
        c = lag_s * (1.0 - a) / GRID_S
        b0, b1 = 1.0 - c, c - a
        y, _ = lfilter([b0, b1], [1.0, -a], u, axis=0, zi=(u[0] * (1.0 - b0))[None, :])  # at rest on u[0]
        return y[self.index] * (1.0 - self.weight) + y[self.index + 1] * self.weight

    def predict(self, p: Parameters) -> np.ndarray:
        x = self.motor(p.lag_s, p.delay_s) * p.gains + p.offsets
        base = tip_position(x, p.layout(self.bias))
        return base @ p.rotation().T + p.translation

    def predict_pose(self, p: Parameters) -> tuple[np.ndarray, np.ndarray]:
        from scipy.spatial.transform import Rotation

        x = self.motor(p.lag_s, p.delay_s) * p.gains + p.offsets
        base, q = tip_pose(x, p.layout(self.bias))
        q_r = Rotation.from_rotvec(p.rotvec).as_quat()
        q = quat_multiply(quat_multiply(q_r, q), Rotation.from_rotvec(p.mount_rotvec).as_quat())
        return base @ p.rotation().T + p.translation, q


def rotation_error(q_model: np.ndarray, q_meas: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) of q_model⁻¹ ⊗ q_meas, rad (small-angle exact to 2nd order)."""
    conj = q_model * np.array([-1.0, -1.0, -1.0, 1.0])
    d = quat_multiply(conj, q_meas)
    return 2.0 * d[..., :3] * np.sign(d[..., 3:4] + 1e-300)


def _kabsch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """R, t minimising |R a + t − b| over rows, and the RMS left."""
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    s = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    r = vt.T @ s @ u.T
    t = cb - r @ ca
    return r, t, float(np.sqrt(np.mean(np.sum((a @ r.T + t - b) ** 2, axis=1))))


# ------------------------------------------------------------------ the fit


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


def check_recording(rec: Recording) -> Recording:
    """Refuse what cannot identify anything; returns the recording trimmed to the excitation."""
    if rec.n_tendons == 0 or rec.n_tendons % 3:
        raise IdentifyError(f"{rec.source}: commands need 3N tendons, got shape {rec.command_x.shape}")
    if len(rec.pose_t) == 0:
        raise IdentifyError(f"{rec.source}: no tracker/pose messages")
    if len(rec.command_t) < 10:
        raise IdentifyError(f"{rec.source}: {len(rec.command_t)} cpg/command messages: not an excitation")
    finite = np.all(np.isfinite(rec.command_x), axis=1) & np.isfinite(rec.command_t)
    order = np.argsort(rec.command_t[finite], kind="stable")
    ct, cx = rec.command_t[finite][order], rec.command_x[finite][order]
    cv = None if rec.command_v is None else rec.command_v[finite][order]
    keep = np.concatenate([[True], np.diff(ct) > 0])  # one command per stamp
    ct, cx = ct[keep], cx[keep]
    cv = None if cv is None or not np.all(np.isfinite(cv[keep])) else cv[keep]
    spread = float(np.max(np.ptp(cx, axis=0)))
    if spread < MIN_COMMAND_SPREAD_M:
        raise IdentifyError(
            f"{rec.source}: the tendon commands span {spread * 1e3:.2f} mm: nothing was excited "
            "(publish the excitation: softarm-identify live, with cpg_node stopped)"
        )
    ok = np.all(np.isfinite(rec.pose_p), axis=1) & (rec.pose_t >= ct[0]) & (rec.pose_t <= ct[-1] + 1.0)
    pt, pp = rec.pose_t[ok], rec.pose_p[ok]
    pq = None if rec.pose_q is None else rec.pose_q[ok]
    if len(pt) < 50:
        raise IdentifyError(
            f"{rec.source}: {len(pt)} tracker poses during the {ct[-1] - ct[0]:.1f} s of "
            "commands: too few (are both on the same clock?)"
        )
    duration = float(min(ct[-1], pt[-1]) - ct[0])
    if duration < MIN_EXCITATION_S:
        raise IdentifyError(
            f"{rec.source}: {duration:.1f} s of excitation with poses: need at least {MIN_EXCITATION_S:g} s"
        )
    pose_rms = float(np.sqrt(np.mean(np.sum((pp - pp.mean(0)) ** 2, axis=1))))
    if pose_rms < MIN_POSE_RMS_M:
        raise IdentifyError(
            f"{rec.source}: the arm does not move: the tracker poses vary by "
            f"{pose_rms * 1e3:.2f} mm RMS "
            f"while the commands span {spread * 1e3:.1f} mm (arm powered? motors enabled? tracker "
            "sensor on the tip?)"
        )
    return Recording(ct, cx, pt, pp, cv, rec.source, pq)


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
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    rec = check_recording(rec)
    n = rec.n_tendons
    n_mod = n // 3
    biases = tuple(float(b) for b in (bias if isinstance(bias, Sequence) else [bias] * n_mod))
    if len(biases) != n_mod or not all(math.isfinite(b) and 0 <= b < 1 for b in biases):
        raise IdentifyError(f"bias: need {n_mod} values in [0, 1) m (one per module), got {list(biases)}")
    start = initial or ArmLayout.uniform(n_mod)
    if start.n_tendons != n:
        raise IdentifyError(f"the recording has {n} tendons, the initial arm is {start.describe()}")
    model = _Model(rec, biases)
    rest0 = np.array([g.rest_length - g.bias for g in start.modules])
    radius0 = np.array([g.actuator_radius for g in start.modules])

    # Dead time and tracker frame first, on the nominal arm: a grid over δ, the rigid fit in closed
    # form (any rotation, even upside down), so the local fit starts in the right basin.
    best = None
    for delay in np.arange(0.0, 0.5001, 0.01):
        x = model.motor(0.0, float(delay))
        p0 = Parameters(rest0, radius0, np.ones(n), np.zeros(n), 0.0, float(delay), np.zeros(3), np.zeros(3))
        base = tip_position(x, p0.layout(biases))
        r, t, rms = _kabsch(base, rec.pose_p)
        if best is None or rms < best[0]:
            best = (rms, float(delay), r, t)
    _, delay0, r0, t0 = best
    lag0 = 0.02
    init = Parameters(
        rest0, radius0, np.ones(n), np.zeros(n), lag0, max(0.0, delay0 - lag0), Rotation.from_matrix(r0).as_rotvec(), t0
    )
    orient = rec.pose_q is not None and orientation_noise_deg is not None
    if not (math.isfinite(position_noise_m) and position_noise_m > 0):
        raise IdentifyError(f"position noise must be > 0 m, got {position_noise_m!r}")
    if orient and not (math.isfinite(orientation_noise_deg) and orientation_noise_deg > 0):
        raise IdentifyError(f"orientation noise must be > 0 deg, got {orientation_noise_deg!r}")
    if orient:  # the sensor's mount on the tip: measured rest orientation vs the frame's rotation
        rest = Rotation.from_quat(rec.pose_q[:20]).mean()
        init = replace(init, mount_rotvec=(Rotation.from_matrix(r0).inv() * rest).as_rotvec())
    lo, hi = _bounds(n_mod, orient)
    x0 = np.clip(_pack(init, orient), lo + 1e-9, hi - 1e-9)
    m = len(rec.pose_t)

    def residual(v: np.ndarray) -> np.ndarray:
        p = _unpack(v, n_mod)
        if not orient:
            return ((model.predict(p) - rec.pose_p) / position_noise_m).ravel()
        pos, q = model.predict_pose(p)
        ang = rotation_error(q, rec.pose_q) / math.radians(orientation_noise_deg)
        return np.concatenate([((pos - rec.pose_p) / position_noise_m).ravel(), ang.ravel()])

    fit = least_squares(
        residual,
        x0,
        bounds=(lo, hi),
        x_scale=_scales(n_mod, orient),
        method="trf",
        xtol=1e-10,
        ftol=1e-10,
        gtol=1e-10,
        max_nfev=200 * len(x0),
    )
    params = _unpack(fit.x, n_mod)
    rms = float(np.sqrt(np.mean(np.sum((fit.fun[: 3 * m].reshape(-1, 3) * position_noise_m) ** 2, axis=1))))
    spread = float(np.sqrt(np.mean(np.sum((rec.pose_p - rec.pose_p.mean(0)) ** 2, axis=1))))
    if not fit.success and fit.status <= 0:
        raise IdentifyError(f"{rec.source}: the fit did not converge ({fit.message})")
    if rms > MAX_RMS_FRACTION * spread:
        raise IdentifyError(
            f"{rec.source}: the PCC model does not explain the poses: {rms * 1e3:.2f} mm RMS left "
            f"of {spread * 1e3:.2f} mm RMS motion (wrong topics, tendon order, or not this arm)"
        )
    stuck = np.isclose(fit.x, lo, rtol=0, atol=1e-6 * (hi - lo)) | np.isclose(fit.x, hi, rtol=0, atol=1e-6 * (hi - lo))
    stuck[7 * n_mod] = False  # a lag of 0 is a plausible answer
    if stuck.any():
        raise IdentifyError(
            f"{rec.source}: the fit ran into the bounds of parameters {np.flatnonzero(stuck).tolist()}"
            " (out of range): not identifiable from this recording"
        )
    stderr = _stderr(fit, n_mod)
    layout = params.layout(biases)
    try:
        calibration = ArmCalibration(
            tuple(params.gains), tuple(params.offsets), tuple(params.translation), matrix_rpy(params.rotation())
        )
        sim_model = SimModel(layout, calibration, params.lag_s)
    except ValueError as exc:
        raise IdentifyError(f"{rec.source}: identified values out of range: {exc}") from exc
    duration = float(min(rec.command_t[-1], rec.pose_t[-1]) - rec.command_t[0])
    return Identification(
        sim_model, params, stderr, rms, spread, duration, len(rec.pose_t), rec.source, biases, int(fit.nfev)
    )


def _stderr(fit: Any, n_mod: int) -> Parameters:
    """One standard error per parameter from J at the optimum (residuals scaled by the noise, the
    scale then estimated from what is left); tendon 1's offset
    (minus the sum of the module's others, the gauge) from their covariance."""
    j = fit.jac
    dof = max(1, fit.fun.size - j.shape[1])
    cov = np.linalg.pinv(j.T @ j) * (float(fit.fun @ fit.fun) / dof)
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    p = _unpack(se, n_mod)
    offsets = p.offsets.reshape(n_mod, 3).copy()
    first = 5 * n_mod  # the free offsets follow rest arcs, radii and gains
    for k in range(n_mod):
        block = cov[first + 2 * k : first + 2 * k + 2, first + 2 * k : first + 2 * k + 2]
        offsets[k, 0] = math.sqrt(max(0.0, float(block.sum())))
        offsets[k, 1:] = se[first + 2 * k : first + 2 * k + 2]
    return replace(p, offsets=offsets.ravel())


# ------------------------------------------------------------------ output


def _num(v: float) -> str:
    """A YAML double that ROS reads as a double (a decimal point, never an exponent)."""
    s = f"{float(v):.9f}".rstrip("0")
    return s + "0" if s.endswith(".") else s


def overlay_text(result: Identification) -> str:
    params = result.model.to_parameters()
    p = result.parameters
    lines = [
        "# sim_node parameters of an identified arm (softarm-identify): an overlay on sim.yaml",
        "#   sim_node --ros-args --params-file sim.yaml --params-file THIS_FILE",
        "#   softarm-experiment --sim-params THIS_FILE",
        f"# from {result.source}: {result.duration_s:.1f} s of excitation, {result.poses} poses, "
        f"RMS residual {result.rms_m * 1e3:.3f} mm of {result.pose_spread_m * 1e3:.1f} mm RMS motion",
        "# L0, b and a common offset of a module's tendons enter the PCC model only as L0 - b - mean(offset):",
        f"# b is assumed ({', '.join(_num(b) for b in result.bias)} m), the offsets have zero mean per module.",
        f"# dead time from a command's stamp to the poses (command_delay_s + latency_s): {p.delay_s:.4f} s",
        "/**:",
        "  ros__parameters:",
    ]
    for key, value in params.items():
        if isinstance(value, list):
            text = "[" + ", ".join(_num(x) for x in value) + "]"
        elif isinstance(value, bool) or isinstance(value, int):
            text = str(value)
        else:
            text = _num(value)
        lines.append(f"    {key}: {text}")
    return "\n".join(lines) + "\n"


def write_overlay(result: Identification, path: str | Path) -> Path:
    """The overlay, atomically (a temporary renamed over ``path``)."""
    path = Path(path)
    text = overlay_text(result)
    with atomic_open(path, "w") as fh:
        fh.write(text)
    return path


def table(result: Identification, truth: SimModel | None = None, true_delay_s: float | None = None) -> str:
    """The identified values (± one standard error), with the truth and errors % when known."""
    rows = parameter_rows(result, truth, true_delay_s)
    head = f"{'parameter':<22}{'identified':>14}{'± s.e.':>11}"
    if truth is not None:
        head += f"{'true':>14}{'error':>12}"
    out = [head]
    for name, value, se, true, unit in rows:
        line = f"{name:<22}{value:>14.6g}{se:>11.2g}"
        if truth is not None and true is not None:
            err = (
                f"{100 * (value - true) / abs(true):+.2f} %"
                if abs(true) > 1e-12 and unit != "abs"
                else f"{value - true:+.2g}"
            )
            line += f"{true:>14.6g}{err:>12}"
        out.append(line)
    out.append(f"excitation {result.duration_s:.1f} s, {result.poses} poses, RMS residual {result.rms_m * 1e3:.3f} mm")
    return "\n".join(out)


def gauge(model: SimModel) -> tuple[np.ndarray, np.ndarray]:
    """A model's observable rest arc lengths L0 − b − ō (N,) and zero-mean offsets (3N,)."""
    o = np.array(model.calibration.offsets).reshape(-1, 3)
    arcs = np.array([g.rest_length - g.bias for g in model.layout.modules]) - o.mean(1)
    return arcs, (o - o.mean(1, keepdims=True)).ravel()


def parameter_rows(
    result: Identification, truth: SimModel | None = None, true_delay_s: float | None = None
) -> list[tuple[str, float, float, float | None, str]]:
    """(name, identified, s.e., true or None, unit) for every parameter."""
    p, se = result.parameters, result.stderr
    arcs_t = offs_t = None
    if truth is not None:
        arcs_t, offs_t = gauge(truth)
    rows: list[tuple[str, float, float, float | None, str]] = []
    for m in range(len(p.rest_arc)):
        tag = f"[{m + 1}]" if len(p.rest_arc) > 1 else ""
        rows.append((f"L0-b-ō{tag} m", p.rest_arc[m], se.rest_arc[m], None if truth is None else arcs_t[m], "m"))
        rows.append(
            (
                f"d{tag} m",
                p.radius[m],
                se.radius[m],
                None if truth is None else truth.layout.modules[m].actuator_radius,
                "m",
            )
        )
    for j in range(len(p.gains)):
        rows.append(
            (f"gain tendon_{j + 1}", p.gains[j], se.gains[j], None if truth is None else truth.calibration.gains[j], "")
        )
    for j in range(len(p.offsets)):
        rows.append(
            (f"offset tendon_{j + 1} m", p.offsets[j], se.offsets[j], None if truth is None else offs_t[j], "abs")
        )
    true_lag = None if truth is None else (truth.actuator_lag_s or 0.0)
    rows.append(("lag s", p.lag_s, se.lag_s, true_lag, "m"))
    rows.append(("dead time s", p.delay_s, se.delay_s, true_delay_s, "m"))
    rpy = result.tracker_rpy_deg
    for k, axis in enumerate(("roll", "pitch", "yaw")):
        true = None if truth is None else truth.calibration.tracker_rpy_deg[k]
        rows.append((f"tracker {axis} deg", rpy[k], math.degrees(se.rotvec[k]), true, "abs"))
    for k, axis in enumerate("xyz"):
        true = None if truth is None else truth.calibration.tracker_translation[k]
        rows.append((f"tracker {axis} m", p.translation[k], se.translation[k], true, "abs"))
    return rows
