"""Every sampled number in a figure's CSV carries what it licenses: exact intervals on success
rates, distribution-free ones on quantiles, maxima called lower bounds (issue 12)."""

import tomllib

import numpy as np
import pandas as pd
import pytest

from auvjax.studies import confidence, figures, sweep
from auvjax.studies import spec as spec_mod


def test_vectorised_intervals_are_binomtests_exact_ones():
    rng = np.random.default_rng(0)
    n = rng.integers(1, 400, 200)
    k = rng.integers(0, n + 1)
    k[:3], n[:3] = [0, 7, 5], [5, 7, 5]  # the ends: none, all
    low, high = confidence.intervals(k, n, 0.95)
    for i in range(len(n)):
        np.testing.assert_allclose(
            (low[i], high[i]), confidence.interval(k[i], n[i], 0.95), rtol=1e-9, atol=1e-12
        )
    assert np.isnan(confidence.intervals([0], [0])[0]).all()


def test_the_quantile_interval_has_its_ranks_and_its_coverage():
    # n = 10, the median: the order statistics 2 and 9 (coverage 97.9%, a textbook table)
    assert confidence.quantile_interval(np.arange(10.0, 0.0, -1.0), 0.5) == (2.0, 9.0)
    # too few cases for an upper rank of the 0.99 quantile: unbounded above, not a made-up number
    assert confidence.quantile_interval([1.0, 2.0, 3.0], 0.99)[1] == np.inf
    # coverage over repeated samples of a known distribution: at least 95% (binomial sd 0.5%)
    rng = np.random.default_rng(1)
    for q in (0.5, 0.9):
        hits = [
            lo <= q <= hi
            for lo, hi in (confidence.quantile_interval(rng.uniform(size=60), q) for _ in range(2000))
        ]
        assert np.mean(hits) >= 0.95 - 3 * np.sqrt(0.95 * 0.05 / 2000)
    # infinite values (cases not ok) are values: the interval may reach inf
    assert confidence.quantile_interval([1.0] * 5 + [np.inf] * 5, 0.9)[1] == np.inf


SPEC = """
name = "ci"
[sim]
t_final = 20.0
dt = 0.05
tail = 16.0
settle_tol = 0.6
guard_samples = 0
[grid]
V_C = { values = [0.0, 0.2, 0.4] }
k1 = { values = [0.5, 2.0] }
[random]
samples = 10
seed = 4
x0 = { uniform = [-4.0, 10.0] }
psi0 = { uniform = [-3.0, 3.0] }
[[plot]]
kind = "heatmap"
x = "V_C"
y = "k1"
metric = "success"
reduce = "mean"
[[plot]]
kind = "line"
x = "V_C"
metric = "tail_pos_err"
reduce = "quantile"
q = 0.9
[[plot]]
kind = "line"
x = "V_C"
metric = "tail_pos_err"
reduce = "max"
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ci")
    spec = spec_mod.parse(tomllib.loads(SPEC))
    sweep.run_sweep(spec, out, progress=False)
    return out, pd.read_parquet(out / "results.parquet")


def test_success_rates_carry_exact_intervals_recomputed_from_the_cases(run):
    out, table = run
    csv = pd.read_csv(out / "heatmap_success_mean_V_C_k1.csv")
    assert list(csv.columns) == ["V_C", "k1", "success_mean", "n", "ci_low", "ci_high"]
    for _, row in csv.iterrows():
        cell = table[(table["V_C"] == row["V_C"]) & (table["k1"] == row["k1"])]
        k, n = int(cell["success"].sum()), len(cell)
        assert row["n"] == n == 10 and row["success_mean"] == pytest.approx(k / n)
        assert (row["ci_low"], row["ci_high"]) == pytest.approx(confidence.interval(k, n), abs=1e-6)
    assert 0 < csv["success_mean"].mean() < 1  # some cells succeed, some do not: not vacuous


def test_quantiles_carry_order_statistic_intervals_and_maxima_only_counts(run):
    out, table = run
    csv = pd.read_csv(out / "line_tail_pos_err_quantile_V_C.csv")
    for _, row in csv.iterrows():
        values = table.loc[table["V_C"] == row["V_C"], "tail_pos_err"].to_numpy()
        lo, hi = confidence.quantile_interval(values, 0.9)
        assert row["n"] == len(values) == 20
        assert (row["ci_low"], row["ci_high"]) == pytest.approx((lo, hi), rel=1e-5)
        assert lo <= row["tail_pos_err_quantile"] <= hi
    maxima = pd.read_csv(out / "line_tail_pos_err_max_V_C.csv")
    assert list(maxima.columns) == ["V_C", "tail_pos_err_max", "n"]


def test_the_figures_say_what_their_numbers_license(run):
    out, table = run
    spec = spec_mod.parse(tomllib.loads(SPEC))
    from auvjax.sim.store import Results
    from auvjax.viz import plots

    source = spec_mod.SpecCases(spec)
    results = Results([out / "results.parquet"])
    heat, quant, top = spec.plots
    values, n, _, stats = figures.plot_values(spec, heat, results, source, ["V_C", "k1"], with_stats=True)
    wide = stats["ci_high"] - stats["ci_low"] > figures.CI_WIDE
    # ten cases per cell: every interval is wider than 0.2 (at least 0.31), said once, not dotted
    assert wide.all()
    fig, _ = plots.heatmap(values, "V_C", "k1", "success", "rate", 10, uncertain=wide, uncertain_note="w")
    assert "every cell has a w (10 cases per cell)" in fig._suptitle.get_text()
    some = wide & (values.index.get_level_values("V_C") > 0)
    fig, _ = plots.heatmap(values, "V_C", "k1", "success", "rate", 10, uncertain=some, uncertain_note="w")
    assert f"dots: {int(some.sum())} cells with a w" in fig._suptitle.get_text() and 0 < some.sum() < len(
        some
    )
    values, *_ = figures.plot_values(spec, top, results, source, ["V_C"])
    fig, ax = plots.line(values, "V_C", "tail_pos_err", "max", 20)
    assert "max: the largest sampled value, a lower bound of the true one" in ax.get_title()


def test_the_overall_success_rate_has_an_interval_only_when_its_cases_are_a_sample(run, tmp_path):
    import json

    out, _ = run
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["success_rate_ci"] is None and "average over the [grid]" in meta["success_rate_is"]
    sample = SPEC.replace("[grid]\nV_C = { values = [0.0, 0.2, 0.4] }\nk1 = { values = [0.5, 2.0] }\n", "")
    sample = sample.replace("samples = 10", "samples = 40").replace("[sim]", "[base]\nV_C = 0.1\n[sim]")
    spec = spec_mod.parse(tomllib.loads(sample.split("[[plot]]")[0]))
    meta = sweep.run_sweep(spec, tmp_path / "s", progress=False)
    table = pd.read_parquet(tmp_path / "s" / "results.parquet")
    k, n = int(table["success"].sum()), len(table)
    assert n == 40 and 0 < k < n
    assert meta["success_rate_ci"] == pytest.approx(list(confidence.interval(k, n)), abs=1e-12)
    assert "40 i.i.d. cases" in meta["success_rate_is"]


# --- the check's guarantee against planted failure rates (tests that bite) -----------------------

#: Per claim, the planted probability that a judged case violates it.
PLANTED = {"bounded": 0.01, "converges": 0.05, "within_lyapunov_bound": 0.03, "V3_nonincreasing": 0.007}


def _planted_table(rng, n=400):
    """A check's table of ``n`` cases: V_C = 0 in every 4th, undecided every 10th, the tail window
    short of a period every 5th, no V3 reported (a law without one) every 8th (fixed, so each
    claim is judged on a known number of cases), and each claim violated i.i.d. with its PLANTED
    probability where it is judged; where it is not judged, violated half the time (so that
    counting those cases would show)."""
    i = np.arange(n)
    t = pd.DataFrame(
        {"V_C": np.where(i % 4 == 0, 0.0, 0.3), "decided": i % 10 != 9, "covers_period": i % 5 != 4}
    )
    t["max_V3_rise"] = np.where(i % 8 == 7, np.nan, 0.0)
    t["reports_v3"] = i % 8 != 7  # (as check.evaluate records it per case)
    zero = t["V_C"].to_numpy() == 0
    judged = {
        "bounded": np.ones(n, bool),
        "converges": t["decided"].to_numpy() & zero,
        "within_lyapunov_bound": t["decided"].to_numpy() & t["covers_period"].to_numpy() & ~zero,
        "V3_nonincreasing": i % 8 != 7,
    }
    for claim, p in PLANTED.items():
        t[claim] = np.where(judged[claim], rng.random(n) >= p, rng.random(n) >= 0.5)
    return t, judged


def test_the_checks_guarantee_covers_a_planted_failure_rate_at_its_stated_confidence():
    """With a planted violation probability p per claim, the guarantee's epsilon is at least p in
    the share of repetitions its confidence states: each claim's bound is the one-sided exact
    (Clopper-Pearson) upper bound at 1 - (1 - confidence)/4 (Bonferroni over the four claims),
    computed here as the Beta quantile ``B^-1(level; k + 1, n - k)``, whose coverage at p is
    exactly P(K >= k_min) for K ~ Binomial(n, p), k_min the fewest violations whose bound reaches
    p: at least the level (0.90 here, confidence 0.6, chosen so that coverage is not ~1 and a
    looser or tighter bound shows). Over 400 repetitions each claim's count of covering bounds
    lies in the two-sided 0.1% binomial band around that exact coverage."""
    from scipy import stats

    from auvjax.studies import check

    cfg = check.CheckConfig(confidence=0.6)
    level = 1 - (1 - 0.6) / 4
    rng = np.random.default_rng(2016)
    reps = 400
    covered = dict.fromkeys(PLANTED, 0)
    for _ in range(reps):
        table, judged = _planted_table(rng)
        g = check.guarantee(table, cfg)
        assert g["per_claim_confidence"] == pytest.approx(level, rel=1e-12)
        for claim, p in PLANTED.items():
            n = int(judged[claim].sum())
            k = int((~table[claim].to_numpy() & judged[claim]).sum())
            bound = 1.0 if k == n else stats.beta.ppf(level, k + 1, n - k)
            got = g["claims"][claim]
            assert (got["n_cases"], got["counterexamples"]) == (n, k)
            assert got["epsilon"] == pytest.approx(bound, rel=1e-9), (claim, k, n)
            covered[claim] += got["epsilon"] >= p
    for claim, p in PLANTED.items():
        n = int(judged[claim].sum())
        ks = np.arange(n + 1)
        bounds = np.where(ks < n, stats.beta.ppf(level, ks + 1, np.maximum(n - ks, 1)), 1.0)
        exact = stats.binom.sf(ks[bounds >= p].min() - 1, n, p)
        assert level <= exact < 0.97, (claim, exact)  # the level is met, and is not trivially 1
        low, high = stats.binom.ppf(0.001, reps, exact), stats.binom.isf(0.001, reps, exact)
        assert low <= covered[claim] <= high, f"{claim}: covered p = {p} in {covered[claim]} of {reps}"
