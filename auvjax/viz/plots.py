"""Figures. Plot functions take tables or arrays, draw with matplotlib, and return ``(fig, ax)``.

Nothing here computes dynamics. Figures are :class:`matplotlib.figure.Figure` objects made without
``pyplot``, so drawing needs no backend and changes no global matplotlib setting; :func:`save`
writes them (PNG through Agg).
"""

from __future__ import annotations

import re
import textwrap

import matplotlib.colors
import matplotlib.lines
import matplotlib.patches
import matplotlib.ticker
import matplotlib.transforms
import numpy as np
import pandas as pd
from matplotlib import colormaps
from matplotlib.figure import Figure

from ..systems.inputs import COMMON, LIMITS
from ..systems.registry import CONTROLLERS

_FIGSIZE = (6.4, 4.4)


def _figure(figsize=_FIGSIZE, ncols: int = 1, **kw):
    fig = Figure(figsize=figsize, layout="constrained")
    axes = fig.subplots(1, ncols, **kw)
    return fig, axes


def _wrap(text: str, width_in: float, fontsize: float) -> str:
    """``text`` with each line wrapped to ``width_in`` inches at ``fontsize`` points (a character
    of DejaVu Sans is about 0.55 em wide on average, 0.58 with a margin), so that no title is cut.
    A number stays on the line of the word after it (its unit: "10 s", not "10" and "s")."""
    chars = max(20, int(width_in * 72 / (0.58 * fontsize)))

    def fill(line: str) -> str:  # (textwrap breaks at ASCII spaces only)
        return textwrap.fill(re.sub(r"(\d) (?=\S)", "\\1\u00a0", line), chars).replace("\u00a0", " ")

    return "\n".join(fill(line) if line else line for line in text.split("\n"))


def _set_title(target, text: str, fontsize: float = 9) -> None:
    """A title that fits: ``fig.suptitle`` for a figure, ``ax.set_title`` for an axes (wrapped to
    its share of the figure's width)."""
    if isinstance(target, Figure):
        target.suptitle(_wrap(text, 0.95 * target.get_figwidth(), fontsize), fontsize=fontsize)
        return
    fig = target.get_figure()
    share = target.get_subplotspec().colspan.stop - target.get_subplotspec().colspan.start
    ncols = target.get_subplotspec().get_gridspec().ncols
    target.set_title(_wrap(text, 0.8 * fig.get_figwidth() * share / ncols, fontsize), fontsize=fontsize)


def _time_axes(df: pd.DataFrame, columns: dict[str, str], ylabel: str, title: str):
    fig, ax = _figure()
    for col, label in columns.items():
        ax.plot(df["t"], df[col], label=label, lw=1.6)
    ax.axhline(0.0, color="0.6", lw=0.8, zorder=0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.set_xlim(df["t"].iloc[0], df["t"].iloc[-1])
    _set_title(ax, title, 12)
    ax.grid(alpha=0.3)
    ax.legend()
    return fig, ax


def trajectory(df: pd.DataFrame, title: str = "Fig. 3: reference and actual path", current=None):
    """Paths of the reference and the vehicle in the x-y plane (the paper's Figure 3); with
    ``current`` ``(V_C, beta_C)`` [m/s, rad] an arrow in the corner shows it (its direction in
    {I}; a path reference's line is the path itself, then its run-out along the last tangent)."""
    fig, ax = _figure((5.6, 5.6))
    ax.plot(df["x"], df["y"], color="tab:blue", lw=2.4, label="AUV (x, y)")
    ax.plot(df["x_d"], df["y_d"], "--", color="tab:red", lw=1.4, label="reference (x_d, y_d)")
    ax.plot(df["x"].iloc[0], df["y"].iloc[0], "o", color="tab:blue", ms=6, label="start")
    ax.plot(df["x_d"].iloc[0], df["y_d"].iloc[0], "o", color="tab:red", ms=6)
    ax.plot(df["x"].iloc[-1], df["y"].iloc[-1], "s", color="tab:blue", ms=6, mfc="none", label="end")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    _set_title(ax, title, 12)
    ax.grid(alpha=0.3)
    legend = ax.legend(loc="best", fontsize=9)  # (a path covers the centre: the emptiest corner)
    if current is not None and current[0] > 0:
        _current_arrow(fig, ax, df, legend, *current)
    return fig, ax


def _current_arrow(fig, ax, df: pd.DataFrame, legend, V: float, beta: float) -> None:
    """The current's arrow and speed in the corner of the axes that the paths and the legend
    cross least (in axes fraction, after the limits are final), on a white ground."""
    fig.canvas.draw()  # (the equal aspect sets the final limits at drawing)
    to_axes = ax.transData + ax.transAxes.inverted()
    pts = np.concatenate(
        [to_axes.transform(np.column_stack([df[a], df[b]])) for a, b in (("x", "y"), ("x_d", "y_d"))]
    )
    box = legend.get_window_extent().transformed(ax.transAxes.inverted())
    corners = {(0.12, 0.88): (0, 0.25, 0.75, 1), (0.88, 0.88): (0.75, 1, 0.75, 1),
               (0.12, 0.16): (0, 0.25, 0, 0.3), (0.88, 0.16): (0.75, 1, 0, 0.3)}  # fmt: skip

    def crowding(region):
        x0, x1, y0, y1 = region
        inside = (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
        overlaps = box.x0 < x1 and box.x1 > x0 and box.y0 < y1 and box.y1 > y0
        return inside.mean() + (1.0 if overlaps else 0.0)

    cx, cy = min(corners, key=lambda c: crowding(corners[c]))
    ax.annotate(
        "", xy=(cx + 0.08 * np.cos(beta), cy + 0.08 * np.sin(beta)), xytext=(cx, cy),
        xycoords="axes fraction", arrowprops={"arrowstyle": "-|>", "color": "tab:green", "lw": 2},
    )  # fmt: skip
    ax.text(
        cx, cy - 0.11, f"current {V:g} m/s", transform=ax.transAxes, ha="center", color="tab:green",
        bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1},
    )  # fmt: skip


def position_errors(df: pd.DataFrame, title: str = "Fig. 4: position errors"):
    """``x_e, y_e, psi_e`` against time (the paper's Figure 4)."""
    cols = {"x_e": "x_e [m]", "y_e": "y_e [m]", "psi_e": "psi_e [rad]"}
    return _time_axes(df, cols, "position and heading errors", title)


def velocity_errors(df: pd.DataFrame, title: str = "Fig. 5: velocity errors"):
    """``u_e, v_e, r_e`` against time (the paper's Figure 5)."""
    cols = {"u_e": "u_e [m/s]", "v_e": "v_e [m/s]", "r_e": "r_e [rad/s]"}
    return _time_axes(df, cols, "velocity errors", title)


def controls(df: pd.DataFrame, title: str = "Fig. 6: control inputs"):
    """Surge force and yaw torque against time (the paper's Figure 6): the inputs applied."""
    cols = {"F_u": "F_u [N]", "F_r": "F_r [N m]"}
    return _time_axes(df, cols, "control inputs", title)


def vehicle_6dof(df: pd.DataFrame, title: str = "depth, attitude and actuators"):
    """A 6-DOF plant's other channels against time: depth ``z`` [m], roll and pitch [deg], rudder
    and stern-plane angles [deg] and propeller speed [rpm] (the columns a 6-DOF System adds)."""
    fig = Figure(figsize=(7.2, 8.0), layout="constrained")
    axes = fig.subplots(4, 1, sharex=True)
    panels = [
        ({"z": "depth z"}, "z [m]", 1.0),
        ({"phi": "roll phi", "theta": "pitch theta"}, "angle [deg]", 180 / np.pi),
        ({"delta_r": "rudder delta_r", "delta_s": "stern planes delta_s"}, "fin [deg]", 180 / np.pi),
        ({"n": "propeller n"}, "n [rpm]", 1.0),
    ]
    for ax, (cols, label, scale) in zip(axes, panels, strict=True):
        for col, name in cols.items():
            ax.plot(df["t"], df[col] * scale, label=name, lw=1.4)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    axes[0].invert_yaxis()  # (z is down)
    axes[-1].set_xlabel("t [s]")
    axes[-1].set_xlim(df["t"].iloc[0], df["t"].iloc[-1])
    _set_title(axes[0], title, 12)
    return fig, axes


#: Drawn beside the paper's figures when the time series has a 6-DOF plant's channels.
SIX_DOF_FIGURE = (
    "fig7_depth_attitude_actuators.png",
    vehicle_6dof,
    ("z", "phi", "theta", "delta_r", "delta_s", "n"),
)


#: The paper's figures: file name -> plot function of the time series.
PAPER_FIGURES = {
    "fig3_trajectory.png": trajectory,
    "fig4_position_errors.png": position_errors,
    "fig5_velocity_errors.png": velocity_errors,
    "fig6_controls.png": controls,
}
#: What each shows, for titles of other cases' figures.
FIGURE_TITLES = {
    "fig3_trajectory.png": "path",
    "fig4_position_errors.png": "position errors",
    "fig5_velocity_errors.png": "velocity errors",
    "fig6_controls.png": "inputs applied",
}


def save(fig, path, dpi: int = 120) -> None:
    """Write a figure to ``path``."""
    fig.savefig(path, dpi=dpi)


#: Units of the case inputs and metrics, for axis and colour-bar labels.
UNITS = {
    **{s.name: s.unit for s in COMMON.specs if s.unit},
    **{n: u for c in CONTROLLERS.values() for n, u in c.units},
    **dict.fromkeys(("final_pos_err", "tail_pos_err"), "m"),
    **dict.fromkeys(("tail_err", "peak_err"), "mixed units"),
    "peak_F_u": "N",
    "peak_F_r": "N m",
    "settling_time": "s",
    "iae_pos": "m s",
    "energy": "N^2 s",
    "max_V3_rise": "rad^2",
    "max_depth_err": "m",
    **dict.fromkeys(("max_pitch", "max_roll"), "rad"),
    **dict.fromkeys(("t_fin_limit", "t_rpm_limit"), "s"),
    **dict.fromkeys(("cross_track_err", "cross_track_rms", "turn_overshoot", "along_track_err"), "m"),
    "mission_complete": "share of cases",
    "mission_time": "s",
    "success": "share of cases",
}


def label(name: str) -> str:
    """``name [unit]`` for an input or a metric."""
    unit = UNITS.get(name)
    return f"{name} [{unit}]" if unit else name


#: Inputs for which ``inf`` means "no limit" (written ``inf`` in TOML, "unlimited" on an axis).


def _is_log_spaced(v: np.ndarray) -> bool:
    """Positive values spanning at least a decade and closer to evenly spaced in ``log`` than in
    value (a ``logspace`` axis, not a ``linspace`` one that happens to span a decade)."""
    if len(v) < 3 or not (v > 0).all() or v.max() < 10 * v.min():
        return False
    lin, geo = np.diff(np.sort(v)), np.diff(np.log(np.sort(v)))
    return np.std(geo) / np.mean(geo) < np.std(lin) / np.mean(lin)


def _positions(values, name: str | None = None) -> tuple[np.ndarray, list[str] | None]:
    """Numeric axis values as they are; names (a categorical axis, e.g. controllers), or numbers
    with ``inf`` among them ("unlimited" for a limit such as ``F_u_max``), as 0..n-1 with their
    labels."""
    v = np.asarray(values)
    if v.dtype.kind in "fiu" and np.isfinite(v.astype(float)).all():
        return v.astype(float), None
    inf = "unlimited" if name in LIMITS else "inf"
    names = [(inf if np.isposinf(x) else f"{x:g}") if v.dtype.kind in "fiu" else str(x) for x in v]
    return np.arange(len(v), dtype=float), names


def _scale(positions: np.ndarray, labels) -> str:
    """``"log"`` for a numeric axis of log-spaced values spanning decades, else ``"linear"``."""
    return "log" if labels is None and _is_log_spaced(positions) else "linear"


def _cell_edges(centres: np.ndarray, scale: str) -> np.ndarray:
    """:func:`_edges` in the axis's scale (geometric midpoints on a log axis)."""
    return np.exp(_edges(np.log(centres))) if scale == "log" else _edges(centres)


def _ticks_at_values(centres: np.ndarray) -> bool:
    """Whether a linear axis's grid values can all be its ticks without their labels crowding
    (no two closer than a twelfth of the axis's span). Automatic ticks on such an axis fall
    between the cells, and outside the grid where the end cells reach half-way to a far
    neighbour: with ``F_r_max`` 5 and 40 they ran from -10 to 55."""
    gaps = np.diff(np.sort(centres))
    return not gaps.size or gaps.min() >= (centres.max() - centres.min()) / 12


def _tick(value: float) -> str:
    """A grid value to 3 significant digits, without an exponent below a million (1430, not 1.43e+03)."""
    return f"{float(f'{value:.3g}'):g}" if abs(value) < 1e6 else f"{value:.3g}"


def inf_meaning(metric: str) -> str:
    """What an infinite value of ``metric`` (or of a reduction over it) means."""
    if metric == "settling_time":
        return "never settled within settle_tol, or not ok"
    return "a case not ok: diverged or non-finite"


def _draw_heatmap(
    ax, table: pd.DataFrame, cmap, norm, contour: pd.DataFrame | None, x=None, y=None, dots=None
) -> tuple:
    """Draw one panel; returns the mesh and how many cells were hatched (``contour``) and dotted
    (``dots``, booleans like ``contour``)."""
    xs, xlab = _positions(table.columns.to_numpy(), x)
    ys, ylab = _positions(table.index.to_numpy(), y)
    xscale, yscale = _scale(xs, xlab), _scale(ys, ylab)
    xe, ye = _cell_edges(xs, xscale), _cell_edges(ys, yscale)
    values = table.to_numpy(dtype=float)
    mesh = ax.pcolormesh(xe, ye, np.ma.masked_invalid(values), cmap=cmap, shading="flat", norm=norm)
    if np.isinf(values).any():  # inf black over the NaN grey of the colour map's "bad"
        black = matplotlib.colors.ListedColormap(["black"])
        inf = np.ma.masked_where(~np.isinf(values), np.zeros_like(values))
        ax.pcolormesh(xe, ye, inf, cmap=black, vmin=0.0, vmax=1.0, shading="flat")
    ax.set_xscale(xscale)
    ax.set_yscale(yscale)
    if values.size <= 16:  # few cells: write the values in them
        for (j, i), v in np.ndenumerate(values):
            colour = "w" if not np.isfinite(v) or norm(v) < 0.5 else "k"
            ax.text(xs[i], ys[j], f"{v:.3g}", ha="center", va="center", fontsize=9, color=colour)
    if xlab:
        ax.set_xticks(xs, xlab)
    if ylab:
        ax.set_yticks(ys, ylab)
    for axis, scale, centres, names in ((ax.xaxis, xscale, xs, xlab), (ax.yaxis, yscale, ys, ylab)):
        if scale == "log" or (not names and _ticks_at_values(centres)):  # the grid's own values as ticks
            axis.set_major_locator(matplotlib.ticker.FixedLocator(centres))
            axis.set_major_formatter(matplotlib.ticker.FixedFormatter([_tick(c) for c in centres]))
            axis.set_minor_locator(matplotlib.ticker.NullLocator())

    def cells(marks: pd.DataFrame, **style) -> np.ndarray:
        mask = marks.reindex(index=table.index, columns=table.columns).fillna(False).to_numpy(dtype=bool)
        for j, i in zip(*np.nonzero(mask), strict=True):
            (x0, x1), (y0, y1) = xe[i : i + 2], ye[j : j + 2]
            ax.add_patch(matplotlib.patches.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=0, **style))
        return mask

    hatched = dotted = 0
    if contour is not None:
        mask = cells(contour, hatch="//", ec="red")
        hatched = int(mask.sum())
        if 0 < mask.sum() < mask.size and min(mask.shape) > 1:
            ax.contour(xs, ys, mask.astype(float), levels=[0.5], colors="red", linewidths=2)
    if dots is not None:
        dotted = int(cells(dots, hatch="..", ec="0.5").sum())
    return mesh, hatched, dotted


def _extreme_note(reduced: str) -> str:
    """What a sampled maximum (minimum) is: a lower (upper) bound of the true one."""
    big = reduced == "max"
    return (
        f"{reduced}: the {'largest' if big else 'smallest'} sampled value, a "
        f"{'lower' if big else 'upper'} bound of the true one"
    )


def heatmap(
    values: pd.Series,
    x: str,
    y: str,
    metric: str,
    reduced: str,
    n_per_cell: int,
    title: str = "",
    log: bool = False,
    contour: pd.Series | None = None,
    by: str | None = None,
    uncertain: pd.Series | None = None,
    uncertain_note: str = "",
):
    """A metric over two grid axes; ``values`` is indexed by ``(x, y)`` (or ``(y, x)``) pairs, and
    by ``by`` too when given: then one panel per value of ``by`` (e.g. per controller), on one
    colour scale.

    Cells whose value is infinite (:func:`inf_meaning`) are drawn black, NaN cells (no value)
    grey, and the note under the title counts both and says what they mean. ``contour`` (booleans
    on the same index) is hatched in red: the cells where the nominal theorem's bound is exceeded.
    Categorical axes (names, or numbers with ``inf``: "unlimited" for a limit) are drawn at equal
    spacing with their labels; numeric axes of log-spaced values spanning decades on a log scale.
    ``uncertain`` (booleans on the same index) marks cells with dots, what ``uncertain_note``
    says they are (e.g. a success rate whose interval is wide). A maximum (minimum) is said to be
    the largest (smallest) sampled value: a lower (upper) bound of the true one.
    """
    panels = (
        {None: values}
        if by is None
        else {k: v.droplevel(by) for k, v in values.groupby(level=by, sort=False)}
    )
    finite = values.to_numpy(float)[np.isfinite(values.to_numpy(float))]
    if log:
        pos = finite[finite > 0]
        norm = matplotlib.colors.LogNorm(*(pos.min(), pos.max()) if pos.size else (1e-3, 1.0))
    else:
        norm = matplotlib.colors.Normalize(*(finite.min(), finite.max()) if finite.size else (0.0, 1.0))
    cmap = colormaps["viridis"].with_extremes(bad="0.8")
    n = len(panels)
    fig, axes = _figure((6.4 if n == 1 else 4.2 * n + 1.2, 4.8), ncols=n, squeeze=False)
    axes = axes[0]
    hatched, n_inf, n_nan, n_uncertain = 0, 0, 0, 0
    for ax, (name, v) in zip(axes, panels.items(), strict=True):
        table = v.unstack(level=x).sort_index()  # rows: y, columns: x
        c = None
        if contour is not None:
            cv = contour if by is None else contour.xs(name, level=by)
            c = cv.unstack(level=x)
        d = None
        if uncertain is not None and not uncertain.all():  # (all: said in the note, not dotted)
            d = (uncertain if by is None else uncertain.xs(name, level=by)).unstack(level=x)
        mesh, h, dotted = _draw_heatmap(ax, table, cmap, norm, c, x, y, d)
        n_uncertain += dotted
        hatched += h
        n_inf += int(np.isinf(table.to_numpy(dtype=float)).sum())
        n_nan += int(np.isnan(table.to_numpy(dtype=float)).sum())
        ax.set_xlabel(label(x))
        ax.set_ylabel(label(y))
        if name is not None:
            _set_title(ax, f"{by} = {name}")
    cbar = fig.colorbar(mesh, ax=list(axes))
    if log and norm.vmax < 10 * norm.vmin:  # less than a decade: plain numbers, not 1.725 x 10^1
        plain = matplotlib.ticker.FuncFormatter(lambda v, _: _tick(v))
        cbar.ax.yaxis.set_major_formatter(plain)
        cbar.ax.yaxis.set_minor_formatter(plain)
    cbar.set_label(f"{label(metric)}, {reduced}")
    notes = [f"{reduced} of {metric} over {n_per_cell:,} cases per cell"]
    if n_inf:
        notes.append(f"black: {n_inf} cells inf ({inf_meaning(metric)} in the cell)")
    if n_nan:
        notes.append(f"grey: {n_nan} cells NaN (no value: {metric} is not defined for these cases)")
    if reduced in ("max", "min"):
        notes.append(_extreme_note(reduced))
    if contour is not None:
        notes.append(f"red hatching: nominal Lyapunov bound exceeded ({hatched} cells)")
    if uncertain is not None and uncertain.all():
        notes.append(f"every cell has a {uncertain_note} ({n_per_cell:,} cases per cell)")
    elif uncertain is not None:
        notes.append(f"dots: {n_uncertain} cells with a {uncertain_note}")
    _set_title(fig, (title + "\n" if title else "") + ";\n".join(notes))
    return fig, axes[0] if n == 1 else axes


def line(
    values: pd.Series,
    x: str,
    metric: str,
    reduced: str,
    n_per_point: int,
    title: str = "",
    log: bool = False,
    by: str | None = None,
    ci: pd.DataFrame | None = None,
    ci_note: str = "",
):
    """A metric over one grid axis, one line per value of ``by`` when given (e.g. per
    controller); ``ci`` (``ci_low``, ``ci_high`` on the same index) is drawn as error bars, what
    ``ci_note`` says it is; infinite points are marked on the top edge in red, and a line (or a figure) whose
    values are all infinite or NaN says so in words instead of drawing markers at no level."""
    series = (
        {None: values}
        if by is None
        else {k: v.droplevel(by) for k, v in values.groupby(level=by, sort=False)}
    )
    fig, ax = _figure()
    all_y = values.to_numpy(float)
    top = all_y[np.isfinite(all_y)].max() if np.isfinite(all_y).any() else None
    labels, xs = None, None
    marked, empty, n_marked, drew_bars = False, [], 0, False
    for name, v in series.items():
        xs, labels = _positions(v.index.to_numpy(), x)
        ys = v.to_numpy(float)
        finite = np.isfinite(ys)
        who = "" if name is None else f"{by} = {name}"
        if not finite.any():
            what = "inf" if np.isinf(ys).all() else "NaN" if np.isnan(ys).all() else "inf or NaN"
            empty.append(f"{who + ': ' if who else ''}all {len(ys)} points {what}")
            continue
        (drawn,) = ax.plot(xs[finite], ys[finite], "o-", lw=1.6, ms=4, label=who or None)
        if ci is not None:
            c = (ci if by is None else ci.xs(name, level=by)).reindex(v.index)
            lo, hi = c["ci_low"].to_numpy(float), c["ci_high"].to_numpy(float)
            bars = finite & np.isfinite(lo) & np.isfinite(hi)
            drew_bars = drew_bars or bool(bars.any())
            ax.errorbar(
                xs[bars], ys[bars], yerr=[ys[bars] - lo[bars], hi[bars] - ys[bars]],
                fmt="none", ecolor=drawn.get_color(), elinewidth=1, capsize=3, alpha=0.7,
            )  # fmt: skip
        if np.isinf(ys).any():  # near the top edge of the axes, above every finite value, in the
            # line's colour and one row per line so that lines inf at the same x stay apart
            row = 0.97 - 0.04 * n_marked
            ax.plot(
                xs[np.isinf(ys)],
                np.full(np.isinf(ys).sum(), row),
                "v",
                color=drawn.get_color(),
                ms=7,
                transform=matplotlib.transforms.blended_transform_factory(ax.transData, ax.transAxes),
                label=f"inf ({inf_meaning(metric)}), near the top edge" if not marked else None,
            )
            marked = True
            n_marked += 1
    if empty:
        meaning = f" (inf: {inf_meaning(metric)})" if np.isinf(all_y).any() else ""
        ax.text(
            0.5, 0.5, _wrap("\n".join(empty) + meaning, 5.0, 10), transform=ax.transAxes,
            ha="center", va="center", fontsize=10, color="tab:red",
        )  # fmt: skip
    if labels:
        ax.set_xticks(xs, labels)
    elif xs is not None:
        ax.set_xscale(_scale(xs, labels))
    if by is not None and top is not None or marked:
        ax.legend(fontsize=8)
    if log and top is not None:
        ax.set_yscale("log")
    ax.set_xlabel(label(x))
    ax.set_ylabel(f"{label(metric)}, {reduced}")
    extra = []
    if ci is not None and ci_note:  # (a bar only where its interval is finite: say when none is)
        extra = [f"bars: {ci_note}" if drew_bars else f"no bars: too few cases per point for a {ci_note}"]
    if reduced in ("max", "min"):
        extra.append(_extreme_note(reduced))
    _set_title(
        ax,
        (title + "\n" if title else "")
        + f"{reduced} of {metric} over {n_per_point:,} cases per point"
        + "".join(f";\n{e}" for e in extra),
    )
    ax.grid(alpha=0.3)
    return fig, ax


def _edges(centres):
    """Cell edges around sorted centres (half-way between neighbours; unit width for one cell)."""
    if len(centres) == 1:
        return np.array([centres[0] - 0.5, centres[0] + 0.5])
    mid = (centres[1:] + centres[:-1]) / 2
    return np.concatenate([[2 * centres[0] - mid[0]], mid, [2 * centres[-1] - mid[-1]]])


def case_figure(df: pd.DataFrame, title: str, bound: float | None = None):
    """One case at a glance: the paths (left) and the position error with an optional bound."""
    fig, (a1, a2) = _figure((11, 4.4), ncols=2)
    a1.plot(df["x"], df["y"], color="tab:blue", lw=2.0, label="AUV (x, y)")
    a1.plot(df["x_d"], df["y_d"], "--", color="tab:red", lw=1.2, label="reference (x_d, y_d)")
    a1.plot(df["x"].iloc[0], df["y"].iloc[0], "o", color="tab:blue", label="start")
    a1.set_xlabel("x [m]")
    a1.set_ylabel("y [m]")
    a1.set_aspect("equal", adjustable="datalim")
    a1.legend(loc="best", fontsize=8)
    a1.grid(alpha=0.3)
    pos = np.hypot(df["x_e"], df["y_e"])
    a2.semilogy(df["t"], pos, label="|(x_e, y_e)| [m]")
    if bound is not None and np.isfinite(bound) and bound > 0:
        a2.axhline(bound, color="tab:red", ls="--", label=f"Lyapunov bound {bound:.3g} m")
    a2.set_xlabel("t [s]")
    a2.set_ylabel("position error [m]")
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3, which="both")
    _set_title(fig, title)
    return fig, (a1, a2)


def iss_curves(df: pd.DataFrame, slope: float, intercept: float, title: str = "", converges: bool = True):
    """Empirical, Lyapunov and analytic ultimate bounds on the position error against ``V_C``;
    where the loop was not judged to converge (``converges`` False) the simulated tail errors are
    drawn as what they are, not as a bound, and no line is fitted."""
    fig, ax = _figure()
    ax.plot(df["V_C"], df["lyapunov_bound"], "s--", color="tab:red", ms=4, label="Lyapunov bound (Theorem 1)")
    ax.plot(
        df["V_C"], df["analytic_bound"], "-", color="tab:green", lw=2.2, label="analytic (frequency response)"
    )
    what = "empirical (max tail_pos_err)" if converges else "simulated tail error (not converged: no bound)"
    ax.plot(
        df["V_C"], df["empirical_bound"], "o", color="tab:blue" if converges else "tab:gray", ms=5, label=what
    )
    if converges and np.isfinite(slope):
        ax.plot(
            df["V_C"],
            slope * df["V_C"] + intercept,
            ":",
            color="tab:blue",
            label=f"fit: {slope:.3g} m per m/s {intercept:+.2g} m",
        )
    ax.set_xlabel(label("V_C"))
    ax.set_ylabel("ultimate bound on |(x_e, y_e)| [m]")
    _set_title(ax, title or "ISS: the position error's ultimate bound as the current grows")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig, ax


def regions(df: pd.DataFrame, x: str, y: str, title: str = "", tie_line: tuple | None = None):
    """The empirical convergence rate as a heatmap with the theory's regions as contours;
    counterexamples (conditions hold, a claim failed) are marked with red crosses. ``tie_line``:
    ``(k1, k2, holds)`` along the line (10) on a (k1, k2) plane, where the conditions live."""
    rate = df.pivot(index=y, columns=x, values="converge_rate").sort_index()
    xs, ys = rate.columns.to_numpy(float), rate.index.to_numpy(float)
    fig, ax = _figure((7.0, 5.2))
    mesh = ax.pcolormesh(_edges(xs), _edges(ys), rate.to_numpy(float), cmap="Greys_r", vmin=0, vmax=1)
    fig.colorbar(mesh, ax=ax).set_label("share of current-free cases that converge")
    styles = {
        "hurwitz": ("tab:blue", "-", "reduced system Hurwitz"),
        "V2_certifies": ("tab:orange", "--", "V2 certifies (V2' < 0)"),
        "conditions": ("tab:red", "-", "Theorem 1's conditions"),
    }
    handles = []
    for region, (colour, ls, name) in styles.items():
        mask = df.pivot(index=y, columns=x, values=region).sort_index().to_numpy(float)
        if 0 < mask.sum() < mask.size:  # (a region covering all or none of the plane has no edge)
            ax.contour(xs, ys, mask, levels=[0.5], colors=colour, linestyles=ls, linewidths=2)
        elif mask.sum() == mask.size:
            name += " (the whole plane)"
        elif tie_line is not None and region == "conditions":
            continue  # drawn below, on the line (10)
        else:
            name += " (nowhere)"
        handles.append(matplotlib.lines.Line2D([], [], color=colour, ls=ls, lw=2, label=name))
    if tie_line is not None:
        k1, k2, ok = tie_line
        ax.plot(k1, k2, color="tab:red", lw=1, ls=":")
        ax.plot(np.where(ok, k1, np.nan), np.where(ok, k2, np.nan), color="tab:red", lw=4)
        handles.append(
            matplotlib.lines.Line2D([], [], color="tab:red", lw=4, label="Theorem 1's conditions (on (10))")
        )
    slow = df[df["undecided_share"] > 0.5]
    if len(slow):
        ax.plot(slow[x], slow[y], ".", color="tab:purple", ms=3)
        handles.append(
            matplotlib.lines.Line2D(
                [], [], color="tab:purple", marker=".", ls="", label="too slow for the horizon"
            )
        )
    bad = df[df["counterexample"]]
    if len(bad):
        ax.plot(bad[x], bad[y], "x", color="red", ms=9, mew=2)
        handles.append(
            matplotlib.lines.Line2D([], [], color="red", marker="x", ls="", label="counterexample")
        )
    ax.set_xlabel(label(x))
    ax.set_ylabel(label(y))
    _set_title(ax, title)
    ax.legend(handles=handles, fontsize=8, loc="upper right", framealpha=0.9)
    return fig, ax


def convergence(
    histories: dict, metric: str, title: str = "", ylabel: str | None = None, dashed: tuple[str, ...] = ()
):
    """Best value found against simulations spent, one line per search method (those named in
    ``dashed`` dashed). A starting value far above the rest (more than 3 times their spread) is
    left off the axis and written at its top, so that the searches' differences stay visible."""
    fig, ax = _figure()
    starts, rest = [], []
    for name, hist in histories.items():
        if hist:
            n, best = zip(*hist, strict=True)
            line = ax.plot(n, best, "--" if name in dashed else "-", lw=2, label=name)[0]
            starts.append((n[0], best[0], line.get_color()))
            rest += [b for b in best[1:] if np.isfinite(b)]
    if rest:
        lo, hi = min(rest), max(rest)
        span = max(hi - lo, 1e-12 * max(abs(hi), 1.0))
        top = hi + 0.15 * span
        if any(np.isfinite(v) and v > hi + 3 * span for _, v, _ in starts):
            ax.set_ylim(lo - 0.1 * span, top)
            for x, v, c in starts:
                if v > top:
                    ax.annotate(
                        f"starts at {v:.4g}",
                        (x, top),
                        xytext=(6, -14),
                        textcoords="offset points",
                        color=c,
                        fontsize=8,
                        arrowprops={"arrowstyle": "->", "color": c},
                    )
    ax.set_xlabel("simulations spent")
    ax.set_ylabel(ylabel or f"best {label(metric)} found")
    _set_title(ax, title or f"worst-case search: {metric}")
    ax.grid(alpha=0.3)
    ax.legend()
    return fig, ax


def estimate_figure(result: dict, samples: pd.DataFrame, inputs: list[str], name: str = ""):
    """A rare-event estimate at a glance: the cross-entropy levels per iteration against the
    threshold (left) and where the final draws and their failures lie in the first two random
    inputs (right; one input: against the metric)."""
    metric, threshold = result["metric"], result["threshold"]
    fig, (a1, a2) = _figure((11, 4.4), ncols=2)
    levels = [it["level"] for it in result.get("iterations", [])]
    if levels:
        a1.plot(range(1, len(levels) + 1), levels, "o-", label="level (elite quantile)")
        a1.set_xlabel("cross-entropy iteration")
        a1.set_xticks(range(1, len(levels) + 1))
        a1.axhline(threshold, color="tab:red", ls="--", label=f"threshold {threshold:g}")
        a1.set_ylabel(label(metric))
    else:  # plain Monte Carlo: the metric's distribution over the draws
        values = samples[metric].to_numpy()
        a1.hist(values[np.isfinite(values)], bins=50, color="0.6", log=True, label="draws")
        a1.axvline(threshold, color="tab:red", ls="--", label=f"threshold {threshold:g}")
        a1.set_xlabel(label(metric))
        a1.set_ylabel("draws (log scale)")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    fail = samples[metric].to_numpy() > threshold
    xs = samples[inputs[0]].to_numpy()
    ys = samples[inputs[1]].to_numpy() if len(inputs) > 1 else samples[metric].to_numpy()
    a2.plot(xs[~fail], ys[~fail], ".", color="0.6", ms=3, label="final draws")
    a2.plot(xs[fail], ys[fail], ".", color="tab:red", ms=4, label=f"failures ({int(fail.sum()):,})")
    a2.set_xlabel(label(inputs[0]))
    a2.set_ylabel(label(inputs[1] if len(inputs) > 1 else metric))
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3)
    p = result["p"]
    head = f"{name}: P({metric} > {threshold:g}), {result['method']}, {result['n_simulations']:,} simulations"
    if result["degenerate"]:
        head += f"\ndegenerate: {result['degenerate']}"
    else:
        head += f"\np = {p:.3g}, 95% [{result['ci_low']:.3g}, {result['ci_high']:.3g}] ({result['interval']})"
    _set_title(fig, head)
    return fig, (a1, a2)


def tune_comparison(table: pd.DataFrame, objective: str, title: str = ""):
    """Designs side by side on a fresh sample: the objective's statistic and what the designs
    trade off (mean peak surge force and energy, median settling time, success rate), each a point
    with its interval as an error bar (an open upper end, e.g. of a maximum, drawn as an arrow);
    the trade-offs' axes start at zero."""
    panels = (
        ("objective", objective),
        ("mean peak_F_u", f"mean {label('peak_F_u')}"),
        ("mean energy", f"mean {label('energy')}"),
        ("median settling_time", f"median {label('settling_time')}"),
        ("success_rate", "success rate"),
    )
    fig, axes = _figure((15, 4.2), ncols=len(panels))
    names = list(table["design"])
    theorem = list(table["theorem 1"]) if "theorem 1" in table else ["n/a"] * len(names)
    ticks = [
        n if t == "n/a" else f"{n}\nThm 1 {'holds' if t == 'holds' else 'fails'}"
        for n, t in zip(names, theorem, strict=True)
    ]
    colors = ["0.45", "tab:blue", "tab:red", "tab:green", "tab:purple"]
    for ax, (what, ylabel) in zip(axes, panels, strict=True):
        v = table[f"{what} value"].to_numpy(float)
        lo = table[f"{what} ci_low"].to_numpy(float)
        hi = table[f"{what} ci_high"].to_numpy(float)
        for i in range(len(names)):
            c = colors[i % len(colors)]
            if not np.isfinite(v[i]):
                ax.text(i, 0.5, "inf", ha="center", transform=ax.get_xaxis_transform(), color=c)
                continue
            top = hi[i] if np.isfinite(hi[i]) else v[i]
            bottom = lo[i] if np.isfinite(lo[i]) else v[i]
            ax.errorbar(
                [i], [v[i]], yerr=[[v[i] - bottom], [top - v[i]]], fmt="o", color=c, capsize=6, lw=1.6
            )
            if np.isinf(hi[i]):
                ax.annotate(
                    "",
                    (i, 1.0),
                    (i, v[i]),
                    xycoords=("data", "axes fraction"),
                    textcoords="data",
                    arrowprops={"arrowstyle": "->", "color": c},
                )
        ax.set_xticks(range(len(names)), ticks, fontsize=8)
        ax.set_xlim(-0.5, len(names) - 0.5)
        if what != "objective":  # a trade-off read against zero, not against its own spread
            tops = np.where(np.isfinite(hi), hi, v)
            top = np.nanmax(np.where(np.isfinite(tops), tops, np.nan)) if np.isfinite(tops).any() else 1.0
            ax.set_ylim(0, 1.05 if what == "success_rate" else 1.12 * top if top > 0 else 1.0)
        _set_title(ax, ylabel)
        ax.grid(axis="y", alpha=0.3)
    _set_title(fig, title or "designs on a fresh sample (points: value; error bars: 95% intervals)")
    return fig, axes


def tube(
    t: np.ndarray,
    bound: np.ndarray,
    envelope: np.ndarray,
    samples: np.ndarray,
    worst: np.ndarray,
    tail: float,
    lyapunov: float,
    title: str = "",
):
    """A certified tube: the bound on ``|(x_e, y_e)|`` over time, with the largest of the sampled
    trajectories at each step, a few of them, and the worst case found.

    Args:
        t: times (n,); bound, envelope: the certified bound and the samples' largest (n,);
        samples: a few sampled trajectories (n, m); worst: the worst case found (n,);
        tail: the tail window [s]; lyapunov: Theorem 1's ultimate bound [m] (drawn over the tail).
    """
    fig, axes = _figure((10.0, 4.4), ncols=2)
    for ax, log in zip(axes, (False, True), strict=True):
        ax.plot(t, samples, color="0.7", lw=0.6)
        ax.plot([], [], color="0.7", lw=0.6, label="sampled trajectories")
        ax.plot(t, envelope, color="tab:blue", lw=1.2, label="largest of the samples at each step")
        ax.plot(t, worst, color="tab:orange", lw=1.2, ls="--", label="worst case found (gradient search)")
        ax.plot(t, bound, color="black", lw=1.8, label="certified bound")
        t0 = t[-1] - tail
        ax.axvspan(t0, t[-1], color="tab:green", alpha=0.08, label=f"tail window ({tail:.3g} s)")
        if np.isfinite(lyapunov):
            ax.plot(
                [t0, t[-1]], [lyapunov] * 2, color="tab:red", ls=":", lw=1.5, label="Lyapunov bound (Thm 1)"
            )
        ax.set_xlabel("t [s]")
        ax.set_ylabel("|(x_e, y_e)| [m]")
        ax.set_xlim(t[0], t[-1])
        ax.grid(alpha=0.3)
        if log:
            ax.set_yscale("log")
            ax.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
            ax.yaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
            ax.set_ylim(max(1e-3, 0.3 * float(np.min(envelope[t >= t0]))), None)
            _set_title(ax, "log scale", 9)
        else:
            ax.set_ylim(0, None)
            ax.legend(fontsize=7)
    _set_title(fig, title or "certified error tube", 10)
    return fig, axes


def sandwich(df: pd.DataFrame, title: str = "", goal: float = 1.15):
    """Worst case found <= certified bound <= Lyapunov bound across the current's speed, with the
    analytic asymptotic gain (columns ``V_C, found, certified, lyapunov, analytic``), and each
    bound's ratio to the worst case found."""
    fig, (ax, rx) = _figure((10.0, 4.4), ncols=2)
    ax.plot(df["V_C"], df["lyapunov"], "s--", color="tab:red", ms=4, label="Lyapunov bound (Theorem 1)")
    ax.plot(df["V_C"], df["certified"], "o-", color="black", ms=5, label="certified bound (this tube)")
    ax.plot(
        df["V_C"], df["found"], "^", color="tab:orange", ms=6, label="worst case found (samples + gradient)"
    )
    ax.plot(df["V_C"], df["analytic"], ":", color="tab:green", lw=2, label="analytic asymptotic gain x V_C")
    ax.set_xlabel(label("V_C"))
    ax.set_ylabel("ultimate bound on |(x_e, y_e)| [m]")
    ax.set_ylim(0, None)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _set_title(ax, "found <= certified <= Lyapunov")
    found = df["found"].where(df["found"] > 0)
    rx.plot(df["V_C"], df["lyapunov"] / found, "s--", color="tab:red", ms=4, label="Lyapunov / found")
    rx.plot(df["V_C"], df["certified"] / found, "o-", color="black", ms=5, label="certified / found")
    rx.axhline(goal, color="0.4", ls=":", lw=1, label=f"goal: certified within {goal:g}x")
    rx.axhline(1.0, color="0.6", lw=0.8)
    rx.set_yscale("log")
    rx.yaxis.set_major_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
    rx.yaxis.set_minor_formatter(matplotlib.ticker.FormatStrFormatter("%g"))
    rx.set_xlabel(label("V_C"))
    rx.set_ylabel("ratio to the worst case found")
    rx.grid(alpha=0.3, which="both")
    rx.legend(fontsize=8)
    _set_title(rx, "how far above the worst case found")
    if title:
        _set_title(fig, title, 10)
    return fig, (ax, rx)
