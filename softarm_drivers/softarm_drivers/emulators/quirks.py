"""What the emulated devices do that ideal ones would not: each quirk a number, 0 turns it off.

The defaults are what a real rig has (docs/rig.md, "The emulated rig's quirks"): the servo's own
position loop and its limits, the trakSTAR's noise and lost records, the USB-serial adapter's
latency. The transmitter frame, the other quirk of a real rig, is the tracker_node transform the
emulator reads (``--tracker-params``, ``--transmitter-*``), since the driver must apply the same.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class DeviceQuirks:
    # The servo's P-loop: the present position follows the goal with this time constant.
    servo_lag_s: float = 0.02
    # Top speed of a servo (its Velocity Limit), rev/s. An XL430-W250 manages ~1 rev/s, which at
    # the 10 mm spool is 0.064 m/s, half of the CPG's 2 pi nu A_max = 0.126 m/s at 1 Hz: a rig
    # must pick spools or servos for that; the default is a servo that does.
    servo_max_speed_rps: float = 3.0
    # The servo's Current Limit, A: the XL430-W250's stall current at 12 V.
    servo_current_limit_a: float = 1.4
    # Torque per amp, N m/A (XL430-W250: 1.5 N m stall torque at 1.4 A): tendon tension x spool
    # radius / this is the current a tendon load draws.
    servo_torque_constant_nm_per_a: float = 1.07
    # The trakSTAR's white position noise per axis (std), m.
    tracker_noise_m: float = 0.0003
    # Chance that a streamed record is lost whole (a framing error on the line): 1 in 500.
    tracker_drop_rate: float = 0.002
    # The USB-serial adapter's latency (an FTDI chip's default latency timer on Linux), s.
    tracker_latency_s: float = 0.016
    # Seed of the tracker's noise and its lost records.
    seed: int = 0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{f.name} must be a finite number >= 0, got {value!r}")
        if self.tracker_drop_rate >= 1.0:
            raise ValueError(f"tracker_drop_rate must be below 1, got {self.tracker_drop_rate}")

    @classmethod
    def ideal(cls) -> DeviceQuirks:
        """Devices that do exactly what they are told (unit tests of the protocols)."""
        return cls(**{f.name: 0 for f in dataclasses.fields(cls)})


HELP = {
    "servo_lag_s": "servo P-loop time constant, s",
    "servo_max_speed_rps": "servo top speed (Velocity Limit), rev/s",
    "servo_current_limit_a": "servo Current Limit, A (a tendon load above it stalls the servo)",
    "servo_torque_constant_nm_per_a": "servo torque per amp, N m/A",
    "tracker_noise_m": "tracker white position noise (std), m",
    "tracker_drop_rate": "chance that a streamed tracker record is lost",
    "tracker_latency_s": "USB-serial adapter latency of the tracker, s",
    "seed": "seed of the tracker noise and lost records",
}
# The options the emulator has always had keep their names.
OPTION_NAMES = {"servo_lag_s": "--lag", "tracker_noise_m": "--tracker-noise"}


def option(name: str) -> str:
    return OPTION_NAMES.get(name, "--" + name.replace("_", "-"))


def add_quirk_options(p: argparse.ArgumentParser) -> None:
    """One option per quirk, its default the documented one (0 turns it off)."""
    d = DeviceQuirks()
    g = p.add_argument_group("device quirks (0 turns one off)")
    for f in dataclasses.fields(DeviceQuirks):
        kind = int if f.name == "seed" else float
        g.add_argument(option(f.name), dest=f.name, type=kind, default=getattr(d, f.name), help=HELP[f.name])


def quirks_from_args(args: argparse.Namespace) -> DeviceQuirks:
    return DeviceQuirks(**{f.name: getattr(args, f.name) for f in dataclasses.fields(DeviceQuirks)})
