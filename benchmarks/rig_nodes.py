"""Kill one node of a running Rig with SIGKILL and start it again, as a flaky rig or an operator
would, while the rest of the rig runs on.

A killed node leaves the Rig's process list (the Rig treats any exited process as a crash); its
log is kept beside the new one as ``<name>.<n>.log``. Restart from the main thread: the rig's
children get their parent-death signal when the thread that started them ends.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable
from typing import Any

from softarm_bringup.bringup import Managed, Rig, RigError


def managed(rig: Rig, name: str) -> Managed:
    return next(m for m in rig.procs if m.name == name)


def kill_node(rig: Rig, name: str, timeout: float = 10.0) -> int:
    """SIGKILL ``name``'s process group; returns its exit code (-9 when the kill did it)."""
    m = managed(rig, name)
    try:
        os.killpg(m.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    code = m.popen.wait(timeout)
    m.close()
    rig.procs.remove(m)
    if m.log_path is not None:
        n = 1
        while (kept := m.log_path.with_suffix(f".{n}.log")).exists():
            n += 1
        m.log_path.rename(kept)
    return code


def restart_node(rig: Rig, name: str, timeout: float) -> Managed:
    """Start ``name`` again exactly as the rig started it; wait for its start-up line."""
    command = next(c for c in rig.commands if c.name == name)
    m = rig.start(command.name, command.argv())
    rig.wait_started([m], timeout)
    return m


def until_answered(rig: Rig, client: Any, make_request: Callable[[], Any], tries: int = 15, wait_s: float = 2.0) -> int:
    """Call ``client`` until one answer comes back; returns the calls it took.

    A service the client sees as ready may not yet have matched the client's response reader
    (a restarted server, a new client), and rmw_fastrtps then drops the response: what a
    benchmark measures afterwards is the node, not discovery on a loaded machine."""
    rig.wait(client.service_is_ready, wait_s * tries, "the service")
    for n in range(1, tries + 1):
        future = client.call_async(make_request())
        try:
            rig.wait(future.done, wait_s, "an answer")
        except RigError:
            rig.check()  # a dead node is a crash, not a lost answer
            continue
        return n
    raise RigError(f"no answer in {tries} calls of {wait_s:g} s")
