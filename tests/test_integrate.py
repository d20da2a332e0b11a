"""The RK4 integrator: order 4 in dt, decimation, dtypes, batches."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_joint

from auvjax import Params, closed_loop_inputs, paper_initial_state
from auvjax.sim.integrate import n_steps_for
from auvjax.sim.integrate import simulate as integrate


def simulate(y0, params=Params(), **kw):
    """The paper's 12-state loop through the generic integrator (float64 unless asked)."""
    return integrate(closed_loop_inputs, y0, params, **{"dtype": jnp.float64, **kw})


def final_state(dt, t_final=4.0, dtype=jnp.float64):
    n, dt = n_steps_for(t_final, dt)
    traj = simulate(paper_initial_state(), Params(), dt=dt, n_steps=n, save_every=n, dtype=dtype)
    return np.array([leaf[-1] for leaf in jax.tree.leaves(traj.y)])


def test_rk4_converges_with_order_four():
    # the transient of the paper's scenario (large initial errors), where the solution has curvature
    dts = [0.08, 0.04, 0.02, 0.01]
    finals = [final_state(dt) for dt in dts]
    exact = final_state(0.00125)
    errs = [np.linalg.norm(f - exact) for f in finals]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    np.testing.assert_allclose(orders, 4.0, atol=0.25)


def test_decimated_samples_are_the_full_samples():
    y0 = paper_initial_state()
    full = simulate(y0, dt=0.01, n_steps=200)
    dec = simulate(y0, dt=0.01, n_steps=200, save_every=20)
    assert dec.t.shape == (11,)
    for a, b in zip(jax.tree.leaves(dec), jax.tree.leaves(full), strict=True):
        np.testing.assert_array_equal(a, b[::20])


def test_float32_runs_in_float32_and_stays_close_to_float64():
    y0 = paper_initial_state()
    t32 = simulate(y0, dt=0.01, n_steps=1000, save_every=1000, dtype=jnp.float32)
    t64 = simulate(y0, dt=0.01, n_steps=1000, save_every=1000)
    assert {leaf.dtype for leaf in jax.tree.leaves(t32)} == {jnp.dtype("float32")}
    assert {leaf.dtype for leaf in jax.tree.leaves(t64)} == {jnp.dtype("float64")}
    for a, b in zip(jax.tree.leaves(t32.y), jax.tree.leaves(t64.y), strict=True):
        np.testing.assert_allclose(a, b, atol=5e-3, rtol=1e-4)


def test_a_batch_equals_a_loop_over_single_cases(rng):
    y0 = random_joint(rng, 5)
    y0 = y0._replace(ref=y0.ref._replace(r=np.full(5, 0.4)))
    batch = simulate(y0, dt=0.02, n_steps=100, save_every=50)
    for i in range(5):
        single = simulate(jax.tree.map(lambda a, i=i: a[i], y0), dt=0.02, n_steps=100, save_every=50)
        for a, b in zip(jax.tree.leaves(batch), jax.tree.leaves(single), strict=True):
            np.testing.assert_allclose(a[..., i] if a.ndim > 1 else a, b, rtol=1e-13, atol=1e-12)


def test_vmap_over_simulate_equals_the_broadcast_batch(rng):
    y0 = random_joint(rng, 4)
    y0 = y0._replace(ref=y0.ref._replace(r=np.full(4, 0.4)))
    run = lambda y: simulate(y, dt=0.02, n_steps=50, save_every=50).y  # noqa: E731
    vm = jax.vmap(run, out_axes=1)(y0)
    bc = run(y0)
    for a, b in zip(jax.tree.leaves(vm), jax.tree.leaves(bc), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize(("t_final", "dt"), [(30.0, 0.01), (1.0, 0.3), (2.0, 2.0), (0.1, 0.07)])
def test_steps_land_on_t_final(t_final, dt):
    n, dt_used = n_steps_for(t_final, dt)
    assert dt_used <= dt * (1 + 1e-12)
    assert n * dt_used == pytest.approx(t_final, rel=1e-12)
    assert (n - 1) * dt < t_final


def test_save_every_must_divide_n_steps():
    with pytest.raises(ValueError, match="multiple of save_every"):
        simulate(paper_initial_state(), dt=0.01, n_steps=10, save_every=3)
