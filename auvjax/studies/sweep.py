"""Run a sweep spec: cases -> engine -> results table, accuracy guard, figures, trajectories.

Outputs in the sweep's folder: ``results.parquet`` (one row per case), ``spec.toml`` (the spec
as run), ``metadata.json``, per ``[[plot]]`` a PNG and a CSV of the plotted values, and under
``trajectories/`` the saved cases' time series and the worst cases' figures.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

from ..sim import engine
from ..sim.engine import CONTROLLER
from ..sim.store import ChunkStore, FolderLock, output_folder
from ..systems import inputs as inputs_mod
from ..systems import theorem, yang_li
from ..viz import plots as P
from ..viz.report import worst_cases
from . import budget, trajectory
from .spec import Plot, Spec, cases, draw_ids
from .step import POSITION_METRICS, choose_step


def reduce(table: pd.DataFrame, by: list[str], plot: Plot) -> pd.Series:
    """The plot's metric grouped by ``by`` and reduced as the plot says (NaN-free: inf stays inf)."""
    values = table[plot.metric].astype(float)
    grouped = values.groupby([table[b] for b in by], sort=True)
    return grouped.quantile(plot.q) if plot.reduce == "quantile" else grouped.agg(plot.reduce)


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("auvjax", "jax", "jaxlib", "numpy", "pandas", "pyarrow", "matplotlib"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _taken(spec: Spec, results: pd.DataFrame, name: str) -> np.ndarray:
    """Rows whose controller takes input ``name``."""
    if CONTROLLER not in results:
        return np.ones(len(results), bool)
    takers = [c for c, s in spec.systems.items() if name in s.schema]
    return results[CONTROLLER].isin(takers).to_numpy()


def results_table(spec: Spec, cases_df: pd.DataFrame, metrics: pd.DataFrame) -> pd.DataFrame:
    """One row per case: ``case``, every input that varies (and ``k2`` when it is tied to a varying
    ``k1`` or mass), every metric, ``status`` and ``success``. When controllers are compared, an
    input a row's controller does not take is NaN in that row."""
    inputs = cases_df.reset_index(drop=True).copy()
    tied = yang_li.NAME in spec.systems and "k2" not in spec.base and "k2" not in inputs
    if tied and {"k1", "m11", "m22"} & set(inputs):
        cols = {**spec.base, **{c: inputs[c].to_numpy() for c in inputs if c != CONTROLLER}}
        vehicle = inputs_mod.vehicle(cols)
        k1 = np.asarray(cols.get("k1", 1.0), float)
        inputs["k2"] = np.broadcast_to(yang_li.tied_k2(k1, vehicle), len(inputs))
    if CONTROLLER in inputs:
        for c in inputs:
            if c != CONTROLLER:
                inputs[c] = inputs[c].where(_taken(spec, inputs, c))
    return pd.concat([metrics[["case"]].reset_index(drop=True), inputs, metrics.drop(columns="case")], axis=1)


def nominal_bound(spec: Spec, results: pd.DataFrame) -> np.ndarray:
    """Per case: the nominal theorem's Lyapunov bound for the case's gains, ``r_d``, ``V_C`` and
    vehicle (stressors are not in the bound); NaN for cases of other controllers."""
    out = np.full(len(results), np.nan)
    if yang_li.NAME not in spec.systems:
        return out
    schema = spec.systems[yang_li.NAME].schema
    rows = _taken(spec, results, "k1")
    sub = results[rows]
    cols = {
        **{k: v for k, v in spec.base.items() if k in schema},
        **{c: sub[c].to_numpy() for c in sub if c in schema},
    }
    vehicle = inputs_mod.vehicle(cols)
    g = yang_li.CONTROLLER.gain_values(cols, vehicle, np)
    gains = yang_li.Gains(g["k1"], g["k2"], g["k3"], g["k4"])
    bound = theorem.lyapunov_bound(
        gains, inputs_mod.value(cols, "r_d"), inputs_mod.value(cols, "V_C"), vehicle
    )
    out[rows] = np.broadcast_to(bound, len(sub))
    return out


def exceeds_nominal_bound(spec: Spec, results: pd.DataFrame) -> pd.Series:
    """Per case: is the simulated ultimate bound above the nominal theorem's Lyapunov bound?
    1 cm of slack keeps what is left of a slow transient (the bound is 0 without current) out;
    False for cases of controllers the theorem is not about."""
    bound = nominal_bound(spec, results)
    with np.errstate(invalid="ignore"):
        over = results["tail_pos_err"].to_numpy() > bound + 0.01
    return pd.Series(over & np.isfinite(bound), index=results.index)


def plotted_rows(spec: Spec, plot: Plot, cases_df: pd.DataFrame) -> np.ndarray:
    """The rows a plot shows: those with its ``where`` values, and of a controller that does not
    take a grid axis (and so ran once per value of it, the same case each time) one copy."""
    keep = np.ones(len(cases_df), bool)
    where = dict(plot.where)
    for axis in spec.grid:
        if axis.name == CONTROLLER or axis.name in (plot.x, plot.y):
            continue
        grid_value = cases_df[axis.name].to_numpy()
        if axis.name in where:
            keep &= grid_value == where[axis.name]
        elif CONTROLLER in cases_df:
            keep &= _taken(spec, cases_df, axis.name) | (grid_value == axis.values[0])
    return keep


def write_plots(
    spec: Spec, results: pd.DataFrame, out: Path, cases_df: pd.DataFrame | None = None
) -> list[str]:
    """Draw the spec's ``[[plot]]`` entries; each PNG comes with a CSV of the plotted values. When
    controllers are compared and a plot does not use the controller as an axis, it shows one
    panel (heatmap) or one line per controller."""
    cases_df = cases(spec) if cases_df is None else cases_df
    written = []
    everything = results
    for plot in spec.plots:
        results = everything[plotted_rows(spec, plot, cases_df)]
        by = [plot.x, plot.y] if plot.kind == "heatmap" else [plot.x]
        facet = CONTROLLER if spec.compared and CONTROLLER not in by else None
        keys = [*by, facet] if facet else by
        values = reduce(results, keys, plot).rename(f"{plot.metric}_{plot.reduce}")
        per = len(results) // max(len(values), 1)
        title = f"{spec.name}: {spec.description}" if spec.description else spec.name
        if plot.where:
            title += f"\ncases with {plot.subset}"
        if plot.kind == "heatmap":
            contour = None
            if plot.bound_contour:
                exceeded = exceeds_nominal_bound(spec, results)
                contour = exceeded.groupby([results[b] for b in keys], sort=False).any()
            fig, _ = P.heatmap(
                values,
                plot.x,
                plot.y,
                plot.metric,
                plot.reduced,
                per,
                title=title,
                log=plot.log,
                contour=contour,
                by=facet,
            )
        else:
            fig, _ = P.line(
                values, plot.x, plot.metric, plot.reduced, per, title=title, log=plot.log, by=facet
            )
        P.save(fig, out / f"{plot.stem}.png")
        values.reset_index().to_csv(out / f"{plot.stem}.csv", index=False, float_format="%.6g")
        written.append(f"{plot.stem}.png")
    return written


def write_trajectories(spec: Spec, cases_df: pd.DataFrame, results: pd.DataFrame, out: Path) -> dict:
    """The saved cases' time series (``[sim] trajectories``) and the ``worst_trajectories`` worst
    cases' (not ok first, then the largest tail error), each as a CSV; ``auvjax report`` draws the
    worst. Every case runs with its own System, step and dtype, stressors included."""
    worst = worst_cases(results, spec.worst_trajectories)["case"].astype(int).tolist()
    asked = list(spec.trajectories)
    if not asked and not worst:
        return {"saved": [], "worst": []}
    folder = out / "trajectories"
    folder.mkdir(exist_ok=True)
    series = trajectory.run_cases(spec, [*asked, *worst], cases_df)
    saved = []
    for c in asked:
        path = folder / f"case_{c}.csv"
        series[c].to_csv(path, index=False, float_format="%.9g")
        saved.append(str(path.relative_to(out)))
    records = []
    bounds = nominal_bound(spec, results.iloc[worst]) if worst else []
    for rank, (c, b) in enumerate(zip(worst, bounds, strict=True), 1):
        row = results.iloc[c]
        who = f", {row[CONTROLLER]}" if CONTROLLER in results else ""
        csv = folder / f"worst_{rank}.csv"
        series[c].to_csv(csv, index=False, float_format="%.9g")
        records.append(
            {
                "rank": rank,
                "case": c,
                "csv": str(csv.relative_to(out)),
                "title": f"{spec.name}: worst case #{rank}: case {c}{who}, status {row['status']}, "
                f"tail_pos_err {row['tail_pos_err']:.4g} m, peak_F_u {row['peak_F_u']:.4g} N",
                "lyapunov_bound": float(b) if np.isfinite(b) else None,
            }
        )
    return {"saved": saved, "worst": records}


def feasible(spec: Spec) -> None:
    """Refuse, before any compute, a sweep whose results table or saved trajectories would not fit
    in memory (the cases are checked against ``--max-cases`` when the spec is read)."""
    n = spec.n_cases
    columns = len(spec.grid) + len(spec.random) + len(engine.METRIC_NAMES) + 3
    budget.check_memory(
        f"the results table of {n:,} cases",
        3 * 8 * columns * n + 64 * n,
        "split the sweep into smaller specs",
    )
    n_steps = spec.sim.steps[0]
    every = trajectory.every_for(spec)
    saved = len(spec.trajectories) + min(spec.worst_trajectories, n)
    budget.check_memory(
        f"{saved} saved trajectories of {n_steps // every + 1:,} samples",
        2 * 21 * 8 * saved * (n_steps // every + 1),
        "raise [sim].traj_every or save fewer ([sim].trajectories, worst_trajectories)",
    )


def _stderr_warning(message: str) -> None:
    import sys

    print(f"auvjax: warning: {message}", file=sys.stderr)


def vehicle_used(spec: Spec) -> dict:
    """The nominal vehicle and the reference's ``u_d``, ``r_d``: a value, or "varies"."""
    varying = {a.name for a in spec.grid} | {a.name for a in spec.random}
    out = {}
    for n in (*inputs_mod.Vehicle._fields, "u_d", "r_d"):
        out[n] = "varies" if n in varying else float(spec.base.get(n, inputs_mod.COMMON.default(n)))
    return out


def run_sweep(
    spec: Spec,
    out: str | Path,
    *,
    resume: bool = False,
    overwrite: bool = False,
    devices: list | None = None,
    chunk: int = 16384,
    progress: bool = True,
    scheduler: str | None = None,
) -> dict:
    """Run a validated spec and write ``results.parquet``, ``spec.toml``, ``metadata.json``, figures.

    Finished chunks are kept under ``DIR/chunks`` until the table is written, so an interrupted
    run loses at most the chunks in flight; ``resume=True`` reuses them (a chunk that does not read
    back whole is recomputed, with a warning). The folder is locked while the sweep runs: a second
    writer is refused.
    """
    t0 = time.perf_counter()
    spec, step = choose_step(spec)
    feasible(spec)
    out = output_folder(out)
    with FolderLock(out):
        return _run_sweep(spec, out, t0, resume, overwrite, devices, chunk, progress, scheduler, step)


def _run_sweep(spec, out, t0, resume, overwrite, devices, chunk, progress, scheduler, step) -> dict:
    from tqdm import tqdm

    from ..sim import executors

    client = None
    if scheduler:
        client = executors.connect(scheduler)
        executor = executors.Dask(client)
    else:
        executor = executors.Local(devices or engine.local_devices())
    chunk = engine.round_chunk(min(chunk, spec.n_cases), executor.n_devices)
    store = ChunkStore(out, spec.key, spec.n_cases, chunk)
    if overwrite:
        store.clear()
    cases_df = cases(spec)
    system = spec.engine_system()
    (out / "spec.toml").write_text(spec.text)
    with tqdm(total=spec.n_cases, unit="case", unit_scale=True, disable=None if progress else True) as bar:
        try:
            metrics, info = engine.run(
                cases_df,
                spec.base,
                spec.sim,
                system,
                chunk=chunk,
                store=store,
                resume=resume,
                progress=bar.update,
                executor=executor,
                draw_ids=draw_ids(spec),
                warn=_stderr_warning,
            )
        finally:
            if client is not None:
                cluster = client.cluster
                client.close()
                if cluster is not None and scheduler.startswith("local:"):
                    cluster.close()
    results = results_table(spec, cases_df, metrics)
    results.to_parquet(out / "results.parquet", index=False)
    guard = None
    if spec.guard_samples:
        guard = engine.accuracy_guard(
            cases_df,
            spec.base,
            spec.sim,
            metrics,
            system,
            samples=spec.guard_samples,
            seed=spec.seed,
            rtol=0.0 if spec.accuracy else spec.guard_rtol,
            atol=spec.accuracy or spec.guard_atol,
            draw_ids=draw_ids(spec),
            judged=POSITION_METRICS if spec.accuracy else (),
        )
    figures = write_plots(spec, results, out, cases_df)
    trajectories = write_trajectories(spec, cases_df, results, out)
    computed = info.n_cases - min(info.n_cases, info.chunks_resumed * info.chunk)
    meta = {
        "name": spec.name,
        "description": spec.description,
        "n_cases": spec.n_cases,
        "wall_s": time.perf_counter() - t0,
        "compute_s": info.compute_s,
        "traj_steps_per_s": computed * info.n_steps / info.compute_s if info.compute_s and computed else None,
        "dtype": spec.sim.dtype,
        "sim": asdict(spec.sim),
        "n_steps": info.n_steps,
        "dt_used": info.dt_used,
        "step_from_accuracy": step,
        "systems": {c: s.describe() for c, s in spec.systems.items()},
        "controllers": list(spec.systems),
        "vehicle": vehicle_used(spec),
        "base": spec.base,
        "varying": [c for c in cases_df.columns],
        "devices": info.devices,
        "chunk": info.chunk,
        "n_chunks": info.n_chunks,
        "chunks_resumed": info.chunks_resumed,
        "status_counts": results["status"].value_counts().to_dict(),
        "success_rate": float(results["success"].mean()),
        "accuracy_guard": guard,
        "figures": figures,
        "trajectories": trajectories["saved"],
        "worst_trajectories": trajectories["worst"],
        "spec_key": spec.key,
        "versions": _versions(),
    }
    (out / "metadata.json").write_text(json.dumps(meta, indent=2, default=float) + "\n")
    store.clear()
    return meta
