"""Smoke tests of the benchmark scripts (scripts, not packages): they start and write their figures."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TRANSFER = ROOT / "benchmarks" / "bench_transfer.py"

pytestmark = pytest.mark.unit


def test_bench_transfer_help() -> None:
    out = subprocess.run([sys.executable, str(TRANSFER), "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for option in ("--core", "--quick", "--targets", "--budget", "--plants", "--methods", "--seconds-per-trial"):
        assert option in out.stdout


def test_bench_transfer_core_tiny(tmp_path: Path) -> None:
    """Core mode on two plants, two methods, two targets, budget 3 (a small policy trained first)."""
    out = subprocess.run(
        [
            sys.executable,
            str(TRANSFER),
            "--core",
            "--quick",
            "--targets",
            "2",
            "--budget",
            "3",
            "--plants",
            "nominal,mismatched",
            "--methods",
            "cacla,broyden",
            "--policy",
            str(tmp_path / "policy" / "policy.npz"),
            "--out",
            str(tmp_path / "out"),
            "--train-args",
            "--quick --workspace-size 100 --epochs 1 --first-iterations 30 --later-iterations 5",
        ],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    data = json.loads((tmp_path / "out" / "transfer.json").read_text())
    assert (tmp_path / "out" / "transfer.png").stat().st_size > 0
    assert data["mode"] == "core" and data["budget"] == 3 and data["tolerance"] == 0.03
    for plant in ("nominal", "mismatched"):
        for method in ("cacla", "broyden"):
            row = data["plants"][plant][method]
            assert row["targets"] == 2 and len(row["trials"]) == 2
            assert all(1 <= t <= 4 for t in row["trials"])  # budget + 1 = not reached
            assert row["max_trials"] >= row["median_trials"] >= 1
            assert row["total_arm_trials"] == row["learn_trials"] >= 2
            assert row["zero_shot_mean"] > 0
