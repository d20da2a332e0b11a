"""The RK4 integrator: order 4 in dt, decimation, dtypes, batches."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import random_joint

from auvjax import Params, paper_initial_state
from auvjax.sim.integrate import n_steps_for
from auvjax.sim.integrate import solve as integrate
from auvjax.systems.yang_li import closed_loop_inputs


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


def toy_metrics(rate, x0, diverge, t_final=4.0, dt=0.01):
    """metrics_run on a scalar ODE ``x' = rate(x)`` whose error is ``x`` itself (float64)."""
    from auvjax.sim.integrate import metrics_run
    from auvjax.systems.params import Inputs

    def rhs(x, k, d):
        return rate(x), Inputs(F_u=jnp.zeros_like(x), F_r=jnp.zeros_like(x))

    def observe(x, k):
        return x**2, x**2, jnp.full_like(x, jnp.nan)

    n, h = n_steps_for(t_final, dt)
    with jax.enable_x64(True):
        m = metrics_run(
            rhs, jnp.asarray(x0, jnp.float64), None, observe, dt=jnp.float64(h), n_steps=n,
            n_tail=n // 4, settle_tol=jnp.float64(0.1), diverge=jnp.float64(diverge),
        )  # fmt: skip
        return jax.tree.map(np.asarray, m)


def test_a_transient_past_the_bound_that_comes_back_is_ok_and_its_peak_is_reported():
    # x' = -x from 5: past the bound 2 for ln(2.5) s, then back; the peak is the initial 5 exactly
    m = toy_metrics(lambda x: -x, [5.0, -3.0], diverge=2.0)
    assert m.status.tolist() == [0, 0]
    np.testing.assert_allclose(m.peak_err, [5.0, 3.0], rtol=1e-15)
    np.testing.assert_allclose(m.final_pos_err, [5 * np.exp(-4), 3 * np.exp(-4)], rtol=1e-9)


def test_divergence_is_past_the_bound_at_the_end_or_past_it_before_a_nan():
    # x' = x from 1: e^4 = 54.6 at the end, past the bound 10 over the whole tail: diverged;
    # from 1e-3 it ends at 0.055, below the bound: ok, not diverged
    grow = toy_metrics(lambda x: x, [1.0, 1e-3], diverge=10.0)
    assert grow.status.tolist() == [2, 0]
    assert np.isinf(grow.tail_pos_err[0]) and np.isinf(grow.peak_err[0])
    np.testing.assert_allclose(grow.peak_err[1], 1e-3 * np.exp(4), rtol=1e-9)
    # x' = x^2 from 1 blows up at t = 1 (inf, then NaN): it passed the bound first, so diverged;
    # a NaN from the start never passed it: nonfinite
    blow = toy_metrics(lambda x: x**2, [1.0, np.nan], diverge=10.0)
    assert blow.status.tolist() == [2, 1]


def test_the_staged_step_is_rk4_step_and_differentiates_alike(rng):
    # the engine's time loops take RK4's last three stages in a loop (so that XLA computes each
    # once); on a pytree with a scalar leaf, compiled, it is the textbook step to rounding
    from auvjax.sim.integrate import rk4_step, rk4_step_staged

    def f(y, p):
        a, b, c = y
        return (-p * a + jnp.sin(b), a * b - c, jnp.asarray(0.3, a.dtype))

    with jax.enable_x64(True):
        y = (jnp.asarray(rng.normal(size=5)), jnp.asarray(rng.normal(size=5)), jnp.float64(0.7))
        p, dt = jnp.float64(1.3), jnp.float64(0.05)

        def steps(stepper, y, p):
            return jax.lax.fori_loop(0, 40, lambda _, y_: stepper(f, y_, dt, p, f(y_, p)), y)

        plain = jax.jit(lambda y, p: steps(rk4_step, y, p))(y, p)
        staged = jax.jit(lambda y, p: steps(rk4_step_staged, y, p))(y, p)
        for a, b in zip(plain, staged, strict=True):
            assert a.shape == b.shape
            np.testing.assert_allclose(b, a, rtol=1e-13, atol=1e-14)

        def loss(stepper):
            return jax.grad(lambda p: jnp.sum(steps(stepper, y, p)[0] ** 2))(p)

        np.testing.assert_allclose(loss(rk4_step_staged), loss(rk4_step), rtol=1e-12)
