"""``auvjax sweep``: every case of a sweep spec through the batch engine."""

from __future__ import annotations

import argparse
from pathlib import Path

from ._common import add_devices, add_out, configure_devices, warn

NAME = "sweep"


def add_parser(sub) -> argparse.ArgumentParser:
    from ..studies.budget import MAX_CASES

    p = sub.add_parser(
        NAME,
        help="run a sweep spec (TOML) through the batch engine",
        description="Run every case of a sweep spec and write results.parquet, metadata.json, "
        "spec.toml, the spec's figures and the worst cases' trajectories. Finished chunks survive "
        "an interruption; --resume finishes the rest.",
    )
    p.add_argument("spec", help="sweep spec file (see sweeps/)")
    add_out(p, "results/<spec name>")
    p.add_argument(
        "--resume",
        action="store_true",
        help="reuse the finished chunks of an interrupted run, or keep a finished sweep's table (same spec)",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="discard an earlier run's chunks or results and recompute"
    )
    add_devices(p, "devices to shard over")
    p.add_argument("--chunk", type=int, default=16384, help="cases per compiled call (default: %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--per-cell",
        type=int,
        default=3,
        help="worst cases per plotted cell and controller/plant saved as trajectories for auvjax "
        "explore, in DIR/trajectories.parquet (0: none; default: %(default)s)",
    )
    p.add_argument(
        "--scheduler",
        help="run the chunks on a dask.distributed cluster: ADDRESS (tcp://host:8786) or local:N",
    )
    p.add_argument(
        "--max-cases",
        type=int,
        default=MAX_CASES,
        help="refuse specs with more cases, before enumerating them (default: %(default)s)",
    )
    return p


def run(args: argparse.Namespace) -> int:
    from ..sim.store import output_folder
    from ..studies import spec as spec_mod
    from ..studies import sweep

    args.session.freeze_imports()  # (pandas, pyarrow and the engine with it)
    devices = configure_devices(args.devices)  # (first: checking a spec's Systems computes with JAX)
    spec = spec_mod.load(args.spec, max_cases=args.max_cases)
    spec_mod.check_systems(spec)  # (a nonsense path refused before the sweep's first line)
    settings = sweep.SweepSettings(
        resume=args.resume,
        overwrite=args.overwrite,
        chunk=args.chunk,
        progress=not args.no_progress,
        scheduler=args.scheduler,
        per_cell=args.per_cell,
    )
    settings.validate(spec)
    settings = settings.with_devices(devices)
    out = output_folder(args.out or Path("results") / spec.name)  # run_sweep locks it
    where = f"the dask cluster {args.scheduler}" if args.scheduler else f"{len(settings.devices)} device(s)"

    def named(label, s) -> str:  # (a reference's label alone does not say whose controller)
        said = sweep.label_name(label)
        return f"{said}: {s.name}" if spec_mod.REFERENCE in spec.choices and said != s.name else said

    systems = "; ".join(f"{named(c, s)} ({type(s).__name__})" for c, s in spec.systems.items())

    def announce(spec, step) -> None:  # once the folder is ours (a second writer prints nothing)
        if step is not None:
            print(
                f"step {spec.sim.dt:g} s: the largest meeting [sim].accuracy = {spec.accuracy:g} m on a "
                f"pilot of {step['pilot_samples']} cases"
            )
        steps = spec.sim.steps[0]
        print(f"sweep {spec.name}: {spec.n_cases:,} cases x {steps:,} steps of {systems} on {where}")

    meta = sweep.run_sweep(spec, out, settings, announce=announce)
    summarise(meta, out, args.spell)
    return 0


def summarise(meta: dict, out: Path, spell) -> None:
    """What a finished sweep prints: what it wrote, its speed, success and status, warnings."""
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
    saved = meta.get("cell_trajectories")
    if saved:
        print(
            f"saved the worst {saved['per_cell']} case(s) of each of {saved['cells']:,} plotted cell(s) as "
            f"trajectories: {out}/{saved['file']} ({saved['cases']:,} cases, {saved['bytes'] / 1e6:.2g} MB; "
            f"auvjax explore {out} draws them)"
        )
    if meta.get("stability"):
        from ..studies.stability import Stability

        print(Stability.from_dict(meta["stability"]).line())
    for what in ("horizon", "accuracy_guard"):
        found = meta.get(what)
        if found and found["warning"]:
            warn(found["warning"], spell)
