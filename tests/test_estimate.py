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


def test_a_metric_that_is_nan_on_every_case_is_refused_not_estimated_as_zero(spec):
    """A gauge of the 3-DOF plant and V3 of ILOS are NaN on every case, which never exceeds a
    threshold: without the refusal the estimate reads P = 0 with an interval (tested: the metric
    really is NaN there, so the refusal is not a guess)."""
    for metric in ("max_depth_err", "t_fin_limit"):
        with pytest.raises(InvalidInput, match=f"{metric} is NaN on every case of yang-li-2016"):
            estimate.EstimateConfig(metric, 1.0, 2000).validate(spec)
    ilos = spec_mod.parse(tomllib.loads(SPEC.replace("[sim]", '[system]\ncontroller = "ilos"\n[sim]')))
    with pytest.raises(InvalidInput, match="max_V3_rise is NaN on every case of ilos: .* Lyapunov"):
        estimate.EstimateConfig("max_V3_rise", 1e-3, 2000).validate(ilos)
    estimate.EstimateConfig("max_V3_rise", 1e-3, 2000).validate(spec)  # the paper's law has V3
    remus = spec_mod.parse(tomllib.loads(SPEC.replace("[sim]", '[system]\nplant = "remus100"\n[sim]')))
    estimate.EstimateConfig("max_depth_err", 1.0, 2000).validate(remus)  # REMUS has the gauges
    rows = estimate.monte_carlo(ilos, "max_V3_rise", 1e-3, 4)["samples"]
    assert rows["max_V3_rise"].isna().all()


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


# --- calibration over many seeds against the known probability (tests that bite) -----------------


def _calibration(spec, seeds, budget=2000):
    """Cross-entropy estimates of P_TRUE from independent seeds: the point estimates, the stated
    standard errors, the stated 95% intervals' ends, and how many seeds were reported degenerate
    (no interval)."""
    p, se, lo, hi, degenerate = [], [], [], [], 0
    for seed in seeds:
        r = estimate.estimate(spec, estimate.EstimateConfig("tail_pos_err", THRESHOLD, budget, seed=seed))
        if r["degenerate"]:
            degenerate += 1
            continue
        p.append(r["p"])
        se.append(r["std_error"])
        lo.append(r["ci_low"])
        hi.append(r["ci_high"])
    return np.array(p), np.array(se), np.array(lo), np.array(hi), degenerate


def _assert_calibrated(p, se, lo, hi, degenerate, truth, seeds):
    """The stated 95% interval covers ``truth`` in a share of the seeds that a Binomial(n, 0.95)
    count allows (two-sided, 0.1% each side: a loosened interval covers every seed, a biased or
    overconfident one too few), the mean of the point estimates is within 10% of the truth (its
    own spread over the seeds is about 1.3%), and the stated standard error is the spread of the
    estimates over the seeds (within 0.7..1.4x)."""
    from scipy import stats

    n = len(p)
    assert degenerate <= 0.03 * seeds  # about 0.4% of seeds measured (weights of 1/200 and 1/250)
    hits = int(np.sum((lo <= truth) & (truth <= hi)))
    low, high = stats.binom.ppf(0.001, n, 0.95), stats.binom.isf(0.001, n, 0.95)
    assert low <= hits <= high, f"the 95% interval covered the truth in {hits} of {n} seeds"
    bias = p.mean() / truth - 1
    assert abs(bias) < 0.10, f"mean estimate {p.mean():.4g} against {truth:.4g}: bias {bias:+.1%}"
    spread = se.mean() / p.std(ddof=1)
    assert 0.7 < spread < 1.4, f"stated standard error / spread of the estimates = {spread:.3g}"


def test_calibration_over_seeds_against_an_input_that_decides_the_event(spec, monkeypatch):
    """The estimator alone (proposal, log-weights with the truncated proposal's normaliser,
    interval) over 150 seeds: the metric is the exact function of the drawn current that
    test_the_truth_is_what_the_exact_bound_says checks on the engine, ``GAIN V_C``, so
    P(metric > THRESHOLD) = P(V_C > 0.4995) = 1e-3 exactly. Measured over 500 seeds: coverage
    94.4%, bias -0.1%, standard error / spread 1.0; dropping the truncation from the log-weights
    gives coverage 58% and bias +36%."""
    monkeypatch.setattr(
        estimate, "_simulate", lambda spec, x, metric, start: GAIN * x["V_C"].to_numpy(np.float64)
    )
    seeds = range(150)
    _assert_calibrated(*_calibration(spec, seeds), truth=P_TRUE, seeds=len(seeds))


@pytest.mark.slow
def test_calibration_over_seeds_on_the_engine(spec):
    """The same on the engine (200 seeds, about a minute). Its tail error is GAIN V_C to within
    1e-4 relative, direction by direction, which moves the threshold in V_C by as much as a few
    1e-5 m/s and so P by a few percent: the truth is the engine's, recomputed from 64 directions
    (the tail error is linear in V_C near the threshold: P = mean over beta of
    P(V_C > THRESHOLD / g(beta)), g = tail error / V_C at V_C = 0.4995)."""
    import pandas as pd

    from auvjax.sim import engine

    beta = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    cases = pd.DataFrame({"V_C": np.full(64, V_STAR), "beta_C": beta})
    table, _ = engine.run(cases, spec.base, spec.sim, spec.engine_system())
    g = table["tail_pos_err"].to_numpy() / V_STAR
    truth = float(np.mean(np.clip((0.5 - THRESHOLD / g) / 0.5, 0, 1)))
    assert truth == pytest.approx(P_TRUE, rel=0.05)
    seeds = range(1000, 1200)
    _assert_calibrated(*_calibration(spec, seeds), truth=truth, seeds=len(seeds))
