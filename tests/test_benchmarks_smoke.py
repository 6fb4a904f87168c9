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


RELIABILITY = ROOT / "benchmarks" / "bench_reliability.py"


def _benchmark_modules() -> None:
    """The benchmarks' helper modules import as bench_reliability imports them (its directory first)."""
    if str(ROOT / "benchmarks") not in sys.path:
        sys.path.insert(0, str(ROOT / "benchmarks"))


def test_bench_reliability_help() -> None:
    out = subprocess.run([sys.executable, str(RELIABILITY), "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for option in ("--soak-s", "--save-kills", "--cpg-kills", "--hog", "--json", "--timeout"):
        assert option in out.stdout


def test_cpu_hog_spins_and_stops() -> None:
    """--hog's processes: they run while the hog is held and are gone after it; the load is sampled."""
    _benchmark_modules()
    from cpu_hog import CpuHog, LoadSampler

    sampler = LoadSampler(interval_s=0.05).start()
    with CpuHog(2) as hog:
        procs = list(hog.procs)
        assert len(procs) == 2 and all(p.poll() is None for p in procs)
    assert all(p.poll() is not None for p in procs) and not hog.procs
    load = sampler.stop()
    assert load["samples"] >= 1 and load["min"] <= load["median"] <= load["max"]


def test_reliability_tally_counts_and_reasons() -> None:
    """A refusal without a reason counts as unexplained, and the table shows every column."""
    _benchmark_modules()
    from reliability_tally import COLUMNS, Tally, table

    t = Tally("inputs", expect_refusal=True)
    t.answer("nan", True, "refused: target must be finite numbers, got amplitude_x=nan")
    t.answer("bare", True, "refused: ")
    t.answer("ok", False, "reproduced: error 0.003")
    t.unanswered("slow", hung=True)
    assert (t.tried, t.refused, t.accepted, t.hung, t.unexplained) == (4, 2, 1, 1, 1)
    assert any(e.startswith("ACCEPTED ok") for e in t.examples)
    assert sorted(f.split(":")[1].split()[0] for f in t.failures()) == ["hung", "unexplained"]
    text = table([t, Tally("kills", bogus=0)])
    assert text.count("\n") == 4 and all(c.replace("_", " ") in text for c in COLUMNS)
    assert "| kills | 0 | 0 | 0 | 0 | 0 | 0 | 0 | – | – | 0 |" in text


def test_foreign_files_are_fingerprinted_without_opening(tmp_path: Path) -> None:
    """The save_file targets of the bench: a FIFO is looked at without opening it (that would block)."""
    _benchmark_modules()
    from bad_policies import SPARSE_BYTES, directory_fingerprint, fingerprint, foreign_files

    workspace = tmp_path / "ws.npz"
    workspace.write_bytes(b"workspace")
    pdir = tmp_path / "p"
    pdir.mkdir()
    files = foreign_files(pdir, workspace)
    assert files["8 GiB sparse"].stat().st_size == SPARSE_BYTES
    before = directory_fingerprint(pdir, set())
    assert set(before) == {"workspace.npz", "fifo.npz", "sparse.npz"}
    files["a FIFO"].unlink()
    assert fingerprint(files["a FIFO"]) is None and directory_fingerprint(pdir, set()) != before
