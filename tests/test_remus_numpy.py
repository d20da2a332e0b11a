"""auvjax's REMUS 100 vector field against the independent NumPy one (``auvjax/studies/numpy_remus.py``).

Two ports of Fossen's equations written apart must give the same derivative in float64: 500 random
states (vmapped JAX against one batch call of NumPy) that cover roll to 1 rad, pitch to 1.2 rad,
any heading, astern and sideways motion, fins and rpm past their limits, reverse rpm and currents
to 1 m/s from any direction, with every tenth state a corner: at rest in the water, zero speed over
ground, no current, actuators exactly at a limit, zero rpm.

The comparison is relative to ``max(|jax|, FLOOR * scale)``, ``scale`` the component's largest
magnitude over the batch: a component that is zero in exact arithmetic comes back from both as
rounding noise (``M^-1`` times forces up to ~1e3 leaves ~1e-15), which no relative measure of its
own can hold.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from auvjax.studies import numpy_remus as NR
from auvjax.systems import remus100 as R

RTOL = 1e-9
FLOOR = 1e-5
N = 500


def random_cases(n: int, seed: int = 28):
    rng = np.random.default_rng(seed)
    u = rng.uniform
    deg = np.pi / 180
    state = np.column_stack(
        [
            u(-50, 50, n), u(-50, 50, n), u(0, 100, n),
            u(-1, 1, n), u(-1.2, 1.2, n), u(-np.pi, np.pi, n),
            u(-1, 3, n), u(-1, 1, n), u(-1, 1, n),
            u(-1, 1, n), u(-1, 1, n), u(-1, 1, n),
            u(-25, 25, n) * deg, u(-25, 25, n) * deg, u(-1800, 1800, n),
        ]
    )  # fmt: skip
    command = np.column_stack([u(-25, 25, n) * deg, u(-25, 25, n) * deg, u(-1800, 1800, n)])
    current = np.column_stack([u(0, 1, n), u(-np.pi, np.pi, n)])
    for k, i in enumerate(range(0, n, 10)):
        kind = k % 6
        if kind == 0:  # at rest in the water: speed over ground equals the current's
            psi, V, b = state[i, 5], current[i, 0], current[i, 1]
            state[i, 6:12] = [V * np.cos(b - psi), V * np.sin(b - psi), 0, 0, 0, 0]
        elif kind == 1:  # zero speed over ground in a current
            state[i, 6:12] = 0.0
        elif kind == 2:  # no current
            current[i] = 0.0
        elif kind == 3:  # actuators exactly at their limits
            state[i, 12:15] = [15 * deg, -15 * deg, 1525.0]
        elif kind == 4:  # zero rpm, zero fins, at rest, no current
            state[i, 6:15] = 0.0
            current[i] = 0.0
        else:  # straight cruise at full rpm
            state[i, 3:5] = 0.0
            state[i, 7:14] = 0.0
            state[i, 6], state[i, 14] = 2.5, 1525.0
    return state, command, current


def jax_field(state, command, current):
    with jax.enable_x64(True):
        f = jax.jit(jax.vmap(R.vector_field))
        out = f(jnp.asarray(state), jnp.asarray(command), jnp.asarray(current))
        assert out.dtype == jnp.float64
        return np.asarray(out)


def assert_close(out, ref, rtol=RTOL):
    scale = np.abs(ref).max(axis=0, keepdims=True)
    rel = np.abs(out - ref) / np.maximum(np.abs(ref), FLOOR * scale)
    worst = np.unravel_index(rel.argmax(), rel.shape)
    assert rel.max() < rtol, f"case {worst[0]}, component {worst[1]}: {out[worst]!r} vs {ref[worst]!r}"


@pytest.fixture(scope="module")
def cases():
    s, c, v = random_cases(N)
    return s, c, v, jax_field(s, c, v)


def test_numpy_equals_auvjax_at_random_states(cases):
    s, c, v, ref = cases
    out = NR.vector_field_rows(s, c, v)
    assert out.shape == (N, 15)
    assert np.isfinite(out).all()
    assert_close(out, ref)


def test_layouts_and_single_vehicle_agree(cases):
    s, c, v, _ = cases
    rows = NR.vector_field_rows(s, c, v)
    cols = NR.vector_field(s.T, c.T, v.T)
    np.testing.assert_array_equal(cols.T, rows)
    for i in (0, 7, 123):
        np.testing.assert_allclose(NR.vector_field(s[i], c[i], v[i]), rows[i], rtol=1e-14, atol=1e-14)


def test_numpy_agrees_with_fossens_own_derivatives():
    """The NumPy port against the fixture that PythonVehicleSimulator itself produced
    (tests/test_remus100.py describes it): the peer is checked against the source, not only
    against auvjax."""
    data = np.load(__file__.rsplit("/", 1)[0] + "/data/remus100_fossen.npz")
    out = NR.vector_field_rows(data["state"], data["command"], data["current"])
    # his derivatives are step differences (h = 1000 s), good to ~1e-13 absolute, not to rounding
    assert_close(out, data["derivative"], rtol=1e-6)


def test_constants_match_the_documented_values():
    rm = NR.Remus()
    np.testing.assert_allclose(rm.m, 31.029, rtol=1e-4)
    np.testing.assert_allclose(np.diag(rm.M), [31.868, 60.467, 60.467, 0.15803, 7.4664, 7.4540], rtol=1e-4)
    np.testing.assert_allclose(rm.cd_2d, 1.1977, rtol=1e-4)
    with jax.enable_x64(True):
        np.testing.assert_allclose(rm.M, np.asarray(R.mass_matrix()), rtol=1e-13, atol=1e-15)


def test_neutral_vehicle_at_rest_stays_at_rest():
    s = np.zeros(15)
    s[2] = 10.0
    out = NR.vector_field(s, np.zeros(3), np.zeros(2))
    np.testing.assert_array_equal(out, np.zeros(15))


def test_rk4_matches_auvjax_over_a_few_steps(cases):
    s, c, v, _ = cases
    s, c, v = s[:64], c[:64], v[:64]
    # commands inside the limits, so that no actuator state runs past its clip within the horizon
    c = np.clip(c, [-0.2, -0.2, -1500], [0.2, 0.2, 1500])
    s = s.copy()
    s[:, 12:15] = np.clip(s[:, 12:15], [-0.2, -0.2, -1500], [0.2, 0.2, 1500])
    dt, n = 0.02, 25
    out = NR.rk4(s.T, c.T, v.T, dt, n).T
    with jax.enable_x64(True):
        f = jax.vmap(R.vector_field)

        @jax.jit
        def run(x):
            def step(x, _):
                k1 = f(x, c, v)
                k2 = f(x + 0.5 * dt * k1, c, v)
                k3 = f(x + 0.5 * dt * k2, c, v)
                k4 = f(x + dt * k3, c, v)
                return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

            return jax.lax.scan(step, x, None, length=n)[0]

        ref = np.asarray(run(jnp.asarray(s)))
    assert_close(out, ref, rtol=1e-8)
