"""``softarm-sweep``: a grid of experiments, workspace collections and benchmark cells, run in
parallel on a local process pool or a Ray cluster, merged over seeds (docs/usage.md#sweeps)."""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

import yaml
from tqdm import tqdm  # type: ignore[import-untyped]
from tqdm.contrib.logging import logging_redirect_tqdm  # type: ignore[import-untyped]

from . import sweep_grid
from .sweep_bench import BENCHMARKS, DEFAULT_BENCHMARKS, axis_choices
from .sweep_engine import Engine, EngineError, LocalPool, RayCluster
from .sweep_grid import ARMS, METHODS, Cell, GridError
from .sweep_results import check_writable, finished, merge, save, table, write_tables

log = logging.getLogger("softarm-sweep")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="softarm-sweep",
        description="Run a grid of softarm-experiment runs, workspace collections (e.g. the twin's) and "
        "bench_transfer cells over seeds, in parallel on a local process pool (default) or a Ray cluster "
        "(--ray-address). Each finished cell is written atomically to OUT/cells/, so rerunning the same "
        "command resumes an interrupted sweep without redoing finished cells. The merge, mean and 95 %% "
        "interval over seeds per cell, goes to OUT/sweep.csv, OUT/sweep.json, a printed table and "
        "OUT/sweep_<kind>.png. The grid file's format is in docs/usage.md#sweeps.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("grid", nargs="?", type=Path, help="grid YAML file (without one: experiment cells from the options)")
    p.add_argument("--out", type=Path, default=Path("runs/sweep"), help="output directory (resumed if it has cells)")
    g = p.add_argument_group("grid shorthands (override the file's keys)")
    g.add_argument("--seeds", help="seeds of every cell: 0-4 or 0,3,7")
    g.add_argument("--methods", help=f"experiment methods, comma-separated: {', '.join(METHODS)}")
    g.add_argument("--arms", help=f"experiment arms, comma-separated: {', '.join(ARMS)}")
    g.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=V1[,V2...]",
        help="an option of the experiment and workspace cells (an ExperimentConfig field, e.g. epochs=2,4); "
        "several values are an axis",
    )
    g.add_argument("--workspace-arms", help="workspace-collection cells on these arms (e.g. twin)")
    g.add_argument("--plants", help="bench_transfer cells on these plants (with --transfer-methods)")
    g.add_argument("--transfer-methods", help="bench_transfer methods of those cells (default: all)")
    g.add_argument("--quick", action="store_true", help="every section at --quick budgets (softarm-experiment's)")
    e = p.add_argument_group("engine")
    e.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local pool: processes (one cell each)")
    e.add_argument("--ray-address", metavar="HOST:PORT", help="run on this Ray cluster instead of the local pool")
    e.add_argument(
        "--connect-timeout", type=float, default=15.0, help="s to wait for --ray-address to answer before giving up"
    )
    e.add_argument("--cell-timeout", type=float, help="s a benchmark cell may take before it fails (default: no bound)")
    e.add_argument(
        "--benchmarks", type=Path, default=DEFAULT_BENCHMARKS, help="the checkout's benchmarks/ (benchmark cells)"
    )
    p.add_argument("--dry-run", action="store_true", help="list the cells and which are finished; run nothing")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    return p


def _csv(value: str) -> list[str]:
    return [v.strip() for v in value.split(",") if v.strip()]


def grid_data(args: argparse.Namespace) -> dict[str, Any]:
    """The grid file's mapping with the shorthands applied (GridError on a bad file or --set)."""
    data = sweep_grid.load_grid(args.grid) if args.grid else {}
    if args.seeds is not None:
        data["seeds"] = args.seeds
    shorthands = {
        "experiment": {"methods": args.methods, "arms": args.arms},
        "workspace": {"arms": args.workspace_arms},
        "transfer": {"plants": args.plants, "methods": args.transfer_methods},
    }
    for section, keys in shorthands.items():
        given = {k: _csv(v) for k, v in keys.items() if v is not None}
        if given:
            data[section] = {**(data.get(section) or {}), **given}
    if not args.grid and not any(section in data for section in shorthands):
        data["experiment"] = {}  # without a file: experiment cells, unless a shorthand chose others
    for item in args.set:
        key, eq, values = item.partition("=")
        if not eq or not key:
            raise GridError(f"--set {item!r}: expected KEY=V1[,V2...]")
        sections = [s for s in ("experiment", "workspace") if s in data]
        if not sections:
            raise GridError(f"--set {item!r}: the grid has no experiment or workspace section")
        parsed = [yaml.safe_load(v) for v in _csv(values)]
        for section in sections:
            data[section] = data[section] or {}
            data[section].setdefault("options", {})[key.strip()] = parsed if len(parsed) > 1 else parsed[0]
    if args.quick:
        for section in data:
            if section != "seeds" and isinstance(data[section], dict):
                data[section]["quick"] = True
    return data


def plan(args: argparse.Namespace) -> list[Cell]:
    data = grid_data(args)
    return sweep_grid.expand(data, lambda name: axis_choices(BENCHMARKS[name], args.benchmarks))


def make_engine(args: argparse.Namespace) -> Engine:
    if args.ray_address:
        return RayCluster(args.ray_address, args.connect_timeout)
    return LocalPool(args.workers)


def run_cells(engine: Engine, todo: list[Cell], args: argparse.Namespace) -> tuple[int, float, list[str]]:
    """Run ``todo`` on the engine, saving each cell as it finishes; (cells saved, their wall
    seconds summed, failures)."""
    context = {
        "benchmarks": str(args.benchmarks.resolve()),
        "cache": str((args.out / "cache").resolve()),
        "timeout_s": args.cell_timeout,
    }
    bar = tqdm(total=len(todo), desc="cells", unit="cell", disable=args.no_progress, dynamic_ncols=True)
    saved, cell_wall, failures = 0, 0.0, []
    # log lines go above the bar instead of through it
    with logging_redirect_tqdm() if not args.no_progress else contextlib.nullcontext():
        try:
            for result in engine.run([c.to_dict() for c in todo], context):
                cell = Cell.from_dict(result["cell"])
                if result.get("error"):
                    failures.append(f"{cell.group} seed {cell.seed}: {result['error']}")
                    log.error("cell %s (%s, seed %d) failed: %s", cell.id, cell.group, cell.seed, result["error"])
                else:
                    save(args.out, result)
                    saved += 1
                    cell_wall += result["wall_s"]
                    log.info("cell %s done in %.1f s (%s, seed %d)", cell.id, result["wall_s"], cell.group, cell.seed)
                bar.update(1)
        finally:
            bar.close()
    return saved, cell_wall, failures


def summarise(args: argparse.Namespace, cells: list[Cell], this_run: dict[str, Any]) -> None:
    """Merge every finished cell of the grid into the tables and plots, and print the table."""
    records = finished(args.out, cells)
    rows = merge(cells, records)
    summary = {"cells": len(cells), "finished": len(records), "argv": sys.argv, "this_run": this_run}
    written = write_tables(args.out, rows, summary)
    if not args.no_plots and rows:
        from .sweep_plots import save_sweep_figures

        written += save_sweep_figures(args.out, rows)
    print(table(rows) if rows else "no finished cell to merge")
    print(f"wrote {', '.join(str(p) for p in written)}")


def execute(engine: Engine, todo: list[Cell], args: argparse.Namespace) -> tuple[dict[str, Any], list[str]]:
    """Run the unfinished cells; (what this run did, for sweep.json; the failures)."""
    log.info("running on %s (%d workers); results in %s", engine.name, engine.workers, args.out / "cells")
    start = time.perf_counter()
    ran, cell_wall, failures = run_cells(engine, todo, args)
    wall = time.perf_counter() - start
    log.info(
        "%d cells ran in %.1f s on %d workers (%.1f s inside cells); %d failed",
        *(ran, wall, engine.workers, cell_wall, len(failures)),
    )
    # pool time not spent inside a cell (start-up, transport, the idle tail), per cell
    overhead = (wall * engine.workers - cell_wall) / ran if ran else None
    this_run = {"engine": engine.name, "workers": engine.workers, "cells": ran, "wall_s": wall}
    return {**this_run, "cell_wall_s": cell_wall, "overhead_s_per_cell": overhead}, failures


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="softarm-sweep: %(message)s", stream=sys.stderr)
    try:
        cells = plan(args)
    except GridError as exc:
        parser.exit(2, f"softarm-sweep: error: grid: {exc}\n")
    try:
        check_writable(args.out)
    except OSError as exc:
        parser.exit(2, f"softarm-sweep: error: --out {args.out} is not writable: {exc}\n")
    done = finished(args.out, cells)
    todo = [c for c in cells if c.id not in done]
    groups = len({c.group for c in cells})
    log.info("%d cells (%d groups x seeds), %d finished already, %d to run", len(cells), groups, len(done), len(todo))
    if args.dry_run:
        for c in cells:
            print(f"{'done' if c.id in done else 'todo'}  {c.id}  {c.group}  seed {c.seed}")
        return 0
    this_run: dict[str, Any] = {"engine": None, "workers": 0, "cells": 0}
    failures: list[str] = []
    if todo:
        try:
            engine = make_engine(args)
        except EngineError as exc:
            parser.exit(2, f"softarm-sweep: error: {exc}\n")
        try:
            this_run, failures = execute(engine, todo, args)
        except KeyboardInterrupt:
            log.warning("interrupted: finished cells are kept; the same command resumes the rest")
            return 130
        finally:
            engine.close()
    args.out.mkdir(parents=True, exist_ok=True)
    summarise(args, cells, this_run)
    if failures:
        print(f"{len(failures)} cells failed (rerun to retry them):\n  " + "\n  ".join(failures), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
