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
from dataclasses import asdict, dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..sim import engine
from ..sim.integrate import metrics_run
from ..systems import registry
from ..systems.base import System
from ..systems.params import Gains, Vehicle
from ..systems.schema import InvalidInput
from .scenarios import BOX

METRICS = ("tail_pos_err", "final_pos_err", "peak_F_u", "peak_F_r", "iae_pos", "settling_time")
BOXED = tuple(BOX)  # x0 y0 psi0 u0 v0 r0
#: Optional stressors the search may move too (``--stressors``): model error within +-20% and
#: the controller's current estimate.
STRESSOR_SEARCH = (*(f"{n}_factor" for n in Vehicle._fields), "V_C_hat", "beta_C_hat")
PERIODIC = ("beta_C", "beta_C_hat")
#: The paper's gains and reference yaw rate, the inputs held fixed by default.
PAPER_FIXED = (*Gains()._asdict().items(), ("r_d", 0.4))


@dataclass(frozen=True)
class SearchConfig:
    metric: str = "tail_pos_err"
    vc_max: float = 0.5
    budget: int = 3000
    restarts: int = 32
    seed: int = 0
    lr: float = 0.3
    t_final: float = 40.0
    dt: float = 0.02
    tail: float = 16.0  # a period 2 pi / r_d of the circle at r_d = 0.4 (the CLI adapts it to r_d)
    fixed: tuple = PAPER_FIXED  # (input, value) pairs held fixed: gains, r_d, vehicle, u_d, ...
    search: tuple = (*BOXED, "V_C", "beta_C")  # the inputs searched (others at their defaults)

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
        self.sim.validate()

    @property
    def sim(self) -> engine.SimConfig:
        return engine.SimConfig(
            t_final=self.t_final, dt=self.dt, tail=self.tail, dtype="float64", diverge=1e12
        )

    def boxes(self) -> dict:
        factors = {f"{n}_factor": (0.8, 1.2) for n in Vehicle._fields}
        return {**BOX, "V_C": (0.0, self.vc_max), "V_C_hat": (0.0, self.vc_max), **factors}


def decode(theta: jnp.ndarray, cfg: SearchConfig) -> dict:
    """Unconstrained parameters (last axis: ``cfg.search``) -> inputs inside their boxes."""
    boxes = cfg.boxes()
    out = {}
    for j, name in enumerate(cfg.search):
        t = theta[..., j]
        if name in PERIODIC:
            out[name] = t
        else:
            lo, hi = boxes[name]
            out[name] = lo + (hi - lo) * jax.nn.sigmoid(t)
    return out


def encode(values: dict, cfg: SearchConfig) -> jnp.ndarray:
    """The inverse of :func:`decode` (values strictly inside their boxes)."""
    boxes = cfg.boxes()
    cols = []
    for name in cfg.search:
        v = jnp.asarray(values[name], jnp.float64)
        if name in PERIODIC:
            cols.append(v)
        else:
            lo, hi = boxes[name]
            u = jnp.clip((v - lo) / (hi - lo), 1e-9, 1 - 1e-9)
            cols.append(jnp.log(u) - jnp.log1p(-u))
    return jnp.stack(cols, axis=-1)


def simulate_metrics(inputs: dict, cfg: SearchConfig, system: System):
    """The engine's metrics of a batch of inputs, as a differentiable function (float64).

    ``system`` must already be specialised (:func:`specialised`): its features are static."""
    n, dt, n_tail = cfg.sim.steps
    x0, k = system.prepare({**dict(cfg.fixed), **inputs}, dt, jnp)
    shape = jnp.broadcast_shapes(*(jnp.shape(a) for a in jax.tree.leaves((x0, k))))
    x0 = jax.tree.map(lambda a: jnp.broadcast_to(a, shape), x0)
    return metrics_run(
        system.rhs,
        x0,
        k,
        system.observe,
        dt=jnp.float64(dt),
        n_steps=n,
        n_tail=n_tail,
        settle_tol=jnp.float64(cfg.sim.settle_tol),
        diverge=jnp.float64(cfg.sim.diverge),
    )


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
    import optax

    cfg.validate()
    system = specialised(cfg, system)
    with engine.precision("float64"):
        return _search(cfg, system, optax)


def _search(cfg: SearchConfig, system: System, optax) -> dict:
    rng = np.random.default_rng(cfg.seed)
    boxes = cfg.boxes()
    lo = np.array([boxes[n][0] if n not in PERIODIC else 0.0 for n in cfg.search])
    hi = np.array([boxes[n][1] if n not in PERIODIC else 2 * np.pi for n in cfg.search])

    def sample(m):
        return rng.uniform(lo + 1e-6 * (hi - lo), hi - 1e-6 * (hi - lo), (m, len(cfg.search)))

    value_grad = jax.jit(jax.vmap(jax.value_and_grad(lambda t: objective(t, cfg, system))))
    evaluate = jax.jit(lambda t: _true_metric(simulate_metrics(decode(t, cfg), cfg, system), cfg))
    opt = optax.adam(cfg.lr)
    starts = sample(cfg.restarts)
    theta = encode({n: starts[:, j] for j, n in enumerate(cfg.search)}, cfg)
    state = opt.init(theta)
    n_iter = cfg.budget // (3 * cfg.restarts)
    best_val, best_theta, history = -np.inf, None, []
    for it in range(n_iter):
        vals, grads = value_grad(theta)
        true = np.asarray(evaluate(theta)) if cfg.metric == "settling_time" else np.asarray(vals)
        true = np.where(np.isfinite(true), true, -np.inf)
        i = int(np.argmax(true))
        if true[i] > best_val:
            best_val, best_theta = float(true[i]), np.asarray(theta[i])
        history.append(((it + 1) * 3 * cfg.restarts, best_val))
        updates, state = opt.update(-grads, state, theta)  # ascent
        theta = optax.apply_updates(theta, updates)

    # random sampling with the same budget of forward simulations
    n_random = n_iter * 3 * cfg.restarts
    points = sample(n_random)
    rtheta = encode({n: points[:, j] for j, n in enumerate(cfg.search)}, cfg)
    rvals = np.concatenate([np.asarray(evaluate(rtheta[i : i + 1024])) for i in range(0, n_random, 1024)])
    rvals = np.where(np.isfinite(rvals), rvals, -np.inf)
    rbest = np.maximum.accumulate(rvals)
    r_history = [
        (int(n), float(rbest[n - 1])) for n in range(3 * cfg.restarts, n_random + 1, 3 * cfg.restarts)
    ]
    ri = int(np.argmax(rvals))
    return {
        "config": {**asdict(cfg), "fixed": dict(cfg.fixed), "search": list(cfg.search)},
        "system": system.describe(),
        "gradient": {"best": best_val, "inputs": _inputs(best_theta, cfg), "history": history},
        "random": {
            "best": float(rvals[ri]),
            "inputs": _inputs(np.asarray(rtheta[ri]), cfg),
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
        "sim": asdict(cfg.sim),
        "seed": cfg.seed,
        "metrics": {k: float(row[k]) for k in METRICS},
        "status": str(row["status"]),
    }


def trajectory(inputs: dict, cfg: SearchConfig, system: System | None = None, save_every: int = 5):
    """The float64 time series of a found case, stressors included, with the inputs the System
    applied (by default the paper's fast kernel, the 12 states rebuilt from its own)."""
    from .paper import timeseries
    from .trajectory import pick

    sim = cfg.sim
    every = save_every if sim.steps[0] % save_every == 0 else 1
    traj = engine.simulate(system or registry.paper(), inputs, sim, save_every=every)
    return timeseries(pick(traj, 0))
