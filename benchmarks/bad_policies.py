"""Hostile policy files for learner_node's ``reload_policy``, and files a ``save_file`` must not
overwrite, written beside a good policy.

Corrupt (truncated, a flipped byte, a header that is no object, string ranges), non-finite (NaN
actor, inf critic), mis-shaped (a zero amplitude range) and oversized or absurd ones: a 1 MB zip
whose actor inflates to 1 GiB, 64 MiB of metadata, weights x 1e300, int8 weights. The big ones
are streamed into the zip, so writing them costs the benchmark neither the memory nor the disk.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

BOMB_BYTES = 1 << 30  # the actor's inflated size
METADATA_CHARS = 64 << 20
SPARSE_BYTES = 8 << 30
_CHUNK = 1 << 22


def _npy_entry(zf: zipfile.ZipFile, name: str, descr: str, shape: tuple[int, ...], chunks: Iterator[bytes]) -> None:
    """One ``name.npy`` member of an .npz, its data streamed from ``chunks`` (deflated)."""
    with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
        np.lib.format.write_array_header_2_0(fh, {"descr": descr, "fortran_order": False, "shape": shape})
        for chunk in chunks:
            fh.write(chunk)


def _zeros(n_bytes: int) -> Iterator[bytes]:
    block = bytes(_CHUNK)
    for start in range(0, n_bytes, _CHUNK):
        yield block[: min(_CHUNK, n_bytes - start)]


def _zip_bomb(path: Path, header: dict[str, Any], actor: np.ndarray, critic: np.ndarray) -> None:
    """A policy whose actor inflates to BOMB_BYTES of zeros (float64, the actor's column count)."""
    rows = BOMB_BYTES // (8 * actor.shape[1])
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as zf:
        _npy_entry(zf, "header", f"<U{len(text := json.dumps(header))}", (), iter([text.encode("utf-32-le")]))
        _npy_entry(zf, "actor", "<f8", (rows, actor.shape[1]), _zeros(rows * actor.shape[1] * 8))
        _npy_entry(zf, "critic", critic.dtype.str, critic.shape, iter([critic.tobytes()]))


def _huge_metadata(path: Path, header: dict[str, Any], actor: np.ndarray, critic: np.ndarray) -> None:
    """A valid policy whose header carries METADATA_CHARS characters of metadata."""
    last = {k: v for k, v in header.items() if k != "metadata"} | {"metadata": {"note": ""}}
    head = json.dumps(last)
    prefix, suffix = head[: -len('""}}')] + '"', '"}}'
    assert prefix + suffix == head, "metadata must be the header's last field"
    n = len(prefix) + METADATA_CHARS + len(suffix)
    filler = ("x" * (_CHUNK // 4)).encode("utf-32-le")

    def text() -> Iterator[bytes]:
        yield prefix.encode("utf-32-le")
        for start in range(0, METADATA_CHARS, _CHUNK // 4):
            yield filler[: 4 * min(_CHUNK // 4, METADATA_CHARS - start)]
        yield suffix.encode("utf-32-le")

    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        _npy_entry(zf, "header", f"<U{n}", (), text())
        _npy_entry(zf, "actor", actor.dtype.str, actor.shape, iter([actor.tobytes()]))
        _npy_entry(zf, "critic", critic.dtype.str, critic.shape, iter([critic.tobytes()]))


def corrupt_policies(good: Path, out: Path) -> dict[str, Path]:
    """{what: path} of bad policy files made from ``good``, written in ``out``."""
    data = good.read_bytes()
    files: dict[str, Path] = {}

    def write(name: str, content: bytes) -> None:
        files[name] = out / f"{name.replace(' ', '_')}.npz"
        files[name].write_bytes(content)

    write("truncated", data[: len(data) // 2])
    flipped = bytearray(data)
    flipped[len(data) // 3] ^= 0xFF
    write("flipped byte", bytes(flipped))
    with np.load(good) as z:
        header, actor, critic = json.loads(str(z["header"])), z["actor"], z["critic"]

    def variant(name: str, h: Any, a: np.ndarray = actor, c: np.ndarray = critic) -> None:
        files[name] = out / f"{name.replace(' ', '_')}.npz"
        np.savez(files[name], header=np.array(json.dumps(h)), actor=a, critic=c)

    variant("header a list", [header])
    variant("string ranges", header | {"amplitude_ranges": "0.03"})
    variant("zero amplitude range", header | {"amplitude_ranges": [0.0, 0.01, 0.01]})
    nan_actor = actor.copy()
    nan_actor[0, 0] = np.nan
    variant("NaN actor", header, a=nan_actor)
    inf_critic = critic.copy()
    inf_critic[0] = np.inf
    variant("inf critic", header, c=inf_critic)
    variant("weights x 1e300", header, a=actor * 1e300, c=critic * 1e300)
    variant("int8 weights", header, a=actor.astype(np.int8))
    files["1 MB zip inflating to 1 GiB"] = out / "zip_bomb.npz"
    _zip_bomb(files["1 MB zip inflating to 1 GiB"], header, actor, critic)
    files["64 MiB metadata"] = out / "huge_metadata.npz"
    _huge_metadata(files["64 MiB metadata"], header, actor, critic)
    return files


def foreign_files(pdir: Path, workspace: Path) -> dict[str, Path]:
    """{what: path} of files in ``pdir`` the learner did not create: a save_file must never replace them."""
    files = {"workspace.npz": pdir / "workspace.npz", "a FIFO": pdir / "fifo.npz", "8 GiB sparse": pdir / "sparse.npz"}
    files["workspace.npz"].write_bytes(workspace.read_bytes())
    os.mkfifo(files["a FIFO"])
    with open(files["8 GiB sparse"], "wb") as fh:
        fh.truncate(SPARSE_BYTES)
    return files


def fingerprint(path: Path) -> tuple[Any, ...] | None:
    """What tells a changed file (inode, type, size, mtime; None: gone). Never opens it: a FIFO would block."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return None
    return (st.st_ino, st.st_mode, st.st_size, st.st_mtime_ns)


def directory_fingerprint(pdir: Path, skip: set[str]) -> dict[str, tuple[Any, ...] | None]:
    return {p.name: fingerprint(p) for p in sorted(pdir.iterdir()) if p.name not in skip}
