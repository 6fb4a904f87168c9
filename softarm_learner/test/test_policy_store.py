"""PolicyStore: it writes only policy files, and it reads a file before taking any lock."""

from __future__ import annotations

import json
import math
import os
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from softarm_core.layout import ArmLayout
from softarm_learner import policy_store as store_module
from softarm_learner.cacla import CACLA
from softarm_learner.local_linear import LocalLinearInverse
from softarm_learner.policy import Policy
from softarm_learner.policy_store import PolicyStore
from softarm_learner.rbf import RBFEncoder
from softarm_learner.spaces import SIMULATION_ACTIONS, StateSpace

pytestmark = pytest.mark.unit

SPACE = StateSpace((0.01, 0.01, 0.0, 2.0, -math.pi), (0.04, 0.04, 0.01, 1.0, 2 * math.pi))
WAIT_S = 30.0


class Log:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def info(self, msg: str) -> None:
        self.lines.append(msg)

    warning = error = info


def make_policy() -> Policy:
    agent = CACLA(RBFEncoder(SPACE, centers=3, width=0.7))
    agent.actor_weights[:] = np.random.default_rng(2).random(agent.actor_weights.shape)
    agent.critic_weights[:] = -np.random.default_rng(3).random(agent.critic_weights.shape)
    return Policy(agent, SIMULATION_ACTIONS, np.array([0.03, 0.04, 0.01]), {"seed": 7})


@pytest.fixture
def store(tmp_path: Path) -> PolicyStore:
    store = PolicyStore([tmp_path], ArmLayout.uniform(1), Log())
    assert store.load(make_policy().save(tmp_path / "policy.npz"))[0]
    return store


def fingerprint(path: Path) -> tuple[int, int, int, int]:
    """What tells a changed file (never opened: a FIFO would block)."""
    st = os.lstat(path)
    return st.st_ino, st.st_mode, st.st_size, st.st_mtime_ns


# --- what a save may replace ---------------------------------------------------------------------
def _workspace(p: Path) -> None:
    np.savez(p, actions=np.zeros((10, 5)), features=np.zeros((10, 5)))  # softarm-experiment's workspace.npz


def _local_linear(p: Path) -> None:
    rng = np.random.default_rng(0)
    actions = SIMULATION_ACTIONS.sample(40, rng)
    features = np.column_stack([rng.uniform(0.01, 0.05, (40, 3)), rng.uniform(-1, 1, (40, 2))])
    LocalLinearInverse(actions, features, SIMULATION_ACTIONS, np.array([0.03, 0.04, 0.01]), SPACE).save(p)


def _sparse(p: Path) -> None:
    with open(p, "wb") as fh:
        fh.truncate(8 << 30)  # 8 GiB that take no disk


def _symlink_to_workspace(p: Path) -> None:
    _workspace(p.parent / "workspace.npz")
    p.symlink_to(p.parent / "workspace.npz")


FOREIGN: dict[str, tuple[str, Callable[[Path], object], str]] = {
    "workspace.npz": ("workspace.npz", _workspace, "not a readable policy file: it has no array 'header'"),
    "a local-linear file": ("inverse.npz", _local_linear, "is not a softarm policy (format 'softarm-local-linear')"),
    "a FIFO": ("fifo.npz", os.mkfifo, "is a FIFO"),
    "a directory": ("dir.npz", os.mkdir, "is a directory"),
    "an 8 GiB sparse file": ("sparse.npz", _sparse, "more than the"),
    "an empty file": ("empty.npz", Path.touch, "not a readable policy file"),
    "text": ("notes.npz", lambda p: p.write_text("my notes"), "not a readable policy file"),
    "a symlink to workspace.npz": ("link.npz", _symlink_to_workspace, "no array 'header'"),
    "not an .npz": ("policy.json", lambda p: None, "does not end in .npz"),
}


@pytest.mark.parametrize(("name", "make", "reason"), FOREIGN.values(), ids=FOREIGN.keys())
def test_a_save_never_replaces_another_file(store: PolicyStore, tmp_path: Path, name: str, make, reason: str) -> None:
    path = tmp_path / name
    make(path)
    why = store.path_problem(str(path), writing=True)
    assert reason in why and "learner_node" in why, why
    assert store.path_problem(str(path)) == ""  # reading it is harmless: the load refuses it
    before = fingerprint(path) if os.path.lexists(path) else None
    ok, msg = store.save(path, "test")
    assert not ok and reason in msg, msg
    assert (fingerprint(path) if os.path.lexists(path) else None) == before
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temporary left


def test_a_save_may_replace_a_policy_or_make_a_new_one(store: PolicyStore, tmp_path: Path) -> None:
    for path in (tmp_path / "policy.npz", tmp_path / "new.npz"):
        assert store.path_problem(str(path), writing=True) == ""
        ok, msg = store.save(path, "test")
        assert ok, msg
        Policy.load(path)
    old = tmp_path / "old.npz"  # a version-1 file (before the layout was stored) is a policy too
    make_policy().save(old)
    with np.load(old) as z:
        header = json.loads(str(z["header"]))
        arrays = {k: z[k] for k in ("actor", "critic")}
    header.pop("layout")
    header["version"] = 1
    np.savez(old, header=np.array(json.dumps(header)), **arrays)
    assert store.save(old, "test")[0]


def test_a_file_swapped_in_after_the_check_is_still_not_replaced(store: PolicyStore, tmp_path: Path) -> None:
    path = tmp_path / "later.npz"
    assert store.path_problem(str(path), writing=True) == ""  # does not exist yet: allowed
    os.mkfifo(path)
    before = fingerprint(path)
    ok, msg = store.save(path, "test")
    assert not ok and "is a FIFO" in msg, msg
    assert fingerprint(path) == before


# --- reading outside the lock -----------------------------------------------------------------
def test_a_reload_reads_the_file_before_any_lock(
    store: PolicyStore, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """While a (slow) file is read, the store's lock and the caller's ``when`` are free; the swap
    takes them after."""
    reading, release = threading.Event(), threading.Event()
    real_load = Policy.load

    def slow_load(path: Path) -> Policy:
        reading.set()
        assert release.wait(WAIT_S)
        return real_load(path)

    monkeypatch.setattr(store_module.Policy, "load", staticmethod(slow_load))
    whens: list[str] = []

    def when(swap: Callable[[], tuple[bool, str]]) -> tuple[bool, str]:
        whens.append("called")
        return swap()

    new = make_policy().save(tmp_path / "new.npz")
    result: list[tuple[bool, str]] = []
    reload = threading.Thread(target=lambda: result.append(store.load(new, when)), daemon=True)
    reload.start()
    assert reading.wait(WAIT_S)
    assert store.lock.acquire(timeout=WAIT_S), "the lock is held while the file is read"
    store.lock.release()
    assert whens == [] and store.path != new
    release.set()
    reload.join(WAIT_S)
    assert result and result[0][0] and whens == ["called"] and store.path == new, result


def test_a_refused_reload_keeps_the_policy_and_never_takes_the_swap(store: PolicyStore, tmp_path: Path) -> None:
    old = store.policy
    bad = tmp_path / "bad.npz"
    _workspace(bad)
    ok, msg = store.load(bad, lambda swap: pytest.fail("a refused file reached the swap"))
    assert not ok and "keeping the previous policy" in msg and store.policy is old, msg


def test_log_lines_stay_short_whatever_the_metadata(store: PolicyStore, tmp_path: Path) -> None:
    policy = make_policy()
    policy.metadata = {"note": "x" * 40_000}
    ok, msg = store.load(policy.save(tmp_path / "long.npz"))
    assert ok and len(msg) < 1000 and all(len(line) < 1000 for line in store.log.lines), msg  # type: ignore[attr-defined]
