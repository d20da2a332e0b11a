"""Huge sweeps: cases computed per chunk (never a table of all of them), results written as a
partitioned Parquet dataset and read out of core by the figures, the worst cases and the summary."""

import json
import tomllib
from collections import namedtuple

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from auvjax.sim.store import Results
from auvjax.studies import figures, guard, sweep, table
from auvjax.studies import spec as spec_mod
from auvjax.studies.table import results_table
from auvjax.systems.schema import InvalidInput
from auvjax.viz import report

COMPARED = """
[sim]
t_final = 40.0
dt = 0.1
tail = 10.0
guard_samples = 4
worst_trajectories = 1
[grid]
V_C = { values = [0.0, 0.3] }
controller = { values = ["yang-li-2016", "ilos"] }
k1 = { values = [1.0, 2.0] }
[random]
samples = 5
seed = 7
psi0 = { uniform = [-1.0, 1.0] }
x0 = { normal = [0.0, 2.0] }
"""


def parse(text):
    return spec_mod.parse(tomllib.loads(text))


def old_draw_ids(spec):
    """The draw index of every case, as written before cases were streamed (a reference)."""
    sizes = [len(a.values) for a in spec.grid] + [spec.samples]
    index = np.indices(sizes).reshape(len(sizes), -1)
    keep = [j for j, a in enumerate(spec.grid) if a.name != "controller"] + [len(spec.grid)]
    return np.ravel_multi_index(tuple(index[keep]), tuple(sizes[j] for j in keep))


def test_any_rows_of_a_spec_are_those_of_its_whole_table():
    spec = parse(COMPARED)
    source = spec_mod.SpecCases(spec)
    whole = spec_mod.cases(spec)
    assert source.n == len(whole) == 40
    np.testing.assert_array_equal(source.draw_ids(np.arange(40)), old_draw_ids(spec))
    rows = np.random.default_rng(0).permutation(40)[:13]
    pd.testing.assert_frame_equal(source.take(rows), whole.iloc[rows].reset_index(drop=True))
    for label in ("yang-li-2016", "ilos"):  # a controller's k-th to m-th cases, by arithmetic
        mine = np.flatnonzero(whole["controller"] == label)
        np.testing.assert_array_equal(source.rows(label, 3, 17), mine[3:17])
        assert source.count(label) == len(mine)
    # cases that differ only in their controller share their draws
    a, b = (whole[whole["controller"] == c].reset_index(drop=True) for c in ("yang-li-2016", "ilos"))
    pd.testing.assert_series_equal(a["psi0"], b["psi0"])


def test_draws_across_blocks_are_chunking_free_and_distributed_as_stated():
    n = spec_mod.DRAW_BLOCK + 5000
    draws = "V_C = { uniform = [0.2, 0.6] }\nx0 = { normal = [1.0, 2.0] }\n"
    spec = parse(f"[random]\nsamples = {n}\nseed = 3\n{draws}")
    source = spec_mod.SpecCases(spec)
    whole = source.take(np.arange(n))
    edge = np.arange(spec_mod.DRAW_BLOCK - 7, spec_mod.DRAW_BLOCK + 7)
    pd.testing.assert_frame_equal(
        spec_mod.SpecCases(spec).take(edge), whole.iloc[edge].reset_index(drop=True)
    )
    v, x = whole["V_C"].to_numpy(), whole["x0"].to_numpy()
    assert v.min() >= 0.2 and v.max() < 0.6
    se = 0.4 / np.sqrt(12 * n)  # the standard error of the mean of uniform draws
    assert abs(v.mean() - 0.4) < 5 * se
    assert abs(x.mean() - 1.0) < 5 * 2.0 / np.sqrt(n) and abs(x.std() - 2.0) < 0.05
    # the two blocks are different streams
    assert not np.array_equal(v[:5000], v[spec_mod.DRAW_BLOCK :])
    other = spec_mod.SpecCases(parse("[random]\nsamples = 10\nseed = 4\nV_C = { uniform = [0.2, 0.6] }\n"))
    assert not np.allclose(other.take(np.arange(10))["V_C"], v[:10])


def test_a_bad_draw_is_refused_naming_its_distribution():
    text = "[random]\nsamples = 500\nseed = 1\nm11 = { normal = [10.0, 8.0] }\n"
    with pytest.raises(InvalidInput, match=r"m11.*drawn from normal \[10.0, 8.0\]"):
        parse(text)


PLOTS = """
[[plot]]
kind = "heatmap"
x = "V_C"
y = "k1"
metric = "tail_pos_err"
reduce = "max"
bound_contour = true
[[plot]]
kind = "line"
x = "V_C"
metric = "tail_pos_err"
reduce = "quantile"
q = 0.9
[[plot]]
kind = "line"
x = "k1"
metric = "success"
reduce = "mean"
[[plot]]
kind = "heatmap"
x = "k1"
y = "V_C"
metric = "peak_F_u"
reduce = "median"
[[plot]]
kind = "line"
x = "V_C"
metric = "final_pos_err"
reduce = "min"
"""


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    """The same sweep written as one results.parquet and as a dataset (a tiny single-table limit)."""
    spec = parse(COMPARED + PLOTS)
    root = tmp_path_factory.mktemp("streaming")
    single = sweep.run_sweep(spec, root / "single", chunk=8, progress=False)
    limit, sweep.SINGLE_TABLE_MAX = sweep.SINGLE_TABLE_MAX, 10
    try:
        dataset = sweep.run_sweep(spec, root / "dataset", chunk=8, progress=False)
        resumed = sweep.run_sweep(spec, root / "dataset", chunk=8, progress=False, resume=True)
    finally:
        sweep.SINGLE_TABLE_MAX = limit
    Run = namedtuple("Run", "spec root single dataset resumed")
    return Run(spec, root, single, dataset, resumed)


def test_a_big_sweeps_table_is_a_dataset_equal_to_the_one_file_table(both):
    single, dataset = both.root / "single", both.root / "dataset"
    assert not (single / "results").exists() and both.single["results"] == "results.parquet"
    assert not (dataset / "results.parquet").exists() and both.dataset["results"] == "results/"
    parts = sorted((dataset / "results").glob("part-*.parquet"))
    assert len(parts) == both.dataset["n_chunks"] == 6  # 20 cases of each controller in chunks of 8
    table = pd.read_parquet(single / "results.parquet")
    pd.testing.assert_frame_equal(Results.in_folder(dataset).read(), table)
    plain = pd.read_parquet(dataset / "results").sort_values("case").reset_index(drop=True)
    pd.testing.assert_frame_equal(plain, table)  # as the README says to read it
    # a dataset's parts are the table kept: compressed, with the column statistics that filtered
    # reads skip row groups by (a one-file sweep's parts, read once and deleted, have neither)
    meta = pq.ParquetFile(parts[0]).metadata.row_group(0)
    columns = [meta.column(i) for i in range(meta.num_columns)]
    tail = next(c for c in columns if c.path_in_schema == "tail_pos_err")
    assert tail.compression == "SNAPPY" and tail.statistics is not None and tail.statistics.has_min_max
    assert pq.ParquetFile(single / "results.parquet").metadata.row_group(0).column(0).compression == "SNAPPY"
    # the engine's own table of the whole spec, in memory, in the same chunks (float32 rounding
    # depends on the compiled chunk's shape): the same rows
    whole = spec_mod.cases(both.spec)
    metrics, _ = sweep.engine.run(whole, {}, both.spec.sim, both.spec.engine_system(), chunk=8)
    expect = results_table(both.spec, spec_mod.cases(both.spec), metrics)
    pd.testing.assert_frame_equal(table, expect)
    for key in ("status_counts", "success_rate", "accuracy_guard", "figures", "worst_trajectories"):
        assert both.dataset[key] == both.single[key], key
    pd.testing.assert_frame_equal(
        pd.read_parquet(dataset / "worst.parquet"), pd.read_parquet(single / "worst.parquet")
    )
    assert both.resumed["chunks_resumed"] == both.resumed["n_chunks"]  # nothing recomputed
    # a plain rerun would delete a finished dataset before recomputing it: refused
    limit, sweep.SINGLE_TABLE_MAX = sweep.SINGLE_TABLE_MAX, 10
    try:
        with pytest.raises(InvalidInput, match="holds the results of a finished sweep .* overwrite=True"):
            sweep.run_sweep(both.spec, dataset, chunk=8, progress=False)
    finally:
        sweep.SINGLE_TABLE_MAX = limit
    assert len(list((dataset / "results").glob("part-*.parquet"))) == 6


def test_figures_read_in_batches_equal_those_of_the_whole_table(both, tmp_path):
    single = both.root / "single"
    whole = pd.read_parquet(single / "results.parquet")
    for plot in both.spec.plots:
        expect = pd.read_csv(single / f"{plot.stem}.csv")
        got = pd.read_csv(both.root / "dataset" / f"{plot.stem}.csv")
        pd.testing.assert_frame_equal(got, expect)
    # batches of 7 rows: every reduction merged across batches, against pandas on the whole table,
    # also with infinite values planted (a diverged case's metrics are inf)
    source = spec_mod.SpecCases(both.spec)
    infinite = whole.copy()
    for m in ("tail_pos_err", "peak_F_u", "final_pos_err"):
        infinite.loc[[0, 1, 2, 3, 10, 11, 12, 13, 14, 20], m] = np.inf
    infinite.to_parquet(tmp_path / "infinite.parquet")
    for whole_table, results in (
        (whole, Results.in_folder(single)),
        (infinite, Results([tmp_path / "infinite.parquet"])),
    ):
        for plot in both.spec.plots:
            keys = [plot.x, plot.y] if plot.kind == "heatmap" else [plot.x]
            keys.append("controller")
            shown = whole_table[figures.plotted_rows(both.spec, plot, spec_mod.cases(both.spec))]
            expect = figures.reduce(shown, keys, plot)
            values, n, contour = figures.plot_values(both.spec, plot, results, source, keys, 7)
            assert n == len(shown) and list(values.index) == list(expect.index)
            np.testing.assert_allclose(values.to_numpy(), expect.to_numpy(), rtol=1e-12)
            assert not values.isna().any() and (contour is not None) == plot.bound_contour
    assert np.isinf(
        figures.plot_values(both.spec, both.spec.plots[1], results, source, ["V_C", "controller"])[0]
    ).any()
    # the bound contour, merged across batches: one cell's cases planted above the bound
    plot = both.spec.plots[0]
    keys = [plot.x, plot.y, "controller"]
    planted = whole.copy()
    planted.loc[:2, "tail_pos_err"] = 100.0  # cases 0-2: V_C = 0, the paper's law, k1 = 1
    planted.to_parquet(tmp_path / "planted.parquet")
    _, _, contour = figures.plot_values(
        both.spec, plot, Results([tmp_path / "planted.parquet"]), source, keys, 7
    )
    shown = planted[figures.plotted_rows(both.spec, plot, spec_mod.cases(both.spec))]
    over = table.exceeds_nominal_bound(both.spec, shown).groupby([shown[b] for b in keys]).any()
    pd.testing.assert_series_equal(contour, over, check_names=False)
    assert contour.to_dict() == {**dict.fromkeys(contour.index, False), (0.0, 1.0, "yang-li-2016"): True}


def test_a_quantile_among_infinite_values_is_infinite():
    grouped = pd.Series([1.0, np.inf, np.inf, np.inf, 2.0, 3.0]).groupby([0, 0, 0, 0, 1, 1])
    with np.errstate(invalid="ignore"):
        assert np.isnan(pd.Series([1.0, np.inf, np.inf, np.inf]).quantile(0.5))  # pandas
    assert figures.quantile(grouped, 0.5).tolist() == [np.inf, 2.5]
    assert figures.quantile(pd.Series([1.0, np.inf, np.inf, np.inf]), 0.5) == np.inf
    assert figures.quantile(pd.Series([1.0, 2.0, np.inf, np.nan]), 0.25) == 1.5  # NaN skipped


def test_the_worst_cases_read_in_batches_are_those_of_the_whole_table(both):
    whole = pd.read_parquet(both.root / "single" / "results.parquet")
    got = table.worst_rows(Results.in_folder(both.root / "dataset"), 9, rows=4)
    pd.testing.assert_frame_equal(got, table.worst_cases(whole, 9).reset_index(drop=True))
    counts, rate = table.summary(Results.in_folder(both.root / "dataset"), rows=3)
    assert counts == whole["status"].value_counts().to_dict() and rate == whole["success"].mean()


def test_what_a_sweep_gathers_from_its_chunks_is_what_reading_its_table_back_gives(both):
    """A sweep keeps its worst rows, status counts and the guard sample's rows as its chunks
    finish; a resumed one (whose reused chunks it never saw) reads them back from the table."""
    single, dataset, s = both.root / "single", both.root / "dataset", both.spec
    whole = pd.read_parquet(single / "results.parquet")
    worst = pd.read_parquet(single / "worst.parquet")
    pd.testing.assert_frame_equal(worst, table.worst_cases(whole, len(worst)).reset_index(drop=True))
    assert len(worst) == table.WORST_SAVED < len(whole)
    assert both.single["status_counts"] == whole["status"].value_counts().to_dict()
    assert both.single["success_rate"] == whole["success"].mean()
    guarded = guard.accuracy_guard(
        spec_mod.SpecCases(s), s.base, s.sim, whole, s.engine_system(),
        samples=s.guard_samples, seed=s.seed, rtol=s.guard_rtol, atol=s.guard_atol,
    )  # fmt: skip
    assert both.single["accuracy_guard"] == guarded
    assert both.resumed["chunks_resumed"] == both.resumed["n_chunks"]  # nothing seen: read back
    for key in ("status_counts", "success_rate", "accuracy_guard", "worst_trajectories"):
        assert both.resumed[key] == both.single[key], key
    pd.testing.assert_frame_equal(pd.read_parquet(dataset / "worst.parquet"), worst)


def test_a_report_of_a_dataset_sweep_needs_no_table_in_memory(both):
    page = report.build(both.root / "dataset")
    assert "worst cases" in page.lower() and json.loads((both.root / "dataset" / "metadata.json").read_text())


def test_a_sweep_that_would_not_fit_on_the_disk_is_refused(monkeypatch, tmp_path):
    Usage = namedtuple("Usage", "total used free")
    monkeypatch.setattr("shutil.disk_usage", lambda path: Usage(10**9, 10**9 - 1000, 1000))
    with pytest.raises(InvalidInput, match=r"may take up to .* GiB .* free; write elsewhere"):
        sweep.run_sweep(parse(COMPARED), tmp_path / "o", progress=False)


def test_a_one_file_table_needs_the_disk_for_its_parts_and_the_joined_file(monkeypatch, tmp_path):
    spec = parse(COMPARED)
    one_copy = sweep.ROW_BYTES_PER_COLUMN * sweep._columns(spec) * spec.n_cases
    Usage = namedtuple("Usage", "total used free")
    monkeypatch.setattr("shutil.disk_usage", lambda path: Usage(10**9, 0, one_copy * 3 // 2))
    with pytest.raises(InvalidInput, match="may take up to"):
        sweep.check_disk(spec, tmp_path)  # one file: parts and joined table side by side
    monkeypatch.setattr(sweep, "SINGLE_TABLE_MAX", spec.n_cases - 1)
    sweep.check_disk(spec, tmp_path)  # a dataset: its parts only


def test_a_sweep_with_nothing_varying_is_one_case(tmp_path):
    spec = parse("[sim]\nt_final = 2.0\ndt = 0.1\nguard_samples = 1\n")
    assert len(spec_mod.SpecCases(spec).take([0])) == 1  # a row even without columns
    meta = sweep.run_sweep(spec, tmp_path / "o", progress=False)
    assert meta["n_cases"] == 1 and meta["accuracy_guard"]["samples"] == 1
    assert len(pd.read_parquet(tmp_path / "o" / "results.parquet")) == 1


def test_a_sweep_draws_each_chunks_inputs_once(monkeypatch, tmp_path):
    """A chunk's inputs are asked for by its kernel, then (after the next chunk's) by its table,
    with the guard's background thread drawing its sample in between: drawn once, reused after."""
    drawn = []
    draw = spec_mod.SpecCases.random_columns

    def counted(self, rows):
        drawn.append(tuple(np.asarray(rows).tolist()))
        return draw(self, rows)

    monkeypatch.setattr(spec_mod.SpecCases, "random_columns", counted)
    spec = parse(COMPARED)
    meta = sweep.run_sweep(spec, tmp_path / "o", chunk=8, progress=False)
    source = spec_mod.SpecCases(spec)
    chunks = [
        tuple(source.rows(label, start, min(start + 8, source.count(label))).tolist())
        for label in source.labels
        for start in range(0, source.count(label), 8)
    ]
    assert len(chunks) == meta["n_chunks"] == 6
    assert [drawn.count(c) for c in chunks] == [1] * len(chunks), drawn
    table = pd.read_parquet(tmp_path / "o" / "results.parquet")
    drawn_inputs = ["psi0", "x0", "V_C"]  # ones every compared controller takes (others are NaN)
    pd.testing.assert_frame_equal(  # and the table's inputs are still the cases'
        table[drawn_inputs], source.take(table["case"].to_numpy())[drawn_inputs]
    )
