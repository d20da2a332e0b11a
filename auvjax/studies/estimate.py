"""Rare failure probabilities: ``P(metric > threshold)`` when a spec's ``[random]`` inputs are
drawn from their stated distributions, by cross-entropy importance sampling on the batch engine,
with plain Monte Carlo (and its exact interval) as the baseline on the same budget.

Cross-entropy (Rubinstein & Kroese): each input gets a proposal of the nominal's family (a normal
for a normal input, a normal truncated to the range for a uniform one) starting at the nominal;
each iteration simulates a batch from the proposal, takes the elite fraction (the cases whose
metric is at least the level ``gamma``: the ``1 - rho`` quantile, or the threshold once reached)
and refits the proposal to it by likelihood-ratio-weighted maximum likelihood (weighted mean and
spread). A final batch from the last proposal gives the unbiased estimate
``p = mean(1{metric > threshold} f/g)``, its standard error (the weighted indicator's sample
spread; the interval is the normal approximation of that mean, by the central limit theorem) and
the effective sample size ``(sum w)^2 / sum w^2``. No failure in the final batch, or failures
carried by a handful of weights, are reported as degenerate, never as a tight interval at 0.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from ..sim import engine
from ..sim.integrate import METRIC_NAMES, PATH_METRICS
from ..systems.schema import InvalidInput
from . import confidence
from .spec import Spec

#: Elite fraction of each cross-entropy iteration, most iterations, smoothing of the refit.
RHO, MAX_ITERATIONS, SMOOTHING = 0.1, 6, 0.8
#: Failures whose effective number is below this make the estimate degenerate.
MIN_FAILURE_ESS = 10.0
#: Metrics that are never negative (errors, peaks, times, integrals; +inf for a case not ok): every
#: case exceeds a threshold <= 0, so P = 1 is known without a simulation. ``max_V3_rise`` may be.
NONNEGATIVE = tuple(m for m in METRIC_NAMES if m != "max_V3_rise")


def check_spec(spec: Spec) -> None:
    """An estimate draws the spec's ``[random]`` inputs at one point of everything else."""
    varying = [a.name for a in spec.grid if len(a.values) > 1]
    if varying:
        chosen = {a.name for a in spec.grid if a.choice} & set(varying)  # (controller, plant, reference)
        where = " and ".join(w for w, it in (("[base]", set(varying) - chosen), ("[system]", chosen)) if it)
        raise InvalidInput(
            "estimate draws the [random] inputs at one point; the [grid] varies "
            f"{', '.join(varying)}: fix them in {where} (one estimate per point)"
        )
    if not spec.random:
        raise InvalidInput("estimate needs [random] inputs to draw (uniform or normal); the spec has none")


#: The path metrics of a mission (its targets): a user's reference, a function of time, has none.
MISSION_METRICS = ("mission_complete", "mission_time")


def undefined_for(system, metric: str) -> str | None:
    """Why ``metric`` is NaN on every case of ``system`` (so no probability of exceeding a
    threshold can be estimated), or None, in words that name what lacks it: a gauge (depth,
    attitude, actuator limits) on a plant without them, a path metric (cross-track, mission) on
    the paper's circle, a mission on a user's reference (no targets), or ``max_V3_rise`` of a
    controller without a Lyapunov-like value. Decided on the System's default inputs, one
    evaluation (shapes only for the gauges and the path), before any simulation."""
    import jax

    from ..sim.integrate import GAUGE_METRICS
    from ..systems.references import TimeReference

    if metric not in GAUGE_METRICS and metric not in PATH_METRICS and metric != "max_V3_rise":
        return None
    x0, k = system.prepare({}, 0.01, np)
    if metric in GAUGE_METRICS:
        if jax.eval_shape(lambda x: system.gauges(x, k), x0) is None:
            return f"{metric} is measured only on a plant with depth and actuators (remus100)"
        return None
    if metric in PATH_METRICS:
        if jax.eval_shape(lambda x: system.course(x, k), x0) is None:
            return (
                f"the reference is the paper's circle; {metric} is measured only along a path "
                "([system] reference = line, lawnmower, waypoints or module:function)"
            )
        if metric in MISSION_METRICS and isinstance(getattr(system, "reference", None), TimeReference):
            return (
                f"the reference {system.reference.name} is a function of time, with no mission targets; "
                f"{metric} is measured only on a line, lawnmower or waypoints"
            )
        return None
    if not np.all(np.isfinite(np.asarray(system.observe(x0, k).lyap))):
        return "max_V3_rise needs a controller with a Lyapunov-like value (the paper's V3)"
    return None


class Proposal:
    """Per input, a normal (truncated to ``[low, high]`` for a uniform nominal) with its mean and
    spread; ``nominal`` densities for the likelihood ratio."""

    def __init__(self, spec: Spec):
        self.axes = spec.random
        self.mean = np.array([(a.a + a.b) / 2 if a.dist == "uniform" else a.a for a in self.axes])
        # a uniform's proposal starts nearly flat (a wide normal on its range), a normal's at it
        self.std = np.array([10 * (a.b - a.a) if a.dist == "uniform" else a.b for a in self.axes])
        self.floor = np.array([1e-3 * (a.b - a.a) if a.dist == "uniform" else 1e-3 * a.b for a in self.axes])

    def _dist(self, j: int):
        a = self.axes[j]
        if a.dist == "uniform":
            lo, hi = (a.a - self.mean[j]) / self.std[j], (a.b - self.mean[j]) / self.std[j]
            return stats.truncnorm(lo, hi, loc=self.mean[j], scale=self.std[j])
        return stats.norm(loc=self.mean[j], scale=self.std[j])

    def draw(self, rng: np.random.Generator, n: int) -> pd.DataFrame:
        return pd.DataFrame(
            {a.name: self._dist(j).rvs(size=n, random_state=rng) for j, a in enumerate(self.axes)}
        )

    def log_weights(self, x: pd.DataFrame) -> np.ndarray:
        """``log f(x) - log g(x)``: nominal over proposal density, summed over the inputs."""
        out = np.zeros(len(x))
        for j, a in enumerate(self.axes):
            v = x[a.name].to_numpy()
            nominal = stats.uniform(a.a, a.b - a.a) if a.dist == "uniform" else stats.norm(a.a, a.b)
            out += nominal.logpdf(v) - self._dist(j).logpdf(v)
        return out

    def refit(self, x: pd.DataFrame, w: np.ndarray) -> None:
        """Weighted maximum likelihood on the elite (mean and spread), smoothed, spread floored."""
        w = w / w.sum()
        for j, a in enumerate(self.axes):
            v = x[a.name].to_numpy()
            mu = float(np.sum(w * v))
            sd = float(np.sqrt(np.sum(w * (v - mu) ** 2)))
            self.mean[j] = SMOOTHING * mu + (1 - SMOOTHING) * self.mean[j]
            self.std[j] = max(SMOOTHING * sd + (1 - SMOOTHING) * self.std[j], self.floor[j])

    def describe(self) -> dict:
        return {
            a.name: {"mean": float(m), "std": float(s)}
            for a, m, s in zip(self.axes, self.mean, self.std, strict=True)
        }


def _simulate(spec: Spec, x: pd.DataFrame, metric: str, start: int) -> np.ndarray:
    """The metric of each drawn case (the engine; draw ids offset so every batch is new)."""
    ids = np.arange(start, start + len(x), dtype=np.int64)
    table, _ = engine.run(x, spec.base, spec.sim, spec.engine_system(), draw_ids=ids)
    return table[metric].to_numpy(np.float64)


def monte_carlo(spec: Spec, metric: str, threshold: float, budget: int, seed: int = 0) -> dict:
    """Plain Monte Carlo: ``budget`` draws from the nominal, the exact (Clopper-Pearson) 95% interval."""
    rng = np.random.default_rng(seed)
    x = pd.DataFrame(
        {
            a.name: (rng.uniform(a.a, a.b, budget) if a.dist == "uniform" else rng.normal(a.a, a.b, budget))
            for a in spec.random
        }
    )
    values = _simulate(spec, x, metric, 0)
    k = int((values > threshold).sum())
    low, high = confidence.interval(k, budget, 0.95)
    return {
        "method": "mc",
        "p": k / budget,
        "ci_low": low,
        "ci_high": high,
        "interval": "exact (Clopper-Pearson), binomial",
        "failures": k,
        "n_simulations": budget,
        "degenerate": None if k else f"no failure in {budget:,} draws: p is below {high:.3g} (95%)",
        "samples": x.assign(**{metric: values}),
    }


def cross_entropy(spec: Spec, metric: str, threshold: float, budget: int, seed: int = 0) -> dict:
    """Cross-entropy importance sampling with ``budget`` simulations in all (module docstring)."""
    rng = np.random.default_rng(seed)
    proposal = Proposal(spec)
    per = max(100, budget // 10)
    used, iterations = 0, []
    while len(iterations) < MAX_ITERATIONS and used + per <= budget // 2:
        x = proposal.draw(rng, per)
        values = _simulate(spec, x, metric, used)
        used += per
        gamma = min(threshold, float(np.quantile(values[np.isfinite(values)], 1 - RHO)))
        elite = values >= gamma
        iterations.append({"level": gamma, "elite": int(elite.sum()), **{"proposal": proposal.describe()}})
        w = np.exp(proposal.log_weights(x[elite]))
        proposal.refit(x[elite], w)
        if gamma >= threshold:
            break
    n = budget - used
    x = proposal.draw(rng, n)
    values = _simulate(spec, x, metric, used)
    w = np.exp(proposal.log_weights(x))
    hit = values > threshold
    terms = np.where(hit, w, 0.0)
    p = float(terms.mean())
    se = float(terms.std(ddof=1) / math.sqrt(n))
    ess = float(w.sum() ** 2 / np.sum(w**2))
    ess_fail = float(terms.sum() ** 2 / np.sum(terms**2)) if hit.any() else 0.0
    degenerate = None
    if not hit.any():
        degenerate = (
            f"no failure in the final {n:,} draws: no estimate (the proposal never reached the threshold)"
        )
    elif ess_fail < MIN_FAILURE_ESS:
        degenerate = (
            f"the failures' weights collapsed (effective number {ess_fail:.2g} < {MIN_FAILURE_ESS:g})"
        )
    z = stats.norm.ppf(0.975)
    return {
        "method": "ce",
        "p": p if hit.any() else None,
        "ci_low": max(0.0, p - z * se) if not degenerate else None,
        "ci_high": p + z * se if not degenerate else None,
        "interval": "normal approximation of the weighted mean (central limit theorem)",
        "std_error": se,
        "failures": int(hit.sum()),
        "ess": ess,
        "ess_failures": ess_fail,
        "mc_equivalent_simulations": (p * (1 - p) / se**2) if hit.any() and se > 0 else None,
        "n_simulations": budget,
        "n_final": n,
        "iterations": iterations,
        "proposal": proposal.describe(),
        "degenerate": degenerate,
        "samples": x.assign(**{metric: values, "weight": w}),
    }


@dataclass(frozen=True)
class EstimateConfig:
    """``P(metric > threshold)`` with ``budget`` simulations in all, by ``method``: ``"ce"``
    (cross-entropy importance sampling) or ``"mc"`` (plain Monte Carlo)."""

    metric: str = "tail_pos_err"
    threshold: float = 1.0
    budget: int = 10_000
    seed: int = 0
    method: str = "ce"

    def validate(self, spec: Spec) -> None:
        """Refuse, before any compute, a setting out of range or a spec that draws nothing."""
        from .budget import MAX_CASES

        if not 1 <= self.budget <= MAX_CASES:
            raise InvalidInput(
                f"{{budget}} must be between 1 and {MAX_CASES:,} cases (held in memory), got {self.budget:,}",
                "budget",
            )
        check_spec(spec)
        if self.metric not in METRIC_NAMES:
            raise InvalidInput(
                f"{{metric}} must be one of {', '.join(METRIC_NAMES)}, got {self.metric!r}", "metric"
            )
        for name, system in spec.systems.items():
            why = undefined_for(system, self.metric)
            if why:  # (a path metric lacks a path, not a controller: the reason names the reference)
                of = "" if self.metric in PATH_METRICS else f" of {name}"
                raise InvalidInput(
                    f"{{metric}} {self.metric} is NaN on every case{of}: {why}; choose another metric",
                    "metric",
                )
        if not math.isfinite(self.threshold):
            raise InvalidInput(f"{{threshold}} must be a finite number, got {self.threshold}", "threshold")
        if self.metric in NONNEGATIVE and self.threshold <= 0:
            raise InvalidInput(
                f"{{threshold}} must be > 0 for {self.metric}, which is never negative (a threshold "
                f"<= 0 leaves nothing to estimate: P = 1), got {self.threshold:g}",
                "threshold",
            )
        if self.method not in ("ce", "mc"):
            raise InvalidInput(f"{{method}} must be ce or mc, got {self.method!r}", "method")
        if self.budget < 1000 and self.method == "ce":
            raise InvalidInput(
                f"{{budget}} must be at least 1000 simulations for cross-entropy, got {self.budget}", "budget"
            )


def estimate(spec: Spec, cfg: EstimateConfig) -> dict:
    """``P(metric > threshold)`` under the spec's ``[random]`` distributions (see the module);
    ``samples`` holds the final draws (with their weights for ``ce``)."""
    cfg.validate(spec)
    run = cross_entropy if cfg.method == "ce" else monte_carlo
    out = run(spec, cfg.metric, cfg.threshold, cfg.budget, cfg.seed)
    return {"metric": cfg.metric, "threshold": cfg.threshold, "seed": cfg.seed, **out}


def write(result: dict, spec: Spec, out: Path) -> None:
    """``estimate.json``, ``estimate.png`` and the final draws, ``samples.parquet``."""
    from ..viz import plots

    result = dict(result)
    samples = result.pop("samples")
    samples.to_parquet(out / "samples.parquet", index=False)
    fig, _ = plots.estimate_figure(result, samples, [a.name for a in spec.random], spec.name)
    plots.save(fig, out / "estimate.png")
    (out / "estimate.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
