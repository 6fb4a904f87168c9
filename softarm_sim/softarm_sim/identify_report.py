"""What softarm-identify writes and prints: the sim_node parameter overlay of an identified
arm and the table of identified values (with the truth, when known). ROS-free.
"""

from __future__ import annotations

import math
from pathlib import Path

from softarm_core.atomic import atomic_open

from .calibration import SimModel
from .identify import Identification
from .identify_model import gauge
from .identify_recording import BadInput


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


def check_output_path(path: Path, option: str = "--out") -> None:
    """BadInput for an output that cannot be written: a directory, or a file in a directory that
    does not exist (a mistyped path must not create directories). Checked before any run or fit,
    so a bad --out costs nothing."""
    if path.is_dir():
        raise BadInput(f"{option} {path}: is a directory, not a file")
    if not path.parent.is_dir():
        raise BadInput(f"{option} {path}: no directory {path.parent}")


def write_overlay(result: Identification, path: str | Path) -> Path:
    """The overlay, atomically (a temporary renamed over ``path``)."""
    path = Path(path)
    check_output_path(path)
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
        rows.append((f"L0-b-ō{tag} m", p.rest_arc[m], se.rest_arc[m], None if arcs_t is None else arcs_t[m], "m"))
        rows.append(
            (
                f"d{tag} m",
                p.radius[m],
                se.radius[m],
                None if truth is None else truth.layout.modules[m].actuator_radius,
                "m",
            )
        )
    names = result.model.layout.joint_names
    for j, name in enumerate(names):
        true_gain = None if truth is None else truth.calibration.gains[j]
        rows.append((f"gain {name}", p.gains[j], se.gains[j], true_gain, ""))
    for j, name in enumerate(names):
        rows.append((f"offset {name} m", p.offsets[j], se.offsets[j], None if offs_t is None else offs_t[j], "abs"))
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
