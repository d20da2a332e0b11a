"""Closed-loop identities of docs/model.md, checked by forward-mode differentiation along the flow."""

import jax
import jax.numpy as jnp
import numpy as np
from conftest import random_joint, random_params

from auvjax import Joint, errors
from auvjax.systems.yang_li import backstepping, closed_loop, lyapunov


def rate(fn, y, params):
    """d/dt fn(y) along the closed loop, by jax.jvp (independent of the code's own rates)."""
    return jax.jvp(lambda y_: fn(y_, params), (y,), (closed_loop(y, params),))[1]


def test_heading_subsystem_is_linear(rng):
    n = 256
    y, params = random_joint(rng, n), random_params(rng, n)
    e = errors(y)
    dr_e = rate(lambda y_, p: errors(y_).r_e, y, params)
    np.testing.assert_allclose(dr_e, -e.psi_e - params.gains.k4 * e.r_e, rtol=1e-11, atol=1e-11)


def test_z_u_identity(rng):
    n = 256
    y, params = random_joint(rng, n), random_params(rng, n)
    e, b = errors(y), backstepping(y, params)
    dz_u = rate(lambda y_, p: backstepping(y_, p).z_u, y, params)
    m11, m22 = params.vehicle.m11, params.vehicle.m22
    want = -params.gains.k3 * b.z_u - b.z + (m22 / m11) * e.v_e
    np.testing.assert_allclose(dz_u, want, rtol=1e-10, atol=1e-10)


def test_z_dot_is_the_exact_rate_of_z(rng):
    n = 256
    y, params = random_joint(rng, n), random_params(rng, n)
    dz = rate(lambda y_, p: backstepping(y_, p).z, y, params)
    np.testing.assert_allclose(backstepping(y, params).z_dot, dz, rtol=1e-11, atol=1e-11)


def test_V3_decreases_as_minus_k4_r_e_squared(rng):
    n = 128
    y, params = random_joint(rng, n), random_params(rng, n)
    dV3 = rate(lambda y_, p: lyapunov(y_, p)[2], y, params)
    np.testing.assert_allclose(dV3, -params.gains.k4 * errors(y).r_e ** 2, rtol=1e-11, atol=1e-12)


def heading_converged(rng, n):
    """States with psi = psi_d and r = r_d: where the reduced position subsystem applies."""
    y = random_joint(rng, n)
    s = y.vehicle._replace(psi=y.ref.psi, r=y.ref.r)
    return Joint(s, y.ref)


def reduced_rhs(y_e, z, v_e, z_u, u_c, r_d, params):
    """docs/model.md's reduced linear position subsystem, typed in from the page."""
    m11, m22, _, _, d22, _ = params.vehicle
    k1, k2, k3, _ = params.gains
    return (
        -k1 * r_d * y_e - r_d * z + v_e,
        r_d * (1 + k1**2) * y_e + (k1 * r_d - k2) * z + z_u - k1 * v_e + 2 * u_c,
        (m11 / m22) * r_d * k2 * z - (d22 / m22) * v_e - (m11 / m22) * r_d * z_u,
        -z + (m22 / m11) * v_e - k3 * z_u,
    )


def test_full_loop_restricts_to_the_reduced_system(rng):
    n = 256
    y, params = heading_converged(rng, n), random_params(rng, n)
    e, b = errors(y), backstepping(y, params)
    got = rate(
        lambda y_, p: (errors(y_).y_e, backstepping(y_, p).z, errors(y_).v_e, backstepping(y_, p).z_u),
        y,
        params,
    )
    want = reduced_rhs(e.y_e, b.z, e.v_e, b.z_u, b.u_c, y.ref.r, params)
    for name, g, w in zip(("y_e", "z", "v_e", "z_u"), got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-10, atol=1e-10, err_msg=name)


def test_V2_rate_matches_the_symbolic_formula(rng):
    """d/dt V2 of the code, at heading-converged states, equals docs/model.md's V2' (re-derived in sympy)."""
    n = 256
    y, params = heading_converged(rng, n), random_params(rng, n)
    e, b = errors(y), backstepping(y, params)
    m11, m22, _, _, d22, _ = params.vehicle
    k1, k2, k3, _ = params.gains
    r_d = y.ref.r
    y_e, z, v_e, z_u, u_c = e.y_e, b.z, e.v_e, b.z_u, b.u_c
    spec = (
        -k1 * r_d * y_e**2
        + y_e * v_e
        + k1**2 * r_d * y_e * z
        - (k2 - k1 * r_d) * z**2
        + (k2 * m22 / m11 - k1) * z * v_e
        - (m22 * d22 / (m11**2 * r_d)) * v_e**2
        - k3 * z_u**2
        + 2 * z * u_c
    )
    dV2 = rate(lambda y_, p: lyapunov(y_, p)[1], y, params)
    np.testing.assert_allclose(dV2, spec, rtol=1e-9, atol=1e-9)


def test_controller_is_pure_and_jittable(rng):
    y, params = random_joint(rng, 8), random_params(rng, 8)
    a = jax.jit(closed_loop)(y, params)
    b = closed_loop(y, params)
    for x1, x2 in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(x1, x2, rtol=1e-13, atol=1e-12)
    assert all(leaf.dtype == jnp.float64 for leaf in jax.tree.leaves(a))
