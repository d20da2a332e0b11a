"""Worst-case search by gradient: maximise a metric through the differentiable simulation.

The searched inputs are the initial state in the box of :data:`auvjax.studies.scenarios.BOX`, the current's
speed in ``[0, vc_max]`` and its direction. Each is an unconstrained parameter mapped into its box
(``lo + (hi - lo) sigmoid(theta)``; the direction is periodic and used as is). The simulation is the
engine's RK4 with on-the-fly metrics (float64), differentiated in reverse mode through
``lax.scan``; restarts are batched with ``vmap`` and moved by an optax Adam optimiser. The budget
counts simulations: a forward-and-backward pass counts as 3 (reverse mode costs about three
forward passes), a forward pass as 1, so the random-sampling baseline gets 3 forward samples per
gradient evaluation.

With ``--stressors`` the search also moves the plant's parameters within +-20% of the nominal
ones (the controller keeps the nominal ones) and the controller's current estimate.

Metrics: ``tail_pos_err`` (default), ``final_pos_err``, ``peak_F_u``, ``peak_F_r``, ``iae_pos``,
and ``settling_time``, which is piecewise constant in the inputs: its ascent follows the gradient
of ``iae_pos`` and keeps the candidate with the largest true settling time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..sim import engine, kernels
from ..sim.config import Horizon, SimConfig, Timed, precision, timed
from ..systems import registry
from ..systems.base import System
from ..systems.params import Gains, Vehicle
from ..systems.schema import InvalidInput
from . import horizon as horizon_mod
from .scenarios import BOX
from .search import Box, adam, sweep_points

METRICS = ("tail_pos_err", "final_pos_err", "peak_F_u", "peak_F_r", "iae_pos", "settling_time")
BOXED = tuple(BOX)  # x0 y0 psi0 u0 v0 r0
#: Optional stressors the search may move too (``--stressors``): model error within +-20% and
#: the controller's current estimate.
STRESSOR_SEARCH = (*(f"{n}_factor" for n in Vehicle._fields), "V_C_hat", "beta_C_hat")
PERIODIC = ("beta_C", "beta_C_hat")
#: The paper's gains and reference yaw rate, the inputs held fixed by default.
PAPER_FIXED = (*Gains()._asdict().items(), ("r_d", 0.4))


@timed
@dataclass(frozen=True)
class SearchConfig(Timed):
    """The worst-case search: the metric maximised, the largest current [m/s], the budget of
    simulations, the restarts, the seed, Adam's step, the horizon (:func:`horizon_for` adapts it
    to the case), the inputs held fixed and those searched."""

    metric: str = "tail_pos_err"
    vc_max: float = 0.5
    budget: int = 3000
    restarts: int = 32
    seed: int = 0
    lr: float = 0.3
    horizon: Horizon = horizon_mod.SEARCH
    fixed: tuple = PAPER_FIXED  # (input, value) pairs held fixed: gains, r_d, vehicle, u_d, ...
    search: tuple = (*BOXED, "V_C", "beta_C")  # the inputs searched (others at their defaults)
    ranges: tuple = ()  # (input, low, high): boxes instead of BOX's (a spec's uniform [random] ranges)

    def validate(self) -> None:
        if self.metric not in METRICS:
            raise InvalidInput(f"--metric must be one of {', '.join(METRICS)}, got {self.metric!r}")
        if not (math.isfinite(self.vc_max) and self.vc_max >= 0):
            raise InvalidInput(f"--vc-max must be a finite speed >= 0 m/s, got {self.vc_max}")
        if self.budget < 3 * self.restarts:
            raise InvalidInput(
                f"--budget must be at least 3 x restarts = {3 * self.restarts}, got {self.budget}"
            )
        if self.restarts < 1:
            raise InvalidInput(f"--restarts must be >= 1, got {self.restarts}")
        for n, lo, hi in self.ranges:
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise InvalidInput(
                    f"the search box of {n} must be finite with low < high, got [{lo:g}, {hi:g}]"
                )
        self.sim.validate()

    @property
    def sim(self) -> SimConfig:
        return SimConfig(t_final=self.t_final, dt=self.dt, tail=self.tail, dtype="float64", diverge=1e12)

    def boxes(self) -> dict:
        factors = {f"{n}_factor": (0.8, 1.2) for n in Vehicle._fields}
        given = {n: (float(lo), float(hi)) for n, lo, hi in self.ranges}
        return {**BOX, "V_C": (0.0, self.vc_max), "V_C_hat": (0.0, self.vc_max), **factors, **given}


def box(cfg: SearchConfig) -> Box:
    """The searched inputs as a :class:`~auvjax.studies.search.Box` of unconstrained parameters:
    ``lo + (hi - lo) sigmoid(theta)``, a direction used as is."""
    boxes = cfg.boxes()
    ranges = [(0.0, 2 * np.pi) if n in PERIODIC else boxes[n] for n in cfg.search]
    return Box(
        tuple(cfg.search),
        tuple(float(r[0]) for r in ranges),
        tuple(float(r[1]) for r in ranges),
        tuple("periodic" if n in PERIODIC else "linear" for n in cfg.search),
        free="logit",
    )


def decode(theta: jnp.ndarray, cfg: SearchConfig) -> dict:
    """Unconstrained parameters (last axis: ``cfg.search``) -> inputs inside their boxes."""
    return box(cfg).decode(theta)


def encode(values: dict, cfg: SearchConfig) -> jnp.ndarray:
    """The inverse of :func:`decode` (values strictly inside their boxes)."""
    return box(cfg).encode(values)


def simulate_metrics(inputs: dict, cfg: SearchConfig, system: System):
    """The engine's metrics of a batch of inputs, as a differentiable function (float64).

    ``system`` must already be specialised (:func:`specialised`): its features are static."""
    return kernels.metrics_of(system, {**dict(cfg.fixed), **inputs}, cfg.sim)


def specialised(cfg: SearchConfig, system: System | None = None) -> System:
    """The System with the stressors the searched inputs need compiled in."""
    system = system or registry.paper()
    probe = {**dict(cfg.fixed), **{n: 0.5 * sum(cfg.boxes().get(n, (0.0, 1.0))) for n in cfg.search}}
    for name in probe:
        if name not in system.schema:
            raise InvalidInput(f"{system.name} takes no input {name!r}")
    system.schema.validate(dict(cfg.fixed))
    return system.specialise(probe)


def objective(theta: jnp.ndarray, cfg: SearchConfig, system: System | None = None) -> jnp.ndarray:
    """The value ascended: the metric (``iae_pos`` for ``settling_time``) of ``decode(theta)``."""
    m = simulate_metrics(decode(theta, cfg), cfg, system or specialised(cfg))
    name = "iae_pos" if cfg.metric == "settling_time" else cfg.metric
    return getattr(m, name)


def _true_metric(m, cfg: SearchConfig):
    return getattr(m, cfg.metric)


def search(cfg: SearchConfig, system: System | None = None) -> dict:
    """Gradient ascent from ``cfg.restarts`` random starts within ``cfg.budget`` simulations,
    and random sampling with the same budget. Returns both histories and the best case of each.

    ``system``: what is simulated (the paper's fast kernel by default; any System works, its
    right-hand side differentiated through)."""
    cfg.validate()
    system = specialised(cfg, system)
    with precision("float64"):
        return _search(cfg, system)


def _search(cfg: SearchConfig, system: System) -> dict:
    rng = np.random.default_rng(cfg.seed)
    space = box(cfg)
    value_grad = jax.jit(jax.vmap(jax.value_and_grad(lambda t: objective(t, cfg, system))))
    evaluate = jax.jit(lambda t: _true_metric(simulate_metrics(decode(t, cfg), cfg, system), cfg))
    rank = (lambda t, _: evaluate(t)) if cfg.metric == "settling_time" else None
    per_step = 3 * cfg.restarts  # a forward-and-backward pass costs about three forward ones
    n_iter = cfg.budget // per_step
    starts = space.encode(space.as_values(space.sample(rng, cfg.restarts)))
    found = adam(value_grad, starts, steps=n_iter, lr=cfg.lr, maximize=True, rank=rank)
    history = [((i + 1) * per_step, best) for i, best in enumerate(found.trace)]
    best_theta = found.best_u[found.winner] if n_iter else None

    # random sampling with the same budget of forward simulations
    n_random = n_iter * per_step
    points = space.encode(space.as_values(space.sample(rng, n_random)))
    rvals = sweep_points(evaluate, points, 1024, worse=-np.inf)
    rbest = np.maximum.accumulate(rvals)
    r_history = [(int(n), float(rbest[n - 1])) for n in range(per_step, n_random + 1, per_step)]
    ri = int(np.argmax(rvals))
    return {
        "config": {**cfg.to_dict(), "fixed": dict(cfg.fixed), "search": list(cfg.search)},
        "system": system.describe(),
        "gradient": {
            "best": found.trace[-1] if found.trace else -np.inf,
            "inputs": _inputs(best_theta, cfg),
            "history": history,
        },
        "random": {
            "best": float(rvals[ri]),
            "inputs": _inputs(np.asarray(points[ri]), cfg),
            "history": r_history,
        },
        "simulations": n_random,
    }


def _inputs(theta: np.ndarray, cfg: SearchConfig) -> dict:
    values = decode(jnp.asarray(theta), cfg)
    out = {k: float(v) for k, v in values.items()}
    for name in PERIODIC:
        if name in out:
            out[name] = float(np.mod(out[name], 2 * np.pi))
    return {**{k: float(v) for k, v in cfg.fixed}, **out}


def reproducer(result: dict, cfg: SearchConfig, system: System | None = None) -> dict:
    """The worst case found, in the format of ``auvjax check``'s counterexamples, re-run by the
    engine."""
    best = max(("gradient", "random"), key=lambda k: result[k]["best"])
    inputs = result[best]["inputs"]
    table, _ = engine.run(pd.DataFrame([inputs]), {}, cfg.sim, system or registry.paper())
    row = table.iloc[0]
    return {
        "failed": [f"worst {cfg.metric}"],
        "found_by": best,
        "inputs": inputs,
        "sim": cfg.sim.to_dict(),
        "seed": cfg.seed,
        "metrics": {k: float(row[k]) for k in METRICS},
        "status": str(row["status"]),
    }


def diagnose(result: dict, cfg: SearchConfig, system: System | None = None):
    """The stability diagnosis (:mod:`auvjax.studies.stability`) of the loop searched: its two
    best cases (gradient, random) re-run by the engine and judged, and where the gains are held
    fixed, their linearisation. A worst case is a valid one only where the loop converges."""
    from . import stability
    from .scenarios import vehicle_of

    system = system or registry.paper()
    rows = pd.DataFrame([result[k]["inputs"] for k in ("gradient", "random") if result[k]["inputs"]])
    table, _ = engine.run(rows, {}, cfg.sim, system)
    table = pd.concat([rows.reset_index(drop=True), table.drop(columns="case")], axis=1)
    cases = stability.of_cases(table, cfg.sim, {}, system)
    fixed = dict(cfg.fixed)
    if stability.has_linearisation(system) and all(k in fixed for k in (*Gains._fields, "r_d")):
        gains = Gains(*(fixed[k] for k in Gains._fields))
        return stability.combined(stability.of_gains(gains, fixed["r_d"], vehicle_of(fixed)), cases)
    return cases


def trajectory(inputs: dict, cfg: SearchConfig, system: System | None = None, save_every: int = 5):
    """The float64 time series of a found case, stressors included, with the inputs the System
    applied (by default the paper's fast kernel, the 12 states rebuilt from its own)."""
    from .paper import timeseries

    sim = cfg.sim
    every = save_every if sim.steps[0] % save_every == 0 else 1
    traj = kernels.simulate(system or registry.paper(), inputs, sim, save_every=every)
    return timeseries(traj)


def horizon_for(fixed: dict, system: System, dt: float = horizon_mod.SEARCH.dt) -> Horizon:
    """The search's horizon for a case: a tail window covering a period ``2 pi / r_d`` of the
    circle (at least 10 s), and before it at least 24 s and, for a controller with the paper's
    gains, the time its slowest linear mode needs to decay by e^-8."""
    from .scenarios import vehicle_of

    r_d = fixed["r_d"]
    tail = float(max(10, math.ceil(2 * math.pi / r_d)))
    pre = 24.0
    if all(k in fixed for k in Gains._fields):
        gains = Gains(*(fixed[k] for k in Gains._fields))
        settle = float(horizon_mod.needs(gains, r_d, vehicle_of(fixed))[0])
        pre = max(pre, float(math.ceil(settle)) if math.isfinite(settle) else pre)
    return Horizon(tail + pre, dt, tail)


def write(
    result: dict,
    worst: dict,
    cfg: SearchConfig,
    out,
    system: System | None = None,
    base: dict | None = None,
    stability: dict | None = None,
) -> None:
    """``falsify.json`` (with the ``stability`` diagnosis given), ``convergence.png`` (both
    searches' best value against simulations) and ``worst_case.png`` (the worst case's time
    series)."""
    import json

    from ..viz import plots
    from .scenarios import vehicle_line

    system = system or registry.paper()
    base = dict(base or {})
    record = {**result, "vehicle": vehicle_line(base), "worst_case": worst}
    if stability is not None:
        record = {"stability": stability, **record}
    (out / "falsify.json").write_text(json.dumps(record, indent=2, default=float) + "\n")
    fig, _ = plots.convergence(
        {
            "gradient ascent (Adam, vmapped restarts)": result["gradient"]["history"],
            "random sampling": result["random"]["history"],
        },
        cfg.metric,
        f"worst-case search for {cfg.metric} ({system.name}), V_C <= {cfg.vc_max:g} m/s, seed {cfg.seed}",
    )
    plots.save(fig, out / "convergence.png")
    df = trajectory(worst["inputs"], cfg, system)
    names = [n for n in worst["inputs"] if n not in base]
    lines = [", ".join(f"{k}={worst['inputs'][k]:.3g}" for k in part) for part in (names[:8], names[8:])]
    title = f"worst {cfg.metric} found ({worst['found_by']}, {system.name})\n" + "\n".join(lines)
    fig, _ = plots.case_figure(df, title + f"\n{vehicle_line(base)}")
    plots.save(fig, out / "worst_case.png")
