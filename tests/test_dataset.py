"""A sweep's results as an xarray dataset (auvjax.open_sweep, auvjax export): on a tiny sweep run
here, every value of every variable equals the parquet table's row of its case exactly, the
dimensions are the grid axes and sample with the text-valued axis as strings, dask-backed reading
and the netCDF round trip change no value, an interrupted sweep reads as its finished chunks and
its resumed one as the whole table, and a missing extra is one line naming it."""

import contextlib
import io
import shutil
import sys

import numpy as np
import pandas as pd
import pytest
from conftest import require, require_module

import auvjax
from auvjax.sim import kernels
from auvjax.sim.integrate import METRIC_NAMES
from auvjax.sim.store import ChunkStore
from auvjax.studies import dataset
from auvjax.studies import sweep as sweep_mod
from auvjax.systems.schema import InvalidInput

HOW = "pip install -e '.[xarray]'"
xr = require_module("xarray", HOW)


@pytest.fixture(autouse=True, scope="module")
def _needs_xarray():
    require(xr, "the Python package 'xarray'", HOW)


SPEC = """
name = "tiny30"
[sim]
t_final = 2.0
dt = 0.05
tail = 1.0
guard_samples = 0
worst_trajectories = 0
[base]
V_C = 0.3
beta_C = 0.5
[grid]
controller = { values = ["yang-li-2016", "ilos"] }
k1 = { values = [1.0, 2.0] }
F_u_max = { values = [inf, 400.0] }
[random]
samples = 3
seed = 7
x0 = { uniform = [-4.0, 10.0] }
psi0 = { uniform = [-3.14159, 3.14159] }
"""
DIMS = ("controller", "k1", "F_u_max", "sample")
CHUNK = 4  # cases per chunk: 6 chunks, 3 of each controller


def run(spec, out, **kwargs):
    with pytest.warns(RuntimeWarning, match="the horizon .* is short"):
        return sweep_mod.sweep(spec, out, devices=kernels.local_devices(), chunk=CHUNK, **kwargs)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished sweep of 24 cases: (its folder, its table, its spec file)."""
    d = tmp_path_factory.mktemp("dataset")
    spec = d / "tiny30.toml"
    spec.write_text(SPEC)
    run(spec, d / "out")
    return d / "out", pd.read_parquet(d / "out" / "results.parquet"), spec


def flat(ds, name) -> np.ndarray:
    """A variable's values in case order (C order over the dims: case = ravel_multi_index)."""
    return ds[name].transpose(*DIMS).values.reshape(-1)


def assert_equals_table(ds, table):
    """Every variable and input coordinate of ``ds`` at each row's case equals the row exactly."""
    assert set(ds.data_vars) == {*METRIC_NAMES, "status", "success"}
    for name in [*ds.data_vars, "x0", "psi0", "k2"]:
        np.testing.assert_array_equal(flat(ds, name)[table["case"]], table[name].to_numpy(), err_msg=name)
    np.testing.assert_array_equal(flat(ds, "case")[table["case"]], table["case"])
    for axis in ("controller", "k1", "F_u_max"):  # the dimension's value, where the row has one
        value = ds[axis].broadcast_like(ds.tail_pos_err).transpose(*DIMS).values.reshape(-1)[table["case"]]
        given = table[axis].notna().to_numpy()
        np.testing.assert_array_equal(value[given], table[axis].to_numpy()[given], err_msg=axis)


def test_every_value_equals_the_tables_row_of_its_case(finished):
    out, table, _ = finished
    ds = auvjax.open_sweep(out)
    assert len(table) == 24 and ds.sizes == dict(zip(DIMS, (2, 2, 2, 3), strict=True))
    assert_equals_table(ds, table)
    # one cell picked by its coordinates is the row with those inputs
    row = table[(table["controller"] == "ilos") & (table["F_u_max"] == 400.0) & (table["sample"] == 2)]
    picked = ds.sel(controller="ilos", k1=2.0, F_u_max=400.0, sample=2)
    assert int(picked["case"]) in set(row["case"])
    assert float(picked.tail_pos_err) == row.set_index("case").loc[int(picked["case"]), "tail_pos_err"]
    assert (
        np.isnan(ds.k2.sel(controller="ilos")).all()
        and np.isfinite(ds.k2.sel(controller="yang-li-2016")).all()
    )


def test_dims_are_the_grid_axes_and_sample_with_text_axes_as_strings(finished):
    out, _, _ = finished
    ds = auvjax.open_sweep(out)
    assert ds.tail_pos_err.dims == DIMS and tuple(ds.indexes) == DIMS
    assert ds.controller.values.tolist() == ["yang-li-2016", "ilos"]
    assert all(isinstance(v, str) for v in ds.controller.values) and ds.status.dtype == "<U9"
    assert ds.k1.values.tolist() == [1.0, 2.0] and ds.F_u_max.values.tolist() == [np.inf, 400.0]
    assert ds.sample.values.tolist() == [0, 1, 2] and ds.success.dtype == bool
    assert ds.x0.dims == DIMS and ds["case"].dims == DIMS
    assert float(ds.V_C) == 0.3 and float(ds.beta_C) == 0.5 and ds.V_C.dims == ()  # [base]: scalars
    assert ds.attrs["finished"] == 1 and ds.attrs["n_cases"] == ds.attrs["cases_done"] == 24
    assert (
        ds.attrs["name"] == "tiny30" and ds.attrs["spec"] == SPEC and ds.attrs["results"] == "results.parquet"
    )


def test_dask_blocks_read_when_computed_equal_the_dataset_in_memory(finished):
    pytest.importorskip("dask")
    out, table, _ = finished
    whole = auvjax.open_sweep(out)
    lazy = auvjax.open_sweep(out, chunks=5)
    assert lazy.tail_pos_err.chunks == ((1, 1), (1, 1), (1, 1), (3,))  # 3 consecutive cases a block
    assert lazy.status.chunks == lazy.x0.chunks == lazy["case"].chunks
    assert type(lazy.tail_pos_err.data).__module__.startswith("dask")
    xr.testing.assert_identical(lazy.load(), whole)
    xr.testing.assert_identical(auvjax.open_sweep(out, chunks="auto").load(), whole)
    assert dataset.blocks((2, 2, 3, 2), 5) == ((1, 1), (1, 1), (2, 1), (2,))
    assert dataset.blocks((4, 3), 100) == ((4,), (3,)) and dataset.blocks((2, 3), 1) == ((1, 1), (1, 1, 1))
    with pytest.raises(InvalidInput, match="chunks must be None, 'auto' or a number of cases >= 1, got 0"):
        auvjax.open_sweep(out, chunks=0)


def test_an_interrupted_sweep_reads_as_its_finished_chunks_and_resumed_as_the_whole(
    finished, tmp_path, monkeypatch
):
    out, table, spec = finished
    whole = auvjax.open_sweep(out)
    write, written = ChunkStore.write, []

    def interrupted(self, i, df):  # the run is stopped once two chunks are on disk
        if len(written) == 2:
            raise KeyboardInterrupt
        write(self, i, df)
        written.append(i)

    with monkeypatch.context() as mp:
        mp.setattr(ChunkStore, "write", interrupted)
        with pytest.raises(KeyboardInterrupt):
            sweep_mod.sweep(spec, tmp_path / "cut", devices=kernels.local_devices(), chunk=CHUNK)
    assert not (tmp_path / "cut" / "results.parquet").exists()
    parts = pd.concat([pd.read_parquet(p) for p in sorted((tmp_path / "cut" / "results").glob("part-*"))])
    assert len(parts) == 8
    cut = auvjax.open_sweep(tmp_path / "cut")
    assert cut.attrs["finished"] == 0 and cut.attrs["cases_done"] == 8 and cut.attrs["results"] == "results/"
    done = np.isin(np.arange(24), parts["case"])
    assert (flat(cut, "status")[~done] == dataset.MISSING).all() and np.isnan(
        flat(cut, "tail_pos_err")[~done]
    ).all()
    assert not flat(cut, "success")[~done].any()
    for name in cut.data_vars:  # the finished chunks' rows, exactly, and the uninterrupted run's
        np.testing.assert_array_equal(flat(cut, name)[parts["case"]], parts[name].to_numpy(), err_msg=name)
        np.testing.assert_array_equal(flat(cut, name)[done], flat(whole, name)[done], err_msg=name)
    if sys.modules.get("dask"):
        xr.testing.assert_identical(auvjax.open_sweep(tmp_path / "cut", chunks=3).load(), cut)

    resumed = run(spec, tmp_path / "cut", resume=True)
    assert resumed.metadata["chunks_resumed"] == 2
    xr.testing.assert_identical(auvjax.open_sweep(tmp_path / "cut"), whole)
    kept = run(spec, tmp_path / "cut", resume=True)  # a finished table kept: nothing recomputed
    assert kept.metadata["chunks_resumed"] == kept.metadata["n_chunks"]
    xr.testing.assert_identical(auvjax.open_sweep(kept), whole)  # (a SweepResult opens too)


def test_a_sweep_kept_as_a_dataset_of_chunks_reads_the_same(finished, tmp_path, monkeypatch):
    """Beyond SINGLE_TABLE_MAX cases the table stays the chunks' dataset results/ (here: 1)."""
    out, table, spec = finished
    monkeypatch.setattr(sweep_mod, "SINGLE_TABLE_MAX", 1)
    run(spec, tmp_path / "big")
    assert not (tmp_path / "big" / "results.parquet").exists()
    ds = auvjax.open_sweep(tmp_path / "big")
    assert ds.attrs["results"] == "results/" and ds.attrs["finished"] == 1
    xr.testing.assert_identical(ds.assign_attrs(results="results.parquet"), auvjax.open_sweep(out))


def test_an_empty_or_foreign_spec_toml_is_refused_in_one_line(finished, tmp_path):
    out, _, spec = finished
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    (copy / "spec.toml").write_text("")  # as a sweep run from a dict of tables leaves it
    with pytest.raises(InvalidInput, match=r"spec.toml is empty \(a sweep run from a dict of tables\); pass"):
        auvjax.open_sweep(copy)
    xr.testing.assert_identical(auvjax.open_sweep(copy, spec=spec), auvjax.open_sweep(out))
    (copy / "spec.toml").write_text(SPEC.replace("samples = 3", "samples = 4"))
    with pytest.raises(
        InvalidInput, match="holds 24 rows and its spec.toml 32 cases: they are of different runs"
    ):
        auvjax.open_sweep(copy)
    for where, message in ((tmp_path / "nope", "no such folder"), (tmp_path, "holds no spec.toml")):
        with pytest.raises(InvalidInput, match=message):
            auvjax.open_sweep(where)


def test_without_the_extra_the_error_is_one_line_naming_it(finished, monkeypatch):
    out, _, _ = finished
    monkeypatch.setitem(sys.modules, "xarray", None)  # import xarray raises ImportError
    with pytest.raises(InvalidInput) as err:
        auvjax.open_sweep(out)
    assert str(err.value) == (
        "reading a sweep as a dataset needs xarray, an optional extra: pip install 'auvjax[xarray]'"
    )
    code, err = main(["export", str(out)])
    assert code == 2 and err == f"auvjax: error: {err.removeprefix('auvjax: error: ')}" and "\n" not in err
    assert "needs xarray, an optional extra: pip install 'auvjax[xarray]'" in err
    monkeypatch.undo()
    monkeypatch.setitem(sys.modules, "dask.array", None)
    with pytest.raises(
        InvalidInput, match=r"^chunks needs dask, an optional extra: pip install 'auvjax\[xarray\]'$"
    ):
        auvjax.open_sweep(out, chunks="auto")
    code, err = main(["export", str(out), "--chunks", "8"])
    assert (
        code == 2
        and err == "auvjax: error: --chunks needs dask, an optional extra: pip install 'auvjax[xarray]'"
    )


def main(argv) -> tuple[int, str]:
    """``auvjax ARGV`` in this process: (exit code, stderr)."""
    from auvjax import cli

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = cli.main(["--no-compile-cache", *argv])
    return code, err.getvalue().strip()


def test_the_netcdf_round_trip_equals_and_export_writes_it(finished, tmp_path):
    pytest.importorskip("h5netcdf")
    out, _, _ = finished
    ds = auvjax.open_sweep(out)
    back = xr.open_dataset(dataset.write(ds, tmp_path / "a.nc")).load()
    xr.testing.assert_identical(back, ds)
    assert back.controller.values.tolist() == ["yang-li-2016", "ilos"] and back.success.dtype == bool
    code, err = main(["export", str(out), "--netcdf", str(tmp_path / "b" / "c.nc")])
    assert code == 0, err
    xr.testing.assert_identical(xr.open_dataset(tmp_path / "b" / "c.nc").load(), ds)
    code, err = main(["export", str(tmp_path / "b"), "--netcdf", str(tmp_path / "d.nc")])
    assert code == 2 and err.startswith("auvjax: error: ") and "holds no spec.toml" in err and "\n" not in err


def test_the_zarr_round_trip_equals_and_export_writes_it(finished, tmp_path, monkeypatch):
    import importlib.util

    require(importlib.util.find_spec("zarr"), "the Python package 'zarr'", HOW)
    out, table, _ = finished
    ds = auvjax.open_sweep(out)
    back = xr.open_zarr(dataset.write_zarr(ds, tmp_path / "a.zarr")).load()
    xr.testing.assert_identical(back, ds)
    assert_equals_table(back, table)
    store = tmp_path / "b" / "c.zarr"
    for chunks in ([], ["--chunks", "5"]):  # a second export replaces the store whole
        code, err = main(["export", str(out), "--zarr", str(store), *chunks])
        assert code == 0, err
        xr.testing.assert_identical(xr.open_zarr(store).load(), ds)
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["c.zarr"]  # no netCDF, no leftovers
    code, err = main(["export", str(out), "--zarr", str(tmp_path / "a.zarr" / ".zgroup")])
    assert code == 2 and "is a file; name the store" in err and "\n" not in err
    monkeypatch.setitem(sys.modules, "zarr", None)  # import zarr raises ImportError
    code, err = main(["export", str(out), "--zarr"])
    assert code == 2 and err == (
        "auvjax: error: writing zarr needs the zarr package, an optional extra: pip install 'auvjax[xarray]'"
    )
    assert not (out / "results.zarr").exists()


def test_text_valued_grid_axes_are_read_as_choices(tmp_path):
    """``controller`` and ``plant`` (spec.CHOICES), and a text-valued axis to come (``reference``),
    read from spec.toml without resolving a System (a user's module lies beside the spec run)."""
    (tmp_path / "spec.toml").write_text(
        '[system]\ncontroller = "mine:law"\n[grid]\nplant = { values = ["fossen", "remus100"] }\n'
        'reference = { values = ["circle", "line"] }\nk1 = { linspace = [1.0, 2.0, 3] }\n'
        "[random]\nsamples = 5\nx0 = { uniform = [0.0, 1.0] }\n"
    )
    layout = dataset.Layout.read(tmp_path)
    assert [dataset._text(a) for a in layout.grid] == [True, True, False]
    assert layout.grid[1].values == ("circle", "line") and layout.grid[2].values == (1.0, 1.5, 2.0)
    assert layout.dims == ("plant", "reference", "k1", "sample") and layout.shape == (2, 2, 3, 5)
    assert layout.random == ("x0",) and layout.n_cases == 60 and layout.name == tmp_path.name
