"""A sweep's results as an ``xarray.Dataset``: one dimension per grid axis of its spec, in the
spec's order, and ``sample`` (the draws at each grid point), one variable per metric, ``status``
and ``success``, and the inputs as coordinates.

Case ``c`` sits at ``numpy.unravel_index(c, (*grid sizes, samples))``: a spec's cases are its grid
points in file order (the last axis varying fastest), ``samples`` draws at each
(:class:`~auvjax.studies.spec.SpecCases`), so the table's rows are placed by their ``case`` alone.
The grid axes are dimension coordinates with the spec's values (the text-valued ones, such as
``controller`` and ``plant``, as strings); the drawn inputs, and those a System derives from the
inputs that vary (the paper's ``k2`` from a varying ``k1``), are coordinates along every dimension;
``[base]``'s inputs are scalar coordinates; ``case`` is a coordinate too.

Read from the folder's parquet results (:class:`~auvjax.sim.store.Results`): its one-file table,
its dataset ``results/``, or the finished chunks of a run that was interrupted or is still running
(the cases not yet computed: NaN, ``status`` :data:`MISSING`, ``success`` False). In memory, only
the columns the dataset holds are read; with ``chunks``, every variable is a dask array whose
blocks each read one range of cases, and only when computed. xarray (and dask, for ``chunks``) is
the optional extra ``auvjax[xarray]``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..sim.integrate import METRIC_NAMES, STATUS
from ..sim.store import Results
from ..systems.schema import InvalidInput
from . import budget
from . import spec as spec_mod
from .folder import RESULTS_DIR

if TYPE_CHECKING:
    import xarray

#: How to get what this module needs.
EXTRA = "pip install 'auvjax[xarray]'"
#: ``status`` of a case a sweep has not computed yet (an interrupted or running sweep's).
MISSING = "missing"
#: Cases per dask block with ``chunks="auto"``: 8 MiB per float64 variable.
AUTO_CASES = 1 << 20
#: The columns of a results table besides its inputs: what becomes a data variable.
VARIABLES = (*METRIC_NAMES, "status", "success")


def _xarray():
    try:
        import xarray
    except ImportError:
        raise InvalidInput(f"reading a sweep as a dataset needs xarray, an optional extra: {EXTRA}") from None
    return xarray


def _dask_array():
    try:
        import dask.array
    except ImportError:
        raise InvalidInput(f"{{chunks}} needs dask, an optional extra: {EXTRA}", "chunks") from None
    return dask.array


@dataclass(frozen=True)
class Layout:
    """What a sweep's spec says of its table's shape: the grid axes (names and values, in file
    order), the samples per grid point, the drawn inputs' names and the ``[base]`` inputs."""

    name: str
    description: str
    grid: tuple[spec_mod.GridAxis, ...]
    samples: int
    random: tuple[str, ...]
    base: dict[str, float]
    text: str = ""

    @property
    def dims(self) -> tuple[str, ...]:
        return (*(a.name for a in self.grid), "sample")

    @property
    def shape(self) -> tuple[int, ...]:
        return (*(len(a.values) for a in self.grid), self.samples)

    @property
    def n_cases(self) -> int:
        return math.prod(self.shape)

    @classmethod
    def of(cls, spec: spec_mod.Spec) -> Layout:
        """A loaded spec's layout."""
        return cls(
            spec.name,
            spec.description,
            spec.grid,
            spec.samples,
            tuple(a.name for a in spec.random),
            dict(spec.base),
            spec.text,
        )

    @classmethod
    def read(cls, path: Path) -> Layout:
        """The layout of a sweep folder's ``spec.toml``, read without resolving its Systems (a
        user's controller is looked up beside the spec that was run, not in its output folder):
        the grid's values through :mod:`~auvjax.studies.spec`'s own axis parsers, so they are the
        values the sweep ran.

        Raises:
            InvalidInput: the file is missing, empty (a sweep run from a dict of tables: pass
                the same dict as ``spec``) or not a spec.
        """
        file = path / "spec.toml"
        try:
            text = file.read_text()
        except OSError:
            raise InvalidInput(f"{path} holds no spec.toml: is it a sweep's output folder?") from None
        if not text.strip():
            raise InvalidInput(
                f"{file} is empty (a sweep run from a dict of tables); pass the same spec as {{spec}}",
                names=("spec",),
            )
        try:
            data = tomllib.loads(text)
            grid = tuple(
                spec_mod._choice_axis(k, v) if _is_choice(k, v) else spec_mod.grid_axis(k, v)
                for k, v in spec_mod.table("[grid]", data.get("grid", {})).items()
            )
            random = dict(spec_mod.table("[random]", data.get("random", {})))
            samples = random.pop("samples", 1)
            base = spec_mod.table("[base]", data.get("base", {}))
        except (tomllib.TOMLDecodeError, InvalidInput) as exc:
            raise InvalidInput(f"{file} is not a sweep spec: {exc}") from None
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise InvalidInput(f"{file}: [random].samples must be an integer >= 1, got {samples!r}")
        drawn = tuple(k for k in random if k not in spec_mod.RANDOM_KEYS)
        numbers = {
            k: float(v) for k, v in base.items() if isinstance(v, int | float) and not isinstance(v, bool)
        }
        name = data.get("name", _metadata(path).get("name", path.name))
        return cls(str(name), str(data.get("description", "")), grid, samples, drawn, numbers, text)


def _text(axis: spec_mod.GridAxis) -> bool:
    """Are a grid axis's values names (``controller``, ``plant``; ``reference`` once it is an axis)?"""
    return axis.choice or any(isinstance(v, str) for v in axis.values)


def _metadata(path: Path) -> dict:
    """A sweep folder's ``metadata.json`` (empty when missing or unreadable)."""
    import json

    try:
        meta = json.loads((path / "metadata.json").read_text())
    except (OSError, ValueError):
        return {}
    return meta if isinstance(meta, dict) else {}


def _is_choice(name: str, value: Any) -> bool:
    """Does a ``[grid]`` entry name choices (a controller, a plant, a reference), not numbers?"""
    values = value.get("values") if isinstance(value, dict) else None
    return name in spec_mod.CHOICES or (
        isinstance(values, list) and bool(values) and all(isinstance(v, str) for v in values)
    )


@dataclass(frozen=True)
class Rows:
    """The parquet files that hold a sweep folder's rows, and whether every case is among them."""

    files: tuple[str, ...]
    finished: bool
    where: str  # "results.parquet", or "results/" (a dataset, or an unfinished run's chunks)

    @classmethod
    def in_folder(cls, path: Path, n_cases: int) -> Rows:
        """The chunks under ``results/`` when their manifest is there (an unfinished run's, or a
        finished dataset's, or a finished one-file sweep's not yet deleted: the same rows), else
        ``results.parquet``.

        Raises:
            InvalidInput: the folder holds no results, or another sweep's (the chunks' manifest
                counts other cases than ``spec.toml``).
        """
        chunks = path / RESULTS_DIR
        manifest = chunks / "_manifest.json"
        if manifest.exists():
            from ..sim.store import ChunkStore

            try:
                old = ChunkStore(path, "", n_cases, 0, name=RESULTS_DIR).existing()
            except InvalidInput:
                raise InvalidInput(f"{manifest} is damaged: the chunks beside it cannot be trusted") from None
            if old["n_cases"] != n_cases:
                raise InvalidInput(
                    f"{chunks} holds the chunks of a sweep of {old['n_cases']:,} cases, and "
                    f"{path / 'spec.toml'} has {n_cases:,}: they are of different runs"
                )
            files = tuple(str(p) for p in sorted(chunks.glob("part-*.parquet")))
            return cls(files, bool(old.get("finished")), f"{RESULTS_DIR}/")
        return cls(tuple(Results.in_folder(path).files), True, "results.parquet")


class _Table:
    """The rows' columns, read as needed: all of them for a dataset in memory, one range of
    cases of one column for each dask block."""

    def __init__(self, rows: Rows):
        import pyarrow as pa
        import pyarrow.dataset as ds
        import pyarrow.parquet as pq

        self.files = rows.files
        try:  # (an ilos chunk lacks the k2 the paper's law derives: a null there, NaN)
            self.schema = pa.unify_schemas([pq.read_schema(f) for f in rows.files]) if rows.files else None
            self.data = (
                ds.dataset(list(rows.files), schema=self.schema, format="parquet") if rows.files else None
            )
            self.n_rows = self.data.count_rows() if self.data is not None else 0
        except (OSError, pa.ArrowException) as exc:
            raise InvalidInput(
                f"cannot read the results in {rows.where}: {str(exc).splitlines()[0]}"
            ) from None

    @property
    def columns(self) -> list[str]:
        return [] if self.schema is None else self.schema.names

    def kind(self, column: str) -> tuple[np.dtype, Any]:
        """A column's dtype in the dataset, and what a case not computed holds."""
        import pyarrow as pa

        if column == "status":  # fixed width: a dask block's dtype is known before it is read
            return np.dtype(f"<U{max(map(len, (*STATUS, MISSING)))}"), MISSING
        if self.schema is None:  # (no chunk finished yet: the columns a row will have)
            return (np.dtype(bool), False) if column == "success" else (np.dtype(np.float64), np.nan)
        t = self.schema.field(column).type
        if pa.types.is_boolean(t):
            return np.dtype(bool), False
        if pa.types.is_string(t) or pa.types.is_large_string(t) or pa.types.is_dictionary(t):
            return np.dtype(object), MISSING
        if pa.types.is_integer(t):
            return np.dtype(np.int64), -1
        return np.dtype(np.float64), np.nan

    def read(self, columns: list[str], start: int | None = None, stop: int | None = None):
        """``(case, {column: values})`` of the rows whose case is in ``[start, stop)`` (every row
        without them)."""
        import pyarrow.dataset as ds

        if self.data is None:
            return np.zeros(0, np.int64), {c: np.zeros(0, self.kind(c)[0]) for c in columns}
        where = None if start is None else (ds.field("case") >= start) & (ds.field("case") < stop)
        table = self.data.to_table(columns=["case", *columns], filter=where)
        case = table.column("case").to_numpy()
        return case, {c: table.column(c).to_numpy(zero_copy_only=False) for c in columns}


def _placed(values: np.ndarray, case: np.ndarray, start: int, n: int, dtype, fill) -> np.ndarray:
    """``values`` of rows ``case`` placed at ``case - start`` in ``n`` slots (``fill`` elsewhere)."""
    out = np.full(n, fill, dtype)
    if out.dtype.kind in "OU":  # (a text column a chunk lacks reads as None)
        values = np.where(np.equal(values, None), fill, values)
    out[case - start] = values
    return out


def blocks(shape: tuple[int, ...], cases: int) -> tuple[tuple[int, ...], ...]:
    """Dask chunks of ``shape`` (C order) whose every block is one range of consecutive cases, at
    most ``cases`` of them where a trailing dimension allows: the leading dimensions in ones, one
    dimension split, the trailing ones whole."""
    out: list[tuple[int, ...]] = []
    for k, n in enumerate(shape):
        inner = math.prod(shape[k + 1 :])
        if inner <= cases:
            out.append(_split(n, max(1, cases // inner)))
            return (*out, *((m,) for m in shape[k + 1 :]))
        out.append((1,) * n)
    return tuple(out)


def _split(n: int, size: int) -> tuple[int, ...]:
    return (*([size] * (n // size)), *([n % size] if n % size else []))


def _lazy(table: _Table, column: str, shape: tuple[int, ...], chunks, token: str):
    """One column as a dask array of ``shape``, each block read when computed."""
    da = _dask_array()
    dtype, fill = table.kind(column) if column != "case" else (np.dtype(np.int64), -1)
    strides = [math.prod(shape[d + 1 :]) for d in range(len(shape))]

    def load(block_info=None):
        info = block_info[None]
        start = sum(lo * s for (lo, _), s in zip(info["array-location"], strides, strict=True))
        n = math.prod(info["chunk-shape"])
        if column == "case":
            return np.arange(start, start + n, dtype=np.int64).reshape(info["chunk-shape"])
        case, values = table.read([column], start, start + n)
        return _placed(values[column], case, start, n, dtype, fill).reshape(info["chunk-shape"])

    return da.map_blocks(
        load,
        dtype=dtype,
        chunks=chunks,
        meta=np.empty((0,) * len(shape), dtype),
        name=f"auvjax-{column}-{token}",
    )


def _spec_layout(path: Path, spec) -> Layout:
    if spec is None:
        return Layout.read(path)
    from .sweep import load_spec

    return Layout.of(load_spec(spec))


def open_sweep(path, chunks: int | str | None = None, *, spec=None) -> xarray.Dataset:
    """A sweep's results as an ``xarray.Dataset`` (the module's docstring: its dimensions,
    variables and coordinates); its values equal the table's (``results.parquet``) exactly.

    Args:
        path: a sweep's output folder (finished, resumed, kept, or interrupted: then the cases
            not computed are NaN, ``status`` ``"missing"``), or the :class:`SweepResult` of
            :func:`auvjax.sweep`.
        chunks: None: in memory (the columns the dataset holds only). ``"auto"`` or a number of
            cases: dask arrays in blocks of at most that many consecutive cases (``"auto"``:
            :data:`AUTO_CASES`), each read when computed, for tables larger than memory.
        spec: the spec the sweep ran (a path, a dict of tables, a loaded spec), for a folder
            whose ``spec.toml`` is empty (a sweep run from a dict); default: ``DIR/spec.toml``.

    Returns:
        the dataset: dimensions ``(*grid axes, "sample")``; attributes ``name``, ``description``,
        ``spec`` (the spec's text), ``results`` (where the rows were read), ``finished`` (1 when
        every case is computed), ``n_cases`` and ``cases_done``.

    Raises:
        InvalidInput: xarray (or, for ``chunks``, dask) is not installed, naming the extra; the
            folder holds no sweep; the table does not fit in memory without ``chunks``.
    """
    xr = _xarray()
    if hasattr(path, "folder") and hasattr(path, "spec"):  # a SweepResult
        path, spec = path.folder, path.spec if spec is None else spec
    path = Path(path)
    if not path.is_dir():
        raise InvalidInput(f"{path} is not a sweep's output folder (no such folder)")
    layout = _spec_layout(path, spec)
    rows = Rows.in_folder(path, layout.n_cases)
    table = _Table(rows)
    grid = {a.name for a in layout.grid}
    present = table.columns or [*VARIABLES, *layout.random]
    variables = [c for c in VARIABLES if c in present]
    inputs = [c for c in present if c not in {"case", "sample", *grid, *VARIABLES}]
    if table.n_rows > layout.n_cases or (rows.finished and table.n_rows != layout.n_cases):
        raise InvalidInput(
            f"{path}'s table holds {table.n_rows:,} rows and its spec.toml {layout.n_cases:,} cases: "
            "they are of different runs"
        )
    shape, dims, n = layout.shape, layout.dims, layout.n_cases
    if chunks is None:
        budget.check_memory(
            f"the dataset of {n:,} cases",
            2 * 8 * n * (len(variables) + len(inputs) + 1),
            "read it lazily: chunks='auto'",
        )
        case, values = table.read([*variables, *inputs])
        if len(case) and (case.min() < 0 or case.max() >= n or len(np.unique(case)) != len(case)):
            raise InvalidInput(f"{path}'s table holds cases that are not the {n:,} of its spec.toml")
        for c in [*variables, *inputs]:
            values[c] = _placed(values[c], case, 0, n, *table.kind(c)).reshape(shape)
        values["case"] = np.arange(n, dtype=np.int64).reshape(shape)
    else:
        cases = AUTO_CASES if chunks == "auto" else chunks
        if isinstance(cases, bool) or not isinstance(cases, int) or cases < 1:
            raise InvalidInput(
                f"{{chunks}} must be None, 'auto' or a number of cases >= 1, got {chunks!r}", "chunks"
            )
        _dask_array()
        import dask.base

        token = dask.base.tokenize(rows.files, [Path(f).stat().st_mtime_ns for f in rows.files], shape)
        split = blocks(shape, cases)
        values = {c: _lazy(table, c, shape, split, token) for c in [*variables, *inputs, "case"]}
    coords: dict[str, Any] = {
        a.name: np.array(a.values, dtype=object if _text(a) else np.float64) for a in layout.grid
    }
    coords["sample"] = np.arange(layout.samples, dtype=np.int64)
    coords |= {c: (dims, values[c]) for c in ("case", *inputs)}
    coords |= {k: v for k, v in layout.base.items() if k not in coords}
    attrs = {
        "name": layout.name,
        "description": layout.description,
        "spec": layout.text,
        "results": rows.where,
        "finished": int(rows.finished),
        "n_cases": n,
        "cases_done": int(table.n_rows),
    }
    return xr.Dataset({c: (dims, values[c]) for c in variables}, coords=coords, attrs=attrs)


#: netCDF-4 writers xarray knows, with the modules each needs, in the order tried.
ENGINES = (("h5netcdf", ("h5netcdf", "h5py")), ("netcdf4", ("netCDF4",)))


def write(ds: xarray.Dataset, target: str | Path) -> Path:
    """Write a dataset of :func:`open_sweep` to a netCDF-4 file, its numbers deflated (zlib level
    1), through a temporary file beside it (a reader sees the old file or the new one), block by
    block when it is dask-backed.

    Raises:
        InvalidInput: no netCDF-4 writer is installed (``h5netcdf`` or ``netCDF4``), naming the
            extra; the file cannot be written.
    """
    import importlib.util

    target = Path(target)
    have = (e for e, mods in ENGINES if all(importlib.util.find_spec(m) for m in mods))
    engine = next(have, None)
    if engine is None:
        raise InvalidInput(f"writing netCDF needs h5netcdf (or netCDF4), an optional extra: {EXTRA}")
    tmp = target.with_name(f".{target.name}.tmp")
    # numbers deflated at level 1: 22 against 59 MB for 262,144 cases, 1.4 against 0.8 s
    packed = {
        v: {"zlib": True, "complevel": 1} for v in ds.variables if ds[v].ndim and ds[v].dtype.kind in "fbi"
    }
    try:
        ds.to_netcdf(tmp, engine=engine, encoding=packed)
        tmp.replace(target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InvalidInput(f"cannot write {target}: {exc.strerror or exc}") from None
    return target


#: Zarr's format written: version 2, whose fixed-length strings (``controller``, ``status``) are
#: in its specification; zarr-python 3 warns that version 3 has none for them yet.
ZARR_FORMAT = 2


def _zarr():
    try:
        import zarr
    except ImportError:
        raise InvalidInput(f"writing zarr needs the zarr package, an optional extra: {EXTRA}") from None
    return zarr


def write_zarr(ds: xarray.Dataset, target: str | Path) -> Path:
    """Write a dataset of :func:`open_sweep` to a zarr store (a folder; zarr format
    :data:`ZARR_FORMAT`, metadata consolidated, zarr's default compression), block by block when
    it is dask-backed, through a temporary folder beside it: an earlier store is replaced only
    once the new one is whole.

    Raises:
        InvalidInput: zarr is not installed, naming the extra; the store cannot be written.
    """
    import shutil

    _zarr()
    target = Path(target)
    tmp = target.with_name(f".{target.name}.tmp")
    old = target.with_name(f".{target.name}.old")
    try:
        shutil.rmtree(tmp, ignore_errors=True)
        ds.to_zarr(tmp, mode="w", zarr_format=ZARR_FORMAT, consolidated=True)
        if target.exists():
            target.rename(old)
        tmp.rename(target)
    except OSError as exc:
        raise InvalidInput(f"cannot write {target}: {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(old, ignore_errors=True)
    return target
