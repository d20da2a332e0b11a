"""Rare failure probabilities: cross-entropy importance sampling against an exact truth and
against plain Monte Carlo on the same budget; degenerate cases said to be degenerate."""

import json
import tomllib

import numpy as np
import pytest
from conftest import auvjax_together

from auvjax.studies import estimate
from auvjax.studies import spec as spec_mod
from auvjax.systems import theorem
from auvjax.systems.params import Gains
from auvjax.systems.schema import InvalidInput

# the paper's loop from the paper's initial state, float64, a tail window of a period: once the
# heading has converged the worst tail error is the exact ISS gain times V_C whatever the
# direction (theorem.analytic_bound), so P(tail_pos_err > gain v) = P(V_C > v) = (0.5 - v) / 0.5
SPEC = """
name = "rare"
[sim]
t_final = 36.0
dt = 0.1
dtype = "float64"
tail = 16.0
guard_samples = 0
[random]
samples = 1
seed = 0
V_C = { uniform = [0.0, 0.5] }
beta_C = { uniform = [0.0, 6.283185307179586] }
"""
GAIN = float(theorem.analytic_bound(Gains.tied(), 0.4, 1.0))
V_STAR = 0.4995
THRESHOLD = GAIN * V_STAR
P_TRUE = (0.5 - V_STAR) / 0.5  # 1e-3


@pytest.fixture(scope="module")
def spec():
    return spec_mod.parse(tomllib.loads(SPEC))


def test_the_truth_is_what_the_exact_bound_says(spec):
    # the premise of the truth, checked on the engine: tail error = gain x V_C in every direction
    from auvjax.sim import engine

    cases = __import__("pandas").DataFrame({"V_C": [0.3, 0.45, 0.45], "beta_C": [0.0, 1.0, 4.0]})
    table, _ = engine.run(cases, spec.base, spec.sim, spec.engine_system())
    np.testing.assert_allclose(table["tail_pos_err"], GAIN * cases["V_C"], rtol=2e-4)


def test_cross_entropy_meets_the_truth_with_ten_times_fewer_simulations(spec):
    r = estimate.estimate(spec, estimate.EstimateConfig("tail_pos_err", THRESHOLD, 2000, seed=1))
    assert r["degenerate"] is None and r["ci_low"] <= P_TRUE <= r["ci_high"]
    assert (r["ci_high"] - r["ci_low"]) / 2 < 0.5 * P_TRUE  # a usable interval on 2,000 runs
    # as precise as plain Monte Carlo with more than 10x the simulations
    assert r["mc_equivalent_simulations"] > 10 * r["n_simulations"]
    assert r["proposal"]["V_C"]["mean"] > 0.45  # the proposal moved to the failures ...
    assert r["proposal"]["beta_C"]["std"] > 1.0  # ... and left the direction, which does not matter, spread
    mc = estimate.estimate(
        spec, estimate.EstimateConfig("tail_pos_err", THRESHOLD, 2000, seed=1, method="mc")
    )
    assert mc["ci_low"] <= P_TRUE <= mc["ci_high"] and mc["interval"].startswith("exact")
    assert mc["ci_high"] - mc["ci_low"] > 3 * (r["ci_high"] - r["ci_low"])


def test_no_failure_is_degenerate_never_a_tight_zero(spec):
    # the budgets of the test above: its compiled batches (200 and 1,000 for cross-entropy, 2,000
    # for Monte Carlo) serve
    r = estimate.estimate(spec, estimate.EstimateConfig("tail_pos_err", 100.0, 2000, seed=2))
    assert r["p"] is None and r["ci_low"] is None and r["ci_high"] is None and "no failure" in r["degenerate"]
    mc = estimate.estimate(spec, estimate.EstimateConfig("tail_pos_err", 100.0, 2000, seed=2, method="mc"))
    assert mc["p"] == 0 and mc["ci_high"] == pytest.approx(1 - 0.025 ** (1 / 2000)) and mc["degenerate"]


def test_bad_estimates_are_refused(spec):
    grid = spec_mod.parse(tomllib.loads(SPEC + "[grid]\nk1 = { values = [1.0, 2.0] }\n"))
    with pytest.raises(InvalidInput, match="the \\[grid\\] varies k1"):
        estimate.estimate(grid, estimate.EstimateConfig("tail_pos_err", 1.0, 2000))
    with pytest.raises(InvalidInput, match="metric must be one of"):
        estimate.estimate(spec, estimate.EstimateConfig("nope", 1.0, 2000))
    with pytest.raises(InvalidInput, match="at least 1000"):
        estimate.estimate(spec, estimate.EstimateConfig("tail_pos_err", 1.0, 500))


def test_the_cli_writes_the_estimate_and_refuses_bad_flags(tmp_path):
    path = tmp_path / "rare.toml"
    path.write_text(SPEC)
    cmd = ["estimate", path, "--metric", "tail_pos_err"]
    flags = ["--threshold", str(THRESHOLD), "--budget", "1000", "--out", tmp_path / "o"]
    bad = ((["--threshold", "nan"], "--threshold must be a finite number"),
           (["--threshold", "1", "--method", "is"], "invalid choice"),
           (["--threshold", "1", "--budget", "0"], "--budget must be between 1 and"))  # fmt: skip
    # the four side by side (conftest.auvjax_together), each refusal with an output folder of its own
    res, *refused = auvjax_together(
        [[*cmd, *flags], *([*cmd, *f, "--out", tmp_path / f"b{i}"] for i, (f, _) in enumerate(bad))]
    )
    assert res.returncode == 0, res.stderr
    out = json.loads((tmp_path / "o" / "estimate.json").read_text())
    assert {"p", "ci_low", "ci_high", "n_simulations", "method", "metric", "threshold", "ess"} <= set(out)
    assert out["n_simulations"] == 1000 and (tmp_path / "o" / "estimate.png").stat().st_size > 20_000
    for (_, message), res in zip(bad, refused, strict=True):
        assert res.returncode == 2 and message in res.stderr and len(res.stderr.strip().splitlines()) == 1
