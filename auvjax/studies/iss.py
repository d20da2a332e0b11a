"""ISS curves: how large the position error stays as the current grows, simulated and predicted."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..sim import engine
from ..systems import registry, theorem
from ..systems.base import System
from ..systems.params import Gains
from .scenarios import BOX, vehicle_of

COLUMNS = ("V_C", "empirical_bound", "lyapunov_bound", "analytic_bound")


def iss_table(
    gains: Gains,
    r_d: float = 0.4,
    vc_max: float = 1.0,
    n_vc: int = 11,
    samples: int = 32,
    directions: int = 8,
    t_final: float = 80.0,
    tail: float = 30.0,
    dt: float = 0.02,
    seed: int = 0,
    base: dict | None = None,
    system: System | None = None,
) -> pd.DataFrame:
    """Per current speed: the empirical ultimate bound (max ``tail_pos_err`` over ``directions``
    current directions x ``samples`` initial states from :data:`auvjax.studies.scenarios.BOX`,
    float64, simulated by ``system``, the paper's fast kernel by default) and the two bounds of
    :mod:`auvjax.systems.theorem` for the vehicle of ``base`` (``m11 ... d33, u_d``)."""
    base = dict(base or {})
    vehicle = vehicle_of(base)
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
    sim = engine.SimConfig(t_final=t_final, dt=dt, dtype="float64", tail=tail, diverge=1e12)
    table, _ = engine.run(cases, shared, sim, system or registry.paper())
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
    """Least-squares line ``bound = slope V_C + intercept`` through the finite points."""
    ok = np.isfinite(df[column])
    s, c = np.polyfit(df["V_C"][ok], df[column][ok], 1)
    return float(s), float(c)
