"""The MuJoCo twin as the emulated rig's arm (rig.PhysicalArm): its tendons follow the servos,
its tip is what the tracker measures, its tendon tensions are the servos' loads.

The twin is stepped on the wall clock, from the Dynamixel emulator's tick (every few ms), with the
tendon shortenings the servos' present positions give, held over each step: the arm's own
dynamics (gravity, the tendons' finite stiffness, friction) sit behind the same serial
protocols, tendon map and tracker transform as the PCC model. Needs ``softarm_sim`` (and
mujoco) importable, like pcc_rig.
"""

from __future__ import annotations

import threading

import numpy as np

from softarm_core.layout import ArmLayout
from softarm_sim.fidelity import Fidelity
from softarm_sim.twin import TwinArm
from softarm_sim.twin_params import TwinParams

# A stalled emulator thread (a loaded machine) catches up at most this much physics at once, then
# goes on from now: the arm holds its last command over the gap instead of the thread spending
# seconds stepping through it.
MAX_CATCH_UP_S = 0.25
# One sample per advance, taken when asked, no latency or noise: the emulated tracker adds its own.
_NO_TRACKER = Fidelity()


class TwinRigArm:
    def __init__(self, layout: ArmLayout, params: TwinParams | None = None) -> None:
        self._arm = TwinArm(layout, params, _NO_TRACKER, np.random.default_rng(0))
        self._lock = threading.Lock()
        sample = self._arm.advance(0.0, np.zeros(layout.n_tendons))[-1]
        self._tip = (sample.position, sample.orientation)
        self._tensions = np.maximum(-self._arm.twin.tendon_forces(), 0.0)
        self._started = False

    def advance(self, t: float, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=float)
        with self._lock:
            arm = self._arm
            if not self._started or arm.time is None:
                arm.reset(arm.tendons)  # time restarts at the wall clock; the arm stays as it is
                self._started = True
            elif t - arm.time > MAX_CATCH_UP_S:
                arm.advance(arm.time + MAX_CATCH_UP_S, x)
                arm.reset(arm.tendons)
            sample = arm.advance(t, x)[-1]
            # Swapped whole: the tracker's thread reads them without the lock.
            self._tip = (sample.position, sample.orientation)
            self._tensions = np.maximum(-arm.twin.tendon_forces(), 0.0)

    def tip(self) -> tuple[np.ndarray, np.ndarray]:
        return self._tip

    def tensions(self) -> np.ndarray:
        return self._tensions
