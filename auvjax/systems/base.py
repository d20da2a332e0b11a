"""The System seam: everything the engine needs to know about what it simulates.

A :class:`System` is a frozen, hashable object (passed to ``jax.jit`` as a static argument, like
hj_reachability's ``Dynamics``). It says which inputs a case takes (:attr:`System.schema`), how a
batch of cases becomes an initial state and per-case constants (:meth:`System.prepare`), its
right-hand side returning ``(d state/dt, applied inputs)`` (:meth:`System.rhs`), and what it
observes for the metrics (:meth:`System.observe`, and for a plant with depth, attitude and
actuators, optionally :meth:`System.gauges`). The integrators and the engine in
:mod:`auvjax.sim` know nothing else about any controller.

Two kinds ship: the paper's loop in error coordinates (:mod:`auvjax.systems.errorsystem`, the
fast kernel) and :class:`~auvjax.systems.generic.TwelveState`, built from any :class:`Plant` and
:class:`Controller` written as plain JAX functions on the 12-state form (vehicle + reference).
"""

from __future__ import annotations

import inspect
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from .params import Array, Current, Inputs, Joint, State, Vehicle
from .schema import InputSpec, InvalidInput, Schema


class Observation(NamedTuple):
    """What the metrics are reduced from, at one state (batch-shaped leaves).

    ``pos2``: ``x_e^2 + y_e^2`` [m^2]; ``err2``: the squared norm of all six tracking errors
    (mixed units); ``lyap``: a Lyapunov-like value whose rises the metrics record (the paper's
    ``V3``; NaN for a system that has none).
    """

    pos2: Array
    err2: Array
    lyap: Array


class Gauges(NamedTuple):
    """What the metrics see of a plant's depth, attitude and actuators at one state, beyond
    :class:`Observation` (batch-shaped leaves): a 6-DOF plant's (:meth:`System.gauges`).

    ``depth_err``: ``|z - z_d|`` [m]; ``pitch``, ``roll``: ``|theta|``, ``|phi|`` [rad];
    ``fin_limit``: True where a fin's command (rudder or stern planes, after the clip at its angle
    limit) is at that limit; ``rpm_limit``: True where the propeller's command is at its rpm limit
    (either sign).
    """

    depth_err: Array
    pitch: Array
    roll: Array
    fin_limit: Array
    rpm_limit: Array


class Course(NamedTuple):
    """What the metrics see of how a path is followed at one state (batch-shaped leaves; a
    System whose reference is a path, :meth:`System.course`).

    ``cross``: the signed cross-track error [m], the distance to the nearest point of the path
    (positive to port of its direction); ``along``: the along-track error [m], the path's arc
    length at that nearest point minus the reference's own (negative: behind it); ``on_leg``:
    True where that nearest point is on a straight leg; ``after_turn``: True where it is on a
    leg within ``turn_window`` metres of the turn before it (not on the first leg);
    ``target_dist`` ``(..., n_targets)``: the distance [m] to each of the mission's targets in
    order (the end of every leg, or every waypoint after the first); ``arrive``: the radius [m]
    within which a target counts as reached.
    """

    cross: Array
    along: Array
    on_leg: Array
    after_turn: Array
    target_dist: Array
    arrive: Array


class Model(NamedTuple):
    """What a controller knows: the nominal vehicle and its estimate of the current."""

    vehicle: Vehicle
    current: Current


Law = Callable[[Joint, Model, dict, Any], tuple[Inputs, Any]]


@dataclass(frozen=True)
class Controller:
    """A tracking controller as plain JAX functions.

    Args:
        name: how specs and outputs call it.
        law: ``law(y, model, gains, xc) -> (Inputs, dxc/dt)``: the inputs from the measured
            closed-loop state ``y`` (:class:`~auvjax.systems.params.Joint`: vehicle and
            reference), what the controller knows (:class:`Model`), its gains (a dict of
            scalars or batch arrays) and its own state ``xc`` (``()`` when it has none).
        gains: ``(name, default)`` pairs; each gain is a sweepable input. A default of None is
            derived by ``resolve``.
        init: ``init(y0, model, gains) -> xc0``; None: a stateless controller.
        lyapunov: ``lyapunov(y, model, gains) -> V``, a Lyapunov-like value (optional).
        resolve: ``resolve(gains, vehicle) -> gains`` with derived defaults filled in.
        restrict: ``(input, kind, why)``: inputs whose range this controller narrows.
        units: ``(gain, unit)`` pairs, for labels.
        doc: one line for listings.
        follows: the references it can follow (``"circle"``: the paper's; ``"path"``: a line, a
            lawnmower, waypoints; :mod:`auvjax.systems.references`). Default: both.
    """

    name: str
    law: Law
    gains: tuple[tuple[str, float | None], ...] = ()
    init: Callable | None = None
    lyapunov: Callable | None = None
    resolve: Callable | None = None
    restrict: tuple[tuple[str, str, str], ...] = ()
    units: tuple[tuple[str, str], ...] = ()
    doc: str = ""
    follows: tuple[str, ...] = ("circle", "path")

    @property
    def gain_names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.gains)

    def gain_specs(self) -> tuple[InputSpec, ...]:
        units = dict(self.units)
        return tuple(
            InputSpec(n, None if d is None else float(d), "real", units.get(n, ""), f"{self.name} gain")
            for n, d in self.gains
        )

    def derived(self, columns: Mapping[str, Any], vehicle: Vehicle) -> dict:
        """The gains of a batch of cases that default to a value derived from other inputs
        (``k2`` tied to ``k1`` by the paper's (10)) and are not given, resolved."""
        missing = [n for n, d in self.gains if d is None and columns.get(n) is None]
        if not missing:
            return {}
        g = self.gain_values(columns, vehicle, np)
        return {n: g[n] for n in missing}

    def gain_values(self, columns: Mapping[str, Any], vehicle: Vehicle, xp) -> dict:
        """The gains of a batch of cases, defaults and derived values filled in."""
        g = {
            n: None if columns.get(n, d) is None else xp.asarray(columns.get(n, d), dtype=xp.float64)
            for n, d in self.gains
        }
        return self.resolve(g, vehicle) if self.resolve else g


def stateless(fn: Callable, name: str | None = None, doc: str = "") -> Controller:
    """A :class:`Controller` from a plain function ``fn(y, model, **gains) -> Inputs``.

    Every parameter after the first two must have a default: those are the gains (numbers).
    """
    params = list(inspect.signature(fn).parameters.values())
    if len(params) < 2 or any(p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in params):
        raise InvalidInput(
            f"controller {getattr(fn, '__name__', fn)!r} must be a function (y, model, *, gain=default, "
            "...) -> Inputs"
        )
    gains = []
    for p in params[2:]:
        d = p.default
        if d is p.empty or isinstance(d, bool) or not isinstance(d, int | float):
            raise InvalidInput(
                f"controller {fn.__name__!r}: parameter {p.name!r} needs a numeric default (it is a gain)"
            )
        gains.append((p.name, float(d)))

    def law(y, model, g, xc):
        return fn(y, model, **g), ()

    return Controller(
        name=name or fn.__name__,
        law=law,
        gains=tuple(gains),
        doc=doc or (inspect.getdoc(fn) or "").split("\n")[0],
        follows=tuple(getattr(fn, "follows", ("circle", "path"))),  # (a function may declare it)
    )


@dataclass(frozen=True)
class Plant:
    """A vehicle model: ``f(s, F, vehicle, current, **params) -> ds/dt`` (a
    :class:`~auvjax.systems.params.State`; ``u, v, r`` relative to the water), with extra
    sweepable ``params`` as ``(name, default)`` pairs beyond the six of
    :class:`~auvjax.systems.params.Vehicle`."""

    name: str
    f: Callable[..., State]
    params: tuple[tuple[str, float], ...] = ()
    doc: str = ""

    def param_specs(self) -> tuple[InputSpec, ...]:
        return tuple(InputSpec(n, float(d), "real", "", f"{self.name} parameter") for n, d in self.params)


class System(ABC):
    """What the engine simulates. Subclasses are frozen dataclasses, hence hashable and static.

    State and per-case constants are pytrees whose leaves are batch-shaped arrays or scalars;
    every method is a pure function of them.
    """

    #: What is simulated, in outputs (``controller`` column, metadata).
    name: str

    @property
    @abstractmethod
    def schema(self) -> Schema:
        """The inputs a case of this system takes, with defaults and allowed values."""

    @abstractmethod
    def prepare(self, columns: Mapping[str, Any], dt: float, xp) -> tuple[Any, Any]:
        """``(x0, k)``: the initial state and per-case constants of a batch of cases.

        Args:
            columns: input name -> scalar or array of shape ``(N,)``; missing inputs take their
                defaults. Already validated against :attr:`schema`.
            dt: the step [s] (for per-step constants such as the Gauss-Markov decay).
            xp: ``numpy`` or ``jax.numpy`` (traced, e.g. under ``jax.grad``).
        """

    @abstractmethod
    def rhs(self, x: Any, k: Any, d: Any = None) -> tuple[Any, Inputs]:
        """``(dx/dt, Inputs applied at x)``; ``d``: this step's drive (None without one)."""

    @abstractmethod
    def observe(self, x: Any, k: Any) -> Observation:
        """What the metrics need at ``x``."""

    @abstractmethod
    def joint(self, x: Any, k: Any) -> Joint:
        """The 12-state closed loop (vehicle, reference) at a state of :meth:`tracking`."""

    def derived(self, columns: Mapping[str, Any]) -> dict:
        """The inputs of a batch of cases that are derived from others when not given (a
        controller's tied gain), resolved; default: none."""
        return {}

    def specialise(self, columns: Mapping[str, Any]) -> System:
        """This system with the features a batch needs compiled in (static); default: itself."""
        return self

    def drive(self, k: Any, keys: Array):
        """``(state0, step)`` of what is held over each step, or None (deterministic)."""
        return None

    def tracking(self) -> System:
        """A system whose state also carries what :meth:`joint` needs to rebuild the vehicle and
        the reference; its trajectories of the shared states equal this one's. Default: itself."""
        return self

    def validate(self, columns: Mapping[str, Any]) -> None:
        """Refuse inputs this System cannot run, beyond their ranges in :attr:`schema` (a speed a
        plant cannot hold), with one line; called before any compute. Default: nothing more."""
        return None

    def gauges(self, x: Any, k: Any, d: Any = None) -> Gauges | None:
        """What the metrics see of depth, attitude and actuators at ``x`` (``d``: this step's drive,
        as in :meth:`rhs`), or None: a plant without them (a 3-DOF one). None costs the time loop
        nothing (no operation is traced) and the metrics reduced from them are NaN. Default: None."""
        return None

    def rhs_gauges(self, x: Any, k: Any, d: Any = None) -> tuple[Any, Inputs, Gauges | None]:
        """:meth:`rhs` and :meth:`gauges` at once, for the time loop's first RK4 stage: a System
        whose gauges share its right-hand side's work (the actuator commands) computes it once
        here. Default: both called."""
        dx, F = self.rhs(x, k, d)
        return dx, F, self.gauges(x, k, d)

    def course(self, x: Any, k: Any) -> Course | None:
        """What the metrics see of how a path is followed at ``x`` (:class:`Course`), or None: a
        reference that is not a path (the paper's circle). None costs the time loop nothing and
        the path metrics are NaN. Default: None."""
        return None

    def extras(self, x: Any, k: Any) -> dict:
        """Channels a saved trajectory carries beside the 12-state loop (a 6-DOF plant's depth,
        pitch, fin angles, rpm), name -> batch-shaped array; default: none."""
        return {}

    def describe(self) -> dict:
        """What outputs record about the system."""
        return {"name": self.name, "kind": type(self).__name__}
