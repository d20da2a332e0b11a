"""Eq. (2) is the exact time derivative of the error coordinates along the plant and reference."""

import jax
import numpy as np
from conftest import random_joint, random_params

from auvjax import Inputs, Joint, errors
from auvjax.systems.model import plant, reference, reference_inputs
from auvjax.systems.tracking import error_kinematics


def flow(y, inputs, params):
    F, F_d = inputs
    return Joint(plant(y.vehicle, F, params), reference(y.ref, F_d, params))


def test_error_kinematics_is_the_derivative_of_the_errors(rng):
    n = 256
    y, params = random_joint(rng, n), random_params(rng, n)
    # Arbitrary inputs, not the controller's: (2) must hold for any F and F_d.
    inputs = (
        Inputs(rng.uniform(-500, 500, n), rng.uniform(-200, 200, n)),
        Inputs(rng.uniform(-500, 500, n), rng.uniform(-200, 200, n)),
    )
    _, de_dt = jax.jvp(errors, (y,), (flow(y, inputs, params),))
    claimed = error_kinematics(y, inputs, params)
    for name, got, want in zip(claimed._fields, claimed, de_dt, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-11, err_msg=name)


def test_reference_inputs_hold_u_d_and_r_d_constant(rng):
    n = 64
    y, params = random_joint(rng, n), random_params(rng, n)
    d = reference(y.ref, reference_inputs(y.ref, params.vehicle), params)
    np.testing.assert_allclose(d.u, 0.0, atol=1e-12)
    np.testing.assert_allclose(d.r, 0.0, atol=1e-12)
    # and v_d obeys its own first-order equation
    m11, m22, _, _, d22, _ = params.vehicle
    np.testing.assert_allclose(d.v, -(m11 / m22) * y.ref.u * y.ref.r - (d22 / m22) * y.ref.v, rtol=1e-12)


def test_errors_vanish_when_vehicle_equals_reference(rng):
    y = random_joint(rng, 16)
    e = errors(Joint(y.ref, y.ref))
    for leaf in e:
        np.testing.assert_array_equal(leaf, 0.0)


def test_position_error_is_a_rotation_of_the_inertial_offset(rng):
    y = random_joint(rng, 64)
    e = errors(y)
    np.testing.assert_allclose(
        np.hypot(e.x_e, e.y_e), np.hypot(y.vehicle.x - y.ref.x, y.vehicle.y - y.ref.y), rtol=1e-13
    )
