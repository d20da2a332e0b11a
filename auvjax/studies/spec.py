"""Sweep specs (TOML) -> validated spec -> table of cases.

A spec has ``[system]`` (the controller, the plant, the kernel), ``[sim]`` (horizon, step, dtype,
metric settings, accuracy guard, saved trajectories), ``[base]`` (inputs that override the
defaults for every case), ``[grid]`` (axes combined as a cartesian product; ``controller`` may be
one, to compare controllers on identical cases), ``[random]`` (``samples`` per grid point,
``seed``, and axes drawn per case), and ``[[plot]]`` entries. Everything is checked before any
compute, against the schemas of the spec's Systems; a mistake is one :class:`InvalidInput` line
that names the key and what is allowed.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import itertools
import json
import math
import threading
import tomllib
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..sim.cases import row_labels
from ..sim.config import SimConfig
from ..sim.integrate import METRIC_NAMES
from ..systems import references, registry
from ..systems.actuated import REFUSED as REFUSED_ON_ACTUATED
from ..systems.actuated import ActuatedPlant, OnDesignModel
from ..systems.base import System
from ..systems.inputs import LIMITS, STRESSOR_NAMES
from ..systems.schema import MAX_MAGNITUDE, InvalidInput, finite_number, read_text
from ..systems.schema import seed as seed_value
from . import budget
from . import horizon as horizon_mod

#: The text-valued axis that chooses each case's controller, when controllers are compared on
#: identical cases.
CONTROLLER = "controller"
#: The text-valued axis that chooses each case's plant, when plants are compared on identical cases.
PLANT = "plant"
#: The text-valued axis that chooses each case's reference (the circle, a path, a user's), when
#: references are compared on identical cases.
REFERENCE = "reference"
#: The grid axes whose values are names, not numbers: each chooses part of a case's System (the
#: engine's text-valued columns, :mod:`auvjax.sim.cases`).
CHOICES = (CONTROLLER, PLANT, REFERENCE)
TOP_KEYS = ("name", "description", "system", "sim", "base", "grid", "random", "plot", "path")
SYSTEM_KEYS = ("controller", "plant", "kernel", "reference")
SIM_KEYS = (
    "t_final",
    "dt",
    "dtype",
    "tail",
    "settle_tol",
    "diverge",
    "guard_samples",
    "guard_rtol",
    "guard_atol",
    "trajectories",
    "traj_every",
    "worst_trajectories",
    "accuracy",
    "pilot_samples",
)
GRID_KINDS = ("linspace", "logspace", "values")
RANDOM_KINDS = ("uniform", "normal")
PLOT_KINDS = ("heatmap", "line")
REDUCTIONS = ("max", "mean", "min", "median", "quantile")
PLOT_KEYS = ("kind", "metric", "x", "y", "reduce", "q", "log", "bound_contour", "where")
#: ``[random]``'s own settings; its other keys are inputs to draw.
RANDOM_KEYS = ("samples", "seed")
#: The steps [s] an ``accuracy`` chooses from, largest first (halvings).
STEP_LADDER = (0.1, 0.05, 0.025, 0.0125, 0.00625, 0.003125)
#: Metrics a plot may show: the engine's, and ``success`` (its mean is the success rate).
PLOT_METRICS = (*METRIC_NAMES, "success")


@dataclass(frozen=True)
class GridAxis:
    name: str
    values: tuple  # floats; names for a choice axis (:data:`CHOICES`)

    @property
    def choice(self) -> bool:
        """Do its values name a choice (a controller), not numbers?"""
        return self.name in CHOICES


@dataclass(frozen=True)
class RandomAxis:
    name: str
    dist: str  # "uniform" (low, high) or "normal" (mean, std)
    a: float
    b: float


@dataclass(frozen=True)
class Plot:
    kind: str
    metric: str
    x: str
    y: str | None = None
    reduce: str = "max"
    q: float | None = None
    log: bool = False
    bound_contour: bool = False
    where: tuple = ()  # (grid axis, value) pairs: the plot shows only those cases

    @property
    def reduced(self) -> str:
        """How the cases behind one pixel or point are combined, in words."""
        how = f"quantile {self.q:g}" if self.reduce == "quantile" else self.reduce
        if self.metric == "success" and self.reduce == "mean":
            how = "rate"
        return how

    @property
    def stem(self) -> str:
        axes = f"{self.x}_{self.y}" if self.y else self.x
        sub = "".join(f"_{k}_{v:g}" if isinstance(v, float) else f"_{k}_{v}" for k, v in self.where)
        return f"{self.kind}_{self.metric}_{self.reduce}_{axes}{sub}"

    @property
    def subset(self) -> str:
        """The cases shown, in words ("" for all; an infinite limit is "unlimited")."""

        def word(k, v):
            if isinstance(v, float):
                return "unlimited" if v == math.inf and k in LIMITS else f"{v:g}"
            return str(v)

        return ", ".join(f"{k} = {word(k, v)}" for k, v in self.where)


@dataclass(frozen=True)
class SystemChoice:
    """What a spec simulates: controller names (several when ``controller`` is a grid axis), plant
    names (several when ``plant`` is), the kernel, the folder import paths are looked up in first
    (or several, in order), the choice axes in the grid's order (what labels a case's System), and
    reference names (several when ``reference`` is a grid axis; the ``[path]`` table's waypoints
    go to ``"waypoints"``).

    With a plant that has its own state and actuators (``remus100``) among the plants, every
    System runs on that plant's design model (:class:`~auvjax.systems.actuated.OnDesignModel`):
    identical cases on both plants isolate what the 3-DOF model leaves out."""

    controllers: tuple[str, ...] = (registry.yang_li.NAME,)
    plants: tuple[str, ...] = (registry.FOSSEN.name,)
    kernel: str = "auto"
    base_dir: str | tuple[str, ...] | None = None
    axes: tuple[str, ...] = ()
    references: tuple[str, ...] = ("circle",)  # the paper's, or paths (auvjax.systems.references)
    points: tuple | None = None  # the [path] table's waypoints, for reference "waypoints"
    turn_radius: float | None = None  # the [path] table's turn_radius (the input's default)

    @property
    def plant(self) -> str:
        """The plant, when one runs (the first otherwise)."""
        return self.plants[0]

    @property
    def reference(self) -> str:
        """The reference, when one is followed (the first otherwise)."""
        return self.references[0]

    def _reference(self, name: str, base):
        """The reference ``name`` resolves to: the ``[path]`` table goes to ``"waypoints"`` (and,
        when no reference of the spec is ``"waypoints"``, to the one there is: refused there)."""
        table = name == "waypoints" or "waypoints" not in self.references
        points, radius = (self.points, self.turn_radius) if table else (None, None)
        return registry.resolve_reference(name, points, base, radius)

    def systems(self) -> dict:
        """Label -> the System that simulates it: the controller's name (no choice axis, or
        ``controller`` the one), the plant's or the reference's (the one axis), or the tuple of
        the choice axes' values in the grid's order."""
        base = registry.folders(self.base_dir)
        plants = {p: registry.resolve_plant(p, base) for p in self.plants}
        actuated = next((p for p in plants.values() if isinstance(p, ActuatedPlant)), None)
        refs = {r: self._reference(r, base) for r in self.references}
        out = {}
        for c in self.controllers:
            ctrl = registry.resolve_controller(c, base)
            for pn, p in plants.items():
                for rn, ref in refs.items():
                    system = registry.system(ctrl, p, self.kernel, ref)
                    if actuated is not None and not isinstance(p, ActuatedPlant):
                        system = OnDesignModel(system, actuated)
                    names = {CONTROLLER: c, PLANT: pn, REFERENCE: rn}
                    if len(self.axes) == 1:
                        label = names[self.axes[0]]
                    elif len(self.axes) > 1:
                        label = tuple(names[a] for a in self.axes)
                    else:
                        label = c
                    out[label] = system
        return out

    def fingerprint(self) -> dict:
        """What identifies the simulated code: names, and the source of the user's own modules."""
        base = registry.folders(self.base_dir)
        out = {"controllers": list(self.controllers), "plant": self.plant, "kernel": self.kernel}
        if self.references != ("circle",):
            out["reference"] = self.reference
            out["points"] = None if self.points is None else [list(p) for p in self.points]
        if len(self.references) > 1:
            out["references"] = list(self.references)
        if len(self.plants) > 1:
            out["plants"] = list(self.plants)
        sources = {}
        for name in (*self.controllers, *self.plants, *self.references):
            if ":" in name:
                sources[name] = registry.source_hash(name, base)
        return {**out, "sources": sources}


@dataclass(frozen=True)
class Spec:
    name: str
    description: str
    sim: SimConfig
    base: dict[str, float]
    grid: tuple[GridAxis, ...]
    samples: int
    seed: int
    random: tuple[RandomAxis, ...]
    plots: tuple[Plot, ...]
    system: SystemChoice = SystemChoice()
    guard_samples: int = 64
    guard_rtol: float = 1e-2
    guard_atol: float = 1e-3
    trajectories: tuple[int, ...] = ()
    traj_every: int = 10
    worst_trajectories: int = 3
    accuracy: float | None = None  # [m]: choose the step from it (sweep.choose_step), not dt
    pilot_samples: int = 64
    chosen: dict | None = field(default=None, compare=False)  # the pilot's evidence, once chosen
    text: str = field(default="", compare=False)

    @property
    def n_cases(self) -> int:
        return math.prod(len(a.values) for a in self.grid) * self.samples

    @cached_property
    def systems(self) -> dict[str, System]:
        return self.system.systems()

    @property
    def choices(self) -> tuple[str, ...]:
        """The choice axes of the grid (``controller`` when controllers are compared), in order."""
        return tuple(a.name for a in self.grid if a.choice)

    @property
    def compared(self) -> bool:
        """Does a grid axis choose among Systems?"""
        return bool(self.choices)

    def engine_system(self) -> System | dict[str, System]:
        """What :func:`auvjax.sim.engine.run` takes: one System, or the mapping by label (the value
        of the cases' choice columns)."""
        return self.systems if self.compared else next(iter(self.systems.values()))

    def labels(self, table: pd.DataFrame) -> np.ndarray | None:
        """Per row of ``table``, the label of its System (None when one System runs)."""
        return row_labels(table, self.choices)

    def of(self, table: pd.DataFrame, labels) -> np.ndarray:
        """The rows of ``table`` whose System's label is one of ``labels`` (every row when one
        System runs and it is one of them)."""
        labels = set(labels)
        if not self.compared:
            return np.full(len(table), next(iter(self.systems)) in labels)
        if len(self.choices) == 1:
            return table[self.choices[0]].isin(labels).to_numpy()
        return np.fromiter((label in labels for label in self.labels(table)), bool, len(table))

    def taking(self, table: pd.DataFrame, name: str) -> np.ndarray:
        """The rows of ``table`` whose System takes input ``name``."""
        if not self.compared:
            return np.ones(len(table), bool)
        return self.of(table, [label for label, s in self.systems.items() if name in s.schema])

    @property
    def key(self) -> str:
        """A hash of everything that affects the computed rows (not the plots)."""
        d = asdict(self)
        for k in ("plots", "text", "description", "name", "trajectories", "traj_every", "worst_trajectories"):
            d.pop(k)
        d.pop("chosen")
        d["sim"] = self.sim.to_dict()
        d["system"] = self.system.fingerprint()
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]

    @property
    def asked_key(self) -> str:
        """:attr:`key` of the spec as written: with ``[sim] accuracy``, before its pilot chose the
        step (a resumed sweep is matched by it before any pilot runs)."""
        if self.accuracy is None or self.chosen is None:
            return self.key
        asked = dataclasses.replace(self.sim, dt=unchosen_dt(self.sim.t_final))
        return dataclasses.replace(self, sim=asked, chosen=None).key


def unchosen_dt(t_final: float) -> float:
    """The step a spec with ``[sim] accuracy`` holds until its pilot chooses one."""
    return min(STEP_LADDER[0], t_final)


def table(where: str, value: Any) -> dict:
    """``value`` if it is a TOML table, else :class:`InvalidInput`."""
    if not isinstance(value, dict):
        raise InvalidInput(f"{where} must be a table, got {value!r}")
    return value


def did_you_mean(name: Any, known) -> str:
    """``"; did you mean X?"`` for the known name closest to a misspelt ``name`` (difflib), or ""."""
    if not isinstance(name, str):
        return ""
    close = difflib.get_close_matches(name, [str(k) for k in known], n=1)
    return f"; did you mean {close[0]}?" if close else ""


def unknown_keys(where: str, keys, allowed) -> None:
    """Refuse the first key not in ``allowed`` (with the allowed key it is closest to)."""
    for k in keys:
        if k not in allowed:
            raise InvalidInput(
                f"unknown key {where}{k}{did_you_mean(k, allowed)} (allowed: {', '.join(allowed)})"
            )


def grid_axis(name: str, value: Any, max_n: int = budget.MAX_CASES) -> GridAxis:
    """A ``{linspace | logspace = [start, stop, n]}`` or ``{values = [...]}`` axis (at most
    ``max_n`` values: the cases' limit)."""
    where = f"[grid].{name}"
    d = table(where, value)
    if len(d) != 1 or next(iter(d)) not in GRID_KINDS:
        hint = did_you_mean(next(iter(d)), GRID_KINDS) if len(d) == 1 else ""
        raise InvalidInput(
            f"{where} must be exactly one of {{{', '.join(GRID_KINDS)} = [...]}}, got {d!r}{hint}"
        )
    kind, args = next(iter(d.items()))
    if not isinstance(args, list):
        raise InvalidInput(f"{where}.{kind} must be a list, got {args!r}")
    if kind == "values":
        if not args:
            raise InvalidInput(f"{where}.values is empty; give at least one value")
        vals = [_number_or_inf(f"{where}.values[{i}]", v) for i, v in enumerate(args)]
        if len(set(vals)) != len(vals):
            raise InvalidInput(f"{where}.values repeats a value")
    else:
        if len(args) != 3:
            raise InvalidInput(f"{where}.{kind} must be [start, stop, n], got {args!r}")
        start = finite_number(f"{where}.{kind}[0] (start)", args[0])
        stop = finite_number(f"{where}.{kind}[1] (stop)", args[1])
        n = finite_number(f"{where}.{kind}[2] (n)", args[2], integer=True)
        if n < 1:
            raise InvalidInput(f"{where}.{kind} has n = {n}; the range is empty, n must be >= 1")
        if n > max_n:
            raise InvalidInput(
                f"{where}.{kind} has n = {n:,}, more than the {max_n:,} cases allowed (--max-cases)"
            )
        if kind == "logspace" and (start <= 0 or stop <= 0):
            raise InvalidInput(f"{where}.logspace needs start > 0 and stop > 0 (values, not exponents)")
        fn = np.linspace if kind == "linspace" else np.geomspace
        vals = fn(start, stop, n).tolist()
    return GridAxis(name, tuple(float(v) for v in vals))


def _number_or_inf(where: str, value: Any) -> float:
    """A number; ``inf`` passes here (a limit may be unlimited) and the input's range decides."""
    if isinstance(value, float) and math.isinf(value):
        return value
    return finite_number(where, value)


def _choice_axis(name: str, value: Any) -> GridAxis:
    """A choice axis (:data:`CHOICES`): ``{values = ["name", ...]}``, names or import paths."""
    where = f"[grid].{name}"
    d = table(where, value)
    args = d.get("values")
    if set(d) != {"values"} or not isinstance(args, list) or not args:
        raise InvalidInput(f'{where} must be {{values = ["name", ...]}} ({name} names or import paths)')
    for i, v in enumerate(args):
        if not isinstance(v, str) or not v:
            raise InvalidInput(f"{where}.values[{i}] must be a {name} name or import path, got {v!r}")
    if len(set(args)) != len(args):
        raise InvalidInput(f"{where}.values names a {name} twice")
    return GridAxis(name, tuple(args))


def _random_axis(name: str, value: Any) -> RandomAxis:
    where = f"[random].{name}"
    d = table(where, value)
    if len(d) != 1 or next(iter(d)) not in RANDOM_KINDS:
        hint = did_you_mean(next(iter(d)), RANDOM_KINDS) if len(d) == 1 else ""
        raise InvalidInput(
            f"{where} must be exactly one of {{uniform = [low, high]}} or {{normal = [mean, std]}}, "
            f"got {d!r}{hint}"
        )
    dist, args = next(iter(d.items()))
    if not isinstance(args, list) or len(args) != 2:
        raise InvalidInput(f"{where}.{dist} must be a list of two numbers, got {args!r}")
    a, b = (finite_number(f"{where}.{dist}[{i}]", v) for i, v in enumerate(args))
    if dist == "uniform" and not a < b:
        raise InvalidInput(f"{where}.uniform needs low < high, got [{a}, {b}] (an empty range)")
    if dist == "normal" and b < 0:
        raise InvalidInput(f"{where}.normal needs std >= 0, got {b}")
    return RandomAxis(name, dist, float(a), float(b) + 0.0)  # + 0.0: numpy refuses std = -0.0


def _plot(i: int, value: Any, grid: tuple[GridAxis, ...]) -> Plot:
    grid_names = tuple(a.name for a in grid)
    where = f"[[plot]] #{i + 1}"
    d = table(where, value)
    unknown_keys(f"{where} ", d, PLOT_KEYS)
    log = d.get("log", False)
    bound_contour = d.get("bound_contour", False)
    for key, v in (("log", log), ("bound_contour", bound_contour)):
        if not isinstance(v, bool):
            raise InvalidInput(f"{where} {key} must be true or false, got {v!r}")
    kind = d.get("kind")
    if kind not in PLOT_KINDS:
        raise InvalidInput(
            f"{where} kind must be one of {', '.join(PLOT_KINDS)}, got {kind!r}"
            f"{did_you_mean(kind, PLOT_KINDS)}"
        )
    metric = d.get("metric")
    if metric not in PLOT_METRICS:
        raise InvalidInput(
            f"{where} metric must be one of {', '.join(PLOT_METRICS)}, got {metric!r}"
            f"{did_you_mean(metric, PLOT_METRICS)}"
        )
    axes = ("x", "y") if kind == "heatmap" else ("x",)
    if kind == "line" and "y" in d:
        raise InvalidInput(f"{where} is a line; it takes x only, not y")
    for ax in axes:
        if d.get(ax) not in grid_names:
            raise InvalidInput(
                f"{where} {ax} must be a [grid] axis ({', '.join(grid_names) or 'none defined'}), "
                f"got {d.get(ax)!r}{did_you_mean(d.get(ax), grid_names)}"
            )
    if kind == "heatmap" and d["x"] == d["y"]:
        raise InvalidInput(f"{where} x and y must be different axes")
    reduce = d.get("reduce", "max")
    if reduce not in REDUCTIONS:
        raise InvalidInput(
            f"{where} reduce must be one of {', '.join(REDUCTIONS)}, got {reduce!r}"
            f"{did_you_mean(reduce, REDUCTIONS)}"
        )
    q = d.get("q")
    if reduce == "quantile":
        if q is None or isinstance(q, bool) or not (isinstance(q, int | float) and 0 <= q <= 1):
            raise InvalidInput(f"{where} reduce = 'quantile' needs q in [0, 1], got {q!r}")
    elif q is not None:
        raise InvalidInput(f"{where} q is only used with reduce = 'quantile'")
    q = None if q is None else float(q)
    subset = []
    for k, v in table(f"{where} where", d.get("where", {})).items():
        axis = next((a for a in grid if a.name == k), None)
        if axis is None or k in (d.get("x"), d.get("y")):
            others = [a for a in grid_names if a not in (d.get("x"), d.get("y"))]
            raise InvalidInput(
                f"{where} where.{k} must be a [grid] axis other than the plot's own{did_you_mean(k, others)}"
            )
        if v not in axis.values:
            shown = ", ".join(f"{x:g}" if isinstance(x, float) else str(x) for x in axis.values)
            raise InvalidInput(f"{where} where.{k} = {v!r} is not one of the axis' values ({shown})")
        subset.append((k, v if axis.choice else float(v)))
    return Plot(
        kind, metric, d["x"], d.get("y"), reduce, q, log, bound_contour and kind == "heatmap", tuple(subset)
    )


def _system(data: Any, grid_d: dict, base_dir: str | None, path: Any = None) -> SystemChoice:
    d = table("[system]", data)
    unknown_keys("[system].", d, SYSTEM_KEYS)
    ctrl = d.get("controller", registry.yang_li.NAME)
    if CONTROLLER in grid_d:
        if "controller" in d:
            raise InvalidInput("controller is set in both [system] and [grid]; set it in one place")
        controllers = _choice_axis(CONTROLLER, grid_d[CONTROLLER]).values
    elif isinstance(ctrl, str) and ctrl:
        controllers = (ctrl,)
    else:
        raise InvalidInput(
            f"[system].controller must be a controller name or import path, got {ctrl!r}; to compare "
            "several, write controller = { values = [...] } in [grid]"
        )
    if PLANT in grid_d:
        if "plant" in d:
            raise InvalidInput("plant is set in both [system] and [grid]; set it in one place")
        plants = _choice_axis(PLANT, grid_d[PLANT]).values
    else:
        plant = d.get("plant", registry.FOSSEN.name)
        if not isinstance(plant, str) or not plant:
            raise InvalidInput(
                f"[system].plant must be a plant name or import path, got {plant!r}; to compare "
                "several, write plant = { values = [...] } in [grid]"
            )
        plants = (plant,)
    kernel = d.get("kernel", "auto")
    if kernel not in registry.KERNELS:
        raise InvalidInput(
            f"[system].kernel must be one of {', '.join(registry.KERNELS)}, got {kernel!r}"
            f"{did_you_mean(kernel, registry.KERNELS)}"
        )
    if REFERENCE in grid_d:
        if "reference" in d:
            raise InvalidInput("reference is set in both [system] and [grid]; set it in one place")
        refs = _choice_axis(REFERENCE, grid_d[REFERENCE]).values
        where = "[grid].reference.values[{i}]"
    else:
        refs, where = (d.get("reference", "circle"),), "[system].reference"
    for i, reference in enumerate(refs):
        shipped = isinstance(reference, str) and reference in references.REFERENCES
        if not isinstance(reference, str) or (":" not in reference and not shipped):
            raise InvalidInput(
                f"{where.format(i=i)} must be one of {', '.join(references.REFERENCES)} or "
                f"'module:function' (your own function of time), got {reference!r}"
                f"{did_you_mean(str(reference), tuple(references.REFERENCES))}"
            )
    points, turn_radius = None, None
    if path is not None:
        p = table("[path]", path)
        unknown_keys("[path].", p, ("points", "turn_radius"))
        if "points" not in p:
            raise InvalidInput("[path] needs points = [[x, y], ...] (the waypoints, relative to x_d0, y_d0)")
        pts = p["points"]
        ok = isinstance(pts, list) and all(
            isinstance(q, list)
            and len(q) == 2
            and all(isinstance(c, int | float) and not isinstance(c, bool) for c in q)
            for q in pts
        )
        if not ok or len(pts) < 2:
            raise InvalidInput(
                f"[path].points must be at least two [x, y] pairs of numbers, got {pts!r}"[:160]
            )
        points = tuple(tuple(float(c) for c in q) for q in pts)
        flat = [c for q in points for c in q]
        if not all(math.isfinite(c) and abs(c) <= MAX_MAGNITUDE for c in flat):
            bad = next(c for c in flat if not (math.isfinite(c) and abs(c) <= MAX_MAGNITUDE))
            raise InvalidInput(
                f"[path].points must be finite coordinates [m] of at most {MAX_MAGNITUDE:g} in magnitude, "
                f"got {bad:g}"
            )
        if "turn_radius" in p:
            turn_radius = finite_number("[path].turn_radius", p["turn_radius"])
            if turn_radius <= 0:
                raise InvalidInput(
                    f"[path].turn_radius must be > 0 m (each corner is rounded by an arc of this "
                    f"radius; sharp corners are not flown), got {turn_radius:g}"
                )
    axes = tuple(k for k in grid_d if k in CHOICES)
    choice = SystemChoice(
        tuple(controllers), tuple(plants), kernel, base_dir, axes, tuple(refs), points, turn_radius
    )
    choice.systems()  # resolve now: an unknown name or a path that does not import is refused here
    return choice


def _refused_factor(where: str, name: str, systems: dict[str, System]) -> None:
    """Refuse a model-error factor in a sweep with a 6-DOF plant (REMUS), in one line."""
    plants = (getattr(s, "plant", None) for s in systems.values())
    six = next((p.name for p in plants if isinstance(p, ActuatedPlant)), None)
    if six is not None and name in REFUSED_ON_ACTUATED:
        raise InvalidInput(
            f"{where}.{name}: model-error factors scale a 3-DOF plant's m11 ... d33; {six} has its own "
            "parameters, so they are refused for a sweep with it (set the design model m11 ... d33 instead)"
        )


def _validate(where: str, name: str, values: Any, systems: dict[str, System]) -> None:
    """Check an input against the schema of every System that takes it; refuse it if none does."""
    _refused_factor(where, name, systems)
    takers = {c: s for c, s in systems.items() if name in s.schema}
    if not takers:
        raise _unknown_input(where, name, systems)
    for c, s in takers.items():
        try:
            s.schema.validate({name: values})
        except InvalidInput as exc:
            also = f" ({_label_words(c)})" if len(systems) > 1 else ""
            raise InvalidInput(f"{where}.{exc}{also}") from None


def _label_words(label) -> str:
    """A System's label in a refusal: ``controller ilos``, ``reference line``, or the choices'
    values joined (``ilos, remus100``)."""
    if not isinstance(label, str):
        return ", ".join(map(str, label))
    if label in references.REFERENCES:
        return f"reference {label}"
    return f"plant {label}" if label in registry.PLANTS else f"controller {label}"


def _input_names(systems: dict[str, System]) -> list[str]:
    return sorted({n for s in systems.values() for n in s.schema.names})


def _unknown_input(where: str, name: str, systems: dict[str, System], also=()) -> InvalidInput:
    """The refusal of a name that no System takes as an input (nor is one of ``also``, the
    section's own keys), with the closest known name."""
    inputs = _input_names(systems)
    own = f"{', '.join(also)}, or an input: " if also else ""
    hint = did_you_mean(name, (*also, *inputs))
    return InvalidInput(f"unknown input {where}.{name}{hint} (allowed: {own}{', '.join(inputs)})")


def _count(where: str, value: Any, least: int) -> int:
    """An integer setting of at least ``least``."""
    n = int(finite_number(where, value, integer=True))
    if n < least:
        raise InvalidInput(f"{where} must be >= {least}, got {n}")
    return n


def _tolerance(where: str, value: Any, *, zero: bool) -> float:
    """A tolerance of the accuracy guard: finite and > 0 (>= 0 where ``zero``: a relative tolerance
    of 0 leaves the absolute one alone, as a sweep with an ``accuracy`` judges)."""
    v = float(finite_number(where, value))
    if v < 0 or (v == 0 and not zero):
        allowed = "a finite number >= 0 (0: the absolute tolerance alone)" if zero else "a finite number > 0"
        raise InvalidInput(f"{where} must be {allowed}, got {value!r}")
    return v


def _sim_section(data: Any) -> dict:
    """``[sim]``: the engine's settings (:class:`~auvjax.sim.config.SimConfig`, a sweep's horizon
    where unset, an unset tail fitting a shorter one) and the sweep's own (accuracy, pilot, guard,
    saved trajectories), as :class:`Spec`'s fields; the trajectories are checked against the case
    count later."""
    sim_d = dict(table("[sim]", data))
    unknown_keys("[sim].", sim_d, SIM_KEYS)
    extra = {k: sim_d.pop(k) for k in SIM_KEYS[6:] if k in sim_d}
    for k in ("t_final", "dt", "tail", "settle_tol", "diverge"):
        if k in sim_d:
            finite_number(f"[sim].{k}", sim_d[k])
    accuracy = extra.get("accuracy")
    if accuracy is not None:
        accuracy = float(finite_number("[sim].accuracy", accuracy))
        if accuracy <= 0:
            raise InvalidInput(f"[sim].accuracy must be > 0 m, got {accuracy}")
        if "dt" in sim_d:
            raise InvalidInput("[sim] sets both dt and accuracy; set one (accuracy chooses dt)")
        sim_d["dt"] = unchosen_dt(sim_d.get("t_final", horizon_mod.SWEEP.t_final))
    pilot_samples = _count("[sim].pilot_samples", extra.get("pilot_samples", 64), 1)
    sim = SimConfig(horizon_mod.SWEEP, **sim_d)
    try:
        sim.validate()
    except InvalidInput as exc:
        raise exc.named(lambda name: f"[sim].{name}") from None
    trajectories = extra.get("trajectories", [])
    if not isinstance(trajectories, list):
        raise InvalidInput(f"[sim].trajectories must be a list of case indices, got {trajectories!r}")
    return {
        "sim": sim,
        "guard_samples": _count("[sim].guard_samples", extra.get("guard_samples", 64), 0),
        "guard_rtol": _tolerance("[sim].guard_rtol", extra.get("guard_rtol", 1e-2), zero=True),
        "guard_atol": _tolerance("[sim].guard_atol", extra.get("guard_atol", 1e-3), zero=False),
        "traj_every": _count("[sim].traj_every", extra.get("traj_every", 10), 1),
        "worst_trajectories": _count("[sim].worst_trajectories", extra.get("worst_trajectories", 3), 0),
        "trajectories": tuple(trajectories),
        "accuracy": accuracy,
        "pilot_samples": pilot_samples,
    }


def _base_section(data: Any, systems: dict[str, System]) -> dict[str, float]:
    """``[base]``: inputs every case shares (``k2 = "tied"``: derived, as if not given)."""
    base = {}
    for k, v in table("[base]", data).items():
        if k in CHOICES:
            raise InvalidInput(f"[base].{k}: the {k} goes in [system] (or in [grid] to compare)")
        if k == "k2" and v == "tied":
            _validate("[base]", k, None, systems)
            continue
        base[k] = float(_number_or_inf(f"[base].{k}", v))  # inf: an unlimited limit
        _validate("[base]", k, base[k], systems)
    return base


def _random_section(data: Any, systems: dict[str, System]) -> tuple[int, int, tuple[RandomAxis, ...]]:
    """``[random]``: ``(samples per grid point, seed, the drawn axes)``."""
    rnd_d = dict(table("[random]", data))
    for k, v in rnd_d.items():  # a misspelt setting is not an input either: refused by name first
        _refused_factor("[random]", k, systems)
        if k not in RANDOM_KEYS and k not in CHOICES and not any(k in s.schema for s in systems.values()):
            if isinstance(v, dict):
                raise _unknown_input("[random]", k, systems, RANDOM_KEYS)
            raise InvalidInput(
                f"unknown key [random].{k}{did_you_mean(k, (*RANDOM_KEYS, *_input_names(systems)))} "
                f"([random] takes {', '.join(RANDOM_KEYS)}, and inputs to draw as tables)"
            )
    samples = _count("[random].samples", rnd_d.pop("samples", 1), 1)
    seed = seed_value("[random].seed", rnd_d.pop("seed", 0))
    for k in CHOICES:
        if k in rnd_d:
            raise InvalidInput(f"[random].{k}: a {k} is compared on a [grid] axis, not drawn")
    for k in references.INTEGERS:
        if k in rnd_d:
            raise InvalidInput(
                f"[random].{k} is an integer; a distribution draws fractions: put it on a [grid] axis "
                f"({k} = {{ values = [2, 4] }}) or in [base]"
            )
    random = tuple(_random_axis(k, v) for k, v in rnd_d.items())
    if samples > 1 and not random:
        raise InvalidInput("[random].samples > 1 needs at least one random axis")
    return samples, seed, random


def _set_once(base: dict, grid: tuple[GridAxis, ...], random: tuple[RandomAxis, ...], systems) -> None:
    """Refuse an input set in two sections; check each axis's name (and a grid's values)."""
    seen: dict[str, str] = {k: "[base]" for k in base}
    for where, names in (("[grid]", [a.name for a in grid]), ("[random]", [a.name for a in random])):
        for n in names:
            if n in seen:
                raise InvalidInput(f"{n} is set in both {seen[n]} and {where}; set it in one place")
            seen[n] = where
    for axis in grid:
        if not axis.choice:
            _validate("[grid]", axis.name, np.array(axis.values), systems)
    for axis in random:
        _validate("[random]", axis.name, np.zeros(0), systems)  # the name; values once drawn


def parse(
    data: dict,
    name: str = "sweep",
    text: str = "",
    base_dir: str | Path | None = None,
    max_cases: int = budget.MAX_CASES,
) -> Spec:
    """Validate a spec already read from TOML; raises :class:`InvalidInput` on the first mistake.

    ``base_dir``: where import paths of ``[system]`` are looked up first (the spec's folder);
    ``max_cases``: more cases are refused before they are enumerated.
    """
    unknown_keys("", data, TOP_KEYS)
    name = data.get("name", name)
    if not isinstance(name, str) or not name or "/" in name:
        raise InvalidInput(f"name must be a non-empty string without '/', got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise InvalidInput(f"description must be a string, got {description!r}")
    settings = _sim_section(data.get("sim", {}))
    grid_d = table("[grid]", data.get("grid", {}))
    system = _system(
        data.get("system", {}), grid_d, None if base_dir is None else str(base_dir), data.get("path")
    )
    systems = system.systems()
    base = _base_section(data.get("base", {}), systems)
    for k in grid_d:  # an unknown name is refused by name before its values are read
        _refused_factor("[grid]", k, systems)
        if k not in CHOICES and not any(k in s.schema for s in systems.values()):
            raise _unknown_input("[grid]", k, systems, CHOICES)
    grid = tuple(
        _choice_axis(k, v) if k in CHOICES else grid_axis(k, v, max_cases) for k, v in grid_d.items()
    )
    samples, seed, random = _random_section(data.get("random", {}), systems)
    settings["sim"] = settings["sim"].replace(seed=seed)  # the stochastic stressors draw from it too
    _set_once(base, grid, random, systems)
    plots_d = data.get("plot", [])
    if not isinstance(plots_d, list):
        raise InvalidInput("plot must be an array of tables: write [[plot]]")
    plots = tuple(_plot(i, p, grid) for i, p in enumerate(plots_d))
    n_cases = math.prod(len(a.values) for a in grid) * samples
    for c in settings["trajectories"]:
        if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c < n_cases:
            raise InvalidInput(
                f"[sim].trajectories entries must be case indices in [0, {n_cases}), got {c!r}"
            )
    spec = Spec(
        name=name,
        description=description,
        base=base,
        grid=grid,
        samples=samples,
        seed=seed,
        random=random,
        plots=plots,
        system=system,
        text=text,
        **settings,
    )
    budget.check_cases(spec.n_cases, max_cases)
    budget.check_steps(spec.sim.steps[0], spec.n_cases, "raise [sim].dt or shorten [sim].t_final")
    # the first block of draws, to refuse a bad distribution at once (every chunk checks its own)
    SpecCases(spec).random_columns(np.arange(min(spec.n_cases, DRAW_BLOCK)))
    return spec


def check_systems(spec: Spec) -> None:
    """What a run checks before its first chunk (:func:`auvjax.sim.cases.groups`: every System's
    inputs against its schema and its own rules, a path's geometry built, a turn the plant cannot
    hold warned of), for a command to call before it prints or runs anything; the refusal names
    each input as the spec sets it (``[grid].turn_radius``), and a ``[random]`` range where its
    end is what is refused. Not part of :func:`parse`: it computes with JAX, which starts its
    backend (a command chooses its devices first)."""
    from ..sim.cases import groups

    source = SpecCases(spec)

    where = {"waypoints": "[path].points"}  # (a path's builder names its points "waypoints")
    if spec.system.turn_radius is not None:
        where["turn_radius"] = "[path].turn_radius"
    where.update({k: f"[base].{k}" for k in spec.base})
    where.update({a.name: f"[grid].{a.name}" for a in spec.grid})
    where.update({a.name: f"[random].{a.name}" for a in spec.random})
    try:
        groups(source, spec.base, spec.engine_system())
    except InvalidInput as exc:
        message = str(exc.named(where.get))
        drawn = next((a for a in spec.random if a.name == exc.key), None)
        if drawn is not None:
            at = "an end of its range" if drawn.dist == "uniform" else "within one std of its mean"
            message += (
                f" ({at}, {drawn.dist} [{drawn.a:g}, {drawn.b:g}]: every value drawn from it must be allowed)"
            )
        raise InvalidInput(message) from None


def load(path: str | Path, max_cases: int = budget.MAX_CASES) -> Spec:
    """Read and validate a spec file (import paths are looked up next to it first)."""
    path = Path(path)
    text = read_text(path, "spec")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInput(f"{path} is not valid TOML: {exc}") from None
    return parse(data, name=path.stem, text=text, base_dir=path.resolve().parent, max_cases=max_cases)


#: Random draws are made in blocks of this many draw indices, each from its own generator keyed by
#: (seed, axis, block): the draws of any rows are computed without those of the rows before them.
DRAW_BLOCK = 1 << 16


class SpecCases:
    """The cases of a spec, computed for any rows on demand (what :func:`auvjax.sim.engine.run`
    takes from a sweep): no table of all cases is ever built.

    Row ``g * samples + s`` is draw ``s`` at grid point ``g`` (grid axes in file order, the last
    varying fastest): its grid values are index arithmetic. Its random inputs are keyed by its
    draw index (:meth:`draw_ids`) through generators per (seed, axis, block of
    :data:`DRAW_BLOCK` draws) of numpy's ``SeedSequence``, so a spec always gives the same cases
    whatever the chunking, and cases that differ only in their choices (the controller) get the
    same draws. A System's cases (a label: the value of the one choice axis, or the tuple of
    several) are every row with its values' indices on the choice axes.
    """

    def __init__(self, spec: Spec):
        self.spec = spec
        self.sizes = (*(len(a.values) for a in spec.grid), spec.samples)
        self.n = math.prod(self.sizes)
        self.choices = spec.choices
        self.names = tuple(a.name for a in (*spec.grid, *spec.random) if not getattr(a, "choice", False))
        self._choice = [j for j, a in enumerate(spec.grid) if a.choice]  # their positions
        self._other = [j for j in range(len(self.sizes)) if j not in self._choice]
        combos = list(itertools.product(*(spec.grid[j].values for j in self._choice)))
        self.labels = None
        if self._choice:
            self.labels = np.empty(len(combos), object)
            self.labels[:] = [c[0] if len(c) == 1 else c for c in combos]
        self._cache: dict = {}  # one block per axis: consecutive chunks mostly need the same
        self._recent: dict = {}  # (first row, size) -> (rows, grid, random columns): _varying's
        self._recent_lock = threading.Lock()

    def count(self, label) -> int:
        return self.n if label is None else self.n // len(self.labels)

    def rows(self, label, start: int, stop: int) -> np.ndarray:
        """The ``start``-th to ``stop``-th rows of ``label``'s System, ascending."""
        r = np.arange(start, stop, dtype=np.int64)
        if label is None:
            return r
        parts = (label,) if len(self._choice) == 1 else label
        index = dict(zip(self._other, np.unravel_index(r, [self.sizes[j] for j in self._other]), strict=True))
        for j, value in zip(self._choice, parts, strict=True):
            index[j] = np.full(len(r), self.spec.grid[j].values.index(value))
        return np.ravel_multi_index(tuple(index[j] for j in range(len(self.sizes))), self.sizes)

    def draw_ids(self, rows: np.ndarray) -> np.ndarray:
        """Per row, the index of its draws: its row in the sweep without the choice axes."""
        rows = np.asarray(rows, np.int64)
        if not self._choice:
            return rows
        index = np.unravel_index(rows, self.sizes)
        keep = self._other
        return np.ravel_multi_index(tuple(index[j] for j in keep), tuple(self.sizes[j] for j in keep))

    def grid_columns(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        index = np.unravel_index(np.asarray(rows, np.int64), self.sizes)
        out = {}
        for j, axis in enumerate(self.spec.grid):
            values = np.asarray(axis.values, dtype=object if axis.choice else np.float64)
            out[axis.name] = values[index[j]]
        return out

    def _block(self, j: int, b: int) -> np.ndarray:
        # a sweep's background thread (the guard's reference) draws from the same source: the
        # block is returned as drawn, never read back from a cache another thread may clear
        key = (j, b)
        block = self._cache.get(key)
        if block is None:
            axis = self.spec.random[j]
            rng = np.random.default_rng([self.spec.seed, j, b])
            draw = rng.uniform if axis.dist == "uniform" else rng.normal
            if len(self._cache) >= 4 * max(len(self.spec.random), 1):
                self._cache.clear()
            block = self._cache[key] = draw(axis.a, axis.b, DRAW_BLOCK)
        return block

    def random_columns(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        ids = self.draw_ids(rows)
        blocks, offsets = np.divmod(ids, DRAW_BLOCK)
        out = {}
        for j, axis in enumerate(self.spec.random):
            col = np.empty(len(ids))
            for b in np.unique(blocks):
                mine = blocks == b
                col[mine] = self._block(j, int(b))[offsets[mine]]
            try:
                _validate("[random]", axis.name, col, self.spec.systems)
            except InvalidInput as exc:
                raise InvalidInput(f"{exc} (drawn from {axis.dist} [{axis.a}, {axis.b}])") from None
            out[axis.name] = col
        return out

    #: How many recent row sets :meth:`_varying` keeps: a sweep asks for a chunk's inputs for its
    #: kernel, then for the next chunk's, then for the first one's table; the guard's background
    #: thread asks for its sample's in between.
    RECENT = 4

    def _varying(self, rows: np.ndarray) -> tuple[dict, dict]:
        """The grid and random columns of ``rows``, reused when the same rows were among the
        :data:`RECENT` last asked for (the arrays are read-only: whoever asks again shares them)."""
        rows = np.asarray(rows, np.int64)
        key = (int(rows[0]) if len(rows) else -1, len(rows))
        with self._recent_lock:
            hit = self._recent.get(key)
        if hit is not None and np.array_equal(hit[0], rows):
            return hit[1], hit[2]
        grid, drawn = self.grid_columns(rows), self.random_columns(rows)
        for a in (*grid.values(), *drawn.values()):
            a.setflags(write=False)
        with self._recent_lock:
            self._recent.pop(key, None)
            self._recent[key] = (rows.copy(), grid, drawn)
            while len(self._recent) > self.RECENT:
                del self._recent[next(iter(self._recent))]  # the oldest
        return grid, drawn

    def columns(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        """The varying inputs of ``rows`` (not the choices), float64."""
        grid, drawn = self._varying(rows)
        return {**{k: v for k, v in grid.items() if k not in self.choices}, **drawn}

    def take(self, rows: np.ndarray) -> pd.DataFrame:
        """The cases of ``rows`` as a table (the choice columns included)."""
        grid, drawn = self._varying(rows)
        return pd.DataFrame({**grid, **drawn}, index=pd.RangeIndex(len(rows)))  # (rows without columns too)

    def summary(self, label) -> dict[str, np.ndarray]:
        """Every value a grid axis takes, and what a random axis's draws may be: its range (uniform)
        or mean and mean + std (normal), so that ``specialise`` compiles in what varies."""
        out = {a.name: np.asarray(a.values, np.float64) for a in self.spec.grid if not a.choice}
        for a in self.spec.random:
            out[a.name] = np.array([a.a, a.b] if a.dist == "uniform" else [a.a, a.a + a.b])
        return out


def draw_ids(spec: Spec) -> np.ndarray:
    """Per case, the index of its draws (:meth:`SpecCases.draw_ids` of every row)."""
    return SpecCases(spec).draw_ids(np.arange(spec.n_cases))


def cases(spec: Spec) -> pd.DataFrame:
    """The cases of a spec as one table (:class:`SpecCases` of every row; for small sweeps and
    tests: a sweep computes its cases chunk by chunk)."""
    return SpecCases(spec).take(np.arange(spec.n_cases))


def stressed(spec: Spec) -> list[str]:
    """The stressor inputs a spec sets."""
    names = [*spec.base, *(a.name for a in spec.grid), *(a.name for a in spec.random)]
    return sorted(n for n in names if n in STRESSOR_NAMES)
