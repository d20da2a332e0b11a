"""The ``auvjax`` command line: parse, validate, call, write. No dynamics here.

Every mistake in the input is reported as one line on stderr with exit code 2, before any compute.
The program turns on JAX's 64-bit mode (float64 checks and references need it; float32 sweeps
cast explicitly); importing the library does not.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import re
import sys
from pathlib import Path

from .systems.params import Vehicle
from .systems.schema import InvalidInput


class _Parser(argparse.ArgumentParser):
    """argparse that raises instead of printing usage, so every error is one line, and reads a
    negative number in scientific notation (``-1e-3``) as a value, not a flag, as Python 3.13's
    argparse does (3.11's takes only ``-1`` and ``-0.5``)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d")

    def error(self, message: str):
        raise InvalidInput(f"{self.prog}: error: {message}")


# --- the vehicle, reference and gains a study runs with -------------------------------------------


def _add_vehicle_flags(p: argparse.ArgumentParser, gains: bool = False, rd: bool = False) -> None:
    g = p.add_argument_group("vehicle and reference (default: the paper's, or --spec's [base])")
    for name, default in Vehicle()._asdict().items():
        g.add_argument(f"--{name}", type=float, default=None, help=f"(paper: {default:g})")
    g.add_argument("--ud", type=float, default=None, help="reference surge speed u_d [m/s] (paper: 5)")
    if rd:
        g.add_argument("--rd", type=float, default=None, help="reference yaw rate r_d [rad/s] (paper: 0.4)")
    g.add_argument(
        "--spec",
        help="read the vehicle, u_d (and r_d, gains where the command takes them) from a sweep spec's [base]",
    )
    if gains:
        k = p.add_argument_group("gains (default: the paper's; k2 tied to k1 m11/m22 by (10))")
        k.add_argument("--k1", type=float, default=None)
        k.add_argument("--k2", type=float, default=None)
        k.add_argument("--k3", type=float, default=None)
        k.add_argument("--k4", type=float, default=None)


def _spec_base(args: argparse.Namespace) -> dict:
    if not getattr(args, "spec", None):
        return {}
    from .studies import spec as spec_mod

    return dict(spec_mod.load(args.spec).base)


def _study(args: argparse.Namespace, keys=("k1", "k2", "k3", "k4", "r_d")) -> tuple[dict, dict]:
    """``(vehicle and u_d, gains and r_d)`` from the flags, then ``--spec``'s ``[base]``, then the
    paper's; checked against the inputs' ranges."""
    from .systems.inputs import COMMON

    spec_base = _spec_base(args)
    vehicle = {}
    for name in (*Vehicle._fields, "u_d"):
        flag = getattr(args, "ud" if name == "u_d" else name, None)
        value = flag if flag is not None else spec_base.get(name)
        if value is not None:
            vehicle[name] = float(value)
    COMMON.validate(vehicle)
    rest = {}
    for name in keys:
        flag = getattr(args, "rd" if name == "r_d" else name, None)
        value = flag if flag is not None else spec_base.get(name)
        if value is not None:
            _magnitude(f"--{'rd' if name == 'r_d' else name}", value)
            rest[name] = float(value)
    return vehicle, rest


def _magnitude(flag: str, value: float) -> None:
    """A gain or reference rate given by a flag: finite, and within the inputs' bounds
    (:meth:`~auvjax.systems.schema.InputSpec.check`, the one rule for every input)."""
    from .systems.schema import InputSpec

    if not math.isfinite(value):
        raise InvalidInput(f"{flag} must be a finite number, got {value}")
    InputSpec(flag, None, "real").check(value)


def _gains(vehicle: dict, given: dict):
    """The gains of laws (3), (4): given ones, the paper's otherwise, k2 tied for this vehicle."""
    from .studies.scenarios import vehicle_of
    from .systems.params import Gains

    v = vehicle_of(vehicle)
    tied = Gains.tied(k1=given.get("k1", 1.0), k3=given.get("k3", 3.0), k4=given.get("k4", 2.0), vehicle=v)
    if "k2" in given:
        return tied._replace(k2=given["k2"])
    _magnitude("k2 (tied: k1 m11 / m22; give --k2)", float(tied.k2))
    return tied


def _vehicle_line(vehicle: dict) -> str:
    from .studies.scenarios import describe

    return f"vehicle {describe(vehicle)}" + ("" if vehicle else " (the paper's)")


def _system_for(args: argparse.Namespace):
    """The System of ``--controller`` (the paper's law by default, or the spec's)."""
    from .systems import registry

    name = getattr(args, "controller", None)
    base_dir = None
    if name is None and getattr(args, "spec", None):
        from .studies import spec as spec_mod

        s = spec_mod.load(args.spec)
        if len(s.systems) == 1:
            return next(iter(s.systems.values()))
    if name is None:
        return registry.paper()
    if ":" in name:
        base_dir = Path.cwd()
    return registry.system(registry.resolve_controller(name, base_dir))


def _positive(name: str, value: float, unit: str = "") -> None:
    from .systems.schema import InputSpec

    if not (math.isfinite(value) and value > 0):
        raise InvalidInput(f"{name} must be a finite number > 0{unit}, got {value}")
    InputSpec(name, None, "positive", unit.strip()).check(value)  # (the inputs' bounds)


#: What the running command holds until it ends (the lock on its output folder).
_HELD = contextlib.ExitStack()
#: Output folders the running command created: removed again if it is refused and they hold
#: nothing but its lock.
_CREATED: list[Path] = []


def _out(path: str | Path) -> Path:
    """The command's output folder: created, checked writable, and locked until the command ends
    (a second writer into it is refused, naming this one)."""
    from .sim.store import FolderLock

    out = _made(path)
    _HELD.enter_context(FolderLock(out))
    return out


def _made(path: str | Path) -> Path:
    """:func:`~auvjax.sim.store.output_folder`, remembered when it is new: a refused command
    removes it again if it left it empty (:func:`_remove_unused`)."""
    from .sim.store import output_folder

    new = not Path(path).exists()
    out = output_folder(path)
    if new:
        _CREATED.append(out)
    return out


def _remove_unused(folders: list[Path]) -> None:
    """Remove the folders a refused command created, where it wrote nothing but its lock."""
    for folder in folders:
        with contextlib.suppress(OSError):
            if {p.name for p in folder.iterdir()} <= {".auvjax.lock"}:
                (folder / ".auvjax.lock").unlink(missing_ok=True)
                folder.rmdir()


# --- commands -----------------------------------------------------------------------------------


def _reproduce(args: argparse.Namespace) -> int:
    from .studies import paper
    from .viz import plots

    if not (math.isfinite(args.csv_dt) and args.csv_dt > 0):
        raise InvalidInput(f"--csv-dt must be > 0 s, got {args.csv_dt}")
    vehicle, rest = _study(args, keys=("r_d",))
    inputs = {**vehicle, **rest}
    paper.validate_horizon(args.dt, args.t_final)
    paper.check_size(args.dt, args.t_final)
    paper.SYSTEM.schema.validate(inputs)

    out = _out(args.out)
    df = paper.timeseries(paper.run(inputs, dt=args.dt, t_final=args.t_final))
    every = max(1, round(args.csv_dt / float(df["t"].iloc[1])))
    df.iloc[::every].to_csv(out / "timeseries.csv", index=False, float_format="%.9g")
    # the summary's tail window covers a period 2 pi / r_d of the circle where the horizon allows
    # it after the slowest linear mode has decayed by e^-8 (at least half the horizon before it)
    from .studies import horizon as horizon_mod
    from .studies.scenarios import vehicle_of
    from .systems.params import Gains

    v = vehicle_of(vehicle)
    r_d = inputs.get("r_d", 0.4)
    settle, period = (float(a) for a in horizon_mod.needs(Gains.tied(vehicle=v), r_d, v))
    room = args.t_final - min(settle if math.isfinite(settle) else 0.0, args.t_final / 2)
    tail = min(max(10.0, period), room)
    if tail < period * (1 - 1e-9):
        print(
            f"auvjax: warning: the summary's tail window ({tail:.3g} s) is shorter than the period "
            f"2 pi / r_d = {period:.3g} s: its tail errors depend on the phase; use --t-final "
            f"{math.ceil(period + (settle if math.isfinite(settle) else period))} or more",
            file=sys.stderr,
        )
    summary = paper.summary(df, tail=tail)
    summary["csv_every_n_steps"] = every
    summary["inputs"] = inputs
    summary["vehicle"] = _vehicle_line(vehicle)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    for name, plot in plots.PAPER_FIGURES.items():
        fig, _ = plot(df)
        plots.save(fig, out / name)

    settle = summary["settling_time_s"]
    print(f"{_vehicle_line(vehicle)}, r_d={rest.get('r_d', 0.4):g}")
    print(f"wrote {out}/timeseries.csv, summary.json and {len(plots.PAPER_FIGURES)} figures")
    print(
        f"final position error {summary['final_pos_err']:.4g} m, "
        f"max over last {summary['tail_window_s']:.3g} s {summary['tail_pos_err']:.4g} m, "
        f"below {summary['settling_threshold_m']:g} m after "
        + (f"{settle:.2f} s" if settle is not None else "never")
        + f"; peak |F_u| {summary['peak_abs_F_u']:.1f} N, |F_r| {summary['peak_abs_F_r']:.1f} N m"
    )
    return 0


def _configure_devices(n: int | None) -> list:
    """Choose the JAX devices before the backend starts; on a CPU, ``n`` host devices (default:
    one per core) so that every core works."""
    import os

    cores = os.cpu_count() or 1
    if n is not None and n < 1:
        raise InvalidInput(f"--devices must be >= 1, got {n}")
    if n is not None and n > cores:
        raise InvalidInput(
            f"--devices {n} is more than the {cores} cores here: on a CPU each device is a host thread "
            "pool, and more of them than cores only adds overhead (an accelerator's devices are its chips)"
        )
    _host_devices(n or cores)
    from .sim.engine import local_devices

    return local_devices(n)


def _host_devices(n: int) -> None:
    """On a CPU, run ``n`` host devices (must precede the backend's start)."""
    import jax

    jax.config.update("jax_num_cpu_devices", n)


def _sweep(args: argparse.Namespace) -> int:
    from .studies import spec as spec_mod
    from .studies import sweep

    _freeze_imports()  # (pandas, pyarrow and the engine with it)
    spec = spec_mod.load(args.spec, max_cases=args.max_cases)
    sweep.feasible(spec)
    if args.resume and args.overwrite:
        raise InvalidInput("--resume and --overwrite exclude each other")
    if args.chunk < 1:
        raise InvalidInput(f"--chunk must be >= 1, got {args.chunk}")
    devices = _configure_devices(args.devices)
    from .sim.store import output_folder

    out = output_folder(args.out or Path("results") / spec.name)  # run_sweep locks it
    where = f"the dask cluster {args.scheduler}" if args.scheduler else f"{len(devices)} device(s)"
    systems = ", ".join(f"{c} ({type(s).__name__})" for c, s in spec.systems.items())

    def announce(spec, step) -> None:  # once the folder is ours (a second writer prints nothing)
        if step is not None:
            print(
                f"step {spec.sim.dt:g} s: the largest meeting [sim].accuracy = {spec.accuracy:g} m on a "
                f"pilot of {step['pilot_samples']} cases"
            )
        steps = spec.sim.steps[0]
        print(f"sweep {spec.name}: {spec.n_cases:,} cases x {steps:,} steps of {systems} on {where}")

    meta = sweep.run_sweep(
        spec,
        out,
        resume=args.resume,
        overwrite=args.overwrite,
        devices=devices,
        chunk=args.chunk,
        progress=not args.no_progress,
        scheduler=args.scheduler,
        announce=announce,
    )
    rate = meta["traj_steps_per_s"]
    if meta["chunks_resumed"] == meta["n_chunks"]:
        print("every case was already computed: nothing run; figures, worst cases and metadata written again")
    print(
        f"wrote {out}/{meta['results']} ({meta['n_cases']:,} rows), metadata.json, spec.toml"
        + (f" and {len(meta['figures'])} figure(s)" if meta["figures"] else "")
    )
    print(
        f"wall {meta['wall_s']:.1f} s"
        + (f", {rate / 1e6:.3g} M trajectory-steps/s (compilation included)" if rate else "")
        + f", success rate {meta['success_rate']:.1%}"
        + (
            f" (95% [{meta['success_rate_ci'][0]:.1%}, {meta['success_rate_ci'][1]:.1%}])"
            if meta.get("success_rate_ci")
            else " (averaged over the grid)"
        )
        + f", status {meta['status_counts']}"
    )
    horizon = meta.get("horizon")
    if horizon and horizon["warning"]:
        print(f"warning: {horizon['warning']}", file=sys.stderr)
    guard = meta["accuracy_guard"]
    if guard and guard["warning"]:
        print(f"warning: {guard['warning']}", file=sys.stderr)
    return 0


def _estimate(args: argparse.Namespace) -> int:
    from .studies import estimate
    from .studies import spec as spec_mod
    from .studies.budget import MAX_CASES
    from .viz import plots

    spec = spec_mod.load(args.spec)
    if not 1 <= args.budget <= MAX_CASES:
        raise InvalidInput(
            f"--budget must be between 1 and {MAX_CASES:,} cases (held in memory), got {args.budget:,}"
        )
    out = _out(args.out or f"results/{spec.name}-estimate")  # (before the compute: a refusal loses none)
    result = estimate.estimate(spec, args.metric, args.threshold, args.budget, args.seed, args.method)
    samples = result.pop("samples")
    samples.to_parquet(out / "samples.parquet", index=False)
    fig, _ = plots.estimate_figure(result, samples, [a.name for a in spec.random], spec.name)
    plots.save(fig, out / "estimate.png")
    (out / "estimate.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    p = result["p"]
    what = f"P({args.metric} > {args.threshold:g}) under {spec.name}'s [random] inputs"
    if result["degenerate"]:
        print(f"{what}: degenerate: {result['degenerate']}")
    else:
        extra = ""
        if result["method"] == "ce":
            extra = (
                f"; effective sample size {result['ess']:.3g}, as precise as "
                f"{result['mc_equivalent_simulations']:,.0f} plain Monte Carlo draws"
            )
        print(
            f"{what}: {p:.3g} (95% [{result['ci_low']:.3g}, {result['ci_high']:.3g}], {result['interval']}; "
            f"{result['n_simulations']:,} simulations, {result['method']}{extra})"
        )
    print(f"wrote {out}/estimate.json, estimate.png and samples.parquet")
    return 0


def _trajectory(args: argparse.Namespace) -> int:
    from .studies import spec as spec_mod
    from .studies import trajectory

    spec = spec_mod.load(args.spec, max_cases=args.max_cases)
    if args.every is not None and args.every < 1:
        raise InvalidInput(f"--every must be >= 1, got {args.every}")
    if not 0 <= args.case < spec.n_cases:
        raise InvalidInput(f"--case must be a case index in [0, {spec.n_cases}), got {args.case}")
    _configure_devices(1)
    out = _out(args.out or Path("results") / spec.name / "trajectories" / f"case_{args.case}")
    rec = trajectory.write(spec, args.case, out, args.every)
    m = rec["metrics"]
    print(
        f"case {args.case} of {spec.name} ({rec['controller']}): status {m['status']}, tail_pos_err "
        f"{m['tail_pos_err']:.4g} m, final_pos_err {m['final_pos_err']:.4g} m, peak_F_u {m['peak_F_u']:.4g} N"
    )
    print(f"wrote {out}/timeseries.csv, case.json and 4 figures")
    return 0


def _bench(args: argparse.Namespace) -> int:
    if args.cases < 1 or not (math.isfinite(args.tol) and args.tol > 0) or args.repeats < 1:
        raise InvalidInput("--cases and --repeats must be >= 1 and --tol > 0")
    _configure_devices(args.devices)
    from .studies import bench

    out = _out(args.out)
    print(f"machine: {bench.machine()}")
    rows = bench.benchmark(
        n_cases=args.cases,
        n_numpy=min(args.cases, 1024),
        n_diffrax=min(args.cases, 2048),
        tol=args.tol,
        repeats=args.repeats,
    )
    table = bench.table(rows)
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


def _conditions(args: argparse.Namespace) -> int:
    from .studies.scenarios import vehicle_of
    from .systems import theorem

    vehicle, rest = _study(args)
    if "k1" not in rest:
        raise InvalidInput("--k1 is required (or a k1 in --spec's [base])")
    if "r_d" not in rest:
        raise InvalidInput("--rd is required (or an r_d in --spec's [base])")
    gains = _gains(vehicle, rest)
    v = theorem.verdict(gains, rest["r_d"], vehicle_of(vehicle))
    v["vehicle"] = {k: float(x) for k, x in vehicle_of(vehicle)._asdict().items()}
    v["vehicle"]["u_d"] = vehicle.get("u_d", 5.0)  # (u_d does not enter the conditions)
    if args.json:
        print(json.dumps(v, indent=2))
        return 0
    k = v["inputs"]
    print(
        f"Theorem 1 for k1={k['k1']:g}, k2={k['k2']:g}, k3={k['k3']:g}, k4={k['k4']:g}, r_d={k['r_d']:g}, "
        f"{_vehicle_line(vehicle)}:"
    )
    for name, margin in v["margins"].items():
        ok = name not in v["failed"]
        print(f"  {'holds ' if ok else 'FAILS '} {name:<22s} margin {margin:+.6g}")
    print("all conditions hold: the theorem applies" if v["holds"] else f"fails: {', '.join(v['failed'])}")
    return 0


#: With --epsilon, the share of a claim's cases assumed judgeable (the horizon leaves about 5% of
#: the check's cases undecided); a shortfall is reported, never hidden.
UNDECIDED_MARGIN = 0.9


def _check(args: argparse.Namespace) -> int:
    from .studies import confidence

    if not (math.isfinite(args.confidence) and 0 < args.confidence < 1):
        raise InvalidInput(f"--confidence must be a number in (0, 1), e.g. 0.99, got {args.confidence}")
    if args.epsilon is not None:
        if not (math.isfinite(args.epsilon) and 0 < args.epsilon < 1):
            raise InvalidInput(f"--epsilon must be a probability in (0, 1), e.g. 1e-3, got {args.epsilon}")
        if args.samples is not None:
            raise InvalidInput("give --samples or --epsilon (which chooses the samples), not both")
        if args.gains:
            raise InvalidInput("--epsilon chooses how many gain sets to draw; with --gains they are given")
    if args.samples is None:
        args.samples = 512
        if args.epsilon is not None:  # enough cases for the claim judged on the fewest of them
            from .studies.check import CLAIMS, CheckConfig

            need = confidence.samples_for(args.epsilon, args.confidence, len(CLAIMS))
            share = min(CheckConfig.zero_current_share, 1 - CheckConfig.zero_current_share)
            args.samples = math.ceil(need / (share * UNDECIDED_MARGIN))
    from .studies.budget import MAX_CASES, count

    if not 1 <= args.samples <= MAX_CASES:
        got = count(args.samples)
        if args.epsilon is not None:
            got += f" (what --epsilon {args.epsilon:g} needs at --confidence {args.confidence:g})"
        raise InvalidInput(f"--samples must be between 1 and {MAX_CASES:,}, got {got}")
    if not (math.isfinite(args.vc_max) and args.vc_max >= 0):
        raise InvalidInput(f"--vc-max must be a finite speed >= 0 m/s, got {args.vc_max}")
    vehicle, _ = _study(args, keys=())
    system = _system_for(args)
    _configure_devices(args.devices)
    from .studies import check
    from .studies.scenarios import vehicle_of
    from .systems import theorem
    from .systems.params import Gains
    from .viz import plots

    cfg = check.CheckConfig(
        samples=args.samples, seed=args.seed, vc_max=args.vc_max, base=vehicle, confidence=args.confidence
    )
    gains = None
    if args.gains:
        gains = _read_gains(args.gains)
    out = _out(args.out)  # (before the compute: a refusal loses none)
    report, table = check.run_check(cfg, gains=gains, system=system)
    if args.search == "gradient":
        report = check.gradient_search(report, table, cfg, system=system)
    df, inputs = check.worst_case_frame(report, table, cfg, system)
    g = Gains(*(inputs[k] for k in Gains._fields))
    bound = float(theorem.lyapunov_bound(g, inputs["r_d"], inputs["V_C"], vehicle_of(vehicle)))
    what = "first counterexample" if report["counterexamples"] else "worst case (largest tail error / bound)"
    names = [n for n in inputs if n not in vehicle]
    lines = [", ".join(f"{k}={inputs[k]:.3g}" for k in part) for part in (names[:5], names[5:])]
    title = f"auvjax check ({system.name}), {what}\n" + "\n".join(lines) + f"\n{_vehicle_line(vehicle)}"
    fig, _ = plots.case_figure(df, title, bound)
    plots.save(fig, out / "worst_case.png")
    (out / "check.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    n_bad = len(report["counterexamples"])
    cons = report["conservatism"]
    print(
        f"checked {report['n_cases']:,} cases of {system.name} "
        f"({'given gain sets' if report['planted'] else 'gain sets satisfying Theorem 1'}, "
        f"V_C <= {args.vc_max:g} m/s, seed {args.seed}, {_vehicle_line(vehicle)}); "
        f"{report['undecided']} too slow for the horizon to judge convergence, "
        f"{report['bound_not_judged_short_tail']} more under a current whose circle is slower than the "
        f"{report['config']['tail']:g} s tail window (their bound claim is not judged)"
    )
    print(f"claims failed: {report['claims']}")
    if report["violating_conditions"]:
        print(
            f"note: {report['violating_conditions']} of the given gain sets violate Theorem 1's conditions "
            "for this vehicle: the theorem claims nothing for them, and a claim failed there is no "
            "counterexample to it (check.json: conditions_hold)",
            file=sys.stderr,
        )
    g = report["guarantee"]
    print(
        f"what the sampled cases license, with confidence {g['confidence']:g} for the "
        f"{g['bonferroni_claims']} claims together (Bonferroni; one-sided Clopper-Pearson), about the "
        "check's sampling distribution, not a worst case over the box:"
    )
    for c, v in g["claims"].items():
        print(
            f"  P({c} fails) <= {v['epsilon']:.3g}  ({v['counterexamples']} of {v['n_cases']:,} cases: "
            f"{v['judged_on']})"
        )
    if args.epsilon is not None:
        short = [c for c, v in g["claims"].items() if v["epsilon"] > args.epsilon]
        if short:
            print(
                f"warning: --epsilon {args.epsilon:g} not certified for {', '.join(short)}", file=sys.stderr
            )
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


def _read_gains(path: str):
    """A gains CSV (columns k1, k2, k3, k4, r_d, a row per gain set), each value checked as an
    input of the paper's law; a refusal names the file and the line."""
    import io
    import warnings

    import pandas as pd

    from .systems.inputs import common_schema
    from .systems.schema import read_text
    from .systems.yang_li import CONTROLLER

    text = read_text(path, "--gains")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", pd.errors.ParserWarning)  # a row longer than the header
            gains = pd.read_csv(io.StringIO(text), index_col=False, skip_blank_lines=False)
    except pd.errors.ParserWarning:
        raise InvalidInput(f"cannot read --gains {path}: a row has more values than its header") from None
    except ValueError as exc:
        raise InvalidInput(f"cannot read --gains {path}: {str(exc).strip().splitlines()[0]}") from None
    cols = ["k1", "k2", "k3", "k4", "r_d"]
    missing = set(cols) - set(gains.columns)
    if missing:
        raise InvalidInput(f"--gains needs the columns k1, k2, k3, k4, r_d; missing {sorted(missing)}")
    gains = gains[~gains.isna().all(axis=1)]  # blank lines (kept until now: the lines are counted)
    if gains.empty:
        raise InvalidInput(f"--gains {path} holds no gain sets (a header, no rows)")
    try:
        values = {c: gains[c].to_numpy(float) for c in cols}
    except (TypeError, ValueError):
        raise InvalidInput(f"--gains {path}: the columns {', '.join(cols)} must hold numbers") from None
    schema = common_schema(CONTROLLER.gain_specs())
    for name, kind, why in CONTROLLER.restrict:
        schema = schema.restrict(name, kind, why)
    for name, column in values.items():
        try:
            schema[name].check(column)  # the whole column at once; its first bad line if it fails
        except InvalidInput:
            for line, value in zip(gains.index + 2, column, strict=True):  # (line 1: the header)
                try:
                    schema[name].check(value)
                except InvalidInput as exc:
                    raise InvalidInput(f"--gains {path}, line {line}: {exc}") from None
    return gains[cols].astype(float).reset_index(drop=True)


def _iss(args: argparse.Namespace) -> int:
    _positive("--vc-max", args.vc_max, " m/s")
    vehicle, rest = _study(args)
    r_d = rest.get("r_d", 0.4)
    _positive("--rd", r_d, " rad/s (the controller divides by r_d)")
    gains = _gains(vehicle, rest)
    system = _system_for(args)
    _configure_devices(args.devices)
    from .studies import budget, iss
    from .studies.scenarios import vehicle_of
    from .systems import theorem
    from .viz import plots

    for flag, value in (("--t-final", args.t_final), ("--tail", args.tail)):
        if value is not None:
            _positive(flag, value, " s")
    if args.t_final is not None and args.tail is not None and args.tail >= args.t_final:
        raise InvalidInput(f"--tail must be shorter than --t-final, got {args.tail} >= {args.t_final}")
    v = theorem.verdict(gains, r_d, vehicle_of(vehicle))
    t_final, tail, warning = iss.horizon(gains, r_d, vehicle_of(vehicle), args.t_final, args.tail)
    sim = iss.sim_config(t_final, tail)
    sim.validate()
    budget.check_steps(sim.steps[0], 1, "shorten --t-final")
    out = _out(args.out)  # (before the compute: a refusal loses none)
    if warning:
        print(warning, file=sys.stderr)
    df = iss.iss_table(
        gains, r_d=r_d, vc_max=args.vc_max, base=vehicle, system=system, t_final=t_final, tail=tail
    )
    s, c = iss.slope(df)
    df.to_csv(out / "iss.csv", index=False, float_format="%.6g")
    g = ", ".join(f"{k}={val:.3g}" for k, val in gains._asdict().items())
    verdict = "conditions hold" if v["holds"] else "conditions fail: " + ", ".join(v["failed"])
    title = (
        f"ISS bounds for {g}, r_d={r_d:g} ({verdict})\n{_vehicle_line(vehicle)}; "
        f"max over the last {tail:.3g} s of {t_final:.3g} s"
    )
    fig, _ = plots.iss_curves(df, s, c, title=title)
    plots.save(fig, out / "iss.png")
    last = df.iloc[-1]
    print(_vehicle_line(vehicle))
    print(
        f"V_C = {last['V_C']:g} m/s: empirical {last['empirical_bound']:.4g} m, analytic "
        f"{last['analytic_bound']:.4g} m, Lyapunov {last['lyapunov_bound']:.4g} m; "
        + (
            f"empirical slope {s:.4g} m per m/s"
            if math.isfinite(s)
            else "no empirical slope: fewer than two currents gave a finite tail error (the loop diverged)"
        )
    )
    print(f"horizon {t_final:.4g} s, tail window {tail:.4g} s; wrote {out}/iss.csv and iss.png")
    return 0


def _regions(args: argparse.Namespace) -> int:
    from .studies import regions
    from .viz import plots

    spec = regions.load(args.regions_spec)
    vehicle, _ = _study(args, keys=())
    _configure_devices(args.devices)
    out = _out(args.out or Path("results") / spec.name)
    all_areas = []
    print(_vehicle_line(vehicle))
    for plane in spec.planes:
        df = regions.evaluate_plane(
            plane, samples=spec.samples, vc_max=spec.vc_max, seed=spec.seed, base=vehicle
        )
        df.to_csv(out / f"{plane.name}.csv", index=False, float_format="%.6g")
        a = regions.areas(df)
        a.insert(0, "plane", plane.name)
        all_areas.append(a)
        fixed = ", ".join(f"{k}={v:g}" for k, v in plane.fixed.items())
        tied = "" if "k2" in (plane.x, plane.y, *plane.fixed) else ", k2 tied"
        title = (
            f"{plane.x} x {plane.y} ({fixed}{tied}): {spec.samples} random initial states per cell, "
            f"half with V_C <= {spec.vc_max:g} m/s;\n{int(df['counterexample'].sum())} counterexample cells; "
            f"{_vehicle_line(vehicle)}"
        )
        line = regions.tie_line(df, vehicle) if (plane.x, plane.y) == ("k1", "k2") else None
        fig, _ = plots.regions(df, plane.x, plane.y, title, tie_line=line)
        plots.save(fig, out / f"{plane.name}.png")
        print(f"{plane.name}: {int(df['counterexample'].sum())} counterexample cells")
    import pandas as pd

    table = pd.concat(all_areas, ignore_index=True)
    table.to_csv(out / "areas.csv", index=False, float_format="%.4g")
    print(table.to_string(index=False))
    print(f"wrote {out}/: a PNG and a CSV per plane, and areas.csv")
    return 0


def _report(args: argparse.Namespace) -> int:
    from .sim.store import FolderLock
    from .viz import report

    if args.output is not None:  # a file in a folder that can be written, checked before the page is built
        target = Path(args.output)
        if target.is_dir():
            raise InvalidInput(f"--output {target} is a folder; name the page's file: {target}/report.html")
        _made(target.parent)  # (removed again if DIR turns out to hold no sweep)
    if Path(args.dir).is_dir():  # not while a sweep is writing it
        _HELD.enter_context(FolderLock(args.dir))
    path = report.write(args.dir, args.output)
    print(f"wrote {path}")
    return 0


def _falsify(args: argparse.Namespace) -> int:
    from .studies import falsify
    from .viz import plots

    vehicle, rest = _study(args)
    system = _system_for(args)
    takes_k = all(k in system.schema for k in ("k1", "k2", "k3", "k4"))
    if not takes_k and any(k in rest for k in ("k1", "k2", "k3", "k4")):
        raise InvalidInput(f"--k1 .. --k4 are gains of the paper's law; {system.name} does not take them")
    fixed = dict(vehicle)
    if takes_k:
        fixed.update(_gains(vehicle, rest)._asdict())
    fixed["r_d"] = rest.get("r_d", 0.4)
    fixed.update({k: v for k, v in _spec_base(args).items() if k in system.schema and k not in fixed})
    system.schema.validate(fixed)
    _configure_devices(args.devices)
    # the horizon adapts: the tail window covers a period 2 pi / r_d of the circle, and before it
    # at least 24 s and, for the paper's law, the time its slowest linear mode needs (e^-8)
    from .studies import horizon as horizon_mod
    from .studies.scenarios import vehicle_of

    tail = float(max(10, math.ceil(2 * math.pi / fixed["r_d"])))
    pre = 24.0
    if takes_k:
        gains = _gains(vehicle, rest)
        settle = float(horizon_mod.needs(gains, fixed["r_d"], vehicle_of(vehicle))[0])
        pre = max(pre, float(math.ceil(settle)) if math.isfinite(settle) else pre)
    cfg = falsify.SearchConfig(
        t_final=tail + pre,
        tail=tail,
        metric=args.metric,
        vc_max=args.vc_max,
        budget=args.budget,
        restarts=args.restarts,
        seed=args.seed,
        fixed=tuple(fixed.items()),
        search=(*falsify.BOXED, "V_C", "beta_C", *(falsify.STRESSOR_SEARCH if args.stressors else ())),
    )
    cfg.validate()
    out = _out(args.out)  # (before the compute: a refusal loses none)
    result = falsify.search(cfg, system)
    worst = falsify.reproducer(result, cfg, system)
    (out / "falsify.json").write_text(
        json.dumps(
            {**result, "vehicle": _vehicle_line(vehicle), "worst_case": worst}, indent=2, default=float
        )
        + "\n"
    )
    fig, _ = plots.convergence(
        {
            "gradient ascent (Adam, vmapped restarts)": result["gradient"]["history"],
            "random sampling": result["random"]["history"],
        },
        cfg.metric,
        f"worst-case search for {cfg.metric} ({system.name}), V_C <= {cfg.vc_max:g} m/s, seed {cfg.seed}",
    )
    plots.save(fig, out / "convergence.png")
    df = falsify.trajectory(worst["inputs"], cfg, system)
    names = [n for n in worst["inputs"] if n not in vehicle]
    lines = [", ".join(f"{k}={worst['inputs'][k]:.3g}" for k in part) for part in (names[:8], names[8:])]
    title = f"worst {cfg.metric} found ({worst['found_by']}, {system.name})\n" + "\n".join(lines)
    fig, _ = plots.case_figure(df, title + f"\n{_vehicle_line(vehicle)}")
    plots.save(fig, out / "worst_case.png")
    g, r = result["gradient"]["best"], result["random"]["best"]
    print(
        f"{cfg.metric} of {system.name}: gradient ascent {g:.6g}, random sampling {r:.6g} "
        f"({result['simulations']:,} simulations each; {_vehicle_line(vehicle)}; horizon "
        f"{cfg.t_final:g} s, tail window {cfg.tail:g} s)"
    )
    print(f"wrote {out}/falsify.json, convergence.png and worst_case.png")
    return 0


def _certify(args: argparse.Namespace) -> int:
    from .studies import certify
    from .studies.scenarios import vehicle_of
    from .viz import plots

    vehicle, rest = _study(args)
    _nominal_only(args)
    v = vehicle_of(vehicle)
    parts = args.partitions
    if len(parts) not in (1, 2):
        raise InvalidInput(f"--partitions takes one or two integers (psi_e and r_e cells), got {len(parts)}")
    r_d = float(rest.get("r_d", 0.4))
    if not r_d > 0:
        raise InvalidInput(f"--rd must be > 0 rad/s (the controller divides by r_d), got {r_d:g}")
    from .studies import iss

    gains = _gains(vehicle, rest)
    t_final, tail, short = iss.horizon(gains, r_d, v, args.t_final, args.tail)
    cfg = certify.CertifyConfig(
        gains=gains,
        r_d=r_d,
        vehicle=v,
        u_d=float(vehicle.get("u_d", 5.0)),
        vc_max=args.vc_max,
        beta_min=args.beta_min,
        beta_max=args.beta_max,
        pos_box=args.pos_box,
        psi_box=args.psi_box,
        vel_box=args.vel_box,
        t_final=float(t_final),
        tail=float(tail),
        dt=args.dt,
        partitions=(parts[0], parts[-1]),
        directions=args.directions,
        basis=args.basis,
    )
    cfg.validate()
    if args.samples < 1 or not 0 <= args.restarts <= args.samples or not 0 <= args.search_steps <= 10_000:
        raise InvalidInput(
            "--samples must be >= 1, --restarts between 0 and --samples, --search-steps between 0 and 10000"
        )
    speeds = _speeds(args.sandwich) if args.sandwich is not None else tuple(
        round(f * cfg.vc_max, 6) for f in (0.25, 0.5, 1.0, 2.5, 5.0)
    )  # fmt: skip
    if any(not (math.isfinite(s) and s >= 0) for s in speeds):
        raise InvalidInput(f"--sandwich speeds must be finite and >= 0 m/s, got {args.sandwich}")
    if len(speeds) > 50:
        raise InvalidInput(f"--sandwich takes at most 50 speeds, got {len(speeds)}")
    if args.search_steps and args.restarts * cfg.steps[0] > 4_000_000:
        raise InvalidInput(
            f"--restarts {args.restarts} x {cfg.steps[0]:,} steps: the gradient search keeps every step of "
            "its restarts for the backward pass, at most 4,000,000 restart-steps; "
            "use fewer --restarts or --search-steps 0"
        )
    work = args.samples * cfg.steps[0] * (1 + len(speeds))
    if work > MAX_CHECK_STEPS:
        raise InvalidInput(
            f"--samples {args.samples:,} x {cfg.steps[0]:,} steps x {1 + len(speeds)} speeds is {work:,} "
            f"trajectory-steps to check, more than {MAX_CHECK_STEPS:,} (about ten minutes here): "
            "use fewer --samples or --sandwich speeds"
        )
    out = _out(args.out)
    if short:  # the tail may still hold a transient: its bound is not an ultimate one
        print(short.replace("empirical bound", "ultimate bound"), file=sys.stderr)
    print(
        f"certify: {cfg.partitions[0]} x {cfg.partitions[1]} heading cells, {cfg.steps[0]:,} RK4 steps of "
        f"{cfg.steps[1]:g} s, V_C <= {cfg.vc_max:g} m/s; {_vehicle_line(vehicle)}",
        flush=True,
    )

    def keep(record):  # the tube is kept even if the checks after it are interrupted
        pending = "the sampled check, the search and the sandwich had not finished"
        (out / "certify.json").write_text(json.dumps({**record, "checks": pending}, indent=2) + "\n")

    result = certify.run(cfg, args.samples, args.restarts, args.search_steps, speeds, args.seed, keep)
    rec, tb, found = result["record"], result["tube"], result["found"]
    (out / "certify.json").write_text(json.dumps(rec, indent=2) + "\n")
    import numpy as np

    cases = certify.draw(cfg, args.samples, args.seed)
    shown = certify.series(cases[np.linspace(0, len(cases) - 1, 24).astype(int)], cfg)
    worst = certify.series(np.array([list(found["worst_case"].values())]), cfg)[:, 0]
    title = (
        f"certified tube: |x_e|, |y_e| <= {cfg.pos_box:g} m, |psi_e| <= {cfg.psi_box:g} rad, "
        f"|u_e|, |v_e|, |r_e| <= {cfg.vel_box:g}, V_C <= {cfg.vc_max:g} m/s; ultimate bound "
        f"{rec['ultimate_bound']:.4g} m, worst found {found['worst']:.4g} m, "
        f"Lyapunov {rec['lyapunov_bound']:.4g} m; {_vehicle_line(vehicle)}"
    )
    fig, _ = plots.tube(tb.t, tb.bound, found["peaks"], shown, worst, cfg.tail, rec["lyapunov_bound"], title)
    plots.save(fig, out / "tube.png")
    written = "certify.json and tube.png"
    if rec["sandwich"]:
        import pandas as pd

        fig, _ = plots.sandwich(
            pd.DataFrame(rec["sandwich"]),
            f"ultimate bound over the last {cfg.tail:.3g} s of {cfg.t_final:.3g} s across V_C "
            f"(box as in tube.png; {_vehicle_line(vehicle)})",
        )
        plots.save(fig, out / "sandwich.png")
        written = "certify.json, tube.png and sandwich.png"
    print(
        f"ultimate bound over the last {cfg.tail:.3g} s: certified {rec['ultimate_bound']:.6g} m, "
        f"worst found {found['worst']:.6g} m (ratio {rec['ratio_to_found']:.3f}), "
        f"Lyapunov {rec['lyapunov_bound']:.6g} m, "
        f"analytic {rec['analytic_bound']:.6g} m; {found['samples']:,} samples inside the tube: "
        f"{'yes' if rec['samples_inside'] else 'NO'}; tube in {tb.seconds:.1f} s"
    )
    for row in rec["sandwich"]:  # the relations as found (a short horizon's tail may exceed Lyapunov's)
        first = "<=" if row["found"] <= row["certified"] else ">"
        second = "<=" if row["certified"] <= row["lyapunov"] else ">"
        print(
            f"  V_C = {row['V_C']:g}: found {row['found']:.4g} {first} certified {row['certified']:.4g} "
            f"{second} Lyapunov {row['lyapunov']:.4g} m (analytic {row['analytic']:.4g})"
        )
    print(f"wrote {out}/{written}")
    return 0


def _nominal_only(args: argparse.Namespace) -> None:
    """Refuse a --spec whose loop is not the one certify certifies (the paper's, nominal)."""
    if not getattr(args, "spec", None):
        return
    from .studies import spec as spec_mod
    from .studies.spec import SystemChoice
    from .systems import inputs
    from .systems.disturbance import features

    spec = spec_mod.load(args.spec)
    base = dict(spec.base)
    on = [name for name, active in features(base)._asdict().items() if active]
    on += [n for n in inputs.FACTORS if inputs.active(base, n)]
    if spec.system.controllers != SystemChoice().controllers:
        on.append(f"controller {', '.join(spec.system.controllers)}")
    if on:
        raise InvalidInput(
            f"{args.spec}: auvjax certify covers the paper's nominal loop only; the spec's loop has "
            f"{', '.join(on)} (saturation, model error, estimates, noise and other controllers are "
            "not certified: remove them from [base] / [system])"
        )


#: The most trajectory-steps `auvjax certify` simulates to check its tube (about 10 minutes here).
MAX_CHECK_STEPS = 2_000_000_000


def _speeds(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip()) if text.strip() else ()
    except ValueError:
        raise InvalidInput(f"--sandwich takes comma-separated speeds in m/s (or ''), got {text!r}") from None


def _box(text: str) -> tuple[str, tuple[float, float]]:
    name, sep, rng = text.partition("=")
    lo, sep2, hi = rng.partition(":")
    try:
        if not (sep and sep2 and name):
            raise ValueError
        return name, (float(lo), float(hi))
    except ValueError:
        raise InvalidInput(f"--box must be GAIN=LO:HI (e.g. k1=0.1:5), got {text!r}") from None


def _tune(args: argparse.Namespace) -> int:
    from .studies import spec as spec_mod
    from .studies import tune

    spec = spec_mod.load(args.spec) if args.spec else tune.default_spec()
    if args.controller:
        spec = tune.with_controller(spec, args.controller)
    system = next(iter(spec.systems.values()))
    objective = tune.parse_objective(
        args.objective,
        force_limit=args.force_limit,
        force_weight=args.force_weight,
        energy_weight=args.energy_weight,
    )
    cfg = tune.TuneConfig(
        objective=objective,
        theorem=args.theorem,
        budget=args.budget,
        restarts=args.restarts,
        batch=args.batch,
        seed=args.seed,
        lr=args.lr,
        evaluate=args.evaluate,
        boxes=tuple(_box(b) for b in args.box or ()),
        validation=not args.no_validation,
    )
    cfg.validate()
    tune.check_spec(spec, system)  # refused before the output folder is made or anything printed
    _configure_devices(args.devices)
    out = _out(args.out or f"results/tune/{spec.name}")
    print(
        f"tuning {system.name}'s gains for {objective.name} over the operating conditions of {spec.name}: "
        f"{cfg.restarts} restarts x {cfg.batch} cases, {cfg.budget:,} simulations for each search"
        + (", inside Theorem 1's conditions" if cfg.theorem else "")
    )
    result = tune.tune(spec, system, cfg, progress=not args.no_progress)
    tune.write_outputs(result, out)
    ev = result["evaluation"]
    judged_as = f"{objective.stat} of {ev['metric']}"
    parts = []
    for name in ("default", "grid search", "tuned"):
        o = ev[name]["objective"]
        parts.append(f"{name} {o['value']:.4g} [{o['ci_low']:.4g}, {o['ci_high']:.4g}]")
    print(
        f"{judged_as} on {ev['n']:,} fresh cases: "
        + ", ".join(parts)
        + f" ({ev['tuned']['objective']['interval']})"
    )
    gains = ", ".join(f"{k}={v:.4g}" for k, v in result["tuned"]["gains"].items())
    c = result["theorem1"]["tuned"]
    cert = (
        "" if c is None else "; Theorem 1 " + ("holds" if c["holds"] else "fails: " + ", ".join(c["failed"]))
    )
    print(f"tuned gains: {gains}{cert}")
    for other, verdict in ev["tuned beats"].items():
        d = ev["paired"][other]
        pair = (
            ""
            if d is None
            else (
                f"; difference {d['difference']:+.4g} [{d['ci_low']:+.4g}, {d['ci_high']:+.4g}], "
                f"{d['interval']}"
            )
        )
        what = (
            "yes" if verdict["intervals apart"] else ("yes on the same cases" if verdict["paired"] else "no")
        )
        apart = "intervals apart" if verdict["intervals apart"] else "intervals overlap"
        print(f"tuned beats {other}: {what} ({apart}{pair})")
    boxes = result["space"]["boxes"]
    for name, at in result["tuned"]["on_box_face"].items():
        lo, hi = boxes[name]
        if at["set by"] == "(12)":
            print(
                f"note: tuned {name} is at the {at['face']} end of its range [{lo:.4g}, {hi:.4g}], where "
                "Theorem 1's (12) stops holding: the certified optimum lies on the theorem's boundary "
                "(without --theorem the search may go further)"
            )
            continue
        print(
            f"auvjax: warning: tuned {name} is at the {at['face']} end of its box [{lo:.4g}, {hi:.4g}]: "
            f"the optimum may lie beyond it; widen it with --box {name}=LO:HI",
            file=sys.stderr,
        )
    acc = result["accuracy"]
    if not acc["ok"]:
        print(
            f"auvjax: warning: the tuned gains' {acc['metric']} moves by more than 1e-3 + 1% in "
            f"{acc['cases_moved'] + acc['finiteness_changed']} of {acc['cases']} fresh cases (up to "
            f"{acc['max_change']:.3g}) against {acc['against']}: a smaller [sim] dt would judge them better",
            file=sys.stderr,
        )
    print(f"wrote {out}/tune.json, comparison.csv, convergence.png and comparison.png")
    return 0


def _controllers(args: argparse.Namespace) -> int:
    from .systems import registry

    for name, c in registry.CONTROLLERS.items():
        gains = ", ".join(f"{g}={'tied' if d is None else f'{d:g}'}" for g, d in c.gains)
        print(f"{name}: {c.doc}\n    gains: {gains}")
    print('your own: controller = "module:function" in a spec\'s [system] (see the README)')
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .studies.budget import MAX_CASES

    parser = _Parser(prog="auvjax", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=_version())
    parser.add_argument(
        "--no-compile-cache",
        action="store_true",
        help="do not keep compiled kernels between runs (default: in $AUVJAX_CACHE_DIR or "
        "~/.cache/auvjax/jax)",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def devices(p):
        p.add_argument("--devices", type=int, help="devices (CPU: host devices; default: one per core)")

    rep = sub.add_parser(
        "reproduce",
        help="run the paper's Section 4 simulation and draw Figures 3-6",
        description="Run the paper's Section 4 simulation (float64, RK4) and write "
        "timeseries.csv, summary.json and Figures 3-6; any vehicle and reference may be given.",
    )
    rep.add_argument("--out", default="results/paper", help="output folder (default: %(default)s)")
    rep.add_argument("--dt", type=float, default=0.01, help="RK4 step [s] (default: %(default)s)")
    rep.add_argument("--t-final", type=float, default=30.0, help="horizon [s] (default: %(default)s)")
    rep.add_argument(
        "--csv-dt",
        type=float,
        default=0.05,
        help="spacing of the rows of timeseries.csv [s], rounded to whole steps (default: %(default)s)",
    )
    _add_vehicle_flags(rep, rd=True)
    rep.set_defaults(func=_reproduce)

    sw = sub.add_parser(
        "sweep",
        help="run a sweep spec (TOML) through the batch engine",
        description="Run every case of a sweep spec and write results.parquet, metadata.json, "
        "spec.toml, the spec's figures and the worst cases' trajectories. Finished chunks survive "
        "an interruption; --resume finishes the rest.",
    )
    sw.add_argument("spec", help="sweep spec file (see sweeps/)")
    sw.add_argument("--out", help="output folder (default: results/<spec name>)")
    sw.add_argument(
        "--resume",
        action="store_true",
        help="reuse the finished chunks of an interrupted run, or keep a finished sweep's table (same spec)",
    )
    sw.add_argument(
        "--overwrite", action="store_true", help="discard an earlier run's chunks or results and recompute"
    )
    sw.add_argument(
        "--devices", type=int, help="devices to shard over (CPU: host devices; default: one per core)"
    )
    sw.add_argument("--chunk", type=int, default=16384, help="cases per compiled call (default: %(default)s)")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument(
        "--scheduler",
        help="run the chunks on a dask.distributed cluster: ADDRESS (tcp://host:8786) or local:N",
    )
    sw.add_argument(
        "--max-cases",
        type=int,
        default=MAX_CASES,
        help="refuse specs with more cases, before enumerating them (default: %(default)s)",
    )
    sw.set_defaults(func=_sweep)

    tr = sub.add_parser(
        "trajectory",
        help="re-run one case of a sweep spec and draw its trajectory",
        description="Re-run one case of a sweep spec (its controller, stressors, step and dtype) "
        "and write timeseries.csv, case.json (inputs and metrics) and Figures 3-6 of it.",
    )
    tr.add_argument("spec", help="sweep spec file")
    tr.add_argument("--case", type=int, required=True, help="case index (the results table's 'case')")
    tr.add_argument("--every", type=int, help="save every this many steps (default: the spec's traj_every)")
    tr.add_argument("--out", help="output folder (default: results/<spec name>/trajectories/case_N)")
    tr.add_argument("--max-cases", type=int, default=MAX_CASES, help="as for sweep (default: %(default)s)")
    tr.set_defaults(func=_trajectory)

    es = sub.add_parser(
        "estimate",
        help="probability that a metric exceeds a threshold under a spec's random inputs",
        description="P(metric > threshold) when the spec's [random] inputs are drawn from their "
        "distributions (its grid fixed), by cross-entropy importance sampling on the engine (ce) or "
        "plain Monte Carlo (mc), with a 95% interval; writes estimate.json, estimate.png and the "
        "final draws with their weights (samples.parquet).",
    )
    es.add_argument("spec", help="sweep spec file: its [random] inputs and distributions, [base], [sim]")
    es.add_argument("--metric", required=True, help="a metric of the results table, e.g. tail_pos_err")
    es.add_argument("--threshold", type=float, required=True, help="the failure level: metric > threshold")
    es.add_argument("--budget", type=int, default=10_000, help="simulations in all (default: %(default)s)")
    es.add_argument("--seed", type=int, default=0, help="seed of the draws (default: %(default)s)")
    es.add_argument("--method", choices=("ce", "mc"), default="ce", help="(default: %(default)s)")
    es.add_argument("--out", help="output folder (default: results/<spec name>-estimate)")
    es.set_defaults(func=_estimate)

    be = sub.add_parser(
        "bench",
        help="time the engine against plain JAX, NumPy and diffrax at equal accuracy",
        description="Time the engine (fast kernel and generic System) against a plain "
        "jit(vmap(scan)) RK4, a NumPy batch RK4 and diffrax Tsit5 (if installed) on the same "
        "cases, each at the cheapest setting that meets --tol on the final position error.",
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
        description="Evaluate Theorem 1's conditions, each with its margin (positive inside), for "
        "the given vehicle (u_d does not enter them).",
    )
    _add_vehicle_flags(co, gains=True, rd=True)
    co.add_argument(
        "--json", action="store_true", help="print {holds, failed, margins, inputs, vehicle} as JSON"
    )
    co.set_defaults(func=_conditions)

    ch = sub.add_parser(
        "check",
        help="test Theorem 1's claims on sampled gain sets; exit 1 on a counterexample",
        description="Sample gain sets that satisfy Theorem 1 (for the given vehicle), currents up "
        "to --vc-max and initial states in a box, simulate them, and test the theorem's claims. "
        "Exit code 0: no counterexample; 1: at least one, written to check.json with a reproducer.",
    )
    ch.add_argument("--samples", type=int, help="gain sets / cases (default: 512, or what --epsilon needs)")
    ch.add_argument(
        "--epsilon",
        type=float,
        help="draw the fewest cases that certify P(a claim fails) <= EPSILON at --confidence when "
        "none fails (e.g. 1e-3)",
    )
    ch.add_argument(
        "--confidence",
        type=float,
        default=0.99,
        help="confidence shared by the claims' bounds (Bonferroni; default: %(default)s)",
    )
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
    ch.add_argument(
        "--controller",
        help="an implementation of laws (3), (4) to check (gains k1..k4; default: the paper's)",
    )
    _add_vehicle_flags(ch)
    devices(ch)
    ch.add_argument("--out", default="results/check", help="output folder (default: %(default)s)")
    ch.set_defaults(func=_check)

    iss_p = sub.add_parser(
        "iss",
        help="ultimate bound on the position error against the current speed",
        description="Empirical (engine, random initial states and directions), Lyapunov and analytic "
        "ultimate bounds on |(x_e, y_e)| for V_C from 0 to --vc-max.",
    )
    _add_vehicle_flags(iss_p, gains=True, rd=True)
    iss_p.add_argument(
        "--vc-max", type=float, default=1.0, help="largest current [m/s] (default: %(default)s)"
    )
    iss_p.add_argument(
        "--t-final",
        type=float,
        help="horizon [s] (default: long enough for the slowest linear mode to decay by e^-12 "
        "before the tail window; a shorter one is warned about)",
    )
    iss_p.add_argument(
        "--tail",
        type=float,
        help="window [s] at the end for the empirical bound (default: 30 s or a period 2 pi / r_d)",
    )
    devices(iss_p)
    iss_p.add_argument("--out", default="results/iss", help="output folder (default: %(default)s)")
    iss_p.set_defaults(func=_iss)

    rg = sub.add_parser(
        "regions",
        help="maps of where the conditions hold vs where the loop converges",
        description="On the (k1, r_d) and (k1, k2) planes: Theorem 1's conditions, the V2 "
        "certificate, the Hurwitz region and the simulated convergence rate; counterexamples marked.",
    )
    rg.add_argument(
        "regions_spec",
        metavar="SPEC",
        nargs="?",
        default="sweeps/regions.toml",
        help="regions spec (default: %(default)s)",
    )
    _add_vehicle_flags(rg)
    devices(rg)
    rg.add_argument("--out", help="output folder (default: results/<spec name>)")
    rg.set_defaults(func=_regions)

    rp = sub.add_parser(
        "report",
        help="one sweep's output as a self-contained HTML page",
        description="Turn the output folder of `auvjax sweep` into one HTML file with the figures, "
        "spec, metadata, accuracy guard and the worst cases with their trajectories.",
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
    from .studies.falsify import METRICS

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
    fa.add_argument(
        "--controller",
        help="the controller to search (shipped name or module:function; default: the paper's, or --spec's)",
    )
    _add_vehicle_flags(fa, gains=True, rd=True)
    devices(fa)
    fa.add_argument("--out", default="results/falsify", help="output folder (default: %(default)s)")
    fa.set_defaults(func=_falsify)

    ce = sub.add_parser(
        "certify",
        help="a guaranteed bound on the position error over a box of initial errors and currents",
        description="Certify, for the paper's nominal loop integrated by RK4 at --dt, an upper bound on "
        "|(x_e, y_e)| at every step for every trajectory starting in the box |x_e|, |y_e| <= --pos-box, "
        "|psi_e| <= --psi-box, |u_e|, |v - v_d|, |r_e| <= --vel-box (around the reference u_d, v_d(0) = 0, "
        "r_d) under every constant current of speed in [0, --vc-max] and direction in "
        "[--beta-min, --beta-max]. Exact in the box and the current (the loop is linear in them given "
        "the heading), the heading box partitioned with a first-order remainder. Checks the tube "
        "against sampled trajectories and a gradient search, and compares it with Theorem 1's "
        "Lyapunov bound across V_C.",
    )
    ce.add_argument(
        "--vc-max", type=float, default=0.2, help="largest current speed V [m/s] (default: %(default)s)"
    )
    ce.add_argument("--beta-min", type=float, default=0.0, help="current direction from [rad] (default: 0)")
    ce.add_argument(
        "--beta-max",
        type=float,
        default=2 * math.pi,
        help="current direction to [rad] (default: 2 pi, every direction)",
    )
    ce.add_argument("--pos-box", type=float, default=0.5, help="|x_e|, |y_e| <= A [m] (default: %(default)s)")
    ce.add_argument("--psi-box", type=float, default=0.2, help="|psi_e| <= P [rad] (default: %(default)s)")
    ce.add_argument(
        "--vel-box",
        type=float,
        default=0.2,
        help="|u_e|, |v - v_d| [m/s], |r_e| [rad/s] <= W (default: %(default)s)",
    )
    ce.add_argument(
        "--t-final", type=float, default=None, help="horizon [s] (default: long enough for an ultimate bound)"
    )
    ce.add_argument(
        "--tail",
        type=float,
        default=None,
        help="the ultimate bound's window [s] (default: chosen with --t-final)",
    )
    ce.add_argument("--dt", type=float, default=0.02, help="RK4 step [s] (default: %(default)s)")
    ce.add_argument(
        "--partitions", type=int, nargs="+", default=[8], metavar="N",
        help="heading cells: N (N x N) or NPSI NR (default: 8)",
    )  # fmt: skip
    ce.add_argument("--directions", type=int, default=64, help="support directions (default: %(default)s)")
    ce.add_argument(
        "--basis",
        default="modal",
        help="deviation bound's basis: modal, modal-box or identity (default: %(default)s)",
    )
    ce.add_argument(
        "--samples",
        type=int,
        default=2000,
        help="sampled trajectories checked, corners first (default: %(default)s)",
    )
    ce.add_argument("--restarts", type=int, default=8, help="gradient search restarts (default: %(default)s)")
    ce.add_argument(
        "--search-steps", type=int, default=40, help="gradient search steps (default: %(default)s)"
    )
    ce.add_argument(
        "--sandwich", default=None,
        help="comma-separated speeds for sandwich.png ('' for none; default: 0.25, 0.5, 1, 2.5, 5 x vc-max)",
    )  # fmt: skip
    ce.add_argument("--seed", type=int, default=0)
    _add_vehicle_flags(ce, gains=True, rd=True)
    ce.add_argument("--out", default="results/certify", help="output folder (default: %(default)s)")
    ce.set_defaults(func=_certify)

    tu = sub.add_parser(
        "tune",
        help="design gains: minimise a robust objective over a spec's operating conditions by gradient",
        description="Choose a controller's gains that minimise a statistic of a metric over the operating "
        "conditions of a spec's [random] inputs at its [base] (default: currents up to 0.5 m/s from any "
        "direction and initial poses in the box), by gradient descent through the simulation (optax Adam, "
        "restarts batched with vmap, one training sample for every step), and judge them, the default gains "
        "and a grid search on the same budget on a fresh sample, with intervals. Writes tune.json, "
        "comparison.csv, convergence.png and comparison.png.",
    )
    from .studies.tune import METRICS as TUNE_METRICS
    from .studies.tune import STATS

    tu.add_argument("spec", nargs="?", help="spec whose [random] and [base] give the operating conditions")
    tu.add_argument(
        "--objective",
        default="q95:tail_pos_err",
        help=f"STAT:METRIC, STAT {STATS}, METRIC one of {', '.join(TUNE_METRICS)} (default: %(default)s)",
    )
    tu.add_argument("--controller", help="shipped name or module:function (default: the spec's)")
    tu.add_argument(
        "--theorem",
        action="store_true",
        help="search only where Theorem 1's conditions hold (the paper's law)",
    )
    tu.add_argument(
        "--budget", type=int, default=100_000, help="simulations per search (default: %(default)s)"
    )
    tu.add_argument("--restarts", type=int, default=4, help="batched restarts (default: %(default)s)")
    tu.add_argument("--batch", type=int, default=64, help="training conditions (default: %(default)s)")
    tu.add_argument(
        "--evaluate", type=int, default=10_000, help="fresh conditions judged on (default: %(default)s)"
    )
    tu.add_argument("--seed", type=int, default=0)
    tu.add_argument(
        "--lr",
        type=float,
        default=0.02,
        help="Adam's step in the free parameters, each gain's box mapped to [0, 1] (default: %(default)s)",
    )
    tu.add_argument(
        "--box",
        action="append",
        metavar="GAIN=LO:HI",
        help="a gain's range (default: default/10 .. 10 default)",
    )
    tu.add_argument("--force-limit", type=float, default=math.inf, help="penalise peak |F_u| above this [N]")
    tu.add_argument("--force-weight", type=float, default=10.0, help="its weight (default: %(default)s)")
    tu.add_argument(
        "--energy-weight", type=float, default=0.0, help="weight of the energy (default: %(default)s)"
    )
    devices(tu)
    tu.add_argument(
        "--no-validation",
        action="store_true",
        help="choose the result on the training sample (default: on a validation sample, early stopping)",
    )
    tu.add_argument("--no-progress", action="store_true", help="no progress bar")
    tu.add_argument("--out", help="output folder (default: results/tune/<spec name>)")
    tu.set_defaults(func=_tune)

    ct = sub.add_parser("controllers", help="list the shipped controllers and their gains")
    ct.set_defaults(func=_controllers)
    return parser


def cache_dir() -> Path:
    """Where compiled kernels are kept between runs: ``$AUVJAX_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/auvjax/jax`` (``~/.cache/auvjax/jax``)."""
    import os

    if os.environ.get("AUVJAX_CACHE_DIR"):
        return Path(os.environ["AUVJAX_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "auvjax" / "jax"


def _compile_cache() -> None:
    """JAX's persistent compilation cache: a second run of the same sweep skips compiling. A
    folder that cannot be written just turns it off."""
    import jax

    folder = cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)


def _version() -> str:
    from . import __version__

    return f"auvjax {__version__}"


def _shared_flags(args: argparse.Namespace) -> None:
    """Flags several subcommands take, checked in one place before anything runs."""
    from .systems.schema import seed

    if getattr(args, "seed", None) is not None:
        seed("--seed", args.seed)
    for flag in ("out", "output"):
        path = getattr(args, flag, None)
        if path == "":
            raise InvalidInput(f"--{flag} must name a path, got an empty one")
        if path is not None and any(ord(c) < 32 or ord(c) == 127 for c in str(path)):
            raise InvalidInput(f"--{flag} must not hold control characters (a newline, a tab): {str(path)!r}")
    if getattr(args, "max_cases", 1) < 1:
        raise InvalidInput(f"--max-cases must be >= 1, got {args.max_cases}")


#: Set by :func:`entry`: this process runs one command, then exits.
_ONE_SHOT = False


def _freeze_imports() -> None:
    """In a one-command process (:func:`entry`), keep Python's cyclic garbage collector from
    walking what is imported so far again: those objects live until the process exits. Without
    it a first sweep's three full collections held the GIL for 0.3 s, one of them (177 ms) while
    its kernel compiled, another at its end; with it 75 ms. (Not when :func:`main` is called
    from Python: objects frozen there are never collected, and a caller may run many commands.)"""
    if _ONE_SHOT:
        import gc

        gc.freeze()


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``auvjax`` console script and ``python -m auvjax``."""
    _CREATED.clear()  # (of an earlier call in this process)
    try:
        args = build_parser().parse_args(argv)
        _shared_flags(args)
        import jax

        jax.config.update("jax_enable_x64", True)
        if not args.no_compile_cache:
            _compile_cache()
        _freeze_imports()
        with _HELD:
            return args.func(args)
    except InvalidInput as exc:
        msg = str(exc)
        print(msg if msg.startswith("auvjax") else f"auvjax: error: {msg}", file=sys.stderr)
        _remove_unused(_CREATED)
        return 2
    except KeyboardInterrupt:
        print("auvjax: interrupted", file=sys.stderr)
        return 130


def entry() -> None:
    """The console script: :func:`main`, then out without Python's teardown once every file is
    written and closed (shutting down XLA's thread pools takes about half a second)."""
    import os

    global _ONE_SHOT
    _ONE_SHOT = True
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
