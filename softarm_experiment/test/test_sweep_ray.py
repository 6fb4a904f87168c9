"""softarm-sweep on a Ray cluster: a local cluster (started once for the module, in a process of
its own, as `ray start` would) runs a small grid that merges like the pool's; an address where no
cluster answers is one clear error within the bounded wait, and nothing is written."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from softarm_experiment import sweep_cli
from softarm_experiment.sweep_cells import run_cell
from softarm_experiment.sweep_engine import check_answers
from softarm_experiment.sweep_grid import Cell, expand

pytestmark = pytest.mark.unit

REPO = Path(__file__).resolve().parents[2]
TINY = {"workspace_size": 40, "epochs": 1, "first_iterations": 5, "later_iterations": 2, "rbf_centers": 2}
GRID = {"seeds": [0, 1], "experiment": {"methods": ["hindsight", "workspace-init"], "options": TINY}}
START_TIMEOUT_S = 180.0  # Ray's start on a loaded 2-core machine
# The cluster lives until its stdin closes, then shuts itself down (its processes are its own).
CLUSTER = """
import sys, ray
ctx = ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=80 * 1024**2)
print(ctx.address_info["gcs_address"], flush=True)
sys.stdin.read()
ray.shutdown()
"""


@pytest.fixture(scope="module")
def ray_address():
    pytest.importorskip("ray")
    # Ray's workers import the cell code: the packages' sources, as pytest.ini's pythonpath has them.
    sources = [str(p.parent) for p in sorted(REPO.glob("softarm_*/package.xml"))]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([*sources, os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen(
        [sys.executable, "-c", CLUSTER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env
    )
    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(START_TIMEOUT_S)
    try:
        assert line and line[0].strip(), f"no Ray cluster within {START_TIMEOUT_S:g} s (exit {proc.poll()})"
        yield line[0].strip()
    finally:
        proc.stdin.close()
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.terminate()
            proc.wait(10)


def test_a_small_grid_runs_on_a_ray_cluster_and_merges(ray_address, tmp_path):
    grid = tmp_path / "grid.yaml"
    grid.write_text(json.dumps(GRID))
    out = tmp_path / "out"
    argv = [str(grid), "--out", str(out), "--ray-address", ray_address, "--no-progress", "--no-plots"]
    assert sweep_cli.main(argv) == 0
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["this_run"]["engine"] == "ray" and summary["this_run"]["workers"] == 2
    assert summary["finished"] == summary["cells"] == 4
    cells = expand(GRID, lambda name: {})
    groups = {c.group for c in cells}
    rows = {(r["group"], r["metric"]): r for r in summary["rows"]}
    for group in groups:
        row = rows[(group, "repeatability_mean")]
        assert row["n"] == 2 and row["seeds"] == [0, 1]
        assert row["ci95_low"] <= row["mean"] <= row["ci95_high"]
    # the cluster computed what this process computes for the same cell
    cell: Cell = cells[0]
    record = json.loads((out / "cells" / f"{cell.id}.json").read_text())
    local = run_cell(cell.to_dict(), {"benchmarks": "", "cache": "", "timeout_s": None})
    assert record["metrics"]["repeatability_mean"] == local["metrics"]["repeatability_mean"]
    assert record["pid"] != os.getpid()


def test_a_ray_address_where_nothing_listens_is_refused_at_once(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    grid = tmp_path / "grid.yaml"
    grid.write_text(json.dumps(GRID))
    with pytest.raises(SystemExit) as exit_:
        sweep_cli.main([str(grid), "--out", str(tmp_path / "out"), "--ray-address", f"127.0.0.1:{port}"])
    assert exit_.value.code == 2
    assert f"no Ray cluster answers at 127.0.0.1:{port}" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_ray_address_that_accepts_but_never_answers_is_refused_after_the_bounded_wait(tmp_path, capsys):
    """A port that accepts TCP but is no Ray cluster (ray.init alone would retry for minutes)."""
    grid = tmp_path / "grid.yaml"
    grid.write_text(json.dumps(GRID))
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)  # never accepts: connections wait in the backlog, unanswered
        address = f"127.0.0.1:{silent.getsockname()[1]}"
        argv = [str(grid), "--out", str(tmp_path / "out"), "--ray-address", address, "--connect-timeout", "1"]
        with pytest.raises(SystemExit) as exit_:
            sweep_cli.main(argv)
    assert exit_.value.code == 2
    assert f"{address} accepts connections but no Ray cluster answered within 1 s" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_the_probe_knows_a_ray_cluster(ray_address):
    check_answers(ray_address, 10.0)  # the cluster's GCS answers the gRPC opening
