"""REMUS 100's vector field against Fossen's own code, and the identities it must satisfy.

The fixture ``tests/data/remus100_fossen.npz`` holds 200 states, commands and currents and the
derivatives that PythonVehicleSimulator itself (commit c717e07, stored in the file with the date
it was made) gives there. It was made outside this repository, none of his code or of the script
that ran it being committed: his ``vehicles/remus100.py`` with ``lib/gnc.py``, ``control.py`` and
``guidance.py`` (the imports it needs) under empty package ``__init__`` files, run with NumPy on
random states: positions, roll in +-1 rad, pitch in +-1.2 rad, any heading, ``u`` in [-1, 3]
m/s, ``v, w`` in +-1 m/s, rates in +-1 rad/s, fins in +-25 deg (over the 15 deg limits), rpm in
+-1800 (over the 1525 limit, reverse included), the same ranges for the commands, currents up to
1 m/s from any direction; every tenth state has zero speed over ground, zero speed and zero
current, the vehicle at rest in the water, fins and rpm exactly at the limits, reverse rpm, zero
rpm, or straight cruise. His ``dynamics(eta, nu, u_actual, u_control, h)`` returns ``nu + h nu'``
and ``sat(u_actual) + h u'``, so each derivative is the difference of his steps at ``h = 1000`` s
and ``h = 0`` over 1000 (exact for a step of that form, and free of the snap of an over-limit
actuator back to its limit); ``eta'`` likewise from his ``attitudeEuler``. At ``h = 0.02`` s his
``(next - state)/h`` was checked to match for ``nu``.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from auvjax.systems import remus100 as R
from auvjax.systems.params import Vehicle

DATA = np.load(__file__.rsplit("/", 1)[0] + "/data/remus100_fossen.npz")
P = R.Remus100Params()

# A component that is zero in exact arithmetic comes back as rounding noise: ``M^-1`` times sums of
# terms up to ~1e3 N leaves ~1e-15 (case 176's yaw acceleration is 1.4e-15 here, 2.9e-15 in his).
# Relative to max(|ref|, 1e-8), the 1e-6 tolerance allows 1e-14 absolute there, ten times that
# noise (about 50 ulp of a unit-size derivative). Every other component is held to 1e-6 relative
# but one (1.03e-9, held to 1e-5); the worst relative difference above 1e-12 is 4e-11 (2e-11
# before the componentwise forms of issue 28: both rounding).
FLOOR = 1e-8

# compiled once for the file: eager JAX re-traces every op of the 6-DOF model on each call
FIELD = jax.jit(R.vector_field)
JACOBIAN = jax.jit(jax.jacfwd(R.vector_field, argnums=(0, 1, 2)))
GRAD = jax.jit(jax.grad(lambda s, c, v: jnp.sum(R.vector_field(s, c, v) ** 2)))


def test_fixture_is_from_the_named_commit():
    assert str(DATA["commit"]) == "c717e073d7a839dcb5956cf20c595132f1fa249a"
    assert DATA["state"].shape == (200, 15) and DATA["derivative"].shape == (200, 15)


def test_vector_field_agrees_with_fossen():
    f = jax.jit(jax.vmap(R.vector_field))
    out = np.asarray(f(DATA["state"], DATA["command"], DATA["current"]))
    ref = DATA["derivative"]
    rel = np.abs(out - ref) / np.maximum(np.abs(ref), FLOOR)
    worst = np.unravel_index(rel.argmax(), rel.shape)
    assert rel.max() < 1e-6, f"case {worst[0]}, component {worst[1]}: {out[worst]} vs {ref[worst]}"


def test_jit_and_vmap_equal_the_single_call():
    s, c, v = DATA["state"][:16], DATA["command"][:16], DATA["current"][:16]
    batch = np.asarray(jax.jit(jax.vmap(R.vector_field))(s, c, v))
    single = np.stack([np.asarray(FIELD(s[i], c[i], v[i])) for i in range(16)])
    np.testing.assert_allclose(batch, single, rtol=1e-13, atol=1e-13)


def test_state_major_batches_equal_the_single_call():
    """A batch on the trailing axes, ``(15, N)`` and ``(15, 2, 8)``, the command and current
    broadcast from a single case, equals the case-by-case call (what the engine hands over)."""
    s, c, v = DATA["state"][:16], DATA["command"][:16], DATA["current"][:16]
    single = np.stack([np.asarray(FIELD(s[i], c[i], v[i])) for i in range(16)])
    flat = np.asarray(FIELD(s.T, c.T, v.T)).T
    np.testing.assert_allclose(flat, single, rtol=1e-13, atol=1e-13)
    grid = np.asarray(FIELD(s.T.reshape(15, 2, 8), c.T.reshape(3, 2, 8), v.T.reshape(2, 2, 8)))
    np.testing.assert_allclose(grid.reshape(15, 16).T, single, rtol=1e-13, atol=1e-13)
    one = np.asarray(FIELD(s.T, c[0], v[0]))  # one command and current for all
    ref = np.stack([np.asarray(FIELD(s[i], c[0], v[0])) for i in range(16)])
    np.testing.assert_allclose(one.T, ref, rtol=1e-13, atol=1e-13)


def test_vmap_over_parameters():
    """Parameters are leaves: a batch of them is a vmap, and each row equals its own call."""
    masses = jnp.array([0.9, 1.0, 1.1]) * P.rho
    params = P._replace(rho=masses)
    axes = R.Remus100Params(*([None] * len(P)))._replace(rho=0)
    s, c, v = DATA["state"][3], DATA["command"][3], DATA["current"][3]
    batch = jax.jit(jax.vmap(R.vector_field, in_axes=(None, None, None, axes)))(s, c, v, params)
    for i, rho in enumerate(masses):
        np.testing.assert_allclose(batch[i], FIELD(s, c, v, P._replace(rho=rho)), rtol=1e-13)


@pytest.mark.parametrize("n", [0.0, 800.0, -800.0])
def test_gradients_finite_at_zero_relative_velocity(n):
    """At ``nu = 0`` and no current every sqrt and atan2 sits at zero: the gradient must not be NaN."""
    state = jnp.zeros(15).at[4].set(0.1).at[12].set(0.05).at[14].set(n)
    command = jnp.array([0.1, -0.1, 1000.0])
    for current in (jnp.zeros(2), jnp.array([0.0, 1.0])):
        for j in JACOBIAN(state, command, current):
            assert np.all(np.isfinite(j))
        assert np.all(np.isfinite(GRAD(state, command, current)))


def test_gradient_finite_at_rest_in_the_water():
    """Vehicle drifting with the current: ``nu_r = 0`` with ``nu != 0``."""
    V_c, beta_c, psi = 0.4, 0.7, -0.3
    state = jnp.zeros(15).at[5].set(psi)
    state = state.at[6].set(V_c * jnp.cos(beta_c - psi)).at[7].set(V_c * jnp.sin(beta_c - psi))
    assert np.all(np.isfinite(GRAD(state, jnp.zeros(3), jnp.array([V_c, beta_c]))))


def test_pure_yaw_kinematics():
    """Level, heading psi, surge u and yaw rate r: ``x' = u cos psi``, ``y' = u sin psi``, ``psi' = r``."""
    psi, u, r = 0.8, 1.3, 0.2
    eta = jnp.array([1.0, 2.0, 3.0, 0.0, 0.0, psi])
    nu = jnp.array([u, 0.0, 0.0, 0.0, 0.0, r])
    np.testing.assert_allclose(
        R.kinematics(eta, nu), [u * np.cos(psi), u * np.sin(psi), 0, 0, 0, r], atol=1e-15
    )


def test_rotation_is_orthonormal():
    Rm = R.rotation(0.3, -0.7, 2.1)
    np.testing.assert_allclose(Rm.T @ Rm, np.eye(3), atol=1e-14)
    assert np.isclose(np.linalg.det(Rm), 1.0)


def test_mass_matrix_symmetric_positive_definite():
    M = np.asarray(R.mass_matrix())
    np.testing.assert_allclose(M, M.T, atol=0)
    assert np.linalg.eigvalsh(M).min() > 0
    # the CG offset couples surge to pitch and sway to roll only: M[0,4] = m z_g = -M[1,3]
    m = R.derived(P).m
    assert np.isclose(M[0, 4], m * P.z_g) and np.isclose(M[1, 3], -m * P.z_g)


def test_coriolis_skew_and_zeroed_entries():
    """``C(nu)`` from a symmetric M is skew-symmetric, so it does no work: ``nu^T C(nu) nu = 0``."""
    nu = jnp.array([1.2, -0.3, 0.4, 0.2, -0.1, 0.5])
    C = np.asarray(R.coriolis(R.derived(P).MRB, nu))
    np.testing.assert_allclose(C, -C.T, atol=1e-14)
    masked = np.asarray(R.coriolis(R.derived(P).MA, nu)) * R._CA_MASK
    for i, j in R.CA_ZEROED:
        assert masked[i, j] == 0.0


def test_neutrally_buoyant_at_rest_stays_at_rest():
    state = jnp.zeros(15)
    np.testing.assert_array_equal(R.vector_field(state, jnp.zeros(3), jnp.zeros(2)), np.zeros(15))


def test_actuator_lag_and_saturation():
    state = jnp.zeros(15).at[12].set(0.5).at[13].set(0.1).at[14].set(2000.0)
    d = R.vector_field(state, jnp.array([0.0, 0.2, 1000.0]), jnp.zeros(2))
    lim = P.delta_max_r
    np.testing.assert_allclose(d[12:], [(0.0 - lim) / 0.1, (0.2 - 0.1) / 0.1, (1000.0 - 1525.0) / 1.0])


def test_design_model_against_the_mass_matrix():
    M = np.asarray(R.mass_matrix())
    dm = R.design_model(1.5)
    assert isinstance(dm, Vehicle)
    np.testing.assert_allclose([dm.m11, dm.m22, dm.m33], [M[0, 0], M[1, 1], M[5, 5]], rtol=1e-14)
    # Fossen's printed values of this model: m = 31.03 kg, M[0,0] = 31.87, M[1,1] = 60.47, M[5,5] = 7.454
    np.testing.assert_allclose([dm.m11, dm.m22, dm.m33], [31.868, 60.467, 7.454], rtol=1e-4)


def test_design_model_damping_is_the_vector_fields_slope():
    """``d22, d33`` are ``-dY/dv, -dN/dr`` of the full model in straight motion; ``d11 u_d`` its drag."""
    u_d = 1.5
    state = jnp.zeros(15).at[6].set(u_d)

    def body_force(s):  # tau_sum = M (nu' - nu_c'), no current
        return R.mass_matrix() @ R.vector_field(s, jnp.zeros(3), jnp.zeros(2))[6:12]

    J = jax.jit(jax.jacfwd(body_force))(state)
    dm = R.design_model(u_d)
    np.testing.assert_allclose(-J[1, 7], dm.d22, rtol=1e-10)
    np.testing.assert_allclose(-J[5, 11], dm.d33, rtol=1e-10)
    np.testing.assert_allclose(-J[0, 6], R.design_model(u_d, surge="tangent").d11, rtol=1e-10)
    np.testing.assert_allclose(-body_force(state)[0], dm.d11 * u_d, rtol=1e-12)


def test_steady_rpm_balances_thrust_and_drag():
    u_d = 2.0
    n = R.steady_rpm(u_d)
    state = jnp.zeros(15).at[6].set(u_d).at[14].set(n)
    u_dot = R.vector_field(state, jnp.array([0.0, 0.0, n]), jnp.zeros(2))[6]
    assert abs(float(u_dot)) < 1e-12
    assert bool(R.can_hold(2.4)) and not bool(R.can_hold(2.6))


def test_the_written_out_forms_equal_the_matrices():
    """``coriolis_force`` (cross products, zeroed entries subtracted) equals ``coriolis`` masked
    times ``nu``, and ``kinematics`` equals ``R`` and ``T`` times the velocities, at random states."""
    rng = np.random.default_rng(5)
    dv = R.derived(P)
    for _ in range(20):
        nu = jnp.asarray(rng.normal(size=6))
        eta = jnp.asarray([*rng.normal(size=3), *rng.uniform(-1.2, 1.2, size=3)])
        full = np.asarray(R.coriolis(dv.MRB, nu)) @ np.asarray(nu)
        masked = (np.asarray(R.coriolis(dv.MA, nu)) * R._CA_MASK) @ np.asarray(nu)
        np.testing.assert_allclose(R.coriolis_force(dv.MRB, nu), full, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(R.coriolis_force(dv.MA, nu, R.CA_ZEROED), masked, rtol=1e-12, atol=1e-12)
        mats = np.concatenate(
            [
                np.asarray(R.rotation(*eta[3:])) @ np.asarray(nu[:3]),
                np.asarray(R.attitude_transform(*eta[3:5])) @ np.asarray(nu[3:]),
            ]
        )
        np.testing.assert_allclose(R.kinematics(eta, nu), mats, rtol=1e-12, atol=1e-12)
