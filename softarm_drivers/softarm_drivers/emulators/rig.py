"""The emulated rig: Dynamixel goals -> tendon metres -> arm tip -> trakSTAR records.

``EmulatedRig(tip_fn)`` runs a DynamixelEmulator and a TrakstarEmulator whose pose comes from
``tip_fn(tendon_metres) -> (xyz metres, quaternion (x, y, z, w))`` evaluated at the servos' present
positions (mapped with the same TendonMap as motor_node). The tip is given in the arm base
frame; ``tracker_from_base`` (the inverse of tracker_node's static transform) turns it into the
transmitter's frame, so the driver recovers base-frame poses. Plug the PCC arm model in as
tip_fn, e.g. ``--tip-fn softarm_sim.some_module:tip``.

An arm with physics (``arm``, a :class:`PhysicalArm` such as the MuJoCo twin) replaces tip_fn: it
is stepped on the wall clock with the servos' positions as its tendon commands, the tracker
reports its tip, and its tendon tensions are the servos' loads (what their current limit caps).
``quirks`` (:class:`DeviceQuirks`) are the devices' imperfections; by default none.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import sys
import time
from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from softarm_core.frames import Transform, to_wxyz
from softarm_drivers.emulators.dynamixel_emulator import DynamixelEmulator
from softarm_drivers.emulators.pty_device import serve_until_stopped
from softarm_drivers.emulators.quirks import DeviceQuirks
from softarm_drivers.emulators.trakstar_emulator import TrakstarEmulator
from softarm_drivers.tendon_map import TendonMap

TipFn = Callable[[np.ndarray], tuple[Sequence[float], Sequence[float]]]


class PhysicalArm(Protocol):
    def advance(self, t: float, x: np.ndarray) -> None:
        """Run the physics to wall time ``t`` (time.monotonic()) with tendon commands ``x`` (m)."""

    def tip(self) -> tuple[np.ndarray, np.ndarray]:
        """The latest tip pose: position (m) and quaternion (x, y, z, w), base frame."""

    def tensions(self) -> np.ndarray:
        """The latest tendon tensions, N (>= 0)."""


def straight_tip(x: np.ndarray, length: float = 0.25) -> tuple[tuple[float, float, float], tuple[float, ...]]:
    """Placeholder until the PCC model is plugged in: the tip moves down the axis by mean(x)."""
    return (0.0, 0.0, length - float(np.mean(x))), (0.0, 0.0, 0.0, 1.0)


class EmulatedRig:
    def __init__(
        self,
        tip_fn: TipFn = straight_tip,
        tendon_map: TendonMap | None = None,
        base_from_tracker: Transform | None = None,
        dynamixel_link: str | None = None,
        trakstar_link: str | None = None,
        quirks: DeviceQuirks | None = None,
        ids: Sequence[int] = (1, 2, 3),
        arm: PhysicalArm | None = None,
    ) -> None:
        self.tip_fn = tip_fn
        self.arm = arm
        self.quirks = q = quirks or DeviceQuirks.ideal()
        self.tendon_map = tendon_map or TendonMap()
        self._tracker_from_base = (base_from_tracker or Transform()).inverse()
        zero = self.tendon_map.to_ticks(self.tendon_map.min_position)
        self.dynamixel = DynamixelEmulator(
            ids,
            dynamixel_link,
            zero.tolist(),
            q.servo_lag_s,
            max_speed_rps=q.servo_max_speed_rps,
            current_limit_a=q.servo_current_limit_a,
            load_fn=self._servo_loads if arm is not None else None,
        )
        self.trakstar = TrakstarEmulator(
            self._pose,
            trakstar_link,
            noise_std=q.tracker_noise_m,
            seed=q.seed,
            drop_rate=q.tracker_drop_rate,
            latency_s=q.tracker_latency_s,
        )

    def tendon_metres(self) -> np.ndarray:
        return self.tendon_map.to_metres(self.dynamixel.present_positions())

    def _servo_loads(self) -> np.ndarray:
        """Step the arm to now with the servos' positions; each servo's load current, A, signed
        as the tick direction that pulls its tendon (the direction its tension resists)."""
        assert self.arm is not None
        self.arm.advance(time.monotonic(), self.tendon_metres())
        kt = self.quirks.servo_torque_constant_nm_per_a
        if kt <= 0:
            return np.zeros(len(self.dynamixel.servos))
        m = self.tendon_map
        return self.arm.tensions() * m.spool_radius / kt * np.asarray(m.directions, dtype=float)

    def _pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        xyz, q = self.arm.tip() if self.arm is not None else self.tip_fn(self.tendon_metres())
        p, q_tracker = self._tracker_from_base.apply(xyz, q)
        return p, to_wxyz(q_tracker)  # the trakSTAR sends the scalar first

    def start(self) -> EmulatedRig:
        self.dynamixel.start()
        self.trakstar.start()
        return self

    def stop(self) -> None:
        self.trakstar.stop()
        self.dynamixel.stop()


def _load(spec: str) -> TipFn:
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tip-fn", help="module:function mapping tendon metres to (xyz, quaternion x, y, z, w)")
    parser.add_argument("--dynamixel-link", help="stable path for the motor bus")
    parser.add_argument("--trakstar-link", help="stable path for the tracker")
    parser.add_argument("--motor-lag", type=float, default=0.0, help="servo first-order lag, s")
    parser.add_argument("--tracker-noise", type=float, default=0.0, help="position noise std, m")
    parser.add_argument(
        "--spool-radius",
        type=float,
        default=TendonMap().spool_radius,
        help="m (as motor_node)",
    )
    args = parser.parse_args(argv)
    tip_fn = _load(args.tip_fn) if args.tip_fn else straight_tip
    rig = EmulatedRig(
        tip_fn,
        TendonMap(spool_radius=args.spool_radius),
        dynamixel_link=args.dynamixel_link,
        trakstar_link=args.trakstar_link,
        quirks=dataclasses.replace(
            DeviceQuirks.ideal(), servo_lag_s=args.motor_lag, tracker_noise_m=args.tracker_noise
        ),
    ).start()
    print(f"motor bus: {rig.dynamixel.link_path}", flush=True)
    return serve_until_stopped(rig, ready=f"tracker:   {rig.trakstar.link_path}")


if __name__ == "__main__":
    sys.exit(main())
