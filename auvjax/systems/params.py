"""Small pytrees for the closed loop: states, inputs, vehicle, gains, current, reference.

Every field is a leaf, so any of them can be a scalar, an array batched with ``vmap``, or a
batch laid out state-major (each field of shape ``(N,)``): the dynamics are written field by
field and broadcast. Defaults are the values of the paper's Section 4 (Yang and Li, IJCA 2016).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

Array = Any  # a jax/numpy array or a Python float


class State(NamedTuple):
    """Vehicle state on the horizontal plane, eq. (1).

    ``x, y`` [m] and ``psi`` [rad] in the inertial frame; ``u, v`` [m/s] and ``r`` [rad/s] are
    surge, sway and yaw rate relative to the water.
    """

    x: Array
    y: Array
    psi: Array
    u: Array
    v: Array
    r: Array


class Inputs(NamedTuple):
    """Actuator inputs: surge force ``F_u`` [N] and yaw torque ``F_r`` [N m]."""

    F_u: Array
    F_r: Array


class Joint(NamedTuple):
    """The 12-state closed loop: the vehicle and the reference ("virtual AUV")."""

    vehicle: State
    ref: State


class Vehicle(NamedTuple):
    """Diagonal inertia incl. added mass [kg, kg, kg m^2] and linear damping [kg/s, kg/s, kg m^2/s]."""

    m11: Array = 50.0
    m22: Array = 31.43
    m33: Array = 30.0
    d11: Array = 30.0
    d22: Array = 262.0
    d33: Array = 80.0


class Gains(NamedTuple):
    """Backstepping gains of laws (3), (4); all positive. Paper: k1 = 1, k2 = k1 m11/m22, k3 = 3, k4 = 2."""

    k1: Array = 1.0
    k2: Array = 50.0 / 31.43
    k3: Array = 3.0
    k4: Array = 2.0

    @classmethod
    def tied(cls, k1: Array = 1.0, k3: Array = 3.0, k4: Array = 2.0, vehicle: Vehicle = Vehicle()):
        """Gains with ``k2 = k1 m11 / m22``, the paper's choice (10)."""
        return cls(k1=k1, k2=k1 * vehicle.m11 / vehicle.m22, k3=k3, k4=k4)


class Current(NamedTuple):
    """Constant, irrotational ocean current: speed ``V_C`` [m/s], direction ``beta_C`` [rad] in {I}."""

    V_C: Array = 0.01
    beta_C: Array = math.pi / 3


class Params(NamedTuple):
    """Everything the closed loop's right-hand side needs besides the state."""

    vehicle: Vehicle = Vehicle()
    gains: Gains = Gains()
    current: Current = Current()


class Reference(NamedTuple):
    """The reference vehicle: initial pose, ``v_d(0)`` and the constant ``u_d`` [m/s], ``r_d`` [rad/s].

    The paper requires ``u_d`` and ``r_d`` constant; the reference inputs that hold them are
    :func:`auvjax.model.reference_inputs`. ``r_d`` must be positive: the controller divides by it.
    """

    x_d0: Array = 3.0
    y_d0: Array = 5.0
    psi_d0: Array = math.pi / 6
    u_d: Array = 5.0
    v_d0: Array = 0.0
    r_d: Array = 0.4

    def initial_state(self) -> State:
        return State(self.x_d0, self.y_d0, self.psi_d0, self.u_d, self.v_d0, self.r_d)


#: The vehicle's initial state in the paper's simulation (Section 4).
PAPER_VEHICLE0 = State(x=1.0, y=2.0, psi=0.0, u=1.0, v=0.0, r=1.0)


def paper_initial_state() -> Joint:
    """The paper's initial closed-loop state: vehicle at (1, 2) m, reference at (3, 5) m."""
    return Joint(vehicle=PAPER_VEHICLE0, ref=Reference().initial_state())
