"""The benchmark scripts run and write what they promise (tiny budgets)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run(*args: str) -> str:
    result = subprocess.run([sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result.stdout


def test_smoke_math():
    out = run("benchmarks.smoke_math", "--iterations", "20", "--dim", "5")
    assert "vbppe" in out and "ephe_rw" in out


def test_train_main_job(tmp_path):
    out = run("benchmarks.train", "--iterations", "2", "--print-every", "1", "--output", str(tmp_path))
    assert "ensemble policy u*" in out and "mean-parameter policy" in out
    assert (tmp_path / "vbppe_pendulum_seed0.zip").exists()


def test_paper_experiment_smoke(tmp_path):
    pytest.importorskip("matplotlib")
    args = ["benchmarks.paper", "--iterations", "3", "--eval-every", "2", "--max-seeds", "1", "--workers", "1"]
    out = run(*args, "--output", str(tmp_path))
    assert "Table I" in out and "Table II" in out
    for name in ("vbppe_seed0.csv", "ephe_rw_seed0.csv", "vbppe_printed_seed0.csv"):
        assert (tmp_path / "curves" / name).exists()
    assert (tmp_path / "fig1_reward.png").exists() and (tmp_path / "fig2_entropy.png").exists()
    # A rerun skips what finished and only rebuilds the report.
    assert "0 runs to do" in run(*args, "--output", str(tmp_path))
