"""Figures. Plot functions take tables or arrays, draw with matplotlib, and return ``(fig, ax)``.

Nothing here computes dynamics; callers save and close the figures.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

_FIGSIZE = (6.4, 4.4)


def _time_axes(df: pd.DataFrame, columns: dict[str, str], ylabel: str, title: str):
    fig, ax = plt.subplots(figsize=_FIGSIZE, layout="constrained")
    for col, label in columns.items():
        ax.plot(df["t"], df[col], label=label, lw=1.6)
    ax.axhline(0.0, color="0.6", lw=0.8, zorder=0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_xlim(df["t"].iloc[0], df["t"].iloc[-1])
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    return fig, ax


def trajectory(df: pd.DataFrame, title: str = "Fig. 3: reference and actual path"):
    """Paths of the reference and the vehicle in the x-y plane (the paper's Figure 3)."""
    fig, ax = plt.subplots(figsize=(5.6, 5.6), layout="constrained")
    ax.plot(df["x"], df["y"], color="tab:blue", lw=2.4, label="AUV (x, y)")
    ax.plot(df["x_d"], df["y_d"], "--", color="tab:red", lw=1.4, label="reference (x_d, y_d)")
    ax.plot(df["x"].iloc[0], df["y"].iloc[0], "o", color="tab:blue", ms=6, label="start")
    ax.plot(df["x_d"].iloc[0], df["y_d"].iloc[0], "o", color="tab:red", ms=6)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="center")
    return fig, ax


def position_errors(df: pd.DataFrame):
    """``x_e, y_e, psi_e`` against time (the paper's Figure 4)."""
    cols = {"x_e": "x_e [m]", "y_e": "y_e [m]", "psi_e": "psi_e [rad]"}
    return _time_axes(df, cols, "position and heading errors", "Fig. 4: position errors")


def velocity_errors(df: pd.DataFrame):
    """``u_e, v_e, r_e`` against time (the paper's Figure 5)."""
    cols = {"u_e": "u_e [m/s]", "v_e": "v_e [m/s]", "r_e": "r_e [rad/s]"}
    return _time_axes(df, cols, "velocity errors", "Fig. 5: velocity errors")


def controls(df: pd.DataFrame):
    """Surge force and yaw torque against time (the paper's Figure 6)."""
    cols = {"F_u": "F_u [N]", "F_r": "F_r [N m]"}
    return _time_axes(df, cols, "control inputs", "Fig. 6: control inputs")


#: The paper's figures: file name -> plot function of the time series.
PAPER_FIGURES = {
    "fig3_trajectory.png": trajectory,
    "fig4_position_errors.png": position_errors,
    "fig5_velocity_errors.png": velocity_errors,
    "fig6_controls.png": controls,
}


def save(fig, path, dpi: int = 120) -> None:
    """Write a figure to ``path`` and free it."""
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
