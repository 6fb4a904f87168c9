"""A physics twin of the tendon-driven arm in MuJoCo (docs/DESIGN.md §5).

Plain numpy + mujoco, no ROS. :func:`softarm_sim.twin_mjcf.build_mjcf` writes an MJCF model from
an :class:`~softarm_core.layout.ArmLayout` and a :class:`~softarm_sim.twin_params.TwinParams` set
(``config/twin.yaml``):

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
from typing import Any

import numpy as np

from softarm_core.layout import ArmLayout, ModuleGeometry, as_layout
from softarm_core.plant import FeatureEstimator, TrackerSample
from softarm_cpg.network import phase_offsets

from .fidelity import Fidelity, TrackerNoise
from .plant import StreamingPlant
from .twin_mjcf import build_mjcf
from .twin_params import TwinParams

# The tracker of a twin run unless told otherwise: the trakSTAR's default 80 Hz and the realistic
# preset's 20 ms latency, no noise (the twin is about the arm's physics; noise is a sim_node
# override). No actuator lag: the twin's tendon servos are its actuator dynamics.
TWIN_TRACKER = Fidelity(tracker_rate_hz=80.0, latency_s=0.02)
REST_SETTLE_S = 1.0  # simulated time to let a fresh twin settle under its pre-tension and gravity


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
