"""The CI check of Theorem 1: a seeded bounded run, and proof that it can fail."""

import json
import subprocess
import sys
from dataclasses import asdict, replace

import numpy as np
import pandas as pd
import pytest
from conftest import PAPER, auvjax_together, judge_claims

from auvjax.sim import engine
from auvjax.sim.config import SimConfig
from auvjax.studies import check
from auvjax.studies.scenarios import vehicle_of
from auvjax.systems import theorem
from auvjax.systems.params import Gains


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
    # the conservatism, recomputed: every gain set the check drew to violate the conditions, rerun
    # on the engine. For the paper's vehicle all 128 converge anyway (share 1)
    assert report["conservatism"] == conservatism(check.CheckConfig(**report["config"]))
    assert report["conservatism"]["violating_gain_sets"] == 128
    assert (tmp_path / "worst_case.png").stat().st_size > 10_000


def conservatism(cfg):
    """The check's conservatism figures recomputed: replay its draws (the same generator, drawn in
    the order of ``run_check``: the satisfying gain sets and their cases, then the violating ones
    and their current-free cases), confirm that they violate Theorem 1 (theorem.all_hold) and
    are current-free, simulate them on the engine directly, and count those that end bounded
    within tol_zero of the reference. A case that converges must be Hurwitz (otherwise the
    origin's linearisation is unstable and a random initial state does not converge)."""
    rng = np.random.default_rng(cfg.seed)
    check.draw_cases(rng, check.draw_gains(rng, cfg.samples, base=cfg.base), cfg)
    loose = check.draw_gains(rng, max(1, cfg.samples // 2), satisfying=False, base=cfg.base)
    cases = check.draw_cases(rng, loose, replace(cfg, zero_current_share=1.0))
    vehicle = vehicle_of(cfg.base)
    gains = Gains(*(cases[k].to_numpy() for k in ("k1", "k2", "k3", "k4")))
    assert not theorem.all_hold(gains, cases["r_d"].to_numpy(), vehicle).any()
    assert (cases["V_C"] == 0).all()
    sim = SimConfig(cfg.horizon, "float64", diverge=cfg.diverge)
    table, _ = engine.run(cases, cfg.base, sim, PAPER)
    converged = ((table["status"] == "ok") & (table["final_pos_err"] <= cfg.tol_zero)).to_numpy()
    assert np.all(~converged | theorem.is_hurwitz(gains, cases["r_d"].to_numpy(), vehicle))
    return {
        "violating_gain_sets": len(cases),
        "converging_anyway": int(converged.sum()),
        "share": converged.sum() / len(cases),
    }


def test_the_conservatism_is_the_share_of_violating_gain_sets_that_converge():
    """A vehicle with less sway damping, where not every violating gain set converges: some are
    not Hurwitz, some too slow for the horizon, so the share is a proper fraction."""
    cfg = check.CheckConfig(samples=64, seed=3, base={"d22": 60.0})
    report, table = check.run_check(cfg)
    mine = conservatism(cfg)
    assert report["conservatism"] == mine
    assert 0 < mine["converging_anyway"] < mine["violating_gain_sets"] == 32
    # the replay is aligned with the check's draws: its satisfying cases are the check's
    rng = np.random.default_rng(cfg.seed)
    replayed = check.draw_cases(rng, check.draw_gains(rng, cfg.samples, base=cfg.base), cfg)
    pd.testing.assert_frame_equal(table[list(replayed)], replayed)


def rerun(reproducer, config):
    """Rerun a counterexample as its reproducer says (``engine.run`` on its inputs and sim) and
    judge Theorem 1's claims anew on the rerun, with the check's tolerances; returns the rerun's
    row and the claims that failed."""
    inputs = reproducer["inputs"]
    row, _ = engine.run(pd.DataFrame([inputs]), {}, SimConfig(**reproducer["sim"]), PAPER)
    judged = judge_claims(
        pd.concat([pd.DataFrame([inputs]), row], axis=1),
        tol_zero=config["tol_zero"],
        v3_tol=config["v3_tol"],
        decades=config["decades"],
        t_final=reproducer["sim"]["t_final"],
        tail=reproducer["sim"]["tail"],
        vehicle=vehicle_of(inputs),
    )
    return row.iloc[0], [c for c in check.CLAIMS if not judged[c].iloc[0]]


def assert_reproduces(reproducer, config):
    """The rerun fails exactly the reported claims, with the reported status and metrics."""
    row, failed = rerun(reproducer, config)
    assert failed == reproducer["failed"]
    assert row["status"] == reproducer["status"]
    for k in ("final_pos_err", "tail_pos_err", "max_V3_rise", "peak_F_u"):
        np.testing.assert_allclose(row[k], reproducer["metrics"][k], rtol=1e-9, atol=1e-12, err_msg=k)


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
    # an unstable position loop (k3 < 0) and an unstable heading loop (k4 < 0, where V3 grows)
    assert [c["failed"] for c in bad] == [["bounded", "V3_nonincreasing"]] * 2
    # they violate Theorem 1's conditions (k3, k4 > 0 among them), and so does the first set, whose
    # k2 = 1.59 is not quite k1 m11 / m22 = 1.5909 (condition (10)): said so, as no counterexample
    assert [c["conditions_hold"] for c in bad] == [False, False] and report["violating_conditions"] == 3
    assert "3 of the given gain sets violate Theorem 1's conditions" in res.stderr
    for c in bad:  # and each reproducer, rerun, fails the same claims
        assert_reproduces(c, report["config"])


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
    for c in report["counterexamples"][:4]:  # rerun under the same planted bound
        assert_reproduces(c, report["config"])


# a case the seeded check (samples 512, seed 0) draws and judges bounded: its error norm passes 1e4
# on the way back (the check's diverge is 1e12, the engine's default 1e3)
LARGE_TRANSIENT = {
    "k1": 3.706572579996954,
    "k2": 5.8965519885411295,
    "k3": 2.846398394396721,
    "k4": 0.41096652446333515,
    "r_d": 0.18925985657507027,
    "x0": 8.73381505344476,
    "y0": 6.367747919834384,
    "psi0": -3.0099165888789803,
    "u0": 3.9758305920087893,
    "v0": 0.12775535489584766,
    "r0": 0.9840847873471843,
    "V_C": 0.031455911738014264,
    "beta_C": 3.112328280189703,
}


def test_a_reproducer_reruns_a_case_with_a_large_transient(monkeypatch):
    # its circle's period 2 pi / r_d = 33.2 s: a tail window that covers it, the same 90 s before
    cfg = check.CheckConfig(t_final=124.0, tail=34.0)
    table = check.evaluate(pd.DataFrame([LARGE_TRANSIENT]), cfg)
    assert table["bounded"].all() and table[list(check.CLAIMS)].all(axis=None)
    # plant a bound 100 times too small: the case becomes a within_lyapunov_bound counterexample
    true_bound = check.theorem.lyapunov_bound
    monkeypatch.setattr(check.theorem, "lyapunov_bound", lambda *a: 0.01 * true_bound(*a))
    table = check.evaluate(pd.DataFrame([LARGE_TRANSIENT]), cfg)
    failed = [c for c in check.CLAIMS if not table[c].iloc[0]]
    assert failed == ["within_lyapunov_bound"]
    assert_reproduces(check.reproducer(table.iloc[0], cfg, failed), asdict(cfg))


BAD_CHECKS = [
    (["--samples", "0"], "--samples must be between 1 and"),
    (["--vc-max", "-1"], "--vc-max must be"),
    (["--gains", "nope.csv"], "cannot read --gains"),
]


@pytest.fixture(scope="module")
def refused(tmp_path_factory):
    """Each check of BAD_CHECKS, all run at once (conftest.auvjax_together), each with an output
    folder of its own: its arguments -> its result."""
    commands = [["check", *args, "--out", tmp_path_factory.mktemp("bad")] for args, _ in BAD_CHECKS]
    results = auvjax_together(commands)
    return {tuple(args): res for (args, _), res in zip(BAD_CHECKS, results, strict=True)}


@pytest.mark.parametrize(("args", "message"), BAD_CHECKS)
def test_bad_check_input(args, message, refused):
    res = refused[tuple(args)]
    assert res.returncode == 2 and message in res.stderr and len(res.stderr.strip().splitlines()) == 1
