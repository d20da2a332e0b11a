"""A System from any plant and controller written as plain JAX functions on the 12-state form.

State: the closed loop (vehicle and reference, :class:`~auvjax.systems.params.Joint`) and the
controller's own state. Per step and stage: what the controller measures (the vehicle's state
plus sensor noise: position noise drawn in the body frame and rotated into {I}, heading, ``u, v``,
``r``; the reference exactly), what it knows (the nominal vehicle and the true current, or its
estimate), its inputs (clipped at the limits under saturation), the plant under the true
vehicle (nominal times the model-error factors) and the true current (Gauss-Markov when set),
and the reference under the nominal vehicle. Every stressor of
:mod:`auvjax.systems.disturbance` works here as in the paper's fast kernel, and with the paper's
law this system gives the fast kernel's metrics (to the difference of the two RK4
discretisations, O(dt^4); tested).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from . import inputs, model, references
from .base import Controller, Course, Model, Observation, Plant, System
from .disturbance import Disturbance, Features, disturbance, drive, features, stress
from .params import Array, Current, Inputs, Joint, Params, State, Vehicle
from .schema import InvalidInput, Schema
from .tracking import errors


def fossen_3dof(s: State, F: Inputs, vehicle: Vehicle, current: Current) -> State:
    """The paper's vehicle, eq. (1): Fossen's 3-DOF model with diagonal inertia, linear damping and
    an irrotational current (:func:`auvjax.systems.model.plant`)."""
    return model.plant(s, F, Params(vehicle=vehicle, current=current))


def measured(s: State, d) -> State:
    """What a controller measures of ``s`` under this step's sensor noise ``d`` (a
    :class:`~auvjax.systems.disturbance.Drive`): position noise drawn in {B} and rotated into {I}."""
    c, sn = jnp.cos(s.psi), jnp.sin(s.psi)
    return State(
        s.x + c * d.n_x - sn * d.n_y,
        s.y + sn * d.n_x + c * d.n_y,
        s.psi + d.n_psi,
        s.u + d.n_u,
        s.v + d.n_v,
        s.r + d.n_r,
    )


def observation(y: Joint, controller: Controller, known: Model, gains: dict) -> Observation:
    """What the metrics see of the loop ``y``: the squared position error, the squared norm of all
    six errors, and the controller's Lyapunov value (NaN when it has none)."""
    e = errors(y)
    pos2 = e.x_e**2 + e.y_e**2
    err2 = pos2 + e.psi_e**2 + e.u_e**2 + e.v_e**2 + e.r_e**2
    if controller.lyapunov is None:
        return Observation(pos2, err2, jnp.full_like(pos2, jnp.nan))
    return Observation(pos2, err2, controller.lyapunov(y, known, gains) + 0 * pos2)


#: The paper's plant, eq. (1).
FOSSEN = Plant("fossen-3dof", fossen_3dof, doc="eq. (1): diagonal inertia, linear damping, constant current")


def _fossen_drift(s: State, F: Inputs, vehicle: Vehicle, drift: tuple) -> State:
    """:func:`fossen_3dof` with the current's inertial components ``(V_C cos beta_C, V_C sin
    beta_C)`` given: a per-case constant, computed once per chunk instead of once per stage."""
    c, sn = jnp.cos(s.psi), jnp.sin(s.psi)
    du, dv, dr = model._body_dynamics(s, F, vehicle)
    return State(s.u * c - s.v * sn + drift[0], s.u * sn + s.v * c + drift[1], s.r, du, dv, dr)


class Coeffs(NamedTuple):
    """Per-case constants of :class:`TwelveState` (leaves: scalars or batch arrays)."""

    vehicle: Vehicle  # nominal: the controller's and the reference's
    plant: Vehicle  # true: nominal times the model-error factors
    plant_params: dict  # the plant's extra parameters
    current: Current  # true (mean) current
    estimate: Current  # the controller's estimate (the true current when none is given)
    gains: dict
    F_u_max: Array
    F_r_max: Array
    dist: Disturbance
    drift: tuple  # the true mean current in {I}: V_C (cos beta_C, sin beta_C) [m/s]
    route: references.Route | None = None  # a path reference's (None: the paper's circle)


@dataclass(frozen=True)
class TwelveState(System):
    """The closed loop of a :class:`~auvjax.systems.base.Plant` and a
    :class:`~auvjax.systems.base.Controller`, integrated in the 12 absolute states (and the
    controller's own)."""

    controller: Controller
    plant: Plant = FOSSEN
    features: Features = Features()
    reference: references.Reference | references.TimeReference | None = None  # (None: the circle)

    @property
    def name(self) -> str:
        c = self.controller.name
        c = c if self.plant is FOSSEN else f"{c} on {self.plant.name}"
        return c if self.reference is None else f"{c} {references.along(self.reference)}"

    @property
    def schema(self) -> Schema:
        path = () if self.reference is None else self.reference.all_inputs
        base = inputs.common_schema((*self.controller.gain_specs(), *self.plant.param_specs(), *path))
        for name, kind, why in self.controller.restrict:
            if self.reference is None or name not in ("r_d",):
                base = base.restrict(name, kind, why)
        return base

    def validate(self, columns: Mapping[str, Any]) -> None:
        """On a path: refuse the circle's ``r_d`` and ``v_d0`` (a path sets the reference's yaw
        rate and sway), and build the paths, so a nonsense one is refused before any compute."""
        if self.reference is None:
            return
        name = self.reference.name
        if columns.get("r_d") is not None:
            sets = (
                "its function sets it"
                if isinstance(self.reference, references.TimeReference)
                else ("0 on a leg, u_d / turn_radius in a turn")
            )
            raise InvalidInput(
                f"r_d is the paper's circle's yaw rate; along {name} the path sets it ({sets}): leave it out",
                "r_d",
            )
        if columns.get("v_d0") is not None:
            raise InvalidInput(
                f"v_d0 is the paper's reference vehicle's initial sway; along {name} the reference point "
                "has none: leave it out",
                "v_d0",
            )
        if isinstance(self.reference, references.Reference):
            u_d = np.asarray(columns.get("u_d", 5.0), float)
            if np.any(u_d <= 0):
                raise InvalidInput(
                    f"u_d = {float(u_d.min()):g} m/s: along a {name} the reference flows forward at u_d, "
                    "so u_d must be > 0",
                    "u_d",
                )
            references.build(self.reference, columns)

    def derived(self, columns: Mapping[str, Any]) -> dict:
        return self.controller.derived(columns, inputs.vehicle(columns))

    def specialise(self, columns: Mapping[str, Any]) -> TwelveState:
        return TwelveState(self.controller, self.plant, features(columns), self.reference)

    def prepare(self, columns: Mapping[str, Any], dt: float, xp=np):
        vehicle = inputs.vehicle(columns, xp)
        y0 = inputs.initial_joint(columns, xp)
        route = None
        if self.reference is not None:
            route = self.reference.route(columns, xp)
            s0 = 0 * route.u_d  # the reference starts at the path's start (at t = 0)
            y0 = Joint(y0.vehicle, self.reference.state_at(s0, route))
        cur = inputs.current(columns, xp)
        st = stress(columns, xp)
        gains = self.controller.gain_values(columns, vehicle, xp)
        pp = {n: xp.asarray(columns.get(n, d), dtype=xp.float64) for n, d in self.plant.params}
        est = st.estimate or cur
        xc0 = self.controller.init(y0, Model(vehicle, est), gains) if self.controller.init else ()
        drift = (cur.V_C * xp.cos(cur.beta_C), cur.V_C * xp.sin(cur.beta_C))
        dist = disturbance(cur.V_C, st, dt, xp)
        k = Coeffs(vehicle, st.plant, pp, cur, est, gains, st.F_u_max, st.F_r_max, dist, drift, route)
        if route is not None:
            y0 = Joint(y0.vehicle, s0)  # (its state: the arc length)
        return (y0, xc0), k

    def joint(self, x, k) -> Joint:
        y = x[0]
        return y if k.route is None else Joint(y.vehicle, self.reference.state_at(y.ref, k.route))

    def course(self, x, k) -> Course | None:
        return None if k.route is None else self.reference.course(x[0].vehicle, x[0].ref, k.route)

    def rhs(self, x, k: Coeffs, d=None):
        y, xc = x
        f = self.features
        ref = y.ref if k.route is None else self.reference.state_at(y.ref, k.route)
        cur = Current(d.V, k.current.beta_C + d.dbeta) if f.gauss_markov else k.current
        meas = Joint(measured(y.vehicle, d), ref) if f.noise else Joint(y.vehicle, ref)
        known = k.estimate if f.estimate else cur
        F, dxc = self.controller.law(meas, Model(k.vehicle, known), k.gains, xc)
        if f.saturation:
            F = Inputs(jnp.clip(F.F_u, -k.F_u_max, k.F_u_max), jnp.clip(F.F_r, -k.F_r_max, k.F_r_max))
        if self.plant is FOSSEN and not f.gauss_markov:
            ds = _fossen_drift(y.vehicle, F, k.plant, k.drift)
        else:
            ds = self.plant.f(y.vehicle, F, k.plant, cur, **k.plant_params)
        if k.route is None:
            dref = model.reference(y.ref, model.reference_inputs(y.ref, k.vehicle), Params(vehicle=k.vehicle))
        else:
            dref = k.route.rate + 0 * y.ref  # s' = u_d (a path), t' = 1 (a function of time)
        return (Joint(ds, dref), dxc), F

    def observe(self, x, k: Coeffs) -> Observation:
        return observation(self.joint(x, k), self.controller, Model(k.vehicle, k.estimate), k.gains)

    def drive(self, k, keys):
        return drive(k, keys, self.features)

    def describe(self) -> dict:
        return {
            **super().describe(),
            "controller": self.controller.name,
            "plant": self.plant.name,
            "reference": "circle" if self.reference is None else self.reference.name,
            "gains": list(self.controller.gain_names),
        }
