"""Plot functions draw the paper's figures from a table and return (fig, ax)."""

import matplotlib.pyplot as plt
import pytest

from auvjax.studies import paper
from auvjax.viz import plots


@pytest.fixture(scope="module")
def df():
    return paper.timeseries(paper.run(dt=0.05, t_final=10.0))


@pytest.mark.parametrize("name", list(plots.PAPER_FIGURES))
def test_paper_figures_have_labelled_axes_and_legends(df, name, tmp_path):
    fig, ax = plots.PAPER_FIGURES[name](df)
    assert "[m]" in ax.get_xlabel() or "[s]" in ax.get_xlabel()
    assert ax.get_ylabel() and ax.get_title()
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert len(labels) >= 2 and all("[" in lab or "(" in lab or lab == "start" for lab in labels)
    plots.save(fig, tmp_path / name)
    assert (tmp_path / name).stat().st_size > 5_000
    assert not plt.get_fignums()
