"""Figures. Plot functions take tables or arrays, draw with matplotlib, and return ``(fig, ax)``.

Nothing here computes dynamics; callers save and close the figures.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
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


#: Units of the case inputs and metrics, for axis and colour-bar labels.
UNITS = {
    **dict.fromkeys(("x0", "y0", "x_d0", "y_d0"), "m"),
    **dict.fromkeys(("psi0", "psi_d0", "beta_C"), "rad"),
    **dict.fromkeys(("u0", "v0", "u_d", "v_d0", "V_C"), "m/s"),
    **dict.fromkeys(("r0", "r_d"), "rad/s"),
    **dict.fromkeys(("m11", "m22"), "kg"),
    "m33": "kg m^2",
    **dict.fromkeys(("d11", "d22"), "kg/s"),
    "d33": "kg m^2/s",
    **dict.fromkeys(("final_pos_err", "tail_pos_err"), "m"),
    "tail_err": "mixed units",
    "peak_F_u": "N",
    "peak_F_r": "N m",
    "settling_time": "s",
    "iae_pos": "m s",
    "energy": "N^2 s",
    "success": "share of cases",
}


def label(name: str) -> str:
    """``name [unit]`` for an input or a metric."""
    unit = UNITS.get(name)
    return f"{name} [{unit}]" if unit else name


def heatmap(
    values: pd.Series,
    x: str,
    y: str,
    metric: str,
    reduced: str,
    n_per_cell: int,
    title: str = "",
    log: bool = False,
):
    """A metric over two grid axes; ``values`` is indexed by ``(x, y)`` (or ``(y, x)``) pairs.

    Cells whose value is infinite (a case diverged or never settled) are drawn black.
    """
    table = values.unstack(level=x).sort_index()  # rows: y, columns: x
    z = np.ma.masked_invalid(table.to_numpy(dtype=float))
    cmap = matplotlib.colormaps["viridis"].copy()
    cmap.set_bad("black")
    fig, ax = plt.subplots(figsize=(6.4, 4.8), layout="constrained")
    mesh = ax.pcolormesh(
        _edges(table.columns.to_numpy(float)),
        _edges(table.index.to_numpy(float)),
        z,
        cmap=cmap,
        shading="flat",
        norm=matplotlib.colors.LogNorm() if log else None,
    )
    cbar = fig.colorbar(mesh, ax=ax)
    cbar.set_label(f"{label(metric)}, {reduced}")
    ax.set_xlabel(label(x))
    ax.set_ylabel(label(y))
    bad = int(np.isinf(table.to_numpy(dtype=float)).sum())
    note = f"; black: {bad} cells inf (diverged or never settled)" if bad else ""
    ax.set_title(
        (title + "\n" if title else "") + f"{reduced} of {metric} over {n_per_cell} cases per cell{note}",
        fontsize=9,
    )
    return fig, ax


def line(
    values: pd.Series, x: str, metric: str, reduced: str, n_per_point: int, title: str = "", log: bool = False
):
    """A metric over one grid axis; infinite points are marked on the top edge in red."""
    xs = values.index.to_numpy(float)
    ys = values.to_numpy(float)
    fig, ax = plt.subplots(figsize=_FIGSIZE, layout="constrained")
    finite = np.isfinite(ys)
    ax.plot(xs[finite], ys[finite], "o-", lw=1.6, ms=4)
    if (~finite).any():
        top = ys[finite].max() if finite.any() else 1.0
        ax.plot(
            xs[~finite],
            np.full((~finite).sum(), top),
            "v",
            color="tab:red",
            label="inf (diverged / never settled)",
        )
        ax.legend()
    ax.set_xlabel(label(x))
    ax.set_ylabel(f"{label(metric)}, {reduced}")
    ax.set_title(
        (title + "\n" if title else "") + f"{reduced} of {metric} over {n_per_point} cases per point",
        fontsize=9,
    )
    ax.grid(alpha=0.3)
    return fig, ax


def _edges(centres):
    """Cell edges around sorted centres (half-way between neighbours; unit width for one cell)."""
    if len(centres) == 1:
        return np.array([centres[0] - 0.5, centres[0] + 0.5])
    mid = (centres[1:] + centres[:-1]) / 2
    return np.concatenate([[2 * centres[0] - mid[0]], mid, [2 * centres[-1] - mid[-1]]])
