"""A plant with its own state and actuators, driven by any 3-DOF controller: Fossen's REMUS 100.

The paper's controllers (and ILOS, and a user's) output a surge force and a yaw moment ``(F_u,
F_r)`` for the design model of eq. (1). REMUS 100 (:mod:`auvjax.systems.remus100`) has none to
command: a propeller (rpm), a rudder and stern planes (angles), each with a lag and a limit, and
it moves in six degrees of freedom. :class:`Actuated` closes the loop through an allocation:

- **What the controller sees**: the horizontal-plane state ``(x, y, psi)`` and the
  water-relative ``u_r = u - u_c``, ``v_r = v - v_c`` with ``(u_c, v_c) = V_c (cos, sin)(beta_c -
  psi)`` (the paper's model defines ``u, v`` relative to the water), and ``r``. What it knows: its
  design model (``m11 ... d33``, by default REMUS's own reduction, :func:`design_vehicle`) and the
  current (or its estimate).
- **Surge force to rpm** (:func:`allocate`): the thrust ``(1 - t) X_prop(n, V_a)`` of the linear
  ``K_T(J)`` is inverted at the present advance speed ``V_a = wake U`` (``U`` the speed over
  ground, as the plant computes it): for ``F_u >= 0`` the forward branch's larger root of ``a n^2
  + b n = F_u / (1 - t)`` (``a = rho D^4 K_T0``, ``b = rho D^3 (K_Tmax - K_T0)/J_max V_a``, ``n``
  in rev/s), for ``F_u < 0`` the reverse branch ``n = -sqrt(-F_u / ((1 - t) a))``.
- **Yaw moment to rudder**: the rudder's moment ``N = (L/2) rho/2 U_rh^2 (2 S_fin) CL_r delta_r``
  inverted at the present relative horizontal speed ``U_rh`` (floored at :data:`U_FLOOR` so that it
  stays finite at rest), its sway force and drag left to the plant.
- **Depth and pitch** (:func:`depth_autopilot`): held by the stern planes with successive loop
  closure (Fossen 2021, Sec. 16.3.3, the pitch-and-depth autopilot REMUS missions use): an outer
  P loop on depth ``theta_d = sat(k_z (z - z_d), theta_max)`` and an inner PD loop on pitch
  ``delta_s = k_theta (theta - theta_d) + k_q q`` (a positive stern-plane angle pitches the nose
  down here). Chosen because the pitch loop is well damped by it at REMUS's speeds (``k_theta =
  2, k_q = 1.5`` give a damping ratio near 0.6 at 1.5 m/s against the metacentric restoring
  moment) and depth needs no faster loop than the horizontal tracking's; no integral action:
  REMUS is neutrally buoyant, so no constant force needs cancelling.
- All three commands are clipped at their limits and pass through the plant's first-order lags.
- **Metrics** (:meth:`Actuated.gauges`, reduced in the time loop): the largest depth error
  ``|z - z_d|``, pitch and roll, and the time a fin's or the propeller's command sits at its
  limit (``max_depth_err``, ``max_pitch``, ``max_roll``, ``t_fin_limit``, ``t_rpm_limit``).

A controller may also command the actuators itself: a law that returns :class:`Actuators`
``(delta_r, n, delta_s=None)`` bypasses the allocation (``delta_s=None``: the depth autopilot
keeps the stern planes).
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import inputs, model, references, remus100
from .base import Controller, Course, Gauges, Model, Observation, System
from .disturbance import Features, disturbance, drive, features, stress
from .generic import TwelveState, measured, observation
from .once import once
from .params import Array, Current, Inputs, Joint, Params, State, Vehicle
from .schema import InputSpec, InvalidInput, Schema

#: Floor of the relative horizontal speed in the rudder's inversion [m/s].
U_FLOOR = 0.05


class Actuators(NamedTuple):
    """Actuator commands a controller may return instead of :class:`~auvjax.systems.params.Inputs`:
    rudder angle [rad], propeller speed [rpm], stern-plane angle [rad] (None: the depth autopilot's)."""

    delta_r: Array
    n: Array
    delta_s: Array | None = None


class Vehicle15(NamedTuple):
    """REMUS 100's state as batch-shaped leaves, in the order of :func:`remus100.vector_field`."""

    x: Array
    y: Array
    z: Array
    phi: Array
    theta: Array
    psi: Array
    u: Array
    v: Array
    w: Array
    p: Array
    q: Array
    r: Array
    delta_r: Array
    delta_s: Array
    n: Array


def body_current(psi: Array, cur: Current) -> tuple[Array, Array]:
    """``(u_c, v_c) = V_c (cos, sin)(beta_c - psi)`` [m/s], as the plant computes it."""
    return cur.V_C * jnp.cos(cur.beta_C - psi), cur.V_C * jnp.sin(cur.beta_C - psi)


def horizontal(s: Vehicle15, cur: Current) -> State:
    """What a 3-DOF controller sees: ``(x, y, psi)`` and the water-relative ``(u, v)`` and ``r``."""
    u_c, v_c = body_current(s.psi, cur)
    return State(s.x, s.y, s.psi, s.u - u_c, s.v - v_c, s.r)


def thrust_rpm(F_u: Array, U: Array, p: remus100.Remus100Params) -> Array:
    """The propeller speed [rpm] whose thrust after deduction is ``F_u`` [N] at speed over ground
    ``U`` [m/s] (the inverse of :func:`remus100.propeller`'s thrust; see the module docstring)."""
    a = p.rho * p.D_prop**4 * p.KT_0
    b = p.rho * p.D_prop**3 * (p.KT_max - p.KT_0) / p.Ja_max * p.wake * U
    X = F_u / (1 - p.t_prop)
    fwd = X >= 0
    disc = jnp.where(fwd, b * b + 4 * a * jnp.where(fwd, X, 0.0), 1.0)
    n_fwd = (-b + jnp.sqrt(disc)) / (2 * a)
    n_rev = -jnp.sqrt(jnp.where(fwd, 1.0, -X) / a)
    return 60.0 * jnp.where(fwd, n_fwd, n_rev)


def rudder_angle(F_r: Array, U_rh_sq: Array, p: remus100.Remus100Params) -> Array:
    """The rudder angle [rad] whose yaw moment is ``F_r`` [N m] at relative horizontal speed
    ``sqrt(U_rh_sq)`` [m/s] (floored at :data:`U_FLOOR`)."""
    gain = (p.L / 2) * 0.5 * p.rho * jnp.maximum(U_rh_sq, U_FLOOR**2) * (2 * p.S_fin) * p.CL_delta_r
    return F_r / gain


def allocate(F: Inputs, s: Vehicle15, cur: Current, p: remus100.Remus100Params) -> tuple[Array, Array]:
    """``(delta_r_c, n_c)`` from a 3-DOF controller's ``(F_u, F_r)``, clipped at the limits."""
    U = jnp.sqrt(s.u**2 + s.v**2 + s.w**2 + 1e-12)
    u_c, v_c = body_current(s.psi, cur)
    U_rh_sq = (s.u - u_c) ** 2 + (s.v - v_c) ** 2
    n_c = jnp.clip(thrust_rpm(F.F_u, U, p), -p.n_max, p.n_max)
    d_r = jnp.clip(rudder_angle(F.F_r, U_rh_sq, p), -p.delta_max_r, p.delta_max_r)
    return d_r, n_c


class Depth(NamedTuple):
    """The depth autopilot's settings (per-case leaves): depth held [m], gains, pitch limit [rad]."""

    z_d: Array
    k_z: Array
    k_theta: Array
    k_q: Array
    theta_max: Array


#: Its inputs: sweepable like any other.
DEPTH_INPUTS = (
    InputSpec(
        "z_d",
        10.0,
        "nonnegative",
        "m",
        "depth held by the autopilot (the initial depth too)",
        "a depth below the surface",
    ),
    InputSpec("k_z", 0.1, "positive", "rad/m", "depth autopilot: depth gain"),
    InputSpec("k_theta", 2.0, "positive", "-", "depth autopilot: pitch gain"),
    InputSpec("k_q", 1.5, "positive", "s", "depth autopilot: pitch-rate gain"),
    InputSpec("theta_max", math.radians(20), "positive", "rad", "depth autopilot: largest pitch (20 deg)"),
)


def depth_autopilot(s: Vehicle15, d: Depth, p: remus100.Remus100Params) -> Array:
    """``delta_s_c = sat(k_theta (theta - theta_d) + k_q q)``, ``theta_d = sat(k_z (z - z_d),
    theta_max)`` [rad] (``z`` down, ``theta`` nose up)."""
    theta_d = jnp.clip(d.k_z * (s.z - d.z_d), -d.theta_max, d.theta_max)
    return jnp.clip(d.k_theta * (s.theta - theta_d) + d.k_q * s.q, -p.delta_max_s, p.delta_max_s)


def sway_amplitude(u_d: Array, r_d: Array, params: remus100.Remus100Params) -> Array:
    """The reference's steady sway speed ``|v*|`` [m/s] on its turn, self-consistently: ``d22(v)
    |v| = m11 u_d |r_d|`` with ``d22(v)`` the linear damping plus the cross-flow drag's secant at
    ``v`` (a quadratic in ``|v|``: ``c v^2 + d v - m11 u_d |r_d| = 0``)."""
    M = remus100.mass_matrix(params)
    d_lin = remus100.design_model(u_d, params).d22
    c = -remus100.cross_flow(jnp.asarray(1.0), jnp.asarray(0.0), params)[0]  # Y_cf = -c v|v|
    rhs = M[0, 0] * u_d * jnp.abs(r_d)
    return (-d_lin + jnp.sqrt(d_lin**2 + 4 * c * rhs)) / (2 * c)


def top_speed(params: remus100.Remus100Params = remus100.Remus100Params()) -> float:
    """The largest speed [m/s] the plant holds in still water at its rpm limit (bisection on
    :func:`remus100.can_hold`, to 1e-6 m/s)."""
    lo, hi = 0.0, 20.0
    with jax.enable_x64(True):
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if bool(remus100.can_hold(jnp.asarray(mid), params)) else (lo, mid)
    return lo


@functools.partial(jax.jit, static_argnums=1)
def _turn_rates(u_d: Array, params: remus100.Remus100Params) -> Array:
    rpm = jnp.minimum(remus100.steady_rpm(u_d, params), params.n_max)
    command = jnp.stack([jnp.full_like(u_d, params.delta_max_r), jnp.zeros_like(u_d), rpm])
    x0 = jnp.zeros((15, *u_d.shape), u_d.dtype).at[6].set(u_d).at[14].set(rpm)

    def f(x):
        return remus100.vector_field(x, command, jnp.zeros((2, *u_d.shape), u_d.dtype), params)

    def step(x, _):
        h = 0.05
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x, x[11]

    _, r = jax.lax.scan(step, x0, None, length=4000)
    return jnp.mean(jnp.abs(r[-400:]), axis=0)


def max_turn_rate(u_d, params: remus100.Remus100Params = remus100.Remus100Params()) -> np.ndarray:
    """The plant's steady yaw rate [rad/s] with the rudder at its limit and the propeller at the
    rpm that holds ``u_d`` in still water (stern planes level, no current): 200 s of RK4 at 0.05 s
    from ``u = u_d`` on a straight course, the mean of ``|r|`` over the last 20 s (on REMUS 100 at
    1.5 m/s: about 0.07 rad/s); ``u_d`` any shape, all at once. A turn of radius ``R`` at ``u_d``
    needs ``u_d / R``."""
    u = np.asarray(u_d, float)
    out = np.array([_turn_rate(float(v), params) for v in u.ravel()])
    return out.reshape(u.shape)


@functools.lru_cache(maxsize=256)
def _turn_rate(u_d: float, params: remus100.Remus100Params) -> float:
    with jax.enable_x64(True):  # (one shape, so one compilation per process)
        return float(_turn_rates(jnp.full(8, u_d, jnp.float64), params)[0])


def turn_warning(plant: ActuatedPlant, u_d, rate, what: str) -> str | None:
    """A warning when a reference asks a yaw rate ``rate`` [rad/s] beyond ``plant``'s full-rudder
    turn at ``u_d`` (:func:`max_turn_rate`), else None."""
    pairs = np.unique(np.stack([np.ravel(u_d), np.abs(np.ravel(rate))], axis=1), axis=0)
    limits = max_turn_rate(pairs[:, 0], plant.params)
    over = pairs[:, 1] / limits
    if not np.any(over > 1):
        return None
    i = int(np.argmax(over))
    u, r, limit = float(pairs[i, 0]), float(pairs[i, 1]), float(limits[i])
    return (
        f"{what} asks a yaw rate of {abs(r):.3g} rad/s at u_d = {u:g} m/s; {plant.name}'s rudder holds "
        f"about {limit:.3g} rad/s at its limit there (a turn of radius {u / limit:.3g} m or more): the "
        "rudder will saturate and the vehicle fall outside the turn"
    )


def design_vehicle(
    u_d: Array, r_d: Array, params: remus100.Remus100Params = remus100.Remus100Params()
) -> Vehicle:
    """REMUS's design model for the paper's reference at ``(u_d, r_d)``: :func:`remus100.design_model`
    with the cross-flow drag's secants at the reference's own steady sway speed
    (:func:`sway_amplitude`) and yaw rate ``|r_d|`` (without them, sway damping at ``v = 0`` is
    ``0.034 kg/s`` at 1.5 m/s and the reference would sideslip at ``m11 u_d r_d / d22``, 140 m/s)."""
    u_d, r_d = jnp.broadcast_arrays(jnp.asarray(u_d), jnp.asarray(r_d))
    if u_d.ndim:  # a batch of cases: one reduction each
        flat = jax.vmap(lambda a, b: design_vehicle(a, b, params))(u_d.ravel(), r_d.ravel())
        return Vehicle(*(jnp.reshape(v, u_d.shape) for v in flat))
    v_amp = sway_amplitude(u_d, r_d, params)
    return remus100.design_model(u_d, params, v_amp=v_amp, r_amp=jnp.abs(r_d))


@dataclass(frozen=True)
class ActuatedPlant:
    """A plant with its own state and actuator inputs (REMUS 100 the one that ships).

    ``states``: the state's names, in order; ``commands``: ``(name, unit)`` of its actuator inputs;
    ``defaults``: the inputs whose defaults differ on this plant (a speed it can hold, a turn its
    rudder can make)."""

    name: str
    states: tuple[str, ...]
    commands: tuple[tuple[str, str], ...]
    defaults: tuple[tuple[str, float], ...]
    doc: str = ""
    params: remus100.Remus100Params = remus100.Remus100Params()


REMUS100 = ActuatedPlant(
    "remus100",
    Vehicle15._fields,
    (("delta_r", "rad"), ("delta_s", "rad"), ("n", "rpm")),
    (("u_d", 1.5), ("r_d", 0.05), ("u0", 1.5), ("r0", 0.0)),
    doc="Fossen's REMUS 100, 6-DOF, propeller, rudder and stern planes (PythonVehicleSimulator c717e07)",
)
#: Stressors that scale a 3-DOF plant's parameters: no meaning for a 6-DOF vehicle.
REFUSED = inputs.FACTORS


class Command(NamedTuple):
    """What :class:`Actuated`'s right-hand side sends the plant at a state: the 3-DOF inputs the
    controller asked for (zeros for a law that commands the actuators itself), the rudder,
    stern-plane [rad] and propeller [rpm] commands clipped at their limits, the true current and
    the plant's parameters in the run's precision."""

    F: Inputs
    delta_r: Array
    delta_s: Array
    n: Array
    current: Current
    params: remus100.Remus100Params


class Coeffs(NamedTuple):
    vehicle: Vehicle  # the design model: the controller's and the reference's
    current: Current
    estimate: Current
    gains: dict
    F_u_max: Array
    F_r_max: Array
    dist: Any
    depth: Depth
    route: references.Route | None = None  # a path reference's (None: the paper's circle)


@dataclass(frozen=True)
class Actuated(System):
    """The closed loop of a 3-DOF :class:`~auvjax.systems.base.Controller` and an
    :class:`ActuatedPlant` through :func:`allocate` and :func:`depth_autopilot`. State: the
    plant's (:class:`Vehicle15`), the reference's (a 3-DOF :class:`State` under the design model)
    and the controller's own."""

    controller: Controller
    plant: ActuatedPlant = REMUS100
    features: Features = Features()
    reference: references.Reference | references.TimeReference | None = None  # (None: the circle)

    @property
    def name(self) -> str:
        along = "" if self.reference is None else " " + references.along(self.reference)
        return f"{self.controller.name} on {self.plant.name}{along}"

    @property
    def schema(self) -> Schema:
        path = () if self.reference is None else self.reference.all_inputs
        base = inputs.common_schema((*self.controller.gain_specs(), *path))
        for n, kind, why in self.controller.restrict:
            base = base.restrict(n, kind, why)
        specs = [s for s in base.specs if s.name not in REFUSED]
        return design_schema(Schema(tuple(specs)).with_specs(DEPTH_INPUTS), self.plant)

    def _columns(self, columns: Mapping[str, Any], xp=np) -> dict:
        return design_columns(self.schema, self.plant, columns, xp)

    def derived(self, columns: Mapping[str, Any]) -> dict:
        cols = self._columns(columns)
        out = {n: np.asarray(cols[n], float) for n in Vehicle._fields if columns.get(n) is None}
        return {**out, **self.controller.derived(cols, inputs.vehicle(cols))}

    def validate(self, columns: Mapping[str, Any]) -> None:
        """Refuse a reference speed ``u_d`` the plant cannot hold in still water (the rpm it needs
        beyond the limit), in one line; on a path, what :meth:`TwelveState.validate` refuses."""
        if self.reference is not None:
            TwelveState(self.controller, reference=self.reference).validate(columns)
        limits = [n for n in ("F_u_max", "F_r_max") if inputs.active(columns, n)]
        if limits and self._commands_actuators():
            raise InvalidInput(
                f"{limits[0]} limits a 3-DOF law's force before the allocation; {self.controller.name} "
                f"commands {self.plant.name}'s actuators itself (their own limits apply): leave it out",
                limits[0],
            )
        u_d = np.unique(np.asarray(columns.get("u_d", self.schema.default("u_d")), float))
        if np.any(u_d <= 0):
            raise InvalidInput(
                f"u_d = {float(u_d.min()):g} m/s on {self.plant.name}: its design model linearises the "
                "surge resistance at u_d (d11 = X_res(u_d) / u_d), so u_d must be > 0",
                "u_d",
            )
        with jax.enable_x64(True):
            held = np.asarray(remus100.can_hold(jnp.asarray(np.maximum(u_d, 1e-6)), self.plant.params))
        if not held.all():
            bad = float(u_d[~held].min())
            raise InvalidInput(
                f"u_d = {bad:g} m/s is beyond what {self.plant.name} can hold (its propeller's "
                f"{float(self.plant.params.n_max):g} rpm hold about {top_speed(self.plant.params):.3g} m/s "
                "in still water); choose a smaller u_d",
                "u_d",
            )
        cols = self._columns(columns)
        u = np.asarray(cols["u_d"], float)
        if isinstance(self.reference, references.TimeReference):
            return  # (a user's function of time: its turns are not known before it runs)
        if self.reference is None:
            rate, what = np.asarray(cols["r_d"], float), "the reference's circle"
        else:
            path, _, _ = references.build(self.reference, cols)
            rate = np.broadcast_to(u, path.shape[:-2]) * np.abs(path[..., 3]).max(axis=-1)
            own = "'" if self.reference.name.endswith("s") else "'s"
            what = f"the {self.reference.name}{own} tightest turn"
        message = turn_warning(self.plant, np.broadcast_to(u, np.shape(rate)), rate, what)
        if message:
            warnings.warn(message, RuntimeWarning, stacklevel=2)

    def _commands_actuators(self) -> bool:
        return commands_actuators(self.controller)

    def specialise(self, columns: Mapping[str, Any]) -> Actuated:
        return Actuated(self.controller, self.plant, features(columns), self.reference)

    def prepare(self, columns: Mapping[str, Any], dt: float, xp=np):
        cols = self._columns(columns, xp)
        veh = inputs.vehicle(cols, xp)
        y0 = inputs.initial_joint(cols, xp)
        route = None
        if self.reference is not None:  # (the reference at the path's start; its state: s = 0)
            route = self.reference.route(cols, xp)
            y0 = Joint(y0.vehicle, self.reference.state_at(0 * route.u_d, route))
        cur = inputs.current(cols, xp)
        st = stress(cols, xp)
        gains = self.controller.gain_values(cols, veh, xp)
        est = st.estimate or cur
        xc0 = self.controller.init(y0, Model(veh, est), gains) if self.controller.init else ()
        depth = Depth(*(xp.asarray(cols[n], dtype=xp.float64) for n in Depth._fields))
        s0 = y0.vehicle
        u_c, v_c = cur.V_C * xp.cos(cur.beta_C - s0.psi), cur.V_C * xp.sin(cur.beta_C - s0.psi)
        zero = 0.0 * (s0.x + s0.u + u_c + depth.z_d)
        rpm0 = remus100.steady_rpm(xp.maximum(s0.u, 1e-3), self.plant.params)
        rpm0 = xp.where(s0.u > 0, xp.minimum(rpm0, self.plant.params.n_max), 0.0)
        x15 = Vehicle15(
            s0.x + zero, s0.y + zero, depth.z_d + zero, zero, zero, s0.psi + zero,
            s0.u + u_c + zero, s0.v + v_c + zero, zero, zero, zero, s0.r + zero,
            zero, zero, xp.asarray(rpm0) + zero,
        )  # fmt: skip
        dist = disturbance(cur.V_C, st, dt, xp)
        k = Coeffs(veh, cur, est, gains, st.F_u_max, st.F_r_max, dist, depth, route)
        return (x15, y0.ref if route is None else 0 * route.u_d, xc0), k

    def commands(self, x, k: Coeffs, d=None) -> tuple[Command, Any]:
        """``(Command, dxc/dt)`` at ``x``: what :meth:`rhs` sends the plant (``d``: this step's drive)."""
        s, ref, xc = x
        ref = ref if k.route is None else self.reference.state_at(ref, k.route)
        f = self.features
        cur = Current(d.V, k.current.beta_C + d.dbeta) if f.gauss_markov else k.current
        seen = horizontal(s, cur)
        seen = seen._replace(**once({"u": seen.u, "v": seen.v}))
        meas = Joint(measured(seen, d) if f.noise else seen, ref)
        known = k.estimate if f.estimate else cur
        out, dxc = once(self.controller.law(meas, Model(k.vehicle, known), k.gains, xc))
        p = self.plant.params  # (as Python floats: known at trace time, and weak-typed in a float32 run)
        if isinstance(out, Actuators):
            d_r = jnp.clip(out.delta_r, -p.delta_max_r, p.delta_max_r)
            n_c = jnp.clip(out.n, -p.n_max, p.n_max)
            d_s = depth_autopilot(s, k.depth, p) if out.delta_s is None else out.delta_s
            d_s = jnp.clip(d_s, -p.delta_max_s, p.delta_max_s)
            F = Inputs(jnp.zeros_like(s.x), jnp.zeros_like(s.x))
        else:
            F = out
            if f.saturation:
                F = Inputs(jnp.clip(F.F_u, -k.F_u_max, k.F_u_max), jnp.clip(F.F_r, -k.F_r_max, k.F_r_max))
            d_r, n_c = allocate(F, s, cur, p)
            d_s = depth_autopilot(s, k.depth, p)
        d_r, d_s, n_c = once((d_r, d_s, n_c))
        return Command(F, d_r, d_s, n_c, cur, p), dxc

    def rhs(self, x, k: Coeffs, d=None):
        dx, F, _ = self._rhs(x, k, d)
        return dx, F

    def rhs_gauges(self, x, k: Coeffs, d=None):
        """:meth:`rhs` and :meth:`gauges` from one computation of the commands."""
        dx, F, c = self._rhs(x, k, d)
        return dx, F, self._gauges(x, k, c)

    def _rhs(self, x, k: Coeffs, d):
        s, ref, _ = x
        c, dxc = self.commands(x, k, d)
        F, d_r, d_s, n_c, cur, p = c
        dt = s.x.dtype  # (the plant's constants are float64 arrays: keep a float32 run float32)
        state = jnp.stack(jnp.broadcast_arrays(*s)).astype(dt)  # (15, N): state-major, one call
        command = jnp.stack(jnp.broadcast_arrays(d_r, d_s, n_c, s.x)[:3]).astype(dt)
        current = jnp.stack(jnp.broadcast_arrays(cur.V_C, cur.beta_C, s.x)[:2]).astype(dt)
        ds = Vehicle15(*remus100.vector_field(state, command, current, p).astype(dt))
        if k.route is None:
            dref = model.reference(ref, model.reference_inputs(ref, k.vehicle), Params(vehicle=k.vehicle))
        else:
            dref = k.route.rate + 0 * ref  # s' = u_d (a path), t' = 1 (a function of time)
        return (ds, dref, dxc), F, c

    def observe(self, x, k: Coeffs) -> Observation:
        return observation(self.joint(x, k), self.controller, Model(k.vehicle, k.estimate), k.gains)

    def gauges(self, x, k: Coeffs, d=None) -> Gauges:
        """Depth error ``|z - z_d|``, ``|theta|``, ``|phi|``, and whether a fin's or the propeller's
        command is at its limit: the commands :meth:`rhs` sends the plant (clipped at the limits),
        so a command at ``+-delta_max`` or ``+-n_max`` is one the controller, the allocation or the
        depth autopilot asked at or beyond it (in the time loop, those of the step's first RK4
        stage, :meth:`rhs_gauges`)."""
        return self._gauges(x, k, self.commands(x, k, d)[0])

    def _gauges(self, x, k: Coeffs, c: Command) -> Gauges:
        s, p = x[0], c.params
        fins = (jnp.abs(c.delta_r) >= p.delta_max_r) | (jnp.abs(c.delta_s) >= p.delta_max_s)
        rpm = jnp.abs(c.n) >= p.n_max
        return Gauges(jnp.abs(s.z - k.depth.z_d), jnp.abs(s.theta), jnp.abs(s.phi), fins, rpm)

    def drive(self, k, keys):
        return drive(k, keys, self.features)

    def joint(self, x, k) -> Joint:
        ref = x[1] if k.route is None else self.reference.state_at(x[1], k.route)
        return Joint(horizontal(x[0], k.current), ref)

    def course(self, x, k) -> Course | None:
        return None if k.route is None else self.reference.course(horizontal(x[0], k.current), x[1], k.route)

    def extras(self, x, k) -> dict:
        s = x[0]
        return {
            "z": s.z, "phi": s.phi, "theta": s.theta, "delta_r": s.delta_r, "delta_s": s.delta_s, "n": s.n,
        }  # fmt: skip

    def describe(self) -> dict:
        return {
            **super().describe(),
            "controller": self.controller.name,
            "plant": self.plant.name,
            "reference": "circle" if self.reference is None else self.reference.name,
            "gains": list(self.controller.gain_names),
        }


def commands_actuators(c: Controller) -> bool:
    """Does ``c``'s law return :class:`Actuators` (traced once on the paper's case, no compute)?"""
    system = TwelveState(c)
    x0, k = system.prepare({}, 0.01, np)
    out = jax.eval_shape(lambda x, k_: c.law(x[0], Model(k_.vehicle, k_.estimate), k_.gains, x[1]), x0, k)
    return isinstance(out[0] if isinstance(out, tuple) and len(out) == 2 else out, Actuators)


def design_schema(schema: Schema, plant: ActuatedPlant) -> Schema:
    """``schema`` with ``plant``'s defaults (a speed and turn it can make) and the design model
    ``m11 ... d33`` derived (default: the plant's own reduction, :func:`design_vehicle`)."""
    defaults = dict(plant.defaults)
    moved = [replace(s, default=defaults[s.name]) for s in schema.specs if s.name in defaults]
    derived = [
        replace(schema[n], default=None, doc=f"design model {n} (default: {plant.name}'s reduction)")
        for n in Vehicle._fields
    ]
    return schema.with_specs([*moved, *derived])


def design_columns(schema: Schema, plant: ActuatedPlant, columns: Mapping[str, Any], xp=np) -> dict:
    """``columns`` with ``schema``'s defaults and, where not given, the design model of each
    case's ``u_d, r_d`` filled in."""
    cols = {k: v for k, v in schema.defaults().items() if v is not None}
    cols.update({k: v for k, v in columns.items() if v is not None})
    missing = [n for n in Vehicle._fields if columns.get(n) is None]
    if missing:
        u_d, r_d = (xp.asarray(cols[n], dtype=xp.float64) for n in ("u_d", "r_d"))
        if xp is np:  # on the host: in float64 whatever the run's precision
            with jax.enable_x64(True):
                veh = Vehicle(*(np.asarray(v, np.float64) for v in design_vehicle(u_d, r_d, plant.params)))
        else:
            veh = design_vehicle(u_d, r_d, plant.params)
        cols.update({n: xp.asarray(getattr(veh, n)) for n in missing})
    return cols


@dataclass(frozen=True)
class OnDesignModel(System):
    """A 3-DOF System (the paper's plant) run on ``plant``'s design model: the same defaults and
    the same derived ``m11 ... d33`` as :class:`Actuated`, so that a comparison of the two plants
    on identical cases isolates what the 3-DOF model leaves out."""

    inner: System
    plant: ActuatedPlant = REMUS100

    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def schema(self) -> Schema:
        return design_schema(self.inner.schema, self.plant)

    def derived(self, columns: Mapping[str, Any]) -> dict:
        cols = design_columns(self.schema, self.plant, columns)
        out = {n: np.asarray(cols[n], float) for n in Vehicle._fields if columns.get(n) is None}
        return {**out, **self.inner.derived(cols)}

    def specialise(self, columns: Mapping[str, Any]) -> OnDesignModel:
        return OnDesignModel(self.inner.specialise(columns), self.plant)

    def tracking(self) -> OnDesignModel:
        return OnDesignModel(self.inner.tracking(), self.plant)

    def prepare(self, columns: Mapping[str, Any], dt: float, xp=np):
        return self.inner.prepare(design_columns(self.schema, self.plant, columns, xp), dt, xp)

    def rhs(self, x, k, d=None):
        return self.inner.rhs(x, k, d)

    def observe(self, x, k) -> Observation:
        return self.inner.observe(x, k)

    def joint(self, x, k) -> Joint:
        return self.inner.joint(x, k)

    def drive(self, k, keys):
        return self.inner.drive(k, keys)

    def extras(self, x, k) -> dict:
        return self.inner.extras(x, k)

    def gauges(self, x, k, d=None):
        return self.inner.gauges(x, k, d)

    def rhs_gauges(self, x, k, d=None):
        return self.inner.rhs_gauges(x, k, d)

    def course(self, x, k):
        return self.inner.course(x, k)

    def validate(self, columns: Mapping[str, Any]) -> None:
        self.inner.validate(columns)

    def describe(self) -> dict:
        return {**self.inner.describe(), "design_model": self.plant.name}

    def __getattr__(self, name):  # what else the inner System offers (the fast kernel's own)
        if name.startswith("__") or name in ("inner", "plant"):
            raise AttributeError(name)
        return getattr(self.inner, name)
