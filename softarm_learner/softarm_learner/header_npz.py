"""The file format of every learner (the CACLA policy, the local-linear inverse): a NumPy ``.npz``
(no pickles) holding a JSON header, which names the format and version, beside the arrays.
Written atomically: a crash mid-save leaves the previous file intact.

Reading is bounded before anything is inflated (a file is an input like any other): it must be a
regular file within :attr:`NpzLimits.file_bytes`; each member's inflated size is read from the zip
directory and its array's shape and dtype from its ``.npy`` header, and both are checked against
the limits before its data is read. A small zip whose members inflate to gigabytes is refused in
the time it takes to read its directory.
"""

from __future__ import annotations

import json
import math
import os
import stat
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from softarm_core.atomic import atomic_open

HEADER = "header"
MESSAGE_CHARS = 400  # a refusal is one log line and one service response, whatever the file holds
# np.savez stores members, np.savez_compressed deflates them. zipfile inflates those in steps it
# stops at the directory's size; bzip2 and lzma members inflate a whole compressed chunk at once.
COMPRESSIONS = {zipfile.ZIP_STORED: "stored", zipfile.ZIP_DEFLATED: "deflated"}
_FILE_KINDS = {
    stat.S_IFDIR: "a directory",
    stat.S_IFIFO: "a FIFO",
    stat.S_IFSOCK: "a socket",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFLNK: "a symbolic link",
}


@dataclass(frozen=True)
class NpzLimits:
    """What a header .npz of one format may take, in bytes, checked before inflating anything."""

    file_bytes: int  # the file on disk
    header_bytes: int  # the JSON header member, inflated
    array_bytes: int  # each array member, inflated


def shorten(text: str, limit: int = MESSAGE_CHARS) -> str:
    """``text`` cut to about ``limit`` characters, saying how long it was."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def file_kind(mode: int) -> str:
    """What a file of this ``st_mode`` is, in words ('a regular file', 'a FIFO', ...)."""
    return "a regular file" if stat.S_ISREG(mode) else _FILE_KINDS.get(stat.S_IFMT(mode), "a special file")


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
    limits: NpzLimits | None = None,
) -> tuple[dict, dict[str, np.ndarray]]:
    """The header (format and version checked) and the named arrays of a file, or ``error`` saying
    what is wrong with it (``what``: e.g. "policy", in the messages). With no ``arrays``, only the
    header is read: whether a file is of this format. ``limits``: None = only the file's own
    sizes bound what is read."""
    path, versions = Path(path), tuple(versions)
    try:
        with _open_regular(path, limits) as fh, zipfile.ZipFile(fh) as zf:
            header = _read_header(zf, limits)
            if not isinstance(header, dict):
                raise error(f"{path} has an invalid {what} header: a JSON {type(header).__name__}, not an object")
            if problem := _header_problem(header, what, fmt, versions):
                raise error(f"{path} {problem}")
            loaded = {name: _read_member(zf, name, None if limits is None else limits.array_bytes) for name in arrays}
    except error:
        raise
    except FileNotFoundError as exc:
        raise error(f"no {what} file at {path}") from exc
    except Exception as exc:  # noqa: BLE001 - BadZipFile, zlib.error, CRC, npy-format errors...: all a bad file
        raise error(shorten(f"{path} is not a readable {what} file: {exc}")) from exc
    return header, loaded


def _open_regular(path: Path, limits: NpzLimits | None) -> IO[bytes]:
    """``path`` opened for reading if it is a regular file within the size limit. Opened before it
    is checked, so the file checked is the file read; non-blocking, so a FIFO cannot stall the open."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"it is {file_kind(st.st_mode)}, not a regular file")
        if limits is not None and st.st_size > limits.file_bytes:
            raise ValueError(f"{st.st_size} bytes, more than the {limits.file_bytes} this format can need")
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def _read_header(zf: zipfile.ZipFile, limits: NpzLimits | None) -> object:
    header = _read_member(zf, HEADER, None if limits is None else limits.header_bytes)
    if header.dtype.kind != "U" or header.shape != ():
        raise ValueError(f"its header is a {header.dtype} array of shape {header.shape}, not a string")
    return json.loads(str(header))


def _header_problem(header: dict, what: str, fmt: str, versions: tuple[int, ...]) -> str:
    """Why a header is not one of ``fmt`` in a readable version ('' = it is)."""
    if header.get("format") != fmt:
        return shorten(f"is not a softarm {what} (format {header.get('format')!r})")
    if header.get("version") not in versions:
        return shorten(
            f"has {what} version {header.get('version')!r}; this build reads {', '.join(map(str, versions))}"
        )
    return ""


def _read_member(zf: zipfile.ZipFile, name: str, cap: int | None) -> np.ndarray:
    """The array ``name`` of the archive, its sizes checked before its data is inflated."""
    try:
        info = zf.getinfo(f"{name}.npy")
    except KeyError:
        raise ValueError(f"it has no array {name!r}") from None
    if info.compress_type not in COMPRESSIONS:
        raise ValueError(f"{name} is compressed with zip method {info.compress_type} (only stored or deflated)")
    if cap is not None and info.file_size > cap:
        raise ValueError(f"{name} inflates to {info.file_size} bytes, more than the {cap} it can need")
    with zf.open(info) as member:
        version = np.lib.format.read_magic(member)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(member)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(member)
        else:
            raise ValueError(f"{name} is .npy format version {version} (1.0 and 2.0 are read)")
        if dtype.hasobject:
            raise ValueError(f"{name} holds Python objects")
        count = math.prod(shape)
        nbytes = count * dtype.itemsize
        if nbytes > info.file_size:  # the shape, not the stored bytes, sizes numpy's allocation
            raise ValueError(f"{name}'s shape {shape} needs {nbytes} bytes, more than the {info.file_size} stored")
        data = member.read(nbytes)
        if len(data) != nbytes or member.read(1):  # reading to the end checks the CRC
            raise ValueError(f"{name} holds {info.file_size} bytes, not the {nbytes} its shape {shape} needs")
    return np.frombuffer(data, dtype=dtype, count=count).reshape(shape, order="F" if fortran else "C").copy()
