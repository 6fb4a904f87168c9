"""learner_node's request, policy-file and path logic, in this process (issue 10).

The node is constructed with its parameters on rclpy's command line and its service callbacks
are called directly: no graph and no DDS traffic (its sessions find no cpg_node and fail after
``iteration_timeout_s``, unless a test gives it a plant). The graph-level checks are in
test_learner_node_faults.py.
"""

from __future__ import annotations

import io
import math
import os
import threading
import time
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from softarm_learner import policy_store
from softarm_learner.cacla import CACLA
from softarm_learner.policy import Policy
from softarm_learner.rbf import RBFEncoder
from softarm_learner.spaces import SIMULATION_ACTIONS, StateSpace

try:
    import rclpy
    from rcl_interfaces.msg import ParameterType
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger

    from softarm_interfaces.srv import SetTarget
    from softarm_learner.learner_node import LearnerNode
except ImportError as exc:  # not a skip: these tests must run wherever the workspace is built
    pytest.fail(
        f"{exc}: build and source the workspace (bash scripts/setup_env.sh, then "
        "source .venv/bin/activate && source ros_ws/install/setup.bash)",
        pytrace=False,
    )

SPACE = StateSpace((0.01, 0.01, 0.0, 2.0, -math.pi), (0.04, 0.04, 0.01, 1.0, 2 * math.pi))
TARGET = np.array([0.03, 0.03, 0.005, 2.5, 0.3])


def make_policy() -> Policy:
    agent = CACLA(RBFEncoder(SPACE, centers=3, width=0.7))
    agent.actor_weights[:] = np.random.default_rng(2).random(agent.actor_weights.shape)
    agent.critic_weights[:] = -np.random.default_rng(3).random(agent.critic_weights.shape)
    return Policy(agent, SIMULATION_ACTIONS, np.array([0.03, 0.04, 0.01]), {"seed": 7})


NodeFactory = Callable[..., LearnerNode]


@pytest.fixture
def make_node() -> Iterator[NodeFactory]:
    """``make_node(**params)``: a LearnerNode with these parameters (one per test)."""
    nodes: list[LearnerNode] = []

    def make(**params: object) -> LearnerNode:
        if rclpy.ok():
            pytest.fail("rclpy is already initialised: a previous test did not shut it down")
        args = ["--ros-args", "-p", "iteration_timeout_s:=0.5", "-p", "seed:=1"]
        for k, v in params.items():
            args += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
        rclpy.init(args=args)
        nodes.append(LearnerNode())
        return nodes[-1]

    yield make
    for node in nodes:
        node.close()
        node.destroy_node()
    rclpy.try_shutdown()


def target_request(
    mode: str = "", *, wait: bool = False, max_iterations: int = 0, target: np.ndarray = TARGET
) -> SetTarget.Request:
    ax, ay, az, pyx, pzx = (float(v) for v in target)
    return SetTarget.Request(
        amplitude_x=ax,
        amplitude_y=ay,
        amplitude_z=az,
        phase_yx=pyx,
        phase_zx=pzx,
        mode=mode,
        max_iterations=max_iterations,
        tolerance=0.0,
        wait=wait,
    )


def call(node: LearnerNode, req: SetTarget.Request) -> SetTarget.Response:
    return node._on_set_target(req, SetTarget.Response())


def set_string(node: LearnerNode, name: str, value: str):
    return node.set_parameters([Parameter(name, Parameter.Type.STRING, value)])[0]


# --- item 9: the newest of simultaneous requests wins -----------------------------------------
class _SlowFirstId:
    """Request ids whose first one takes a while to hand out: the race of two simultaneous
    requests, made deterministic."""

    def __init__(self) -> None:
        self.n = 0

    def __next__(self) -> int:
        self.n += 1
        n = self.n
        if n == 1:
            time.sleep(0.3)
        return n


def test_the_newest_of_simultaneous_requests_wins(make_node: NodeFactory, tmp_path: Path) -> None:
    path = make_policy().save(tmp_path / "policy.npz")
    node = make_node(policy_file=path)
    node._ids = _SlowFirstId()
    responses: dict[str, SetTarget.Response] = {}

    def send(name: str) -> None:
        responses[name] = call(node, target_request("learn", max_iterations=1000))

    first = threading.Thread(target=send, args=("first",))
    first.start()
    time.sleep(0.05)  # the first request is being numbered when the second arrives
    second = threading.Thread(target=send, args=("second",))
    second.start()
    first.join(10.0)
    second.join(10.0)
    ids = {name: int(r.message.split("request #", 1)[1].split(";")[0].split()[0]) for name, r in responses.items()}
    current = node._slot.current
    assert current is not None and current.request_id == max(ids.values()), (ids, current.request_id)
    # The session that runs is the one numbered last, and it pre-empted the other.
    newest = max(responses.values(), key=lambda r: int(r.message.split("#", 1)[1].split(";")[0]))
    assert f"pre-empted request #{min(ids.values())}" in newest.message, newest.message


# --- item 6: a capped budget says so ----------------------------------------------------------
def test_a_budget_above_the_cap_is_capped_in_the_response(make_node: NodeFactory, tmp_path: Path) -> None:
    node = make_node(policy_file=make_policy().save(tmp_path / "policy.npz"))
    resp = call(node, target_request("learn", max_iterations=2**32 - 1))
    assert resp.success and "max_iterations 4294967295 capped to the node's limit 1000000" in resp.message, resp.message
    assert node._slot.current.request.max_iterations == 1_000_000


def test_a_long_mode_is_refused_with_a_short_message(make_node: NodeFactory, tmp_path: Path) -> None:
    node = make_node(policy_file=make_policy().save(tmp_path / "policy.npz"))
    resp = call(node, target_request("x" * 100_000))
    assert not resp.success and resp.message.startswith("refused") and len(resp.message) < 200, resp.message[:300]


# --- item 2: a corrupt policy leaves the node up, without a policy ----------------------------
def test_started_on_a_corrupt_policy_it_runs_without_one(make_node: NodeFactory, tmp_path: Path) -> None:
    path = make_policy().save(tmp_path / "policy.npz")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # truncated zip
    node = make_node(policy_file=path)
    assert node._policy is None
    resp = call(node, target_request())
    assert not resp.success and "no policy loaded" in resp.message
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0xFF
    path.write_bytes(bytes(flipped))
    reload = node._on_reload(Trigger.Request(), Trigger.Response())
    assert not reload.success and str(path) in reload.message, reload.message
    path.write_bytes(data)
    assert node._on_reload(Trigger.Request(), Trigger.Response()).success


# --- item 3: an update with non-finite weights fails the session and is undone ----------------
def test_an_update_that_makes_weights_non_finite_fails_and_is_undone(
    make_node: NodeFactory, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = make_policy().save(tmp_path / "policy.npz")
    node = make_node(policy_file=path)
    agent = node._policy.agent
    before = agent.actor_weights.copy(), agent.critic_weights.copy()
    # A plant that measures the target itself, and an update that overflows: whichever CACLA
    # method the learn episode updates through (step: the fused trial update; update: CACLA's rule).
    monkeypatch.setattr(node, "_measure", lambda action, session: TARGET + np.array([0.005, 0, 0, 0, 0]))

    def overflowing(real):
        def overflow(*args, **kwargs):
            out = real(*args, **kwargs)
            agent.critic_weights[0] = math.inf
            return out

        return overflow

    for name in ("step", "update"):
        monkeypatch.setattr(agent, name, overflowing(getattr(agent, name)))
    resp = call(node, target_request("learn", wait=True, max_iterations=3))
    assert not resp.success and "non-finite" in resp.message, resp.message
    np.testing.assert_array_equal(agent.actor_weights, before[0])
    np.testing.assert_array_equal(agent.critic_weights, before[1])
    assert not node._dirty


# --- item 7: orphaned temporaries are removed at start-up -------------------------------------
def test_orphaned_temporaries_are_removed_at_start_up(
    make_node: NodeFactory, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    path = make_policy().save(tmp_path / "policy.npz")
    orphans = [tmp_path / ".policy.npz.a1b2c3d4.tmp", tmp_path / ".saved.npz.zz_9y8x7.tmp"]
    other = tmp_path / ".notes.txt.a1b2c3d4.tmp"
    for p in [*orphans, other]:
        p.write_bytes(b"half a policy")
    make_node(policy_file=path, save_file=tmp_path / "saved.npz")
    assert not any(p.exists() for p in orphans) and other.exists()
    err = capfd.readouterr().err
    assert all(str(p) in err for p in orphans), err


# --- item 8: policy reads and writes stay in policy_dir ----------------------------------------
@pytest.fixture
def dirs(tmp_path: Path) -> tuple[Path, Path]:
    inside, outside = tmp_path / "policies", tmp_path / "elsewhere"
    inside.mkdir()
    outside.mkdir()
    make_policy().save(inside / "policy.npz")
    make_policy().save(outside / "policy.npz")
    return inside, outside


def test_paths_outside_policy_dir_are_refused(make_node: NodeFactory, dirs: tuple[Path, Path]) -> None:
    inside, outside = dirs
    node = make_node(policy_file=inside / "policy.npz")
    assert node.get_parameter("policy_dir").value == ""
    for name in ("save_file", "policy_file"):
        for bad in (outside / "x.npz", inside / ".." / "elsewhere" / "x.npz", Path("/etc/softarm.npz")):
            result = set_string(node, name, str(bad))
            assert not result.successful and "outside policy_dir" in result.reason, (name, bad, result.reason)
    assert node.get_parameter("save_file").value == ""
    ok = set_string(node, "save_file", str(inside / "saved.npz"))
    assert ok.successful, ok.reason
    resp = node._on_save(Trigger.Request(), Trigger.Response())
    assert resp.success and (inside / "saved.npz").is_file(), resp.message


def test_a_symlink_out_of_policy_dir_is_refused(make_node: NodeFactory, dirs: tuple[Path, Path]) -> None:
    inside, outside = dirs
    (inside / "link.npz").symlink_to(outside / "policy.npz")
    (inside / "sub").symlink_to(outside, target_is_directory=True)
    node = make_node(policy_file=inside / "policy.npz")
    for bad in (inside / "link.npz", inside / "sub" / "x.npz"):
        result = set_string(node, "save_file", str(bad))
        assert not result.successful and "outside policy_dir" in result.reason, (bad, result.reason)
    before = (outside / "policy.npz").read_bytes()
    # Made a symlink after the check: the save still refuses to follow it out.
    assert set_string(node, "save_file", str(inside / "later.npz")).successful
    (inside / "later.npz").symlink_to(outside / "policy.npz")
    resp = node._on_save(Trigger.Request(), Trigger.Response())
    assert not resp.success and "outside policy_dir" in resp.message, resp.message
    assert (outside / "policy.npz").read_bytes() == before


def test_saving_creates_no_directories(make_node: NodeFactory, dirs: tuple[Path, Path]) -> None:
    inside, _ = dirs
    node = make_node(policy_file=inside / "policy.npz")
    assert set_string(node, "save_file", str(inside / "new" / "deeper" / "saved.npz")).successful
    resp = node._on_save(Trigger.Request(), Trigger.Response())
    assert not resp.success and "does not exist" in resp.message, resp.message
    assert not (inside / "new").exists()


def test_an_explicit_policy_dir_confines_the_start_up_paths(make_node: NodeFactory, dirs: tuple[Path, Path]) -> None:
    inside, outside = dirs
    node = make_node(policy_dir=inside, policy_file=outside / "policy.npz")
    assert node._policy is None  # refused, not loaded; the node runs
    reload = node._on_reload(Trigger.Request(), Trigger.Response())
    assert not reload.success and "outside policy_dir" in reload.message, reload.message
    assert set_string(node, "policy_file", str(inside / "policy.npz")).successful
    assert node._on_reload(Trigger.Request(), Trigger.Response()).success
    result = node.set_parameters([Parameter("policy_dir", Parameter.Type.STRING, str(outside))])[0]
    assert not result.successful  # read-only: a peer cannot widen it
    desc = node.describe_parameter("policy_dir")
    assert desc.read_only and desc.type == ParameterType.PARAMETER_STRING


# --- issue 14 items 2-4 and 8: hostile policy files, and files the node must not replace -------
WAIT_S = 30.0


def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def write_zip_bomb(path: Path, good: Path, inflated: int = 64 << 20) -> Path:
    """``good`` with an actor of zeros that inflates to ``inflated`` bytes, over the cap (the
    unit tests, test_policy_files.py, refuse a GiB one; this one is quicker to write)."""
    with np.load(good) as z:
        header, critic, cols = z["header"], z["critic"], z["actor"].shape[1]
    block_rows = 4096
    rows = inflated // (8 * cols * block_rows) * block_rows
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        zf.writestr("header.npy", _npy(header))
        zf.writestr("critic.npy", _npy(critic))
        with zf.open("actor.npy", "w", force_zip64=True) as fh:
            np.lib.format.write_array_header_1_0(fh, {"descr": "<f8", "fortran_order": False, "shape": (rows, cols)})
            block = bytes(8 * cols * block_rows)
            for _ in range(rows // block_rows):
                fh.write(block)
    return path


def test_a_reload_of_a_zip_bomb_is_refused_while_a_request_is_answered(
    make_node: NodeFactory, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    good = make_policy().save(tmp_path / "policy.npz")
    bomb = write_zip_bomb(tmp_path / "bomb.npz", good)
    node = make_node(policy_file=good)
    before = node._policy
    assert set_string(node, "policy_file", str(bomb)).successful
    # The reload held inside its read of the file: a request must be answered meanwhile.
    reading, release = threading.Event(), threading.Event()
    real_load = policy_store.Policy.load

    def held(path: Path) -> Policy:
        reading.set()
        release.wait(3 * WAIT_S)  # longer than the request is given: it cannot be answered by this ending
        return real_load(path)

    monkeypatch.setattr(policy_store.Policy, "load", staticmethod(held))
    reloads: list[Trigger.Response] = []
    reload = threading.Thread(
        target=lambda: reloads.append(node._on_reload(Trigger.Request(), Trigger.Response())), daemon=True
    )
    reload.start()
    try:
        assert reading.wait(WAIT_S)
        answered: list[SetTarget.Response] = []
        request = threading.Thread(target=lambda: answered.append(call(node, target_request())), daemon=True)
        request.start()
        request.join(WAIT_S)
        assert answered and answered[0].success, "a request waited for a reload's read of its file"
    finally:
        release.set()
        reload.join(WAIT_S)
    assert reloads and not reloads[0].success and "actor inflates to" in reloads[0].message, reloads
    assert node._policy is before  # the refused file changed nothing
    monkeypatch.undo()  # and unheld, the bomb is refused from its zip directory the same way
    resp = node._on_reload(Trigger.Request(), Trigger.Response())
    assert not resp.success and "actor inflates to" in resp.message and node._policy is before, resp.message


def test_save_file_names_only_policy_files(make_node: NodeFactory, dirs: tuple[Path, Path]) -> None:
    inside, _ = dirs
    node = make_node(policy_file=inside / "policy.npz")
    workspace, fifo, notes = inside / "workspace.npz", inside / "fifo.npz", inside / "notes.txt"
    np.savez(workspace, actions=np.zeros((3, 5)), features=np.zeros((3, 5)))
    os.mkfifo(fifo)
    notes.write_text("mine")
    stats = {p: os.lstat(p) for p in (workspace, fifo, notes)}
    for bad, reason in (
        (workspace, "not a readable policy file: it has no array 'header'"),
        (fifo, "is a FIFO"),
        (notes, "does not end in .npz"),
    ):
        result = set_string(node, "save_file", str(bad))
        assert not result.successful and reason in result.reason, (bad, result.reason)
        assert node.get_parameter("save_file").value == ""
    # policy_file may name it (reading is harmless and refused), but saving there is refused too.
    assert set_string(node, "policy_file", str(workspace)).successful
    reload = node._on_reload(Trigger.Request(), Trigger.Response())
    assert not reload.success and node._policy is not None, reload.message
    resp = node._on_save(Trigger.Request(), Trigger.Response())
    assert not resp.success and "no array 'header'" in resp.message, resp.message
    assert {p: os.lstat(p) for p in stats} == stats
    assert set_string(node, "save_file", str(inside / "policy.npz")).successful  # its own policy file
    assert node._on_save(Trigger.Request(), Trigger.Response()).success
