"""References as plug-ins: the paper's circle (a reference vehicle turning at ``u_d, r_d``, the
default) or a path flown at ``u_d`` (:mod:`auvjax.systems.paths`): ``"line"``, ``"lawnmower"``,
``"waypoints"``.

On a path the reference is a point moving along it at ``u_d``: its state is the arc length ``s``
(``s' = u_d``, ``s(0) = 0``), and what a controller sees is the 12-state form's reference
``(x_d, y_d, psi_d, u_d, v_d, r_d)`` at ``s``: the path's point and tangent, ``v_d = 0`` and
``r_d = u_d kappa(s)`` (0 on a leg, ``u_d / R`` in a turn). It starts at ``(x_d0, y_d0)`` with
heading ``psi_d0`` (a line runs along it). The paper's law divides by ``r_d``: a path with
straight legs is refused for it. ILOS was made for paths.

Mission targets (``Reference.mission``): the end of every leg (a line's end; a lawnmower's legs), or
every waypoint after the first.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from . import paths
from .base import Course
from .params import Array, State
from .schema import InputSpec, InvalidInput


class Route(NamedTuple):
    """A reference's per-case constants: for a path, the path ``(..., n_seg, 5)``, the mission's
    targets ``(..., n_targets, 2)``, ``u_d``, the arrival radius and the turn window [m]; the rate
    of the reference's state (``u_d`` for a path's arc length, 1 for a function of time); a user's
    reference's parameters."""

    path: Array | None
    goals: Array | None
    u_d: Array
    arrive: Array | None
    window: Array | None
    rate: Array
    params: dict = {}
    end: Array | None = None  # the mission's length [m]: the run-out after it is no leg


ARRIVE = InputSpec(
    "arrive_radius", 5.0, "positive", "m", "a mission target counts as reached within this", "a distance"
)
TURN_WINDOW = InputSpec(
    "turn_window", None, "positive", "m",
    "path metrics: how far along a leg after a turn counts as 'after the turn' "
    "(default: the leg spacing, or 2 turn radii)", "a distance",
)  # fmt: skip
LEG_LENGTH = InputSpec(
    "leg_length", 200.0, "positive", "m", "length of a straight leg (a line's length)", "a length"
)
LEGS = InputSpec(
    "legs", 4.0, "positive", "", "lawnmower: number of legs (an integer)", "an integer from 1 to 10,000"
)
#: The inputs that are integers (the schema's kinds are real; a path's builder refuses fractions).
INTEGERS = ("legs",)
SPACING = InputSpec("leg_spacing", 40.0, "positive", "m", "lawnmower: distance between legs", "a length")
TURN = InputSpec(
    "turn_radius", None, "positive", "m", "radius of the turns (lawnmower default: leg_spacing / 2; "
    "waypoints default: 10 m)", "every turn is an arc of this radius; sharp corners are not flown",
)  # fmt: skip


@dataclass(frozen=True)
class Reference:
    """A path reference: its name, its inputs (beyond ``x_d0, y_d0, psi_d0, u_d``), the builder of
    its segments from one case's inputs, and whether it has straight legs (the paper's law
    cannot fly those: it divides by ``r_d``)."""

    name: str
    inputs: tuple[InputSpec, ...]
    build: Callable[[Mapping[str, float]], np.ndarray] = field(compare=False)
    mission: Callable[[Mapping[str, float], np.ndarray], np.ndarray] = field(compare=False)
    straight: bool = True
    doc: str = ""
    points: tuple = ()  # the waypoints, for "waypoints"

    @property
    def all_inputs(self) -> tuple[InputSpec, ...]:
        return (*self.inputs, ARRIVE, TURN_WINDOW)

    def route(self, columns: Mapping[str, Any], xp=np) -> Route:
        """The :class:`Route` of a batch of cases (paths built on the host, :func:`build`)."""
        path, goals, _ = build(self, columns)
        u_d = xp.asarray(columns.get("u_d", 5.0), dtype=xp.float64)
        # the run-out is the last segment of positive length (the padding after it has none)
        lengths = np.asarray(path)[..., 4]
        last = (lengths > 0).cumsum(axis=-1).argmax(axis=-1)
        end = np.take_along_axis(np.cumsum(lengths, axis=-1), last[..., None], axis=-1)[..., 0]
        end = end - np.take_along_axis(lengths, last[..., None], axis=-1)[..., 0]
        return Route(
            xp.asarray(path),
            xp.asarray(goals),
            u_d,
            xp.asarray(columns.get("arrive_radius", ARRIVE.default), dtype=xp.float64),
            xp.asarray(turn_window(self, columns), dtype=xp.float64),
            u_d,
            {},
            xp.asarray(end),
        )

    def state_at(self, s, route: Route) -> State:
        """What a controller sees at arc length ``s``: the path's point and tangent, ``u_d``,
        ``v_d = 0`` and ``r_d = u_d kappa(s)``."""
        x, y, psi, kappa = paths.pose(route.path, s)
        return State(x, y, psi, route.u_d + 0 * s, 0 * s, route.u_d * kappa)

    def course(self, vehicle: State, s, route: Route) -> Course:
        """How the path is followed (:class:`~auvjax.systems.base.Course`) by ``vehicle`` while
        the reference is at arc length ``s``."""
        cross, s_near, i = paths.cross_track(route.path, vehicle.x, vehicle.y)
        path = jnp.broadcast_to(route.path, jnp.shape(cross) + route.path.shape[-2:])
        kappa = jnp.take_along_axis(path[..., 3], i[..., None], axis=-1)[..., 0]
        before = jnp.take_along_axis(path[..., 3], jnp.maximum(i - 1, 0)[..., None], axis=-1)[..., 0]
        start = jnp.take_along_axis(paths.starts(path)[..., :-1], i[..., None], axis=-1)[..., 0]
        on_leg = (jnp.abs(kappa) < 1e-12) & (s_near < route.end)  # (the run-out is no leg)
        goals = route.goals
        dist = jnp.hypot(goals[..., 0] - vehicle.x[..., None], goals[..., 1] - vehicle.y[..., None])
        return Course(
            cross=cross,
            along=s_near - s,
            on_leg=on_leg,
            after_turn=on_leg & (i > 0) & (jnp.abs(before) > 0) & (s_near - start < route.window),
            target_dist=dist,
            arrive=route.arrive + 0 * cross,
        )


@dataclass(frozen=True)
class TimeReference:
    """A user's reference, ``fn(t, *, param=default, ...) -> (x_d, y_d, psi_d, u_d, v_d, r_d)``
    (traceable; its keyword parameters are sweepable inputs, as a plain controller's gains are):
    its state is the time ``t``. The path metrics measure the vehicle against the reference's
    own tangent (``e``, ``s`` of ILOS: cross- and along-track errors at the reference point), the
    legs where ``r_d = 0``; it has no mission targets (``mission_complete``, ``mission_time``: NaN)."""

    name: str
    fn: Callable = field(compare=False)
    params: tuple[tuple[str, float], ...] = ()
    doc: str = ""

    @property
    def all_inputs(self) -> tuple[InputSpec, ...]:
        return tuple(
            InputSpec(n, d, "real", "", f"reference {self.name}'s parameter") for n, d in self.params
        )

    inputs = all_inputs

    def route(self, columns: Mapping[str, Any], xp=np) -> Route:
        params = {n: xp.asarray(columns.get(n, d), dtype=xp.float64) for n, d in self.params}
        one = xp.asarray(1.0, dtype=xp.float64)
        return Route(None, None, one, None, None, one, params)

    def state_at(self, t, route: Route) -> State:
        out = self.fn(t, **route.params)
        if not isinstance(out, tuple | list):
            raise InvalidInput(
                f"reference {self.name!r} must return (x_d, y_d, psi_d, u_d, v_d, r_d), got one "
                f"{type(out).__name__}"
            )
        if len(out) != 6:
            raise InvalidInput(
                f"reference {self.name!r} must return (x_d, y_d, psi_d, u_d, v_d, r_d), got {len(out)} values"
            )
        return State(*(jnp.asarray(v) + 0 * t for v in out))

    def course(self, vehicle: State, t, route: Route) -> Course:
        d = self.state_at(t, route)
        gamma = d.psi + jnp.arctan2(d.v, d.u)
        c, sn = jnp.cos(gamma), jnp.sin(gamma)
        dx, dy = vehicle.x - d.x, vehicle.y - d.y
        cross = -sn * dx + c * dy
        return Course(
            cross=cross,
            along=c * dx + sn * dy,
            on_leg=jnp.abs(d.r) < 1e-12,
            after_turn=jnp.zeros_like(cross, bool),
            target_dist=jnp.zeros((*jnp.shape(cross), 0), cross.dtype),
            arrive=jnp.zeros_like(cross),
        )


def along(ref: Reference | TimeReference) -> str:
    """How a System's name says what it follows: "along a line", "along waypoints", "along
    mod:fn" (a user's function)."""
    plural_or_path = ref.name.endswith("s") or ":" in ref.name
    return f"along {ref.name}" if plural_or_path else f"along a {ref.name}"


def from_function(fn: Callable, name: str) -> TimeReference:
    """A :class:`TimeReference` from a plain function ``fn(t, *, param=default, ...)``."""
    params = list(inspect.signature(fn).parameters.values())
    if not params or params[0].kind not in (params[0].POSITIONAL_ONLY, params[0].POSITIONAL_OR_KEYWORD):
        raise InvalidInput(f"reference {name!r} must be a function (t, *, param=default, ...) -> 6 values")
    out = []
    for p in params[1:]:
        d = p.default
        if d is p.empty or isinstance(d, bool) or not isinstance(d, int | float):
            raise InvalidInput(f"reference {name!r}: parameter {p.name!r} needs a numeric default")
        out.append((p.name, float(d)))
    return TimeReference(name, fn, tuple(out), (fn.__doc__ or "").strip().split("\n")[0])


def _get(row: Mapping[str, float], spec: InputSpec, default: float | None = None) -> float | None:
    v = row.get(spec.name)
    return (spec.default if default is None else default) if v is None else float(v)


def _pose0(row):
    return (float(row.get("x_d0", 3.0)), float(row.get("y_d0", 5.0)), float(row.get("psi_d0", np.pi / 6)))


def _leg_ends(path: np.ndarray) -> np.ndarray:
    """The end of every straight leg of a path (its mission targets)."""
    ends = paths.end_points(path)
    return ends[path[:, 3] == 0, :2]


def _line(row):
    return paths.line(*_pose0(row), _get(row, LEG_LENGTH))


def _lawnmower(row):
    legs = _get(row, LEGS)
    return paths.lawnmower(
        *_pose0(row), legs=int(legs) if float(legs).is_integer() else legs, leg_length=_get(row, LEG_LENGTH),
        leg_spacing=_get(row, SPACING), turn_radius=row.get("turn_radius"),
    )  # fmt: skip


def _lawnmower_targets(row, path):
    """The end of every leg: leg ``k`` starts ``k`` spacings to port and runs ``leg_length``."""
    x0, y0, psi0 = _pose0(row)
    L, w = _get(row, LEG_LENGTH), _get(row, SPACING)
    out = []
    for k in range(int(_get(row, LEGS))):
        sx, sy = paths._leg_start(x0, y0, psi0, L, w, k)
        heading = psi0 + np.pi * (k % 2)
        out.append((sx + L * np.cos(heading), sy + L * np.sin(heading)))
    return np.array(out)


def waypoints(points, turn_radius: float | None = None) -> Reference:
    """The ``"waypoints"`` reference through ``points`` ``[(x, y), ...]`` (relative to ``(x_d0,
    y_d0)``, rotated by ``psi_d0``: the first leg's direction is the points' own), its corners
    rounded by ``turn_radius`` (the default of that input: 10 m unless given)."""
    radius = 10.0 if turn_radius is None else float(turn_radius)
    pts = tuple(tuple(float(c) for c in p) for p in np.asarray(points, float).reshape(-1, 2))

    def build(row):
        x0, y0, psi0 = _pose0(row)
        P = np.asarray(pts, float)
        c, s = np.cos(psi0), np.sin(psi0)
        P = np.stack([x0 + c * P[:, 0] - s * P[:, 1], y0 + s * P[:, 0] + c * P[:, 1]], axis=1)
        return paths.waypoints(P, _get(row, TURN, radius))

    def mission(row, path):
        x0, y0, psi0 = _pose0(row)
        P = np.asarray(pts, float)[1:]
        c, s = np.cos(psi0), np.sin(psi0)
        return np.stack([x0 + c * P[:, 0] - s * P[:, 1], y0 + s * P[:, 0] + c * P[:, 1]], axis=1)

    return Reference(
        "waypoints",
        (replace(TURN, default=radius),),
        build,
        mission,
        True,
        "straight legs through [path] points, corners rounded",
        pts,
    )


LINE = Reference(
    "line", (LEG_LENGTH,), _line, lambda row, path: _leg_ends(path), True, "a straight line along psi_d0"
)
LAWNMOWER = Reference(
    "lawnmower", (LEGS, LEG_LENGTH, SPACING, TURN), _lawnmower, _lawnmower_targets, True,
    "straight legs (legs of leg_length, leg_spacing apart to port) joined by turns of turn_radius",
)  # fmt: skip
#: The references that ship (``"circle"``: the paper's, no path).
REFERENCES = {"circle": None, "line": LINE, "lawnmower": LAWNMOWER, "waypoints": None}
DOCS = {
    "circle": "the paper's reference vehicle on a circle at u_d, r_d (default)",
    "line": LINE.doc,
    "lawnmower": LAWNMOWER.doc,
    "waypoints": "straight legs through the [path] table's points, corners rounded by turn_radius",
}


def resolve(name: str, points=None, turn_radius: float | None = None) -> Reference | None:
    """The shipped reference called ``name`` (None: the paper's circle); ``points`` for
    ``"waypoints"`` (a user's ``"module:function"``: :func:`auvjax.systems.registry.resolve_reference`)."""
    if name not in REFERENCES:
        raise InvalidInput(f"reference must be one of {', '.join(REFERENCES)}, got {name!r}", "reference")
    if name == "waypoints":
        if points is None:
            raise InvalidInput(
                "reference 'waypoints' needs a [path] table with points = [[x, y], ...]", "reference"
            )
        return waypoints(points, turn_radius)
    if points is not None or turn_radius is not None:
        raise InvalidInput(
            f"a [path] table is for reference 'waypoints', not {name!r} (set its inputs in [base])",
            "reference",
        )
    return REFERENCES[name]


def dry_run(ref: TimeReference) -> None:
    """Call a user's reference once at t = 0 with its defaults, so a broken one is refused in one
    line before any compute."""
    import jax

    try:
        route = ref.route({}, np)
        out = jax.eval_shape(lambda t: ref.state_at(t, route), jax.ShapeDtypeStruct((), np.float64))
    except InvalidInput:
        raise
    except Exception as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise InvalidInput(f"reference {ref.name!r} fails at t = 0: {type(exc).__name__}: {msg}") from None
    for name, v in zip(State._fields, out, strict=True):  # one number each, at one time
        if v.shape != () or not np.issubdtype(v.dtype, np.floating):
            got = f"an array of shape {v.shape}" if v.shape else f"of type {v.dtype}"
            raise InvalidInput(
                f"reference {ref.name!r} must return 6 real numbers at a time t (x_d, y_d, psi_d, u_d, "
                f"v_d, r_d); its {name}_d is {got}"
            )


def _rows(columns: Mapping[str, Any], names) -> tuple[list[dict], np.ndarray, int]:
    """The distinct combinations of ``names`` over the batch, and each case's index into them."""
    arrays = {n: np.atleast_1d(np.asarray(columns[n], float)) for n in names if columns.get(n) is not None}
    n = max([1, *(a.size for a in arrays.values())])
    if not arrays:
        return [{}], np.zeros(1, int), n
    if any(a.size not in (1, n) for a in arrays.values()):  # (per-axis values, as a run's checks
        # give them: every combination of them)
        grids = np.meshgrid(*(np.unique(a) for a in arrays.values()), indexing="ij")
        arrays = dict(zip(arrays, (g.ravel() for g in grids), strict=True))
        n = grids[0].size
    stacked = np.stack([np.broadcast_to(a, (n,)) for a in arrays.values()], axis=1)
    uniq, index = np.unique(stacked, axis=0, return_inverse=True)
    return [dict(zip(arrays, row, strict=True)) for row in uniq], index.reshape(-1), n


def build(ref: Reference, columns: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray, bool]:
    """Every case's path ``(N, n_seg, 5)`` and mission targets ``(N, n_targets, 2)`` (and whether
    all cases share one), padded to the batch's largest: segments of length 0
    at the end (their pose is the path's end), targets repeated (reached together with the last).
    Each distinct combination of the path's inputs is built once, on the host, and refused in one
    line if it is nonsense (:mod:`auvjax.systems.paths`)."""
    names = ("x_d0", "y_d0", "psi_d0", *(s.name for s in ref.inputs))
    rows, index, n = _rows(columns, names)
    built = [ref.build(r) for r in rows]
    if ref.name == "waypoints":
        _unreachable_corners(ref, rows, columns.get("arrive_radius"))
    goals = [np.asarray(ref.mission(r, p), float).reshape(-1, 2) for r, p in zip(rows, built, strict=True)]
    built = [np.concatenate([p, _run_out(p)]) for p in built]
    n_seg = max(len(p) for p in built)
    n_t = max(1, max(len(g) for g in goals))
    padded = []
    for p in built:
        end = paths.end_points(p)[-1]
        pad = np.tile([end[0], end[1], end[2], 0.0, 0.0], (n_seg - len(p), 1))
        padded.append(np.concatenate([p, pad]) if len(pad) else p)
    goals = [
        np.concatenate([g, np.tile(g[-1:], (n_t - len(g), 1))]) if len(g) else np.zeros((n_t, 2))
        for g in goals
    ]
    # per case, the batch first (a run shards every per-case constant along its first axis)
    N = max([1, *(np.size(v) for v in columns.values() if v is not None and np.ndim(v))])
    if len(rows) == 1:
        return (
            np.broadcast_to(padded[0], (N, *padded[0].shape)),
            np.broadcast_to(goals[0], (N, *goals[0].shape)),
            True,
        )
    return np.stack(padded)[index], np.stack(goals)[index], False


def _unreachable_corners(ref: Reference, rows: list[dict], arrive) -> None:
    """Warn when a rounded corner passes a waypoint farther than ``arrive_radius``: the path itself
    never reaches it, so ``mission_complete`` is 0 even for a vehicle on the path. The arc of
    radius ``R`` through a turn ``theta`` passes ``R (1 / cos(theta / 2) - 1)`` from its corner."""
    import warnings

    P = np.asarray(ref.points, float)
    d = np.diff(P, axis=0)
    turns = np.abs(np.angle(np.exp(1j * np.diff(np.arctan2(d[:, 1], d[:, 0])))))
    if not len(turns):
        return
    excess = 1 / np.cos(turns / 2) - 1  # per metre of radius
    a = float(np.min(ARRIVE.default if arrive is None else arrive))
    radius = max(_get(r, TURN, ref.inputs[0].default) for r in rows)
    gap = radius * excess
    i = int(np.argmax(gap))
    if gap[i] > a * (1 + 1e-9):
        warnings.warn(
            f"turn_radius = {radius:g} m rounds waypoint {i + 1} ({P[i + 1, 0]:g}, {P[i + 1, 1]:g}) "
            f"{gap[i]:.3g} m inside it, beyond arrive_radius = {a:g} m: even on the path that waypoint is "
            f"never reached (mission_complete 0); a turn_radius of at most {a / excess[i]:.3g} m, or an "
            f"arrive_radius of at least {gap[i]:.3g} m, lets it count",
            RuntimeWarning,
            stacklevel=3,
        )


#: After the mission the reference runs on along the last tangent: a straight segment of at least
#: this length [m] (or the path's own length) ends every path, so the path metrics measure the
#: vehicle against where the reference goes, not against the path's end point.
RUN_OUT = 1000.0


def _run_out(path: np.ndarray) -> np.ndarray:
    end = paths.end_points(path)[-1]
    return np.array([[end[0], end[1], end[2], 0.0, max(RUN_OUT, float(path[:, 4].sum()))]])


def turn_window(ref: Reference, columns: Mapping[str, Any]) -> Any:
    """``turn_window`` per case: as given, else the leg spacing (a lawnmower) or two turn radii."""
    given = columns.get("turn_window")
    if given is not None:
        return np.asarray(given, float)
    if ref.name == "lawnmower":
        return np.asarray(columns.get("leg_spacing", SPACING.default), float)
    return 2.0 * np.asarray(columns.get("turn_radius", 10.0), float)
