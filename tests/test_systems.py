"""The System seam: the generic 12-state System with the paper's law gives the fast kernel's
metrics; stressors work on both; trajectories record the inputs the right-hand side applied."""

import jax
import numpy as np
import pandas as pd
import pytest
from conftest import PAPER

from auvjax import TwelveState
from auvjax.sim import config, engine, kernels
from auvjax.studies import paper
from auvjax.systems import Current, Params, yang_li
from auvjax.systems.tracking import errors
from auvjax.systems.yang_li import control

GENERIC = TwelveState(yang_li.CONTROLLER)
METRICS = ("final_pos_err", "tail_pos_err", "tail_err", "peak_F_u", "peak_F_r", "iae_pos", "energy")


@pytest.fixture(scope="module")
def cases():
    rng = np.random.default_rng(1)
    n = 24
    return pd.DataFrame(
        {
            "x0": rng.uniform(-4, 10, n),
            "y0": rng.uniform(-2, 12, n),
            "psi0": rng.uniform(-3, 3, n),
            "V_C": rng.uniform(0, 1, n),
            "beta_C": rng.uniform(0, 6, n),
            "k1": rng.uniform(0.5, 2, n),
        }
    )


def rel_diff(a, b):
    return max(float(np.max(np.abs(a[m] - b[m]) / np.maximum(np.abs(a[m]), 1e-3))) for m in METRICS)


STRESSORS = [
    {},
    {"m11_factor": 1.1, "d22_factor": 0.8},
    {"V_C_hat": 0.3, "beta_C_hat": 1.0},
    {"gm_sigma_V": 0.1, "gm_sigma_beta": 0.3, "gm_tau_V": 10.0},
    {"noise_pos": 0.05, "noise_psi": 0.01, "noise_vel": 0.02, "noise_r": 0.005},
]


@pytest.mark.parametrize(
    "stress",
    [
        *STRESSORS[:2],
        pytest.param(STRESSORS[2], marks=pytest.mark.slow),
        STRESSORS[3],
        pytest.param(STRESSORS[4], marks=pytest.mark.slow),
    ],
    ids=["nominal", "model error", "estimate", "gauss-markov", "noise"],
)
def test_generic_system_gives_the_fast_kernels_metrics_in_float64(cases, stress):
    """Two RK4 discretisations of one ODE (error coordinates, 12 absolute states): they agree to
    1e-8 at dt = 2.5 ms (1e-7 with a random drive), and their difference falls with order 4 in dt
    (so it is the discretisation, not the model). The random stressors draw the same numbers in both; their
    processes are drawn per step, so another dt is another realisation and only the level at each
    dt is compared."""
    stochastic = any(k.startswith(("gm_", "noise_")) for k in stress)
    diffs = []
    for dt in (0.0025,) if stochastic else (0.01, 0.005, 0.0025):
        sim = config.SimConfig(t_final=20.0, dt=dt, dtype="float64", tail=10.0)
        fast, _ = engine.run(cases, stress, sim, PAPER)
        gen, _ = engine.run(cases, stress, sim, GENERIC)
        assert (fast["status"] == gen["status"]).all() and (
            fast["settling_time"] == gen["settling_time"]
        ).all()
        diffs.append(rel_diff(fast, gen))
    # 1e-8 for the deterministic loops; a random drive's level depends on its realisation (from
    # 8e-10 to 1.7e-8 over seeds 0-3 with the Gauss-Markov current), so 1e-7 there: still five
    # orders below any difference of model (a wrong term moves a metric by > 1e-3)
    assert diffs[-1] < (1e-7 if stochastic else 1e-8)
    if not stochastic:
        assert diffs[0] / diffs[2] > 50  # a quarter of the step: 256 at order 4; > 50 is order > 2.8


def test_with_saturation_the_two_agree_to_the_lower_order_of_a_clipped_loop(cases):
    # clipping makes the right-hand side non-smooth, where RK4 loses its order
    sim = config.SimConfig(t_final=30.0, dt=0.005, dtype="float64", tail=10.0)
    stress = {"F_u_max": 400.0, "F_r_max": 100.0}
    fast, _ = engine.run(cases, stress, sim, PAPER)
    gen, _ = engine.run(cases, stress, sim, GENERIC)
    assert rel_diff(fast, gen) < 1e-6
    assert (gen["peak_F_u"] <= 400.0).all() and (gen["peak_F_u"] == 400.0).any()


def test_generic_system_in_float32_is_within_float32_drift(cases):
    """In float32 the 12-state form drifts (absolute positions of about 30 m lose digits) by about
    1e-3 m over 1,500 steps; the fast kernel integrates errors and keeps them."""
    sim = config.SimConfig(t_final=30.0, dt=0.02, dtype="float32", tail=10.0)
    fast, _ = engine.run(cases, {}, sim, PAPER)
    gen, _ = engine.run(cases, {}, sim, GENERIC)
    for m in ("final_pos_err", "tail_pos_err", "tail_err"):
        np.testing.assert_allclose(gen[m], fast[m], rtol=1e-3, atol=1e-3, err_msg=m)
    for m in ("peak_F_u", "peak_F_r"):
        np.testing.assert_allclose(gen[m], fast[m], rtol=1e-5, atol=1e-2, err_msg=m)


def test_a_system_is_hashable_static_and_compiles_once(cases):
    assert (
        hash(TwelveState(yang_li.CONTROLLER)) == hash(GENERIC) and TwelveState(yang_li.CONTROLLER) == GENERIC
    )
    assert PAPER.specialise({"F_u_max": 100.0}) != PAPER.specialise({})
    sim = config.SimConfig(t_final=2.0, dt=0.02, dtype="float32", tail=1.0)
    before = kernels.TRACE_COUNT
    engine.run(cases, {}, sim, GENERIC, chunk=5)
    engine.run(cases.iloc[::-1].reset_index(drop=True), {}, sim, TwelveState(yang_li.CONTROLLER), chunk=5)
    assert kernels.TRACE_COUNT - before == 1


def test_simulate_records_the_inputs_that_were_applied():
    """With a wrong current estimate the law sees another current than the plant: the saved inputs
    are those the integrated loop applied (its peak equals the engine's), not the law recomputed
    from the saved states with the true current, which is off by hundreds of newtons."""
    case = {"V_C": 0.5, "beta_C": 1.0, "V_C_hat": 0.0, "x0": 6.0, "psi0": 2.0}
    sim = config.SimConfig(t_final=20.0, dt=0.01, dtype="float64", tail=5.0)
    for system in (PAPER, GENERIC):
        traj = kernels.simulate(system, case, sim)
        row, _ = engine.run(pd.DataFrame([case]), {}, sim, system)
        F_u = np.asarray(traj.controls.F_u)  # one case: leaves (n_saved,)
        assert F_u.shape == traj.t.shape
        assert np.max(np.abs(F_u)) == pytest.approx(row["peak_F_u"][0], rel=1e-12)
        y = traj.y
        true_current = Params(current=Current(0.5, 1.0))
        recomputed = np.asarray(control(y, true_current).F_u)
        assert np.max(np.abs(recomputed - F_u)) > 100.0
        knows_none = Params(current=Current(0.0, 1.0))
        np.testing.assert_allclose(np.asarray(control(y, knows_none).F_u), F_u, rtol=1e-9, atol=1e-6)


def test_saved_trajectories_carry_the_stressors_and_reproduce_the_row():
    """The fast kernel's trajectory (its own states, the 12 rebuilt with the reference's pose)
    gives back the row's metrics, and matches the 12-state System's trajectory."""
    case = {"V_C": 0.4, "beta_C": 2.0, "F_u_max": 300.0, "m11_factor": 1.05, "noise_psi": 0.01, "x0": -2.0}
    sim = config.SimConfig(t_final=10.0, dt=0.005, dtype="float64", tail=5.0)
    n_tail = sim.steps[2]
    for system in (PAPER, GENERIC):
        row, _ = engine.run(pd.DataFrame([case]), {}, sim, system)
        traj = kernels.simulate(system, case, sim)
        df = paper.timeseries(traj)
        pos = np.hypot(df["x_e"], df["y_e"]).to_numpy()
        assert pos[-1] == pytest.approx(row["final_pos_err"][0], rel=1e-9)
        assert pos[-n_tail - 1 :].max() == pytest.approx(row["tail_pos_err"][0], rel=1e-9)
        assert (
            np.abs(df["F_u"]).max() == pytest.approx(row["peak_F_u"][0], rel=1e-12)
            and row["peak_F_u"][0] == 300
        )
        if system is PAPER:
            fast = df
    np.testing.assert_allclose(df[["x", "y", "psi"]], fast[["x", "y", "psi"]], atol=1e-6)


def test_the_rebuilt_states_are_the_twelve_state_loops():
    """With the reference's pose carried beside it, the fast kernel's error coordinates map back
    to the same 12 states and errors as the 12-state loop integrates."""
    sim = config.SimConfig(t_final=10.0, dt=0.005, dtype="float64", tail=1.0)
    case = {"V_C": 0.3, "beta_C": 0.7}
    a = kernels.simulate(PAPER, case, sim, save_every=10)
    b = kernels.simulate(GENERIC, case, sim, save_every=10)
    for x, y in zip(jax.tree.leaves(a.y), jax.tree.leaves(b.y), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-8, atol=1e-8)
    ea, eb = errors(a.y, np), errors(b.y, np)
    np.testing.assert_allclose(np.hypot(ea.x_e, ea.y_e), np.hypot(eb.x_e, eb.y_e), atol=1e-9)
