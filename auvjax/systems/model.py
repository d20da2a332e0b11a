"""Plant and reference dynamics on the horizontal plane, eq. (1) of Yang and Li (2016).

All functions share the signature ``f(state, inputs, params)`` and work field by field, so a
field may be a scalar or any array (a batch) that broadcasts with the parameters.
"""

from __future__ import annotations

import jax.numpy as jnp

from .params import Array, Current, Inputs, Params, State, Vehicle


def body_current(psi: Array, current: Current) -> tuple[Array, Array]:
    """Body-frame components of the current.

    ``u_c = V_C cos(beta_C - psi)``, ``v_c = V_C sin(beta_C - psi)`` [m/s].

    Args:
        psi: heading [rad], any shape.
        current: speed ``V_C`` [m/s] and direction ``beta_C`` [rad].

    Returns:
        ``(u_c, v_c)``, each shaped like ``psi`` broadcast with the current.
    """
    angle = current.beta_C - psi
    return current.V_C * jnp.cos(angle), current.V_C * jnp.sin(angle)


def _body_dynamics(s: State, inputs: Inputs, vehicle: Vehicle) -> tuple[Array, Array, Array]:
    """Relative surge, sway and yaw accelerations, the last three rows of eq. (1).

    ``u' = (m22/m11) v r - (d11/m11) u + F_u/m11``,
    ``v' = -(m11/m22) u r - (d22/m22) v``,
    ``r' = ((m11 - m22)/m33) u v - (d33/m33) r + F_r/m33``.
    """
    m11, m22, m33, d11, d22, d33 = vehicle
    du = (m22 * s.v * s.r - d11 * s.u + inputs.F_u) / m11
    dv = (-m11 * s.u * s.r - d22 * s.v) / m22
    dr = ((m11 - m22) * s.u * s.v - d33 * s.r + inputs.F_r) / m33
    return du, dv, dr


def plant(s: State, inputs: Inputs, params: Params) -> State:
    """Time derivative of the vehicle state under a constant current, eq. (1).

    ``x' = u cos(psi) - v sin(psi) + V_C cos(beta_C)``,
    ``y' = u sin(psi) + v cos(psi) + V_C sin(beta_C)``, ``psi' = r``, and the body dynamics of
    :func:`_body_dynamics`; ``u, v, r`` are relative to the water.

    Args:
        s: vehicle state.
        inputs: surge force [N] and yaw torque [N m].
        params: vehicle parameters and current (gains unused).

    Returns:
        ``ds/dt`` as a :class:`State`.
    """
    c, sn = jnp.cos(s.psi), jnp.sin(s.psi)
    V_C, beta_C = params.current
    dx = s.u * c - s.v * sn + V_C * jnp.cos(beta_C)
    dy = s.u * sn + s.v * c + V_C * jnp.sin(beta_C)
    du, dv, dr = _body_dynamics(s, inputs, params.vehicle)
    return State(dx, dy, s.r, du, dv, dr)


def reference_inputs(s_d: State, vehicle: Vehicle) -> Inputs:
    """The reference inputs that hold ``u_d`` and ``r_d`` constant (set ``u_d' = r_d' = 0`` in (1)).

    ``F_ud = d11 u_d - m22 v_d r_d`` [N], ``F_rd = d33 r_d - (m11 - m22) u_d v_d`` [N m].
    """
    F_ud = vehicle.d11 * s_d.u - vehicle.m22 * s_d.v * s_d.r
    F_rd = vehicle.d33 * s_d.r - (vehicle.m11 - vehicle.m22) * s_d.u * s_d.v
    return Inputs(F_ud, F_rd)


def reference(s_d: State, inputs: Inputs, params: Params) -> State:
    """Time derivative of the reference vehicle: model (1) without current.

    With :func:`reference_inputs`, ``u_d' = r_d' = 0`` and ``v_d`` settles at
    ``-m11 u_d r_d / d22``; the path is close to a circle of radius ``u_d / r_d``.
    """
    c, sn = jnp.cos(s_d.psi), jnp.sin(s_d.psi)
    dx = s_d.u * c - s_d.v * sn
    dy = s_d.u * sn + s_d.v * c
    du, dv, dr = _body_dynamics(s_d, inputs, params.vehicle)
    return State(dx, dy, s_d.r, du, dv, dr)
