"""Stressors: off they change nothing, on they do what they say, seeded they repeat."""

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from conftest import PAPER

from auvjax import (
    Current,
    Joint,
    Params,
    control,
    errors,
    paper_initial_state,
    plant,
    reference,
    reference_inputs,
)
from auvjax.sim import engine
from auvjax.sim.integrate import simulate
from auvjax.systems import disturbance
from auvjax.systems.schema import InvalidInput

SIM = engine.SimConfig(t_final=20.0, dt=0.02, dtype="float64", tail=5.0)


@pytest.fixture(scope="module")
def cases():
    rng = np.random.default_rng(11)
    n = 6
    return pd.DataFrame(
        {"V_C": rng.uniform(0, 1, n), "beta_C": rng.uniform(0, 6, n), "x0": rng.uniform(-3, 5, n)}
    )


NEUTRAL = [
    {"F_u_max": np.inf, "F_r_max": np.inf},
    {"m11_factor": 1.0, "d22_factor": 1.0, "m33_factor": 1.0},
    {"gm_sigma_V": 0.0, "gm_sigma_beta": 0.0, "gm_tau_V": 5.0},
    {"noise_pos": 0.0, "noise_psi": 0.0, "noise_vel": 0.0, "noise_r": 0.0},
    {"F_u_max": 1e9, "F_r_max": 1e9},  # compiled in, never reached
]


@pytest.mark.parametrize("neutral", NEUTRAL, ids=[",".join(n) for n in NEUTRAL])
def test_each_stressor_at_zero_changes_nothing(cases, neutral):
    plain, _ = engine.run(cases, {}, SIM, PAPER)
    stressed, _ = engine.run(cases, neutral, SIM, PAPER)
    pd.testing.assert_frame_equal(plain, stressed)  # bit for bit


def test_an_exact_current_estimate_changes_nothing_but_round_off(cases):
    plain, _ = engine.run(cases, {}, SIM, PAPER)
    est, _ = engine.run(cases.assign(V_C_hat=cases["V_C"], beta_C_hat=cases["beta_C"]), {}, SIM, PAPER)
    num = [c for c in plain if pd.api.types.is_float_dtype(plain[c])]
    np.testing.assert_allclose(est[num], plain[num], rtol=1e-12, atol=1e-14)


def test_saturation_never_lets_an_input_past_its_limit(cases):
    table, _ = engine.run(cases, {"F_u_max": 250.0, "F_r_max": 60.0}, SIM, PAPER)
    assert (table["peak_F_u"] <= 250.0).all() and (table["peak_F_r"] <= 60.0).all()
    assert (table["peak_F_u"] == 250.0).any() and (table["peak_F_r"] == 60.0).any()  # and it binds


def twelve_state(controller: Params, true: Params, t_final=20.0, dt=0.02):
    """An independent stressed loop from the core functions: the controller's laws with its
    parameters and current, the plant with the true ones."""

    def rhs(y, _, d=None):
        F = control(y, controller)
        F_d = reference_inputs(y.ref, controller.vehicle)
        return Joint(plant(y.vehicle, F, true), reference(y.ref, F_d, controller)), F

    n = round(t_final / dt)
    tr = simulate(rhs, paper_initial_state(), controller, dt=dt, n_steps=n)
    e = errors(tr.y)
    return float(np.hypot(e.x_e, e.y_e)[-1])


@pytest.mark.parametrize("factors", [{"m11": 1.1}, {"d22": 0.7, "m33": 1.3}, {"m22": 0.9, "d11": 1.2}])
def test_model_error_matches_an_independent_twelve_state_loop(factors):
    nominal = Params()
    true = nominal._replace(
        vehicle=nominal.vehicle._replace(**{k: getattr(nominal.vehicle, k) * v for k, v in factors.items()})
    )
    table, _ = engine.run(
        pd.DataFrame(index=range(1)), {f"{k}_factor": v for k, v in factors.items()}, SIM, PAPER
    )
    assert table["final_pos_err"][0] == pytest.approx(twelve_state(nominal, true), rel=1e-6)


@pytest.mark.parametrize(("V_hat", "b_hat"), [(0.0, 0.0), (0.8, 1.0), (0.3, 2.5)])
def test_current_estimate_matches_an_independent_twelve_state_loop(V_hat, b_hat):
    true = Params(current=Current(V_C=0.5, beta_C=1.0))
    controller = true._replace(current=Current(V_C=V_hat, beta_C=b_hat))
    base = {"V_C": 0.5, "beta_C": 1.0, "V_C_hat": V_hat, "beta_C_hat": b_hat}
    table, _ = engine.run(pd.DataFrame(index=range(1)), base, SIM, PAPER)
    assert table["final_pos_err"][0] == pytest.approx(twelve_state(controller, true), rel=1e-6)


def test_gauss_markov_current_has_its_stationary_mean_and_variance():
    n, steps, dt = 4000, 3000, 0.1
    columns = {"V_C": np.full(n, 0.5), "beta_C": np.full(n, 1.0), "gm_tau_V": 5.0, "gm_sigma_V": 0.1}
    columns |= {"gm_tau_beta": 20.0, "gm_sigma_beta": 0.3}
    _, k = PAPER.prepare(columns, dt, np)
    keys = jax.vmap(lambda c: jax.random.fold_in(jax.random.PRNGKey(0), c))(jnp.arange(n))
    feats = disturbance.Features(gauss_markov=True)

    def step(ds, i):
        _, ds = disturbance.drive_step(ds, i, k, feats)
        return ds, (ds.V, ds.dbeta)

    _, (V, dbeta) = jax.lax.scan(step, disturbance.drive_init(k, keys), jnp.arange(steps))
    V, dbeta = np.asarray(V[1000:]), np.asarray(dbeta[1000:])  # past 20 time constants of V
    assert V.mean() == pytest.approx(0.5, abs=2e-3) and V.std() == pytest.approx(0.1, rel=0.02)
    assert dbeta.mean() == pytest.approx(0.0, abs=0.01) and dbeta.std() == pytest.approx(0.3, rel=0.03)
    # and the autocorrelation at one time constant is 1/e
    lag = round(5.0 / dt)
    rho = np.mean((V[:-lag] - 0.5) * (V[lag:] - 0.5)) / V.var()
    assert rho == pytest.approx(np.exp(-1), abs=0.02)


STOCHASTIC = {"gm_sigma_V": 0.1, "gm_tau_V": 10.0, "gm_sigma_beta": 0.3, "noise_pos": 0.05, "noise_psi": 0.01}


def test_the_same_seed_gives_the_same_rows_whatever_the_chunking(cases):
    a, _ = engine.run(cases, STOCHASTIC, SIM, PAPER)
    b, _ = engine.run(cases, STOCHASTIC, SIM, PAPER, chunk=4)
    pd.testing.assert_frame_equal(a, b)
    c, _ = engine.run(cases, STOCHASTIC, engine.SimConfig(**{**SIM.__dict__, "seed": 1}), PAPER)
    assert not np.allclose(a["tail_pos_err"], c["tail_pos_err"])
    plain, _ = engine.run(cases, {}, SIM, PAPER)
    assert not np.allclose(a["tail_pos_err"], plain["tail_pos_err"])


@pytest.mark.parametrize(
    ("columns", "message"),
    [
        ({"F_u_max": 0.0}, "F_u_max must be > 0"),
        ({"m11_factor": -1.0}, "m11_factor must be > 0"),
        ({"noise_pos": -0.1}, "noise_pos must be >= 0"),
        ({"gm_tau_V": 0.0}, "gm_tau_V must be > 0"),
        ({"V_C_hat": -1.0}, "V_C_hat must be >= 0"),
    ],
)
def test_bad_stressor_values_are_refused(columns, message):
    with pytest.raises(InvalidInput, match=message):
        PAPER.schema.validate(columns)
