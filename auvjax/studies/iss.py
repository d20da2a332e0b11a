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
from .scenarios import BOX, vehicle_of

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
    left None is chosen by :func:`horizon`."""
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
    table, _ = engine.run(cases, shared, sim_config(t_final, tail, dt), system or registry.paper())
    empirical = table["tail_pos_err"].groupby(cases["V_C"]).max()
    return pd.DataFrame(
        {
            "V_C": vcs,
            "empirical_bound": empirical.reindex(vcs).to_numpy(),
            "lyapunov_bound": theorem.lyapunov_bound(gains, r_d, vcs, vehicle),
            "analytic_bound": theorem.analytic_bound(gains, r_d, vcs, vehicle),
        }
    )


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
    """The curve (:func:`iss_table`), the empirical slope and intercept, the horizon run and what
    it misses, and Theorem 1's verdict on the gains."""

    config: IssConfig
    table: pd.DataFrame
    slope: float
    intercept: float
    t_final: float
    tail: float
    warning: str | None
    verdict: dict


def iss(cfg: IssConfig, system: System | None = None) -> IssResult:
    """The ISS curve of ``cfg`` (float64, ``system``: the paper's fast kernel by default)."""
    cfg.validate()
    t_final, tail, warning = cfg.chosen()
    verdict = theorem.verdict(cfg.gains, cfg.r_d, vehicle_of(cfg.base))
    df = iss_table(
        cfg.gains, r_d=cfg.r_d, vc_max=cfg.vc_max, base=cfg.base, system=system, t_final=t_final, tail=tail
    )
    s, c = slope(df)
    return IssResult(cfg, df, s, c, t_final, tail, warning, verdict)


def write(result: IssResult, out: Path) -> None:
    """``iss.csv`` and ``iss.png``."""
    from ..viz import plots
    from .scenarios import vehicle_line

    cfg, v = result.config, result.verdict
    result.table.to_csv(out / "iss.csv", index=False, float_format="%.6g")
    g = ", ".join(f"{k}={val:.3g}" for k, val in cfg.gains._asdict().items())
    verdict = "conditions hold" if v["holds"] else "conditions fail: " + ", ".join(v["failed"])
    title = (
        f"ISS bounds for {g}, r_d={cfg.r_d:g} ({verdict})\n{vehicle_line(cfg.base)}; "
        f"max over the last {result.tail:.3g} s of {result.t_final:.3g} s"
    )
    fig, _ = plots.iss_curves(result.table, result.slope, result.intercept, title=title)
    plots.save(fig, out / "iss.png")
