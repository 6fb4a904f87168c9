"""The emulated rig with an arm model plugged in: a stand-in for the real arm, its Dynamixel
servos and the trakSTAR, on two pseudo-terminals that tracker_node and motor_node open like real
serial ports.

    servo present positions (ticks) --tendon map--> tendon shortening (m)
        --arm--> tip pose in the arm base frame
        --inverse of tracker_node's static transform--> trakSTAR records

The arm (``--arm``) is the PCC model (``pcc``, softarm_sim.pcc.tip_pose, the default) or the
MuJoCo twin (``twin``, stepped on the wall clock; its tendon tensions load the servos;
``--twin-params`` a twin.yaml, default the installed one). The devices have a real rig's quirks
(quirks.DeviceQuirks: servo P-loop, top speed and current limit; tracker noise, lost records,
adapter latency), each an option whose default is documented in docs/rig.md; 0 turns one off.

Needs ``softarm_sim`` importable (in the colcon workspace, or the repo's softarm_sim/ on
PYTHONPATH); softarm_drivers itself does not depend on it.

The tendon map and the static transform must be the ones the driver nodes use, or the tip the
tracker reports is not the arm the motors move. Pass the nodes' own parameter files
(``--motor-params``, ``--tracker-params``) so both sides read the same numbers; single options
(``--spool-radius`` ...) override them.

    python -m softarm_drivers.emulators.pcc_rig --dynamixel-link /tmp/softarm-dxl \\
        --trakstar-link /tmp/softarm-trakstar --lag 0.05 --tracker-noise 0.0003
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from softarm_core.frames import Transform
from softarm_drivers.emulators.pty_device import serve_until_stopped
from softarm_drivers.emulators.quirks import add_quirk_options, quirks_from_args
from softarm_drivers.emulators.rig import EmulatedRig, PhysicalArm
from softarm_drivers.tendon_map import TendonMap

try:
    from softarm_core.layout import ArmLayout, ModuleGeometry
    from softarm_sim.pcc import tip_pose
except ImportError as exc:  # a clear message instead of a traceback from the CLI
    raise ImportError(
        f"{exc}: pcc_rig needs softarm_sim (source the colcon workspace, or put the repo's softarm_sim/ on PYTHONPATH)"
    ) from exc

# Tendon-map parameters shared with motor_node (same names as its parameters).
MOTOR_KEYS = (
    "ids",
    "ticks_per_revolution",
    "spool_radius",
    "zero_offsets",
    "directions",
    "min_position",
    "max_position",
)
TRACKER_KEYS = ("transform_translation", "transform_rpy_deg")
ARMS = ("pcc", "twin")


def pcc_tip_fn(
    arm: ArmLayout | ModuleGeometry | None = None,
) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """tip_fn for EmulatedRig: tendon metres -> (xyz, quaternion x, y, z, w) in the base frame."""
    geo = arm or ModuleGeometry()

    def tip(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return tip_pose(np.asarray(x, dtype=float), geo)

    return tip


def node_parameters(path: str | Path, node: str) -> dict[str, Any]:
    """ros__parameters for ``node`` in a ROS 2 parameter file (``/**`` and the node's own entries,
    the node's winning), as rcl reads them for a node called ``node`` in any namespace."""
    import yaml  # only needed with a parameter file

    with open(path, encoding="utf-8") as f:
        doc = yaml.safe_load(f) or {}
    merged: dict[str, Any] = {}
    wildcard = [v for k, v in doc.items() if k == "/**"]
    own = [v for k, v in doc.items() if k != "/**" and str(k).rstrip("/").split("/")[-1] == node]
    for entry in wildcard + own:
        merged.update((entry or {}).get("ros__parameters", {}) or {})
    return merged


def tendon_map_from(params: Mapping[str, Any], n_motors: int = 3) -> TendonMap:
    """motor_node's tendon map from its parameters (defaults for ``n_motors`` where unset, like the node)."""
    n = len(params.get("ids", range(n_motors)))
    d = TendonMap.default(n)
    return TendonMap(
        int(params.get("ticks_per_revolution", d.ticks_per_rev)),
        float(params.get("spool_radius", d.spool_radius)),
        [int(v) for v in params.get("zero_offsets", d.zero_offsets)][:n],
        [int(v) for v in params.get("directions", d.directions)][:n],
        [float(v) for v in params.get("min_position", d.min_position)][:n],
        [float(v) for v in params.get("max_position", d.max_position)][:n],
    )


def build_rig(args: argparse.Namespace) -> EmulatedRig:
    motor = node_parameters(args.motor_params, "motor_node") if args.motor_params else {}
    tracker = node_parameters(args.tracker_params, "tracker_node") if args.tracker_params else {}
    motor = {k: v for k, v in motor.items() if k in MOTOR_KEYS}
    for key, value in (
        ("ticks_per_revolution", args.ticks_per_revolution),
        ("spool_radius", args.spool_radius),
        ("zero_offsets", args.zero_offsets),
        ("directions", args.directions),
        ("ids", args.ids),
    ):
        if value is not None:
            motor[key] = value
    layout = ArmLayout.uniform(args.modules, ModuleGeometry(args.rest_length, args.actuator_radius, args.bias))
    ids = [int(i) for i in motor.get("ids", range(1, layout.n_tendons + 1))]
    if len(ids) != layout.n_tendons:
        raise ValueError(f"{len(ids)} motor ids {ids} for {layout.describe()}: need {layout.n_tendons}")
    # Where the transmitter really is: what tracker_node's transform must say, or its poses are off.
    base_from_tracker = Transform.from_rpy_degrees(
        args.transmitter_translation or tracker.get("transform_translation", (0.0, 0.0, 0.0)),
        args.transmitter_rpy_deg or tracker.get("transform_rpy_deg", (0.0, 0.0, 0.0)),
    )
    return EmulatedRig(
        pcc_tip_fn(layout),
        tendon_map_from(motor, layout.n_tendons),
        base_from_tracker,
        dynamixel_link=args.dynamixel_link,
        trakstar_link=args.trakstar_link,
        quirks=quirks_from_args(args),
        ids=ids,
        arm=physical_arm(args, layout),
    )


def physical_arm(args: argparse.Namespace, layout: ArmLayout) -> PhysicalArm | None:
    """The twin for ``--arm twin`` (None: the PCC model's tip_fn)."""
    if args.arm == "pcc":
        if args.twin_params:
            raise ValueError("--twin-params is for --arm twin")
        return None
    from softarm_drivers.emulators.twin_arm import TwinRigArm
    from softarm_sim.twin_params import load_params

    return TwinRigArm(layout, load_params(args.twin_params or None))


def _floats(text: str) -> list[float]:
    values = [float(v) for v in text.replace(",", " ").split()]
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected 3 numbers, got {text!r}")
    return values


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.replace(",", " ").split()]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pcc_rig_emulator", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--dynamixel-link", help="path of the motor bus symlink (motor_node's port); default: a temp path")
    p.add_argument("--trakstar-link", help="path of the tracker symlink (tracker_node's port); default: a temp path")
    p.add_argument("--arm", choices=ARMS, default="pcc", help="the arm behind the devices: the PCC model or the twin")
    p.add_argument("--twin-params", help="--arm twin: twin parameter file (default: the installed twin.yaml)")
    p.add_argument("--motor-params", help="motor_node parameter file (motor.yaml): ids and the tendon map")
    p.add_argument("--tracker-params", help="tracker_node parameter file (tracker.yaml): the static transform")
    p.add_argument(
        "--transmitter-translation",
        type=_floats,
        help="where the transmitter is in the arm base frame, m, 'x,y,z' (overrides --tracker-params; "
        "tracker_node's transform_translation must say the same)",
    )
    p.add_argument(
        "--transmitter-rpy-deg",
        type=_floats,
        help="the transmitter's orientation in the base frame, deg, 'roll,pitch,yaw' (overrides "
        "--tracker-params; tracker_node's transform_rpy_deg must say the same)",
    )
    p.add_argument("--ids", type=_ints, help="Dynamixel IDs, e.g. '1,2,3' (overrides --motor-params)")
    p.add_argument("--ticks-per-revolution", type=int, help="encoder ticks per revolution (overrides)")
    p.add_argument("--spool-radius", type=float, help="tendon spool radius, m (overrides)")
    p.add_argument("--zero-offsets", type=_ints, help="ticks at zero shortening, e.g. '0,0,0' (overrides)")
    p.add_argument("--directions", type=_ints, help="+1/-1 per motor, e.g. '1,1,1' (overrides)")
    geo = ModuleGeometry()
    p.add_argument(
        "--modules",
        type=int,
        default=1,
        help="arm modules in series (three tendons each): 3N emulated Dynamixels, ids 1..3N by default",
    )
    p.add_argument("--rest-length", type=float, default=geo.rest_length, help="module rest length L0, m")
    p.add_argument(
        "--actuator-radius", type=float, default=geo.actuator_radius, help="actuator distance from the backbone, m"
    )
    p.add_argument("--bias", type=float, default=geo.bias, help="fixed bias shortening of every actuator, m")
    add_quirk_options(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        rig = build_rig(args)
    except (OSError, ValueError, TypeError) as exc:  # the twin's parameter file included
        print(f"pcc_rig_emulator: {exc}", file=sys.stderr)
        return 2
    rig.start()
    m = rig.tendon_map
    print(f"motor bus: {rig.dynamixel.link_path}", flush=True)
    print(f"tracker:   {rig.trakstar.link_path}", flush=True)
    print(f"arm: {args.arm}; quirks: {rig.quirks}", flush=True)
    print(
        f"tendon map: ids {list(rig.dynamixel.servos)}, {m.ticks_per_rev} ticks/rev, spool radius "
        f"{m.spool_radius} m, zero offsets {list(m.zero_offsets)}, directions {list(m.directions)}",
        flush=True,
    )
    return serve_until_stopped(rig, ready="pcc rig ready (Ctrl-C to stop)")


if __name__ == "__main__":
    sys.exit(main())
