"""Plot functions draw the paper's figures from a table and return (fig, ax)."""

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from auvjax.studies import paper
from auvjax.viz import plots


@pytest.fixture(scope="module")
def df():
    return paper.timeseries(paper.scenario(dt=0.05, t_final=10.0))


@pytest.mark.parametrize("name", list(plots.PAPER_FIGURES))
def test_paper_figures_have_labelled_axes_and_legends(df, name, tmp_path):
    fig, ax = plots.PAPER_FIGURES[name](df)
    assert "[m]" in ax.get_xlabel() or "[s]" in ax.get_xlabel()
    assert ax.get_ylabel() and ax.get_title()
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert len(labels) >= 2 and all("[" in lab or "(" in lab or lab in ("start", "end") for lab in labels)
    plots.save(fig, tmp_path / name)
    assert (tmp_path / name).stat().st_size > 5_000
    assert not plt.get_fignums()


LONG = (
    "a title far longer than any figure is wide, with a vehicle line m11=50, m22=31.43, m33=30, "
    "d11=30, d22=262, d33=80, u_d=5 and a horizon note: max over the last 62.8 s of 175 s\n"
    "and a second line that is long as well, naming every input of the case and its controller"
)


def grid_values(x, xs, y, ys, fill=lambda i, j: float(i + j), by=None):
    index = pd.MultiIndex.from_product(
        [xs, ys] + ([by[1]] if by else []), names=[x, y] + ([by[0]] if by else [])
    )
    return pd.Series(
        [fill(*ij[:2]) for ij in np.ndindex(len(xs), len(ys), *([len(by[1])] if by else []))], index
    )


def drawn(fig):
    """Render with Agg (as `save` does) and return the renderer, so extents are final."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return canvas.get_renderer()


def figures_with_long_titles():
    v = grid_values("k1", [0.5, 1.0, 2.0], "V_C", [0.0, 0.1])
    cases = pd.DataFrame(
        {
            "t": [0.0, 1.0],
            "x": [0, 1],
            "y": [0, 1],
            "x_d": [0, 1],
            "y_d": [1, 1],
            "x_e": [1, 0.5],
            "y_e": [0, 0.1],
        }
    )
    iss = pd.DataFrame(
        {"V_C": [0, 1.0], "empirical_bound": [0, 1], "lyapunov_bound": [0, 3], "analytic_bound": [0, 1]}
    )
    yield plots.heatmap(v, "k1", "V_C", "tail_pos_err", "max", 4, title=LONG)[0]
    two = grid_values("k1", [0.5, 1.0], "V_C", [0.0, 0.1], by=("controller", ["yang-li-2016", "ilos"]))
    yield plots.heatmap(two, "k1", "V_C", "tail_pos_err", "max", 4, title=LONG, by="controller")[0]
    yield plots.line(v.xs(0.0, level="V_C"), "k1", "tail_pos_err", "max", 4, title=LONG)[0]
    yield plots.case_figure(cases, LONG, bound=1.0)[0]
    yield plots.iss_curves(iss, 1.0, 0.0, title=LONG)[0]
    yield plots.convergence({"gradient": [(1, 0.5), (2, 0.7)]}, "tail_pos_err", title=LONG)[0]


def test_no_title_is_cut():
    for fig in figures_with_long_titles():
        renderer = drawn(fig)
        box = fig.bbox
        titles = [fig._suptitle] if fig._suptitle is not None else []
        titles += [t for ax in fig.axes for t in (ax.title, ax._left_title, ax._right_title)]
        assert any(LONG.split()[0] in t.get_text() for t in titles)
        for t in titles:
            if t.get_text():
                ext = t.get_window_extent(renderer)
                assert box.x0 - 0.5 <= ext.x0 and ext.x1 <= box.x1 + 0.5, (t.get_text()[:40], ext, box)
                assert ext.y1 <= box.y1 + 0.5
        # the words are all there, only wrapped
        assert any(
            " ".join(t.get_text().split()) == " ".join(LONG.split()) or LONG.split()[-1] in t.get_text()
            for t in titles
        )


def test_axes_of_log_spaced_values_spanning_decades_are_log_and_linspace_ones_are_not():
    logspaced = list(np.geomspace(50.0, 2000.0, 6))
    fig, ax = plots.heatmap(
        grid_values("k1", list(np.linspace(0.25, 3.0, 5)), "F_u_max", logspaced),
        "k1",
        "F_u_max",
        "tail_pos_err",
        "max",
        1,
    )
    drawn(fig)
    assert ax.get_yscale() == "log" and ax.get_xscale() == "linear"  # k1 spans a decade, evenly
    assert [t.get_text() for t in ax.get_yticklabels()] == ["50", "105", "219", "457", "956", "2000"]
    fig, ax = plots.line(
        pd.Series([1.0, 2.0, 3.0], pd.Index([1e-3, 1e-2, 1e-1], name="dt")), "dt", "tail_pos_err", "max", 1
    )
    assert ax.get_xscale() == "log"


def test_a_linear_axis_of_few_values_has_them_as_its_ticks_and_a_crowded_one_does_not():
    def ticks(values, axis):
        fig, ax = plots.heatmap(values, "V_C", "F_r_max", "tail_pos_err", "max", 1)
        drawn(fig)
        a = ax.xaxis if axis == "x" else ax.yaxis
        low, high = sorted(a.get_view_interval())
        shown = [t for t in a.get_major_ticks() if low <= t.get_loc() <= high]  # (drawn)
        return [t.label1.get_text().replace("\N{MINUS SIGN}", "-") for t in shown]

    # two uneven torque limits: automatic ticks ran from -10 to 55 (the end cells reach half-way)
    assert ticks(grid_values("V_C", [0.0, 0.3, 0.6], "F_r_max", [5.0, 40.0]), "y") == ["5", "40"]
    assert ticks(grid_values("V_C", [0.0, 0.3, 0.6], "F_r_max", [5.0, 40.0]), "x") == ["0", "0.3", "0.6"]
    # a fine linspace keeps automatic ticks (64 labels would overlap), none outside the grid
    fine = ticks(grid_values("V_C", list(np.linspace(0.0, 1.0, 64)), "F_r_max", [5.0, 40.0]), "x")
    assert len(fine) < 12 and not any(t.startswith("-") for t in fine)
    # crowded values (0, 1, 2 beside 100) too
    crowded = ticks(grid_values("V_C", [0.0, 1.0, 2.0, 100.0], "F_r_max", [5.0, 40.0]), "x")
    assert crowded != ["0", "1", "2", "100"] and not any(t.startswith("-") for t in crowded)


def test_an_unlimited_limit_is_written_as_such_on_its_axis():
    values = grid_values("k1", [1.0, 2.0], "F_u_max", [400.0, np.inf])
    fig, ax = plots.heatmap(values, "k1", "F_u_max", "tail_pos_err", "max", 1)
    drawn(fig)
    assert [t.get_text() for t in ax.get_yticklabels()] == ["400", "unlimited"]
    fig, ax = plots.heatmap(
        grid_values("k1", [1.0, np.inf], "V_C", [0.0, 0.1]), "k1", "V_C", "tail_pos_err", "max", 1
    )
    drawn(fig)
    assert [t.get_text() for t in ax.get_xticklabels()] == ["1", "inf"]  # not a limit: inf


def test_inf_and_nan_cells_are_counted_and_explained_in_the_note():
    special = {(0, 0): np.inf, (1, 1): np.inf, (2, 0): np.nan}
    values = grid_values(
        "k1", [0.5, 1.0, 2.0], "V_C", [0.0, 0.1], fill=lambda i, j: special.get((i, j), 1.0 + i)
    )
    fig, ax = plots.heatmap(values, "k1", "V_C", "settling_time", "max", 4)
    note = fig._suptitle.get_text().replace("\n", " ")
    assert "black: 2 cells inf (never settled within settle_tol, or not ok in the cell)" in note
    assert "grey: 1 cells NaN" in note
    # the inf cells are black, the NaN cell grey: read the colours back from the rendered image
    drawn(fig)
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    h = image.shape[0]

    def colour_at(xv, yv):
        px, py = ax.transData.transform((xv, yv))
        return image[int(h - py) - 25, int(px)]  # above the value written in the cell

    assert (colour_at(0.5, 0.0) < 10).all() and (colour_at(1.0, 0.1) < 10).all()
    assert (np.abs(colour_at(2.0, 0.0) - 204) <= 2).all()  # 0.8 grey
    fig, _ = plots.heatmap(values.fillna(1.0), "k1", "V_C", "tail_pos_err", "max", 4)
    assert "diverged or non-finite" in fig._suptitle.get_text() and "NaN" not in fig._suptitle.get_text()


def test_a_line_of_infinite_values_says_so():
    values = pd.Series(
        [np.inf] * 3 + [1.0, np.inf, 2.0],
        pd.MultiIndex.from_product([["ilos", "yang-li-2016"], [0.0, 0.1, 0.2]], names=["controller", "V_C"]),
    )
    fig, ax = plots.line(values, "V_C", "tail_pos_err", "max", 8, by="controller")
    words = " ".join(t.get_text() for t in ax.texts)
    assert "controller = ilos: all 3 points inf" in words and "diverged or non-finite" in words
    drawn_lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert "controller = ilos" not in drawn_lines  # no markers at an arbitrary level
    assert drawn_lines["controller = yang-li-2016"].get_ydata().tolist() == [1.0, 2.0]
    fig, ax = plots.line(
        pd.Series([np.inf, np.inf], pd.Index([0.0, 0.1], name="V_C")), "V_C", "tail_pos_err", "max", 8
    )
    assert "all 2 points inf" in " ".join(t.get_text() for t in ax.texts) and not ax.get_lines()


def test_a_wrapped_title_keeps_each_number_with_the_word_after_it():
    text = "ten_million: 10,000,000 cases: current speed x direction, random initial poses, 10 s"
    for width in np.linspace(1.0, 8.0, 57):  # every break the width allows
        lines = plots._wrap(text, width, 9).split("\n")
        assert " ".join(lines) == text  # every word, in order, the spaces plain
        assert not any(line.split()[-1][-1].isdigit() for line in lines[:-1]), lines
    assert plots._wrap(text, 0.95 * 6.4, 9).endswith("poses,\n10 s")  # the sweep's heatmap, as drawn


def test_the_subtitle_promises_bars_only_where_some_are_drawn():
    """An interval that could not be formed (too few cases for an order-statistics bound: inf)
    draws no bar, and the subtitle says so instead of promising bars."""
    idx = pd.Index([0.0, 0.1], name="V_C")
    values = pd.Series([1.0, 2.0], idx)
    note = "95% distribution-free (order statistics) interval"
    none = pd.DataFrame({"ci_low": [-np.inf, 1.0], "ci_high": [np.inf, np.inf]}, index=idx)
    fig, ax = plots.line(values, "V_C", "tail_pos_err", "median", 2, ci=none, ci_note=note)
    assert f"no bars: too few cases per point for a {note}" in ax.get_title().replace("\n", " ")
    some = pd.DataFrame({"ci_low": [0.5, 1.0], "ci_high": [1.5, np.inf]}, index=idx)
    fig, ax = plots.line(values, "V_C", "tail_pos_err", "median", 2, ci=some, ci_note=note)
    title = ax.get_title().replace("\n", " ")
    assert f"bars: {note}" in title and "no bars" not in title
