"""Benchmark cells of a sweep: one run of a script in the checkout's benchmarks/ per cell.

A benchmark runs as its own command line (``python benchmarks/<script> ... --out <tmp>``), so a
cell means exactly what the benchmark means, and the sweep reads the JSON it writes. Each kind
says which grid keys are its axes (one value per cell, passed as the script's flag), which
options a cell may set, and how a cell's row is read from the JSON.

Adding a benchmark (bench_shapes is next): one ``BenchmarkKind`` in ``BENCHMARKS``; the grid
section of the same name, the merge and the plots then work as they do for ``transfer``.
"""

from __future__ import annotations

import contextlib
import fcntl
import importlib
import json
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

# The checkout's benchmarks/ (the package is installed from the source tree: colcon --symlink-install).
DEFAULT_BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"


class CellError(RuntimeError):
    """A cell that ran and failed; the message carries the command's last words."""


def scalar_metrics(d: Mapping[str, Any]) -> dict[str, float]:
    """The numbers of a result row (bools, strings, lists and mappings are not averaged)."""
    return {k: float(v) for k, v in d.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def _transfer_row(out: Mapping[str, Any], params: Mapping[str, Any]) -> dict[str, float]:
    row = out["plants"][params["plants"]][params["methods"]]
    if "median_trials" not in row:
        why = row.get("identification", {}).get("error") or row.get("graph", {}).get("error", "no result")
        raise CellError(f"bench_transfer gave no result: {why}")
    return scalar_metrics(row)


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """One process at a time (cells of the same seed share its policy; the first one trains it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _transfer_policy(seed: int, cache: Path) -> list[str]:
    """The nominal policy bench_transfer trains when --policy is missing (softarm-experiment --quick
    --seed), trained once per seed for every cell of the sweep."""
    from .cli import QUICK, write_outputs
    from .config import ExperimentConfig
    from .experiment import run_experiment

    out = cache / f"transfer-policy-s{seed}"
    with _locked(cache / f".transfer-policy-s{seed}.lock"):
        if not (out / "metrics.json").is_file():  # metrics.json is written last
            config = replace(ExperimentConfig(seed=seed), **QUICK)  # type: ignore[arg-type]
            write_outputs(run_experiment(config), out, plots=False)
    return ["--policy", str(out / "policy.npz")]


@dataclass(frozen=True)
class BenchmarkKind:
    script: str  # in benchmarks/
    # grid key -> (the script's flag, "module:NAME" in benchmarks/ holding the names it accepts)
    axes: dict[str, tuple[str, str]]
    options: dict[str, type]  # per-cell options; the flag is --name-with-dashes
    output: str  # the JSON the script writes into --out
    row: Callable[[Mapping[str, Any], Mapping[str, Any]], dict[str, float]]
    fixed: tuple[str, ...] = ()  # flags of every cell
    # extra flags computed on the worker before the run (seed, cache dir)
    prepare: Callable[[int, Path], list[str]] | None = None
    main_metrics: tuple[str, ...] = field(default=())  # what the printed table and the plots show


BENCHMARKS: dict[str, BenchmarkKind] = {
    "transfer": BenchmarkKind(
        script="bench_transfer.py",
        axes={"plants": ("--plants", "transfer_arms:PLANTS"), "methods": ("--methods", "transfer_sessions:METHODS")},
        options={"targets": int, "budget": int, "excitation_s": float, "seconds_per_trial": float},
        output="transfer.json",
        row=_transfer_row,
        fixed=("--core",),
        prepare=_transfer_policy,
        main_metrics=("zero_shot_mean", "median_trials", "total_arm_trials"),
    ),
    # "shapes": BenchmarkKind(script="bench_shapes.py", ...) once benchmarks/bench_shapes.py has landed.
}


def axis_choices(kind: BenchmarkKind, benchmarks: Path) -> dict[str, tuple[str, ...]]:
    """The names each axis accepts, read from the benchmark's own modules (one source of truth)."""
    if not (benchmarks / kind.script).is_file():
        raise FileNotFoundError(f"{benchmarks / kind.script} not found (--benchmarks: the checkout's benchmarks/)")
    if str(benchmarks) not in sys.path:
        sys.path.insert(0, str(benchmarks))
    choices = {}
    for key, (_flag, ref) in kind.axes.items():
        module, name = ref.split(":")
        choices[key] = tuple(getattr(importlib.import_module(module), name))
    return choices


def benchmark_argv(kind: BenchmarkKind, params: Mapping[str, Any], seed: int, out: Path) -> list[str]:
    """The script's command line for one cell (without the prepared flags)."""
    argv = [*kind.fixed, "--seed", str(seed), "--out", str(out)]
    if params.get("quick"):
        argv.append("--quick")
    for key, (flag, _ref) in kind.axes.items():
        argv += [flag, str(params[key])]
    for key, kind_type in kind.options.items():
        if key in params:
            argv += ["--" + key.replace("_", "-"), str(kind_type(params[key]))]
    return argv


def run_benchmark(
    name: str, params: Mapping[str, Any], seed: int, benchmarks: Path, cache: Path, timeout_s: float | None
) -> dict[str, float]:
    """Run one benchmark cell; its row of numbers (CellError with the script's stderr on failure)."""
    kind = BENCHMARKS[name]
    with tempfile.TemporaryDirectory(prefix=f"softarm_sweep_{name}_") as tmp:
        out = Path(tmp)
        extra = kind.prepare(seed, cache) if kind.prepare else []
        cmd = [sys.executable, str(benchmarks / kind.script), *benchmark_argv(kind, params, seed, out), *extra]
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, cwd=benchmarks.parent)
        except subprocess.TimeoutExpired as exc:
            raise CellError(f"{kind.script} did not end within {timeout_s:g} s") from exc
        if proc.returncode != 0:
            tail = "\n".join(proc.stderr.strip().splitlines()[-5:])
            raise CellError(f"{kind.script} exited {proc.returncode}: {tail}")
        result = json.loads((out / kind.output).read_text(encoding="utf-8"))
    return kind.row(result, params)
