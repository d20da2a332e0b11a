"""The ``auvjax`` command line: parse, validate, call, write. No dynamics here.

Every mistake in the input is reported as one line on stderr with exit code 2, before any compute.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .params import InvalidInput, Reference


class _Parser(argparse.ArgumentParser):
    """argparse that raises instead of printing usage, so every error is one line."""

    def error(self, message: str):
        raise InvalidInput(f"{self.prog}: error: {message}")


def _reproduce(args: argparse.Namespace) -> int:
    from . import paper, plots

    if args.csv_dt <= 0:
        raise InvalidInput(f"--csv-dt must be > 0 s, got {args.csv_dt}")
    reference = Reference(r_d=args.rd)
    paper.validate_horizon(args.dt, args.t_final)
    paper.validate_reference(reference)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    df = paper.timeseries(paper.run(dt=args.dt, t_final=args.t_final, reference=reference))
    every = max(1, round(args.csv_dt / float(df["t"].iloc[1])))
    df.iloc[::every].to_csv(out / "timeseries.csv", index=False, float_format="%.9g")
    summary = paper.summary(df)
    summary["csv_every_n_steps"] = every
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    for name, plot in plots.PAPER_FIGURES.items():
        fig, _ = plot(df)
        plots.save(fig, out / name)

    settle = summary["settling_time_s"]
    print(f"wrote {out}/timeseries.csv, summary.json and {len(plots.PAPER_FIGURES)} figures")
    print(
        f"final position error {summary['final_pos_err']:.4g} m, "
        f"max over last {summary['tail_window_s']:g} s {summary['tail_pos_err']:.4g} m, "
        f"below {summary['settling_threshold_m']:g} m after "
        + (f"{settle:.2f} s" if settle is not None else "never")
        + f"; peak |F_u| {summary['peak_abs_F_u']:.1f} N, |F_r| {summary['peak_abs_F_r']:.1f} N m"
    )
    return 0


def _configure_devices(n: int | None) -> list:
    """Choose the JAX devices before the backend starts; on a CPU, ``n`` host devices (default:
    one per core) so that every core works."""
    import os

    import jax

    if n is not None and n < 1:
        raise InvalidInput(f"--devices must be >= 1, got {n}")
    jax.config.update("jax_num_cpu_devices", n or os.cpu_count() or 1)
    from .engine import local_devices

    return local_devices(n)


def _sweep(args: argparse.Namespace) -> int:
    from . import sweep

    spec = sweep.load(args.spec)
    if args.resume and args.overwrite:
        raise InvalidInput("--resume and --overwrite exclude each other")
    if args.chunk < 1:
        raise InvalidInput(f"--chunk must be >= 1, got {args.chunk}")
    devices = _configure_devices(args.devices)
    out = Path(args.out or Path("results") / spec.name)
    print(
        f"sweep {spec.name}: {spec.n_cases:,} cases x {spec.sim.steps[0]:,} steps on {len(devices)} device(s)"
    )
    meta = sweep.run_sweep(
        spec,
        out,
        resume=args.resume,
        overwrite=args.overwrite,
        devices=devices,
        chunk=args.chunk,
        progress=not args.no_progress,
    )
    rate = meta["traj_steps_per_s"]
    print(
        f"wrote {out}/results.parquet ({meta['n_cases']:,} rows), metadata.json, spec.toml"
        + (f" and {len(meta['figures'])} figure(s)" if meta["figures"] else "")
    )
    print(
        f"wall {meta['wall_s']:.1f} s"
        + (f", {rate / 1e6:.3g} M trajectory-steps/s (compilation included)" if rate else "")
        + f", success rate {meta['success_rate']:.1%}, status {meta['status_counts']}"
    )
    guard = meta["accuracy_guard"]
    if guard and guard["warning"]:
        print(f"warning: {guard['warning']}", file=sys.stderr)
    return 0


def _bench(args: argparse.Namespace) -> int:
    if args.cases < 1 or args.tol <= 0 or args.repeats < 1:
        raise InvalidInput("--cases and --repeats must be >= 1 and --tol > 0")
    _configure_devices(args.devices)
    from . import bench

    out = Path(args.out)
    print(f"machine: {bench.machine()}")
    rows = bench.benchmark(
        n_cases=args.cases,
        n_numpy=min(args.cases, 1024),
        n_diffrax=min(args.cases, 2048),
        tol=args.tol,
        repeats=args.repeats,
    )
    table = bench.table(rows)
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "bench.csv", index=False, float_format="%.6g")
    md = table.to_markdown(index=False, floatfmt=",.3g") if _has_tabulate() else table.to_string(index=False)
    (out / "bench.md").write_text(f"Machine: {bench.machine()}\n\n{md}\n")
    print(table.to_string(index=False, float_format=lambda v: f"{v:,.4g}"))
    print(f"wrote {out}/bench.csv and bench.md")
    return 0


def _has_tabulate() -> bool:
    try:
        import tabulate  # noqa: F401
    except ImportError:
        return False
    return True


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="auvjax", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    rep = sub.add_parser(
        "reproduce",
        help="run the paper's Section 4 simulation and draw Figures 3-6",
        description="Run the paper's Section 4 simulation (float64, RK4) and write "
        "timeseries.csv, summary.json and Figures 3-6.",
    )
    rep.add_argument("--out", default="results/paper", help="output folder (default: %(default)s)")
    rep.add_argument("--dt", type=float, default=0.01, help="RK4 step [s] (default: %(default)s)")
    rep.add_argument("--t-final", type=float, default=30.0, help="horizon [s] (default: %(default)s)")
    rep.add_argument(
        "--rd",
        type=float,
        default=0.4,
        help="reference yaw rate r_d > 0 [rad/s] (default: %(default)s)",
    )
    rep.add_argument(
        "--csv-dt",
        type=float,
        default=0.05,
        help="spacing of the rows of timeseries.csv [s], rounded to whole steps (default: %(default)s)",
    )
    rep.set_defaults(func=_reproduce)

    sw = sub.add_parser(
        "sweep",
        help="run a sweep spec (TOML) through the batch engine",
        description="Run every case of a sweep spec and write results.parquet, metadata.json, "
        "spec.toml and the spec's figures. Finished chunks survive an interruption; --resume "
        "finishes the rest.",
    )
    sw.add_argument("spec", help="sweep spec file (see sweeps/)")
    sw.add_argument("--out", help="output folder (default: results/<spec name>)")
    sw.add_argument("--resume", action="store_true", help="reuse the finished chunks of an interrupted run")
    sw.add_argument("--overwrite", action="store_true", help="discard the chunks of an unfinished run")
    sw.add_argument(
        "--devices", type=int, help="devices to shard over (CPU: host devices; default: one per core)"
    )
    sw.add_argument("--chunk", type=int, default=16384, help="cases per compiled call (default: %(default)s)")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.set_defaults(func=_sweep)

    be = sub.add_parser(
        "bench",
        help="time the engine against plain JAX, NumPy and diffrax at equal accuracy",
        description="Time the engine against a plain jit(vmap(scan)) RK4, a NumPy batch RK4 and "
        "diffrax Tsit5 (if installed) on the same cases, each at the cheapest setting that meets "
        "--tol on the final position error.",
    )
    be.add_argument(
        "--cases", type=int, default=65536, help="cases for the JAX methods (default: %(default)s)"
    )
    be.add_argument("--tol", type=float, default=1e-4, help="accuracy to meet [m] (default: %(default)s)")
    be.add_argument("--repeats", type=int, default=3, help="timed repeats, median (default: %(default)s)")
    be.add_argument(
        "--devices", type=int, help="devices for the engine (CPU: host devices; default: one per core)"
    )
    be.add_argument("--out", default="results/bench", help="output folder (default: %(default)s)")
    be.set_defaults(func=_bench)
    return parser


def _version() -> str:
    from . import __version__

    return f"auvjax {__version__}"


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``auvjax`` console script and ``python -m auvjax``."""
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except InvalidInput as exc:
        msg = str(exc)
        print(msg if msg.startswith("auvjax") else f"auvjax: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("auvjax: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
