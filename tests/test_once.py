"""auvjax.systems.once: the same values, the identity under differentiation, and on a CPU a value
shared by many outputs computed once (the reason it exists: docs/remus_speed.md)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from auvjax.systems.once import once

SPECIAL = [1.5, -2.25, np.nan, np.inf, -np.inf, 0.0, -0.0, 1e-40, -3.4e38]


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_same_bits(dtype):
    with jax.enable_x64(dtype == "float64"):
        rng = np.random.default_rng(0)
        x = np.concatenate([np.asarray(SPECIAL), rng.standard_normal(50) * 10.0 ** rng.integers(-30, 30, 50)])
        x = x.astype(dtype)
        got = np.asarray(jax.jit(once)(jnp.asarray(x)))
        assert got.dtype == x.dtype
        np.testing.assert_array_equal(got.view(f"u{x.itemsize}"), x.view(f"u{x.itemsize}"))


def test_tree_and_passthrough():
    tree = {"a": jnp.arange(3.0), "b": (2.0, jnp.arange(3)), "c": jnp.float32(4.0)}
    out = once(tree)
    assert out["b"][0] == 2.0 and isinstance(out["b"][0], float)
    assert out["b"][1].dtype == jnp.arange(3).dtype
    np.testing.assert_array_equal(out["a"], tree["a"])
    assert out["c"] == 4.0


def test_identity_under_differentiation():
    def f(x):
        return jnp.sum(jnp.sin(once(x * x)) * x)

    def g(x):
        return jnp.sum(jnp.sin(x * x) * x)

    x = jnp.linspace(-2.0, 2.0, 7)
    np.testing.assert_array_equal(jax.jit(jax.grad(f))(x), jax.jit(jax.grad(g))(x))
    np.testing.assert_array_equal(
        jax.jit(jax.vmap(jax.grad(f)))(x[:, None]), jax.vmap(jax.grad(g))(x[:, None])
    )
    np.testing.assert_array_equal(jax.hessian(f)(x), jax.hessian(g)(x))


def _cosines(fn):
    x = jnp.linspace(0.0, 1.0, 4096, dtype=jnp.float32)
    return jax.jit(fn).lower(x).compile().as_text().count(" cosine(")


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="the CPU backend's fusion")
def test_shared_value_computed_once_on_cpu():
    """Ten outputs share ``cos(x)``: XLA's CPU fusion computes it in each of their fusions, and
    once with it."""

    def outputs(shared):
        def fn(x):
            c = shared(jnp.cos(x))
            return jnp.stack([(c * x + i) ** 2 + c for i in range(10)])

        return fn

    assert _cosines(outputs(lambda c: c)) > 1  # (what once is for: if this fails, XLA changed)
    assert _cosines(outputs(once)) == 1
