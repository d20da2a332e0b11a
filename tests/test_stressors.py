"""Stressors: off they change nothing, on they do what they say, seeded they repeat."""

import jax
import jax.numpy as jnp
import numpy as np
import numpy_loop
import pandas as pd
import pytest
from conftest import PAPER

from auvjax.sim import config, engine
from auvjax.systems import disturbance, registry, yang_li
from auvjax.systems.inputs import COMMON
from auvjax.systems.schema import InvalidInput

SIM = config.SimConfig(t_final=20.0, dt=0.02, dtype="float64", tail=5.0)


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


# --- every stressor against an independent NumPy loop (tests/numpy_loop.py), every metric ---

#: ``settle_tol`` such that some cases settle within the horizon and others do not, so that
#: settling_time is compared finite too.
REF_SIM = config.SimConfig(t_final=20.0, dt=0.02, dtype="float64", tail=5.0, settle_tol=1.0)
BASE = ("V_C", "beta_C", "x0", "y0", "psi0", "u0", "r0", "k1")
#: Each group's stressors, drawn per case; "all" combines them. Groups with an estimate run in a
#: batch of their own: an estimate given to a batch is every case's (without one, the controller
#: knows the Gauss-Markov current).
GROUPS = {
    "saturation": {"F_u_max": (150.0, 400.0), "F_r_max": (30.0, 100.0)},
    "noise": {
        "noise_pos": (0.02, 0.1),
        "noise_psi": (0.005, 0.05),
        "noise_vel": (0.01, 0.05),
        "noise_r": (0.005, 0.02),
    },
    "model_error": {f"{n}_factor": (0.95, 1.05) for n in ("m11", "m22", "m33", "d11", "d22", "d33")},
    "gauss_markov": {
        "gm_sigma_V": (0.05, 0.2),
        "gm_tau_V": (2.0, 10.0),
        "gm_sigma_beta": (0.1, 0.5),
        "gm_tau_beta": (5.0, 20.0),
    },
}
GROUPS["all"] = {k: v for g in list(GROUPS.values()) for k, v in g.items()}
ESTIMATE = {"V_C_hat": (0.0, 0.5), "beta_C_hat": (0.0, 2 * np.pi)}
EST_GROUPS = {"estimate": ESTIMATE, "estimate_all": {**ESTIMATE, **GROUPS["all"]}}
PER_CASE = 4
GENERIC = registry.system(yang_li.CONTROLLER, kernel="generic")


def stressed_batch(rng, groups):
    """``PER_CASE`` random cases per group (initial state, current, k1 and the group's stressors),
    the other groups' stressors at their neutral values (an exact estimate where one is given)."""
    n = PER_CASE * len(groups)
    table = pd.DataFrame(
        {
            "V_C": rng.uniform(0.0, 0.5, n),
            "beta_C": rng.uniform(0, 2 * np.pi, n),
            "x0": rng.uniform(-3, 5, n),
            "y0": rng.uniform(-2, 8, n),
            "psi0": rng.uniform(-1, 1, n),
            "u0": rng.uniform(0, 4, n),
            "r0": rng.uniform(-0.5, 1, n),
            "k1": rng.uniform(0.6, 1.6, n),
        }
    )
    exact = {"V_C_hat": table["V_C"], "beta_C_hat": table["beta_C"]}
    for name in sorted({k for g in groups.values() for k in g}):
        values = np.broadcast_to(exact.get(name, COMMON.default(name)), n).astype(float)
        for i, ranges in enumerate(groups.values()):
            if name in ranges:
                values[i * PER_CASE : (i + 1) * PER_CASE] = rng.uniform(*ranges[name], PER_CASE)
        table[name] = values
    return table, np.repeat(list(groups), PER_CASE)


def numpy_metrics(batches):
    """The NumPy loop's metrics of several engine batches in one vectorised run, each case with
    the engine's draws (its index in its batch, the seed of REF_SIM)."""
    n_steps, dt, n_tail = REF_SIM.steps
    table = pd.concat(batches, ignore_index=True)  # inputs a batch lacks are NaN: none given
    ids = np.concatenate([np.arange(len(b)) for b in batches])
    draws = numpy_loop.engine_draws(REF_SIM.seed, ids, n_steps)
    ys, Fs = numpy_loop.Loop({k: table[k].to_numpy() for k in table}, len(table)).simulate(dt, n_steps, draws)
    return numpy_loop.metrics(ys, Fs, dt, n_tail, REF_SIM.settle_tol)


def stressed_results():
    """The cases (two engine batches, without and with an estimate), their group, the fast
    kernel's and the generic 12-state System's rows, the NumPy loop's metrics with the engine's
    draws, and the NumPy loop's metrics of the same cases without stressors."""
    rng = np.random.default_rng(2016)
    batches, groups, rows = [], [], {"fast": [], "generic": []}
    for g in (GROUPS, EST_GROUPS):
        table, group = stressed_batch(rng, g)
        batches.append(table)
        groups.append(group)
        for name, system in (("fast", PAPER), ("generic", GENERIC)):
            rows[name].append(engine.run(table, {}, REF_SIM, system)[0])
    n = sum(len(b) for b in batches)
    both = numpy_metrics([*batches, *(b[list(BASE)] for b in batches)])
    ref = {k: v[:n] for k, v in both.items()}
    nominal = {k: v[n:] for k, v in both.items()}
    table = pd.concat(batches, ignore_index=True)
    rows = {k: pd.concat(v, ignore_index=True) for k, v in rows.items()}
    return table, np.concatenate(groups), rows, ref, nominal


stressed = pytest.fixture(scope="module", name="stressed")(stressed_results)


#: Tolerances per System. The generic System integrates the same 12 states with the same RK4
#: stages and the same draws as the NumPy loop, so only round-off separates them: float64 (eps
#: 2.2e-16) over 1000 steps of a stable loop, measured <= 6e-14 relative (1e-11 for max_V3_rise,
#: a difference of values near 1e-5, covered by atol); rtol 1e-10, atol 1e-12. The fast kernel
#: integrates the error coordinates: another RK4 discretisation of the same ODE, so the two differ
#: by their global truncation errors, O(dt^4) = 1.6e-7 at dt = 0.02 s times constants of order one
#: (measured <= 5e-7 relative); rtol 2e-6, atol 1e-9. Settling times are sample times: equal for
#: the generic System, within one step for the fast kernel.
TOLERANCE = {"generic": (1e-10, 1e-12, 0.0), "fast": (2e-6, 1e-9, REF_SIM.dt)}


@pytest.mark.parametrize("kernel", ["generic", "fast"])
def test_every_stressor_matches_an_independent_numpy_loop_in_every_metric(stressed, kernel):
    table, groups, rows, ref, _ = stressed
    rtol, atol, settle_atol = TOLERANCE[kernel]
    got = rows[kernel]
    assert (got["status"] == "ok").all()
    for group in dict.fromkeys(groups):
        pick = groups == group
        for name in numpy_loop.METRICS:
            want = ref[name][pick]
            tol = (0.0, settle_atol) if name == "settling_time" else (rtol, atol)
            np.testing.assert_allclose(
                got[name].to_numpy()[pick], want, rtol=tol[0], atol=tol[1], err_msg=f"{group}: {name}"
            )


def test_the_compared_cases_are_stressed_and_varied(stressed):
    """The comparison above is not vacuous: each group's stressors move the tail error of every
    case by more than 1e-3 relative, saturation binds where it is set, and some cases settle
    within the horizon while others do not."""
    table, groups, _, ref, nominal = stressed
    change = np.abs(ref["tail_pos_err"] / nominal["tail_pos_err"] - 1)
    for group in dict.fromkeys(groups):
        assert (change[groups == group] > 1e-3).all(), (group, change[groups == group])
    sat = table["F_u_max"].to_numpy() < np.inf
    binds = (ref["peak_F_u"] == table["F_u_max"].to_numpy()) | (
        ref["peak_F_r"] == table["F_r_max"].to_numpy()
    )
    assert sat.sum() == 3 * PER_CASE and binds[sat].all()
    settled = np.isfinite(ref["settling_time"])
    assert 4 <= settled.sum() <= len(settled) - 4, ref["settling_time"]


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
    c, _ = engine.run(cases, STOCHASTIC, config.SimConfig(**{**SIM.__dict__, "seed": 1}), PAPER)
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
