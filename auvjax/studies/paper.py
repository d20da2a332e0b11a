"""The paper's Section 4 simulation: scenario, run, time series and summary.

The scenario is the default case of every input (:mod:`auvjax.systems.inputs`); any input may be
changed (another vehicle, ``u_d``, ``r_d``, the current). It runs on the 12-state form of the
paper's loop (:class:`~auvjax.systems.generic.TwelveState` with the paper's law), the form the
paper integrates, in float64 with fixed-step RK4.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..sim import kernels
from ..sim.config import Horizon, SimConfig, Timed
from ..sim.integrate import Trajectory
from ..systems import yang_li
from ..systems.generic import TwelveState
from ..systems.schema import InvalidInput
from ..systems.tracking import errors
from . import horizon as horizon_mod

#: Columns of ``timeseries.csv``, in order.
COLUMNS = "t x y psi u v r x_d y_d psi_d u_d v_d r_d x_e y_e psi_e u_e v_e r_e F_u F_r".split()


def validate_horizon(dt: float, t_final: float) -> None:
    """Refuse a step or horizon that cannot be simulated.

    Raises:
        InvalidInput: ``dt <= 0``, ``t_final <= 0``, ``dt > t_final`` or a non-finite value.
    """
    for name, value in (("dt", dt), ("t_final", t_final)):
        if not math.isfinite(value) or value <= 0:
            raise InvalidInput(f"{name} must be a positive finite number of seconds, got {value}")
    if dt > t_final:
        raise InvalidInput(f"dt ({dt} s) must not exceed t_final ({t_final} s)")


def check_size(dt: float, t_final: float) -> None:
    """Refuse a reproduction whose every-step time series would not fit or not end."""
    from ..sim.integrate import n_steps_for
    from . import budget

    n = n_steps_for(t_final, dt)[0]
    advice = "raise --dt or shorten --t-final"
    budget.check_steps(n, 1, advice)
    budget.check_memory(f"the time series of {n + 1:,} samples", (n + 1) * 8 * (21 + 14) * 2, advice)


#: The paper's loop in its 12 absolute states.
SYSTEM = TwelveState(yang_li.CONTROLLER)


def scenario(
    inputs: Mapping[str, Any] | None = None, dt: float = 0.01, t_final: float = 30.0, dtype: str = "float64"
) -> Trajectory:
    """Simulate the paper's scenario (every step saved) after validating the inputs.

    Args:
        inputs: inputs that differ from the paper's (e.g. ``{"m22": 45.0, "u_d": 2.0}``).
        dt, t_final: step and horizon [s]; the step used is ``t_final / ceil(t_final / dt)`` so
            that the run ends on ``t_final`` (it is ``trajectory.t[1]``).

    Returns:
        :class:`~auvjax.sim.integrate.Trajectory` with one-dimensional leaves (NumPy).
    """
    validate_horizon(dt, t_final)
    check_size(dt, t_final)
    inputs = dict(inputs or {})
    SYSTEM.schema.validate(inputs)
    sim = SimConfig(t_final=t_final, dt=dt, dtype=dtype, tail=0.0)
    return kernels.simulate(SYSTEM, inputs, sim)


def timeseries(traj: Trajectory) -> pd.DataFrame:
    """One row per saved sample with the columns :data:`COLUMNS`, then the System's extras (a
    6-DOF plant's depth, roll, pitch, fin angles, rpm: :meth:`System.extras`)."""
    cols = (traj.t, *traj.y.vehicle, *traj.y.ref, *errors(traj.y, np), *traj.controls)
    df = pd.DataFrame({name: np.asarray(c) for name, c in zip(COLUMNS, cols, strict=True)})
    for name, c in (getattr(traj, "extras", None) or {}).items():
        df[name] = np.asarray(c)
    return df


def settling_time(t: np.ndarray, err: np.ndarray, threshold: float) -> float | None:
    """First sample time after which ``err`` stays below ``threshold``; None if it never does."""
    above = np.flatnonzero(err >= threshold)
    if above.size == 0:
        return float(t[0])
    if above[-1] == len(t) - 1:
        return None
    return float(t[above[-1] + 1])


def summary(df: pd.DataFrame, tail: float = 10.0, threshold: float = 0.1) -> dict:
    """Error norms at the end and over the last ``tail`` seconds, peak inputs, settling time.

    Position error ``|(x_e, y_e)|`` [m]; the full error is the Euclidean norm of all six errors
    (mixed units, as in the paper's ISS statement).
    """
    t = df["t"].to_numpy()
    pos = np.hypot(df["x_e"], df["y_e"]).to_numpy()
    full = np.sqrt((df[["x_e", "y_e", "psi_e", "u_e", "v_e", "r_e"]] ** 2).sum(axis=1)).to_numpy()
    in_tail = t >= t[-1] - tail - 1e-9
    first = df.iloc[0]
    return {
        "t_final": float(t[-1]),
        "dt": float(t[1] - t[0]),
        "n_steps": len(t) - 1,
        "initial_errors": {k: float(first[k]) for k in ("x_e", "y_e", "psi_e", "u_e", "v_e", "r_e")},
        "final_pos_err": float(pos[-1]),
        "final_err": float(full[-1]),
        "tail_window_s": tail,
        "tail_pos_err": float(pos[in_tail].max()),
        "tail_err": float(full[in_tail].max()),
        "peak_abs_F_u": float(np.abs(df["F_u"]).max()),
        "peak_abs_F_r": float(np.abs(df["F_r"]).max()),
        "settling_threshold_m": threshold,
        "settling_time_s": settling_time(t, pos, threshold),
    }


@dataclass(frozen=True)
class ReproduceConfig(Timed):
    """The paper's Section 4 scenario: ``inputs`` that differ from the paper's (another vehicle,
    ``u_d``, ``r_d``), the horizon (the summary chooses its own tail window, :func:`summary_tail`)
    and the spacing of the CSV's rows [s]."""

    inputs: dict = field(default_factory=dict)
    horizon: Horizon = horizon_mod.PAPER
    csv_dt: float = 0.05

    def validate(self) -> None:
        """Refuse what cannot be simulated or would not fit, naming the setting."""
        if not (math.isfinite(self.csv_dt) and self.csv_dt > 0):
            raise InvalidInput(f"{{csv_dt}} must be > 0 s, got {self.csv_dt}", "csv_dt")
        validate_horizon(self.dt, self.t_final)
        check_size(self.dt, self.t_final)
        SYSTEM.schema.validate(self.inputs)


@dataclass
class Reproduction:
    """The scenario's every-step time series, its summary, the CSV's stride and what the summary's
    tail window misses (None if nothing)."""

    config: ReproduceConfig
    frame: pd.DataFrame
    summary: dict
    csv_every: int
    warning: str | None


def summary_tail(
    inputs: Mapping[str, Any], t_final: float, shortest: float = 10.0
) -> tuple[float, str | None]:
    """The summary's tail window [s]: a period ``2 pi / r_d`` of the circle (at least
    ``shortest``) where the horizon allows it after the slowest linear mode has decayed by
    ``e^-8`` (at least half the horizon before it), and a warning when it is shorter than the
    period."""
    from ..systems.params import Gains
    from .scenarios import vehicle_of

    v = vehicle_of(dict(inputs))
    r_d = inputs.get("r_d", 0.4)
    settle, period = (float(a) for a in horizon_mod.needs(Gains.tied(vehicle=v), r_d, v))
    room = t_final - min(settle if math.isfinite(settle) else 0.0, t_final / 2)
    tail = min(max(shortest, period), room)
    if tail >= period * (1 - 1e-9):
        return tail, None
    need = math.ceil(period + (settle if math.isfinite(settle) else period))
    return tail, (
        f"the summary's tail window ({tail:.3g} s) is shorter than the period 2 pi / r_d = "
        f"{period:.3g} s: its tail errors depend on the phase; use {{t_final}} {need} or more"
    )


def reproduce(cfg: ReproduceConfig) -> Reproduction:
    """Run the scenario (float64, every step) and summarise it (:func:`summary`)."""
    from .scenarios import vehicle_line

    cfg.validate()
    df = timeseries(scenario(cfg.inputs, dt=cfg.dt, t_final=cfg.t_final))
    every = max(1, round(cfg.csv_dt / float(df["t"].iloc[1])))
    tail, warning = summary_tail(cfg.inputs, cfg.t_final)
    s = summary(df, tail=tail)
    vehicle = {k: v for k, v in cfg.inputs.items() if k != "r_d"}
    s.update({"csv_every_n_steps": every, "inputs": dict(cfg.inputs), "vehicle": vehicle_line(vehicle)})
    return Reproduction(cfg, df, s, every, warning)


def write(result: Reproduction, out: Path) -> list[str]:
    """``timeseries.csv`` (every ``csv_every``-th row), ``summary.json`` and Figures 3-6."""
    from ..viz import plots

    result.frame.iloc[:: result.csv_every].to_csv(out / "timeseries.csv", index=False, float_format="%.9g")
    (out / "summary.json").write_text(json.dumps(result.summary, indent=2) + "\n")
    for name, plot in plots.PAPER_FIGURES.items():
        fig, _ = plot(result.frame)
        plots.save(fig, out / name)
    return ["timeseries.csv", "summary.json", *plots.PAPER_FIGURES]
