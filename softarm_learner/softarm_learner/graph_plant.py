"""The running node graph as the learning loop's plant: one trial publishes an action on
``cpg/params`` and waits for settled features of the motion it makes.

One trial: publish the action until cpg_node confirms it; wait a dead time of node-clock time
from then; take the first ``estimator/features`` message stamped after it whose settledness is
at least ``threshold``. The dead time is what provably clears the change from the features'
window: the CPG's own settling time from the action it held to the new one
(:func:`softarm_cpg.network.settling_time` with cpg_node's alpha, coupling and frequency_hz from
/parameter_events), plus the arm's lag ``arm_lag_ns`` (command delay, actuator lag, tracker
latency), plus one CPG period of lock-in window. When the held action is not known to have
settled (the first trial, a failed one, another publisher), it is the conservative
``FALLBACK_DEAD_S``. A ``settle_ns`` above 0 is a fixed dead time instead.

What counts as a measurement (a still arm looks settled too): cpg_node's /parameter_events must
confirm the action *after* this trial published it (a dead CPG's last events do not count), its
parameters must still hold it when the features arrive (a restarted CPG starts from its
defaults), and, with the motion check (:mod:`softarm_learner.motion_check`), the tendons on
joint_states covering the features' own window must show the tendons moving with the commanded
amplitude. Otherwise the trial fails (:class:`MeasurementFailed`) with a message that starts with
which: ``stale`` (no features newer than the action's dead time), ``unsettled`` (settledness
below the threshold) or ``still`` (joint_states show a tendon not moving, or do not reach the
features' stamp).

Why the confirmation: a volatile sample sent while the CPG's subscription has not yet matched
the publisher (discovery is not symmetric: the publisher may already count the subscriber) is
silently lost. cpg_node routes every accepted cpg/params message through its own parameters,
and ROS announces each change on /parameter_events; the action is re-published until then.

No ROS here: the node hands in its publisher, its subscriber count and its clock, and feeds the
subscriptions' contents to the ``on_*`` methods. Waits compare ``now_ns()`` (ROS time: with
use_sim_time it follows /clock) and sleep on a condition with short wall timeouts;
``timeout_s`` is a wall-clock safety net for a graph that has stopped (no estimator, no /clock).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from softarm_core.layout import ArmLayout
from softarm_cpg.network import CPGConfig, settling_time

from .motion_check import Verdict, measured_window, motion_problem
from .target_session import MeasurementFailed

POLL_S = 0.05  # wall-clock granularity of every wait (abort, clock and shutdown checks)
REPUBLISH_S = 0.5  # wall time between re-publications of an action the CPG has not confirmed
JOINT_HISTORY = 20000  # joint_states samples kept: > one CPG period at 1 kHz x time_scale 10
DEFAULT_CPG_FREQUENCY_HZ = 1.0  # until cpg_node's frequency_hz shows on /parameter_events
# cpg_node's other dynamics parameters until /parameter_events show them (its defaults).
DEFAULT_CPG = CPGConfig()
CPG_PARAMS = ("frequency_hz", "alpha", "coupling")
# The window-averaged command error the CPG's transient may leave in the features' window: with
# it the features' error on the realistic arm stays that of a long wait (docs/decisions.md).
CPG_TOLERANCE_M = 1e-5
FALLBACK_DEAD_S = 2.0  # the CPG and the arm ~1 s (any action step), then one period at 1 Hz
# What failed, the first word of a failure message (the motion check's is STILL).
STALE, UNSETTLED = "stale", "unsettled"
FEATURE_VALUES = 6  # Ax, Ay, Az, φYX, φZX, settledness (then optional labelled extras)

Check = Callable[[], None]  # raises MeasurementAborted to give up the wait


class Trial(NamedTuple):
    """One measured trial: the features and when, on the node clock (ns), the action was first
    published, confirmed by cpg_node, and measured (the features' stamp). stamp − published is
    the arm time the trial cost."""

    features: np.ndarray
    published_ns: int
    confirmed_ns: int
    stamp_ns: int


def dead_time_s(held: np.ndarray, action: np.ndarray, config: CPGConfig) -> float:
    """From the CPG's change from the settled ``held`` to ``action`` until a one-period window
    ending then holds none of its transient: its settling time plus one period (without the
    arm's lag, which :class:`PlantSettings` adds)."""
    period_s = 1.0 / config.frequency_hz
    return settling_time(held, action, config, CPG_TOLERANCE_M, period_s) + period_s


@dataclass(frozen=True)
class PlantSettings:
    """How a trial is judged (learner_node reads them from its parameters per trial)."""

    settle_ns: int  # fixed dead time after the CPG confirms an action, node clock (0: from the CPG's dynamics)
    threshold: float  # settledness the features need
    timeout_s: float  # wall-clock safety net per trial
    motion_check: bool = True
    motion_tolerance: float = 0.3  # relative deviation of a tendon's peak-to-peak from 2·A
    arm_lag_ns: int = 170_000_000  # CPG command to tracker stamp: command delay + actuator lag + latency


@dataclass(frozen=True)
class GraphNames:
    """Who and what the messages name."""

    cpg_node: str  # fully qualified: its /parameter_events confirm an action
    cpg_topic: str
    features_topic: str
    joints_topic: str


@dataclass
class FeatureSample:
    stamp_ns: int  # data time: the message's "stamp" component, else node clock at reception
    features: np.ndarray
    settledness: float
    seq: int


class GraphPlant:
    """cpg/params out; /parameter_events, estimator/features and joint_states in."""

    def __init__(
        self,
        layout: ArmLayout,
        action_params: Sequence[str],
        names: GraphNames,
        *,
        publish: Callable[[np.ndarray], None],
        subscribers: Callable[[], int],
        now_ns: Callable[[], int],
    ) -> None:
        self.layout, self.names = layout, names
        self._action_params = list(action_params)  # cpg_node's parameters that hold the action in force
        self._publish, self._subscribers, self._now_ns = publish, subscribers, now_ns
        self._features_cond = threading.Condition()
        self._latest: FeatureSample | None = None
        self._feature_seq = 0
        # parameter name -> (value, event number): a confirmation counts only if it came after the publication
        self._cpg_applied: dict[str, tuple[float, int]] = {}
        self._cpg_set_ns: dict[str, int] = {}  # parameter name -> its event's stamp (cpg_node's clock; 0: none)
        self._cpg_events = 0
        self._cpg_dynamics = {name: getattr(DEFAULT_CPG, name) for name in CPG_PARAMS}
        # The action a successful trial (or a settled hold) left the CPG converged on.
        self._settled_action: np.ndarray | None = None
        self._cpg_cond = threading.Condition()  # an event arrived: a confirmation wakes its wait at once
        self._joints_lock = threading.Lock()
        self._joints: deque[tuple[int, np.ndarray]] = deque(maxlen=JOINT_HISTORY)
        self.joint_names = list(layout.joint_names)
        self._joint_index: tuple[tuple[str, ...], list[int] | None] = ((), None)

    # --- what the graph says -------------------------------------------------------------------
    def on_features(self, data: np.ndarray, labels: Sequence[str], received_ns: int) -> bool:
        """One estimator/features message; False if it is too short to be one."""
        if data.size < FEATURE_VALUES:
            return False
        # Float64MultiArray has no header: receipt time stands in for the data time unless the
        # estimator appends a component labelled "stamp" (s, the newest pose's stamp). A lagging
        # estimator makes receipt time too late: features of the previous action would pass.
        stamp = received_ns
        k = list(labels).index("stamp") if "stamp" in labels else -1
        if 0 <= k < data.size and math.isfinite(data[k]):
            stamp = int(round(data[k] * 1e9))
        with self._features_cond:
            self._feature_seq += 1
            self._latest = FeatureSample(stamp, data[:5].copy(), float(data[5]), self._feature_seq)
            self._features_cond.notify_all()
        return True

    def on_cpg_event(self, doubles: Iterable[tuple[str, float]], stamp_ns: int = 0) -> None:
        """One of cpg_node's /parameter_events: its new and changed double parameters, and the
        event's stamp (when cpg_node set them, on its clock; 0 = unknown)."""
        with self._cpg_cond:
            self._cpg_events += 1
            for name, value in doubles:
                if name in self._action_params:
                    self._cpg_applied[name] = (value, self._cpg_events)
                    self._cpg_set_ns[name] = stamp_ns
                elif name in CPG_PARAMS and value > 0.0:
                    self._cpg_dynamics[name] = value
            self._cpg_cond.notify_all()

    def on_joint_states(self, names: tuple[str, ...], positions: Sequence[float], stamp_ns: int) -> None:
        """One joint_states message (``stamp_ns`` 0: none, node clock instead)."""
        # At 10x sim time this runs ~1000 times a wall second: the tendons' indices are looked up
        # once per set of names, not per message.
        cached_names, index = self._joint_index
        if names != cached_names:
            wanted = self.joint_names
            index = [names.index(j) for j in wanted] if set(wanted) <= set(names) else None
            self._joint_index = (names, index)
        if index is None or len(positions) < len(names):
            return
        position = np.asarray(positions, dtype=float)[index]
        with self._joints_lock:
            self._joints.append((stamp_ns or self._now_ns(), position))

    def applies(self, action: np.ndarray, since: int = -1) -> bool:
        """Whether the CPG's parameters hold ``action`` (phases compared modulo a turn), each as
        announced by an event numbered above ``since``."""
        applied, names, n = self._cpg_applied, self._action_params, self.layout.n_tendons
        if any(name not in applied or applied[name][1] <= since for name in names):
            return False
        amp_ok = all(abs(applied[name][0] - a) <= 1e-9 for name, a in zip(names[:n], action[:n]))
        phase_ok = all(
            abs((applied[name][0] - math.degrees(a) + 180.0) % 360.0 - 180.0) <= 1e-6
            for name, a in zip(names[n:], action[n:])
        )
        return amp_ok and phase_ok

    # --- trials --------------------------------------------------------------------------------
    def apply(self, action: np.ndarray, check: Check, deadline: float, timeout: float) -> int:
        """Publish ``action`` until cpg_node's /parameter_events confirm it; returns the node-clock
        time (ns) of the first publication. ``check`` raises MeasurementAborted to give up;
        MeasurementFailed after ``deadline`` (monotonic)."""

        def wait_until(ready: Callable[[], bool], what: str) -> None:
            with self._cpg_cond:
                while not ready():
                    check()
                    if time.monotonic() > deadline:
                        raise MeasurementFailed(f"{what} within {timeout:g} s")
                    self._cpg_cond.wait(POLL_S)

        # A volatile message published before the CPG's subscription matched would be lost.
        wait_until(lambda: self._subscribers() > 0, f"no subscriber on {self.names.cpg_topic} (is cpg_node running?)")
        # With use_sim_time the clock reads 0 until the first /clock message.
        wait_until(lambda: self._now_ns() > 0, "node clock still at 0 (use_sim_time is true: is /clock published?)")

        published_after = self._cpg_events  # a confirmation must come after this publication
        published_ns = self._now_ns()
        self._publish(action)
        last_sent = time.monotonic()

        def applied() -> bool:
            nonlocal last_sent
            if self.applies(action, since=published_after):
                return True
            if time.monotonic() - last_sent > REPUBLISH_S:  # lost or not yet matched: send again
                self._publish(action)
                last_sent = time.monotonic()
            return False

        wait_until(
            applied,
            f"{self.names.cpg_node} did not confirm the action {np.round(action, 5).tolist()} "
            f"(no matching /parameter_events since it was published: is cpg_node running?)",
        )
        return published_ns

    def measure(self, action: np.ndarray, settings: PlantSettings, check: Check) -> np.ndarray:
        """Publish ``action``, then wait for settled features of the motion it makes."""
        return self.trial(action, settings, check).features

    def trial(self, action: np.ndarray, settings: PlantSettings, check: Check) -> Trial:
        """:meth:`measure`, with its times (the features' stamp is the end of the window they describe)."""
        deadline = time.monotonic() + settings.timeout_s
        dead_ns = self.dead_time_ns(action, settings)  # before publishing: the arm is not waiting on it
        self._settled_action = None  # until this trial's features show the CPG converged
        published_ns = self.apply(action, check, deadline, settings.timeout_s)
        # The dead time starts when the CPG is known to run the action, not when it was sent.
        with self._features_cond:
            seq0 = self._feature_seq
        t_pub = self._applied_ns(published_ns)
        motion = ""  # why the latest settled features were not this action's motion
        judged = ""  # the same, from the latest features judged (a failure rather than an unknown)
        # Settled features whose window joint_states have not reached yet: judged again, not
        # replaced by newer features (joint_states that lag steadily would never reach those).
        pending: FeatureSample | None = None
        with self._features_cond:
            while True:
                check()
                if not self.applies(action):
                    raise MeasurementFailed(
                        f"{self.names.cpg_node}'s parameters no longer hold the action during its "
                        f"measurement (cpg_node restarted, or another cpg/params publisher)"
                    )
                now = self._now_ns()
                if now < t_pub:  # the clock jumped back (sim reset, bag loop): restart the dead time
                    t_pub, seq0, pending = now, self._feature_seq, None
                s = pending or self._latest
                if (
                    s is not None
                    and s.seq > seq0
                    and s.stamp_ns >= t_pub + dead_ns
                    and s.settledness >= settings.threshold
                    and np.all(np.isfinite(s.features))
                ):
                    motion, verdict = self._motion_problem(action, s.stamp_ns, settings)
                    if verdict is Verdict.OK:
                        self._settled_action = np.array(action, dtype=float)
                        return Trial(s.features.copy(), published_ns, t_pub, s.stamp_ns)
                    pending = s if verdict is Verdict.WAIT else None
                    if verdict is not Verdict.WAIT:
                        seq0 = s.seq  # judge the next sample
                        # A failure says more than features that could not tell.
                        if verdict is Verdict.FAILED or not judged:
                            judged = motion
                if time.monotonic() > deadline:
                    raise MeasurementFailed(
                        f"{judged or motion} (within {settings.timeout_s:g} s)"
                        if motion
                        else self._describe_wait(s, seq0, t_pub, dead_ns, settings)
                    )
                self._features_cond.wait(POLL_S)

    def hold(self, action: np.ndarray, settings: PlantSettings, check: Check, settle: bool = False) -> str:
        """Put ``action`` back on the arm and wait for cpg_node to confirm it (and, with ``settle``,
        for the dead time after that). Returns what confirmed it."""
        deadline = time.monotonic() + settings.timeout_s
        dead_ns = self.dead_time_ns(action, settings)
        self._settled_action = None
        self.apply(action, check, deadline, settings.timeout_s)
        if settle:
            t_confirmed = self._now_ns()
            while t_confirmed <= self._now_ns() < t_confirmed + dead_ns:  # (a clock jump back ends it)
                check()
                if time.monotonic() > deadline:
                    raise MeasurementFailed(
                        f"the node clock did not advance the dead time within {settings.timeout_s:g} s"
                    )
                time.sleep(POLL_S)
            self._settled_action = np.array(action, dtype=float)
        return f"confirmed by {self.names.cpg_node}"

    def _applied_ns(self, published_ns: int) -> int:
        """When the CPG took the action just confirmed: its events' stamp, not their arrival (the
        trip back costs tens of ms of arm time per trial), within [publication, now]."""
        now = self._now_ns()
        with self._cpg_cond:
            stamps = [self._cpg_set_ns.get(name, 0) for name in self._action_params]
        if not stamps or min(stamps) <= 0:
            return now
        return min(now, max(published_ns, max(stamps)))

    def dead_time_ns(self, action: np.ndarray, settings: PlantSettings) -> int:
        """Node-clock time from cpg_node's confirmation of ``action`` until features stamped after
        it describe only the new motion (the module docstring says how)."""
        if settings.settle_ns > 0:
            return settings.settle_ns
        held, n = self._settled_action, self.layout.n_tendons
        # K > 1 harmonic actions have no settling bound here: they take the fallback.
        if held is None or held.shape != (2 * n - 1,) or np.shape(action) != held.shape or not self.applies(held):
            return int(FALLBACK_DEAD_S * 1e9)
        config = CPGConfig(*(self._cpg_dynamics[name] for name in CPG_PARAMS))
        return int(dead_time_s(held, np.asarray(action, dtype=float), config) * 1e9) + settings.arm_lag_ns

    def _motion_problem(self, action: np.ndarray, stamp_ns: int, settings: PlantSettings) -> tuple[str, Verdict]:
        if not settings.motion_check:
            return "", Verdict.OK
        period_ns = int(1e9 / self._cpg_dynamics["frequency_hz"])
        # Only the judged window is copied out under the lock: a pass over the whole history held
        # it long enough for the joint_states callback to fall behind and drop samples.
        with self._joints_lock:
            newest, window = measured_window(self._joints, stamp_ns, period_ns)
        return motion_problem(
            window,
            newest,
            np.asarray(action[: self.layout.n_tendons]),
            stamp_ns=stamp_ns,
            period_ns=period_ns,
            tolerance=settings.motion_tolerance,
            joint_names=self.joint_names,
            topic=self.names.joints_topic,
        )

    def _describe_wait(
        self, s: FeatureSample | None, seq0: int, t_pub: int, dead_ns: int, settings: PlantSettings
    ) -> str:
        topic, timeout = self.names.features_topic, settings.timeout_s
        waited = (self._now_ns() - t_pub) / 1e9
        settled_ns = t_pub + dead_ns
        if s is None or s.seq <= seq0:
            return f"{STALE}: no message on {topic} within {timeout:g} s of the action (is estimator_node running?)"
        if waited * 1e9 < dead_ns:
            return (
                f"{STALE}: node clock advanced only {waited:.2f} s of the {dead_ns / 1e9:g} s dead time "
                f"within {timeout:g} s wall (sim time stalled, or settle_time_s too long for iteration_timeout_s?)"
            )
        if s.stamp_ns < settled_ns:
            return (
                f"{STALE}: no features on {topic} newer than the action's dead time within {timeout:g} s: the "
                f"newest are stamped {(settled_ns - s.stamp_ns) / 1e9:.2f} s before it ended (is estimator_node "
                f"running?)"
            )
        if s.settledness < settings.threshold:
            return (
                f"{UNSETTLED}: no settled features on {topic} within {timeout:g} s: last settledness "
                f"{s.settledness:.3f} < settle_threshold {settings.threshold:g}"
            )
        return f"{UNSETTLED}: the features on {topic} are not finite ({np.round(s.features, 4).tolist()})"
