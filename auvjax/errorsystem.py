"""The closed loop in error coordinates: the lean form the batch engine integrates.

The error kinematics (2) are closed in the errors, the vehicle's body velocities, ``v_d`` and the
body-frame current, so the engine integrates those instead of the 12 absolute states:

``x_e' =  r y_e + u - u_d cos(psi_e) - v_d sin(psi_e) + u_c``,
``y_e' = -r x_e + v + u_d sin(psi_e) - v_d cos(psi_e) + v_c``,
``psi_e' = r_e``, ``(cos psi_e)' = -sin(psi_e) r_e``, ``(sin psi_e)' = cos(psi_e) r_e``,
``u_c' = r v_c``, ``v_c' = -r u_c`` (a constant current seen from the turning body),
``v_d' = -(m11/m22) u_d r_d - (d22/m22) v_d``, and the plant (1) for ``u, v, r``.

Carrying ``cos psi_e, sin psi_e`` and ``u_c, v_c`` as states removes every sin/cos from the
right-hand side (they cost about half of the time otherwise), and integrating errors rather than
absolute positions keeps float32 accurate. The laws (3), (4) simplify exactly to
``F_u = d11 u - m22 v r + m22 v_e - m11 (z + k2 z' + k3 z_u)`` and
``F_r = d33 r - (m11 - m22) u v - m33 (psi_e + k4 r_e)`` (the reference terms cancel).
The tests check all of this against :func:`auvjax.controller.closed_loop`.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from .model import body_current
from .params import Array, Inputs, Joint, Params
from .tracking import errors


class ErrorState(NamedTuple):
    """State of the error-coordinate closed loop (every field shaped like the batch)."""

    x_e: Array
    y_e: Array
    c_e: Array  # cos(psi_e)
    s_e: Array  # sin(psi_e)
    psi_e: Array
    u: Array
    v: Array
    r: Array
    v_d: Array
    u_c: Array
    v_c: Array


class Coeffs(NamedTuple):
    """Per-case constants of the right-hand side, precomputed once per chunk.

    ``ctrl_*`` are the controller's (nominal) parameters, ``pl_*`` the plant's, combined as the
    right-hand side uses them so that the time loop does no divisions.
    """

    u_d: Array
    r_d: Array
    inv_r_d: Array
    vd_a: Array  # -(m11/m22) u_d r_d
    vd_b: Array  # d22/m22
    k1: Array
    k2: Array
    k3: Array
    k4: Array
    ctrl_m11: Array
    ctrl_m22: Array
    ctrl_m33: Array
    ctrl_d11: Array
    ctrl_d33: Array
    ctrl_m11_m22: Array  # m11 - m22
    pl_m22_m11: Array  # m22/m11
    pl_d11_m11: Array  # d11/m11
    pl_inv_m11: Array  # 1/m11
    pl_m11_m22: Array  # m11/m22
    pl_d22_m22: Array  # d22/m22
    pl_dm_m33: Array  # (m11 - m22)/m33
    pl_d33_m33: Array  # d33/m33
    pl_inv_m33: Array  # 1/m33


def initial_state(y0: Joint, params: Params) -> ErrorState:
    """The error-coordinate state of a closed-loop state (uses :func:`auvjax.tracking.errors`)."""
    e = errors(y0)
    u_c, v_c = body_current(y0.vehicle.psi, params.current)
    s = y0.vehicle
    return ErrorState(
        e.x_e, e.y_e, jnp.cos(e.psi_e), jnp.sin(e.psi_e), e.psi_e, s.u, s.v, s.r, y0.ref.v, u_c, v_c
    )


def coeffs(y0: Joint, params: Params, plant_params: Params | None = None) -> Coeffs:
    """Per-case constants: reference ``u_d, r_d``, gains, controller and plant parameters.

    Args:
        y0: closed-loop initial state (``u_d``, ``r_d`` are read from its reference).
        params: the controller's parameters (nominal vehicle, gains).
        plant_params: the true vehicle; ``params`` when None.
    """
    m = params.vehicle
    p = (plant_params or params).vehicle
    u_d, r_d = y0.ref.u, y0.ref.r
    return Coeffs(
        u_d=u_d,
        r_d=r_d,
        inv_r_d=1.0 / r_d,
        vd_a=-(m.m11 / m.m22) * u_d * r_d,
        vd_b=m.d22 / m.m22,
        k1=params.gains.k1,
        k2=params.gains.k2,
        k3=params.gains.k3,
        k4=params.gains.k4,
        ctrl_m11=m.m11,
        ctrl_m22=m.m22,
        ctrl_m33=m.m33,
        ctrl_d11=m.d11,
        ctrl_d33=m.d33,
        ctrl_m11_m22=m.m11 - m.m22,
        pl_m22_m11=p.m22 / p.m11,
        pl_d11_m11=p.d11 / p.m11,
        pl_inv_m11=1.0 / p.m11,
        pl_m11_m22=p.m11 / p.m22,
        pl_d22_m22=p.d22 / p.m22,
        pl_dm_m33=(p.m11 - p.m22) / p.m33,
        pl_d33_m33=p.d33 / p.m33,
        pl_inv_m33=1.0 / p.m33,
    )


def rhs(x: ErrorState, k: Coeffs) -> tuple[ErrorState, Inputs]:
    """Right-hand side of the error-coordinate closed loop, and the controls at ``x``.

    Returns:
        ``(dx/dt, Inputs(F_u, F_r))``.
    """
    r_e = x.r - k.r_d
    u_e = x.u - k.u_d
    v_e = x.v - x.v_d
    dx_e = x.r * x.y_e + x.u - k.u_d * x.c_e - x.v_d * x.s_e + x.u_c
    dy_e = -x.r * x.x_e + x.v + k.u_d * x.s_e - x.v_d * x.c_e + x.v_c
    # backstepping variables and laws (3), (4), with the reference terms cancelled
    z = x.x_e - k.k1 * x.y_e - x.v_c * k.inv_r_d
    z_dot = dx_e - k.k1 * dy_e + x.u_c * x.r * k.inv_r_d
    z_u = u_e + k.k2 * z
    vr = x.v * x.r
    uv = x.u * x.v
    F_u = k.ctrl_d11 * x.u - k.ctrl_m22 * vr + k.ctrl_m22 * v_e - k.ctrl_m11 * (z + k.k2 * z_dot + k.k3 * z_u)
    F_r = k.ctrl_d33 * x.r - k.ctrl_m11_m22 * uv - k.ctrl_m33 * (x.psi_e + k.k4 * r_e)
    # plant (1), relative velocities
    du = k.pl_m22_m11 * vr - k.pl_d11_m11 * x.u + k.pl_inv_m11 * F_u
    dv = -k.pl_m11_m22 * x.u * x.r - k.pl_d22_m22 * x.v
    dr = k.pl_dm_m33 * uv - k.pl_d33_m33 * x.r + k.pl_inv_m33 * F_r
    dx = ErrorState(
        x_e=dx_e,
        y_e=dy_e,
        c_e=-x.s_e * r_e,
        s_e=x.c_e * r_e,
        psi_e=r_e,
        u=du,
        v=dv,
        r=dr,
        v_d=k.vd_a - k.vd_b * x.v_d,
        u_c=x.r * x.v_c,
        v_c=-x.r * x.u_c,
    )
    return dx, Inputs(F_u, F_r)


def errors2(x: ErrorState, k: Coeffs) -> tuple[Array, Array, Array]:
    """Squared position error ``x_e^2 + y_e^2``, squared norm of all six errors, and
    ``V3 = psi_e^2/2 + r_e^2/2``."""
    pos2 = x.x_e**2 + x.y_e**2
    head2 = x.psi_e**2 + (x.r - k.r_d) ** 2
    return pos2, pos2 + head2 + (x.u - k.u_d) ** 2 + (x.v - x.v_d) ** 2, 0.5 * head2
