"""Worst-case search by gradient through the differentiable simulation."""

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from auvjax import Gains, TwelveState
from auvjax.studies import check, falsify
from auvjax.systems import theorem, yang_li


def test_gradients_through_the_simulation_match_finite_differences():
    cfg = falsify.SearchConfig(t_final=10.0, tail=3.0)
    theta = jnp.array([0.3, -0.2, 0.5, 0.1, -0.4, 0.2, 0.7, 1.0])
    for metric in ("tail_pos_err", "peak_F_u", "iae_pos"):
        c = falsify.SearchConfig(**{**cfg.__dict__, "metric": metric})
        f = jax.jit(lambda t, c=c: falsify.objective(t, c))  # one compilation for all evaluations
        g = np.asarray(jax.grad(f)(theta))
        eps = 1e-6
        fd = np.array(
            [(f(theta.at[i].add(eps)) - f(theta.at[i].add(-eps))) / (2 * eps) for i in range(len(theta))]
        )
        np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max(), err_msg=metric)


def test_decode_and_encode_are_inverse_and_stay_in_the_box(rng):
    cfg = falsify.SearchConfig(vc_max=0.7)
    theta = jnp.asarray(rng.normal(0, 3, (50, len(cfg.search))))
    values = falsify.decode(theta, cfg)
    boxes = cfg.boxes()
    for name in cfg.search:
        if name != "beta_C":
            lo, hi = boxes[name]
            assert (values[name] >= lo).all() and (values[name] <= hi).all()
    np.testing.assert_allclose(falsify.encode(values, cfg), theta, rtol=1e-7, atol=1e-7)


@pytest.mark.slow
def test_the_search_finds_a_known_worst_case():
    """From the paper's initial state, the worst tail error over the current's speed (up to
    vc_max) and direction is at the largest speed, any direction, and equals the exact bound."""
    cfg = falsify.SearchConfig(
        search=("V_C", "beta_C"), vc_max=0.5, budget=480, restarts=8, t_final=60.0, tail=20.0
    )
    result = falsify.search(cfg)
    want = float(theorem.analytic_bound(Gains(), 0.4, 0.5))
    assert result["gradient"]["best"] == pytest.approx(want, rel=5e-3)
    assert result["gradient"]["inputs"]["V_C"] > 0.49


def test_gradient_beats_random_sampling_on_a_planted_hard_case():
    """The peak surge force sits in a corner of the 8-dimensional box: random sampling with the
    same budget rarely gets there, gradient ascent climbs to it."""
    cfg = falsify.SearchConfig(metric="peak_F_u", budget=480, restarts=16, t_final=10.0, tail=2.0, seed=3)
    result = falsify.search(cfg)
    assert result["gradient"]["best"] >= result["random"]["best"]
    assert result["gradient"]["best"] > 1.1 * result["random"]["best"]


def test_falsify_cli_writes_the_reproducer_and_the_figures(tmp_path):
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "auvjax",
            "falsify",
            "--metric",
            "peak_F_u",
            "--budget",
            "96",
            "--restarts",
            "8",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    out = json.loads((tmp_path / "falsify.json").read_text())
    worst = out["worst_case"]
    assert worst["failed"] == ["worst peak_F_u"] and set(worst["inputs"]) >= {
        "x0",
        "psi0",
        "V_C",
        "beta_C",
        "k1",
        "r_d",
    }
    assert worst["metrics"]["peak_F_u"] == pytest.approx(
        max(out["gradient"]["best"], out["random"]["best"]), rel=1e-6
    )
    for name in ("convergence.png", "worst_case.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    bad = subprocess.run(
        [sys.executable, "-m", "auvjax", "falsify", "--metric", "speed", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "--metric must be one of" in bad.stderr


def test_check_with_gradient_search_tests_the_bound_on_the_worst_cases_found():
    cfg = check.CheckConfig(samples=32, seed=2)
    report, table = check.run_check(cfg)
    report = check.gradient_search(report, table, cfg, top=1, budget=96)
    gs = report["gradient_search"]
    assert gs["gain_sets"] == 1 and 0 < gs["max_tail_over_lyapunov_bound"] < 1
    assert report["counterexamples"] == []


@pytest.mark.slow
def test_stressor_search_reproduces_in_the_engine_and_the_twelve_state_loop():
    # a fine step: the worst cases found here have errors of 20 m, where the two formulations'
    # discretisations differ by 1% at dt = 0.02 s (both converge to the same value)
    cfg = falsify.SearchConfig(
        metric="tail_pos_err",
        budget=96,
        restarts=8,
        t_final=10.0,
        tail=3.0,
        dt=0.005,
        search=(*falsify.BOXED, "V_C", "beta_C", *falsify.STRESSOR_SEARCH),
    )
    result = falsify.search(cfg)
    worst = falsify.reproducer(result, cfg)
    assert {"m11_factor", "V_C_hat"} <= set(worst["inputs"])
    best = max(result["gradient"]["best"], result["random"]["best"])
    assert worst["metrics"]["tail_pos_err"] == pytest.approx(best, rel=1e-6)  # engine agrees
    df = falsify.trajectory(worst["inputs"], cfg, TwelveState(yang_li.CONTROLLER), save_every=1)
    pos = np.hypot(df["x_e"], df["y_e"]).to_numpy()
    assert pos[-round(3.0 / 0.005) - 1 :].max() == pytest.approx(best, rel=1e-3)  # and the 12-state loop
