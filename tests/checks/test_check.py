"""The CI check of Theorem 1: a seeded bounded run, and proof that it can fail."""

import json
import subprocess
import sys

import pandas as pd
import pytest

from auvjax.studies import check


def run(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "auvjax", "check", *args], capture_output=True, text=True, timeout=timeout
    )


def test_seeded_check_finds_no_counterexample(tmp_path):
    res = run("--samples", "256", "--seed", "7", "--out", str(tmp_path))
    assert res.returncode == 0, res.stdout + res.stderr
    report = json.loads((tmp_path / "check.json").read_text())
    assert report["n_cases"] == 256 and report["counterexamples"] == []
    assert report["undecided"] < 0.2 * 256  # most cases are judged on every claim
    assert 0 < report["max_tail_over_lyapunov_bound"] < 1
    assert 0 <= report["conservatism"]["share"] <= 1 and report["conservatism"]["violating_gain_sets"] == 128
    assert (tmp_path / "worst_case.png").stat().st_size > 10_000


def test_the_check_fails_on_a_planted_unstable_controller(tmp_path):
    planted = tmp_path / "gains.csv"
    pd.DataFrame(
        {
            "k1": [1.0, 1.0, 1.0],
            "k2": [1.59, 1.59, 1.59],
            "k3": [3.0, -1.0, 3.0],
            "k4": [2.0, 2.0, -0.5],
            "r_d": 0.4,
        }
    ).to_csv(planted, index=False)
    res = run("--gains", str(planted), "--out", str(tmp_path))
    assert res.returncode == 1 and "COUNTEREXAMPLES: 2" in res.stderr
    report = json.loads((tmp_path / "check.json").read_text())
    bad = report["counterexamples"]
    assert [c["inputs"]["k3"] for c in bad] == [-1.0, 3.0]
    assert all("bounded" in c["failed"] for c in bad)
    # a reproducer has everything needed to rerun the case
    assert set(bad[0]["inputs"]) >= {"k1", "k2", "k3", "k4", "r_d", "x0", "psi0", "V_C", "beta_C"}
    assert bad[0]["seed"] == report["config"]["seed"] and bad[0]["sim"]["dt"] > 0


def test_the_check_catches_a_bound_that_is_too_small(monkeypatch):
    """Plant a Lyapunov bound ten times too small: the bound claim must then fail."""
    cfg = check.CheckConfig(samples=64, seed=1, vc_max=0.5)
    report, _ = check.run_check(cfg)
    assert report["counterexamples"] == []
    true_bound = check.theorem.lyapunov_bound
    monkeypatch.setattr(check.theorem, "lyapunov_bound", lambda *a: 0.1 * true_bound(*a))
    report, _ = check.run_check(cfg)
    assert report["claims"]["within_lyapunov_bound"] > 0
    assert all(c["failed"] == ["within_lyapunov_bound"] for c in report["counterexamples"])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--samples", "0"], "--samples must be >= 1"),
        (["--vc-max", "-1"], "--vc-max must be"),
        (["--gains", "nope.csv"], "cannot read --gains"),
    ],
)
def test_bad_check_input(args, message, tmp_path):
    res = run(*args, "--out", str(tmp_path))
    assert res.returncode == 2 and message in res.stderr and len(res.stderr.strip().splitlines()) == 1
