"""The file format of every learner (the CACLA policy, the local-linear inverse): a NumPy ``.npz``
(no pickles) holding a JSON header, which names the format and version, beside the arrays.
Written atomically: a crash mid-save leaves the previous file intact."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from softarm_core.atomic import atomic_open


def write_header_npz(path: str | os.PathLike, header: dict, **arrays: np.ndarray) -> Path:
    path = Path(path)
    with atomic_open(path, "wb") as fh:
        np.savez(fh, header=np.array(json.dumps(header)), **arrays)  # type: ignore[arg-type]  # stubs: **arrays vs allow_pickle
    return path


def read_header_npz(
    path: str | os.PathLike,
    what: str,
    fmt: str,
    versions: Iterable[int],
    arrays: Iterable[str],
    error: type[ValueError],
) -> tuple[dict, dict[str, np.ndarray]]:
    """The header (format and version checked) and the named arrays of a file, or ``error`` saying
    what is wrong with it (``what``: e.g. "policy", in the messages)."""
    path, versions = Path(path), tuple(versions)
    if not path.is_file():
        raise error(f"no {what} file at {path}")
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            loaded = {name: np.array(data[name]) for name in arrays}
    except Exception as exc:  # noqa: BLE001 - BadZipFile, zlib.error, CRC, npy-format errors...: all a bad file
        raise error(f"{path} is not a readable {what} file: {exc}") from exc
    if not isinstance(header, dict):
        raise error(f"{path} has an invalid {what} header: a JSON {type(header).__name__}, not an object")
    if header.get("format") != fmt:
        raise error(f"{path} is not a softarm {what} (format {header.get('format')!r})")
    if header.get("version") not in versions:
        raise error(
            f"{path} has {what} version {header.get('version')!r}; this build reads {', '.join(map(str, versions))}"
        )
    return header, loaded
