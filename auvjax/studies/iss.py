"""ISS curves: how large the position error stays as the current grows, simulated and predicted."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ..sim import engine
from ..sim.config import SimConfig
from ..systems import registry, theorem
from ..systems.base import System
from ..systems.params import Gains
from ..systems.schema import InputSpec, InvalidInput
from . import horizon as horizon_mod
from . import stability as stability_mod
from .scenarios import BOX, describe, vehicle_of

COLUMNS = ("V_C", "empirical_bound", "lyapunov_bound", "analytic_bound")

#: The horizon chosen when none is given: at least this long a tail window [s] ...
MIN_TAIL = 30.0
#: ... at least this long before it [s] ...
MIN_SETTLE = 50.0
#: ... and long enough for the slowest linear mode to decay by e^-DECADES before the tail: the
#: transient excites that mode far above the initial error (with r_d = 0.1 it is still 6 cm
#: after e^-8, about 1 mm after e^-12)
DECADES = 12.0


def horizon(
    gains: Gains, r_d: float, vehicle=None, t_final: float | None = None, tail: float | None = None
) -> tuple[float, float, str | None]:
    """``(t_final, tail, warning)``: a horizon long enough for an ultimate bound.

    The tail window must cover a period ``2 pi / r_d`` and the slowest linear mode must decay by
    ``e^-DECADES`` before it (:mod:`auvjax.studies.horizon`). ``t_final`` or ``tail`` left None are
    chosen to meet both (with at least :data:`MIN_TAIL` and :data:`MIN_SETTLE`); given ones are
    kept and ``warning`` says what they miss (None if nothing).
    """
    settle, period = horizon_mod.needs(gains, r_d, vehicle or vehicle_of({}), DECADES)
    t_need, tail_need = horizon_mod.enough(settle, period, MIN_TAIL, MIN_SETTLE)
    tail_ = tail_need if tail is None else tail
    if t_final is None:
        t_final = tail_ + (t_need - tail_need)
    if tail_ >= t_final:
        tail_ = t_final / 2 if tail is None else tail_
    short = horizon_mod.shortfalls(settle, period, t_final, tail_, DECADES)
    if not short:
        return t_final, tail_, None
    narrow = tail_ < float(period) * (1 - 1e-9)
    fix = max(tail_need, tail_) + (t_need - tail_need)
    warning = (
        f"warning: the horizon t_final = {t_final:g} s is short for an ultimate bound: "
        + "; ".join(short)
        + f" (the empirical bound may be a transient's or a phase's); use {{t_final}} {np.ceil(fix):g}"
        + (f" {{tail}} {np.ceil(tail_need):g}" if narrow else "")
        + ", or leave {t_final} out to have it chosen"
    )
    return t_final, tail_, warning


def sim_config(t_final: float, tail: float, dt: float = 0.02) -> SimConfig:
    """How :func:`iss_table` simulates: float64, a loop diverged past 1e12 m."""
    return SimConfig(t_final=t_final, dt=dt, dtype="float64", tail=tail, diverge=1e12)


def iss_table(
    gains: Gains,
    r_d: float = 0.4,
    vc_max: float = 1.0,
    n_vc: int = 11,
    samples: int = 32,
    directions: int = 8,
    t_final: float | None = None,
    tail: float | None = None,
    dt: float = 0.02,
    seed: int = 0,
    base: dict | None = None,
    system: System | None = None,
) -> pd.DataFrame:
    """Per current speed: the empirical ultimate bound (max ``tail_pos_err`` over ``directions``
    current directions x ``samples`` initial states from :data:`auvjax.studies.scenarios.BOX`,
    float64, simulated by ``system``, the paper's fast kernel by default) and the two bounds of
    :mod:`auvjax.systems.theorem` for the vehicle of ``base`` (``m11 ... d33, u_d``). A horizon
    left None is chosen by :func:`horizon`. The empirical column is a bound only where the loop
    converges (:func:`iss_runs` has the cases to judge that)."""
    return iss_runs(gains, r_d, vc_max, n_vc, samples, directions, t_final, tail, dt, seed, base, system)[0]


def iss_runs(
    gains: Gains,
    r_d: float = 0.4,
    vc_max: float = 1.0,
    n_vc: int = 11,
    samples: int = 32,
    directions: int = 8,
    t_final: float | None = None,
    tail: float | None = None,
    dt: float = 0.02,
    seed: int = 0,
    base: dict | None = None,
    system: System | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame, SimConfig]:
    """:func:`iss_table`'s curve, with the cases behind it (inputs and metrics, one row each) and
    how they were simulated."""
    base = dict(base or {})
    vehicle = vehicle_of(base)
    t_final, tail, _ = horizon(gains, r_d, vehicle, t_final, tail)
    rng = np.random.default_rng(seed)
    vcs = np.linspace(0.0, vc_max, n_vc)
    betas = np.linspace(0.0, 2 * np.pi, directions, endpoint=False)
    n = n_vc * directions * samples
    cases = pd.DataFrame(
        {
            "V_C": np.repeat(vcs, directions * samples),
            "beta_C": np.tile(np.repeat(betas, samples), n_vc),
            **{k: rng.uniform(lo, hi, n) for k, (lo, hi) in BOX.items()},
        }
    )
    shared = {**base, **gains._asdict(), "r_d": r_d}
    sim = sim_config(t_final, tail, dt)
    table, _ = engine.run(cases, shared, sim, system or registry.paper())
    empirical = table["tail_pos_err"].groupby(cases["V_C"]).max()
    curve = pd.DataFrame(
        {
            "V_C": vcs,
            "empirical_bound": empirical.reindex(vcs).to_numpy(),
            "lyapunov_bound": theorem.lyapunov_bound(gains, r_d, vcs, vehicle),
            "analytic_bound": theorem.analytic_bound(gains, r_d, vcs, vehicle),
        }
    )
    runs = pd.concat([cases, table.drop(columns="case")], axis=1)
    return curve, runs, sim


def slope(df: pd.DataFrame, column: str = "empirical_bound") -> tuple[float, float]:
    """Least-squares line ``bound = slope V_C + intercept`` through the finite points; NaN when
    fewer than two are finite (every case diverged)."""
    ok = np.isfinite(df[column])
    if ok.sum() < 2:
        return math.nan, math.nan
    s, c = np.polyfit(df["V_C"][ok], df[column][ok], 1)
    return float(s), float(c)


@dataclass(frozen=True)
class IssConfig:
    """An ISS curve: the gains, ``r_d`` [rad/s], currents up to ``vc_max`` [m/s], the vehicle and
    ``u_d`` (``base``), and the horizon: ``t_final`` or ``tail`` [s] left None are chosen
    (:func:`horizon`)."""

    gains: Gains = Gains()
    r_d: float = 0.4
    vc_max: float = 1.0
    base: dict = field(default_factory=dict)
    t_final: float | None = None
    tail: float | None = None

    def validate(self) -> None:
        """Refuse settings out of range, or a run that would not end, before any compute."""
        from . import budget

        _positive("vc_max", self.vc_max, "m/s")
        _positive("r_d", self.r_d, "rad/s", "the controller divides by r_d")
        for name in ("t_final", "tail"):
            if getattr(self, name) is not None:
                _positive(name, getattr(self, name), "s")
        if self.t_final is not None and self.tail is not None and self.tail >= self.t_final:
            raise InvalidInput(
                f"{{tail}} must be shorter than {{t_final}}, got {self.tail} >= {self.t_final}",
                "tail",
                names=("t_final",),
            )
        t_final, tail, _ = self.chosen()
        sim = sim_config(t_final, tail)
        sim.validate()
        budget.check_steps(sim.steps[0], 1, "shorten {t_final}")

    def chosen(self) -> tuple[float, float, str | None]:
        """The horizon to run (:func:`horizon`) and what it misses."""
        return horizon(self.gains, self.r_d, vehicle_of(self.base), self.t_final, self.tail)


def _positive(name: str, value: float, unit: str, why: str = "") -> None:
    if not (math.isfinite(value) and value > 0):
        reason = f" ({why})" if why else ""
        raise InvalidInput(f"{{{name}}} must be a finite number > 0 {unit}{reason}, got {value}", name)
    InputSpec(name, None, "positive", unit).check(value)  # (the inputs' bounds)


@dataclass
class IssResult:
    """The curve (:func:`iss_table`), the empirical slope and intercept (NaN unless the loop
    converges: a line through a loop that does not settle is no ISS gain), the horizon run and
    what it misses, Theorem 1's verdict on the gains, and the stability diagnosis of the loop
    (:mod:`auvjax.studies.stability`) from its linearisation and every simulated case."""

    config: IssConfig
    table: pd.DataFrame
    slope: float
    intercept: float
    t_final: float
    tail: float
    warning: str | None
    verdict: dict
    stability: stability_mod.Stability

    def found(self) -> str:
        """What the simulations showed, in words (for a loop not judged to converge)."""
        e = self.table["empirical_bound"]
        finite = e[np.isfinite(e)]
        if finite.empty:
            return "every current's cases diverged"
        return (
            f"tail errors of {finite.min():.4g} to {finite.max():.4g} m over the last {self.tail:.4g} s of "
            f"{self.t_final:.4g} s (a simulated tail, not an ultimate bound)"
        )

    def to_dict(self, spell=None) -> dict:
        """``iss.json``: the inputs, the horizon, the stability verdict, and the slope only where
        it is valid."""
        cfg = self.config
        ok = self.stability.converges
        return {
            "stability": self.stability.to_dict(spell),
            "gains": cfg.gains._asdict(),
            "r_d": cfg.r_d,
            "vc_max": cfg.vc_max,
            "vehicle": describe(cfg.base),
            "t_final": self.t_final,
            "tail": self.tail,
            "horizon_warning": self.warning,
            "theorem_1": self.verdict,
            "empirical_slope": self.slope if ok else None,
            "empirical_intercept": self.intercept if ok else None,
            "found": None if ok else self.found(),
            "curve": {  # (null where a bound does not exist: JSON has no inf)
                k: [float(x) if math.isfinite(x) else None for x in col] for k, col in self.table.items()
            },
        }


def iss(cfg: IssConfig, system: System | None = None) -> IssResult:
    """The ISS curve of ``cfg`` (float64, ``system``: the paper's fast kernel by default)."""
    cfg.validate()
    t_final, tail, warning = cfg.chosen()
    vehicle = vehicle_of(cfg.base)
    verdict = theorem.verdict(cfg.gains, cfg.r_d, vehicle)
    df, runs, sim = iss_runs(
        cfg.gains, r_d=cfg.r_d, vc_max=cfg.vc_max, base=cfg.base, system=system, t_final=t_final, tail=tail
    )
    shared = {**cfg.base, **cfg.gains._asdict(), "r_d": cfg.r_d}
    cases = stability_mod.of_cases(runs, sim, shared, system, decades=DECADES)
    if stability_mod.has_linearisation(system):
        diagnosis = stability_mod.combined(stability_mod.of_gains(cfg.gains, cfg.r_d, vehicle), cases)
    else:
        diagnosis = cases
    s, c = slope(df) if diagnosis.converges else (math.nan, math.nan)
    return IssResult(cfg, df, s, c, t_final, tail, warning, verdict, diagnosis)


def write(result: IssResult, out: Path, spell=None) -> None:
    """``iss.csv``, ``iss.json`` (with the stability verdict) and ``iss.png``."""
    import json

    from ..viz import plots
    from .scenarios import vehicle_line

    cfg, v = result.config, result.verdict
    result.table.to_csv(out / "iss.csv", index=False, float_format="%.6g")
    text = json.dumps(result.to_dict(spell), indent=2, default=float, allow_nan=False) + "\n"
    (out / "iss.json").write_text(text)
    g = ", ".join(f"{k}={val:.3g}" for k, val in cfg.gains._asdict().items())
    verdict = "conditions hold" if v["holds"] else "conditions fail: " + ", ".join(v["failed"])
    title = (
        f"ISS bounds for {g}, r_d={cfg.r_d:g} ({verdict})\n{vehicle_line(cfg.base)}; "
        f"max over the last {result.tail:.3g} s of {result.t_final:.3g} s"
    )
    if not result.stability.converges:
        title += f"\nstability: {result.stability.verdict}: no ultimate bound is shown"
    fig, _ = plots.iss_curves(
        result.table, result.slope, result.intercept, title=title, converges=result.stability.converges
    )
    plots.save(fig, out / "iss.png")
