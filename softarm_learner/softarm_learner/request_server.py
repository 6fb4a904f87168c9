"""learner_node's requests without ROS: the one running request, pre-emption, cancel, holding the
best action, and the worker that drives each request through the plant.

Both front ends (a SetTarget request, a ReachTarget goal) start a request through
:meth:`RequestServer.start`, so either pre-empts the other. A new request pre-empts the running
one: the old session is told to stop, its waiting aborts within ~POLL_S, the half-finished
iteration is dropped (no update from stale features), its progress says "pre-empted", and only
then does the new request's worker publish its first action. A refused request (NaN, out of the
workspace, ...) leaves a running one alone. Request ids and hand-overs are under one lock, so
the newest of simultaneous requests wins.

Each accepted request runs in its own worker thread, never in the caller's: a front end that
waits for the result (:meth:`RequestServer.wait_done`) blocks only itself. A cancel stops at the
next iteration boundary like a pre-emption, then re-publishes the best action found so far and
waits for the plant to confirm it. A learn request that ends on a trial worse than its best does
the same (and waits the dead time), so it never leaves the arm worse than the best it found. A
learn update that leaves the learner non-finite is undone and fails its session.
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from .learner import Learner, LearnSettings
from .policy_store import Log, PolicyStore
from .request import Mode, Refusal, RequestDefaults, RequestFields, TargetRequest, validate_request
from .target_session import (
    Iteration,
    MeasurementAborted,
    MeasurementFailed,
    SessionSlot,
    SessionState,
    TargetSession,
    run_session,
)

POLL_S = 0.05  # wall-clock granularity of every wait (pre-emption, clock and shutdown checks)
HANDOVER_TIMEOUT_S = 10.0  # a pre-empted session stops within ~POLL_S; this is a safety net
SHUTDOWN_WAIT_S = 2.0  # a stopping session lets go within ~POLL_S; don't hold up a supervisor's SIGTERM

# measure(action, session) -> features: one trial; raises MeasurementAborted / MeasurementFailed.
Measure = Callable[[np.ndarray, TargetSession], np.ndarray]
# hold(action, check, settle) -> what confirmed it: put an action back on the arm and wait until it
# runs (and, with settle, the dead time after); ``check`` raises MeasurementAborted to give up.
Hold = Callable[[np.ndarray, Callable[[], None], bool], str]
IterationHook = Callable[[TargetSession, Iteration], None]


@dataclass
class Run:
    """One accepted request as its worker drives it, whichever front end started it."""

    session: TargetSession
    note: str = ""  # for the response: a pre-empted request, a capped budget, the held action
    on_iteration: IterationHook | None = None  # after each measured iteration (a front end's feedback)
    cancel: threading.Event = field(default_factory=threading.Event)  # stop, then hold the best action
    held: str = ""  # what holding the best action did (for the result)
    worker: threading.Thread | None = None

    @property
    def canceled(self) -> bool:
        return self.cancel.is_set() and self.session.state == SessionState.PREEMPTED


class _UpdateGuard:
    """The learner before each learn update, to undo one that left it non-finite."""

    def __init__(self, learner: Learner, lock: threading.Lock) -> None:
        self._learner, self._lock = learner, lock
        self._saved: object = None

    def snapshot(self) -> None:
        with self._lock:
            self._saved = self._learner.snapshot()

    def undo_if_non_finite(self) -> bool:
        with self._lock:
            if self._learner.weights_finite():
                return False
            self._learner.restore(self._saved)
            return True


class _Trials:
    """One session's trials through the rig: the plant of :func:`run_session`."""

    def __init__(self, measure: Measure, session: TargetSession) -> None:
        self._measure, self._session = measure, session

    def measure_one(self, action: np.ndarray) -> np.ndarray:
        return self._measure(action, self._session)


class RequestServer:
    """The one running request of a node, its hand-overs and its worker threads.

    ``configure()`` gives each new request the node's current defaults and learn settings;
    ``progress(session)`` is called at every change a client may want to see; ``alive()`` turns
    False when the process is going down (every wait then gives up).
    """

    def __init__(
        self,
        store: PolicyStore,
        log: Log,
        rng: np.random.Generator,
        *,
        measure: Measure,
        hold: Hold,
        configure: Callable[[], tuple[RequestDefaults, LearnSettings]],
        progress: Callable[[TargetSession], None],
        alive: Callable[[], bool] = lambda: True,
    ) -> None:
        self._store, self._log, self._rng = store, log, rng
        self._measure, self._hold, self._configure, self._progress, self._alive = (
            measure,
            hold,
            configure,
            progress,
            alive,
        )
        self._start_lock = threading.Lock()  # serialises request hand-overs and reloads
        self.slot = SessionSlot()
        self.ids: Iterator[int] = itertools.count(1)
        self._stopping = threading.Event()

    # --- front ends ----------------------------------------------------------------------------
    def validate(self, fields: RequestFields) -> TargetRequest:
        """``fields`` as a request started now would read them; raises :class:`Refusal`."""
        defaults, _ = self._configure()
        return validate_request(fields, self._store.policy, defaults)

    def start(
        self,
        fields: RequestFields,
        origin: str,
        admit: Callable[[], str] | None = None,
        on_iteration: IterationHook | None = None,
    ) -> Run:
        """Validate ``fields``, pre-empt the running request, wait until it lets go, and start a worker
        on the new one. Raises :class:`Refusal` (logged), also when ``admit()`` names a reason: it is
        asked under the start lock, so nothing can be installed between its answer and this start."""
        with self._start_lock:
            # Numbered under the lock: among simultaneous requests the highest id is installed last and wins.
            rid = next(self.ids)
            defaults, settings = self._configure()
            policy = self._store.policy
            try:
                if self._stopping.is_set():
                    raise Refusal("learner_node is shutting down")
                request = validate_request(fields, policy, defaults)
                if admit is not None and (why := admit()):
                    raise Refusal(why)
            except Refusal as exc:
                self._log.warning(f"request #{rid} ({origin}) refused: {exc}")
                raise
            assert policy is not None  # validation refuses a request without a policy
            run = Run(TargetSession(request, policy, settings, self._rng, rid), on_iteration=on_iteration)
            preempted = self._hand_over(run.session)
            budget = (
                "1 step"
                if request.mode == Mode.REPRODUCE
                else f"<= {request.max_iterations} iterations, tolerance {request.tolerance:g}"
            )
            self._log.info(f"request #{rid}: {request.mode} {request.describe()} ({budget}, {origin})")
            # The note before the worker starts: the worker appends to it when it ends.
            run.note = f"; pre-empted request #{preempted}" if preempted is not None else ""
            run.note += "".join(f"; {n}" for n in request.notes)
            run.worker = threading.Thread(target=self._drive, args=(run,), name=f"learner-request-{rid}", daemon=True)
            run.worker.start()
        if request.notes:
            self._log.warning(f"request #{rid}: {'; '.join(request.notes)}")
        return run

    def _hand_over(self, session: TargetSession) -> int | None:
        """Install ``session``; wait for the one it replaces to let go. Returns the id of the
        session it pre-empted (None: there was none still running)."""
        old, preempted = self.slot.install(session)
        if old is None:
            return None
        if preempted:
            self._log.info(f"request #{session.request_id} pre-empts request #{old.request_id}; waiting for it to stop")
        # Never two sessions driving the plant: the old one lets go within ~POLL_S.
        if not old.done.wait(HANDOVER_TIMEOUT_S):
            self._log.error(
                f"request #{old.request_id} did not stop within "
                f"{HANDOVER_TIMEOUT_S:g} s; starting #{session.request_id} anyway"
            )
        return old.request_id if preempted else None

    def wait_done(self, run: Run, poll: Callable[[], None] | None = None) -> None:
        """Block the calling thread until ``run``'s worker lets go of it (``poll`` every POLL_S)."""
        while not run.session.done.wait(POLL_S):
            if poll is not None:
                poll()
            if not self._alive() or run.worker is None or not run.worker.is_alive():
                break

    def cancel(self, run: Run) -> None:
        """Stop ``run`` at its next iteration boundary, then hold its best action."""
        if run.cancel.is_set() or run.session.preempt_requested:
            return
        run.cancel.set()  # before preempt: the worker reads it once the session has stopped
        run.session.preempt("a cancel request")

    def when_idle(self, action: Callable[[], tuple[bool, str]], doing: str) -> tuple[bool, str]:
        """``action()`` unless a request is running; no request can start meanwhile."""
        with self._start_lock:
            current = self.slot.current
            if self.slot.busy() and current is not None:
                return False, (
                    f"request #{current.request_id} is running: wait for it (or pre-empt it with a "
                    f"reproduce request) before {doing}"
                )
            return action()

    def check(self, session: TargetSession) -> None:
        """Raise MeasurementAborted once ``session`` is to stop (pre-empted, or the node stops)."""
        if session.preempt_requested or self._stopping.is_set() or not self._alive():
            raise MeasurementAborted

    def stop(self) -> None:
        """Start no more requests and pre-empt the running one (its worker lets go within ~POLL_S)."""
        self._stopping.set()
        session = self.slot.current
        if session is not None and not session.done.is_set():
            session.preempt("node shutdown")

    def idle(self) -> bool:
        """No request is running (after :meth:`stop`: none will)."""
        session = self.slot.current
        return session is None or session.done.is_set()

    def close(self) -> None:
        """:meth:`stop`, and wait (bounded) until the running request has let go."""
        self.stop()
        session = self.slot.current
        if session is not None:
            session.done.wait(SHUTDOWN_WAIT_S)

    # --- the worker ----------------------------------------------------------------------------
    def _drive(self, run: Run) -> None:
        """Worker thread: run the session's iterations through the plant (the same loop as the batch
        experiment: :func:`run_session`); then hold the best action if the request asks for it."""
        session = run.session
        guard = _UpdateGuard(session.policy, self._store.lock) if session.request.mode == Mode.LEARN else None

        def before_measure(s: TargetSession) -> None:
            if guard is not None:
                guard.snapshot()
            self._progress(s)

        try:
            with threadpool_limits(limits=1):  # tiny vector ops: BLAS threads only cost here
                run_session(
                    session,
                    _Trials(self._measure, session),
                    self._store.lock,
                    before_measure=before_measure,
                    after_record=lambda s, it: self._after_record(run, guard, it),
                )
        except Exception as exc:  # noqa: BLE001 - a worker must never die silently
            self._log.error(f"request #{session.request_id}: internal error: {exc!r}")
            session.fail(f"internal error: {exc!r}")
        finally:
            try:
                self._conclude(run)
            finally:
                session.done.set()  # whatever happened above, nobody may wait for it forever

    def _after_record(self, run: Run, guard: _UpdateGuard | None, it: Iteration) -> None:
        s, rid = run.session, run.session.request_id
        if guard is not None and guard.undo_if_non_finite():  # an overflow must neither steer the arm nor be saved
            s.fail(
                f"iteration {it.index}'s update made the policy's weights non-finite; they are restored to before it",
                even_if_finished=True,
            )
            self._log.error(f"request #{rid}: update gave non-finite weights (error {it.error:.4g}); undone")
            return
        if s.updates > 0:
            self._store.learned()
        self._log.info(
            f"request #{rid} {s.request.mode} iteration {it.index}/{s.request.max_iterations}: "
            f"error {it.error:.4f} σ {it.sigma:.3g} action {np.round(it.action, 5).tolist()}"
        )
        self._progress(s)
        if run.on_iteration is not None:
            try:
                run.on_iteration(s, it)
            except Exception as exc:  # noqa: BLE001 - a front end's failure must not stop the session
                self._log.warning(f"request #{rid}: iteration {it.index} not reported: {exc!r}")

    def _conclude(self, run: Run) -> None:
        """After the last iteration: hold the best action if asked to, report the end."""
        session, rid = run.session, run.session.request_id
        session.fail("stopped")  # no-op unless something left it unfinished
        learn_ended = session.state in (SessionState.CONVERGED, SessionState.BUDGET_SPENT)
        if run.canceled:
            run.held = self._hold_best(session)
            self._log.info(f"request #{rid} canceled: {run.held}")
        elif session.request.mode == Mode.LEARN and learn_ended and session.best is not session.last:
            # A learn request never leaves the arm worse than the best it found, and answers once
            # the arm runs it steadily (the same dead time as an iteration's).
            run.held = self._hold_best(session, settle=True)
            run.note += f"; {run.held}"
            self._log.info(f"request #{rid}: {run.held}")
        self._progress(session)
        done = f"request #{rid} done: {session.outcome().message}"
        # (one severity per call site: rclpy refuses a call whose severity changes)
        if session.state == SessionState.FAILED:
            self._log.error(done)
        else:
            self._log.info(done)

    def _hold_best(self, session: TargetSession, settle: bool = False) -> str:
        """Put the best action back on the arm; gives up when a newer request takes over."""
        best = session.best
        if best is None:
            return "no iteration was measured, so there is no best action to return to"
        where = f"the best action (iteration {best.index}, error {best.error:.4f})"

        def check() -> None:
            if self.slot.current is not session or self._stopping.is_set() or not self._alive():
                raise MeasurementAborted

        try:
            confirmation = self._hold(best.action, check, settle)
        except MeasurementAborted:
            return f"a newer request took over before {where} was back on the arm"
        except MeasurementFailed as exc:
            return f"could not return the arm to {where}: {exc}"
        return f"the arm is left on {where}, {confirmation}"
