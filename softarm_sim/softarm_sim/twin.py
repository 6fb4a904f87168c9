"""A physics twin of the tendon-driven arm in MuJoCo (docs/DESIGN.md §5, issue 8 item 1).

Plain numpy + mujoco, no ROS. :func:`build_mjcf` writes an MJCF model from an
:class:`~softarm_core.layout.ArmLayout` and a :class:`TwinParams` set (``config/twin.yaml``):

* Each module is a chain of ``segments`` rigid links. Link k's joint sits at (k + ½)·h of the
  module (h = L0/segments), so the polygon of links is the chord polygon of a constant-curvature
  arc (a joint at the base would over-bend by half a joint angle). A joint is a ball joint built
  from three concurrent hinges (bend about x, bend about y, twist about z) because MuJoCo's
  ``ball`` spring is isotropic and a rod's torsion stiffness differs from its bending stiffness,
  plus an axial slide: the module is extensible like the PCC model's (s = mean of the lengths).
  Stiffness and damping are given per module and spread over the joints in series (×segments).
* Spacer discs at 0, h, 2h, …, L0 (the base disc on the parent) carry the tendon sites at radius
  d, at the layout's actuator angles βi in the module's base frame.
* Three spatial tendons per module run through that module's discs and end on its tip disc.
  Module m ≥ 2's tendons start on module m − 1's tip disc (Bowden sheaths ending there), so a
  module's shape depends on its own tendons only, as in the PCC chain (docs/DESIGN.md §4).
* Each tendon is driven by a MuJoCo ``position`` actuator on the tendon (finite stiffness kp,
  damping kv) with force range [−F, 0]: it can pull, never push (a slack tendon carries nothing).
  The command is a length: rest length − b − shortening, so x = 0 holds the bias pre-tension.
  Optional Coulomb friction on the tendons (``tendon_friction_n``, MuJoCo frictionloss).
* Gravity (magnitude, standing up or hanging down) from the parameters; contacts are off.
* The world frame is ``softarm_base``; the site ``tip`` gives the tip pose.

:class:`TwinArm` has SimulatedArm's streaming interface (``advance(t, command) -> samples``,
``tendons``, ``time``, ``reset``), so StreamingPlant and sim_node drive it unchanged;
:class:`TwinPlant` is the experiment's ``--fidelity twin`` plant (CPG → twin → lock-in).
"""

from __future__ import annotations

import math
import os
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from softarm_core.layout import ArmLayout, ModuleGeometry, as_layout
from softarm_core.plant import FeatureEstimator, TrackerSample
from softarm_cpg.network import phase_offsets

from .fidelity import Fidelity, TrackerNoise
from .plant import StreamingPlant

# The tracker of a twin run unless told otherwise: the trakSTAR's default 80 Hz and the realistic
# preset's 20 ms latency, no noise (the twin is about the arm's physics; noise is a sim_node
# override). No actuator lag: the twin's tendon servos are its actuator dynamics.
TWIN_TRACKER = Fidelity(tracker_rate_hz=80.0, latency_s=0.02)
REST_SETTLE_S = 1.0  # simulated time to let a fresh twin settle under its pre-tension and gravity
MOUNTINGS = ("standing", "hanging")


@dataclass(frozen=True)
class TwinParams:
    """Physical parameters of one module (every module of the arm gets the same), SI units.

    Stiffness and damping are those of the whole module (a tip moment per tip rotation for
    bending and torsion, a force per length change for the axial spring); each of the
    ``segments`` joints in series gets ``segments`` times that value.
    """

    segments: int = 12
    timestep_s: float = 0.001
    module_mass_kg: float = 0.10
    disc_mass_kg: float = 0.005
    tip_mass_kg: float = 0.01
    backbone_radius_m: float = 0.01
    bending_stiffness_nm_per_rad: float = 1.2
    torsion_stiffness_nm_per_rad: float = 0.8
    axial_stiffness_n_per_m: float = 1500.0
    bending_damping_nms_per_rad: float = 0.02
    torsion_damping_nms_per_rad: float = 0.01
    axial_damping_ns_per_m: float = 5.0
    tendon_stiffness_n_per_m: float = 20000.0
    tendon_damping_ns_per_m: float = 20.0
    tendon_max_force_n: float = 100.0
    tendon_friction_n: float = 0.0
    gravity_m_s2: float = 9.81
    mounting: str = "standing"

    # name -> (low, high) inclusive; what a physically sensible and numerically stable twin needs.
    RANGES = {
        "segments": (10, 100),
        "timestep_s": (1e-4, 2e-3),
        "module_mass_kg": (1e-3, 10.0),
        "disc_mass_kg": (0.0, 1.0),
        "tip_mass_kg": (0.0, 1.0),
        "backbone_radius_m": (1e-4, 0.1),
        "bending_stiffness_nm_per_rad": (1e-3, 1e3),
        "torsion_stiffness_nm_per_rad": (1e-3, 1e3),
        "axial_stiffness_n_per_m": (1.0, 1e6),
        "bending_damping_nms_per_rad": (0.0, 10.0),
        "torsion_damping_nms_per_rad": (0.0, 10.0),
        "axial_damping_ns_per_m": (0.0, 1e4),
        "tendon_stiffness_n_per_m": (10.0, 1e6),
        "tendon_damping_ns_per_m": (0.0, 1e4),
        "tendon_max_force_n": (1e-3, 1e4),
        "tendon_friction_n": (0.0, 100.0),
        "gravity_m_s2": (0.0, 100.0),
    }

    def __post_init__(self) -> None:
        for name, (lo, hi) in self.RANGES.items():
            value = getattr(self, name)
            if name == "segments":
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
                    raise ValueError(f"twin parameter segments must be an integer in [{lo}, {hi}], got {value!r}")
                continue
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float, np.number))
                or not math.isfinite(value)
                or not lo <= value <= hi
            ):
                raise ValueError(f"twin parameter {name} must be a number in [{lo:g}, {hi:g}], got {value!r}")
        if self.mounting not in MOUNTINGS:
            raise ValueError(f"twin parameter mounting must be one of {', '.join(MOUNTINGS)}, got {self.mounting!r}")

    @classmethod
    def from_dict(cls, values: Any, source: str = "twin parameters") -> TwinParams:
        """Every field required, no unknown keys: a twin file states all of its physics."""
        if not isinstance(values, dict):
            raise ValueError(f"{source}: expected a mapping of twin parameters, got {type(values).__name__}")
        names = [f.name for f in fields(cls)]
        missing = [n for n in names if n not in values]
        if missing:
            raise ValueError(f"{source}: missing twin parameter(s) {', '.join(missing)}")
        unknown = sorted(set(values) - set(names))
        if unknown:
            raise ValueError(f"{source}: unknown twin parameter(s) {', '.join(map(str, unknown))}")
        try:
            return cls(**{n: values[n] for n in names})
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from None


def default_params_path() -> Path:
    """The installed share/softarm_sim/config/twin.yaml (prefix/lib/python3.x/site-packages/
    softarm_sim/twin.py -> prefix/share), else the source tree's config/twin.yaml."""
    here = Path(__file__)
    installed = here.parents[4] / "share" / "softarm_sim" / "config" / "twin.yaml" if len(here.parents) > 4 else None
    if installed is not None and installed.is_file():
        return installed
    return here.resolve().parent.parent / "config" / "twin.yaml"


def load_params(path: str | os.PathLike | None = None) -> TwinParams:
    """Read a twin YAML file (None: the installed default); ValueError naming what is wrong."""
    import yaml

    p = Path(path) if path else default_params_path()
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ValueError(f"cannot read twin parameters {p}: {e.strerror or e}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ValueError(f"twin parameters {p} are not valid YAML: {e}") from None
    return TwinParams.from_dict(data, str(p))


# --- the model --------------------------------------------------------------------------------
def _f(x: float) -> str:
    return f"{x:.9g}"


def build_mjcf(layout: ArmLayout | ModuleGeometry, params: TwinParams) -> str:
    """The MJCF text of the twin; names: ``m{m}_s{k}`` links, ``tendon_{j}`` tendons and their
    ``tendon_{j}`` actuators, ``tip`` site."""
    layout = as_layout(layout)
    p = params
    n = p.segments
    g = -p.gravity_m_s2 if p.mounting == "standing" else p.gravity_m_s2
    angles = layout.actuator_angles
    t_per = int(layout.tendons_per_module)
    seg_mass = p.module_mass_kg / n
    body_open: list[str] = []
    depth = 0
    sites: dict[int, list[str]] = {}  # tendon index (0-based) -> site names in order

    def disc_sites(module: int, disc: int, geom: ModuleGeometry) -> str:
        out = []
        for i, beta in enumerate(angles):
            name = f"m{module + 1}_d{disc}_t{i + 1}"
            sites.setdefault(module * t_per + i, []).append(name)
            x, y = geom.actuator_radius * math.cos(beta), geom.actuator_radius * math.sin(beta)
            out.append(f'<site name="{name}" pos="{_f(x)} {_f(y)} 0" size="0.002"/>')
        return "".join(out)

    kb, kt, ka = (n * p.bending_stiffness_nm_per_rad, n * p.torsion_stiffness_nm_per_rad, n * p.axial_stiffness_n_per_m)
    cb, ct, ca = (n * p.bending_damping_nms_per_rad, n * p.torsion_damping_nms_per_rad, n * p.axial_damping_ns_per_m)
    # One "ball joint" = bend about x, bend about y, twist about z, then the axial slide.
    joint_specs = (
        ("bx", "hinge", "1 0 0", kb, cb),
        ("by", "hinge", "0 1 0", kb, cb),
        ("tw", "hinge", "0 0 1", kt, ct),
        ("ax", "slide", "0 0 1", ka, ca),
    )
    # The first module's base disc is fixed to the world.
    world_sites = ""
    for m, geom in enumerate(layout.modules):
        h = geom.rest_length / n
        disc_r = 1.25 * geom.actuator_radius
        # The base disc and the backbone stub up to the first joint (massless: drawn only).
        base = (
            disc_sites(m, 0, geom) + f'<geom type="capsule" fromto="0 0 0 0 0 {_f(0.5 * h)}" '
            f'size="{_f(p.backbone_radius_m)}" mass="0" rgba="0.85 0.45 0.2 1"/>'
        )
        if m == 0:
            world_sites = (
                f'<geom name="base_disc" type="cylinder" size="{_f(disc_r)} 0.002" rgba="0.3 0.3 0.3 1"/>' + base
            )
        else:  # module m's tendons start on module m − 1's tip disc
            body_open[-1] = body_open[-1].replace("<!--tipsites-->", base)
        for k in range(n):
            last = k == n - 1
            # Link k: from joint k at (k + 1/2)h to joint k + 1 (the last one: to the tip, h/2).
            if k == 0:  # the first joint sits h/2 above the module's base (the parent's tip)
                pos_z = 0.5 * h + (0.5 * layout.modules[m - 1].rest_length / n if m else 0.0)
            else:
                pos_z = h
            length = 0.5 * h if last else h
            disc_mass = p.disc_mass_kg + (p.tip_mass_kg if last and m == layout.n_modules - 1 else 0.0)
            joints = "".join(
                f'<joint name="m{m + 1}_s{k + 1}_{name}" type="{kind}" axis="{axis}" stiffness="{_f(stiff)}" '
                f'damping="{_f(damp)}"/>'
                for name, kind, axis, stiff, damp in joint_specs
            )
            geoms = (
                f'<geom type="capsule" fromto="0 0 0 0 0 {_f(length)}" '
                f'size="{_f(p.backbone_radius_m)}" mass="{_f(seg_mass)}" rgba="0.85 0.45 0.2 1"/>'
            )
            # The disc midway between this joint and the next (the tip disc on the last link).
            disc = (
                f'<body name="m{m + 1}_disc{k + 1}" pos="0 0 {_f(0.5 * h)}">'
                f'<geom type="cylinder" size="{_f(disc_r)} 0.002" mass="{_f(max(disc_mass, 1e-6))}" '
                f'rgba="0.8 0.8 0.85 0.3"/>{disc_sites(m, k + 1, geom)}'
                + ('<site name="tip" size="0.004" rgba="1 0 0 1"/>' if last and m == layout.n_modules - 1 else "")
                + ("<!--tipsites-->" if last else "")
                + "</body>"
            )
            body_open.append(f'<body name="m{m + 1}_s{k + 1}" pos="0 0 {_f(pos_z)}">{joints}{geoms}{disc}')
            depth += 1
    chain = "".join(body_open).replace("<!--tipsites-->", "") + "</body>" * depth
    tendons, actuators = [], []
    for j in range(layout.n_tendons):
        geom = layout.modules[j // t_per]
        path = "".join(f'<site site="{s}"/>' for s in sites[j])
        tendons.append(
            f'<spatial name="tendon_{j + 1}" width="0.0015" rgba="0.1 0.3 0.9 1" '
            f'frictionloss="{_f(p.tendon_friction_n)}">{path}</spatial>'
        )
        lo = geom.rest_length - geom.bias - 0.5 * geom.rest_length
        actuators.append(
            f'<position name="tendon_{j + 1}" tendon="tendon_{j + 1}" kp="{_f(p.tendon_stiffness_n_per_m)}" '
            f'kv="{_f(p.tendon_damping_ns_per_m)}" forcelimited="true" forcerange="{_f(-p.tendon_max_force_n)} 0" '
            f'ctrllimited="true" ctrlrange="{_f(lo)} {_f(geom.rest_length)}"/>'
        )
    return (
        '<mujoco model="softarm_twin">'
        f'<option timestep="{_f(p.timestep_s)}" gravity="0 0 {_f(g)}" integrator="implicitfast">'
        '<flag contact="disable"/></option>'
        '<visual><global offwidth="800" offheight="800"/></visual>'
        f'<worldbody><light pos="0.5 -0.5 1.2" dir="-0.4 0.4 -1"/>{world_sites}{chain}</worldbody>'
        f"<tendon>{''.join(tendons)}</tendon><actuator>{''.join(actuators)}</actuator></mujoco>"
    )


class Twin:
    """The compiled model and its state, with tendon-space helpers."""

    def __init__(self, layout: ArmLayout | ModuleGeometry, params: TwinParams | None = None) -> None:
        import mujoco

        self._mj = mujoco
        self.layout = as_layout(layout)
        self.params = params or TwinParams()
        self.xml = build_mjcf(self.layout, self.params)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self.tip_site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "tip")
        t = int(self.layout.tendons_per_module)
        # A straight tendon at rest is the module's rest length long; the command is that − b − x.
        self.rest_lengths = np.array([g.rest_length for g in self.layout.modules for _ in range(t)])
        self.zero_lengths = self.rest_lengths - np.array([g.bias for g in self.layout.modules for _ in range(t)])
        self.dt = float(self.model.opt.timestep)
        self.set_shortening(np.zeros(self.layout.n_tendons))
        self.step_seconds(REST_SETTLE_S)
        self.data.time = 0.0
        self._rest = self._snapshot()

    def _snapshot(self) -> tuple[np.ndarray, ...]:
        d = self.data
        return d.qpos.copy(), d.qvel.copy(), d.act.copy(), d.ctrl.copy(), d.qacc_warmstart.copy()

    def reset(self) -> None:
        """Back to the settled straight arm at zero shortening, time 0."""
        d = self.data
        self._mj.mj_resetData(self.model, d)
        d.qpos[:], d.qvel[:], d.act[:], d.ctrl[:], d.qacc_warmstart[:] = self._rest
        self._mj.mj_forward(self.model, d)

    def set_shortening(self, x: np.ndarray) -> None:
        """Tendon length commands for shortenings x (m): rest length − b − x (pull-only servos)."""
        np.subtract(self.zero_lengths, x, out=self.data.ctrl)

    def step(self, n: int) -> None:
        if n > 0:
            self._mj.mj_step(self.model, self.data, nstep=int(n))

    def step_seconds(self, seconds: float) -> None:
        self.step(round(seconds / self.dt))

    def shortening(self) -> np.ndarray:
        """Measured tendon shortenings (m): rest length − b − current length (joint_states)."""
        return self.zero_lengths - self.data.ten_length

    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Tip position (m) and quaternion (x, y, z, w) in softarm_base, from the tip site."""
        # mj_step leaves the kinematics of the state before its last integration: refresh them.
        self._mj.mj_kinematics(self.model, self.data)
        pos = self.data.site_xpos[self.tip_site].copy()
        q = np.empty(4)
        self._mj.mju_mat2Quat(q, self.data.site_xmat[self.tip_site])
        return pos, np.array([q[1], q[2], q[3], q[0]])

    def tendon_forces(self) -> np.ndarray:
        return self.data.actuator_force.copy()

    def quasi_static_tip(self, x: np.ndarray, seconds: float = 1.5) -> np.ndarray:
        """Tip position after holding shortenings x from rest (the quasi-static bend)."""
        self.reset()
        self.set_shortening(np.asarray(x, dtype=float))
        self.step_seconds(seconds)
        return self.tip_pose()[0]


class TwinArm:
    """The twin behind SimulatedArm's streaming interface: ``advance(t, command)`` holds the
    command (shortenings, m) over (time, t], steps the physics in batches up to each tracker
    sample time and returns the samples due (tracker rate, latency, noise from ``fidelity``; a
    non-zero ``actuator_lag_s`` filters the command first, as a motor lag)."""

    def __init__(
        self,
        layout: ArmLayout | ModuleGeometry,
        params: TwinParams | None = None,
        fidelity: Fidelity = TWIN_TRACKER,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.twin = Twin(layout, params)
        self.layout = self.twin.layout
        self.fidelity = fidelity
        self.noise = TrackerNoise(fidelity, rng or np.random.default_rng())
        self.time: float | None = None
        self._steps = 0  # physics steps since time was set (sim time = origin + steps·dt)
        self._origin = 0.0
        self._command = np.zeros(self.layout.n_tendons)
        self._next_sample: float | None = None
        self._last_sample_time: float | None = None
        self._pending: deque[TrackerSample] = deque()

    @property
    def tendons(self) -> np.ndarray:
        """Measured tendon shortenings (m), from the tendon lengths."""
        return self.twin.shortening()

    def reset(self, tendons: np.ndarray | None = None) -> None:
        """Restart time; without ``tendons`` also the physics (straight, at rest). With them
        (sim_node after its clock went back) the arm keeps its physical state."""
        if tendons is None:
            self.twin.reset()
            self._command = np.zeros(self.layout.n_tendons)
        self.time = None
        self._next_sample = None
        self._last_sample_time = None
        self._pending.clear()

    def _sim_time(self) -> float:
        return self._origin + self._steps * self.twin.dt

    def _run_to(self, t: float, target: np.ndarray, start_cmd: np.ndarray, start_t: float) -> None:
        n = round((t - self._origin) / self.twin.dt) - self._steps
        if n <= 0:
            return
        tau = self.fidelity.actuator_lag_s
        if tau > 0.0:  # the lagged command at the middle of this batch, held over it
            mid = self._sim_time() + 0.5 * n * self.twin.dt - start_t
            self._command = target + (start_cmd - target) * math.exp(-mid / tau)
        else:
            self._command = target
        self.twin.set_shortening(self._command)
        self.twin.step(n)
        self._steps += n

    def advance(self, t: float, command: np.ndarray) -> list[TrackerSample]:
        command = np.asarray(command, dtype=float)
        nt = self.layout.n_tendons
        if command.shape != (nt,) or not np.all(np.isfinite(command)):
            raise ValueError(f"tendon command must be {nt} finite numbers, got {command!r}")
        if self.time is None:
            self.time, self._origin, self._steps = t, t, 0
            self._next_sample = t
            if self.fidelity.actuator_lag_s == 0.0:
                self._command = command.copy()
        if t < self.time:
            raise ValueError(f"time went backwards: {t} < {self.time}")
        period = 1.0 / self.fidelity.tracker_rate_hz if self.fidelity.tracker_rate_hz > 0 else None
        start_cmd, start_t = self._command.copy(), self.time
        while period is not None and self._next_sample <= t:
            self._run_to(self._next_sample, command, start_cmd, start_t)
            self._take_sample(self._sim_time())
            self._next_sample += period
        self._run_to(t, command, start_cmd, start_t)
        self.time = t
        if period is None:
            self._take_sample(t)
        released = []
        while self._pending and self._pending[0].stamp <= t + 1e-12:
            released.append(self._pending.popleft())
        return released

    def _take_sample(self, t: float) -> None:
        position, orientation = self.twin.tip_pose()
        dt = 0.0 if self._last_sample_time is None else t - self._last_sample_time
        self._last_sample_time = t
        self._pending.append(TrackerSample(t + self.fidelity.latency_s, self.noise.apply(position, dt), orientation))


class TwinPlant(StreamingPlant):
    """``softarm-experiment --fidelity twin``: StreamingPlant's trial (CPG at the control rate
    into the arm, tracker samples into a streaming estimator, settle, read the features) with
    the twin as the arm. No closed form exists, so features are streaming ones only."""

    def __init__(
        self,
        cpg,
        layout: ArmLayout | ModuleGeometry,
        estimator: Callable[[float], FeatureEstimator],
        rng: np.random.Generator,
        params: TwinParams | None = None,
        fidelity: Fidelity = TWIN_TRACKER,
        **kwargs: Any,
    ) -> None:
        arm = TwinArm(layout, params, fidelity, rng)
        super().__init__(cpg, arm.layout, fidelity, estimator, rng, arm_model=arm, **kwargs)

    def measure_one(self, action: np.ndarray) -> np.ndarray:
        if self.cpg.time == 0.0:
            # A fresh network starts phase-locked to its first action, as CPGNetwork(action=...)
            # does: from all phases equal, a near-symmetric action (ψ ≈ 120°, 240°) sits on an
            # unstable equilibrium of the coupling and takes seconds to leave it.
            self.cpg.set_action(action)
            self.cpg.theta = phase_offsets(self.cpg.action) % (2.0 * np.pi)
        return super().measure_one(action)


# --- pictures -----------------------------------------------------------------------------------
def gl_available() -> tuple[bool, str]:
    """Whether an offscreen GL context can be made (MUJOCO_GL=egl or osmesa); the reason if not."""
    try:
        import mujoco

        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
        with mujoco.Renderer(model, 16, 16):
            pass
        return True, ""
    except Exception as e:  # any GL/EGL failure: no pictures, say why
        return False, f"{type(e).__name__}: {e} (MUJOCO_GL={os.environ.get('MUJOCO_GL', 'unset')})"


def render_pose(
    layout: ArmLayout | ModuleGeometry,
    shortenings: np.ndarray,
    tip_path: np.ndarray | None = None,
    params: TwinParams | None = None,
    width: int = 640,
    height: int = 640,
) -> np.ndarray:
    """An RGB image (height, width, 3) of the twin held at ``shortenings`` (settled) with
    ``tip_path`` (K, 3), positions in softarm_base, drawn as a red polyline."""
    import mujoco

    twin = Twin(layout, params)
    twin.quasi_static_tip(np.asarray(shortenings, dtype=float))
    mujoco.mj_forward(twin.model, twin.data)
    height = min(height, twin.model.vis.global_.offheight)
    width = min(width, twin.model.vis.global_.offwidth)
    length = sum(g.rest_length for g in twin.layout.modules)
    cam = mujoco.MjvCamera()
    cam.lookat[:] = (0.0, 0.0, 0.5 * length)
    cam.distance, cam.azimuth, cam.elevation = 2.0 * length, 135.0, -30.0
    with mujoco.Renderer(twin.model, height, width) as renderer:
        renderer.update_scene(twin.data, cam)
        scene = renderer.scene
        path = np.asarray(tip_path, dtype=float).reshape(-1, 3) if tip_path is not None else np.zeros((0, 3))
        for a, b in zip(path[:-1], path[1:], strict=True):
            if scene.ngeom >= scene.maxgeom:
                break
            geom = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(
                geom,
                mujoco.mjtGeom.mjGEOM_CAPSULE,
                np.zeros(3),
                np.zeros(3),
                np.zeros(9),
                np.array([1.0, 0.1, 0.1, 1.0], dtype=np.float32),
            )
            mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, 0.0025, a, b)
            scene.ngeom += 1
        return renderer.render().copy()
