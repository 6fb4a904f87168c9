"""Where a sweep's cells run: a local process pool (the default) or a Ray cluster (--ray-address).

Both hand back each cell's result as it finishes, in completion order, and stop at once when
the caller stops listening (Ctrl-C): the pool's workers are terminated, Ray's tasks cancelled.
"""

from __future__ import annotations

import multiprocessing
import socket
import threading
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Protocol

from .sweep_cells import run_cell


class EngineError(RuntimeError):
    """The engine could not be reached or started; nothing ran."""


class Engine(Protocol):
    workers: int
    name: str

    def run(self, cells: list[dict[str, Any]], context: dict[str, Any]) -> Iterator[dict[str, Any]]: ...

    def close(self) -> None: ...


def failed(cell: dict[str, Any], exc: BaseException) -> dict[str, Any]:
    """The result of a cell whose worker died or was lost (the cell itself never reported)."""
    return {"cell": cell, "metrics": {}, "arrays": {}, "error": f"{type(exc).__name__}: {exc}", "wall_s": 0.0}


class LocalPool:
    """``workers`` processes forked from a server that imported the cell code once, so a worker
    starts in milliseconds, and no worker inherits the driver's threads (a progress bar's). A
    worker that dies fails its cell (and the pool's remaining ones) instead of hanging the sweep."""

    name = "local"

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise EngineError(f"--workers must be >= 1, got {workers}")
        self.workers = workers
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["softarm_experiment.sweep_cells"])
        self._pool = ProcessPoolExecutor(workers, mp_context=ctx)

    def run(self, cells: list[dict[str, Any]], context: dict[str, Any]) -> Iterator[dict[str, Any]]:
        futures = {self._pool.submit(run_cell, c, context): c for c in cells}
        for future in as_completed(futures):
            try:
                yield future.result()
            except Exception as exc:  # BrokenProcessPool: a worker was killed
                yield failed(futures[future], exc)

    def close(self) -> None:
        # An interrupted sweep leaves no cell running: queued cells are dropped, running ones ended
        # (the executor has no public way to end a running worker before Python 3.14).
        processes = list(getattr(self._pool, "_processes", {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for proc in processes:
            proc.terminate()
        for proc in processes:
            proc.join(5.0)


# An HTTP/2 client's opening (preface and an empty SETTINGS frame): Ray's GCS is a gRPC server,
# which answers it with its own SETTINGS frame at once.
HTTP2_OPENING = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def check_answers(address: str, timeout_s: float) -> None:
    """EngineError unless a gRPC server (a Ray cluster's GCS) answers at ``host:port`` within
    the timeout: nothing listening, a silent port and a non-gRPC server are refused alike."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise EngineError(f"--ray-address {address!r} is not host:port (e.g. 127.0.0.1:6379)")
    try:
        sock = socket.create_connection((host, int(port)), timeout=timeout_s)
    except OSError as exc:
        raise EngineError(f"no Ray cluster answers at {address} ({exc}); start one with `ray start --head`") from exc
    try:
        with sock:
            sock.sendall(HTTP2_OPENING)
            reply = sock.recv(9)  # a frame header: length (3), type (1), flags (1), stream (4)
    except TimeoutError as exc:
        raise EngineError(f"{address} accepts connections but no Ray cluster answered within {timeout_s:g} s") from exc
    except OSError as exc:
        raise EngineError(f"{address} accepts connections but then failed ({exc}): no Ray cluster") from exc
    if len(reply) < 4 or reply[3] != 4:  # not a SETTINGS frame
        raise EngineError(f"{address} answers, but not as a Ray cluster (no gRPC server there)")


class RayCluster:
    """An existing Ray cluster, as a driver that connects to it (one CPU per cell)."""

    name = "ray"

    def __init__(self, address: str, timeout_s: float) -> None:
        check_answers(address, timeout_s)
        import ray

        self._ray = ray
        outcome: list[BaseException | None] = []

        def connect() -> None:
            try:
                ray.init(address=address, log_to_driver=False, configure_logging=False)
                outcome.append(None)
            except BaseException as exc:  # handed to the caller's thread
                outcome.append(exc)

        # ray.init retries a silent address for minutes: the wait is bounded here instead.
        thread = threading.Thread(target=connect, daemon=True, name="ray-connect")
        thread.start()
        thread.join(timeout_s)
        if not outcome:
            raise EngineError(f"{address} accepts connections but no Ray cluster answered within {timeout_s:g} s")
        if outcome[0] is not None:
            raise EngineError(f"could not join the Ray cluster at {address}: {outcome[0]}") from outcome[0]
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote = ray.remote(num_cpus=1, max_retries=0)(run_cell)
        self._pending: list[Any] = []

    def run(self, cells: list[dict[str, Any]], context: dict[str, Any]) -> Iterator[dict[str, Any]]:
        ray = self._ray
        cell_of = {self._remote.remote(c, context): c for c in cells}
        self._pending = list(cell_of)
        while self._pending:
            done, self._pending = ray.wait(self._pending, num_returns=1)
            try:
                yield ray.get(done[0])
            except Exception as exc:  # the worker died or the node was lost
                yield failed(cell_of[done[0]], exc)

    def close(self) -> None:
        for ref in self._pending:
            self._ray.cancel(ref, force=True)
        self._pending = []
        self._ray.shutdown()  # disconnects this driver; the cluster stays up
