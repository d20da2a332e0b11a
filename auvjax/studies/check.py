"""The CI check of Theorem 1: sample gain sets that satisfy its conditions, simulate, test its claims.

Claims tested on every sampled case (float64 engine runs):

- ``bounded``: the closed loop neither diverges nor produces non-finite values;
- ``converges``: with ``V_C = 0`` the position error at ``t_final`` is below ``tol_zero``;
- ``within_lyapunov_bound``: with ``V_C > 0``, the empirical ultimate bound (``tail_pos_err``)
  is at most the Lyapunov bound of :func:`auvjax.theorem.lyapunov_bound` (plus ``tol_zero`` for
  what is left of the transient);

The last two are asymptotic. They are judged only where the horizon allows: where the slowest
linear mode (of the reduced position subsystem and of the heading loop ``s^2 + k4 s + 1``) has
decayed by ``e^-decades`` before the tail window starts, or by more after a large transient: by
``ln(peak_err / tol_zero)`` (:func:`auvjax.studies.horizon.decay_needed`); the other cases are
counted as undecided.
The bound claim needs the tail window to cover a period ``2 pi / r_d`` of the circle too (the
steady error rotates with it, and its maximum over a shorter window can miss its peak): cases with
a slower circle are not judged on it (``covers_period`` False).
- ``V3_nonincreasing``: ``V3 = psi_e^2/2 + r_e^2/2`` never rises by more than ``v3_tol (1 + V3(0))``
  from one step to the next (the integrator's error).

Any failure is a counterexample, reported with everything needed to rerun it. The check also
reports the conservatism of the conditions: the share of gain sets drawn from the same box that
violate them and still converge.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..sim import engine, kernels
from ..sim.config import Horizon, SimConfig, Timed, timed
from ..systems import inputs, registry, theorem
from ..systems.base import System
from ..systems.params import Gains
from ..systems.schema import InvalidInput
from . import confidence as confidence_mod
from . import horizon as horizon_mod
from . import stability
from .budget import MAX_CASES, count
from .scenarios import BOX, GAIN_BOX, describe, vehicle_of

CLAIMS = ("bounded", "converges", "within_lyapunov_bound", "V3_nonincreasing")
GAIN_NAMES = ("k1", "k2", "k3", "k4")


#: With an ``epsilon`` to certify, the share of a claim's cases assumed judgeable (the horizon
#: leaves about 5% of the check's cases undecided); a shortfall is reported, never hidden.
UNDECIDED_MARGIN = 0.9


@timed
@dataclass(frozen=True)
class CheckConfig(Timed):
    """What the check samples and how: ``samples`` gain sets (one case each), the largest current
    [m/s], the horizon, the share of current-free cases, the claims' tolerances, the confidence
    their bounds share, and the vehicle and reference every case shares (``base``)."""

    samples: int = 512
    seed: int = 0
    vc_max: float = 0.5
    horizon: Horizon = horizon_mod.CHECK
    zero_current_share: float = 0.25
    tol_zero: float = 1e-2
    v3_tol: float = 1e-9
    # ISS allows transients that grow with the initial error: error norms of 1e6 and forces of
    # 3e8 N are seen on the way back (the same at dt = 2e-4); "bounded" means below this
    diverge: float = 1e12
    decades: float = 8.0
    # the confidence the claims' bounds share (Bonferroni over CLAIMS; auvjax.studies.confidence)
    confidence: float = 0.99
    # the vehicle and reference every case shares (m11 ... d33, u_d); the paper's where not given
    base: dict = field(default_factory=dict)

    @classmethod
    def certifying(cls, epsilon: float, confidence: float = 0.99, **settings) -> CheckConfig:
        """A check drawing the fewest cases that certify ``P(a claim fails) <= epsilon`` at
        ``confidence`` when none fails: enough for the claim judged on the fewest of them (the
        current-free or the current share of the cases, :data:`UNDECIDED_MARGIN` judgeable)."""
        if not (math.isfinite(epsilon) and 0 < epsilon < 1):
            raise InvalidInput(
                f"{{epsilon}} must be a probability in (0, 1), e.g. 1e-3, got {epsilon}", "epsilon"
            )
        _confidence(confidence)
        cfg = cls(confidence=confidence, **settings)
        need = confidence_mod.samples_for(epsilon, confidence, len(CLAIMS))
        share = min(cfg.zero_current_share, 1 - cfg.zero_current_share)
        samples = math.ceil(need / (share * UNDECIDED_MARGIN))
        if samples > MAX_CASES:
            raise InvalidInput(
                f"{{samples}} must be between 1 and {MAX_CASES:,}, got {count(samples)} (what {{epsilon}} "
                f"{epsilon:g} needs at {{confidence}} {confidence:g})",
                "epsilon",
                names=("samples", "confidence"),
            )
        return dataclasses.replace(cfg, samples=samples)

    def validate(self) -> None:
        """Refuse settings out of range before any compute, naming the setting."""
        _confidence(self.confidence)
        if not 1 <= self.samples <= MAX_CASES:
            raise InvalidInput(
                f"{{samples}} must be between 1 and {MAX_CASES:,}, got {count(self.samples)}", "samples"
            )
        if not (math.isfinite(self.vc_max) and self.vc_max >= 0):
            raise InvalidInput(f"{{vc_max}} must be a finite speed >= 0 m/s, got {self.vc_max}", "vc_max")
        self.horizon.validate("float64")


def _confidence(value: float) -> None:
    if not (math.isfinite(value) and 0 < value < 1):
        raise InvalidInput(f"{{confidence}} must be a number in (0, 1), e.g. 0.99, got {value}", "confidence")


def theorem_system(system: System | None) -> System:
    """The System the check simulates (the paper's fast kernel by default); Theorem 1 is about a
    controller with the gains k1 ... k4, so another must take them too."""
    system = system or registry.paper()
    missing = [g for g in GAIN_NAMES if g not in system.schema]
    if missing:
        raise InvalidInput(
            f"the check tests Theorem 1, whose claims are about the gains k1..k4 of laws (3), (4); "
            f"{system.name} has no {', '.join(missing)}"
        )
    return system


def draw_gains(
    rng: np.random.Generator, n: int, satisfying: bool = True, base: dict | None = None
) -> pd.DataFrame:
    """``n`` gain sets from :data:`GAIN_BOX` that satisfy (or, if not ``satisfying``, violate)
    every condition of Theorem 1 for the vehicle of ``base``, by rejection; ``k2 = k1 m11/m22``
    when satisfying, else drawn in ``(0.05, 6)``.

    Raises:
        InvalidInput: the conditions (or their violation) hold on less than 1e-4 of the box.
    """
    vehicle = vehicle_of(base or {})
    rows = []
    tries = 0
    while sum(len(r) for r in rows) < n:
        tries += 4 * n
        if tries > 1e4 * n and sum(len(r) for r in rows) < 1e-4 * tries:
            what = "satisfy" if satisfying else "violate"
            raise InvalidInput(
                f"fewer than 1 in 10,000 gain sets of the box {GAIN_BOX} {what} Theorem 1's conditions "
                f"for the vehicle {describe(base or {})}; the check needs gain sets that do"
            )
        m = 4 * n
        g = {k: rng.uniform(lo, hi, m) for k, (lo, hi) in GAIN_BOX.items()}
        tied = g["k1"] * vehicle.m11 / vehicle.m22
        g["k2"] = tied if satisfying else np.where(rng.random(m) < 0.5, tied, rng.uniform(0.05, 6.0, m))
        gains = Gains(g["k1"], g["k2"], g["k3"], g["k4"])
        ok = theorem.all_hold(gains, g["r_d"], vehicle)
        keep = ok if satisfying else ~ok
        rows.append(pd.DataFrame({k: g[k][keep] for k in ("k1", "k2", "k3", "k4", "r_d")}))
    return pd.concat(rows, ignore_index=True).iloc[:n]


def draw_cases(rng: np.random.Generator, gains: pd.DataFrame, cfg: CheckConfig) -> pd.DataFrame:
    """One case per gain set: an initial state from :data:`BOX` and a current up to ``vc_max``
    (exactly zero for a ``zero_current_share`` of the cases)."""
    n = len(gains)
    cases = gains.reset_index(drop=True).copy()
    for k, (lo, hi) in BOX.items():
        cases[k] = rng.uniform(lo, hi, n)
    zero = rng.random(n) < cfg.zero_current_share
    cases["V_C"] = np.where(zero, 0.0, rng.uniform(0.0, cfg.vc_max, n))
    cases["beta_C"] = rng.uniform(0.0, 2 * np.pi, n)
    return cases


def sim_config(cfg: CheckConfig) -> SimConfig:
    return SimConfig(t_final=cfg.t_final, dt=cfg.dt, dtype="float64", tail=cfg.tail, diverge=cfg.diverge)


def evaluate(cases: pd.DataFrame, cfg: CheckConfig, system: System | None = None) -> pd.DataFrame:
    """Simulate the cases (float64) and add the bound and the verdict of every claim."""
    system = theorem_system(system)
    table, _ = engine.run(cases, cfg.base, sim_config(cfg), system, chunk=min(len(cases), 16384))
    out = pd.concat([cases.reset_index(drop=True), table.drop(columns="case")], axis=1)
    gains = Gains(*(out[k].to_numpy() for k in ("k1", "k2", "k3", "k4")))
    vehicle = vehicle_of(cfg.base)
    out["lyapunov_bound"] = theorem.lyapunov_bound(
        gains, out["r_d"].to_numpy(), out["V_C"].to_numpy(), vehicle
    )
    v3_0 = 0.5 * ((out["psi0"] - inputs.COMMON.default("psi_d0")) ** 2 + (out["r0"] - out["r_d"]) ** 2)
    out["settle_time_linear"] = theorem.settle_time_linear(
        gains,
        out["r_d"].to_numpy(),
        horizon_mod.decay_needed(out["peak_err"], cfg.decades, cfg.tol_zero),
        vehicle,
    )
    decided = out["settle_time_linear"] <= cfg.t_final - cfg.tail
    out["decided"] = decided
    covers = cfg.tail >= 2 * np.pi / out["r_d"] * (1 - 1e-9)
    out["covers_period"] = covers
    out["bounded"] = out["status"] == "ok"
    out["converges"] = ~decided | (out["V_C"] > 0) | (out["final_pos_err"] <= cfg.tol_zero)
    # with V_C = 0 the bound is 0 and the claim is "converges"; the bound is judged under a current
    out["within_lyapunov_bound"] = (
        ~(decided & covers)
        | (out["V_C"] == 0)
        | (out["tail_pos_err"] <= out["lyapunov_bound"] + cfg.tol_zero)
    )
    # a law without the paper's V3 (a user's implementation of (3), (4)) reports NaN: not judged;
    # for one with it, NaN is a case that went non-finite: the claim fails there
    out["reports_v3"] = reports_v3(system)
    out["V3_nonincreasing"] = ~out["reports_v3"] | (out["max_V3_rise"] <= cfg.v3_tol * (1 + v3_0))
    return out


def reports_v3(system: System) -> bool:
    """Does the simulated law report the paper's heading Lyapunov function V3 (``max_V3_rise``)?
    The paper's fast kernel does; a generic System's controller does when it has a Lyapunov
    function."""
    controller = getattr(system, "controller", None)
    return controller is None or getattr(controller, "lyapunov", None) is not None


def reproducer(row: pd.Series, cfg: CheckConfig, claims: list[str]) -> dict:
    """Everything needed to rerun one case (``auvjax.engine.run`` on these inputs and sim)."""
    names = [*Gains._fields, "r_d", *BOX, "V_C", "beta_C"]
    return {
        "failed": claims,
        "inputs": {**{k: float(v) for k, v in cfg.base.items()}, **{k: float(row[k]) for k in names}},
        "sim": sim_config(cfg).to_dict(),
        "seed": cfg.seed,
        "metrics": {
            k: float(row[k])
            for k in ("final_pos_err", "tail_pos_err", "lyapunov_bound", "max_V3_rise", "peak_F_u")
        },
        "status": str(row["status"]),
    }


def run_check(
    cfg: CheckConfig, gains: pd.DataFrame | None = None, system: System | None = None
) -> tuple[dict, pd.DataFrame]:
    """Run the check; ``gains`` plants gain sets instead of sampling ones that satisfy the theorem;
    ``system``: what is simulated (the paper's fast kernel by default).

    Returns:
        ``(report, evaluated cases)``; ``report["counterexamples"]`` is empty when every claim held.
    """
    system = theorem_system(system)
    rng = np.random.default_rng(cfg.seed)
    planted = gains is not None
    gains = draw_gains(rng, cfg.samples, base=cfg.base) if gains is None else gains
    cases = draw_cases(rng, gains, cfg)
    table = evaluate(cases, cfg, system)
    failed = ~table[list(CLAIMS)].to_numpy()
    g = Gains(*(table[k].to_numpy(float) for k in Gains._fields))
    holds = np.asarray(theorem.all_hold(g, table["r_d"].to_numpy(float), vehicle_of(cfg.base)), bool)
    holds = np.broadcast_to(holds, (len(table),))
    counter = [  # a given gain set that violates the conditions: the theorem claims nothing for it
        {
            **reproducer(table.iloc[i], cfg, [c for c, f in zip(CLAIMS, failed[i], strict=True) if f]),
            "conditions_hold": bool(holds[i]),
        }
        for i in np.flatnonzero(failed.any(axis=1))
    ]

    # conservatism: gain sets that violate the conditions, current-free, from the same box
    loose = draw_gains(rng, max(1, cfg.samples // 2), satisfying=False, base=cfg.base)
    lcases = draw_cases(rng, loose, dataclasses.replace(cfg, zero_current_share=1.0))
    ltable = evaluate(lcases, cfg, system)
    converge = ltable["bounded"] & (ltable["final_pos_err"] <= cfg.tol_zero)
    judged_bound = (table["V_C"] > 0) & table["decided"] & table["covers_period"]
    ratio = (table["tail_pos_err"] / table["lyapunov_bound"]).where(judged_bound)
    report = {
        "n_cases": len(table),
        "undecided": int((~table["decided"]).sum()),
        "bound_not_judged_short_tail": int(
            (table["decided"] & ~table["covers_period"] & (table["V_C"] > 0)).sum()
        ),
        "largest_transient": {
            "peak_F_u": float(table["peak_F_u"].max()),
            "peak_F_r": float(table["peak_F_r"].max()),
        },
        "planted": planted,
        "violating_conditions": int((~holds).sum()),  # (given gain sets only: drawn ones satisfy them)
        "system": system.describe(),
        "vehicle": describe(cfg.base),
        "config": cfg.to_dict(),
        "claims": {c: int((~table[c]).sum()) for c in CLAIMS},
        "counterexamples": counter,
        "worst_case": int(ratio.idxmax()) if ratio.notna().any() else 0,
        "max_tail_over_lyapunov_bound": float(ratio.max()) if ratio.notna().any() else None,
        "conservatism": {
            "violating_gain_sets": len(ltable),
            "converging_anyway": int(converge.sum()),
            "share": float(converge.mean()),
        },
        "guarantee": guarantee(table, cfg, planted),
        "horizon_needed": horizon_needed(table, cfg),
    }
    need = report["horizon_needed"]
    helps = (f"a horizon that judges every case: t_final = {need['t_final']:g} s, tail = {need['tail']:g} s",)
    diagnosis = stability.of_cases(
        table, sim_config(cfg), cfg.base, system, cfg.decades, helps=helps, tol=cfg.tol_zero
    )
    report["stability"] = diagnosis.to_dict()
    return report, table


def horizon_needed(table: pd.DataFrame, cfg: CheckConfig) -> dict:
    """The horizon that would judge every case: ``t_final`` long enough for each case's slowest
    linear mode to decay by ``e^-decades`` before a tail window covering each circle's period."""
    settle = table["settle_time_linear"].to_numpy(float)
    period = 2 * np.pi / table["r_d"].to_numpy(float)
    t_final, tail = horizon_mod.enough(settle, period, cfg.tail, cfg.t_final - cfg.tail)
    return {"t_final": float(np.ceil(t_final)), "tail": float(np.ceil(tail))}


def undecided(report: dict) -> list[str]:
    """The claims judged on no case: the check says nothing about them, so it fails."""
    return [c for c, v in report["guarantee"]["claims"].items() if v["undecided"]]


#: The (conditional) distribution each claim's bound is about.
JUDGED_ON = {
    "bounded": "every case",
    "converges": "cases with V_C = 0 whose slowest linear mode decays within the horizon",
    "within_lyapunov_bound": "cases with V_C > 0 whose slowest linear mode decays within the horizon "
    "and whose tail window covers a period 2 pi / r_d",
    "V3_nonincreasing": "every case whose law reports the paper's V3 (a law without it: none)",
}


def judged(table: pd.DataFrame) -> dict[str, np.ndarray]:
    """Per claim, the cases it is judged on: every case for ``bounded``, every case with a V3 for
    ``V3_nonincreasing``;
    the current-free decided cases for ``converges``, the decided ones under a current whose tail
    window covers a period ``2 pi / r_d`` for
    ``within_lyapunov_bound``."""
    every = np.ones(len(table), bool)
    decided = table["decided"].to_numpy()
    zero = (table["V_C"] == 0).to_numpy()
    return {
        "bounded": every,
        "converges": decided & zero,
        "within_lyapunov_bound": decided & table["covers_period"].to_numpy() & ~zero,
        "V3_nonincreasing": (
            table["reports_v3"].to_numpy(bool)
            if "reports_v3" in table
            else table["max_V3_rise"].notna().to_numpy()
        ),
    }


def guarantee(table: pd.DataFrame, cfg: CheckConfig, planted: bool = False) -> dict:
    """What the sampled cases license, per claim: with ``n`` i.i.d. cases judged and ``k``
    violations, the probability of a violation under the sampling distribution is at most
    ``epsilon`` (one-sided Clopper-Pearson) with confidence ``1 - (1 - confidence) / 4``, so that
    the four claims hold together with ``confidence`` (Bonferroni). Cases found by a search are not
    draws from the distribution and are not counted here."""
    per = 1 - (1 - cfg.confidence) / len(CLAIMS)
    masks = judged(table)
    claims = {}
    for c in CLAIMS:
        n = int(masks[c].sum())
        k = int((~table[c].to_numpy() & masks[c]).sum())
        applies = c != "V3_nonincreasing" or bool(masks[c].any())
        claims[c] = {
            "undecided": n == 0 and applies,
            "applies": bool(applies),
            "n_cases": n,
            "counterexamples": k,
            "epsilon": confidence_mod.upper_bound(k, n, per),
            "judged_on": JUDGED_ON[c],
        }
    gains = (
        "the given gain sets, each once"
        if planted
        else f"(k1, r_d, k3, k4) uniform in {dict(GAIN_BOX)} with k2 = k1 m11/m22, kept where Theorem 1's "
        "conditions hold (rejection sampling)"
    )
    currents = (
        f"V_C = 0 with probability {cfg.zero_current_share:g}, else uniform on [0, {cfg.vc_max:g}] m/s; "
        "beta_C uniform on [0, 2 pi)"
    )
    return {
        "confidence": cfg.confidence,
        "bonferroni_claims": len(CLAIMS),
        "per_claim_confidence": per,
        "distribution": f"{gains}; initial states uniform in {dict(BOX)}; {currents}",
        "claims": claims,
        "not_counted": "counterexamples found by the gradient search (not draws from the distribution)",
    }


def worst_case_frame(
    report: dict, table: pd.DataFrame, cfg: CheckConfig, system: System | None = None
) -> tuple[pd.DataFrame, dict]:
    """The float64 time series of the worst case: the first counterexample if any, else the case
    with the largest tail error relative to its Lyapunov bound (simulated by the check's System)."""
    from ..sim.integrate import Trajectory
    from .paper import timeseries

    if report["counterexamples"]:
        inputs = report["counterexamples"][0]["inputs"]
    else:
        row = table.iloc[report["worst_case"]]
        names = (*Gains._fields, "r_d", *BOX, "V_C", "beta_C")
        inputs = {**{k: float(v) for k, v in cfg.base.items()}, **{k: float(row[k]) for k in names}}
    sim = sim_config(cfg)
    every = 5 if sim.steps[0] % 5 == 0 else 1
    traj: Trajectory = kernels.simulate(theorem_system(system), inputs, sim, save_every=every)
    return timeseries(traj), inputs


def gradient_search(
    report: dict,
    table: pd.DataFrame,
    cfg: CheckConfig,
    top: int = 4,
    budget: int = 480,
    system: System | None = None,
) -> dict:
    """A stronger falsifier for the bound claim: for the ``top`` sampled gain sets whose simulated
    bound came closest to their Lyapunov bound, search the initial state and the current (speed
    up to ``vc_max``) by gradient ascent on ``tail_pos_err`` (:mod:`auvjax.studies.falsify`), and test the
    claim on the worst case found. Adds any counterexample to ``report``."""
    from . import falsify

    judged_bound = (table["V_C"] > 0) & table["decided"] & table["covers_period"]
    ratio = (table["tail_pos_err"] / table["lyapunov_bound"]).where(judged_bound)
    rows = ratio.dropna().sort_values(ascending=False).index[:top]
    found = []
    for i in rows:
        row = table.loc[i]
        gains = tuple(float(row[k]) for k in Gains._fields)
        scfg = falsify.SearchConfig(
            metric="tail_pos_err",
            vc_max=cfg.vc_max,
            budget=budget,
            restarts=16,
            seed=cfg.seed,
            horizon=cfg.horizon,
            fixed=(*zip(Gains._fields, gains, strict=True), ("r_d", float(row["r_d"])), *cfg.base.items()),
        )
        result = falsify.search(scfg, system)
        best = max((result["gradient"], result["random"]), key=lambda r: r["best"])
        inputs = best["inputs"]
        bound = float(
            theorem.lyapunov_bound(Gains(*gains), inputs["r_d"], inputs["V_C"], vehicle_of(cfg.base))
        )
        item = {
            "inputs": inputs,
            "tail_pos_err": best["best"],
            "lyapunov_bound": bound,
            "gradient": result["gradient"]["best"],
            "random": result["random"]["best"],
        }
        found.append(item)
        if best["best"] > bound + cfg.tol_zero:
            report["counterexamples"].append(
                {
                    "failed": ["within_lyapunov_bound"],
                    "found_by": "gradient search",
                    "inputs": inputs,
                    "sim": sim_config(cfg).to_dict(),
                    "seed": cfg.seed,
                    "metrics": {"tail_pos_err": best["best"], "lyapunov_bound": bound},
                }
            )
    report["gradient_search"] = {
        "gain_sets": len(found),
        "max_tail_over_lyapunov_bound": max(
            (f["tail_pos_err"] / f["lyapunov_bound"] for f in found), default=None
        ),
        "cases": found,
    }
    return report


def uncertified(report: dict, epsilon: float) -> list[str]:
    """The claims whose bound on the probability of failing is above ``epsilon``."""
    return [c for c, v in report["guarantee"]["claims"].items() if v["epsilon"] > epsilon]


def read_gains(path: str | Path) -> pd.DataFrame:
    """A gains CSV (columns k1, k2, k3, k4, r_d, a row per gain set), each value checked as an
    input of the paper's law; a refusal names the file and the line."""
    import io
    import warnings

    from ..systems.inputs import common_schema
    from ..systems.schema import read_text
    from ..systems.yang_li import CONTROLLER

    text = read_text(path, "--gains")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", pd.errors.ParserWarning)  # a row longer than the header
            gains = pd.read_csv(io.StringIO(text), index_col=False, skip_blank_lines=False)
    except pd.errors.ParserWarning:
        raise InvalidInput(f"cannot read --gains {path}: a row has more values than its header") from None
    except ValueError as exc:
        raise InvalidInput(f"cannot read --gains {path}: {str(exc).strip().splitlines()[0]}") from None
    cols = ["k1", "k2", "k3", "k4", "r_d"]
    missing = set(cols) - set(gains.columns)
    if missing:
        raise InvalidInput(f"--gains needs the columns k1, k2, k3, k4, r_d; missing {sorted(missing)}")
    gains = gains[~gains.isna().all(axis=1)]  # blank lines (kept until now: the lines are counted)
    if gains.empty:
        raise InvalidInput(f"--gains {path} holds no gain sets (a header, no rows)")
    try:
        values = {c: gains[c].to_numpy(float) for c in cols}
    except (TypeError, ValueError):
        raise InvalidInput(f"--gains {path}: the columns {', '.join(cols)} must hold numbers") from None
    schema = common_schema(CONTROLLER.gain_specs())
    for name, kind, why in CONTROLLER.restrict:
        schema = schema.restrict(name, kind, why)
    for name, column in values.items():
        try:
            schema[name].check(column)  # the whole column at once; its first bad line if it fails
        except InvalidInput:
            for line, value in zip(gains.index + 2, column, strict=True):  # (line 1: the header)
                try:
                    schema[name].check(value)
                except InvalidInput as exc:
                    raise InvalidInput(f"--gains {path}, line {line}: {exc}") from None
    return gains[cols].astype(float).reset_index(drop=True)


def write(
    report: dict, table: pd.DataFrame, cfg: CheckConfig, out: Path, system: System | None = None
) -> None:
    """``check.json`` and ``worst_case.png``: the first counterexample's time series, else the case
    with the largest tail error relative to its Lyapunov bound."""
    import json

    from ..viz import plots
    from .scenarios import vehicle_line

    system = theorem_system(system)
    df, inputs = worst_case_frame(report, table, cfg, system)
    g = Gains(*(inputs[k] for k in Gains._fields))
    bound = float(theorem.lyapunov_bound(g, inputs["r_d"], inputs["V_C"], vehicle_of(cfg.base)))
    what = "first counterexample" if report["counterexamples"] else "worst case (largest tail error / bound)"
    names = [n for n in inputs if n not in cfg.base]
    lines = [", ".join(f"{k}={inputs[k]:.3g}" for k in part) for part in (names[:5], names[5:])]
    title = f"auvjax check ({system.name}), {what}\n" + "\n".join(lines) + f"\n{vehicle_line(cfg.base)}"
    peak = float(np.hypot(df["x_e"], df["y_e"]).max()) if {"x_e", "y_e"} <= set(df.columns) else math.nan
    if math.isfinite(peak) and peak > 100 * max(1.0, bound if math.isfinite(bound) else 1.0):
        title += (
            f"\nits transient reaches {peak:.3g} m: ISS allows transients that grow with the initial "
            f"error; the claims judge what is left after it (bounded: below {cfg.diverge:g})"
        )
    fig, _ = plots.case_figure(df, title, bound)
    plots.save(fig, out / "worst_case.png")
    (out / "check.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
