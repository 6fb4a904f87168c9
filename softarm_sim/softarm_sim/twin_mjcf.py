"""The MJCF text of the physics twin (softarm_sim/twin.py explains the model). Plain strings, no
mujoco import: the model is built here and compiled by :class:`softarm_sim.twin.Twin`.

Names: ``m{m}_s{k}`` links (k = 1..segments of module m), ``m{m}_disc{k}`` their discs,
``m{m}_d{disc}_t{i}`` the tendon sites, ``tendon_{j}`` the tendons and their actuators, ``tip``
the tip site.
"""

from __future__ import annotations

import math

from softarm_core.layout import ArmLayout, ModuleGeometry, as_layout

from .twin_params import TwinParams

BACKBONE_RGBA = "0.85 0.45 0.2 1"
TIP_SLOT = "<!--tipsites-->"  # where the next module's base sites go on a module's tip disc
SITE_SIZE_M = 0.002
DISC_THICKNESS_M = 0.002
DISC_RADIUS_FACTOR = 1.25  # a spacer disc reaches a quarter beyond the tendon sites
MIN_BODY_MASS_KG = 1e-6  # MuJoCo refuses a massless moving body


def _f(x: float) -> str:
    return f"{x:.9g}"


class _Sites:
    """The tendon sites of the spacer discs, collected in tendon order along each tendon's path."""

    def __init__(self, layout: ArmLayout) -> None:
        self.layout = layout
        self.per_tendon: dict[int, list[str]] = {}  # tendon index (0-based) -> site names, base to tip

    def disc(self, module: int, disc: int, geom: ModuleGeometry) -> str:
        """The MJCF sites of one disc of ``module`` (0 = its base disc), recorded on their tendons."""
        t_per = int(self.layout.tendons_per_module)
        out = []
        for i, beta in enumerate(self.layout.actuator_angles):
            name = f"m{module + 1}_d{disc}_t{i + 1}"
            self.per_tendon.setdefault(module * t_per + i, []).append(name)
            x, y = geom.actuator_radius * math.cos(beta), geom.actuator_radius * math.sin(beta)
            out.append(f'<site name="{name}" pos="{_f(x)} {_f(y)} 0" size="{_f(SITE_SIZE_M)}"/>')
        return "".join(out)


def _joints(p: TwinParams, module: int, link: int) -> str:
    """One "ball joint" = bend about x, bend about y, twist about z, then the axial slide; each of
    the ``segments`` joints in series gets ``segments`` times the module's stiffness and damping."""
    n = p.segments
    specs = (
        ("bx", "hinge", "1 0 0", n * p.bending_stiffness_nm_per_rad, n * p.bending_damping_nms_per_rad),
        ("by", "hinge", "0 1 0", n * p.bending_stiffness_nm_per_rad, n * p.bending_damping_nms_per_rad),
        ("tw", "hinge", "0 0 1", n * p.torsion_stiffness_nm_per_rad, n * p.torsion_damping_nms_per_rad),
        ("ax", "slide", "0 0 1", n * p.axial_stiffness_n_per_m, n * p.axial_damping_ns_per_m),
    )
    return "".join(
        f'<joint name="m{module + 1}_s{link + 1}_{name}" type="{kind}" axis="{axis}" stiffness="{_f(stiff)}" '
        f'damping="{_f(damp)}"/>'
        for name, kind, axis, stiff, damp in specs
    )


def _link(layout: ArmLayout, p: TwinParams, sites: _Sites, m: int, k: int) -> str:
    """The opening of link k of module m (its body, joints, backbone and disc; closed later)."""
    geom = layout.modules[m]
    n = p.segments
    h = geom.rest_length / n
    last = k == n - 1
    tip = last and m == layout.n_modules - 1
    # Link k: from joint k at (k + 1/2)h to joint k + 1 (the last one: to the tip, h/2).
    if k == 0:  # the first joint sits h/2 above the module's base (the parent's tip)
        pos_z = 0.5 * h + (0.5 * layout.modules[m - 1].rest_length / n if m else 0.0)
    else:
        pos_z = h
    length = 0.5 * h if last else h
    disc_mass = p.disc_mass_kg + (p.tip_mass_kg if tip else 0.0)
    backbone = (
        f'<geom type="capsule" fromto="0 0 0 0 0 {_f(length)}" '
        f'size="{_f(p.backbone_radius_m)}" mass="{_f(p.module_mass_kg / n)}" rgba="{BACKBONE_RGBA}"/>'
    )
    # The disc midway between this joint and the next (the tip disc on the last link).
    disc = (
        f'<body name="m{m + 1}_disc{k + 1}" pos="0 0 {_f(0.5 * h)}">'
        f'<geom type="cylinder" size="{_f(DISC_RADIUS_FACTOR * geom.actuator_radius)} {_f(DISC_THICKNESS_M)}" '
        f'mass="{_f(max(disc_mass, MIN_BODY_MASS_KG))}" '
        f'rgba="0.8 0.8 0.85 0.3"/>{sites.disc(m, k + 1, geom)}'
        + ('<site name="tip" size="0.004" rgba="1 0 0 1"/>' if tip else "")
        + (TIP_SLOT if last else "")
        + "</body>"
    )
    return f'<body name="m{m + 1}_s{k + 1}" pos="0 0 {_f(pos_z)}">{_joints(p, m, k)}{backbone}{disc}'


def _chain(layout: ArmLayout, p: TwinParams, sites: _Sites) -> tuple[str, str]:
    """(what sits on the world: the base disc of module 1, the nested chain of every link)."""
    world = ""
    links: list[str] = []
    for m, geom in enumerate(layout.modules):
        h = geom.rest_length / p.segments
        # The base disc and the backbone stub up to the first joint (massless: drawn only).
        base = (
            sites.disc(m, 0, geom) + f'<geom type="capsule" fromto="0 0 0 0 0 {_f(0.5 * h)}" '
            f'size="{_f(p.backbone_radius_m)}" mass="0" rgba="{BACKBONE_RGBA}"/>'
        )
        if m == 0:  # the first module's base disc is fixed to the world
            radius = DISC_RADIUS_FACTOR * geom.actuator_radius
            world = (
                f'<geom name="base_disc" type="cylinder" size="{_f(radius)} {_f(DISC_THICKNESS_M)}" '
                f'rgba="0.3 0.3 0.3 1"/>' + base
            )
        else:  # module m's tendons start on module m − 1's tip disc
            links[-1] = links[-1].replace(TIP_SLOT, base)
        links += [_link(layout, p, sites, m, k) for k in range(p.segments)]
    return world, "".join(links).replace(TIP_SLOT, "") + "</body>" * len(links)


def _tendons(layout: ArmLayout, p: TwinParams, sites: _Sites) -> tuple[str, str]:
    """(the spatial tendons through their sites, their pull-only position actuators)."""
    t_per = int(layout.tendons_per_module)
    tendons, actuators = [], []
    for j, name in enumerate(layout.joint_names):
        geom = layout.modules[j // t_per]
        path = "".join(f'<site site="{s}"/>' for s in sites.per_tendon[j])
        tendons.append(
            f'<spatial name="{name}" width="0.0015" rgba="0.1 0.3 0.9 1" '
            f'frictionloss="{_f(p.tendon_friction_n)}">{path}</spatial>'
        )
        lo = geom.rest_length - geom.bias - 0.5 * geom.rest_length  # at most half the module shortened
        actuators.append(
            f'<position name="{name}" tendon="{name}" kp="{_f(p.tendon_stiffness_n_per_m)}" '
            f'kv="{_f(p.tendon_damping_ns_per_m)}" forcelimited="true" forcerange="{_f(-p.tendon_max_force_n)} 0" '
            f'ctrllimited="true" ctrlrange="{_f(lo)} {_f(geom.rest_length)}"/>'
        )
    return "".join(tendons), "".join(actuators)


def build_mjcf(layout: ArmLayout | ModuleGeometry, params: TwinParams) -> str:
    """The MJCF text of the twin of ``layout`` with ``params``."""
    layout = as_layout(layout)
    sites = _Sites(layout)
    world, chain = _chain(layout, params, sites)
    tendons, actuators = _tendons(layout, params, sites)
    g = -params.gravity_m_s2 if params.mounting == "standing" else params.gravity_m_s2
    return (
        '<mujoco model="softarm_twin">'
        f'<option timestep="{_f(params.timestep_s)}" gravity="0 0 {_f(g)}" integrator="implicitfast">'
        '<flag contact="disable"/></option>'
        '<visual><global offwidth="800" offheight="800"/></visual>'
        f'<worldbody><light pos="0.5 -0.5 1.2" dir="-0.4 0.4 -1"/>{world}{chain}</worldbody>'
        f"<tendon>{tendons}</tendon><actuator>{actuators}</actuator></mujoco>"
    )
