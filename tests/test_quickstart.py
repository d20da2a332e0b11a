"""The README's quick start as written: ``make run`` reproduces the paper and runs the default
sweep into ``out/``, and leaves the committed ``results/`` and ``git status`` as they were."""

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).parents[1]


def git_status() -> str:
    return subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=all"], cwd=ROOT, capture_output=True, text=True
    ).stdout


def test_make_run_writes_out_and_leaves_git_status_as_it_was():
    if not (ROOT / ".venv" / ".runtime").exists() or shutil.which("make") is None:
        pytest.skip("needs the .venv that make builds (make test does)")
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    readme = (ROOT / "README.md").read_text()
    assert "make run " in readme and "make test " in readme  # the two quick-start commands
    before = git_status()
    res = subprocess.run(["make", "run"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    assert git_status() == before
    paper = ROOT / "out" / "paper"
    assert {"fig3_trajectory.png", "summary.json", "timeseries.csv"} <= {p.name for p in paper.iterdir()}
    table = pd.read_parquet(ROOT / "out" / "default" / "results.parquet")
    assert len(table) == 126_000 and (table["case"].to_numpy() == np.arange(126_000)).all()
