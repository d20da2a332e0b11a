"""``auvjax bench``: the engine against plain JAX, NumPy and diffrax at equal accuracy."""

from __future__ import annotations

import argparse

from ..systems.schema import InvalidInput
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
        "--cases",
        type=int,
        default=None,
        help="cases for the JAX methods (default: 65536; with --plant remus100, 16384)",
    )
    p.add_argument("--tol", type=float, default=1e-4, help="accuracy to meet [m] (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats, median (default: %(default)s)")
    g = p.add_argument_group(
        "REMUS 100 (--plant remus100): trajectory-steps per CPU-second against a NumPy batch of the "
        "same model and PythonVehicleSimulator's own loop"
    )
    g.add_argument("--plant", choices=["remus100"], default=None, help="time the 6-DOF plant's sweeps")
    g.add_argument(
        "--pvs", default=None, help="a checkout of PythonVehicleSimulator (c717e07) to time beside"
    )
    g.add_argument(
        "--dtype",
        choices=["float32", "float64"],
        default="float32",
        help="engine precision (default: %(default)s)",
    )
    add_devices(p, "devices for the engine")
    add_out(p, "results/bench")
    return p


def run(args: argparse.Namespace) -> int:
    from ..studies import bench

    if args.plant == "remus100":
        return _remus(args)
    if args.pvs is not None:
        raise InvalidInput("--pvs times PythonVehicleSimulator's REMUS 100: it needs --plant remus100", "pvs")
    cases = 65536 if args.cases is None else args.cases
    cfg = bench.BenchConfig(cases=cases, tol=args.tol, repeats=args.repeats)
    cfg.validate()
    configure_devices(args.devices)
    out = args.session.out(args.out)
    print(f"machine: {bench.machine()}")
    table = bench.table(bench.benchmark(**cfg.arguments()))
    bench.write(table, out)
    print(table.to_string(index=False, float_format=lambda v: f"{v:,.4g}"))
    print(f"wrote {out}/bench.csv and bench.md")
    return 0


def _remus(args: argparse.Namespace) -> int:
    from ..studies import bench, remus_bench

    cases = 16384 if args.cases is None else args.cases
    for name, value in (("cases", cases), ("repeats", args.repeats)):
        if value < 1:
            raise InvalidInput(f"--{name} must be >= 1, got {value}", name)
    modules = None if args.pvs is None else remus_bench.load_pvs(args.pvs)  # (refused before compute)
    configure_devices(args.devices)
    out = args.session.out(args.out)
    print(f"machine: {bench.machine()}")
    print(f"REMUS 100, RK4 at dt = {remus_bench.DT} s, {args.dtype}; ratios by CPU time (one core's figure)")
    if modules is None:
        print("no --pvs: PythonVehicleSimulator's loop not timed (ratios to the NumPy batch only)")
    table = remus_bench.benchmark(cases=cases, dtype=args.dtype, pvs=args.pvs, repeats=args.repeats)
    table.to_csv(out / "bench_remus.csv", index=False, float_format="%.6g")
    (out / "bench_remus.md").write_text(f"Machine: {bench.machine()}\n\n{table.to_string(index=False)}\n")
    print(table.to_string(index=False, float_format=lambda v: f"{v:,.4g}"))
    print(f"wrote {out}/bench_remus.csv and bench_remus.md")
    return 0
