"""Tracking errors in the vehicle's body frame and their exact kinematics, eq. (2).

Convention of the paper: actual minus desired, position error rotated into {B}.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from .model import body_current
from .params import Array, Inputs, Joint, Params


class Errors(NamedTuple):
    """Tracking errors: ``x_e, y_e`` [m] in {B}, ``psi_e`` [rad], ``u_e, v_e`` [m/s], ``r_e`` [rad/s]."""

    x_e: Array
    y_e: Array
    psi_e: Array
    u_e: Array
    v_e: Array
    r_e: Array


def errors(y: Joint, xp=jnp) -> Errors:
    """Error coordinates of the closed-loop state.

    ``x_e = cos(psi)(x - x_d) + sin(psi)(y - y_d)``, ``y_e = -sin(psi)(x - x_d) + cos(psi)(y - y_d)``,
    ``psi_e = psi - psi_d``, ``u_e = u - u_d``, ``v_e = v - v_d``, ``r_e = r - r_d``.
    """
    s, d = y
    c, sn = xp.cos(s.psi), xp.sin(s.psi)
    dx, dy = s.x - d.x, s.y - d.y
    return Errors(c * dx + sn * dy, -sn * dx + c * dy, s.psi - d.psi, s.u - d.u, s.v - d.v, s.r - d.r)


def position_error_rates(y: Joint, params: Params) -> tuple[Array, Array]:
    """The first two rows of eq. (2); they do not depend on the inputs.

    ``x_e' =  r y_e + u - u_d cos(psi_e) - v_d sin(psi_e) + u_c``,
    ``y_e' = -r x_e + v + u_d sin(psi_e) - v_d cos(psi_e) + v_c`` [m/s].
    """
    s, d = y
    e = errors(y)
    u_c, v_c = body_current(s.psi, params.current)
    c_e, s_e = jnp.cos(e.psi_e), jnp.sin(e.psi_e)
    dx_e = s.r * e.y_e + s.u - d.u * c_e - d.v * s_e + u_c
    dy_e = -s.r * e.x_e + s.v + d.u * s_e - d.v * c_e + v_c
    return dx_e, dy_e


def error_kinematics(y: Joint, inputs: tuple[Inputs, Inputs], params: Params) -> Errors:
    """Exact time derivative of :func:`errors` along the plant and the reference, eq. (2).

    ``psi_e' = r_e``,
    ``u_e' = (m22/m11)(v r - v_d r_d) - (d11/m11) u_e + (F_u - F_ud)/m11``,
    ``v_e' = -(m11/m22)(u r - u_d r_d) - (d22/m22) v_e``,
    ``r_e' = ((m11 - m22)/m33)(u v - u_d v_d) - (d33/m33) r_e + (F_r - F_rd)/m33``.

    Args:
        y: closed-loop state (vehicle, reference).
        inputs: ``(F, F_d)``, the vehicle's and the reference's inputs.
        params: vehicle parameters and current.

    Returns:
        The error rates as :class:`Errors`.
    """
    s, d = y
    F, F_d = inputs
    m11, m22, m33, d11, d22, d33 = params.vehicle
    e = errors(y)
    dx_e, dy_e = position_error_rates(y, params)
    du_e = (m22 * (s.v * s.r - d.v * d.r) - d11 * e.u_e + (F.F_u - F_d.F_u)) / m11
    dv_e = (-m11 * (s.u * s.r - d.u * d.r) - d22 * e.v_e) / m22
    dr_e = ((m11 - m22) * (s.u * s.v - d.u * d.v) - d33 * e.r_e + (F.F_r - F_d.F_r)) / m33
    return Errors(dx_e, dy_e, e.r_e, du_e, dv_e, dr_e)
