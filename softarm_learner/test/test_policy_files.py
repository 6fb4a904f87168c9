"""Hostile policy files are refused before they cost memory or time, naming the reason: a zip
bomb, a huge header, an oversized file, a FIFO, a lying .npy header, finite but absurd weights,
integer weights; and the limits leave room for every legitimate policy (policy_limits)."""

from __future__ import annotations

import io
import json
import math
import os
import struct
import threading
import tracemalloc
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from softarm_core.layout import ArmLayout
from softarm_learner import policy_limits as limits
from softarm_learner.cacla import CACLA
from softarm_learner.header_npz import MESSAGE_CHARS
from softarm_learner.policy import Policy, PolicyError
from softarm_learner.rbf import RBFEncoder
from softarm_learner.spaces import SIMULATION_ACTIONS, ActionSpace, StateSpace

pytestmark = pytest.mark.unit

SPACE = StateSpace((0.01, 0.01, 0.0, 2.0, -math.pi), (0.04, 0.04, 0.01, 1.0, 2 * math.pi))
BOMB_BYTES = 1 << 30  # what the zip bomb's actor inflates to
METADATA_CHARS = 64 << 20
# Reading a refused file may cost its directory and headers, never its members' data.
REFUSAL_PEAK_BYTES = 4 << 20


def make_policy(centers: int = 3) -> Policy:
    agent = CACLA(RBFEncoder(SPACE, centers=centers, width=0.7))
    agent.actor_weights[:] = np.random.default_rng(2).random(agent.actor_weights.shape)
    agent.critic_weights[:] = -np.random.default_rng(3).random(agent.critic_weights.shape)
    return Policy(agent, SIMULATION_ACTIONS, np.array([0.03, 0.04, 0.01]), {"seed": 7})


def parts(path: Path) -> tuple[dict, np.ndarray, np.ndarray]:
    with np.load(path) as z:
        return json.loads(str(z["header"])), z["actor"], z["critic"]


# --- hand-made zips: a member of a GiB written in milliseconds ---------------------------------
def npy_header(descr: str, shape: tuple[int, ...]) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def deflate_repeated(prefix: bytes, unit: bytes, repeats: int, suffix: bytes = b"") -> tuple[bytes, int, int]:
    """A raw deflate stream of ``prefix + unit * repeats + suffix``, its CRC-32 and inflated size.
    One compressed copy of ``unit`` (>= 32 KiB, the window) decodes to ``unit`` after any copy
    of it, so the stream is that copy repeated, not a GiB compressed."""
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    head = c.compress(prefix) + c.compress(unit) + c.flush(zlib.Z_SYNC_FLUSH)
    body = c.compress(unit) + c.flush(zlib.Z_SYNC_FLUSH)
    tail = c.compress(suffix) + c.flush()
    crc = zlib.crc32(prefix)
    for _ in range(repeats):
        crc = zlib.crc32(unit, crc)
    return head + body * (repeats - 1) + tail, zlib.crc32(suffix, crc), len(prefix) + len(unit) * repeats + len(suffix)


def deflated(data: bytes) -> tuple[bytes, int, int]:
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    return c.compress(data) + c.flush(), zlib.crc32(data), len(data)


Member = tuple[str, tuple[bytes, int, int], int]  # name, (data, crc, inflated size), zip method


def write_zip(path: Path, members: list[Member]) -> Path:
    """A zip of these members, their data as given (compressed by the caller)."""
    out, central = bytearray(), bytearray()
    for name, (data, crc, size), method in members:
        offset, raw = len(out), name.encode()
        fields = (method, 0, 0x21, crc, len(data), size, len(raw))
        out += struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, *fields, 0) + raw + data
        central += struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, 0, *fields, 0, 0, 0, 0, 0, offset) + raw
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(members), len(members), len(central), len(out), 0)
    path.write_bytes(bytes(out + central + end))
    return path


def stored_array(name: str, arr: np.ndarray) -> Member:
    data = npy_header(arr.dtype.str, arr.shape) + arr.tobytes()
    return f"{name}.npy", (data, zlib.crc32(data), len(data)), 0


def header_member(header: dict) -> Member:
    text = json.dumps(header)
    return "header.npy", deflated(npy_header(f"<U{len(text)}", ()) + text.encode("utf-32-le")), 8


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_policy().save(tmp_path_factory.mktemp("good") / "policy.npz")


@pytest.fixture(scope="module")
def zip_bomb(good: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ~1 MB policy whose actor inflates to 1 GiB (zeros of the actor's column count)."""
    header, actor, critic = parts(good)
    unit = bytes(8 * actor.shape[1] * 32768)  # 32768 rows of zeros
    repeats = -(-BOMB_BYTES // len(unit))
    bomb = deflate_repeated(npy_header("<f8", (repeats * 32768, actor.shape[1])), unit, repeats)
    path = write_zip(
        tmp_path_factory.mktemp("bomb") / "policy.npz",
        [header_member(header), ("actor.npy", bomb, 8), stored_array("critic", critic)],
    )
    assert path.stat().st_size < 2 << 20
    return path


@pytest.fixture(scope="module")
def huge_metadata(good: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A valid policy but for 64 Mi characters of metadata (256 MiB as numpy stores it)."""
    header, actor, critic = parts(good)
    head = json.dumps(header | {"metadata": {"note": ""}})
    prefix, suffix = head[: -len('""}}')] + '"', '"}}'
    n = len(prefix) + METADATA_CHARS + len(suffix)
    unit = ("x" * (1 << 20)).encode("utf-32-le")
    text = deflate_repeated(
        npy_header(f"<U{n}", ()) + prefix.encode("utf-32-le"),
        unit,
        METADATA_CHARS // (1 << 20),
        suffix.encode("utf-32-le"),
    )
    return write_zip(
        tmp_path_factory.mktemp("meta") / "policy.npz",
        [("header.npy", text, 8), stored_array("actor", actor), stored_array("critic", critic)],
    )


def refused(path: Path, *reasons: str) -> str:
    """Policy.load(path)'s refusal, which must name the file and every reason, in one short line,
    having cost at most REFUSAL_PEAK_BYTES."""
    tracemalloc.start()
    try:
        with pytest.raises(PolicyError) as info:
            Policy.load(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    msg = str(info.value)
    assert str(path) in msg and all(r in msg for r in reasons), msg
    assert len(msg) < 2 * MESSAGE_CHARS and "\n" not in msg, msg[:2000]
    assert peak < REFUSAL_PEAK_BYTES, f"refusing {path.name} took {peak} bytes: {msg}"
    return msg


# --- sizes, before anything is inflated --------------------------------------------------------
def test_the_zip_bomb_is_refused_from_its_directory(zip_bomb: Path) -> None:
    with zipfile.ZipFile(zip_bomb) as zf:
        inflated = zf.getinfo("actor.npy").file_size
    assert inflated > BOMB_BYTES
    refused(zip_bomb, f"actor inflates to {inflated} bytes")


def test_the_hostile_members_are_what_they_claim() -> None:
    """The bombs' streams inflate to what their directories say (shown small: inflating the GiB
    itself takes zlib ~20 s, which is the point of refusing it unread)."""
    unit = bytes(range(256)) * 256  # 64 KiB, more than deflate's window
    stream, crc, size = deflate_repeated(b"head", unit, 5, b"tail")
    inflated = zlib.decompress(stream, -15)
    assert inflated == b"head" + unit * 5 + b"tail" and (zlib.crc32(inflated), len(inflated)) == (crc, size)
    assert len(stream) < 2 * len(unit)


def test_a_header_of_64_mib_is_refused_before_it_is_parsed(huge_metadata: Path) -> None:
    refused(huge_metadata, "header inflates to")


def test_an_oversized_file_is_refused_by_its_size(good: Path, tmp_path: Path) -> None:
    """A valid policy behind a sparse prefix (zip readers skip leading data) of the cap's size."""
    path = tmp_path / "policy.npz"
    with open(path, "wb") as fh:
        fh.truncate(limits.MAX_FILE_BYTES)
        fh.seek(limits.MAX_FILE_BYTES)
        fh.write(good.read_bytes())
    refused(path, "bytes, more than the")


def test_a_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    path = tmp_path / "policy.npz"
    os.mkfifo(path)
    result: list[str] = []
    reader = threading.Thread(target=lambda: result.append(refused(path, "a FIFO, not a regular file")), daemon=True)
    reader.start()
    reader.join(30.0)
    assert result, "reading a FIFO blocked"


def test_a_directory_is_refused(tmp_path: Path) -> None:
    (tmp_path / "policy.npz").mkdir()
    refused(tmp_path / "policy.npz", "a directory")


def test_an_npy_header_claiming_more_than_is_stored_is_refused(good: Path, tmp_path: Path) -> None:
    """numpy sizes its allocation from the .npy header: the shape must fit the member's bytes."""
    header, actor, critic = parts(good)
    liar = npy_header("<f8", (10**12, 5)) + actor.tobytes()
    path = write_zip(
        tmp_path / "policy.npz",
        [header_member(header), ("actor.npy", (liar, zlib.crc32(liar), len(liar)), 0), stored_array("critic", critic)],
    )
    refused(path, "actor's shape (1000000000000, 5) needs")


def test_members_compressed_with_bzip2_are_refused(good: Path, tmp_path: Path) -> None:
    import bz2

    header, actor, critic = parts(good)
    raw = npy_header(actor.dtype.str, actor.shape) + actor.tobytes()
    member = ("actor.npy", (bz2.compress(raw), zlib.crc32(raw), len(raw)), 12)
    path = write_zip(tmp_path / "policy.npz", [header_member(header), member, stored_array("critic", critic)])
    refused(path, "zip method 12")


def test_deflated_policies_still_load(good: Path, tmp_path: Path) -> None:
    header, actor, critic = parts(good)
    path = tmp_path / "compressed.npz"
    np.savez_compressed(path, header=np.array(json.dumps(header)), actor=actor, critic=critic)
    np.testing.assert_array_equal(Policy.load(path).agent.actor_weights, actor)


# --- finite but absurd weights --------------------------------------------------------------------
def rewrite(path: Path, header: dict | None = None, **arrays: np.ndarray) -> Path:
    stored_header, actor, critic = parts(path)
    stored = {"actor": actor, "critic": critic} | arrays
    np.savez(path, header=np.array(json.dumps(header or stored_header)), **stored)
    return path


def saved(tmp_path: Path, policy: Policy | None = None) -> Path:
    return (policy or make_policy()).save(tmp_path / "policy.npz")


ABSURD: dict[str, tuple[Callable[[np.ndarray, np.ndarray], dict[str, np.ndarray]], str]] = {
    "weights x 1e300": (lambda a, c: {"actor": a * 1e300, "critic": c * 1e300}, "leave the action box"),
    "actor x 1e300": (lambda a, c: {"actor": a * 1e300}, "leave the action box"),
    "critic x 1e300": (lambda a, c: {"critic": c * 1e300}, "critic's values leave the reward range"),
    "one weight at the float limit": (
        lambda a, c: {"actor": np.where(np.arange(a.size).reshape(a.shape) == 7, 1.7e308, a)},
        "leave the action box",
    ),
    "int8 weights": (lambda a, c: {"actor": (a * 100).astype(np.int8)}, "actor weights must be floating point"),
    "int64 critic": (lambda a, c: {"critic": c.astype(np.int64)}, "critic weights must be floating point"),
    "complex weights": (lambda a, c: {"actor": a.astype(complex)}, "must be floating point"),
    "bool weights": (lambda a, c: {"actor": a > 0.5}, "must be floating point"),
}


@pytest.mark.parametrize(("edit", "reason"), ABSURD.values(), ids=ABSURD.keys())
def test_finite_but_absurd_weights_are_refused(tmp_path: Path, edit, reason: str) -> None:
    path = saved(tmp_path)
    _, actor, critic = parts(path)
    with np.errstate(over="raise", invalid="raise"):  # refusing them must not overflow either
        refused(rewrite(path, **edit(actor, critic)), reason)


def test_weights_overshooting_the_box_as_trained_ones_do_load(tmp_path: Path) -> None:
    """Trained actors extrapolate past the box at grid corners: a few box widths still load, and
    so do float32 weights (a float type is a float type)."""
    policy = make_policy()
    policy.agent.actor_weights[:] = np.linspace(-4.0, 5.0, policy.agent.actor_weights.size).reshape(-1, 5)
    path = saved(tmp_path, policy)
    np.testing.assert_array_equal(Policy.load(path).agent.actor_weights, policy.agent.actor_weights)
    _, actor, _ = parts(path)
    assert Policy.load(rewrite(path, actor=actor.astype(np.float32))).agent.actor_weights.dtype == np.float64


def test_outputs_are_judged_at_every_grid_state(tmp_path: Path) -> None:
    """One absurd weight anywhere shows at its own centre, where the grid evaluates the policy;
    the grid's outputs are the policy's own predictions there."""
    policy = make_policy(centers=4)
    outputs = limits.grid_outputs(policy.agent)
    n = 4
    unit = np.stack([np.linspace(0.0, 1.0, n, endpoint=not p) for p in SPACE.periodic], axis=1)
    index = np.array([[0, 3, 1, 2, 3], [3, 0, 0, 1, 2], [2, 2, 2, 2, 2]])
    states = np.asarray(SPACE.low) + unit[index, np.arange(5)] * np.asarray(SPACE.width)
    agent = policy.agent
    expected = np.column_stack([agent.actor(agent.features(states)), agent.value(agent.features(states))])
    np.testing.assert_allclose(outputs[np.ravel_multi_index(index.T, (n,) * 5)], expected, atol=1e-12)
    for corner in (0, 4**5 - 1, 517):
        policy.agent.actor_weights[:] = 0.5
        policy.agent.actor_weights[corner, 2] = 1e4
        assert "leave the action box" in limits.output_problem(policy.agent), corner


def test_saving_a_policy_the_loader_would_refuse_is_refused(tmp_path: Path) -> None:
    path = saved(tmp_path)
    before = path.read_bytes()
    policy = make_policy()
    policy.agent.actor_weights[:] *= 1e6
    with pytest.raises(PolicyError, match="not saving the policy .* leave the action box"):
        policy.save(path)
    assert path.read_bytes() == before


# --- the header: what it may claim, and how long a refusal may be -------------------------------
def test_long_header_fields_give_a_short_refusal(tmp_path: Path) -> None:
    path = saved(tmp_path)
    header, _, _ = parts(path)
    for edit in (
        {"format": "y" * 50_000},
        {"version": "9" * 50_000},
        {"layout": {"modules": [{"rest_length": "z" * 50_000}]}},
        {"rbf": {"centers": "3" * 50_000, "width": 0.7}},
    ):
        refused(rewrite(path, header | edit))


def test_a_layout_of_more_modules_than_a_policy_may_drive_is_refused(tmp_path: Path) -> None:
    layout = ArmLayout.uniform(limits.MAX_MODULES + 1)
    agent = CACLA(RBFEncoder(SPACE, centers=2), layout.action_size)
    agent.actor_weights[:] = 0.5
    policy = Policy(agent, ActionSpace.for_layout(layout), np.array([0.03, 0.04, 0.01]), {}, layout)
    refused(policy.save(tmp_path / "policy.npz"), f"more than the {limits.MAX_MODULES}")


def test_the_limits_hold_the_largest_legitimate_policy(tmp_path: Path) -> None:
    """The reference grid on the most modules, with metadata of a few hundred characters, loads;
    its weights and header fit the caps with the margin they name."""
    layout = ArmLayout.uniform(limits.MAX_MODULES)
    agent = CACLA(RBFEncoder(SPACE, centers=limits.REFERENCE_CENTERS), layout.action_size)
    metadata = {"seed": 0, "fidelity": "kinematic", "sim_params": "/a/rig/overlay.yaml" * 20}
    policy = Policy(agent, ActionSpace.for_layout(layout), np.array([0.03, 0.04, 0.01]), metadata, layout)
    path = policy.save(tmp_path / "policy.npz")
    assert Policy.load(path).layout.n_modules == limits.MAX_MODULES
    assert limits.SIZE_MARGIN * agent.actor_weights.nbytes <= limits.MAX_ARRAY_BYTES
    header, _, _ = parts(path)
    assert 2 * len(json.dumps(header)) < limits.MAX_HEADER_CHARS
    assert path.stat().st_size < limits.MAX_FILE_BYTES / limits.SIZE_MARGIN
