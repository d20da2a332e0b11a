"""REMUS 100's componentwise forms against the direct ones they replace (issue 28).

The closed-form cross-flow strip sum (``remus100.cross_flow``: the sign of ``v + x_i r`` changes
at most once along the strips, so each side's sum is a polynomial) against the 21-point sum, at
random and edge inputs, to rounding relative to the sum of the terms' magnitudes (a sum that is
zero by symmetry, as in pure yaw, has no relative measure of its own), with finite gradients
everywhere and equal to the strip sum's; the field with its parameters known at trace time (the
constants as float64 Python floats, ``M^-1`` formed blockwise) against the same parameters traced
(a ``vmap`` over them) and against the matrix forms.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from auvjax.systems import remus100 as R

P = R.Remus100Params()
L = P.L
DX = L / R.N_STRIPS
X = -L / 2 + DX * np.arange(R.N_STRIPS + 1)
K = -0.5 * P.rho * P.diam * P.cd_2d * DX


def strips(v, r):
    """The 21-point sum in float64 NumPy, and the sums of the terms' magnitudes (the scale)."""
    s = v[..., None] + X * r[..., None]
    t = np.abs(s) * s
    return K * t.sum(-1), K * (X * t).sum(-1), abs(K) * np.abs(t).sum(-1), abs(K) * np.abs(X * t).sum(-1)


def edge_inputs():
    """Zero, signs, sign changes exactly on a strip point and just beside it, the end points,
    ``t = -v/r`` beyond the hull either way, tiny and huge ratios."""
    v, r = [], []
    for x in [*X, 0.0, L / 2 * (1 + 1e-15), -L / 2 * (1 + 1e-15), 0.5 * DX, -0.5 * DX, 3 * L, -3 * L]:
        for rr in (1.0, -1.0, 0.3, -2.5e-3):
            for eps in (0.0, 1e-15, -1e-15, 1e-9):
                v.append(-(x + eps) * rr)  # t = x + eps
                r.append(rr)
    for vv in (0.0, 1.0, -1.0, 1e-300, -1e-300, 1e3):
        for rr in (0.0, 1e-300, -1e-300, 1e-12, -1e-12, 5e-324, -5e-324):
            v.append(vv)
            r.append(rr)
    return np.array(v), np.array(r)


@pytest.fixture(scope="module")
def x64():
    with jax.enable_x64(True):
        yield


def closed(v, r):
    return [np.asarray(a) for a in jax.jit(R.cross_flow, static_argnums=2)(jnp.asarray(v), jnp.asarray(r), P)]


def test_closed_form_equals_the_strip_sum_at_random_inputs(x64):
    rng = np.random.default_rng(28)
    v = np.concatenate([rng.normal(size=4000), rng.normal(size=2000) * 1e-3, rng.uniform(-5, 5, 2000)])
    r = np.concatenate([rng.normal(size=4000), rng.normal(size=2000), rng.uniform(-0.01, 0.01, 2000)])
    Y, N = closed(v, r)
    Y0, N0, sY, sN = strips(v, r)
    assert np.max(np.abs(Y - Y0) / sY) < 1e-12
    assert np.max(np.abs(N - N0) / sN) < 1e-12


def test_closed_form_equals_the_strip_sum_at_edges(x64):
    v, r = edge_inputs()
    Y, N = closed(v, r)
    Y0, N0, sY, sN = strips(v, r)
    assert np.all(np.isfinite(Y)) and np.all(np.isfinite(N))
    zero = sY == 0  # v = r = 0, or products that underflow to 0 in both
    np.testing.assert_array_equal(Y[zero], 0.0)
    assert np.max(np.abs(Y - Y0)[~zero] / sY[~zero]) < 1e-12
    assert np.max(np.abs(N - N0)[~zero] / sN[~zero]) < 1e-12


def test_closed_form_equals_the_jax_strip_sum_in_both_precisions():
    rng = np.random.default_rng(3)
    v, r = rng.normal(size=512), rng.normal(size=512)
    Y0, N0, sY, sN = strips(v, r)
    for dtype, tol in ((jnp.float32, 2e-6), (jnp.float64, 1e-12)):
        with jax.enable_x64(dtype == jnp.float64):
            a, b = jnp.asarray(v, dtype), jnp.asarray(r, dtype)
            Y, N = R.cross_flow(a, b, P)
            Ys, Ns = R._cross_flow_strips(a, b, P)
            assert Y.dtype == dtype and N.dtype == dtype
            assert np.max(np.abs(np.asarray(Y, float) - Y0) / sY) < tol
            assert np.max(np.abs(np.asarray(Ys, float) - Y0) / sY) < tol
            assert np.max(np.abs(np.asarray(N, float) - N0) / sN) < tol


@pytest.mark.parametrize("v, r", [(0.0, 0.0), (0.0, 0.4), (0.3, 0.0), (-0.3, 0.0), (0.2, -0.25), (0.4, 1.0)])
def test_gradients_are_finite_and_equal_the_strip_sums(x64, v, r):
    """At ``v = r = 0``, ``r = 0``, a sign change on a strip point (``t = 0.8 = x_20``, ``t = -0.4``)."""

    def both(f):
        return jax.jacfwd(lambda a: jnp.stack(f(a[0], a[1], P)))(jnp.array([v, r]))

    J, J0 = np.asarray(both(R.cross_flow)), np.asarray(both(R._cross_flow_strips))
    assert np.all(np.isfinite(J))
    np.testing.assert_allclose(J, J0, rtol=1e-12, atol=1e-12 * np.abs(J0).max() + 1e-300)
    g = jax.grad(lambda a: R.cross_flow(a[0], a[1], P)[1] ** 2 + R.cross_flow(a[0], a[1], P)[0])(
        jnp.array([v, r])
    )
    assert np.all(np.isfinite(np.asarray(g)))


def test_design_model_secants_unchanged(x64):
    """``design_model`` takes the cross-flow secants at ``r = 0`` and ``v = 0`` (closed form there)."""
    for v_amp, r_amp in ((0.1, 0.0), (0.0, 0.2), (0.3, 0.05)):
        dm = R.design_model(1.5, v_amp=v_amp, r_amp=r_amp)
        d22 = R.derived(P).D_lin[1] * np.exp(-P.fade * 1.5)
        if v_amp:
            d22 = d22 - R._cross_flow_strips(jnp.asarray(v_amp), jnp.asarray(0.0), P)[0] / v_amp
        np.testing.assert_allclose(dm.d22, d22, rtol=1e-13)


def random_states(n, seed=5):
    rng = np.random.default_rng(seed)
    u = rng.uniform
    s = np.column_stack(
        [rng.normal(size=(n, 3)), u(-1, 1, (n, 2)), u(-np.pi, np.pi, n), u(-1, 3, n),
         rng.normal(size=(n, 5)), u(-0.4, 0.4, (n, 2)), u(-1800, 1800, n)]
    )  # fmt: skip
    c = np.column_stack([rng.uniform(-0.4, 0.4, (n, 2)), rng.uniform(-1800, 1800, n)])
    cur = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-np.pi, np.pi, n)])
    return s, c, cur


def test_known_and_traced_parameters_give_the_same_field(x64):
    """Parameters known at trace time (Python floats: zeros dropped, ``M^-1`` in float64 blockwise)
    and the same parameters as traced arrays (every term kept, ``M^-1`` by elimination)."""
    s, c, cur = random_states(300)
    known = np.asarray(jax.jit(R.vector_field)(s.T, c.T, cur.T))
    traced_p = jax.tree.map(jnp.asarray, P)
    traced = np.asarray(jax.jit(R.vector_field)(s.T, c.T, cur.T, traced_p))
    scale = np.abs(known).max(axis=1, keepdims=True)
    assert np.max(np.abs(known - traced) / scale) < 1e-13
    rows = np.asarray(jax.jit(jax.vmap(R.vector_field))(s, c, cur)).T  # a single case at a time
    assert np.max(np.abs(known - rows) / scale) < 1e-13


def test_inverse_mass_forms(x64):
    M = np.asarray(R.mass_matrix())
    ref = np.linalg.inv(M)
    blocks = R._block_inverse(M)
    np.testing.assert_allclose(blocks, ref, rtol=1e-13, atol=1e-15 * np.abs(ref).max())
    assert np.count_nonzero(blocks) == 10  # {u, q}, {v, p} coupled by z_g; w and r alone
    np.testing.assert_allclose(
        np.array(R._inverse(jnp.asarray(M))), ref, rtol=1e-12, atol=1e-14 * np.abs(ref).max()
    )
    # a CG offset along all three axes couples everything: still the inverse
    M2 = np.asarray(R.mass_matrix(P._replace(x_g=0.01, y_g=-0.02)))
    np.testing.assert_allclose(
        np.array(R._inverse(jnp.asarray(M2))), np.linalg.inv(M2), rtol=1e-11, atol=1e-13
    )
    np.testing.assert_allclose(R._block_inverse(M2), np.linalg.inv(M2), rtol=1e-12, atol=1e-14)


def test_field_off_the_default_zero_pattern(x64):
    """Off the default zero pattern (CG off the axis, not neutrally buoyant: M^-1 full, every
    restoring term nonzero), the known path against the traced one, which keeps every term."""
    p = P._replace(x_g=0.01, y_g=-0.005, B_over_W=1.02, x_b=0.003)
    s, c, cur = random_states(50, seed=9)
    known = np.asarray(jax.jit(R.vector_field, static_argnums=3)(s.T, c.T, cur.T, p))
    traced = np.asarray(jax.jit(R.vector_field)(s.T, c.T, cur.T, jax.tree.map(jnp.asarray, p)))
    scale = np.abs(known).max(axis=1, keepdims=True)
    assert np.max(np.abs(known - traced) / scale) < 1e-12
