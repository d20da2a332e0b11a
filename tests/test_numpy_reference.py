"""The plain-NumPy closed loop of tests/numpy_loop.py (Fossen's matrix form, written from docs/model.md and
docs/model.md, nothing of auvjax's dynamics imported) against auvjax's trajectories: the paper's
scenario, and stressed runs (saturation, sensor noise with the engine's draws) state by state."""

import math

import numpy as np
import pytest
from numpy_loop import Loop, engine_draws

import auvjax.studies.paper
from auvjax.sim import config, kernels
from auvjax.systems import registry, yang_li

COLS = "x y psi u v r x_d y_d psi_d u_d v_d r_d".split()


def test_numpy_reference_agrees_with_jax_along_the_paper_scenario():
    loop = Loop({}, 1)
    np.testing.assert_array_equal(
        loop.y0()[:, 0], [1.0, 2.0, 0.0, 1.0, 0.0, 1.0, 3.0, 5.0, math.pi / 6, 5.0, 0.0, 0.4]
    )
    ys, Fs = loop.simulate(0.01, 3000)
    df = auvjax.studies.paper.timeseries(auvjax.studies.paper.scenario(dt=0.01, t_final=30.0))
    np.testing.assert_allclose(df[COLS].to_numpy(), ys[:, :, 0], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(df[["F_u", "F_r"]].to_numpy(), Fs[:, :, 0], rtol=1e-9, atol=1e-8)


#: Two cases each of saturation that binds in both inputs, sensor noise on every channel, both;
#: a stressor a case does not set is at its neutral value (no limit, no noise).
INF = np.inf
CASES = {
    "V_C": [0.3, 0.6, 0.3, 0.6, 0.2, 0.5],
    "beta_C": [1.0, 4.0, 1.0, 4.0, 2.0, 5.0],
    "x0": [-2.0, 4.0, -2.0, 4.0, 0.0, 6.0],
    "psi0": [0.5, -1.0, 0.5, -1.0, 0.0, 1.0],
    "r0": [0.2, -0.3, 0.2, -0.3, 0.5, 0.0],
    "F_u_max": [250.0, 400.0, INF, INF, 300.0, 200.0],
    "F_r_max": [40.0, 90.0, INF, INF, 60.0, 50.0],
    "noise_pos": [0.0, 0.0, 0.1, 0.03, 0.05, 0.1],
    "noise_psi": [0.0, 0.0, 0.05, 0.01, 0.02, 0.03],
    "noise_vel": [0.0, 0.0, 0.05, 0.1, 0.0, 0.02],
    "noise_r": [0.0, 0.0, 0.02, 0.05, 0.01, 0.0],
}
NOISY = [2, 3, 4, 5]
#: Tolerances relative to each state's and each input's largest magnitude over the run, per
#: case. The generic 12-state System integrates the same states with the same RK4 stages: only
#: round-off separates them (measured: 3e-15 in the states, 3e-14 in the inputs), so 1e-10. The
#: fast kernel integrates the error coordinates (the 12 states rebuilt from them): two RK4
#: discretisations of the same ODE, which differ by O(dt^4) = 1.6e-7 at dt = 0.02 s (measured:
#: 3.4e-7 in the states; 2.3e-6 in the inputs, which amplify it by the law's gains), so 2e-6 and
#: 2e-5.
TOL = {"generic": (1e-10, 1e-10), "fast": (2e-6, 2e-5)}


@pytest.mark.parametrize("system", ["generic", "fast"])
def test_stressed_trajectories_agree_with_the_numpy_loop_state_by_state(system):
    """Every state and applied input at every sample, the noise drawn as the engine draws it
    (seed 7, case indices 0 .. 5)."""
    sim = config.SimConfig(t_final=15.0, dt=0.02, dtype="float64", seed=7)
    n_steps, dt, _ = sim.steps
    columns = {k: np.asarray(v) for k, v in CASES.items()}
    n = len(columns["V_C"])
    kind = registry.paper() if system == "fast" else registry.system(yang_li.CONTROLLER, kernel="generic")
    traj = kernels.simulate(kind, columns, sim)
    got = np.stack([*traj.y.vehicle, *traj.y.ref], axis=1)  # (samples, 12, cases)
    F = np.stack(traj.controls, axis=1)
    ys, Fs = Loop(columns, n).simulate(dt, n_steps, engine_draws(sim.seed, np.arange(n), n_steps))
    tol_y, tol_F = TOL[system]
    scale, F_scale = np.abs(ys).max(axis=0), np.abs(Fs).max(axis=0)
    err_y = np.abs(got - ys).max(axis=0) / scale
    err_F = np.abs(F - Fs).max(axis=0) / F_scale
    assert (err_y <= tol_y).all(), err_y.max(axis=1)
    assert (err_F <= tol_F).all(), err_F.max(axis=1)
    # the comparison covers clipped inputs: the limits bind in both inputs where they are set
    limited = np.isfinite(columns["F_u_max"])
    assert (F_scale[:, limited] == np.stack([columns["F_u_max"], columns["F_r_max"]])[:, limited]).all()
    # and a noise that moves the path: without it the NumPy loop's states differ far beyond tol
    quiet = {k: v for k, v in columns.items() if not k.startswith("noise_")}
    ys0, _ = Loop(quiet, n).simulate(dt, n_steps)
    moved = np.abs(ys0 - ys).max(axis=0) / scale
    assert (moved[:, NOISY].max(axis=0) > 1e3 * tol_y).all()
