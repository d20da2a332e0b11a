"""``auvjax bench``: the engine against plain JAX, NumPy and diffrax at equal accuracy."""

from __future__ import annotations

import argparse

from ._common import add_devices, add_out, configure_devices

NAME = "bench"


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser(
        NAME,
        help="time the engine against plain JAX, NumPy and diffrax at equal accuracy",
        description="Time the engine (fast kernel and generic System) against a plain "
        "jit(vmap(scan)) RK4, a NumPy batch RK4 and diffrax Tsit5 (if installed) on the same "
        "cases, each at the cheapest setting that meets --tol on the final position error.",
    )
    p.add_argument(
        "--cases", type=int, default=65536, help="cases for the JAX methods (default: %(default)s)"
    )
    p.add_argument("--tol", type=float, default=1e-4, help="accuracy to meet [m] (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats, median (default: %(default)s)")
    add_devices(p, "devices for the engine")
    add_out(p, "results/bench")
    return p


def run(args: argparse.Namespace) -> int:
    from ..studies import bench

    cfg = bench.BenchConfig(cases=args.cases, tol=args.tol, repeats=args.repeats)
    cfg.validate()
    configure_devices(args.devices)
    out = args.session.out(args.out)
    print(f"machine: {bench.machine()}")
    table = bench.table(bench.benchmark(**cfg.arguments()))
    bench.write(table, out)
    print(table.to_string(index=False, float_format=lambda v: f"{v:,.4g}"))
    print(f"wrote {out}/bench.csv and bench.md")
    return 0
