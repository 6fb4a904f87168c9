"""The one learning loop: a target's iterations as a ROS-free state machine, and the loop that
drives it through a plant. The batch experiment and learner_node both run :func:`run_session`::

    while session.begin_iteration():          # False once finished or pre-empted
        action = session.propose()            # SI action (cpg/params on the rig)
        achieved = plant.measure_one(action)  # one trial: settled features
        session.record(achieved)              # reward; the learner's update in learn mode

How an algorithm proposes and learns is its :class:`~softarm_learner.learner.Episode`'s business;
the session adds validation, stop criteria, the best iteration and pre-emption. Another thread
may call :meth:`TargetSession.preempt` at any time: the session stops at its next iteration
boundary (an iteration whose features have not arrived yet is abandoned and never used for an
update).

Outcome conventions (what the SetTarget response says):

* reproduce: one step of the policy mean, no update; success once it has been measured.
* learn: success when the request ran to its end, converged (error < tolerance) or with its
  iteration budget spent; the message says which. ``error``, ``achieved`` and ``cpg_params``
  are the best iteration's (:meth:`TargetSession.best_action`: the action to leave the arm on).
  With ``LearnSettings.reproduce_first`` iteration 1 is the policy's mean (σ = 0) and later
  trials explore with σ of the best reward so far; ``LearnSettings.refine`` picks the episode
  (:func:`softarm_learner.refine.start_episode`).
* pre-empted, failed (e.g. no settled features in time), refused: success = false.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from softarm_core.features import wrap_angle

from .learner import Learner, LearnSettings, Proposal
from .refine import start_episode

MODES = ("reproduce", "learn")
MAX_MODE_LENGTH = 32  # longer is garbage: refused, and echoed only this far
# Phases are angles: one turn either way is a notation (wrapped to (−π, π]); beyond that it is a
# unit mistake (degrees for radians) or garbage, and 1e300 rad has no meaningful remainder.
MAX_PHASE_RAD = 2.0 * math.pi
MAX_ITERATIONS_CAP = 1_000_000  # learner_node's default_max_iterations range
# A tip amplitude beyond this is a unit mistake (mm for m) or garbage, not a target: the
# simulated module is 0.25 m long, and no soft arm of this kind moves its tip by a metre.
ABSURD_AMPLITUDE_M = 1.0

# Session states; the finished ones are the keys of FINAL_STATES (value: success).
ACCEPTED, RUNNING = "accepted", "running"
REPRODUCED, CONVERGED, BUDGET_SPENT = "reproduced", "converged", "budget exhausted"
PREEMPTED, FAILED = "pre-empted", "failed"
FINAL_STATES = {REPRODUCED: True, CONVERGED: True, BUDGET_SPENT: True, PREEMPTED: False, FAILED: False}


class Refusal(ValueError):
    """The request is refused; the message says why (it goes into the response)."""


class RequestFields(Protocol):
    """What a SetTarget request or a ReachTarget goal carries (softarm_interfaces), duck-typed. A
    goal has no ``wait``: its result always comes at the end, as with wait = true."""

    amplitude_x: float
    amplitude_y: float
    amplitude_z: float
    phase_yx: float
    phase_zx: float
    mode: str
    max_iterations: int
    tolerance: float
    wait: bool


@dataclass(frozen=True)
class RequestDefaults:
    max_iterations: int = 50
    tolerance: float = 0.05
    known_tolerance: float = 0.1  # how far outside the policy's workspace box, in box widths
    max_iterations_cap: int = MAX_ITERATIONS_CAP  # a larger request budget is capped to this


@dataclass(frozen=True)
class TargetRequest:
    """A validated request: target features (phases wrapped to (−π, π]) and the budget."""

    target: np.ndarray
    mode: str
    max_iterations: int
    tolerance: float
    wait: bool
    notes: tuple[str, ...] = ()  # what validation changed (a capped budget), for the response

    def describe(self) -> str:
        ax, ay, az, pyx, pzx = self.target
        return (
            f"Ax={ax * 1e3:.2f} mm Ay={ay * 1e3:.2f} mm Az={az * 1e3:.2f} mm "
            f"φYX={math.degrees(pyx):.1f}° φZX={math.degrees(pzx):.1f}°"
        )


FIELD_NAMES = ("amplitude_x", "amplitude_y", "amplitude_z", "phase_yx", "phase_zx")


def validate_request(req: RequestFields, policy: Learner | None, defaults: RequestDefaults) -> TargetRequest:
    """Check a request against the loaded policy; raise :class:`Refusal` with the reason."""
    raw_mode = req.mode or ""
    if len(raw_mode) > MAX_MODE_LENGTH:
        raise Refusal(
            f"mode is {len(raw_mode)} characters long (at most {MAX_MODE_LENGTH}): {raw_mode[:MAX_MODE_LENGTH]!r}..."
        )
    mode = raw_mode.strip().lower() or "reproduce"
    if mode not in MODES:
        raise Refusal(f"unknown mode {raw_mode!r}: use 'reproduce' (or '') or 'learn'")
    values = [float(getattr(req, name)) for name in FIELD_NAMES]
    bad = [f"{n}={v}" for n, v in zip(FIELD_NAMES, values, strict=True) if not math.isfinite(v)]
    if bad:
        raise Refusal(f"target must be finite numbers, got {', '.join(bad)}")
    negative = [f"{n}={v:g}" for n, v in zip(FIELD_NAMES[:3], values[:3], strict=True) if v < 0.0]
    if negative:
        raise Refusal(f"amplitudes must be >= 0 m, got {', '.join(negative)}")
    absurd = [f"{n}={v:g}" for n, v in zip(FIELD_NAMES[:3], values[:3], strict=True) if v > ABSURD_AMPLITUDE_M]
    if absurd:
        raise Refusal(
            f"amplitudes are absurd for this arm (> {ABSURD_AMPLITUDE_M:g} m; units are metres): {', '.join(absurd)}"
        )
    absurd = [f"{n}={v:g}" for n, v in zip(FIELD_NAMES[3:], values[3:], strict=True) if abs(v) > MAX_PHASE_RAD]
    if absurd:
        raise Refusal(f"{', '.join(absurd)}: phases must satisfy |φ| <= 2π (radians, not degrees)")
    tolerance = float(req.tolerance)
    if not math.isfinite(tolerance) or tolerance < 0.0:
        raise Refusal(f"tolerance must be a finite error >= 0 (0 = node default), got {req.tolerance}")
    if policy is None:
        raise Refusal("no policy loaded: set parameter policy_file and call learner/reload_policy")
    target = np.array(values)
    target[3:] = wrap_angle(target[3:])
    if not bool(policy.knows(target, tolerance=defaults.known_tolerance)):
        raise Refusal(
            f"target outside what the policy knows (its workspace box ± {defaults.known_tolerance:g} "
            f"of each range): {_describe_box(policy, target)}"
        )
    notes: tuple[str, ...] = ()
    if mode == "reproduce":
        budget = 1
    else:
        budget = int(req.max_iterations) if int(req.max_iterations) > 0 else defaults.max_iterations
        if budget > defaults.max_iterations_cap:
            notes = (f"max_iterations {budget} capped to the node's limit {defaults.max_iterations_cap}",)
            budget = defaults.max_iterations_cap
    wait = bool(getattr(req, "wait", True))
    return TargetRequest(target, mode, budget, tolerance if tolerance > 0.0 else defaults.tolerance, wait, notes)


def _describe_box(policy: Learner, target: np.ndarray) -> str:
    """Which components lie outside the policy's state box, with the box, for the refusal."""
    space = policy.states
    u = space.to_unit(target)
    parts = []
    for k, name in enumerate(FIELD_NAMES):
        if space.periodic[k] or 0.0 <= u[k] <= 1.0:
            continue
        lo, hi = space.low[k], space.low[k] + space.width[k]
        if k < 3:
            parts.append(f"{name}={target[k]:.4g} m not in [{lo:.4g}, {hi:.4g}] m")
        else:
            parts.append(
                f"{name}={math.degrees(target[k]):.1f}° not in [{math.degrees(lo):.1f}°, {math.degrees(hi):.1f}°]"
            )
    return "; ".join(parts) or "outside the box"


class Iteration(NamedTuple):
    """One measured iteration (immutable; a NamedTuple: a trial creates one, and a frozen
    dataclass's __init__ costs three times as much)."""

    index: int  # type: ignore[assignment]  # 1-based; shadows tuple.index, which nothing calls
    action: np.ndarray  # SI, as published
    achieved: np.ndarray
    error: float
    sigma: float


@dataclass(frozen=True)
class Outcome:
    """The SetTarget response fields of a finished (or running) session."""

    success: bool
    message: str
    achieved: list[float]
    error: float
    iterations: int
    cpg_params: list[float]
    best_iteration: int = 0  # 1-based index of the iteration reported (0: none measured)


class MeasurementAborted(Exception):
    """A plant gives up on the running trial: the session was pre-empted or the node stops."""


class MeasurementFailed(Exception):
    """A plant has no usable measurement for this trial; the message says what is missing."""


class TargetSession:
    """The iterations of one validated request on one policy.

    Thread safety: :meth:`preempt`, :attr:`preempt_requested`, :attr:`state`, :meth:`outcome`
    and :meth:`progress` may be called from any thread; the iteration methods from one
    worker thread. The caller serialises :meth:`record` with anything else that touches the
    policy's weights (e.g. saving it).
    """

    def __init__(
        self,
        request: TargetRequest,
        policy: Learner,
        settings: LearnSettings,
        rng: np.random.Generator,
        request_id: int = 0,
        last_reward: float | None = None,
    ) -> None:
        self.request, self.policy, self.settings, self.rng = request, policy, settings, rng
        self.request_id = request_id
        self._lock = threading.Lock()
        # Written under the lock, read anywhere (an attribute read is atomic): nobody waits on
        # it, so no Event (whose Condition costs a session ~2 µs to build).
        self._preempt = False
        self._preempted_by = ""
        self.done = threading.Event()  # set by the driver once it will touch the session no more
        self._state = ACCEPTED
        self._reason = ""
        self._learn = request.mode == "learn"
        self._episode = (
            start_episode(policy, request.target, settings, last_reward)
            if self._learn
            else policy.episode(request.target, settings, last_reward)
        )
        # Iteration 1 of a learn session is the reproduce trial; σ follows the best reward after it.
        self._reproduce_first = self._learn and settings.reproduce_first
        self._pending: Proposal | None = None
        self.last: Iteration | None = None
        self.best: Iteration | None = None
        self.iterations = 0
        self.updates = 0  # CACLA updates applied to the policy

    # --- any thread ------------------------------------------------------------------------
    @property
    def state(self) -> str:
        with self._lock:
            return self._state

    @property
    def finished(self) -> bool:
        return self.state in FINAL_STATES

    @property
    def preempt_requested(self) -> bool:
        return self._preempt

    def preempt(self, by: str = "a newer request") -> bool:
        """Ask the session to stop at its next iteration boundary; False if already finished."""
        with self._lock:
            if self._state in FINAL_STATES:
                return False
            self._preempted_by = by
            self._preempt = True
        return True

    def outcome(self) -> Outcome:
        with self._lock:
            state, reason, best = self._state, self._reason, self.best
        # The best iteration, not the last: a learn session must never report (or leave) worse.
        achieved = list(map(float, best.achieved)) if best else [math.nan] * 5
        params = list(map(float, best.action)) if best else [math.nan] * self.policy.actions.size
        err = best.error if best else math.nan
        return Outcome(
            FINAL_STATES.get(state, False),
            self._message(state, reason),
            achieved,
            err,
            self.iterations,
            params,
            best.index if best else 0,
        )

    def best_action(self) -> np.ndarray | None:
        """The action (SI) of the best measured iteration, to leave the arm on at the end (None:
        nothing measured)."""
        with self._lock:
            best = self.best
        return None if best is None else best.action.copy()

    def progress(self) -> dict[str, str]:
        """Key/values for learner/progress."""
        with self._lock:
            state, last, pending = self._state, self.last, self._pending
        sigma = pending.sigma if pending else (last.sigma if last else self.sigma)
        values = {
            "request": str(self.request_id),
            "target": _fmt(self.request.target),
            "mode": self.request.mode,
            "iteration": str(self.iterations),
            "max_iterations": str(self.request.max_iterations),
            "tolerance": f"{self.request.tolerance:.4g}",
            "error": f"{last.error:.4f}" if last else "nan",
            "best_error": f"{self.best.error:.4f}" if self.best else "nan",
            "sigma": f"{sigma:.4g}",
            "action": _fmt(
                pending.action if pending else (last.action if last else np.full(self.policy.actions.size, np.nan))
            ),
            "achieved": _fmt(last.achieved if last else np.full(5, np.nan)),
            "state": state,
        }
        return values

    # --- the worker thread -------------------------------------------------------------------
    @property
    def sigma(self) -> float:
        """Exploration σ of the next learn trial (0 in reproduce mode)."""
        return self._episode.sigma if self._learn else 0.0

    @property
    def last_reward(self) -> float:
        """The reward of the latest measured iteration (or the one the session started from)."""
        last = self.last  # the episode's may be the best one's (reproduce_first)
        return -last.error if last is not None else self._episode.last_reward

    def begin_iteration(self) -> bool:
        """At an iteration boundary: True to run another iteration, False when finished."""
        with self._lock:
            if self._state in FINAL_STATES:
                return False
            if self._preempt:
                self._finish(PREEMPTED, self._preempted_by)
                return False
            self._state = RUNNING
            return True

    def propose(self) -> np.ndarray:
        """The next action (SI): the policy's mean (reproduce) or an exploring trial (learn)."""
        explore = self._learn and not (self._reproduce_first and self.best is None and self.iterations == 0)
        proposal = self._episode.propose(self.rng, explore=explore)
        with self._lock:
            self._pending = proposal
        return proposal.action

    def record(self, achieved: np.ndarray) -> Iteration:
        """Measured features for the proposed action: reward, update (learn), stop criteria."""
        achieved = np.asarray(achieved, dtype=float)
        proposal = self._pending
        if proposal is None:
            raise RuntimeError("record() without propose()")
        if achieved.shape != (5,) or not all(map(math.isfinite, achieved.tolist())):  # cheap for 5 numbers
            raise ValueError(f"achieved features must be 5 finite numbers, got {achieved!r}")
        r = self._episode.observe(proposal, achieved, learn=self._learn)
        self.updates += self._learn
        it = Iteration(self.iterations + 1, proposal.action, achieved, -r, proposal.sigma)
        with self._lock:
            self._pending = None
            self.iterations = it.index
            self.last = it
            if self.best is None or it.error < self.best.error:
                self.best = it
            if self._reproduce_first:  # σ(R) of the best reward so far, not of the last
                self._episode.last_reward = -self.best.error
            if not self._learn:
                self._finish(REPRODUCED)
            elif it.error < self.request.tolerance:
                self._finish(CONVERGED)
            elif it.index >= self.request.max_iterations:
                self._finish(BUDGET_SPENT)
        return it

    def record_missing(self) -> None:
        """The trial of the proposed action gave no measurement (a streaming estimator that never
        settled): the iteration is spent, nothing is learned."""
        with self._lock:
            self._pending = None
            self.iterations += 1
            if self.iterations >= self.request.max_iterations:
                self._finish(BUDGET_SPENT)

    def fail(self, reason: str, even_if_finished: bool = False) -> None:
        """End the session unsuccessfully (the in-flight iteration, if any, is dropped).
        ``even_if_finished``: also when the last :meth:`record` finished it (its update was undone)."""
        with self._lock:
            if self._state not in FINAL_STATES or even_if_finished:
                self._finish(FAILED, reason)

    def abandon_iteration(self) -> None:
        """Drop the proposed action whose features will never come (pre-emption, shutdown)."""
        with self._lock:
            self._pending = None

    # --- internals --------------------------------------------------------------------------
    def _finish(self, state: str, reason: str = "") -> None:  # with self._lock held
        self._state, self._reason = state, reason
        self._pending = None

    def _message(self, state: str, reason: str) -> str:
        n, req = self.iterations, self.request
        err = f"{self.last.error:.4f}" if self.last else "n/a"
        if state == REPRODUCED:
            return f"reproduced: error {err}"
        if state == CONVERGED:
            return f"converged: error {err} < tolerance {req.tolerance:g} after {n} iteration(s)"
        if state == BUDGET_SPENT:
            best = f"{self.best.error:.4f}" if self.best else "n/a"
            return (
                f"budget exhausted: {n} iteration(s), last error {err}, best {best} "
                f"(tolerance {req.tolerance:g} not reached)"
            )
        if state == PREEMPTED:
            return f"pre-empted by {reason or 'a newer request'} after {n} iteration(s) (last error {err})"
        if state == FAILED:
            return f"failed after {n} iteration(s): {reason}"
        return f"{state}: {n} iteration(s) so far, last error {err}"


def run_session(
    session: TargetSession,
    plant,
    update_lock: contextlib.AbstractContextManager | None = None,
    before_measure: Callable[[TargetSession], None] | None = None,
    after_record: Callable[[TargetSession, Iteration], None] | None = None,
) -> None:
    """Drive ``session`` through ``plant`` (anything with ``measure_one(action) -> features``) to its end.

    ``update_lock`` serialises the learner's update with other users of its weights (saving).
    A plant raises :class:`MeasurementAborted` to drop the running trial (the session then ends
    pre-empted) or :class:`MeasurementFailed` to end the session failed; non-finite features
    spend the iteration without learning.
    """
    lock = update_lock if update_lock is not None else contextlib.nullcontext()
    while session.begin_iteration():
        action = session.propose()
        if before_measure is not None:
            before_measure(session)
        try:
            achieved = np.asarray(plant.measure_one(action), dtype=float)
        except MeasurementAborted:
            session.abandon_iteration()
            if not session.preempt_requested:
                session.preempt("node shutdown")
            continue  # begin_iteration() ends the session as pre-empted
        except MeasurementFailed as exc:
            session.fail(str(exc))
            return
        if not all(map(math.isfinite, achieved.ravel().tolist())):  # np.isfinite's cost for 5 numbers
            session.record_missing()
            continue
        with lock:
            it = session.record(achieved)
        if after_record is not None:
            after_record(session, it)


class SessionSlot:
    """The one running session of a node: installing a new one pre-empts the old."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._current: TargetSession | None = None

    @property
    def current(self) -> TargetSession | None:
        with self._lock:
            return self._current

    def busy(self) -> bool:
        s = self.current
        return s is not None and not s.done.is_set()

    def install(self, session: TargetSession) -> tuple[TargetSession | None, bool]:
        """Make ``session`` current. Returns the previous session if its driver has not let go
        of it yet (wait for its ``done`` before driving the new one), and whether this
        pre-empted it (False when it had finished on its own)."""
        with self._lock:
            old, self._current = self._current, session
        if old is None or old.done.is_set():
            return None, False
        return old, old.preempt(f"request #{session.request_id}")


def _fmt(values: np.ndarray) -> str:
    return "[" + ", ".join(f"{float(v):.6g}" for v in np.asarray(values).reshape(-1)) + "]"
