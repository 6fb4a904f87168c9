"""The emulated rig's devices, for softarm-bringup and the launch files alike: which arm sits
behind the device emulators, where the emulated transmitter stands, and the emulator's command
line (pcc_rig_emulator, :mod:`softarm_drivers.emulators.pcc_rig`)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .description import RigConfig, ShareFile

ARMS = ("pcc", "twin")  # the PCC model, or the MuJoCo physics twin
# The emulated transmitter is not at the arm's base, as no real one is: on the table 30 cm in
# front of the arm, its x axis toward the arm and its z axis down (a trakSTAR's frame). tracker_node
# gets the transform that undoes it, as it must on the real rig.
TRANSMITTER_TRANSLATION = (0.3, 0.0, 0.0)
TRANSMITTER_RPY_DEG = (180.0, 0.0, 180.0)


def check_arm(config: RigConfig) -> None:
    if config.arm not in ARMS:
        raise ValueError(f"unknown arm {config.arm!r} (arms: {', '.join(ARMS)})")
    if config.arm != "pcc" and config.rig != "emulated":
        raise ValueError(f"--arm {config.arm} is for the emulated rig (the sim rig's twin: --fidelity twin)")
    if config.twin_params is not None and config.arm != "twin":
        raise ValueError("--twin-params is for --arm twin")


def _triple(values: tuple[float, float, float]) -> str:
    return ",".join(repr(float(v)) for v in values)


def emulator_arguments(
    config: RigConfig, motor_params: ShareFile, tracker_params: ShareFile
) -> tuple[str | ShareFile, ...]:
    """pcc_rig_emulator's command line. It reads the drivers' own parameter files (one tendon map),
    and is told where the transmitter stands (what tracker_node is told too)."""
    args: tuple[str | ShareFile, ...] = (
        "--dynamixel-link",
        config.dynamixel_link,
        "--trakstar-link",
        config.trakstar_link,
        "--motor-params",
        motor_params,
        "--tracker-params",
        tracker_params,
        "--modules",
        str(int(config.modules)),
        "--lag",
        repr(float(config.lag_s)),
        "--tracker-noise",
        repr(float(config.tracker_noise_m)),
        "--arm",
        config.arm,
        # One word each: a value starting with '-' would read as an option.
        f"--transmitter-translation={_triple(config.transmitter_translation)}",
        f"--transmitter-rpy-deg={_triple(config.transmitter_rpy_deg)}",
    )
    if config.twin_params is not None:
        args += ("--twin-params", str(Path(config.twin_params).expanduser().resolve()))
    return args


def tracker_frame(config: RigConfig) -> dict[str, Any]:
    """tracker_node's transform on the emulated rig: where the emulated transmitter stands."""
    return {
        "transform_translation": [float(v) for v in config.transmitter_translation],
        "transform_rpy_deg": [float(v) for v in config.transmitter_rpy_deg],
    }
