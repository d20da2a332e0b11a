"""``auvjax export``: a sweep's results as an xarray dataset, written to netCDF."""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "export"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="write a sweep's results as a gridded dataset (netCDF)",
        description="Write the results of a sweep's output folder (finished, resumed, or "
        "interrupted: its finished chunks) as an xarray dataset to netCDF-4: one dimension per "
        "grid axis and sample, one variable per metric, the inputs as coordinates. Needs the "
        "optional extra auvjax[xarray].",
    )
    p.add_argument("dir", help="a sweep's output folder")
    p.add_argument("--netcdf", metavar="FILE", help="the netCDF file (default: DIR/results.nc)")
    p.add_argument(
        "--chunks",
        type=int,
        help="cases read and written at a time, through dask (default: 1048576 when dask is "
        "installed, else the whole table at once)",
    )
    p.add_argument(
        "--spec",
        help="the spec the sweep ran, for a folder whose spec.toml is empty (a sweep run from a "
        "dict of tables)",
    )
    return p


def run(args: argparse.Namespace) -> int:
    import importlib.util

    from ..studies import dataset
    from ..systems.schema import InvalidInput

    folder = Path(args.dir)
    target = Path(args.netcdf) if args.netcdf else folder / "results.nc"
    if args.netcdf is not None:  # a file, in a folder that can be written, checked before reading
        if target.is_dir():
            raise InvalidInput(f"--netcdf {target} is a folder; name the file: {target}/results.nc")
        args.session.made(target.parent)
    if folder.is_dir() and target.resolve().is_relative_to(folder.resolve()):
        args.session.lock(folder)  # (written inside DIR: not while a sweep writes there)
    chunks = args.chunks
    if chunks is not None and chunks < 1:
        raise InvalidInput(f"{{chunks}} must be >= 1 (cases), got {chunks}", "chunks")
    if chunks is None and importlib.util.find_spec("dask") is not None:
        chunks = "auto"
    ds = dataset.open_sweep(folder, chunks=chunks, spec=args.spec)
    path = dataset.write(ds, target)
    done, n = int(ds.attrs["cases_done"]), int(ds.attrs["n_cases"])
    shape = " x ".join(f"{d} {s}" for d, s in ds.sizes.items())
    unfinished = "" if ds.attrs["finished"] else f"; unfinished: {done:,} of {n:,} cases computed"
    print(f"wrote {path} ({shape}; {len(ds.data_vars)} variables{unfinished})")
    return 0
