"""Atomic file writes: a crash or a full disk never leaves a half-written file behind.

A write goes to ``.<name>.<random>.tmp`` beside the target and is renamed over it. The result
keeps the mode of the file it replaces (a new file gets the umask's mode, not mkstemp's 0600);
a process killed mid-write leaves its temporary behind, which :func:`remove_orphans` cleans.
"""

from __future__ import annotations

import contextlib
import glob
import json
import os
import re
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any


def _temp_prefix(path: Path) -> str:
    return f".{path.name}."


def _umask() -> int:
    """The process umask, read without changing it (os.umask's set-and-restore would race other threads)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    return 0o022


def _final_mode(path: Path) -> int:
    try:
        return stat.S_IMODE(path.stat().st_mode)  # keep the mode of the file being replaced
    except FileNotFoundError:
        return 0o666 & ~_umask()  # what open(path, "w") would have created


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "wb") -> Iterator[IO[Any]]:
    """Write to a temporary file beside ``path``; fsync and rename it over ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=_temp_prefix(path), suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, _final_mode(path))
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # make the rename itself durable
    finally:
        os.close(dir_fd)


def orphans(path: str | os.PathLike[str]) -> list[Path]:
    """Temporaries of :func:`atomic_open` for ``path`` left beside it (``.<name>.<random>.tmp``)."""
    path = Path(path)
    prefix = _temp_prefix(path)
    pattern = re.compile(re.escape(prefix) + r"[A-Za-z0-9_]+\.tmp")
    try:
        candidates = path.parent.glob(glob.escape(prefix) + "*.tmp")
        return sorted(p for p in candidates if pattern.fullmatch(p.name) and p.is_file() and not p.is_symlink())
    except OSError:
        return []


def remove_orphans(path: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporaries a killed writer left for ``path``; returns what was removed.

    Only safe when nothing else is writing ``path`` right now (learner_node calls it at start-up)."""
    removed = []
    for p in orphans(path):
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
            removed.append(p)
    return removed


def write_json(path: str | os.PathLike[str], payload: Any) -> None:
    with atomic_open(path, "w") as fh:
        json.dump(payload, fh, indent=2, sort_keys=True)
        fh.write("\n")
