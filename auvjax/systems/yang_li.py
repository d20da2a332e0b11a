"""The paper's backstepping tracking controller, laws (3) and (4), its variables and Lyapunov
functions (Yang and Li, IJCA 9(1), 2016), and the same law as a :class:`~auvjax.systems.base.Controller`.

``r_d`` is read from the reference state (``y.ref.r``); it is constant and must be positive. The
controller uses the current (``u_c, v_c``): it must know it, or be given an estimate. Theorem 1 on
its gains is :mod:`auvjax.systems.theorem`; the same loop in error coordinates, the fast kernel,
is :mod:`auvjax.systems.errorsystem`.
"""

from __future__ import annotations

from typing import NamedTuple

from .base import Controller, Model
from .model import body_current, plant, reference, reference_inputs
from .params import Array, Gains, Inputs, Joint, Params, Vehicle
from .tracking import errors, position_error_rates

#: The name specs use for this controller.
NAME = "yang-li-2016"


class Backstepping(NamedTuple):
    """The backstepping variables of Section 3.

    ``u_c, v_c`` [m/s]: body-frame current; ``alpha`` [m]: virtual control for ``x_e``;
    ``z = x_e - alpha`` [m] and its exact rate ``z_dot`` [m/s]; ``z_u = u_e + k2 z`` [m/s].
    """

    u_c: Array
    v_c: Array
    alpha: Array
    z: Array
    z_dot: Array
    z_u: Array


def backstepping(y: Joint, params: Params) -> Backstepping:
    """Backstepping variables of the closed-loop state.

    ``alpha = k1 y_e + v_c / r_d``, ``z = x_e - alpha``,
    ``z' = x_e' - k1 y_e' + u_c r / r_d`` (exact, since ``d/dt v_c = -u_c r``), ``z_u = u_e + k2 z``.
    """
    s, d = y
    k1, k2, _, _ = params.gains
    r_d = d.r
    e = errors(y)
    u_c, v_c = body_current(s.psi, params.current)
    dx_e, dy_e = position_error_rates(y, params)
    alpha = k1 * e.y_e + v_c / r_d
    z = e.x_e - alpha
    z_dot = dx_e - k1 * dy_e + u_c * s.r / r_d
    z_u = e.u_e + k2 * z
    return Backstepping(u_c, v_c, alpha, z, z_dot, z_u)


def control(y: Joint, params: Params) -> Inputs:
    """The control laws (3), (4).

    ``F_u = F_ud + m22 v_e - m11 z - m22 (v r - v_d r_d) + d11 u_e - k2 m11 z' - k3 m11 z_u`` [N],
    ``F_r = F_rd - (m11 - m22)(u v - u_d v_d) + d33 r_e - m33 psi_e - k4 m33 r_e`` [N m].

    They make ``z_u' = -k3 z_u - z + (m22/m11) v_e`` and ``r_e' = -psi_e - k4 r_e`` exactly.
    """
    s, d = y
    m11, m22, m33, d11, _, d33 = params.vehicle
    k1, k2, k3, k4 = params.gains
    e = errors(y)
    b = backstepping(y, params)
    F_d = reference_inputs(d, params.vehicle)
    F_u = (
        F_d.F_u
        + m22 * e.v_e
        - m11 * b.z
        - m22 * (s.v * s.r - d.v * d.r)
        + d11 * e.u_e
        - k2 * m11 * b.z_dot
        - k3 * m11 * b.z_u
    )
    F_r = F_d.F_r - (m11 - m22) * (s.u * s.v - d.u * d.v) + d33 * e.r_e - m33 * e.psi_e - k4 * m33 * e.r_e
    return Inputs(F_u, F_r)


def lyapunov(y: Joint, params: Params) -> tuple[Array, Array, Array]:
    """The Lyapunov functions of the proof of Theorem 1.

    ``V1 = y_e^2/2 + z^2/2 + m22^2/(2 m11^2 r_d) v_e^2``, ``V2 = V1 + z_u^2/2`` (position part),
    ``V3 = psi_e^2/2 + r_e^2/2`` (heading part, ``V3' = -k4 r_e^2``).

    Returns:
        ``(V1, V2, V3)``.
    """
    m11, m22 = params.vehicle.m11, params.vehicle.m22
    e = errors(y)
    b = backstepping(y, params)
    V1 = 0.5 * e.y_e**2 + 0.5 * b.z**2 + m22**2 / (2 * m11**2 * y.ref.r) * e.v_e**2
    V2 = V1 + 0.5 * b.z_u**2
    V3 = 0.5 * e.psi_e**2 + 0.5 * e.r_e**2
    return V1, V2, V3


def closed_loop(y: Joint, params: Params) -> Joint:
    """Right-hand side of the 12-state closed loop: plant (1) under (3), (4), and the reference."""
    return closed_loop_inputs(y, params)[0]


def closed_loop_inputs(y: Joint, params: Params, d: object = None) -> tuple[Joint, Inputs]:
    """:func:`closed_loop` and the inputs it applies, in the signature of
    :func:`auvjax.sim.integrate.solve` (``d``, a per-step drive, is unused)."""
    F = control(y, params)
    F_d = reference_inputs(y.ref, params.vehicle)
    return Joint(plant(y.vehicle, F, params), reference(y.ref, F_d, params)), F


def tied_k2(k1: Array, vehicle: Vehicle) -> Array:
    """``k2 = k1 m11 / m22``, the paper's choice (10)."""
    return k1 * vehicle.m11 / vehicle.m22


def _resolve(gains: dict, vehicle: Vehicle) -> dict:
    """``k2`` not given is tied to ``k1`` by (10)."""
    return {**gains, "k2": tied_k2(gains["k1"], vehicle) if gains["k2"] is None else gains["k2"]}


def _law(y: Joint, model: Model, g: dict, xc: tuple) -> tuple[Inputs, tuple]:
    return control(y, Params(model.vehicle, Gains(g["k1"], g["k2"], g["k3"], g["k4"]), model.current)), ()


def _v3(y: Joint, model: Model, g: dict) -> Array:
    e = errors(y)
    return 0.5 * e.psi_e**2 + 0.5 * e.r_e**2


#: Laws (3), (4) as a :class:`~auvjax.systems.base.Controller` for the generic 12-state System.
CONTROLLER = Controller(
    name=NAME,
    law=_law,
    gains=(("k1", 1.0), ("k2", None), ("k3", 3.0), ("k4", 2.0)),
    lyapunov=_v3,
    follows=("circle",),  # (it divides by r_d: no straight legs)
    resolve=_resolve,
    restrict=(
        (
            "r_d",
            "positive",
            "the controller divides by r_d; a straight-line reference is outside the paper's design",
        ),
    ),
    doc="backstepping, laws (3)-(4) of Yang and Li (2016); knows the current",
)
