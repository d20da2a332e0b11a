"""The paper's Section 4 simulation: scenario, run, time series and summary.

The scenario is the default case of every input (:mod:`auvjax.systems.inputs`); any input may be
changed (another vehicle, ``u_d``, ``r_d``, the current). It runs on the 12-state form of the
paper's loop (:class:`~auvjax.systems.generic.TwelveState` with the paper's law), the form the
paper integrates, in float64 with fixed-step RK4.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import jax
import numpy as np
import pandas as pd

from ..sim import engine
from ..sim.integrate import Trajectory
from ..systems import yang_li
from ..systems.generic import TwelveState
from ..systems.schema import InvalidInput
from ..systems.tracking import errors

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


def run(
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
    sim = engine.SimConfig(t_final=t_final, dt=dt, dtype=dtype, tail=0.0)
    traj = engine.simulate(SYSTEM, inputs, sim)
    return Trajectory(traj.t, *jax.tree.map(lambda a: np.asarray(a)[:, 0], (traj.y, traj.controls)))


def timeseries(traj: Trajectory) -> pd.DataFrame:
    """One row per saved sample with the columns :data:`COLUMNS`."""
    cols = (traj.t, *traj.y.vehicle, *traj.y.ref, *errors(traj.y, np), *traj.controls)
    return pd.DataFrame({name: np.asarray(c) for name, c in zip(COLUMNS, cols, strict=True)})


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
