"""softarm-sweep on the local process pool: the grid and its checks, the merge, and a resume
after an interrupt that runs only the cells not finished."""

from __future__ import annotations

import csv
import json
import logging
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from softarm_experiment import sweep_cli
from softarm_experiment.experiment import build_workspace, make_plant
from softarm_experiment.sweep_engine import LocalPool
from softarm_experiment.sweep_grid import Cell, expand, experiment_config

pytestmark = pytest.mark.unit

# seconds-sized cells: a tiny workspace, one short epoch, 2^5 RBF features
TINY = {"workspace_size": 40, "epochs": 1, "first_iterations": 5, "later_iterations": 2, "rbf_centers": 2}
GRID = {
    "seeds": [0, 1, 2],
    "experiment": {"methods": ["hindsight", "workspace-init"], "options": TINY},
    "workspace": {"options": {"workspace_size": 30}},
}


def no_benchmarks(name: str) -> dict:
    raise AssertionError(f"the grid has no {name} section")


def write_grid(path: Path, grid: dict) -> Path:
    path.write_text(json.dumps(grid))  # JSON is YAML
    return path


def test_grid_is_the_cross_product_with_stable_ids():
    cells = expand(GRID, no_benchmarks)
    assert len(cells) == 2 * 3 + 3
    assert len({c.group for c in cells}) == 3
    assert [c.id for c in cells] == [c.id for c in expand(GRID, no_benchmarks)]
    grid = {"seeds": "0-1", "experiment": {"arms": ["kinematic", "two-module"], "options": {**TINY, "epochs": [1, 2]}}}
    cells = expand(grid, no_benchmarks)
    assert len(cells) == 2 * 2 * 2
    two = [c for c in cells if dict(c.params)["arm"] == "two-module"][0]
    config = experiment_config(two)
    assert config.modules == 2 and config.hindsight and config.workspace_size == 40


BAD_GRIDS = {
    "unknown top key": ({"seeds": [0], "experimnet": {}}, "unknown key(s) experimnet"),
    "unknown section key": ({"experiment": {"method": ["cacla"]}}, "experiment: unknown key(s) method"),
    "unknown option": ({"experiment": {"options": {"epoch": 2}}}, "experiment.options: unknown key(s) epoch"),
    "unknown method": ({"experiment": {"methods": ["sgd"]}}, "experiment.methods: unknown sgd"),
    "unknown arm": ({"workspace": {"arms": ["octopus"]}}, "workspace.arms: unknown octopus"),
    "wrong type": ({"experiment": {"options": {"epochs": "two"}}}, "experiment.options.epochs: 'two' is not a int"),
    "refused value": ({"experiment": {"options": {"epochs": 0}}}, "epochs must be >= 1"),
    "twin without lock-in": ({"experiment": {"arms": ["twin"], "options": {"features": "exact"}}}, "lockin"),
    "empty axis": ({"experiment": {"options": {"epochs": []}}}, "an empty list gives no cell"),
    "no seed": ({"seeds": [], "experiment": {}}, "seeds: no seed given"),
    "seed twice": ({"seeds": [1, 1], "experiment": {}}, "lists a seed twice"),
    "empty grid": ({}, "the grid has no cell"),
    "bench_shapes not wired": ({"shapes": {}}, "bench_shapes cells are not wired in yet"),
}


@pytest.mark.parametrize("name", BAD_GRIDS)
def test_a_bad_grid_is_one_clear_error_and_writes_nothing(tmp_path, capsys, name):
    grid, message = BAD_GRIDS[name]
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_:
        sweep_cli.main([str(write_grid(tmp_path / "grid.yaml", grid)), "--out", str(out), "--no-progress"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "softarm-sweep: error: grid:" in err and message in err, err
    assert not out.exists()


def test_an_empty_grid_file_and_a_bad_set_are_refused(tmp_path, capsys):
    (tmp_path / "empty.yaml").write_text("")
    for argv in ([str(tmp_path / "empty.yaml")], ["--set", "epochs"], ["--set", "nosuch=1"]):
        with pytest.raises(SystemExit) as exit_:
            sweep_cli.main([*argv, "--out", str(tmp_path / "out")])
        assert exit_.value.code == 2
        assert "softarm-sweep: error: grid:" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_an_output_directory_that_cannot_be_written_is_refused(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    with pytest.raises(SystemExit) as exit_:
        sweep_cli.main([str(write_grid(tmp_path / "g.yaml", GRID)), "--out", str(blocker / "out")])
    assert exit_.value.code == 2
    assert f"--out {blocker / 'out'} is not writable" in capsys.readouterr().err
    assert blocker.read_text() == "not a directory"


def read_csv(path: Path) -> dict[tuple[str, str], dict[str, str]]:
    with open(path, newline="") as fh:
        return {(r["group"], r["metric"]): r for r in csv.DictReader(fh)}


def test_interrupted_sweep_resumes_without_redoing_cells_and_merges(tmp_path, monkeypatch, caplog):
    caplog.set_level(logging.INFO, logger="softarm-sweep")
    grid = write_grid(tmp_path / "grid.yaml", GRID)
    out = tmp_path / "out"
    argv = [str(grid), "--out", str(out), "--workers", "2", "--no-progress"]
    cells = expand(GRID, no_benchmarks)
    real_save, real_run = sweep_cli.save, LocalPool.run
    saved: list[str] = []

    def save_then_interrupt(out_dir, result):
        record = real_save(out_dir, result)
        saved.append(record["cell"]["kind"])
        if len(saved) == 3:
            raise KeyboardInterrupt  # Ctrl-C while the pool still has cells
        return record

    monkeypatch.setattr(sweep_cli, "save", save_then_interrupt)
    assert sweep_cli.main(argv) == 130
    finished = sorted(out.glob("cells/*.json"))
    assert len(finished) == 3
    assert not list(out.rglob("*.tmp")) and not (out / "sweep.csv").exists()
    stamps = {p: p.stat().st_mtime_ns for p in finished}

    submitted: list[str] = []

    def counting_run(self, todo, context):
        submitted.extend(c["kind"] + str(c["seed"]) for c in todo)
        yield from real_run(self, todo, context)

    monkeypatch.setattr(sweep_cli, "save", real_save)
    monkeypatch.setattr(LocalPool, "run", counting_run)
    assert sweep_cli.main(argv) == 0
    assert len(submitted) == len(cells) - 3  # only the unfinished cells ran
    assert {p: p.stat().st_mtime_ns for p in finished} == stamps  # the finished ones were not rewritten
    assert "3 finished already, 6 to run" in caplog.text

    submitted.clear()
    assert sweep_cli.main(argv) == 0  # all finished: nothing runs, the merge is written again
    assert submitted == []

    rows = read_csv(out / "sweep.csv")
    records = [json.loads(p.read_text()) for p in sorted(out.glob("cells/*.json"))]
    for group in {c.group for c in cells}:
        values = [r["metrics"] for r in records if c_group(r) == group]
        assert len(values) == 3
        metric = "repeatability_mean" if group.startswith("experiment") else "trials"
        v = np.array([m[metric] for m in values])
        row = rows[(group, metric)]
        half = stats.t.ppf(0.975, 2) * v.std(ddof=1) / np.sqrt(3)
        assert int(row["n"]) == 3 and row["seeds"] == "0 1 2"
        assert float(row["mean"]) == pytest.approx(v.mean())
        assert float(row["ci95_high"]) - float(row["mean"]) == pytest.approx(half, abs=1e-12)
    assert (out / "sweep_experiment.png").stat().st_size > 0 and (out / "sweep_workspace.png").stat().st_size > 0


def c_group(record: dict) -> str:
    return Cell.from_dict(record["cell"]).group


def test_a_workspace_cell_is_softarm_experiments_workspace(tmp_path):
    """The collection alone (e.g. the twin's, on the pool) draws what the experiment would draw."""
    grid = {"seeds": [4], "workspace": {"options": {"workspace_size": 25}}}
    assert (
        sweep_cli.main(
            [
                str(write_grid(tmp_path / "g.yaml", grid)),
                "--out",
                str(tmp_path),
                "--workers",
                "1",
                "--no-progress",
                "--no-plots",
            ]
        )
        == 0
    )
    (cell,) = expand(grid, no_benchmarks)
    arrays = np.load(tmp_path / "cells" / f"{cell.id}.npz")
    config = experiment_config(cell)
    rng = np.random.default_rng(4)
    ws = build_workspace(config, make_plant(config, rng), rng)
    np.testing.assert_array_equal(arrays["actions"], ws.actions)
    np.testing.assert_array_equal(arrays["features"], ws.features)
    np.testing.assert_array_equal(arrays["test"], ws.test)
