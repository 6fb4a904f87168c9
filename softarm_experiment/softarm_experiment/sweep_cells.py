"""What a worker runs for one cell of a sweep: plain mappings in and out, since a cell crosses
process (and, on a Ray cluster, machine) boundaries. The driver alone writes files."""

from __future__ import annotations

import os
import resource
import socket
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits  # type: ignore[import-untyped]

from .experiment import build_workspace, make_plant, run_experiment
from .sweep_bench import BENCHMARKS, CellError, run_benchmark
from .sweep_grid import Cell, experiment_config


def _experiment(cell: Cell) -> dict[str, float]:
    result = run_experiment(experiment_config(cell))
    m = result.metrics()
    return {
        "repeatability_mean": m["repeatability"]["mean"],
        "repeatability_median": m["repeatability"]["median"],
        "generalization_mean": m["generalization"]["mean"],
        "generalization_median": m["generalization"]["median"],
        "samples": float(m["samples"]),
        "workspace_trials": float(m["workspace_trials"]),
        "train_cpu_s": result.log.cpu_time_s,
    }


def _workspace(cell: Cell) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """SD alone, drawn exactly as softarm-experiment draws it for this seed (same rng sequence),
    so the arrays equal that run's workspace.npz."""
    config = experiment_config(cell)
    rng = np.random.default_rng(config.seed)
    start = time.perf_counter()
    ws = build_workspace(config, make_plant(config, rng), rng)
    wall = time.perf_counter() - start
    metrics = {
        "trials": float(len(ws.actions)),
        "unsettled": float(config.workspace_size - len(ws.actions)),
        "wall_s_per_trial": wall / config.workspace_size,
    }
    return metrics, {"actions": ws.actions, "features": ws.features, "train": ws.train, "test": ws.test}


def _cpu_s() -> float:
    """CPU of this process and of its finished children (a benchmark cell runs its script)."""
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def run_cell(cell: dict[str, Any], context: dict[str, Any]) -> dict[str, Any]:
    """Run one cell; its metrics (and arrays, for a workspace), or the error that stopped it.

    ``context``: ``benchmarks`` (the checkout's benchmarks/), ``cache`` (per-seed inputs shared by
    benchmark cells) and ``timeout_s`` (a benchmark cell's bound, None: none)."""
    c = Cell.from_dict(cell)
    wall0, cpu0 = time.perf_counter(), _cpu_s()
    arrays: dict[str, np.ndarray] = {}
    error = None
    try:
        # One BLAS thread: the pool already runs one cell per core.
        with threadpool_limits(limits=1):
            if c.kind == "experiment":
                metrics = _experiment(c)
            elif c.kind == "workspace":
                metrics, arrays = _workspace(c)
            elif c.kind in BENCHMARKS:
                params = dict(c.params)
                metrics = run_benchmark(
                    c.kind, params, c.seed, Path(context["benchmarks"]), Path(context["cache"]), context["timeout_s"]
                )
            else:
                raise CellError(f"unknown cell kind {c.kind!r}")
    except Exception as exc:  # reported by the driver; the cell is left unfinished for a resume
        metrics = {}
        error = f"{type(exc).__name__}: {exc}"
        if not isinstance(exc, CellError):
            error += "\n" + traceback.format_exc(limit=-3)
    return {
        "cell": cell,
        "metrics": metrics,
        "arrays": arrays,
        "error": error,
        "wall_s": time.perf_counter() - wall0,
        "cpu_s": _cpu_s() - cpu0,
        "host": socket.gethostname(),
        "pid": os.getpid(),
    }
