"""``auvjax export``: a sweep's results as an xarray dataset, written to netCDF or zarr."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..systems.schema import InvalidInput

NAME = "export"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="write a sweep's results as a gridded dataset (netCDF or zarr)",
        description="Write the results of a sweep's output folder (finished, resumed, or "
        "interrupted: its finished chunks) as an xarray dataset to netCDF-4 (the default) or a zarr "
        "store: one dimension per grid axis and sample, one variable per metric, the inputs as "
        "coordinates. Needs the optional extra auvjax[xarray].",
    )
    p.add_argument("dir", help="a sweep's output folder")
    p.add_argument("--netcdf", metavar="FILE", help="the netCDF file (default: DIR/results.nc)")
    p.add_argument(
        "--zarr",
        metavar="STORE",
        nargs="?",
        const="",
        help="write a zarr store (a folder) instead, or as well with --netcdf (default: DIR/results.zarr)",
    )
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


def _target(args, flag: str, given: str | None, default: Path) -> Path:
    """The file or store a flag names (its default inside DIR), checked before anything is read."""
    target = Path(given) if given else default
    if given:  # in a folder that can be written
        if flag == "--netcdf" and target.is_dir():
            raise InvalidInput(f"--netcdf {target} is a folder; name the file: {target}/results.nc")
        if flag == "--zarr" and target.is_file():
            raise InvalidInput(f"--zarr {target} is a file; name the store (a folder): {target}.zarr")
        args.session.made(target.parent)
    folder = Path(args.dir)
    if folder.is_dir() and target.resolve().is_relative_to(folder.resolve()):
        args.session.lock(folder)  # (written inside DIR: not while a sweep writes there)
    return target


def run(args: argparse.Namespace) -> int:
    import importlib.util

    from ..studies import dataset

    folder = Path(args.dir)
    if args.zarr is not None:
        dataset._zarr()  # a missing package: one line, before anything is read
    targets = []
    if args.netcdf is not None or args.zarr is None:
        targets.append(("netcdf", _target(args, "--netcdf", args.netcdf, folder / "results.nc")))
    if args.zarr is not None:
        targets.append(("zarr", _target(args, "--zarr", args.zarr, folder / "results.zarr")))
    chunks = args.chunks
    if chunks is not None and chunks < 1:
        raise InvalidInput(f"{{chunks}} must be >= 1 (cases), got {chunks}", "chunks")
    if chunks is None and importlib.util.find_spec("dask") is not None:
        chunks = "auto"
    ds = dataset.open_sweep(folder, chunks=chunks, spec=args.spec)
    done, n = int(ds.attrs["cases_done"]), int(ds.attrs["n_cases"])
    shape = " x ".join(f"{d} {s}" for d, s in ds.sizes.items())
    unfinished = "" if ds.attrs["finished"] else f"; unfinished: {done:,} of {n:,} cases computed"
    for kind, target in targets:
        path = dataset.write(ds, target) if kind == "netcdf" else dataset.write_zarr(ds, target)
        print(f"wrote {path} ({shape}; {len(ds.data_vars)} variables{unfinished})")
    return 0
