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
    where = f"the dask cluster {args.scheduler}" if args.scheduler else f"{len(devices)} device(s)"
    print(f"sweep {spec.name}: {spec.n_cases:,} cases x {spec.sim.steps[0]:,} steps on {where}")
    meta = sweep.run_sweep(
        spec,
        out,
        resume=args.resume,
        overwrite=args.overwrite,
        devices=devices,
        chunk=args.chunk,
        progress=not args.no_progress,
        scheduler=args.scheduler,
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


def _gains_from(args: argparse.Namespace):
    """Gains from --k1 .. --k4 (k2 tied to k1 m11/m22 when omitted), refused if not finite."""
    import math

    from .params import Gains

    for name in ("k1", "k2", "k3", "k4", "rd"):
        value = getattr(args, name, None)
        if value is not None and not math.isfinite(value):
            raise InvalidInput(f"--{name} must be a finite number, got {value}")
    tied = Gains.tied(k1=args.k1, k3=args.k3, k4=args.k4)
    return tied if args.k2 is None else tied._replace(k2=args.k2)


def _conditions(args: argparse.Namespace) -> int:
    from . import theorem

    gains = _gains_from(args)
    v = theorem.verdict(gains, args.rd)
    if args.json:
        print(json.dumps(v, indent=2))
        return 0
    k = v["inputs"]
    print(f"Theorem 1 for k1={k['k1']:g}, k2={k['k2']:g}, k3={k['k3']:g}, k4={k['k4']:g}, r_d={k['r_d']:g}:")
    for name, margin in v["margins"].items():
        ok = name not in v["failed"]
        print(f"  {'holds ' if ok else 'FAILS '} {name:<22s} margin {margin:+.6g}")
    print("all conditions hold: the theorem applies" if v["holds"] else f"fails: {', '.join(v['failed'])}")
    return 0


def _check(args: argparse.Namespace) -> int:
    import math

    if args.samples < 1:
        raise InvalidInput(f"--samples must be >= 1, got {args.samples}")
    if not (math.isfinite(args.vc_max) and args.vc_max >= 0):
        raise InvalidInput(f"--vc-max must be a finite speed >= 0 m/s, got {args.vc_max}")
    _configure_devices(args.devices)
    from . import check, plots, theorem
    from .params import Gains

    cfg = check.CheckConfig(samples=args.samples, seed=args.seed, vc_max=args.vc_max)
    gains = None
    if args.gains:
        import pandas as pd

        try:
            gains = pd.read_csv(args.gains)
        except (OSError, ValueError) as exc:
            raise InvalidInput(f"cannot read --gains {args.gains}: {exc}") from None
        missing = {"k1", "k2", "k3", "k4", "r_d"} - set(gains.columns)
        if missing:
            raise InvalidInput(f"--gains needs the columns k1, k2, k3, k4, r_d; missing {sorted(missing)}")
        from .engine import validate_inputs

        validate_inputs({c: gains[c].to_numpy(float) for c in ("k1", "k2", "k3", "k4", "r_d")})
        gains = gains[["k1", "k2", "k3", "k4", "r_d"]].astype(float)
    report, table = check.run_check(cfg, gains=gains)
    if args.search == "gradient":
        report = check.gradient_search(report, table, cfg)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    df, inputs = check.worst_case_frame(report, table, cfg)
    g = Gains(*(inputs[k] for k in Gains._fields))
    bound = float(theorem.lyapunov_bound(g, inputs["r_d"], inputs["V_C"]))
    what = "first counterexample" if report["counterexamples"] else "worst case (largest tail error / bound)"
    names = list(inputs)
    lines = [", ".join(f"{k}={inputs[k]:.3g}" for k in part) for part in (names[:5], names[5:])]
    fig, _ = plots.case_figure(df, f"auvjax check, {what}\n" + "\n".join(lines), bound)
    plots.save(fig, out / "worst_case.png")
    (out / "check.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    n_bad = len(report["counterexamples"])
    cons = report["conservatism"]
    print(
        f"checked {report['n_cases']:,} cases "
        f"({'given gain sets' if report['planted'] else 'gain sets satisfying Theorem 1'}, "
        f"V_C <= {args.vc_max:g} m/s, "
        f"seed {args.seed}); {report['undecided']} too slow for the horizon to judge convergence"
    )
    print(f"claims failed: {report['claims']}")
    ratio = report["max_tail_over_lyapunov_bound"]
    if ratio is not None:
        print(f"largest empirical ultimate bound / Lyapunov bound: {ratio:.3g}")
    if "gradient_search" in report:
        gs = report["gradient_search"]
        print(
            f"gradient search on the {gs['gain_sets']} gain sets closest to their bound: largest ratio "
            f"{gs['max_tail_over_lyapunov_bound']:.3g}"
        )
    print(
        f"conservatism: {cons['converging_anyway']} of {cons['violating_gain_sets']} gain sets that violate "
        f"the conditions converge anyway ({cons['share']:.1%})"
    )
    print(f"wrote {out}/check.json and worst_case.png")
    if n_bad:
        print(f"COUNTEREXAMPLES: {n_bad} (see {out}/check.json)", file=sys.stderr)
        return 1
    print("no counterexample found")
    return 0


def _iss(args: argparse.Namespace) -> int:
    import math

    if not (math.isfinite(args.vc_max) and args.vc_max > 0):
        raise InvalidInput(f"--vc-max must be a finite speed > 0 m/s, got {args.vc_max}")
    if not (math.isfinite(args.rd) and args.rd > 0):
        raise InvalidInput(f"--rd must be > 0 rad/s (the controller divides by r_d), got {args.rd}")
    gains = _gains_from(args)
    _configure_devices(args.devices)
    from . import iss, plots, theorem

    v = theorem.verdict(gains, args.rd)
    df = iss.iss_table(gains, r_d=args.rd, vc_max=args.vc_max)
    s, c = iss.slope(df)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "iss.csv", index=False, float_format="%.6g")
    g = ", ".join(f"{k}={val:.3g}" for k, val in gains._asdict().items())
    verdict = "conditions hold" if v["holds"] else "conditions fail: " + ", ".join(v["failed"])
    fig, _ = plots.iss_curves(df, s, c, title=f"ISS bounds for {g}, r_d={args.rd:g} ({verdict})")
    plots.save(fig, out / "iss.png")
    last = df.iloc[-1]
    print(
        f"V_C = {last['V_C']:g} m/s: empirical {last['empirical_bound']:.4g} m, analytic "
        f"{last['analytic_bound']:.4g} m, Lyapunov {last['lyapunov_bound']:.4g} m; "
        f"empirical slope {s:.4g} m per m/s"
    )
    print(f"wrote {out}/iss.csv and iss.png")
    return 0


def _regions(args: argparse.Namespace) -> int:
    from . import plots, regions

    spec = regions.load(args.spec)
    _configure_devices(args.devices)
    out = Path(args.out or Path("results") / spec.name)
    out.mkdir(parents=True, exist_ok=True)
    all_areas = []
    for plane in spec.planes:
        df = regions.evaluate_plane(plane, samples=spec.samples, vc_max=spec.vc_max, seed=spec.seed)
        df.to_csv(out / f"{plane.name}.csv", index=False, float_format="%.6g")
        a = regions.areas(df)
        a.insert(0, "plane", plane.name)
        all_areas.append(a)
        fixed = ", ".join(f"{k}={v:g}" for k, v in plane.fixed.items())
        tied = "" if "k2" in (plane.x, plane.y, *plane.fixed) else ", k2 tied"
        title = (
            f"{plane.x} x {plane.y} ({fixed}{tied}): {spec.samples} random initial states per cell, "
            f"half with V_C <= {spec.vc_max:g} m/s;\n{int(df['counterexample'].sum())} counterexample cells"
        )
        fig, _ = plots.regions(df, plane.x, plane.y, title)
        plots.save(fig, out / f"{plane.name}.png")
        print(f"{plane.name}: {int(df['counterexample'].sum())} counterexample cells")
    import pandas as pd

    table = pd.concat(all_areas, ignore_index=True)
    table.to_csv(out / "areas.csv", index=False, float_format="%.4g")
    print(table.to_string(index=False))
    print(f"wrote {out}/: a PNG and a CSV per plane, and areas.csv")
    return 0


def _report(args: argparse.Namespace) -> int:
    from . import report

    path = report.write(args.dir, args.output)
    print(f"wrote {path}")
    return 0


def _falsify(args: argparse.Namespace) -> int:
    _configure_devices(args.devices)
    from . import falsify, plots

    gains = _gains_from(args)
    cfg = falsify.SearchConfig(
        metric=args.metric,
        vc_max=args.vc_max,
        budget=args.budget,
        restarts=args.restarts,
        seed=args.seed,
        gains=tuple(float(g) for g in gains),
        r_d=args.rd,
        search=(*falsify.BOXED, "V_C", "beta_C", *(falsify.STRESSOR_SEARCH if args.stressors else ())),
    )
    cfg.validate()
    result = falsify.search(cfg)
    worst = falsify.reproducer(result, cfg)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "falsify.json").write_text(
        json.dumps({**result, "worst_case": worst}, indent=2, default=float) + "\n"
    )
    fig, _ = plots.convergence(
        {
            "gradient ascent (Adam, vmapped restarts)": result["gradient"]["history"],
            "random sampling": result["random"]["history"],
        },
        cfg.metric,
        f"worst-case search for {cfg.metric}, V_C <= {cfg.vc_max:g} m/s, seed {cfg.seed}",
    )
    plots.save(fig, out / "convergence.png")
    df = falsify.trajectory(worst["inputs"], cfg)
    names = list(worst["inputs"])
    lines = [", ".join(f"{k}={worst['inputs'][k]:.3g}" for k in part) for part in (names[:8], names[8:])]
    fig, _ = plots.case_figure(df, f"worst {cfg.metric} found ({worst['found_by']})\n" + "\n".join(lines))
    plots.save(fig, out / "worst_case.png")
    g, r = result["gradient"]["best"], result["random"]["best"]
    print(
        f"{cfg.metric}: gradient ascent {g:.6g}, random sampling {r:.6g} "
        f"({result['simulations']:,} simulations each)"
    )
    print(f"wrote {out}/falsify.json, convergence.png and worst_case.png")
    return 0


def _add_gain_flags(p: argparse.ArgumentParser, k1_required: bool = False) -> None:
    p.add_argument("--k1", type=float, default=None if k1_required else 1.0, required=k1_required)
    p.add_argument("--k2", type=float, default=None, help="default: k1 m11/m22, the paper's (10)")
    p.add_argument("--k3", type=float, default=3.0)
    p.add_argument("--k4", type=float, default=2.0)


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
    sw.add_argument(
        "--scheduler",
        help="run the chunks on a dask.distributed cluster: ADDRESS (tcp://host:8786) or local:N",
    )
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

    co = sub.add_parser(
        "conditions",
        help="check Theorem 1's gain conditions for one gain set",
        description="Evaluate Theorem 1's conditions, each with its margin (positive inside).",
    )
    _add_gain_flags(co, k1_required=True)
    co.add_argument("--rd", type=float, required=True, help="reference yaw rate r_d [rad/s]")
    co.add_argument("--json", action="store_true", help="print {holds, failed, margins, inputs} as JSON")
    co.set_defaults(func=_conditions)

    ch = sub.add_parser(
        "check",
        help="test Theorem 1's claims on sampled gain sets; exit 1 on a counterexample",
        description="Sample gain sets that satisfy Theorem 1, currents up to --vc-max and initial "
        "states in a box, simulate them, and test the theorem's claims. Exit code 0: no "
        "counterexample; 1: at least one, written to check.json with a reproducer.",
    )
    ch.add_argument("--samples", type=int, default=512, help="gain sets / cases (default: %(default)s)")
    ch.add_argument("--seed", type=int, default=0, help="seed of every draw (default: %(default)s)")
    ch.add_argument("--vc-max", type=float, default=0.5, help="largest current [m/s] (default: %(default)s)")
    ch.add_argument(
        "--gains", help="CSV of gain sets to check instead of sampling (columns k1, k2, k3, k4, r_d)"
    )
    ch.add_argument(
        "--search",
        choices=("random", "gradient"),
        default="random",
        help="gradient: also search the worst initial state and current of the gain sets closest "
        "to their bound by gradient ascent (default: %(default)s)",
    )
    ch.add_argument("--devices", type=int, help="devices (CPU: host devices; default: one per core)")
    ch.add_argument("--out", default="results/check", help="output folder (default: %(default)s)")
    ch.set_defaults(func=_check)

    iss_p = sub.add_parser(
        "iss",
        help="ultimate bound on the position error against the current speed",
        description="Empirical (engine, random initial states and directions), Lyapunov and analytic "
        "ultimate bounds on |(x_e, y_e)| for V_C from 0 to --vc-max.",
    )
    _add_gain_flags(iss_p)
    iss_p.add_argument(
        "--rd", type=float, default=0.4, help="reference yaw rate r_d [rad/s] (default: %(default)s)"
    )
    iss_p.add_argument(
        "--vc-max", type=float, default=1.0, help="largest current [m/s] (default: %(default)s)"
    )
    iss_p.add_argument("--devices", type=int, help="devices (CPU: host devices; default: one per core)")
    iss_p.add_argument("--out", default="results/iss", help="output folder (default: %(default)s)")
    iss_p.set_defaults(func=_iss)

    rg = sub.add_parser(
        "regions",
        help="maps of where the conditions hold vs where the loop converges",
        description="On the (k1, r_d) and (k1, k2) planes: Theorem 1's conditions, the V2 "
        "certificate, the Hurwitz region and the simulated convergence rate; counterexamples marked.",
    )
    rg.add_argument(
        "spec", nargs="?", default="sweeps/regions.toml", help="regions spec (default: %(default)s)"
    )
    rg.add_argument("--devices", type=int, help="devices (CPU: host devices; default: one per core)")
    rg.add_argument("--out", help="output folder (default: results/<spec name>)")
    rg.set_defaults(func=_regions)

    rp = sub.add_parser(
        "report",
        help="one sweep's output as a self-contained HTML page",
        description="Turn the output folder of `auvjax sweep` into one HTML file with the figures, "
        "spec, metadata, accuracy guard and a table of the worst cases.",
    )
    rp.add_argument("dir", help="a sweep's output folder (with metadata.json and results.parquet)")
    rp.add_argument("--output", help="the HTML file (default: DIR/report.html)")
    rp.set_defaults(func=_report)

    fa = sub.add_parser(
        "falsify",
        help="search the worst case of a metric by gradient ascent through the simulation",
        description="Maximise a metric over the initial-state box, the current's speed (up to "
        "--vc-max) and direction by gradient ascent through the differentiable simulation "
        "(optax Adam, restarts batched with vmap), and compare with random sampling on the same "
        "budget of simulations.",
    )
    from .falsify import METRICS

    fa.add_argument(
        "--metric", default="tail_pos_err", help=f"one of {', '.join(METRICS)} (default: %(default)s)"
    )
    fa.add_argument("--vc-max", type=float, default=0.5, help="largest current [m/s] (default: %(default)s)")
    fa.add_argument("--budget", type=int, default=3000, help="simulations (default: %(default)s)")
    fa.add_argument("--restarts", type=int, default=32, help="batched restarts (default: %(default)s)")
    fa.add_argument("--seed", type=int, default=0)
    fa.add_argument(
        "--stressors",
        action="store_true",
        help="also search model error (plant parameters within +-20%%) and the controller's current estimate",
    )
    _add_gain_flags(fa)
    fa.add_argument(
        "--rd", type=float, default=0.4, help="reference yaw rate r_d [rad/s] (default: %(default)s)"
    )
    fa.add_argument("--devices", type=int, help="devices (CPU: host devices; default: one per core)")
    fa.add_argument("--out", default="results/falsify", help="output folder (default: %(default)s)")
    fa.set_defaults(func=_falsify)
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
