"""A sweep's results on disk and their merge.

Each finished cell is ``cells/<id>.json`` (its arrays, for a workspace cell, ``cells/<id>.npz``,
written first), each written atomically: a cell is finished exactly when its JSON is there, so
an interrupted sweep resumes with the cells that have none. The merge averages every metric over
the seeds of a cell group: mean and a 95 % Student-t interval, into sweep.csv and sweep.json.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import tempfile
from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from softarm_core.atomic import atomic_open, write_json

from .sweep_bench import BENCHMARKS, scalar_metrics
from .sweep_grid import Cell, show

log = logging.getLogger("softarm-sweep")
# What the printed table and the plots show per kind (every metric is in sweep.csv).
MAIN_METRICS: dict[str, tuple[str, ...]] = {
    "experiment": ("repeatability_mean", "generalization_mean", "samples"),
    "workspace": ("trials", "wall_s_per_trial"),
    **{name: kind.main_metrics for name, kind in BENCHMARKS.items()},
}
CSV_FIELDS = ("kind", "group", "metric", "n", "mean", "ci95_low", "ci95_high", "sd", "seeds")


def check_writable(out: Path) -> None:
    """OSError unless ``out`` takes a new file, tried in it or, while it does not exist yet, in its
    nearest existing parent (so a refused sweep creates nothing); nothing is left behind."""
    where = out
    while not where.exists() and where != where.parent:
        where = where.parent
    if not where.is_dir():
        raise NotADirectoryError(f"{where} is not a directory")
    fd, probe = tempfile.mkstemp(prefix=".write-check.", dir=where)
    os.close(fd)
    os.unlink(probe)


def cell_path(out: Path, cell: Cell, suffix: str = ".json") -> Path:
    return out / "cells" / f"{cell.id}{suffix}"


def finished(out: Path, cells: Iterable[Cell]) -> dict[str, dict[str, Any]]:
    """{cell id: record} of the cells whose result is on disk (and is that cell's)."""
    done = {}
    for cell in cells:
        path = cell_path(out, cell)
        if not path.is_file():
            continue
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            log.warning("%s: unreadable (%s): the cell runs again", path, exc)
            continue
        if record.get("cell") == cell.to_dict():
            done[cell.id] = record
        else:
            log.warning("%s holds another cell: the cell runs again", path)
    return done


def save(out: Path, result: dict[str, Any]) -> dict[str, Any]:
    """Write one finished cell (arrays first, the JSON that marks it finished last); its record."""
    cell = Cell.from_dict(result["cell"])
    if result.get("arrays"):
        with atomic_open(cell_path(out, cell, ".npz")) as fh:
            np.savez(fh, **result["arrays"])
    record = {k: v for k, v in result.items() if k not in ("arrays", "error")}
    record["metrics"] = {**result["metrics"], "cell_wall_s": result["wall_s"], "cell_cpu_s": result["cpu_s"]}
    write_json(cell_path(out, cell), record)
    return record


def interval(values: list[float]) -> dict[str, float]:
    """Mean and 95 % Student-t interval of the values (one value: no interval, NaN bounds)."""
    v = np.asarray(values, dtype=float)
    n, mean = len(v), float(v.mean())
    sd = float(v.std(ddof=1)) if n > 1 else math.nan
    half = float(stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n)) if n > 1 else math.nan
    return {"n": n, "mean": mean, "ci95_low": mean - half, "ci95_high": mean + half, "sd": sd}


def merge(cells: list[Cell], records: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (cell group, metric) over the finished seeds, in the grid's order."""
    groups: dict[str, list[tuple[Cell, dict[str, Any]]]] = defaultdict(list)
    for cell in cells:
        if cell.id in records:
            groups[cell.group].append((cell, records[cell.id]))
    rows = []
    for group, members in groups.items():
        names = sorted({m for _c, r in members for m in scalar_metrics(r["metrics"])})
        for metric in names:
            pairs = [(c.seed, r["metrics"][metric]) for c, r in members if metric in r["metrics"]]
            stats_ = interval([v for _s, v in pairs])
            rows.append(
                {
                    "kind": members[0][0].kind,
                    "group": group,
                    "params": dict(members[0][0].params),
                    "metric": metric,
                    **stats_,
                    "seeds": [s for s, _v in pairs],
                    "values": [v for _s, v in pairs],
                }
            )
    return rows


def write_tables(out: Path, rows: list[dict[str, Any]], summary: dict[str, Any]) -> list[Path]:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, CSV_FIELDS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({**row, "seeds": " ".join(map(str, row["seeds"]))})
    with atomic_open(out / "sweep.csv", "w") as fh:
        fh.write(buf.getvalue())
    write_json(out / "sweep.json", {**summary, "rows": rows})
    return [out / "sweep.csv", out / "sweep.json"]


def labels(rows: list[dict[str, Any]], kind: str) -> tuple[dict[str, str], str]:
    """({group: what sets it apart from the kind's other groups}, what they all share)."""
    params = {r["group"]: r["params"] for r in rows if r["kind"] == kind}
    keys = sorted({k for p in params.values() for k in p})
    varying = [k for k in keys if len({show(p.get(k)) for p in params.values()}) > 1]
    first = next(iter(params.values()))
    shared = " ".join(f"{k}={show(first[k])}" for k in keys if k not in varying and k in first)
    short = {g: " ".join(f"{k}={show(p.get(k))}" for k in varying) or kind for g, p in params.items()}
    return short, shared


def _fmt(row: dict[str, Any] | None) -> str:
    if row is None:
        return "-"
    if row["n"] < 2:
        return f"{row['mean']:.4g}"
    return f"{row['mean']:.4g} ± {row['ci95_high'] - row['mean']:.2g}"


def table(rows: list[dict[str, Any]]) -> str:
    """The main metrics per cell group, mean ± 95 % half-width over n seeds, one block per kind."""
    by = {(r["group"], r["metric"]): r for r in rows}
    lines = []
    for kind in dict.fromkeys(r["kind"] for r in rows):
        groups = list(dict.fromkeys(r["group"] for r in rows if r["kind"] == kind))
        metrics = [m for m in MAIN_METRICS.get(kind, ()) if any((g, m) in by for g in groups)]
        short, shared = labels(rows, kind)
        width = max(len(s) for s in short.values())
        lines.append(f"{kind}: {shared}")
        lines.append(f"  {'':{width}s}  {'n':>2s}  " + "  ".join(f"{m:>22s}" for m in metrics))
        for g in groups:
            n = max(r["n"] for r in rows if r["group"] == g)
            cols = "  ".join(f"{_fmt(by.get((g, m))):>22s}" for m in metrics)
            lines.append(f"  {short[g]:{width}s}  {n:2d}  {cols}")
        lines.append("")
    lines.append("(mean ± half-width of the 95 % Student-t interval over the seeds; every metric: sweep.csv)")
    return "\n".join(lines)
