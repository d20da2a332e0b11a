"""What the check's samples license: exact one-sided bounds per claim, shared by Bonferroni."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from conftest import auvjax_together

from auvjax.studies import check, confidence


def test_the_bounds_are_scipys_clopper_pearson_and_meet_known_values():
    # tabulated exact values (e.g. Clopper & Pearson 1934; any binomial table)
    assert confidence.upper_bound(1, 10, 0.95) == pytest.approx(0.394163, abs=1e-6)
    assert confidence.interval(5, 10, 0.95) == pytest.approx((0.187086, 0.812914), abs=1e-6)
    assert confidence.interval(0, 10, 0.95)[0] == 0.0
    # k = 0: the scenario bound 1 - (1 - C)^(1/n), in closed form
    for n, c in ((1, 0.9), (64, 0.9975), (13_809, 1 - 1e-6)):
        assert confidence.upper_bound(0, n, c) == pytest.approx(1 - (1 - c) ** (1 / n), rel=1e-9)
    # the upper bound is where P(X <= k | p) = 1 - C, by the binomial sum itself
    for k, n, c in ((3, 50, 0.95), (10, 200, 0.99)):
        p = confidence.upper_bound(k, n, c)
        cdf = sum(math.comb(n, j) * p**j * (1 - p) ** (n - j) for j in range(k + 1))
        assert cdf == pytest.approx(1 - c, rel=1e-6)
    assert confidence.upper_bound(0, 0, 0.99) == 1.0


def test_the_sample_count_is_the_smallest_that_certifies():
    assert confidence.samples_for(1e-3, 1 - 1e-6) == 13_809  # the example
    for eps, c, m in ((1e-3, 1 - 1e-6, 1), (1e-2, 0.99, 4), (0.05, 0.9, 4)):
        n = confidence.samples_for(eps, c, m)
        assert (1 - eps) ** n <= (1 - c) / m < (1 - eps) ** (n - 1)
        assert (
            confidence.upper_bound(0, n, 1 - (1 - c) / m)
            <= eps
            < confidence.upper_bound(0, n - 1, 1 - (1 - c) / m)
        )
    with pytest.raises(ValueError):
        confidence.samples_for(0.0, 0.9)


def test_check_json_states_each_claims_bound_on_the_cases_it_judged(tmp_path):
    cfg = check.CheckConfig(samples=64, seed=3)  # test_check's size: its compiled batches serve
    report, table = check.run_check(cfg)
    g = report["guarantee"]
    per = 1 - (1 - 0.99) / 4
    assert g["confidence"] == 0.99 and g["bonferroni_claims"] == 4 and g["per_claim_confidence"] == per
    masks = check.judged(table)
    zero = (table["V_C"] == 0).to_numpy()
    covers = table["covers_period"].to_numpy()
    assert (table["r_d"] < 2 * np.pi / 30.0).any()  # some circles slower than the 30 s tail window
    assert (
        masks["converges"].sum() + masks["within_lyapunov_bound"].sum()
        == (table["decided"] & (zero | covers)).sum()
    )
    assert not (masks["within_lyapunov_bound"] & ~covers).any()
    assert not (masks["converges"] & ~zero).any() and not (masks["within_lyapunov_bound"] & zero).any()
    for c in check.CLAIMS:
        v = g["claims"][c]
        assert v["n_cases"] == masks[c].sum() and v["counterexamples"] == 0
        assert v["epsilon"] == pytest.approx(1 - (1 - per) ** (1 / v["n_cases"]), rel=1e-9)
    assert "k2 = k1 m11/m22" in g["distribution"] and "rejection" in g["distribution"]


def test_violations_widen_the_bound_of_their_claim_only():
    # the planted unstable gain sets of test_check: k3 < 0 or k4 < 0 make bounded and V3 fail
    import pandas as pd

    planted = pd.DataFrame(
        {"k1": 1.0, "k2": 1.59, "k3": [3.0, -1.0, 3.0, 3.0], "k4": [2.0, 2.0, -0.5, 2.0], "r_d": 0.4}
    )
    cfg = check.CheckConfig(seed=1, t_final=40.0, tail=16.0)
    report, table = check.run_check(cfg, gains=planted)
    g = report["guarantee"]["claims"]
    per = report["guarantee"]["per_claim_confidence"]
    for c in check.CLAIMS:
        k = int((~table[c] & check.judged(table)[c]).sum())
        assert (
            g[c]["counterexamples"]
            == k
            == report["claims"][c] - int((~table[c] & ~check.judged(table)[c]).sum())
        )
        assert g[c]["epsilon"] == confidence.upper_bound(k, g[c]["n_cases"], per)
    assert g["bounded"]["counterexamples"] >= 1
    assert g["bounded"]["epsilon"] > confidence.upper_bound(0, g["bounded"]["n_cases"], per) > 0
    assert "given gain sets" in report["guarantee"]["distribution"]


def run_check(*args):
    return subprocess.run(
        [sys.executable, "-m", "auvjax", "check", *args], capture_output=True, text=True, timeout=600
    )


def test_epsilon_chooses_the_samples_and_says_what_it_certified(tmp_path):
    res = run_check("--epsilon", "0.05", "--confidence", "0.9", "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    report = json.loads((tmp_path / "check.json").read_text())
    need = confidence.samples_for(0.05, 0.9, 4)  # 72 per claim
    assert report["n_cases"] == math.ceil(need / (0.25 * 0.9))
    eps = {c: v["epsilon"] for c, v in report["guarantee"]["claims"].items()}
    assert max(eps.values()) <= 0.05 and all(
        v["n_cases"] >= need for v in report["guarantee"]["claims"].values()
    )
    assert "P(converges fails) <=" in res.stdout and "not a worst case over the box" in res.stdout
    assert np.isclose(report["guarantee"]["confidence"], 0.9)


BAD_FLAGS = [
    (["--epsilon", "0"], "--epsilon must be a probability in (0, 1)"),
    (["--epsilon", "nan"], "--epsilon must be a probability in (0, 1)"),
    (["--confidence", "1"], "--confidence must be a number in (0, 1)"),
    (["--epsilon", "0.01", "--samples", "10"], "give --samples or --epsilon"),
]


@pytest.fixture(scope="module")
def refused(tmp_path_factory):
    """Each check of BAD_FLAGS, all run at once (conftest.auvjax_together), each with an output
    folder of its own: its arguments -> its result."""
    commands = [["check", *args, "--out", tmp_path_factory.mktemp("bad")] for args, _ in BAD_FLAGS]
    results = auvjax_together(commands, timeout=600)
    return {tuple(args): res for (args, _), res in zip(BAD_FLAGS, results, strict=True)}


@pytest.mark.parametrize(("args", "message"), BAD_FLAGS)
def test_bad_guarantee_flags_are_refused(args, message, refused):
    res = refused[tuple(args)]
    assert res.returncode == 2 and message in res.stderr and len(res.stderr.strip().splitlines()) == 1
