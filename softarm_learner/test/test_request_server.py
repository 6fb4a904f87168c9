"""learner_node's requests without ROS: the slot, pre-emption, cancel, holding the best action,
the workers, the undo of a non-finite update; the policy store and the enums' strings.

The plant is a fake rig: each trial answers at once or blocks until released, and gives up
through the server's check as the graph plant does.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from softarm_core.layout import ArmLayout
from softarm_learner.cacla import CACLA, Exploration
from softarm_learner.learner import LearnSettings, Refine
from softarm_learner.policy import Policy
from softarm_learner.policy_store import PolicyStore, confinement_roots
from softarm_learner.rbf import RBFEncoder
from softarm_learner.request import Mode, Refusal, RequestDefaults, validate_request
from softarm_learner.request_server import RequestServer, Run
from softarm_learner.spaces import SIMULATION_ACTIONS, StateSpace
from softarm_learner.target_session import SessionState, TargetSession

pytestmark = pytest.mark.unit

SPACE = StateSpace((0.01, 0.01, 0.0, 2.0, -math.pi), (0.04, 0.04, 0.01, 1.0, 2 * math.pi))
TARGET = np.array([0.03, 0.03, 0.005, 2.5, 0.3])
NEAR = TARGET + np.array([0.002, 0, 0, 0, 0])  # error ~0.05: above a tight tolerance
FAR = TARGET + np.array([0.01, -0.01, 0, 0.3, 0])
WAIT_S = 10.0  # generous: a worker answers within ~POLL_S of what it waits for


def make_policy() -> Policy:
    agent = CACLA(RBFEncoder(SPACE, centers=3, width=0.7))
    agent.actor_weights[:] = np.random.default_rng(2).random(agent.actor_weights.shape)
    agent.critic_weights[:] = -np.random.default_rng(3).random(agent.critic_weights.shape)
    return Policy(agent, SIMULATION_ACTIONS, np.array([0.03, 0.04, 0.01]), {"seed": 7})


def request(mode: str = "", max_iterations: int = 0, tolerance: float = 0.0, target=TARGET) -> SimpleNamespace:
    ax, ay, az, pyx, pzx = (float(v) for v in target)
    return SimpleNamespace(
        amplitude_x=ax,
        amplitude_y=ay,
        amplitude_z=az,
        phase_yx=pyx,
        phase_zx=pzx,
        mode=mode,
        max_iterations=max_iterations,
        tolerance=tolerance,
        wait=True,
    )


class Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def info(self, msg: str) -> None:
        self.lines.append(("info", msg))

    def warning(self, msg: str) -> None:
        self.lines.append(("warning", msg))

    def error(self, msg: str) -> None:
        self.lines.append(("error", msg))

    def text(self) -> str:
        return "\n".join(m for _, m in self.lines)


class Rig:
    """Trials answer ``achieved(n)`` (n = 1, 2, ... per session); trial ``block_from`` on waits for
    ``release`` or gives up through the server's check."""

    def __init__(self, achieved: Callable[[int], np.ndarray] = lambda n: NEAR, block_from: int = 10**9) -> None:
        self.achieved, self.block_from = achieved, block_from
        self.release = threading.Event()
        self.server: RequestServer | None = None
        self.trials: list[tuple[int, np.ndarray]] = []
        self.holds: list[tuple[np.ndarray, bool]] = []
        self._lock = threading.Lock()
        self.active = self.max_active = 0

    def measure(self, action: np.ndarray, session: TargetSession) -> np.ndarray:
        assert self.server is not None
        with self._lock:
            self.trials.append((session.request_id, action.copy()))
            n = sum(1 for rid, _ in self.trials if rid == session.request_id)
            self.active += 1
            self.max_active = max(self.max_active, self.active)
        try:
            if n >= self.block_from:
                while not self.release.wait(0.01):
                    self.server.check(session)
            return self.achieved(n)
        finally:
            with self._lock:
                self.active -= 1

    def hold(self, action: np.ndarray, check: Callable[[], None], settle: bool) -> str:
        check()
        self.holds.append((action.copy(), settle))
        return "confirmed by the rig"

    def in_flight(self, n: int) -> Callable[[], bool]:
        return lambda: len(self.trials) >= n and self.active > 0


def wait_for(condition: Callable[[], object], what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert time.monotonic() < deadline, what
        time.sleep(0.01)


def finished(run: Run) -> Run:
    assert run.session.done.wait(WAIT_S), f"request #{run.session.request_id} never let go"
    return run


@pytest.fixture
def store(tmp_path: Path) -> PolicyStore:
    path = make_policy().save(tmp_path / "policy.npz")
    store = PolicyStore([tmp_path], ArmLayout.uniform(1), Log())
    assert store.load(path)[0]
    return store


Factory = Callable[..., tuple[RequestServer, Rig, Log]]


@pytest.fixture
def make_server(store: PolicyStore) -> Iterator[Factory]:
    servers: list[RequestServer] = []

    def make(rig: Rig | None = None, refine: str = "cacla") -> tuple[RequestServer, Rig, Log]:
        rig = rig or Rig()
        log, progress = Log(), []
        settings = LearnSettings(rate=0.2, exploration=Exploration(0.1, 0.2, 22.0), refine=refine)
        server = RequestServer(
            store,
            log,
            np.random.default_rng(1),
            measure=rig.measure,
            hold=rig.hold,
            configure=lambda: (RequestDefaults(max_iterations=5, tolerance=0.05), settings),
            progress=lambda s: progress.append((s.request_id, s.state)),
        )
        server.progress_seen = progress  # type: ignore[attr-defined]
        rig.server = server
        servers.append(server)
        return server, rig, log

    yield make
    for server in servers:
        server.close()


def test_a_reproduce_request_is_one_trial_of_the_policy_mean(make_server: Factory, store: PolicyStore) -> None:
    server, rig, log = make_server()
    run = finished(server.start(request(), "test"))
    assert run.session.state == SessionState.REPRODUCED and run.session.outcome().success
    np.testing.assert_allclose(rig.trials[0][1], store.policy.predict(TARGET))
    assert server.progress_seen[-1] == (1, SessionState.REPRODUCED)
    assert "request #1 done: reproduced" in log.text() and not store.dirty


def test_a_new_request_preempts_the_running_one_and_they_never_overlap(make_server: Factory) -> None:
    server, rig, log = make_server(Rig(block_from=1))
    first = server.start(request("learn", max_iterations=1000), "test")
    wait_for(rig.in_flight(1), "the first request's trial")
    second = server.start(request(), "test")  # returns once the first has let go
    assert first.session.done.is_set() and first.session.state == SessionState.PREEMPTED
    assert "pre-empted by request #2" in first.session.outcome().message
    assert first.session.updates == 0  # its trial in flight was dropped, never learned from
    assert second.note == "; pre-empted request #1"
    rig.release.set()
    finished(second)
    assert second.session.state == SessionState.REPRODUCED and rig.max_active == 1
    assert "request #2 pre-empts request #1" in log.text()


def test_a_refused_request_leaves_the_running_one_alone(make_server: Factory) -> None:
    server, rig, log = make_server(Rig(block_from=1))
    first = server.start(request("learn", max_iterations=1000), "test")
    wait_for(rig.in_flight(1), "the first request's trial")
    bad = request()
    bad.amplitude_x = math.nan
    with pytest.raises(Refusal, match="finite"):
        server.start(bad, "test")
    assert not first.session.preempt_requested and server.slot.current is first.session
    assert ("warning", "request #2 (test) refused: target must be finite numbers, got amplitude_x=nan") in log.lines


def test_the_newest_of_simultaneous_requests_wins(make_server: Factory) -> None:
    server, rig, _ = make_server(Rig(block_from=1))

    def slow_first_ids() -> Iterator[int]:
        time.sleep(0.3)  # the first request is still being numbered when the second arrives
        yield 1
        yield from range(2, 100)

    server.ids = slow_first_ids()
    runs: dict[str, Run] = {}

    def send(name: str) -> None:
        runs[name] = server.start(request("learn", max_iterations=1000), name)

    first = threading.Thread(target=send, args=("first",))
    first.start()
    time.sleep(0.05)
    second = threading.Thread(target=send, args=("second",))
    second.start()
    first.join(WAIT_S)
    second.join(WAIT_S)
    newest = max(runs.values(), key=lambda r: r.session.request_id)
    assert server.slot.current is newest.session and newest.session.request_id == 2
    assert newest.note == "; pre-empted request #1"


def test_a_cancel_stops_at_the_boundary_and_holds_the_best_action(make_server: Factory) -> None:
    server, rig, log = make_server(Rig(lambda n: NEAR if n == 1 else FAR, block_from=3))
    run = server.start(request("learn", max_iterations=1000, tolerance=1e-9), "test")
    wait_for(rig.in_flight(3), "the third trial")
    server.cancel(run)
    finished(run)
    assert run.canceled and run.session.iterations == 2
    best = run.session.best
    assert best is not None and best.index == 1
    assert run.held == f"the arm is left on the best action (iteration 1, error {best.error:.4f}), confirmed by the rig"
    held, settle = rig.holds[-1]
    np.testing.assert_array_equal(held, best.action)
    assert not settle
    assert f"request #1 canceled: {run.held}" in log.text()


def test_a_learn_request_that_ends_worse_than_its_best_returns_to_it(make_server: Factory) -> None:
    server, rig, _ = make_server(Rig(lambda n: NEAR if n == 1 else FAR))
    run = finished(server.start(request("learn", max_iterations=3, tolerance=1e-9), "test"))
    assert run.session.state == SessionState.BUDGET_SPENT and run.session.best.index == 1
    assert "; the arm is left on the best action (iteration 1," in run.note
    np.testing.assert_array_equal(rig.holds[-1][0], run.session.best.action)
    assert rig.holds[-1][1]  # and waits the dead time, so the answer comes with the arm steady on it


def test_a_learn_request_marks_the_policy_learned(make_server: Factory, store: PolicyStore) -> None:
    server, _, log = make_server(refine="broyden")
    run = finished(server.start(request("learn", max_iterations=2, tolerance=1e-9), "test"))
    assert run.session.updates == 2 and store.dirty
    assert "request #1 learn iteration 2/2: error" in log.text()


@pytest.mark.parametrize("refine", ["cacla", "broyden"])
def test_an_update_that_makes_weights_non_finite_fails_and_is_undone(
    make_server: Factory, store: PolicyStore, monkeypatch: pytest.MonkeyPatch, refine: str
) -> None:
    agent = store.policy.agent
    before = agent.actor_weights.copy(), agent.critic_weights.copy()
    for name in ("step", "update"):  # whichever CACLA method the episode updates through
        real = getattr(agent, name)

        def overflow(*args, real=real, **kwargs):
            out = real(*args, **kwargs)
            agent.critic_weights[0] = math.inf
            return out

        monkeypatch.setattr(agent, name, overflow)
    server, _, log = make_server(refine=refine)
    run = finished(server.start(request("learn", max_iterations=3), "test"))
    assert run.session.state == SessionState.FAILED and "non-finite" in run.session.outcome().message
    np.testing.assert_array_equal(agent.actor_weights, before[0])
    np.testing.assert_array_equal(agent.critic_weights, before[1])
    assert not store.dirty and ("error", "request #1: update gave non-finite weights") in [
        (level, m.split(" (")[0]) for level, m in log.lines
    ]


def test_close_stops_the_running_request(make_server: Factory) -> None:
    server, rig, _ = make_server(Rig(block_from=1))
    run = server.start(request("learn", max_iterations=1000), "test")
    wait_for(rig.in_flight(1), "the trial")
    server.close()
    assert run.session.done.is_set() and run.session.state == SessionState.PREEMPTED
    assert "node shutdown" in run.session.outcome().message


def test_reload_waits_for_no_running_request(make_server: Factory) -> None:
    server, rig, _ = make_server(Rig(block_from=1))
    run = server.start(request("learn", max_iterations=1000), "test")
    wait_for(rig.in_flight(1), "the trial")
    ok, msg = server.when_idle(lambda: (True, "reloaded"), "reloading the policy")
    assert not ok and msg.startswith("request #1 is running") and msg.endswith("before reloading the policy")
    server.cancel(run)
    finished(run)
    assert server.when_idle(lambda: (True, "reloaded"), "reloading the policy") == (True, "reloaded")


def test_wait_done_polls_until_the_worker_lets_go(make_server: Factory) -> None:
    server, rig, _ = make_server(Rig(block_from=1))
    run = server.start(request(), "test")
    polls = []
    server.wait_done(run, lambda: polls.append(1) or (len(polls) > 3 and rig.release.set()))
    assert run.session.done.is_set() and len(polls) > 3 and run.session.state == SessionState.REPRODUCED


def test_a_failing_plant_fails_the_request_not_the_server(make_server: Factory) -> None:
    calls = []

    def achieved(n: int) -> np.ndarray:
        calls.append(n)
        if len(calls) == 1:
            raise RuntimeError("the rig broke")
        return NEAR

    server, _, log = make_server(Rig(achieved))
    run = finished(server.start(request(), "test"))
    assert run.session.state == SessionState.FAILED and "internal error" in run.session.outcome().message
    assert ("error", "request #1 done: " + run.session.outcome().message) in log.lines
    assert finished(server.start(request(), "test")).session.state == SessionState.REPRODUCED


# --- the policy store ----------------------------------------------------------------------------
def test_the_store_confines_paths_and_keeps_its_policy_on_a_bad_file(tmp_path: Path) -> None:
    inside, outside = tmp_path / "in", tmp_path / "out"
    inside.mkdir()
    outside.mkdir()
    good = make_policy().save(inside / "policy.npz")
    make_policy().save(outside / "policy.npz")
    roots = confinement_roots("", [good, None])
    assert roots == [inside.resolve()]
    store = PolicyStore(roots, ArmLayout.uniform(1), Log())
    assert "outside policy_dir" in store.path_problem(str(outside / "policy.npz"))
    assert "outside policy_dir" in store.path_problem(str(inside / ".." / "out" / "x.npz"))
    assert store.path_problem("") == "" and store.path_problem(str(inside / "other.npz")) == ""
    assert store.load(good)[0] and store.path == good
    (inside / "bad.npz").write_bytes(b"not a policy")
    ok, msg = store.load(inside / "bad.npz")
    assert not ok and "keeping the previous policy" in msg and store.path == good
    ok, msg = store.load(outside / "policy.npz")
    assert not ok and "outside policy_dir" in msg
    ok, msg = store.save(inside / "sub" / "saved.npz", "test")
    assert not ok and "does not exist" in msg and not (inside / "sub").exists()
    store.learned()
    ok, msg = store.save(inside / "saved.npz", "test")
    assert ok and msg == f"saved policy to {inside / 'saved.npz'} (test)" and not store.dirty
    assert "RBF features" in store.log.text()  # type: ignore[attr-defined]


def test_the_store_refuses_a_policy_for_another_arm(tmp_path: Path) -> None:
    path = make_policy().save(tmp_path / "policy.npz")
    store = PolicyStore([tmp_path], ArmLayout.uniform(2), Log())
    ok, msg = store.load(path)
    assert not ok and "parameter modules = 2" in msg and store.policy is None


def test_orphaned_temporaries_are_removed(tmp_path: Path) -> None:
    path = make_policy().save(tmp_path / "policy.npz")
    orphan, other = tmp_path / ".policy.npz.a1b2c3d4.tmp", tmp_path / ".notes.txt.a1b2c3d4.tmp"
    orphan.write_bytes(b"half a policy")
    other.write_bytes(b"someone else's")
    log = Log()
    PolicyStore([tmp_path], ArmLayout.uniform(1), log).remove_orphans([path, None, Path("/elsewhere/p.npz")])
    assert not orphan.exists() and other.exists() and str(orphan) in log.text()


# --- the learner's snapshot, as the server undoes an update with it ------------------------------
def test_snapshot_and_restore_undo_learning() -> None:
    policy = make_policy()
    saved = policy.snapshot()
    before = policy.agent.actor_weights.copy()
    policy.agent.actor_weights += 1.0
    policy.agent.critic_weights[0] = math.nan
    assert not policy.weights_finite()
    policy.restore(saved)
    assert policy.weights_finite()
    np.testing.assert_array_equal(policy.agent.actor_weights, before)


# --- the enums keep the interface's strings ------------------------------------------------------
def test_enums_are_the_strings_of_the_interface() -> None:
    assert [m.value for m in Mode] == ["reproduce", "learn"]
    assert [r.value for r in Refine] == ["cacla", "broyden"]
    assert f"{SessionState.BUDGET_SPENT}" == "budget exhausted" and SessionState.PREEMPTED == "pre-empted"
    assert LearnSettings(refine="broyden").refine is Refine.BROYDEN
    with pytest.raises(ValueError, match="refine must be one of cacla, broyden"):
        LearnSettings(refine="newton")
    policy = make_policy()
    assert validate_request(request(" LEARN "), policy, RequestDefaults()).mode is Mode.LEARN
    assert validate_request(request(""), policy, RequestDefaults()).mode is Mode.REPRODUCE


def test_the_request_server_needs_no_ros() -> None:
    code = (
        "import sys\n"
        "import softarm_learner.request_server, softarm_learner.policy_store, softarm_learner.graph_plant\n"
        "import softarm_learner.motion_check\n"
        "assert not [m for m in sys.modules if m.startswith(('rclpy', 'rcl_interfaces'))], 'ROS imported'\n"
    )
    src = Path(__file__).resolve().parents[1]  # the softarm_learner package directory
    paths = [str(src)] + [str(src.parent / d) for d in ("softarm_core", "softarm_cpg")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(paths))
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)
    assert run.returncode == 0, run.stderr
