"""The closed loop in error coordinates: the lean form the batch engine integrates.

The error kinematics (2) are closed in the errors, the vehicle's body velocities, ``v_d`` and the
vehicle's heading, so the engine integrates those instead of the 12 absolute states:

``x_e' =  r y_e + u - u_d cos(psi_e) - v_d sin(psi_e) + u_c``,
``y_e' = -r x_e + v + u_d sin(psi_e) - v_d cos(psi_e) + v_c``,
``psi_e' = r_e``, ``(cos psi_e)' = -sin(psi_e) r_e``, ``(sin psi_e)' = cos(psi_e) r_e``,
``p' = r q``, ``q' = -r p`` for the unit carriers ``(p, q) = (cos, sin)(beta_C - psi)`` of the
current's mean direction, ``v_d' = -(m11/m22) u_d r_d - (d22/m22) v_d``, and the plant (1) for
``u, v, r``, with the body-frame current ``(u_c, v_c) = V_C (p, q)``.

Carrying the cosines and sines as states removes every sin/cos from the right-hand side (they
cost about half of the time otherwise), and integrating errors rather than absolute positions
keeps float32 accurate. The laws (3), (4) simplify exactly to
``F_u = d11 u - m22 v r + m22 v_e - m11 (z + k2 z' + k3 z_u)`` and
``F_r = d33 r - (m11 - m22) u v - m33 (psi_e + k4 r_e)`` (the reference terms cancel).
The tests check all of this against :func:`auvjax.systems.yang_li.closed_loop`.

Stressors (issue 5), each off unless a sweep turns it on (:class:`~auvjax.systems.disturbance.Features`,
static, so that the paper's loop compiles to the same code): saturation of the commanded inputs at
``F_u_max``, ``F_r_max``; model error (the plant's parameters are the nominal ones times factors,
the controller and reference keep the nominal ones); a current estimate ``(V_C_hat, beta_C_hat)``
used by the controller instead of the true current; a time-varying current (speed and direction
as first-order Gauss-Markov processes, updated exactly once per step); Gaussian noise on what the
controller measures (held over each step): the position in the inertial frame (drawn in the
body frame, the same in distribution), the heading, ``u, v`` and ``r``; the controller rotates the
measured position error with its measured heading, as it would with a real position fix and compass.

:class:`ErrorKernel` is this loop as a :class:`~auvjax.systems.base.System`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from . import inputs, yang_li
from .base import Observation, System
from .disturbance import Disturbance, Drive, Features, Stress, disturbance, drive, features, stress
from .params import Array, Inputs, Joint, Params, State
from .schema import Schema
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
    p_c: Array  # cos(beta_C - psi), beta_C the current's (mean) direction
    q_c: Array  # sin(beta_C - psi)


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
    est_a: Array  # the controller's estimate: V_hat cos(beta_hat - beta), V_hat sin(beta_hat - beta)
    est_b: Array
    F_u_max: Array  # saturation [N]; inf: none
    F_r_max: Array  # [N m]
    dist: Disturbance  # the Gauss-Markov current and the noise


def initial_state(y0: Joint, params: Params, xp=jnp) -> ErrorState:
    """The error-coordinate state of a closed-loop state (uses :func:`auvjax.systems.tracking.errors`)."""
    e = errors(y0, xp)
    s = y0.vehicle
    return ErrorState(
        e.x_e,
        e.y_e,
        xp.cos(e.psi_e),
        xp.sin(e.psi_e),
        e.psi_e,
        s.u,
        s.v,
        s.r,
        y0.ref.v,
        xp.cos(params.current.beta_C - s.psi),
        xp.sin(params.current.beta_C - s.psi),
    )


def coeffs(y0: Joint, params: Params, stress: Stress = Stress(), dt: Array = 0.01, xp=jnp) -> Coeffs:
    """Per-case constants: reference ``u_d, r_d``, gains, controller and plant parameters, current,
    and the stressors' settings.

    Args:
        y0: closed-loop initial state (``u_d``, ``r_d`` are read from its reference).
        params: the controller's parameters (nominal vehicle, gains) and the true (mean) current.
        stress: the stressors; the true vehicle ``stress.plant`` defaults to the nominal one.
        dt: the step [s], for the Gauss-Markov decay per step.
    """
    m = params.vehicle
    p = stress.plant or m
    est = stress.estimate or params.current
    u_d, r_d = y0.ref.u, y0.ref.r
    V, beta = params.current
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
        est_a=est.V_C * xp.cos(est.beta_C - beta),
        est_b=est.V_C * xp.sin(est.beta_C - beta),
        F_u_max=stress.F_u_max,
        F_r_max=stress.F_r_max,
        dist=disturbance(V, stress, dt, xp),
    )


def rhs(x: ErrorState, k: Coeffs, d: Drive | None = None, features: Features = Features()):
    """Right-hand side of the error-coordinate closed loop, and the inputs applied at ``x``.

    Args:
        x: state; k: per-case constants; d: this step's current and noise (None: constant
            current, no noise); features: the stressors compiled in.

    Returns:
        ``(dx/dt, Inputs(F_u, F_r))`` (the inputs after saturation).
    """

    def body(V, c_b, s_b, p, q):
        """Body-frame components of a current of speed V at angle (mean + deviation)."""
        return V * (c_b * p - s_b * q), V * (c_b * q + s_b * p)

    if features.gauss_markov:
        u_c, v_c = body(d.V, d.c_b, d.s_b, x.p_c, x.q_c)
    else:
        u_c, v_c = k.dist.cur_V * x.p_c, k.dist.cur_V * x.q_c
    dx_e = x.r * x.y_e + x.u - k.u_d * x.c_e - x.v_d * x.s_e + u_c
    dy_e = -x.r * x.x_e + x.v + k.u_d * x.s_e - x.v_d * x.c_e + v_c

    # what the controller sees and knows
    if features.noise:
        # the position error in the measured body frame: R(-n_psi) (e + n)
        a, b = x.x_e + d.n_x, x.y_e + d.n_y
        m_x, m_y, m_psi_e = d.c_n * a + d.s_n * b, d.c_n * b - d.s_n * a, x.psi_e + d.n_psi
        m_c_e, m_s_e = x.c_e * d.c_n - x.s_e * d.s_n, x.s_e * d.c_n + x.c_e * d.s_n
        m_p, m_q = x.p_c * d.c_n + x.q_c * d.s_n, x.q_c * d.c_n - x.p_c * d.s_n  # beta - (psi + n)
        m_u, m_v, m_r = x.u + d.n_u, x.v + d.n_v, x.r + d.n_r
    else:
        m_x, m_y, m_psi_e, m_c_e, m_s_e = x.x_e, x.y_e, x.psi_e, x.c_e, x.s_e
        m_p, m_q, m_u, m_v, m_r = x.p_c, x.q_c, x.u, x.v, x.r
    if features.estimate or features.noise:
        if features.estimate:
            h_u_c, h_v_c = k.est_a * m_p - k.est_b * m_q, k.est_a * m_q + k.est_b * m_p
        elif features.gauss_markov:
            h_u_c, h_v_c = body(d.V, d.c_b, d.s_b, m_p, m_q)
        else:
            h_u_c, h_v_c = k.dist.cur_V * m_p, k.dist.cur_V * m_q
        h_dx_e = m_r * m_y + m_u - k.u_d * m_c_e - x.v_d * m_s_e + h_u_c
        h_dy_e = -m_r * m_x + m_v + k.u_d * m_s_e - x.v_d * m_c_e + h_v_c
    else:
        h_u_c, h_v_c, h_dx_e, h_dy_e = u_c, v_c, dx_e, dy_e

    # backstepping variables and laws (3), (4), with the reference terms cancelled
    m_r_e = m_r - k.r_d
    z = m_x - k.k1 * m_y - h_v_c * k.inv_r_d
    z_dot = h_dx_e - k.k1 * h_dy_e + h_u_c * m_r * k.inv_r_d
    z_u = (m_u - k.u_d) + k.k2 * z
    F_u = (
        k.ctrl_d11 * m_u
        - k.ctrl_m22 * (m_v * m_r)
        + k.ctrl_m22 * (m_v - x.v_d)
        - k.ctrl_m11 * (z + k.k2 * z_dot + k.k3 * z_u)
    )
    F_r = k.ctrl_d33 * m_r - k.ctrl_m11_m22 * (m_u * m_v) - k.ctrl_m33 * (m_psi_e + k.k4 * m_r_e)
    if features.saturation:
        F_u = jnp.clip(F_u, -k.F_u_max, k.F_u_max)
        F_r = jnp.clip(F_r, -k.F_r_max, k.F_r_max)

    # plant (1), relative velocities, true parameters
    r_e = x.r - k.r_d
    vr = x.v * x.r
    uv = x.u * x.v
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
        p_c=x.r * x.q_c,
        q_c=-x.r * x.p_c,
    )
    return dx, Inputs(F_u, F_r)


def errors2(x: ErrorState, k: Coeffs) -> tuple[Array, Array, Array]:
    """Squared position error ``x_e^2 + y_e^2``, squared norm of all six errors, and
    ``V3 = psi_e^2/2 + r_e^2/2``."""
    pos2 = x.x_e**2 + x.y_e**2
    head2 = x.psi_e**2 + (x.r - k.r_d) ** 2
    return pos2, pos2 + head2 + (x.u - k.u_d) ** 2 + (x.v - x.v_d) ** 2, 0.5 * head2


class Pose(NamedTuple):
    """The reference's absolute pose: ``x_d, y_d`` [m], ``psi_d`` [rad]."""

    x: Array
    y: Array
    psi: Array


class Tracked(NamedTuple):
    """The kernel's state with the reference's absolute pose beside it, for saved trajectories.

    ``x_d' = u_d cos(psi_d) - v_d sin(psi_d)``, ``y_d' = u_d sin(psi_d) + v_d cos(psi_d)``,
    ``psi_d' = r_d``, with the kernel's own ``v_d``: the reference does not depend on the vehicle,
    so the kernel's states are integrated exactly as without the pose.
    """

    x: ErrorState
    pose: Pose


def joint(x: ErrorState, k: Coeffs, pose: Pose, xp=jnp) -> Joint:
    """The 12-state closed loop from the error coordinates and the reference's pose:
    ``psi = psi_d + psi_e``, ``(x, y) = (x_d, y_d) + R(psi) (x_e, y_e)``."""
    psi = pose.psi + x.psi_e
    c, s = xp.cos(psi), xp.sin(psi)
    vehicle = State(pose.x + c * x.x_e - s * x.y_e, pose.y + s * x.x_e + c * x.y_e, psi, x.u, x.v, x.r)
    shape = xp.shape(x.v_d)
    ref = State(pose.x, pose.y, pose.psi, xp.broadcast_to(k.u_d, shape), x.v_d, xp.broadcast_to(k.r_d, shape))
    return Joint(vehicle, ref)


@dataclass(frozen=True)
class ErrorKernel(System):
    """The paper's closed loop (plant (1), laws (3), (4)) in error coordinates: the fast kernel.

    ``features``: the stressors compiled in; ``track``: carry the reference's absolute pose too
    (:meth:`tracking`), for trajectories that can be drawn.
    """

    features: Features = Features()
    track: bool = False
    name: str = yang_li.NAME

    @property
    def schema(self) -> Schema:
        c = yang_li.CONTROLLER
        base = inputs.common_schema(c.gain_specs())
        for name, kind, why in c.restrict:
            base = base.restrict(name, kind, why)
        return base

    def derived(self, columns: Mapping[str, Any]) -> dict:
        return yang_li.CONTROLLER.derived(columns, inputs.vehicle(columns))

    def specialise(self, columns: Mapping[str, Any]) -> ErrorKernel:
        return ErrorKernel(features(columns), self.track)

    def tracking(self) -> ErrorKernel:
        return ErrorKernel(self.features, True)

    def params(self, columns: Mapping[str, Any], xp=np) -> tuple[Joint, Params]:
        """The 12-state initial state and the controller's parameters of a batch of cases."""
        vehicle = inputs.vehicle(columns, xp)
        g = yang_li.CONTROLLER.gain_values(columns, vehicle, xp)
        gains = yang_li.Gains(g["k1"], g["k2"], g["k3"], g["k4"])
        return inputs.initial_joint(columns, xp), Params(vehicle, gains, inputs.current(columns, xp))

    def prepare(self, columns: Mapping[str, Any], dt: float, xp=np):
        y0, params = self.params(columns, xp)
        x0 = initial_state(y0, params, xp)
        k = coeffs(y0, params, stress(columns, xp), dt, xp)
        if not self.track:
            return x0, k
        return Tracked(x0, Pose(y0.ref.x, y0.ref.y, y0.ref.psi)), k

    def rhs(self, x, k, d=None):
        if not self.track:
            return rhs(x, k, d, self.features)
        dx, F = rhs(x.x, k, d, self.features)
        c, s = jnp.cos(x.pose.psi), jnp.sin(x.pose.psi)
        v_d = x.x.v_d
        # psi_d' = r_d, per case when r_d is (v_d may still be a shared scalar: settle_shapes)
        shape = jnp.broadcast_shapes(jnp.shape(k.r_d), jnp.shape(v_d))
        dpose = Pose(k.u_d * c - v_d * s, k.u_d * s + v_d * c, jnp.broadcast_to(k.r_d, shape))
        return Tracked(dx, dpose), F

    def observe(self, x, k) -> Observation:
        return Observation(*errors2(x.x if self.track else x, k))

    def drive(self, k, keys):
        return drive(k, keys, self.features)

    def joint(self, x, k) -> Joint:
        return joint(x.x, k, x.pose)
