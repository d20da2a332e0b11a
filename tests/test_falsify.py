"""Worst-case search by gradient through the differentiable simulation."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from conftest import PAPER, auvjax_together

from auvjax import Gains, TwelveState
from auvjax.sim import engine
from auvjax.studies import check, falsify
from auvjax.systems import theorem, yang_li


@pytest.mark.parametrize(
    "metric",
    [
        "tail_pos_err",
        pytest.param("peak_F_u", marks=pytest.mark.slow),
        pytest.param("iae_pos", marks=pytest.mark.slow),
    ],
)
def test_gradients_through_the_simulation_match_finite_differences(metric):
    c = falsify.SearchConfig(t_final=10.0, tail=3.0, metric=metric)
    theta = jnp.array([0.3, -0.2, 0.5, 0.1, -0.4, 0.2, 0.7, 1.0])
    f = jax.jit(lambda t: falsify.objective(t, c))  # one compilation for all evaluations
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


#: A box whose worst case is a known corner. Searched: the true current (V_C, beta_C) and the
#: controller's estimate of it (V_C_hat, beta_C_hat), speeds in [0, 0.5] m/s; objective: the
#: tail position error once the transient has gone (the slowest mode of the reduced system decays
#: at 0.57 /s, so by t = 16 s the initial error is below 1e-4 of the tail error) over a tail that
#: covers one turn of the body frame (2 pi / r_d = 15.7 s).
HARD = falsify.SearchConfig(
    search=("V_C", "beta_C", "V_C_hat", "beta_C_hat"),
    metric="tail_pos_err",
    vc_max=0.5,
    budget=288,
    restarts=3,
    lr=0.6,
    t_final=32.0,
    tail=16.0,
    dt=0.04,
    seed=0,
)


@pytest.fixture(scope="module")
def hard_truth():
    """The known worst case of HARD, established without the search.

    Once the heading has converged (psi_e = r_e = 0, r = r_d) the loop is linear and
    time-invariant in (x_e, y_e, u, v), and the true current and the estimate enter it linearly,
    each as a sinusoid at the rate r_d: the steady position error is Re(W e^{-i r_d t}) with
    W = p W1 + p_hat W2, p = V_C e^{i beta_C}, p_hat = V_C_hat e^{i beta_C_hat}, and the tail error
    is the largest singular value of [Re W, Im W], a seminorm of (p, p_hat), hence convex. Its
    maximum over the discs |p|, |p_hat| <= vc_max is on their boundary: V_C = V_C_hat = vc_max. A
    common rotation of p and p_hat shifts time only, so what is left is the relative direction
    beta_C_hat - beta_C: brute force over 720 directions (0.5 degree) at the corner. The convexity
    is checked on the way: moving either speed inside the box lowers the maximum.
    """
    d = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    base = dict(HARD.fixed)
    corner, _ = engine.run(
        pd.DataFrame({"V_C": 0.5, "beta_C": 0.0, "V_C_hat": 0.5, "beta_C_hat": d}), base, HARD.sim, PAPER
    )
    i = int(corner["tail_pos_err"].idxmax())
    worst, delta = float(corner["tail_pos_err"][i]), float(d[i])
    probes = pd.DataFrame(
        {
            "V_C": [0.45, 0.5, 0.5, 0.5],
            "V_C_hat": [0.5, 0.45, 0.5, 0.5],
            "beta_C": [0.0, 0.0, 1.3, 4.0],
            "beta_C_hat": [delta, delta, 1.3 + delta, 4.0 + delta],
        }
    )
    probe, _ = engine.run(probes, base, HARD.sim, PAPER)
    return worst, delta, probe["tail_pos_err"].to_numpy()


def test_the_hard_cases_truth_is_a_corner(hard_truth):
    worst, delta, probe = hard_truth
    assert (probe[:2] < 0.99 * worst).all()  # inside the box (a smaller speed), smaller
    np.testing.assert_allclose(probe[2:], worst, rtol=1e-4)  # only the relative direction matters
    # and it is not the exact estimate's: a wrong estimate makes the error larger than the current
    # alone does (the exact asymptotic gain at 0.5 m/s)
    assert worst > 1.5 * float(theorem.analytic_bound(Gains(), 0.4, 0.5))


def test_gradient_reaches_the_known_worst_corner_and_random_sampling_does_not(hard_truth):
    """Gradient ascent ends within 1e-3 of the brute-force worst case, at the corner (both speeds
    at vc_max) and the worst relative direction; random sampling with the same budget of 288
    simulations does not get within 1e-3 (in 4 dimensions it would need both speeds within
    1e-3 of the corner and the direction within about 0.03 rad at once)."""
    worst, delta, _ = hard_truth
    result = falsify.search(HARD)
    assert result["simulations"] == HARD.budget
    grad, rand = result["gradient"], result["random"]
    assert grad["best"] == pytest.approx(worst, rel=1e-3)
    assert grad["best"] <= worst * (1 + 1e-4)  # the brute force is the maximum (to its grid)
    g = grad["inputs"]
    assert g["V_C"] > 0.5 * (1 - 1e-3) and g["V_C_hat"] > 0.5 * (1 - 1e-3)
    off = (g["beta_C_hat"] - g["beta_C"] - delta + np.pi) % (2 * np.pi) - np.pi
    assert abs(off) < 0.03
    assert rand["best"] < worst * (1 - 1e-3)
    assert rand["best"] < grad["best"]


def test_falsify_cli_writes_the_reproducer_and_the_figures(tmp_path):
    # a search and a refusal side by side (conftest.auvjax_together), each with a folder of its own
    res, bad = auvjax_together(
        [
            ["falsify", "--metric", "peak_F_u", "--budget", "96", "--restarts", "8", "--out", tmp_path],
            ["falsify", "--metric", "speed", "--out", tmp_path / "bad"],
        ]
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
    assert bad.returncode == 2 and "--metric must be one of" in bad.stderr


@pytest.mark.slow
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


def test_a_specs_uniform_random_ranges_are_the_search_box_and_its_sim_the_horizon(tmp_path):
    """falsify --spec searches the spec's [random] uniform ranges (not the default box) over its
    [sim] horizon; a normal distribution has no box and is refused in one line."""
    import argparse

    from auvjax.cli import falsify as cli_falsify
    from auvjax.studies import falsify as st
    from auvjax.systems.schema import InvalidInput

    path = tmp_path / "f.toml"
    path.write_text(
        "[sim]\nt_final = 12.0\ndt = 0.05\ntail = 4.0\n[random]\nsamples = 2\n"
        "V_C = { uniform = [0.0, 0.3] }\nx0 = { uniform = [-1.0, 1.0] }\nk1 = { uniform = [1.0, 2.0] }\n"
    )
    search = (*st.BOXED, "V_C", "beta_C")
    ranges, horizon = cli_falsify.spec_box(argparse.Namespace(spec=str(path)), search)
    assert ranges == (("V_C", 0.0, 0.3), ("x0", -1.0, 1.0))  # (k1 is not searched)
    assert (horizon.t_final, horizon.dt, horizon.tail) == (12.0, 0.05, 4.0)
    cfg = st.SearchConfig(ranges=ranges)
    assert cfg.boxes()["x0"] == (-1.0, 1.0) and cfg.boxes()["V_C"] == (0.0, 0.3)
    space = st.box(cfg)
    assert space.lo[space.names.index("x0")] == -1.0 and space.hi[space.names.index("V_C")] == 0.3
    path.write_text("[random]\nsamples = 2\nx0 = { normal = [0.0, 1.0] }\n")
    with pytest.raises(InvalidInput, match=r"falsify searches a box: \[random\]\.x0 is normal"):
        cli_falsify.spec_box(argparse.Namespace(spec=str(path)), search)
