"""Gain design (``auvjax tune``): the gains that minimise a robust statistic of a metric over the
operating conditions a spec describes, by gradient descent through the differentiable simulation,
judged on a fresh sample against the default gains and a grid search on the same budget.

The operating conditions are the spec's ``[random]`` inputs (their distributions) at its
``[base]``: currents, initial poses, stressors such as ``F_u_max``. The objective is a statistic
(``mean``, a quantile ``qNN`` or ``max``) of a metric over them (``tail_pos_err``,
``final_pos_err``, ``iae_pos``, or ``settling``: the time the position error spends above the
spec's ``settle_tol``, a smooth surrogate of the settling time), plus optional penalties on the
peak surge force above a limit and on the energy (both relative to the default gains' objective).

Sample average approximation with common random numbers: one training sample of ``batch``
conditions is drawn once, and every restart, every step and the grid search are scored on the
same cases, so objective values compare like with like. The gains are free parameters mapped
into their box (``[d/10, 10 d]`` around the default ``d``; ILOS's approach speed ``U_a`` within
what the reference's speed and the plant allow, :func:`speed_box`; log-uniformly: ``lo
(hi/lo)^u``, ``u`` in the unit interval), moved by optax's
Adam, restarts batched with ``vmap``, projected back into the box after each step; the
simulation is float64 RK4 at the spec's step, each step rematerialised
in the backward pass so memory does not grow with the horizon. With ``theorem``, the paper's law
is searched only where Theorem 1's conditions hold: ``k2 = k1 m11/m22`` (10), ``k1`` inside the
interval where condition (12) holds at every ``r_d`` of the conditions (``C`` is linear in ``r_d``,
so its ends suffice), ``k3, k4 > 0``: a reparametrisation onto the certified set, so every point
the search visits is certified. Without it the search is free and the result says which
conditions it violates.

The budget counts simulations: a forward-and-backward pass counts as 3, a forward pass as 1; the
grid search spends the same budget on forward passes (cell centres of the same box, equal
numbers per axis). The three designs are then run by the batch engine on ``evaluate`` fresh
conditions drawn independently of the training sample, on the spec's plant (REMUS 100 with
``plant = "remus100"``: the design and its judgement both on the vehicle), and each statistic
gets its interval.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import re
import time
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..sim import engine, kernels
from ..sim.config import SimConfig, precision
from ..systems import ilos, theorem, yang_li
from ..systems.actuated import Actuated, OnDesignModel, top_speed
from ..systems.base import Controller, System
from ..systems.errorsystem import ErrorKernel
from ..systems.generic import FOSSEN
from ..systems.params import Gains, Vehicle
from ..systems.schema import InvalidInput
from . import confidence, stability
from .scenarios import vehicle_of
from .search import Box, adam, sweep_points
from .spec import Spec, SpecCases, parse

#: Metrics an objective may be a statistic of; ``settling`` is optimised as the time spent above
#: the tolerance and judged on the fresh sample as the engine's ``settling_time``.
METRICS = ("tail_pos_err", "final_pos_err", "iae_pos", "settling")
JUDGED_AS = {"settling": "settling_time"}
STATS = "mean, max, or qNN (a quantile, 0 < NN < 100, e.g. q95)"
CONFIDENCE = 0.95
#: The default box of a gain with default ``d > 0``: ``[d / SPAN, d * SPAN]``.
SPAN = 10.0
#: Largest change of the tuned gains' metric at half the step in float64 that is not reported.
ACCURACY_RTOL, ACCURACY_ATOL = 1e-2, 1e-3
#: Draw ids of the fresh sample start here (the training sample's are 0 .. batch - 1), and of
#: the validation sample.
FRESH_IDS, VALID_IDS = 1 << 30, 1 << 29
#: With validation, the restarts' iterates are scored on the validation sample every this many
#: gradient steps, and the best there is the result (early stopping).
VALIDATE_EVERY = 5
#: The operating conditions without a spec: the paper's reference, currents up to 0.5 m/s from any
#: direction, initial poses uniform in the initial-state box of the studies.
DEFAULT_CONDITIONS = """\
name = "paper-conditions"
description = "currents up to 0.5 m/s from any direction, initial poses uniform in the box"

[sim]
t_final = 36.0
dt = 0.02
tail = 16.0
settle_tol = 0.5

[random]
samples = 1
V_C = { uniform = [0.0, 0.5] }
beta_C = { uniform = [0.0, 6.283185307179586] }
x0 = { uniform = [-4.0, 10.0] }
y0 = { uniform = [-2.0, 12.0] }
psi0 = { uniform = [-3.141592653589793, 3.141592653589793] }
"""


def default_spec() -> Spec:
    """:data:`DEFAULT_CONDITIONS` as a spec."""
    return parse(tomllib.loads(DEFAULT_CONDITIONS), text=DEFAULT_CONDITIONS)


def with_controller(spec: Spec, name: str) -> Spec:
    """The spec with another controller (a shipped name, or an import path looked up next to the
    spec, then in the working directory, then on ``sys.path``)."""
    if ":" in name:
        own = spec.system.base_dir
        base_dir = (*((own,) if isinstance(own, str) else tuple(own or ())), str(Path.cwd()))
    else:
        base_dir = spec.system.base_dir
    choice = dataclasses.replace(spec.system, controllers=(name,), base_dir=base_dir)
    choice.systems()  # refused here if it does not resolve
    return dataclasses.replace(spec, system=choice)


@dataclass(frozen=True)
class Objective:
    """``stat(metric)`` over the conditions, plus penalties relative to the default gains'
    objective ``J0``: ``force_weight J0 mean(relu(peak_F_u / force_limit - 1)^2)`` and
    ``energy_weight J0 mean(energy) / mean(energy at the default gains)``."""

    metric: str = "tail_pos_err"
    stat: str = "q95"
    force_limit: float = math.inf
    force_weight: float = 10.0
    energy_weight: float = 0.0

    @property
    def q(self) -> float | None:
        return float(self.stat[1:]) / 100 if self.stat.startswith("q") else None

    @property
    def name(self) -> str:
        return f"{self.stat}:{self.metric}"

    @property
    def penalised(self) -> bool:
        return math.isfinite(self.force_limit) or self.energy_weight > 0


def parse_objective(text: str, **penalties) -> Objective:
    """``"STAT:METRIC"`` (e.g. ``q95:tail_pos_err``) -> :class:`Objective`."""
    parts = text.split(":") if isinstance(text, str) else []
    if len(parts) != 2:
        raise InvalidInput(
            f"--objective must be STAT:METRIC with STAT {STATS} and METRIC one of "
            f"{', '.join(METRICS)}; got {text!r}"
        )
    stat, metric = parts
    m = re.fullmatch(r"q(\d+(\.\d+)?)", stat)
    if stat not in ("mean", "max") and not (m and 0 < float(m.group(1)) < 100):
        raise InvalidInput(f"--objective statistic must be {STATS}; got {stat!r}")
    if metric not in METRICS:
        raise InvalidInput(f"--objective metric must be one of {', '.join(METRICS)}; got {metric!r}")
    obj = Objective(metric, stat, **penalties)
    if not (obj.force_limit > 0):
        raise InvalidInput(f"--force-limit must be > 0 N, got {obj.force_limit}")
    for name in ("force_weight", "energy_weight"):
        v = getattr(obj, name)
        if not (math.isfinite(v) and v >= 0):
            raise InvalidInput(f"--{name.replace('_', '-')} must be a finite number >= 0, got {v}")
    return obj


def statistic(values, stat: str, xp=jnp):
    """The objective's statistic of a batch of values (last axis)."""
    if stat == "mean":
        return xp.mean(values, axis=-1)
    if stat == "max":
        return xp.max(values, axis=-1)
    return xp.quantile(values, float(stat[1:]) / 100, axis=-1)


def _t_interval(v: np.ndarray, level: float) -> tuple[float, float]:
    """Student-t interval of a mean (a sample without spread: the point itself)."""
    if len(v) < 2:
        return -math.inf, math.inf
    stats = confidence.scipy_stats()
    sem = float(stats.sem(v))
    if sem == 0:
        return float(v.mean()), float(v.mean())
    lo, hi = stats.t.interval(level, len(v) - 1, loc=float(v.mean()), scale=sem)
    return float(lo), float(hi)


def judged(values: np.ndarray, stat: str, level: float = CONFIDENCE) -> dict:
    """A statistic of a fresh sample with what it licenses about the distribution it came from:
    a mean's Student-t interval (the central limit theorem), a quantile's distribution-free
    order-statistic interval, a maximum as a lower bound of the true one (no upper bound)."""
    v = np.asarray(values, float)
    n = len(v)
    with np.errstate(invalid="ignore"):
        value = float(statistic(v, stat, np))
    if math.isnan(value) and np.isposinf(v).any() and not np.isnan(v).any():
        value = math.inf  # a quantile interpolated between infinite values (inf - inf) is inf
    out = {"value": value, "n": n}
    if stat == "max":
        return {
            **out,
            "ci_low": value,
            "ci_high": math.inf,
            "interval": "the sample maximum: a lower bound of the true maximum, no upper bound",
        }
    if stat == "mean":
        if not np.all(np.isfinite(v)):
            return {
                **out,
                "ci_low": math.nan,
                "ci_high": math.nan,
                "interval": "none: some values are infinite",
            }
        lo, hi = _t_interval(v, level)
        return {
            **out,
            "ci_low": lo,
            "ci_high": hi,
            "interval": f"{level:.0%} Student t (central limit theorem)",
        }
    lo, hi = confidence.quantile_interval(v, float(stat[1:]) / 100, level)
    return {
        **out,
        "ci_low": float(lo),
        "ci_high": float(hi),
        "interval": f"{level:.0%} distribution-free (order statistics, binomial)",
    }


def paired(a: np.ndarray, b: np.ndarray, stat: str, level: float = CONFIDENCE, seed: int = 0) -> dict | None:
    """The difference ``stat(a) - stat(b)`` of two designs on the same cases, with an interval
    that removes the spread the cases share: for a mean, the paired Student t interval of the mean
    difference; for a quantile, the paired bootstrap (BCa, ``scipy.stats.bootstrap``, resampling
    cases). None for a maximum (no interval) and where a quantile is infinite. Cases where either
    is infinite count as they are for a quantile and are left out for a mean."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if stat == "max":
        return None
    if stat == "mean":
        both = np.isfinite(a) & np.isfinite(b)
        d = a[both] - b[both]
        lo, hi = _t_interval(d, level)
        return {
            "difference": float(d.mean()) if len(d) else math.nan,
            "ci_low": lo,
            "ci_high": hi,
            "n": int(both.sum()),
            "interval": f"{level:.0%} paired Student t",
        }
    q = float(stat[1:]) / 100

    def diff(x, y, axis=-1):
        return np.quantile(x, q, axis=axis) - np.quantile(y, q, axis=axis)

    with np.errstate(invalid="ignore"):
        value = float(diff(a, b))
        if not math.isfinite(value):  # an infinite quantile (cases that never settle): no difference
            return None
        res = confidence.scipy_stats().bootstrap(
            (a, b),
            diff,
            paired=True,
            vectorized=True,
            confidence_level=level,
            n_resamples=2000,
            batch=200,
            method="BCa",
            random_state=np.random.default_rng(seed),
        )
    ci = res.confidence_interval
    return {
        "difference": value,
        "ci_low": float(ci.low),
        "ci_high": float(ci.high),
        "n": len(a),
        "interval": f"{level:.0%} paired bootstrap (BCa, 2,000 resamples of the cases)",
    }


# --- the gains searched ---------------------------------------------------------------------------


def controller_of(system: System) -> Controller:
    """The controller whose gains a System's cases take (the paper's law on the fast kernel)."""
    if isinstance(system, ErrorKernel):
        return yang_li.CONTROLLER
    c = getattr(system, "controller", None)
    if not isinstance(c, Controller):
        raise InvalidInput(f"{system.name} has no controller gains to tune")
    return c


#: A tuned gain this close to a face of its box (in the unit free parameter) is reported there:
#: the optimum may lie beyond it.
FACE = 1e-3
#: How far inside the unit box the free parameters stay (the ends of an open interval, such as
#: k1's under (12), are never reached).
EPS = 1e-6


@dataclass(frozen=True)
class Space:
    """The searched gains: ``names`` with boxes ``[lo, hi]``, each the image of a free parameter
    ``u`` in the unit interval (``lo (hi/lo)^u`` where ``lo > 0``, else ``lo + (hi - lo) u``),
    kept in ``[EPS, 1 - EPS]`` by projection; and ``tied``: ``k2 = tied k1`` (Theorem 1's (10))
    when k2 is derived rather than searched."""

    names: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    tied: float | None = None  # the ratio m11/m22 with which k2 follows k1
    #: per gain, what sets its (low, high) end: "box", "(12)" where Theorem 1's condition does, or
    #: "top speed" where a plant's top speed does (ILOS's U_a on REMUS 100: u_d + U_a at it)
    ends: tuple[tuple[str, str], ...] = ()

    def end(self, name: str, face: str) -> str:
        """What sets ``name``'s ``"low"`` or ``"high"`` end."""
        ends = dict(zip(self.names, self.ends, strict=False))
        return ends.get(name, ("box", "box"))[face == "high"]

    @property
    def log(self) -> tuple[bool, ...]:
        return tuple(a > 0 for a in self.lo)

    @property
    def box(self) -> Box:
        """The gains' :class:`~auvjax.studies.search.Box`: free parameters in ``[EPS, 1 - EPS]``."""
        scale = tuple("log" if lg else "linear" for lg in self.log)
        return Box(self.names, self.lo, self.hi, scale, free="unit", margin=EPS)

    def decode(self, u) -> dict:
        """Free parameters (last axis) -> the gains."""
        out = self.box.decode(u)
        if self.tied is not None:
            out["k2"] = self.tied * out["k1"]
        return out

    def encode(self, gains: dict) -> np.ndarray:
        """The free parameters of gains, projected into ``[EPS, 1 - EPS]``."""
        return self.box.encode({n: float(gains[n]) for n in self.names})

    def cell_centres(self, per_axis: int) -> np.ndarray:
        """Free parameters of the centres of ``per_axis`` equal (log-)cells per axis, every
        combination: strictly inside the box (so on the certified set when it is one)."""
        return self.box.cell_centres(per_axis)

    def describe(self) -> dict:
        out = {n: [lo, hi] for n, lo, hi in zip(self.names, self.lo, self.hi, strict=True)}
        scale = {n: "log" if lg else "linear" for n, lg in zip(self.names, self.log, strict=True)}
        k2 = "k1 m11/m22 (Theorem 1's (10))" if self.tied is not None else "searched"
        return {"boxes": out, "scale": scale, "k2": k2}


def default_gains(system: System, base: dict) -> dict[str, float]:
    """The gains a case of ``system`` runs with unless told: ``base``'s, else the controller's
    defaults (derived ones, such as k2 tied to k1, resolved)."""
    c = controller_of(system)
    given = {n: base[n] for n in c.gain_names if n in base}
    g = c.gain_values(given, vehicle_of(base), np)
    return {n: float(g[n]) for n in c.gain_names}


def k1_interval(r_d: tuple[float, float], base: dict) -> tuple[float, float]:
    """The open interval of ``k1`` where Theorem 1's (12) holds (``C(k1, r_d) > 0``) at every
    ``r_d`` in the closed range: ``C`` is linear in ``r_d`` for each ``k1``, so the two ends decide,
    and for ``0 < r_d < m11/m22`` it is a cubic in ``k1`` positive between its two positive roots."""
    v = vehicle_of(base)
    lo, hi = 0.0, math.inf
    for r in sorted(set(r_d)):
        if not 0 < r < v.m11 / v.m22:
            raise InvalidInput(
                f"--theorem needs 0 < r_d < m11/m22 = {v.m11 / v.m22:.4g} for every case; r_d takes {r:g}"
            )
        a = v.m11 - v.m22 * r
        roots = np.roots([-2 * r * v.m22**2 * v.d22, 0.0, 4 * v.m22 * v.d22 * a, -(v.m11**2) * a])
        pos = np.sort(roots[(np.abs(roots.imag) < 1e-9) & (roots.real > 0)].real)
        if len(pos) < 2:
            raise InvalidInput(f"--theorem: no k1 satisfies Theorem 1's (12) at r_d = {r:g}")
        lo, hi = max(lo, pos[0]), min(hi, pos[1])
    if not lo < hi:
        raise InvalidInput(f"--theorem: no k1 satisfies (12) at every r_d in [{min(r_d):g}, {max(r_d):g}]")
    return float(lo), float(hi)


#: Gains that are a speed added to the reference's (ILOS's approach speed ``U_a``: its surge
#: command stays within ``U_d +- U_a``), boxed by the reference's speed, not by their default.
SPEED_GAINS = {ilos.NAME: "U_a"}
#: Their default box: ``[SPEED_BOX[0] u_d, SPEED_BOX[1] u_d]`` (the ends of ``u_d``'s range).
SPEED_BOX = (0.1, 2.0)


def speed_box(system: System, u_d: tuple[float, float], name: str = "U_a") -> tuple[float, float]:
    """The default box of a speed gain (:data:`SPEED_GAINS`) for reference speeds ``u_d`` in
    ``[lo, hi]``: up to ``2 hi``, and on a plant with its own actuators (REMUS 100) at most the
    speed its propeller has left above the reference, ``top_speed - hi``; from ``0.1 lo`` (or a
    tenth of the top end, where that is lower).

    Why not ``[d / SPAN, d SPAN]`` around the default as other gains: ILOS's default ``U_a = 3 m/s``
    is for the paper's 5 m/s reference, and ten times it, 30 m/s, asks the vehicle to surge at six
    times its reference's speed, loose even on the design model, and absurd on REMUS 100, whose
    propeller holds about 2.55 m/s (:func:`~auvjax.systems.actuated.top_speed`): there a surge
    command ``u_d + U_a`` above the top speed saturates the propeller, so that the search would
    tune a gain the vehicle cannot follow. Twice the reference's speed (the command from ``-u_d``
    to ``3 u_d``) spans any practitioner's catch-up speed on the design model; a tenth of it keeps
    the approach meaningful (below it the vehicle creeps back to the reference)."""
    lo_u, hi_u = u_d
    if not (0 < lo_u <= hi_u < math.inf):
        raise InvalidInput(
            f"the default box of a speed gain is a multiple of the reference's speed, and u_d takes "
            f"{lo_u:g} m/s: give {name}'s range with --box {name}=LO:HI"
        )
    hi = SPEED_BOX[1] * hi_u
    if isinstance(system, Actuated):
        plant = system.plant
        left = _top_speed(plant.params) - hi_u
        if not left > 0:
            top = _top_speed(plant.params)
            raise InvalidInput(
                f"u_d = {hi_u:g} m/s is at or beyond {plant.name}'s top speed ({top:.3g} m/s in still "
                f"water): no speed is left for {name} to approach the reference with; choose a smaller u_d"
            )
        hi = min(hi, left)
    return min(SPEED_BOX[0] * lo_u, hi / SPAN), hi


@functools.lru_cache(maxsize=8)
def _top_speed(params) -> float:
    return top_speed(params)


def space_for(
    system: System,
    base: dict,
    r_d: tuple[float, float],
    theorem_: bool,
    boxes: dict,
    u_d: tuple[float, float] | None = None,
) -> Space:
    """The searched gains of ``system``: every gain of its controller in ``boxes`` (default
    ``[d / SPAN, d SPAN]`` around its default ``d``; a speed gain, ILOS's ``U_a``, in
    :func:`speed_box` of the reference speeds ``u_d``, default ``base``'s or the System's); with
    ``theorem_``, the paper's law on the set where Theorem 1 holds. A ``--box`` of a speed gain
    beyond what a plant with its own actuators can do is refused."""
    c = controller_of(system)
    defaults = default_gains(system, base)
    speed = SPEED_GAINS.get(c.name)
    if u_d is None and speed is not None:
        u = float(base.get("u_d", system.schema.default("u_d")))
        u_d = (u, u)
    unknown = sorted(set(boxes) - set(c.gain_names))
    if unknown:
        raise InvalidInput(
            f"--box {unknown[0]}: {c.name} has no gain of that name; its gains: {', '.join(c.gain_names)}"
        )
    names = list(c.gain_names)
    tied = None
    if theorem_:
        if c is not yang_li.CONTROLLER:
            raise InvalidInput(
                f"--theorem: Theorem 1 is about the paper's law; {c.name} has no such conditions"
            )
        if "k2" in boxes:
            raise InvalidInput("--theorem ties k2 to k1 m11/m22 (10): give no --box for k2")
        v = vehicle_of(base)
        tied = v.m11 / v.m22
        names.remove("k2")
    lo, hi, ends = [], [], []
    for n in names:
        end = ("box", "box")
        if n in boxes:
            a, b = boxes[n]
            if n == speed and isinstance(system, Actuated):
                top = speed_box(system, u_d, n)[1]
                if b > top:
                    raise InvalidInput(
                        f"--box {n}={a:g}:{b:g}: {system.plant.name} tops out at "
                        f"{_top_speed(system.plant.params):.3g} m/s, so with u_d = {u_d[1]:g} m/s its "
                        f"approach speed {n} can be at most {top:.3g} m/s"
                    )
                end = ("box", "top speed" if b >= top * (1 - 1e-12) else "box")
        elif n == speed:
            a, b = speed_box(system, u_d, n)
            end = ("box", "top speed" if b < SPEED_BOX[1] * u_d[1] else "box")
        elif defaults[n] > 0:
            a, b = defaults[n] / SPAN, defaults[n] * SPAN
        else:
            raise InvalidInput(f"gain {n} defaults to {defaults[n]:g}: give its range with --box {n}=LO:HI")
        if not (math.isfinite(a) and math.isfinite(b) and a < b):
            raise InvalidInput(f"--box {n}={a:g}:{b:g} must be two finite numbers LO < HI")
        if n == "k1" and theorem_:
            f_lo, f_hi = k1_interval(r_d, base)
            end = ("(12)" if f_lo > a else "box", "(12)" if f_hi < b else "box")
            a, b = max(a, f_lo), min(b, f_hi)
            if not a < b:
                raise InvalidInput(
                    f"--theorem: k1's box misses the interval ({f_lo:.4g}, {f_hi:.4g}) where (12) holds"
                )
        lo.append(float(a))
        hi.append(float(b))
        ends.append(end)
    return Space(tuple(names), tuple(lo), tuple(hi), tied, tuple(ends))


def conditions_of(gains: dict, r_d: tuple[float, float], base: dict) -> dict | None:
    """Theorem 1's verdict on the paper's law's gains at the ends of the ``r_d`` range (the worse
    margin of each condition), None for another controller."""
    if not all(k in gains for k in ("k1", "k2", "k3", "k4")):
        return None
    g = Gains(*(gains[k] for k in ("k1", "k2", "k3", "k4")))
    verdicts = [theorem.verdict(g, r, vehicle_of(base)) for r in sorted(set(r_d))]
    worst = min(verdicts, key=lambda v: (v["holds"], min(v["margins"].values())))
    return {
        "holds": all(v["holds"] for v in verdicts),
        "failed": sorted({f for v in verdicts for f in v["failed"]}),
        "margins": {k: min(v["margins"][k] for v in verdicts) for k in worst["margins"]},
        "r_d": sorted(set(r_d)),
    }


# --- the differentiable objective -----------------------------------------------------------------


def loss_metrics(system: System, columns: dict, sim: SimConfig, draw_ids) -> dict:
    """The metrics an objective can take, as differentiable functions of the inputs
    (:func:`auvjax.sim.integrate.smooth_metrics_run` at the spec's step)."""
    return kernels.metrics_of(system, columns, sim, draw_ids=draw_ids, smooth=True)


@dataclass(frozen=True)
class TuneConfig:
    objective: Objective = Objective()
    theorem: bool = False
    budget: int = 100_000
    restarts: int = 4
    batch: int = 64
    seed: int = 0
    lr: float = 0.02
    evaluate: int = 10_000
    boxes: tuple = ()  # (gain, (lo, hi)) pairs
    validation: bool = True  # choose the result on a validation sample, not the training one

    def validate(self) -> None:
        for name, least in (("restarts", 1), ("batch", 2), ("evaluate", 2)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < least:
                raise InvalidInput(f"--{name} must be an integer >= {least}, got {v!r}")
        k = VALIDATE_EVERY if self.validation else 1
        need = (3 * k + self.validation) * self.restarts * self.batch + self.batch
        if self.budget < need:
            what = (
                f"({3 * k} + 1) x restarts x batch + batch = {need} simulations ({k} gradient steps of "
                "every restart, their validation and the default gains' score)"
                if self.validation
                else f"3 x restarts x batch + batch = {need} simulations (one gradient step of every "
                "restart and the default gains' score)"
            )
            raise InvalidInput(f"--budget must be at least {what}, got {self.budget}")
        if not (math.isfinite(self.lr) and self.lr > 0):
            raise InvalidInput(f"--lr must be a finite number > 0, got {self.lr}")


def check_spec(spec: Spec, system: System) -> None:
    """Tuning draws the conditions from ``[random]`` at ``[base]``; the gains are not conditions."""
    varying = [a.name for a in spec.grid if len(a.values) > 1]
    if varying:
        raise InvalidInput(
            f"tune draws its operating conditions from [random] at [base]; the [grid] varies "
            f"{', '.join(varying)}: give it a distribution in [random] or fix it in [base]"
        )
    gains = set(controller_of(system).gain_names)
    drawn = sorted(gains & {a.name for a in spec.random})
    if drawn:
        raise InvalidInput(f"[random].{drawn[0]} is a gain, which tune chooses: remove it from [random]")
    if not spec.random:
        raise InvalidInput("tune needs [random] operating conditions (uniform or normal); the spec has none")


def draw(spec: Spec, n: int, stream: int, seed: int) -> dict[str, np.ndarray]:
    """``n`` i.i.d. operating conditions from the spec's ``[random]`` distributions (stream 0:
    training, 1: the fresh evaluation sample; independent generators of numpy's SeedSequence)."""
    rng = np.random.default_rng([seed, stream])
    return {
        a.name: rng.uniform(a.a, a.b, n) if a.dist == "uniform" else rng.normal(a.a, a.b, n)
        for a in spec.random
    }


def _r_d_range(spec: Spec, system: System | None = None) -> tuple[float, float]:
    """The reference's turn rates of the conditions: ``[random]``'s, else ``[base]``'s, the
    grid's or the System's default (REMUS 100's own 0.05 rad/s; the paper's 0.4)."""
    for a in spec.random:
        if a.name == "r_d":
            return (a.a, a.b) if a.dist == "uniform" else (-math.inf, math.inf)
    grid = {a.name: a.values[0] for a in spec.grid}
    own = system.schema.default("r_d") if system is not None and "r_d" in system.schema.names else 0.4
    r = float(spec.base.get("r_d", grid.get("r_d", own)))
    return (r, r)


def nominal(spec: Spec, system: System) -> dict:
    """The inputs the gains' defaults, boxes and Theorem 1's verdict are computed at: ``[base]``
    and the grid's point, with the design model the System derives where the spec gives none
    (on REMUS 100 its own reduction at its reference, not the paper's vehicle)."""
    base = {**spec.base, **{a.name: a.values[0] for a in spec.grid if not a.choice}}
    derived = system.derived(base)
    return {**base, **{n: float(np.asarray(derived[n])) for n in Vehicle._fields if n in derived}}


def _u_d_range(spec: Spec, system: System) -> tuple[float, float] | None:
    """The reference speeds of the conditions: a uniform ``[random]`` u_d's ends, a normal's mean
    +- 3 standard deviations (floored at a tenth of the mean), else ``[base]``'s, the grid's or the
    System's default (a plant with its own actuators sets its own: REMUS 100's 1.5 m/s); None for
    a System without a reference speed."""
    if "u_d" not in system.schema.names:
        return None
    for a in spec.random:
        if a.name == "u_d":
            if a.dist == "uniform":
                return (a.a, a.b)
            return (max(a.a - 3 * a.b, 0.1 * a.a), a.a + 3 * a.b)
    grid = {a.name: a.values[0] for a in spec.grid}
    u = float(spec.base.get("u_d", grid.get("u_d", system.schema.default("u_d"))))
    return (u, u)


def space_of(spec: Spec, system: System, cfg: TuneConfig) -> Space:
    """The space a spec's tuning problem searches (:func:`space_for` at its ``[base]`` and grid
    point, its ``r_d`` and ``u_d`` ranges); no simulation, so a command refuses a box before it
    makes its output folder."""
    base = nominal(spec, system)
    r_d = _r_d_range(spec, system)
    return space_for(system, base, r_d, cfg.theorem, dict(cfg.boxes), _u_d_range(spec, system))


class Problem:
    """A spec's tuning problem: the System, the searched space, the training sample and the
    objective as jitted functions of the free parameters."""

    def __init__(self, spec: Spec, system: System, cfg: TuneConfig):
        check_spec(spec, system)
        self.spec, self.cfg = spec, cfg
        gains = set(controller_of(system).gain_names)
        self.base = dict(spec.base)
        self.fixed = {k: v for k, v in self.base.items() if k not in gains}
        grid = {a.name: a.values[0] for a in spec.grid if not a.choice}
        self.fixed.update({k: v for k, v in grid.items() if k not in gains})
        self.r_d = _r_d_range(spec, system)
        self.nominal = nominal(spec, system)
        drawn_vehicle = [a.name for a in spec.random if a.name in Vehicle._fields]
        if isinstance(system, Actuated | OnDesignModel):  # (its design model is reduced at u_d, r_d)
            drawn_vehicle += [a.name for a in spec.random if a.name in ("u_d", "r_d")]
        if cfg.theorem and drawn_vehicle:
            raise InvalidInput(
                f"--theorem ties k2 to the vehicle's m11/m22 and checks (12) for one vehicle; [random] "
                f"draws {', '.join(drawn_vehicle)}: fix the vehicle in [base] (for model error, draw "
                "the *_factor inputs; a plant's design model is reduced at its u_d and r_d)"
            )
        self.defaults = default_gains(system, self.nominal)
        self.space = space_of(spec, system, cfg)
        summary = {**SpecCases(spec).summary(None), **self.fixed}
        system.schema.validate({**summary, **self.defaults})
        self.system = system.specialise({**summary, **self.defaults})
        self.sim = spec.sim.replace(dtype="float64")
        self.train = draw(spec, cfg.batch, 0, cfg.seed)
        self.valid = draw(spec, cfg.batch, 3, cfg.seed)

    def metrics(self, theta, sample: str = "train"):
        """The loss metrics of the training (or validation) sample at free parameters ``theta``."""
        gains = self.space.decode(theta)
        cases = self.train if sample == "train" else self.valid
        ids = np.arange(self.cfg.batch, dtype=np.uint32) + (0 if sample == "train" else VALID_IDS)
        cols = {**self.fixed, **{k: jnp.asarray(v) for k, v in cases.items()}, **gains}
        return loss_metrics(self.system, cols, self.sim, ids)

    def value(self, m: dict, ref: dict):
        """Objective and its bare statistic from the loss metrics (``ref``: the default gains'
        objective ``J0`` and mean energy, for the penalties)."""
        obj = self.cfg.objective
        bare = statistic(m[obj.metric], obj.stat)
        total = bare
        if math.isfinite(obj.force_limit):
            over = jax.nn.relu(m["peak_F_u"] / obj.force_limit - 1)
            total = total + obj.force_weight * ref["J0"] * jnp.mean(over**2)
        if obj.energy_weight > 0:
            total = total + obj.energy_weight * ref["J0"] * jnp.mean(m["energy"]) / ref["energy"]
        return total, bare


def _finite(a):
    return jnp.where(jnp.isfinite(a), a, jnp.inf)


def tune(spec: Spec, system: System, cfg: TuneConfig, progress: bool = False) -> dict:
    """Gradient descent from ``cfg.restarts`` starts (the first at the default gains) and a grid
    search, each within ``cfg.budget`` simulations on the same training sample, then the default,
    grid and tuned gains judged on a fresh sample by the engine. Returns what ``tune.json`` holds."""
    from tqdm import tqdm

    from .step import choose_step

    cfg.validate()
    t0 = time.perf_counter()
    spec, chosen = choose_step(spec)  # [sim] accuracy: the step a pilot of the default gains meets it at
    with precision("float64"):
        p = Problem(spec, system, cfg)
        total = (
            _n_iterations(cfg) * 3 * cfg.restarts * cfg.batch
            + len(p.space.cell_centres(_per_axis(p))) * cfg.batch
        )
        with tqdm(total=total, unit="sim", unit_scale=True, disable=None if progress else True) as bar:
            search = _search(p, bar.update)
    result = {
        "objective": {**asdict(cfg.objective), "name": cfg.objective.name},
        "controller": p.system.name,
        "plant": plant_name(p.system),  # what the design and its judgement speak for
        "theorem": cfg.theorem,
        "space": p.space.describe(),
        "settings": {
            **{k: v for k, v in asdict(cfg).items() if k not in ("objective", "boxes")},
            "sim": spec.sim.to_dict(),
            "step_chosen": chosen,
            "spec": spec.name,
            "spec_text": spec.text,
            "fixed": p.fixed,
            "conditions": [asdict(a) for a in spec.random],
        },
        **search,
    }
    designs = {
        "default": p.defaults,
        "grid search": search["grid"]["gains"],
        "tuned": search["tuned"]["gains"],
    }
    result["theorem1"] = {k: conditions_of(g, p.r_d, p.nominal) for k, g in designs.items()}
    result["evaluation"] = evaluate(p, designs)
    result["stability"] = result["evaluation"]["tuned"][
        "stability"
    ]  # (the tuned design's, on the fresh cases)
    result["accuracy"] = accuracy_check(p, search["tuned"]["gains"])
    result["wall_s"] = time.perf_counter() - t0
    return result


def plant_name(system: System) -> str:
    """The plant a System's cases run on (the paper's 3-DOF model unless it names another)."""
    if isinstance(system, OnDesignModel):
        return f"{FOSSEN.name} ({system.plant.name}'s design model)"
    plant = getattr(system, "plant", None)
    return plant.name if plant is not None else FOSSEN.name


def _n_iterations(cfg: TuneConfig) -> int:
    """Gradient steps within the budget, after the default gains' score (one forward pass), with
    a validation of every restart each ``VALIDATE_EVERY`` steps (a forward pass each)."""
    if not cfg.validation:
        return (cfg.budget - cfg.batch) // (3 * cfg.restarts * cfg.batch)
    cycle = (3 * VALIDATE_EVERY + 1) * cfg.restarts * cfg.batch
    return VALIDATE_EVERY * ((cfg.budget - cfg.batch) // cycle)


def _per_axis(p: Problem) -> int:
    """Grid points per axis: the most whose every combination fits the budget of forward passes
    (less the validation of its best ``restarts`` points)."""
    cfg = p.cfg
    points = max(1, (cfg.budget - cfg.validation * cfg.restarts * cfg.batch) // cfg.batch)
    return max(1, int(math.floor(points ** (1 / len(p.space.names)) + 1e-9)))


def _search(p: Problem, progress) -> dict:
    cfg = p.cfg
    d = len(p.space.names)
    metrics = jax.jit(jax.vmap(p.metrics))
    ones = {"J0": 0.0, "energy": 1.0}
    m0 = metrics(jnp.asarray(p.space.encode(p.defaults))[None])
    m0 = {k: v[0] for k, v in m0.items()}
    _, J0 = p.value(m0, ones)  # the bare statistic: the penalties' scale
    ref = {"J0": float(J0), "energy": float(jnp.mean(m0["energy"]))}
    if not (math.isfinite(ref["J0"]) and ref["J0"] > 0) and cfg.objective.penalised:
        raise InvalidInput(
            f"the default gains' objective is {ref['J0']:g}: penalties relative to it are undefined"
        )
    J_default = float(p.value(m0, ref)[0])
    step_cost, check_cost = 3 * cfg.restarts * cfg.batch, cfg.restarts * cfg.batch

    def loss(theta):
        total, bare = p.value(p.metrics(theta), ref)
        return total, bare

    train = jax.jit(jax.vmap(jax.value_and_grad(loss, has_aux=True)))
    checked = jax.jit(jax.vmap(lambda t: p.value(p.metrics(t, "valid"), ref)[0]))
    rng = np.random.default_rng([cfg.seed, 2])
    starts = rng.uniform(0.1, 0.9, (cfg.restarts, d))  # away from the box's faces
    starts[0] = p.space.encode(p.defaults)
    chosen = {"validation": np.inf, "training": np.inf, "theta": np.asarray(starts[0]).copy()}
    validation_history, checks = [], []

    def validate(i, theta, vals):  # early stopping on fresh-like cases, every VALIDATE_EVERY steps
        if cfg.validation and (i + 1) % VALIDATE_EVERY == 0:
            v = np.asarray(_finite(checked(theta)))
            r = int(np.argmin(v))
            if v[r] < chosen["validation"]:
                chosen.update(validation=float(v[r]), training=float(vals[r]), theta=np.asarray(theta[r]))
            checks.append(i)
            spent = cfg.batch + (i + 1) * step_cost + len(checks) * check_cost
            validation_history.append((spent, chosen["validation"]))
            progress(check_cost)
        progress(step_cost)

    def value_and_grad(theta):
        (vals, _), grads = train(theta)
        return vals, grads

    n_iter = _n_iterations(cfg)
    found = adam(
        value_and_grad,
        starts,
        steps=n_iter,
        lr=cfg.lr,
        project=p.space.box.project,
        on_step=validate,
        restart_failed=True,
    )
    history = [(cfg.batch, J_default)]  # both searches start from the default gains
    history += [
        (cfg.batch + (i + 1) * step_cost + sum(c <= i for c in checks) * check_cost, best)
        for i, best in enumerate(found.trace)
    ]
    spent = history[-1][0]
    i = found.winner
    if not cfg.validation:
        chosen = {"validation": None, "training": float(found.best[i]), "theta": found.best_u[i]}
    u = chosen["theta"]
    tuned = {k: float(v) for k, v in p.space.decode(jnp.asarray(u)).items()}
    faces = {
        n: {"face": f, "set by": p.space.end(n, f)}
        for j, n in enumerate(p.space.names)
        if min(u[j], 1 - u[j]) < FACE
        for f in ["low" if u[j] < FACE else "high"]
    }

    grid = _grid_search(p, ref, checked, J_default, progress)
    return {
        "default": {"gains": p.defaults, "training_objective": J_default},
        "tuned": {
            "gains": tuned,
            "training_objective": chosen["training"],
            "validation_objective": chosen["validation"],
            "chosen_by": "validation sample" if cfg.validation else "training sample",
            "best_training_objective": float(found.best[i]),
            "restart_objectives": [float(b) for b in found.best],
            "on_box_face": faces,
        },
        "grid": grid["result"],
        "history": {
            "gradient": history,
            "validation": validation_history,
            "grid": grid["history"],
            "per_restart": [[float(v) for v in vals] for vals in found.values],
        },
        "simulations": {"gradient": spent, "grid": grid["simulations"]},
    }


def _grid_search(p: Problem, ref: dict, checked, J_default: float, progress) -> dict:
    """The baseline: the same budget of forward passes at the cell centres of the same box (with
    validation, its best ``restarts`` points judged there as the gradient search's are)."""
    cfg = p.cfg
    per_axis = _per_axis(p)
    thetas = p.space.cell_centres(per_axis)
    forward = jax.jit(jax.vmap(lambda t: p.value(p.metrics(t), ref)[0]))
    gvals = sweep_points(forward, thetas, max(1, 4096 // cfg.batch))
    progress(len(thetas) * cfg.batch)
    g_best = np.minimum.accumulate(gvals)
    j = int(np.argmin(gvals))
    g_valid = None
    if cfg.validation:  # the same protocol: its best `restarts` points, chosen on validation
        top = np.argsort(gvals, kind="stable")[: cfg.restarts]
        v = np.asarray(_finite(checked(jnp.asarray(thetas[top]))))
        j, g_valid = int(top[int(np.argmin(v))]), float(v.min())
        progress(cfg.restarts * cfg.batch)
    g_best = np.minimum(g_best, J_default)
    grid_hist = [(cfg.batch, J_default)] + [
        (int((n + 2) * cfg.batch), float(g_best[n])) for n in range(len(gvals))
    ]
    return {
        "result": {
            "gains": {k: float(v) for k, v in p.space.decode(jnp.asarray(thetas[j])).items()},
            "training_objective": float(gvals[j]),
            "validation_objective": g_valid,
            "per_axis": per_axis,
            "points": len(thetas),
        },
        "history": grid_hist,
        "simulations": (len(thetas) + cfg.validation * cfg.restarts) * cfg.batch,
    }


def _engine_metrics(
    p: Problem, gains: dict, fresh: dict, sim: SimConfig, n: int | None = None
) -> pd.DataFrame:
    cases = pd.DataFrame({k: v[:n] for k, v in fresh.items()})
    for k, v in gains.items():
        cases[k] = v
    ids = FRESH_IDS + np.arange(len(cases), dtype=np.int64)
    table, _ = engine.run(cases, p.fixed, sim, p.system, draw_ids=ids)
    return pd.concat([cases.reset_index(drop=True), table.drop(columns="case")], axis=1)


def evaluate(p: Problem, designs: dict[str, dict]) -> dict:
    """Every design on the same fresh sample (``cfg.evaluate`` new draws, the spec's dtype and
    step, the batch engine): the objective's statistic with its interval, and what the designs
    trade off (peak force, energy, settling, success), each with its interval."""
    cfg = p.cfg
    fresh = draw(p.spec, cfg.evaluate, 1, cfg.seed)
    metric = JUDGED_AS.get(cfg.objective.metric, cfg.objective.metric)
    out = {
        "n": cfg.evaluate,
        "metric": metric,
        "stat": cfg.objective.stat,
        "sample": "fresh draws from the spec's [random] distributions, independent of the training sample",
        "plant": plant_name(p.system),  # (the designs are run on it, by the batch engine)
    }
    values = {}
    for name, gains in designs.items():
        t = _engine_metrics(p, gains, fresh, p.spec.sim)
        values[name] = t[metric].to_numpy(float)
        ok = int(t["success"].sum())
        lo, hi = confidence.interval(ok, len(t))
        out[name] = {
            "gains": gains,
            "stability": stability.of_cases(t, p.spec.sim, p.fixed, p.system).to_dict(),
            "objective": judged(t[metric].to_numpy(float), cfg.objective.stat),
            "mean peak_F_u": judged(t["peak_F_u"].to_numpy(float), "mean"),
            "mean energy": judged(t["energy"].to_numpy(float), "mean"),
            "median settling_time": judged(t["settling_time"].to_numpy(float), "q50"),
            "success_rate": {
                "value": ok / len(t),
                "ci_low": lo,
                "ci_high": hi,
                "n": len(t),
                "interval": "95% Clopper-Pearson",
            },
        }
    tuned = out["tuned"]["objective"]
    others = [d for d in designs if d != "tuned"]
    out["paired"] = {o: paired(values["tuned"], values[o], cfg.objective.stat, seed=cfg.seed) for o in others}
    # beating by more than the intervals: the tuned design's whole interval below the other's, or
    # the paired difference's whole interval below zero (the same cases: a sharper comparison)
    # and losing likewise ("worse": an optimiser that overfits its training sample can lose)
    out["tuned beats"] = {
        o: {
            "intervals apart": bool(tuned["ci_high"] < out[o]["objective"]["ci_low"]),
            "paired": bool(out["paired"][o] is not None and out["paired"][o]["ci_high"] < 0),
            "worse": bool(
                tuned["ci_low"] > out[o]["objective"]["ci_high"]
                or (out["paired"][o] is not None and out["paired"][o]["ci_low"] > 0)
            ),
        }
        for o in others
    }
    return out


def accuracy_check(p: Problem, gains: dict, n: int = 256) -> dict:
    """The tuned gains' metric on the first ``n`` fresh cases at the spec's step and dtype against
    float64 at half the step: an optimiser may exploit a discretisation error, this shows it."""
    fresh = draw(p.spec, p.cfg.evaluate, 1, p.cfg.seed)
    metric = JUDGED_AS.get(p.cfg.objective.metric, p.cfg.objective.metric)
    sim = p.spec.sim
    a = _engine_metrics(p, gains, fresh, sim, n)[metric].to_numpy(float)
    half = sim.replace(dt=sim.steps[1] / 2, dtype="float64")
    b = _engine_metrics(p, gains, fresh, half, n)[metric].to_numpy(float)
    both = np.isfinite(a) & np.isfinite(b)
    change = np.abs(a[both] - b[both])
    moved = int((change > ACCURACY_ATOL + ACCURACY_RTOL * np.abs(b[both])).sum())
    flipped = int((np.isfinite(a) != np.isfinite(b)).sum())
    return {
        "cases": int(len(a)),
        "metric": metric,
        "max_change": float(change.max()) if both.any() else math.nan,
        "cases_moved": moved,  # by more than ACCURACY_ATOL + ACCURACY_RTOL x the value
        "finiteness_changed": flipped,
        "ok": moved == 0 and flipped == 0,
        "against": f"float64 at dt = {half.dt:g} s",
    }


def comparison_table(result: dict) -> pd.DataFrame:
    """One row per design: its gains, the objective on the fresh sample with its interval, and
    the trade-offs (the rows of ``comparison.csv`` and ``comparison.png``)."""
    ev = result["evaluation"]
    rows = []
    for name in ("default", "grid search", "tuned"):
        e = ev[name]
        row = {"design": name, **{f"gain {k}": v for k, v in e["gains"].items()}}
        for what in ("objective", "mean peak_F_u", "mean energy", "median settling_time", "success_rate"):
            for k in ("value", "ci_low", "ci_high"):
                row[f"{what} {k}"] = e[what][k]
        c = result["theorem1"].get(name)
        row["theorem 1"] = (
            "n/a" if c is None else ("holds" if c["holds"] else "fails " + ", ".join(c["failed"]))
        )
        rows.append(row)
    return pd.DataFrame(rows)


def write(result: dict, out: Path) -> None:
    """``tune.json``, ``comparison.csv``, ``convergence.png`` and ``comparison.png`` in ``out``."""
    from ..viz import plots

    obj, ev, settings = result["objective"], result["evaluation"], result["settings"]
    table = comparison_table(result)
    table.to_csv(out / "comparison.csv", index=False)
    (out / "tune.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    validation = "gradient descent, the chosen gains on the validation sample"
    penalised = math.isfinite(obj["force_limit"]) or obj["energy_weight"] > 0
    fig, _ = plots.convergence(
        {
            "gradient descent (Adam, best of the restarts)": result["history"]["gradient"],
            validation: result["history"]["validation"],
            f"grid search ({result['grid']['per_axis']} per axis)": result["history"]["grid"],
        },
        obj["metric"],
        f"tuning {result['controller']} for {obj['name']} ({settings['spec']}, training sample of "
        f"{settings['batch']}, seed {settings['seed']})",
        ylabel=f"best objective found ({obj['name']}" + (" + penalties)" if penalised else ")"),
        dashed=(validation,),
    )
    plots.save(fig, out / "convergence.png")
    fig, _ = plots.tune_comparison(
        table,
        f"{ev['stat']} of {ev['metric']}",
        f"{result['controller']} on {ev['n']:,} fresh cases of {settings['spec']}'s conditions "
        "(points: value; error bars: 95% intervals)",
    )
    plots.save(fig, out / "comparison.png")
