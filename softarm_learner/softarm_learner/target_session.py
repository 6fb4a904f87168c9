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
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from .learner import Learner, LearnSettings, Proposal
from .refine import start_episode
from .request import Mode, Refusal, RequestDefaults, RequestFields, TargetRequest, validate_request  # noqa: F401 - callers import them here


class SessionState(StrEnum):
    """Where a session is; the values are what learner/progress and the responses say."""

    ACCEPTED = "accepted"
    RUNNING = "running"
    REPRODUCED = "reproduced"
    CONVERGED = "converged"
    BUDGET_SPENT = "budget exhausted"
    PREEMPTED = "pre-empted"
    FAILED = "failed"


# The finished states, and whether each is a success.
FINAL_STATES = {
    SessionState.REPRODUCED: True,
    SessionState.CONVERGED: True,
    SessionState.BUDGET_SPENT: True,
    SessionState.PREEMPTED: False,
    SessionState.FAILED: False,
}
# The states by their bare names, as callers compare them.
ACCEPTED, RUNNING, REPRODUCED, CONVERGED, BUDGET_SPENT, PREEMPTED, FAILED = SessionState


class Iteration(NamedTuple):
    """One measured iteration (immutable; a NamedTuple because every trial creates one and it is
    the cheapest immutable record to build)."""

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
        self._learn = request.mode == Mode.LEARN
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
    def state(self) -> SessionState:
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
            "mode": str(self.request.mode),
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
            "state": str(state),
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
    def _finish(self, state: SessionState, reason: str = "") -> None:  # with self._lock held
        self._state, self._reason = state, reason
        self._pending = None

    def _message(self, state: SessionState, reason: str) -> str:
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
