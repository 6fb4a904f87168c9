"""learner_node's policy: the one learner in memory, and its file, confined to ``policy_dir``.

Policy files are read and written only inside ``policy_dir`` (symlinks and ``..`` resolved;
default: the directories of the start-up ``policy_file`` and ``save_file``, which the operator
chose), so a DDS peer that sets ``save_file`` cannot write elsewhere; no directory below it is
created. A corrupt, non-finite, mis-shaped or oversized file is refused with the reason, and the
store keeps what it had (possibly nothing). Saves are atomic; temporaries an interrupted save left
beside the policy files are removed by :meth:`PolicyStore.remove_orphans`.

The store writes only policy files (:meth:`PolicyStore.save_problem`): a ``*.npz`` that does not
exist yet, or a regular file that already holds a softarm policy. Any other file in policy_dir
(the workspace measurement, a FIFO, a device, a huge file) is never replaced.

The store's :attr:`~PolicyStore.lock` serialises everything that touches the learner's weights
(a learn update, a save, a reload). A file is read and checked before the lock is taken (and
before the caller's ``when``), so a slow or hostile file never holds up a request; the new policy
is swapped in under the lock. No ROS: the node passes its logger and its parameters' paths.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterable
from pathlib import Path
from stat import S_ISREG
from typing import Any, Protocol

from softarm_core.atomic import remove_orphans
from softarm_core.layout import ArmLayout

from .header_npz import MESSAGE_CHARS, file_kind, shorten
from .learner import Learner
from .policy import Policy, PolicyError, policy_file_problem

SAVE_SUFFIX = ".npz"
Outcome = tuple[bool, str]  # success, and the message the caller logs or answers with
# How a caller runs the swap of a read policy: e.g. only while no request runs.
When = Callable[[Callable[[], Outcome]], Outcome]


class Log(Protocol):
    """A logger (rclpy's, or the standard library's)."""

    def info(self, msg: str) -> Any: ...
    def warning(self, msg: str) -> Any: ...
    def error(self, msg: str) -> Any: ...


class PolicyPathError(ValueError):
    """A policy path outside policy_dir (or a directory that would have to be created)."""


def confinement_roots(policy_dir: str, start_up_paths: Iterable[Path | None]) -> list[Path]:
    """The directories policy files may lie in: ``policy_dir`` if set, else those of the start-up
    paths (the operator's start-up choice is trusted; later changes by DDS peers are not)."""
    if policy_dir.strip():
        return [Path(os.path.realpath(Path(policy_dir.strip()).expanduser()))]
    roots: list[Path] = []
    for p in start_up_paths:
        if p is not None and (root := Path(os.path.realpath(p)).parent) not in roots:
            roots.append(root)
    return roots


class PolicyStore:
    """The loaded learner (or none), whether it learned since its file was read or written, and
    the file operations, each inside :attr:`roots`."""

    def __init__(self, roots: list[Path], layout: ArmLayout, log: Log) -> None:
        self.roots, self.layout, self.log = roots, layout, log
        self.lock = threading.Lock()  # the weights: learn updates vs saving and reloading
        self._policy: Learner | None = None
        self.path: Path | None = None  # where the loaded policy came from
        self.dirty = False  # learned since the last load or save

    @property
    def policy(self) -> Learner | None:
        return self._policy

    def learned(self) -> None:
        """A learn update changed the policy: shutdown saves it."""
        self.dirty = True

    def confine(self, path: Path) -> Path:
        """``path`` with symlinks and .. resolved; PolicyPathError unless it lies inside a root."""
        resolved = Path(os.path.realpath(path.expanduser()))
        if not any(resolved != root and resolved.is_relative_to(root) for root in self.roots):
            where = ", ".join(map(str, self.roots)) or "nowhere (policy_file was empty at start-up)"
            raise PolicyPathError(shorten(f"{path} (resolved {resolved}) is outside policy_dir {where}"))
        return resolved

    def path_problem(self, value: str, writing: bool = False) -> str:
        """Why a new policy_file (or, ``writing``, save_file) value may not be set ('' = it may;
        '' itself may)."""
        if not value.strip():
            return ""
        try:
            resolved = self.confine(Path(value.strip()).expanduser())
        except PolicyPathError as exc:
            return str(exc)
        return self.save_problem(resolved) if writing else ""

    def save_problem(self, resolved: Path) -> str:
        """Why the store may not write the policy to ``resolved`` (a confined path; '' = it may):
        only a new ``*.npz``, or a regular file holding a softarm policy (one it wrote or loaded)."""
        if resolved.suffix != SAVE_SUFFIX:
            return shorten(f"{resolved} does not end in {SAVE_SUFFIX}: learner_node writes only policy files")
        try:
            st = resolved.lstat()
        except FileNotFoundError:
            return ""  # a new file (whether its directory exists is the save's check)
        except OSError as exc:
            return shorten(f"{resolved} cannot be checked: {exc}")
        if not S_ISREG(st.st_mode):
            return shorten(f"{resolved} is {file_kind(st.st_mode)}: learner_node replaces only policy files")
        if why := policy_file_problem(resolved):
            return shorten(f"{resolved} exists and is not a policy learner_node may replace ({why})", 2 * MESSAGE_CHARS)
        return ""

    def remove_orphans(self, paths: Iterable[Path | None]) -> None:
        """Temporaries an interrupted (killed) save left beside these policy files."""
        for path in {p for p in paths if p is not None}:
            try:
                resolved = self.confine(path)
            except PolicyPathError:
                continue
            for orphan in remove_orphans(resolved):
                self.log.warning(f"removed {orphan}: a temporary left by an interrupted policy save")

    def load(self, path: Path | None, when: When = lambda swap: swap()) -> Outcome:
        """(Re)load the policy at ``path``: read and checked first, then swapped in by ``when``
        under the lock. On failure (the file's, or ``when``'s) the store keeps what it had."""
        if path is None:
            msg = "parameter policy_file is empty: no policy loaded (set it, then call learner/reload_policy)"
            self.log.error(msg)
            return False, msg
        try:
            policy = self._read(path)
        except PolicyError as exc:
            keep = "keeping the previous policy" if self._policy else "no policy loaded, requests are refused"
            msg = f"cannot load policy: {exc} ({keep}; fix it, then call learner/reload_policy)"
            self.log.error(msg)
            return False, msg
        return when(lambda: self._swap(policy, path))

    def _swap(self, policy: Learner, path: Path) -> Outcome:
        with self.lock:
            discarded = self.dirty
            self._policy, self.path, self.dirty = policy, path, False
        msg = f"loaded policy {path}: {policy.describe()}, metadata {shorten(str(policy.metadata), 200)}" + (
            "; unsaved learning discarded" if discarded else ""
        )
        self.log.info(msg)
        return True, msg

    def _read(self, path: Path) -> Learner:
        """The policy at ``path`` for this arm; PolicyError with the reason otherwise."""
        try:
            policy = Policy.load(self.confine(path))
            policy.check_layout(self.layout)
        except PolicyError:
            raise
        except PolicyPathError as exc:
            raise PolicyError(str(exc)) from exc
        except ValueError as exc:
            raise PolicyError(shorten(f"{path}: {exc} (parameter modules = {self.layout.n_modules})")) from exc
        except Exception as exc:  # noqa: BLE001 - a file's content must never stop the node
            raise PolicyError(shorten(f"{path} cannot be read as a policy: {exc!r}")) from exc
        return policy

    def save(self, path: Path | None, why: str) -> Outcome:
        """Write the policy to ``path`` atomically (a crash leaves the previous file intact). The
        path is checked before the lock is taken: only the write holds it."""
        if self._policy is None:
            return False, "no policy loaded: nothing to save"
        if path is None:
            return False, "parameters save_file and policy_file are both empty: nowhere to save"
        try:
            target = self._save_target(path)
            with self.lock:
                policy = self._policy
                if policy is None:  # lock-free check above; keep it honest under the lock
                    return False, "no policy loaded: nothing to save"
                policy.save(target)
                self.dirty = False
        except (OSError, ValueError) as exc:  # PolicyPathError, PolicyError (non-finite or absurd weights)
            msg = f"saving the policy to {path} failed: {exc}"
            self.log.error(msg)
            return False, msg
        msg = f"saved policy to {path} ({why})"
        self.log.info(msg)
        return True, msg

    def _save_target(self, path: Path) -> Path:
        """``path`` confined and allowed (:meth:`save_problem`), its directory there or created if it
        is the configured root; PolicyPathError otherwise."""
        target = self.confine(path)
        if problem := self.save_problem(target):
            raise PolicyPathError(problem)
        if not target.parent.is_dir():
            if target.parent not in self.roots:
                raise PolicyPathError(
                    f"directory {target.parent} does not exist (learner_node creates no directories below policy_dir)"
                )
            target.parent.mkdir(parents=True, exist_ok=True)  # the configured root itself
        return target
