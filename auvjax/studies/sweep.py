"""Run a sweep spec: cases -> engine -> results table, accuracy guard, figures, trajectories.

Outputs in the sweep's folder: ``results.parquet`` (one row per case), ``spec.toml`` (the spec
as run), ``metadata.json``, per ``[[plot]]`` a PNG and a CSV of the plotted values, and under
``trajectories/`` the saved cases' time series and the worst cases' figures.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..sim import engine
from ..sim.engine import CONTROLLER
from ..sim.store import ChunkStore, FolderLock, Results, finished_refusal, output_folder, write_atomically
from ..systems import inputs as inputs_mod
from ..systems import theorem, yang_li
from ..systems.schema import InvalidInput
from ..viz.report import WORST_SAVED, worst_cases
from . import budget, confidence, trajectory
from . import horizon as horizon_mod
from .spec import Plot, Spec, SpecCases
from .step import POSITION_METRICS, choose_step


def quantile(values, q: float):
    """Quantile ``q`` of a Series (a float) or of each group of a grouped Series: linear
    interpolation between the order statistics around it, NaN skipped, and where those two are
    equal, their value (pandas interpolates inf - inf to NaN: a quantile among infinite values is
    infinite)."""
    with np.errstate(invalid="ignore"):  # (inf - inf, replaced below)
        linear = values.quantile(q)
    lo, hi = values.quantile(q, interpolation="lower"), values.quantile(q, interpolation="higher")
    if isinstance(linear, pd.Series):
        return linear.where(lo != hi, lo)
    return lo if lo == hi else linear


def reduce(table: pd.DataFrame, by: list[str], plot: Plot) -> pd.Series:
    """The plot's metric grouped by ``by`` and reduced as the plot says (NaN-free: inf stays inf)."""
    values = table[plot.metric].astype(float)
    grouped = values.groupby([table[b] for b in by], sort=True)
    return quantile(grouped, plot.q) if plot.reduce == "quantile" else grouped.agg(plot.reduce)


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


def _paper_law(spec: Spec, cases: pd.DataFrame):
    """The rows of ``cases`` that run the paper's law, and their inputs, gains and vehicle (spec
    base and case columns); None when no row does."""
    if yang_li.NAME not in spec.systems:
        return None
    schema = spec.systems[yang_li.NAME].schema
    rows = _taken(spec, cases, "k1")
    sub = cases[rows]
    if not len(sub):
        return None
    cols = {
        **{k: v for k, v in spec.base.items() if k in schema},
        **{c: sub[c].to_numpy() for c in sub if c in schema},
    }
    vehicle = inputs_mod.vehicle(cols)
    g = yang_li.CONTROLLER.gain_values(cols, vehicle, np)
    return rows, cols, yang_li.Gains(g["k1"], g["k2"], g["k3"], g["k4"]), vehicle


def nominal_bound(spec: Spec, results: pd.DataFrame) -> np.ndarray:
    """Per case: the nominal theorem's Lyapunov bound for the case's gains, ``r_d``, ``V_C`` and
    vehicle (stressors are not in the bound); NaN for cases of other controllers."""
    out = np.full(len(results), np.nan)
    law = _paper_law(spec, results)
    if law is None:
        return out
    rows, cols, gains, vehicle = law
    bound = theorem.lyapunov_bound(
        gains, inputs_mod.value(cols, "r_d"), inputs_mod.value(cols, "V_C"), vehicle
    )
    out[rows] = np.broadcast_to(bound, int(rows.sum()))
    return out


#: Slack [m] above the nominal Lyapunov bound before a case counts as exceeding it.
BOUND_SLACK = 0.01


def exceeds_nominal_bound(spec: Spec, results: pd.DataFrame) -> pd.Series:
    """Per case: is the simulated ultimate bound above the nominal theorem's Lyapunov bound by
    more than :data:`BOUND_SLACK`? 1 cm of slack keeps what is left of a slow transient (the
    bound is 0 without current) out; False for cases of controllers the theorem is not about."""
    bound = nominal_bound(spec, results)
    with np.errstate(invalid="ignore"):
        over = results["tail_pos_err"].to_numpy() > bound + BOUND_SLACK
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


def _merge(parts: list[pd.Series], keys: list[str], how: str) -> pd.Series:
    """Combine per-batch partial reductions (``max``, ``min``, ``sum``, ``any``) group-wise."""
    level = list(range(len(keys)))
    return getattr(pd.concat(parts).groupby(level=level, sort=True), how)()


def _index(groups: list[tuple], keys: list[str]) -> pd.Index:
    if len(keys) > 1:
        return pd.MultiIndex.from_tuples(groups, names=keys)
    return pd.Index([g[0] for g in groups], name=keys[0])


def _quantiles(gathered: dict[tuple, list[np.ndarray]], keys: list[str], plot: Plot) -> pd.Series:
    """Per group, the median or :func:`quantile` of its gathered values (as :func:`reduce`)."""
    groups = sorted(gathered)
    series = (pd.Series(np.concatenate(gathered[g])) for g in groups)
    values = [v.median() if plot.reduce == "median" else quantile(v, plot.q) for v in series]
    return pd.Series(values, index=_index(groups, keys), dtype=float, name=plot.metric)


#: Confidence of the intervals in the figures' CSVs.
CI_LEVEL = 0.95
#: A proportion's cell is marked uncertain when its interval is wider than this.
CI_WIDE = 0.2


def _quantile_intervals(gathered: dict[tuple, list[np.ndarray]], keys: list[str], q: float) -> pd.DataFrame:
    """Per group: its case count and the distribution-free order-statistic interval of quantile ``q``."""
    groups = sorted(gathered)
    rows = []
    for g in groups:
        v = np.concatenate(gathered[g])
        rows.append((int((~np.isnan(v)).sum()), *confidence.quantile_interval(v, q, CI_LEVEL)))
    return pd.DataFrame(rows, index=_index(groups, keys), columns=["n", "ci_low", "ci_high"])


def plot_values(
    spec: Spec,
    plot: Plot,
    results: Results,
    source: SpecCases,
    keys: list[str],
    rows: int = 1 << 18,
    with_stats: bool = False,
):
    """A plot's reduced metric per group of ``keys``, how many cases each group holds, and (for
    ``bound_contour``) whether any case of the group exceeds the nominal Lyapunov bound.

    Read out of core: the table is scanned in batches of ``rows``; maxima, minima, means (sums
    and counts) and the contour are merged batch by batch, so memory does not grow with the case
    count. Medians and quantiles are exact, so they gather the plotted metric per group (8 bytes
    per plotted case). Maxima, minima and means of one batch are :func:`reduce`'s.

    With ``with_stats`` a fourth item: per group its case count ``n`` and, where the sampling
    licenses one, a :data:`CI_LEVEL` interval ``ci_low, ci_high``: exact (Clopper-Pearson) for a
    success rate, distribution-free (order statistics) for a median or quantile; NaN otherwise
    (a maximum is the largest sampled value, a lower bound of the true one, and has none).
    """
    columns = None if plot.bound_contour else list(dict.fromkeys(["case", *keys, plot.metric]))
    parts, sums, counts, contours, n = [], [], [], [], 0
    gathered: dict[tuple, list[np.ndarray]] = {}
    batches = 0
    for batch in results.batches(columns, rows):
        grid = pd.DataFrame(source.grid_columns(batch["case"].to_numpy()))
        batch = batch[plotted_rows(spec, plot, grid)]
        batches += 1
        n += len(batch)
        if plot.bound_contour:
            exceeded = exceeds_nominal_bound(spec, batch)
            contours.append(exceeded.groupby([batch[b] for b in keys], sort=True).any())
        if plot.reduce in ("median", "quantile"):
            keyed = batch.dropna(subset=keys)  # (as groupby drops rows with a missing key)
            values = keyed[plot.metric].to_numpy(np.float64)
            for key, where in keyed.groupby(keys, sort=False).indices.items():
                gathered.setdefault(key if len(keys) > 1 else (key,), []).append(values[where])
            continue
        values = batch[plot.metric].astype(float)
        grouped = values.groupby([batch[b] for b in keys], sort=True)
        counts.append(grouped.count())
        if plot.reduce == "mean":
            sums.append(grouped.sum())
            parts.append(grouped.mean())
        else:
            parts.append(grouped.agg(plot.reduce))
    if plot.reduce in ("median", "quantile"):
        values = _quantiles(gathered, keys, plot)
    elif batches == 1:
        values = parts[0]
    elif plot.reduce == "mean":
        total, count = _merge(sums, keys, "sum"), _merge(counts, keys, "sum")
        values = (total / count.where(count > 0)).rename(plot.metric)
    else:
        values = _merge(parts, keys, plot.reduce)
    contour = _merge(contours, keys, "any") if plot.bound_contour else None
    if not with_stats:
        return values, n, contour
    if plot.reduce in ("median", "quantile"):
        stats = _quantile_intervals(gathered, keys, 0.5 if plot.reduce == "median" else plot.q)
    else:
        count = _merge(counts, keys, "sum") if counts else values * 0
        stats = pd.DataFrame({"n": count.astype(int), "ci_low": np.nan, "ci_high": np.nan})
        if plot.metric == "success" and plot.reduce == "mean":  # a proportion of i.i.d. cases
            k = np.rint(values.reindex(count.index).to_numpy() * count.to_numpy())
            stats["ci_low"], stats["ci_high"] = confidence.intervals(k, count.to_numpy(), CI_LEVEL)
    return values, n, contour, stats.reindex(values.index)


def write_plots(spec: Spec, results: Results, out: Path, rows: int = 1 << 18) -> list[str]:
    """Draw the spec's ``[[plot]]`` entries from the results table (read out of core); each PNG
    comes with a CSV of the plotted values. When controllers are compared and a plot does not use
    the controller as an axis, it shows one panel (heatmap) or one line per controller."""
    from ..viz import plots as P  # matplotlib: imported where figures are drawn

    source = SpecCases(spec)
    written = []
    for plot in spec.plots:
        by = [plot.x, plot.y] if plot.kind == "heatmap" else [plot.x]
        facet = CONTROLLER if spec.compared and CONTROLLER not in by else None
        keys = [*by, facet] if facet else by
        values, n, contour, stats = plot_values(spec, plot, results, source, keys, rows, with_stats=True)
        values = values.rename(f"{plot.metric}_{plot.reduce}")
        interval = _has_interval(plot)
        what = (
            "exact (Clopper-Pearson)" if plot.metric == "success" else "distribution-free (order statistics)"
        )
        ci_note = f"{CI_LEVEL:.0%} {what} interval" if interval else None
        per = n // max(len(values), 1)
        title = f"{spec.name}: {spec.description}" if spec.description else spec.name
        if plot.where:
            title += f"\ncases with {plot.subset}"
        if plot.kind == "heatmap":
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
                uncertain=(stats["ci_high"] - stats["ci_low"] > CI_WIDE)
                if plot.metric == "success"
                else None,
                uncertain_note=f"{ci_note} wider than {CI_WIDE:g}" if ci_note else "",
            )
        else:
            fig, _ = P.line(
                values,
                plot.x,
                plot.metric,
                plot.reduced,
                per,
                title=title,
                log=plot.log,
                by=facet,
                ci=stats[["ci_low", "ci_high"]] if interval else None,
                ci_note=ci_note or "",
            )
        P.save(fig, out / f"{plot.stem}.png")
        table = pd.concat([values, stats if interval else stats[["n"]]], axis=1).reset_index()
        table.to_csv(out / f"{plot.stem}.csv", index=False, float_format="%.6g")
        written.append(f"{plot.stem}.png")
    return written


def worst_rows(results: Results, n: int, rows: int = 1 << 18) -> pd.DataFrame:
    """The ``n`` worst cases (:func:`auvjax.viz.report.worst_cases`), read out of core."""
    best = None
    for b in results.batches(["case", "status", "tail_pos_err"], rows):  # merged as they come
        best = _worst_of(best, b, n)
    return results.rows(best["case"].to_numpy())


def _worst_of(best: pd.DataFrame | None, batch: pd.DataFrame, n: int) -> pd.DataFrame:
    """The ``n`` worst of the ``best`` so far and a batch (the worst of each part are the whole's)."""
    b = worst_cases(batch, n)
    return b if best is None else worst_cases(pd.concat([best, b], ignore_index=True), n)


class _Summary:
    """Status counts and success rate, batch by batch."""

    def __init__(self):
        self.counts: pd.Series | None = None
        self.success = self.n = 0

    def add(self, b: pd.DataFrame) -> None:
        c = b["status"].value_counts()
        self.counts = c if self.counts is None else self.counts.add(c, fill_value=0)
        self.success += int(b["success"].sum())
        self.n += len(b)

    def result(self) -> tuple[dict[str, int], float]:
        counts = self.counts
        counts = counts.sort_values(ascending=False, kind="stable") if counts is not None else pd.Series()
        return {k: int(v) for k, v in counts.items()}, self.success / self.n if self.n else float("nan")


def summary(results: Results, rows: int = 1 << 18) -> tuple[dict[str, int], float]:
    """Status counts and the success rate of the table, read out of core."""
    s = _Summary()
    for b in results.batches(["status", "success"], rows):
        s.add(b)
    return s.result()


class Tally:
    """What the end of a sweep needs of all its rows, gathered from each chunk as it finishes
    instead of reading the table back: the ``n`` worst rows (:func:`worst_rows`), the status
    counts and success rate (:func:`summary`) and the rows of the accuracy guard's sample. Valid
    when it has seen every case (:attr:`complete`); a resumed sweep's reused chunks are not
    seen, and it reads the table as before."""

    def __init__(self, n_cases: int, n_worst: int, sample: np.ndarray):
        self.n_cases, self.n_worst, self.sample = n_cases, n_worst, sample
        self.worst: pd.DataFrame | None = None
        self.counts = _Summary()
        self.kept: list[pd.DataFrame] = []

    def add(self, rows: pd.DataFrame) -> None:
        self.worst = _worst_of(self.worst, rows, self.n_worst)
        self.counts.add(rows)
        if len(self.sample):
            self.kept.append(rows[rows["case"].isin(self.sample)])

    @property
    def complete(self) -> bool:
        return self.counts.n == self.n_cases

    def rows(self, cases) -> pd.DataFrame:
        """The guard sample's rows of the given cases, in the order given."""
        kept = pd.concat(self.kept).set_index("case", drop=False)
        return kept.loc[np.asarray(cases, np.int64)].reset_index(drop=True)


def success_interval(spec: Spec, rate: float) -> dict:
    """What the sweep's overall success rate licenses: without a varying ``[grid]`` its cases are
    i.i.d. draws of the ``[random]`` inputs and the rate gets its exact 95% (Clopper-Pearson)
    interval; with one it is an average over the grid's design, not a sample, and gets none (the
    figures' cells carry theirs)."""
    if _grid_varies(spec) or not np.isfinite(rate):
        return {"success_rate_ci": None, "success_rate_is": "an average over the [grid] design (no interval)"}
    n = spec.n_cases
    low, high = confidence.interval(round(rate * n), n, CI_LEVEL)
    return {
        "success_rate_ci": [low, high],
        "success_rate_is": f"a proportion of {n:,} i.i.d. cases; {CI_LEVEL:.0%} exact interval",
    }


def write_trajectories(spec: Spec, worst: pd.DataFrame, out: Path) -> dict:
    """The saved cases' time series (``[sim] trajectories``) and those of the ``worst`` rows (the
    worst cases, :func:`worst_rows`), each as a CSV; ``auvjax report`` draws the worst. Every case
    runs with its own System, step and dtype, stressors included."""
    worst = worst.head(spec.worst_trajectories).reset_index(drop=True)
    ids = worst["case"].astype(int).tolist()
    asked = list(spec.trajectories)
    if not asked and not ids:
        return {"saved": [], "worst": []}
    folder = out / "trajectories"
    folder.mkdir(exist_ok=True)
    series = trajectory.run_cases(spec, [*asked, *ids])
    saved = []
    for c in asked:
        path = folder / f"case_{c}.csv"
        series[c].to_csv(path, index=False, float_format="%.9g")
        saved.append(str(path.relative_to(out)))
    records = []
    bounds = nominal_bound(spec, worst) if ids else []
    for rank, (c, b) in enumerate(zip(ids, bounds, strict=True), 1):
        row = worst.iloc[rank - 1]
        who = f", {row[CONTROLLER]}" if CONTROLLER in worst else ""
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


#: Up to this many cases, the results table is also written as one ``results.parquet`` (read in
#: memory by whoever wants it); beyond, it stays the partitioned dataset ``results/``.
SINGLE_TABLE_MAX = 1_000_000
#: Bytes a results row takes on disk, at most (float64 columns, before compression).
ROW_BYTES_PER_COLUMN = 8


def _columns(spec: Spec) -> int:
    return len(spec.grid) + len(spec.random) + len(engine.METRIC_NAMES) + 4


def feasible(spec: Spec) -> None:
    """Refuse, before any compute, a sweep whose in-memory outputs would not fit: its one-file
    results table (up to :data:`SINGLE_TABLE_MAX` cases; beyond, the table is only on disk) and
    its saved trajectories (the cases are checked against ``--max-cases`` when the spec is read)."""
    n = spec.n_cases
    if n <= SINGLE_TABLE_MAX:
        budget.check_memory(
            f"the results table of {n:,} cases", 3 * 8 * _columns(spec) * n + 64 * n, "split the sweep"
        )
    n_steps = spec.sim.steps[0]
    every = trajectory.every_for(spec)
    saved = len(spec.trajectories) + min(spec.worst_trajectories, n)
    budget.check_memory(
        f"{saved} saved trajectories of {n_steps // every + 1:,} samples",
        2 * 21 * 8 * saved * (n_steps // every + 1),
        "raise [sim].traj_every or save fewer ([sim].trajectories, worst_trajectories)",
    )


def check_disk(spec: Spec, out: Path) -> None:
    """Refuse a sweep whose results table could not fit on the output folder's disk: two copies
    of a one-file table (its parts and the joined file lie side by side until the parts are
    deleted), one of a dataset."""
    import shutil

    copies = 2 if spec.n_cases <= SINGLE_TABLE_MAX else 1
    need = copies * ROW_BYTES_PER_COLUMN * _columns(spec) * spec.n_cases
    free = shutil.disk_usage(out).free
    if need > free:
        raise InvalidInput(
            f"the results of {spec.n_cases:,} cases may take up to {need / 2**30:.3g} GiB and {out} has "
            f"{free / 2**30:.3g} GiB free; write elsewhere (--out) or split the sweep"
        )


def horizon_check(spec: Spec, sample: int = 4096) -> dict | None:
    """Is the spec's horizon long enough for its tail metrics (and ``success``, judged over the
    tail window)? Judged on up to ``sample`` cases spread over the sweep, for the paper's law
    (:mod:`auvjax.studies.horizon`); None when no case runs it."""
    if yang_li.NAME not in spec.systems:
        return None
    rows = np.unique(np.linspace(0, spec.n_cases - 1, min(spec.n_cases, sample)).astype(np.int64))
    law = _paper_law(spec, SpecCases(spec).take(rows))
    if law is None:
        return None
    taken, cols, gains, vehicle = law
    n = int(taken.sum())
    settle, period = (
        np.broadcast_to(a, n) for a in horizon_mod.needs(gains, inputs_mod.value(cols, "r_d"), vehicle)
    )
    t_final, tail = spec.sim.t_final, spec.sim.tail
    short = horizon_mod.shortfalls(settle, period, t_final, tail)
    need_t, need_tail = horizon_mod.enough(settle, period)
    fix_tail = float(np.ceil(max(tail, need_tail)))
    fix_t = max(t_final, fix_tail + float(np.ceil(need_t - need_tail)))
    warning = None
    if short:
        warning = (
            f"the horizon (t_final = {t_final:g} s, tail = {tail:g} s) is short for the tail metrics and "
            f"success of the paper's law: {'; '.join(short)}; set [sim] t_final = {np.ceil(fix_t):g} "
            f"and tail = {np.ceil(fix_tail):g} or more"
        )
    return {
        "judged_cases": n,
        "decades": horizon_mod.DECADES,
        "settle_s_max": float(settle[np.isfinite(settle)].max()) if np.isfinite(settle).any() else None,
        "period_s_max": float(period.max()),
        "warning": warning,
    }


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
    announce: Callable[[Spec, dict | None], Any] | None = None,
) -> dict:
    """Run a validated spec and write ``results.parquet``, ``spec.toml``, ``metadata.json``, figures.

    Finished chunks are kept under ``DIR/results`` until the table is written, so an interrupted
    run loses at most the chunks in flight; ``resume=True`` reuses them (a chunk that does not read
    back whole is recomputed, with a warning). The folder is locked while the sweep runs: a second
    writer is refused before it computes anything, the step's pilot (``[sim] accuracy``)
    included. ``announce(spec, step)``: called once the folder is locked and the step chosen.

    A folder that holds a finished sweep is refused unless ``resume`` (its table is kept when it
    is this spec's and reads back whole; the figures, worst cases and metadata are written again)
    or ``overwrite`` (recomputed). Files that an earlier run wrote there and this one does not (a
    figure its spec no longer draws) are deleted once this run's are written.
    """
    if resume and overwrite:
        raise InvalidInput("--resume and --overwrite exclude each other")
    t0 = time.perf_counter()
    out = output_folder(out)
    with FolderLock(out):
        if not (resume or overwrite):
            refuse_earlier(out, spec.n_cases)  # before the step's pilot
        elif resume:
            spec = _earlier_step(spec, out)  # a kept table's step: no pilot
        spec, step = choose_step(spec)
        kept = _kept_table(spec, out) if resume else None
        feasible(spec)
        if kept is None:  # (a kept table writes nothing of its size)
            check_disk(spec, out)
        if announce is not None:
            announce(spec, step)
        return _run_sweep(spec, out, t0, resume, overwrite, devices, chunk, progress, scheduler, step, kept)


#: The folder of a sweep's chunks, and of its table when that is a dataset (``results/``).
RESULTS_DIR = "results"


def refuse_earlier(out: Path, n_cases: int) -> None:
    """Refuse a run into ``out`` (with neither ``--resume`` nor ``--overwrite``) that would
    replace an earlier sweep's results or finished chunks.

    Raises:
        InvalidInput: naming what the folder holds and the flags that proceed.
    """
    ChunkStore(out, "", n_cases, 0, name=RESULTS_DIR).check(resume=False)
    earlier = _finished_table(out)
    if earlier is not None:
        raise InvalidInput(finished_refusal(out / "results.parquet", earlier["n_cases"]))


def _earlier_run(out: Path) -> dict | None:
    """The metadata of the sweep last finished in ``out``, if any (and readable)."""
    try:
        meta = json.loads((out / "metadata.json").read_text())
    except (OSError, ValueError):
        return None
    return meta if isinstance(meta, dict) and isinstance(meta.get("spec_key"), str) else None


def _finished_table(out: Path) -> dict | None:
    """The metadata of a finished sweep whose table is one file, ``out/results.parquet``; its
    chunks are deleted once that file and the metadata are written, so these two mark it."""
    meta = _earlier_run(out)
    if meta is None or meta.get("results") != "results.parquet" or not isinstance(meta.get("n_cases"), int):
        return None
    return meta if (out / "results.parquet").is_file() else None


def _kept_candidate(out: Path) -> dict | None:
    """The metadata of the finished one-file sweep a resume into ``out`` would keep: none when
    chunks lie beside it (its own, not yet deleted, or a later run's: they are resumed, and their
    manifest judges the spec)."""
    earlier = _finished_table(out)
    return None if earlier is None or (out / RESULTS_DIR).exists() else earlier


def _earlier_step(spec: Spec, out: Path) -> Spec:
    """``spec`` with the step its ``[sim] accuracy`` chose for the finished one-file sweep it
    resumes, when this auvjax computed that sweep: its table was computed at that step, so the
    pilot is not run again (the metadata records the earlier pilot's evidence). Unchanged
    otherwise: without an accuracy, without such a sweep (or with a later run's chunks beside
    it), or without a record of it.

    Raises:
        InvalidInput: the finished sweep is another spec's (before the pilot runs).
    """
    earlier = _kept_candidate(out)
    if spec.accuracy is None or earlier is None or not isinstance(earlier.get("asked_key"), str):
        return spec
    if earlier["asked_key"] != spec.asked_key:
        raise InvalidInput(_another_sweep(out / "results.parquet", earlier["asked_key"], spec.asked_key))
    chosen = earlier.get("step_from_accuracy")
    if _other_version(earlier) or not isinstance(chosen, dict) or not isinstance(chosen.get("dt"), float):
        return spec  # (recomputed, or not recorded: the pilot runs)
    return replace(spec, sim=replace(spec.sim, dt=chosen["dt"]), chosen=chosen)


def _another_sweep(path: Path, was: str, now: str) -> str:
    """Why ``--resume`` is refused for a finished sweep of another spec."""
    return (
        f"{path} holds another sweep's results (spec key {was}, now {now}); --resume needs the same "
        "spec; pass --overwrite to replace them, or write elsewhere (--out)"
    )


def _kept_table(spec: Spec, out: Path) -> tuple[Results, engine.RunInfo, dict] | None:
    """A resumed finished one-file sweep's table, the run info to record and how the table was
    computed, when it is this spec's, this auvjax's, and reads back whole with a row per case;
    None when there is none. One that does not is recomputed, with a warning, never trusted.

    Raises:
        InvalidInput: the table is another spec's.
    """
    earlier = _kept_candidate(out)
    if earlier is None:
        return None
    path = out / "results.parquet"
    if earlier["spec_key"] != spec.key:
        raise InvalidInput(_another_sweep(path, earlier["spec_key"], spec.key))
    why = _unreadable(path, spec) or _other_version(earlier)
    if why:
        _stderr_warning(f"{path} cannot be trusted ({why}); recomputing it")
        return None
    n_steps, dt, _ = spec.sim.steps

    def count(name: str, default: int) -> int:  # as the earlier run recorded it, when it did
        v = earlier.get(name)
        return v if isinstance(v, int) and v >= 1 else default

    devices = earlier.get("devices")
    n_chunks = count("n_chunks", 1)
    info = engine.RunInfo(
        n_cases=spec.n_cases,
        n_chunks=n_chunks,
        chunks_resumed=n_chunks,
        chunk=count("chunk", spec.n_cases),
        devices=[str(d) for d in devices] if isinstance(devices, list) else [],
        n_steps=n_steps,
        dt_used=dt,
        compute_s=0.0,
    )
    return Results([path]), info, _table_run(earlier)


def _table_run(earlier: dict) -> dict:
    """How a kept table was computed: its run's timings and versions (from that run, or carried
    over by a resume before this one)."""
    if isinstance(earlier.get("table_run"), dict):
        return earlier["table_run"]
    return {k: earlier.get(k) for k in ("wall_s", "compute_s", "traj_steps_per_s", "devices", "versions")}


def _unreadable(path: Path, spec: Spec) -> str | None:
    """Why a one-file table is not a whole results table of ``spec`` (every column its rows
    have, a row per case), or None."""
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several kinds for a damaged file
        return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    need = {"case", "status", "success", *engine.METRIC_NAMES, *(a.name for a in (*spec.grid, *spec.random))}
    missing = sorted(need - set(table.column_names))
    if missing:
        return f"it lacks the column(s) {', '.join(missing)}"
    n, cases = spec.n_cases, table.column("case").to_numpy()
    if len(cases) != n or not np.array_equal(cases, np.arange(n)):
        return f"it holds {table.num_rows:,} rows, not one for each of the {n:,} cases"
    return None


def _other_version(earlier: dict) -> str | None:
    """Why a kept table's run is not this auvjax's (its rows could differ), or None."""
    was = (earlier.get("versions") or {}).get("auvjax") if isinstance(earlier.get("versions"), dict) else None
    now = _versions()["auvjax"]
    return None if was == now else f"it was computed by auvjax {was}, this is {now}"


def _outputs(meta: dict | None) -> set[str]:
    """The figures (each a PNG and its CSV) and saved trajectories (CSVs under ``trajectories/``)
    a sweep's metadata names, relative to its folder: only names a sweep writes, whatever else a
    damaged or edited metadata holds (never its tables, spec or lock)."""

    def listed(key: str) -> list:
        v = (meta or {}).get(key)
        return v if isinstance(v, list) else []

    names = set()
    for f in listed("figures"):
        if isinstance(f, str) and "/" not in f and f.endswith(".png") and len(f) > 4:
            names |= {f, f[:-4] + ".csv"}
    saved = [
        *listed("trajectories"),
        *(w.get("csv") for w in listed("worst_trajectories") if isinstance(w, dict)),
    ]
    for t in saved:
        if isinstance(t, str) and t.startswith("trajectories/") and t.endswith(".csv") and t.count("/") == 1:
            names.add(t)
    return names


def _remove_stale(out: Path, earlier: dict | None, meta: dict) -> None:
    """Delete what an earlier run in ``out`` wrote and this one did not (a figure that its spec
    no longer draws), once this run's outputs are written; only files inside ``out``."""
    root = out.resolve()
    for name in sorted(_outputs(earlier) - _outputs(meta)):
        path = (out / name).resolve()
        if path.is_relative_to(root) and path.is_file():
            path.unlink()


def _run_sweep(spec, out, t0, resume, overwrite, devices, chunk, progress, scheduler, step, kept) -> dict:
    # What needs nothing of the sweep's rows is done beside it, on a core that compiling and
    # collecting chunks leave free: the figures' libraries, the accuracy guard's reference run and
    # the compilation of the worst cases' trajectories (each a second or so on a first run).
    background = ThreadPoolExecutor(2, thread_name_prefix="auvjax-sweep")
    try:
        return _sweep_with(
            background, spec, out, t0, resume, overwrite, devices, chunk, progress, scheduler, step, kept
        )
    finally:  # an interrupted sweep waits for what is running there, starts nothing more
        background.shutdown(wait=True, cancel_futures=True)


def _figure_libraries(spec: Spec) -> None:
    """Import what the sweep's figures and intervals will need before they are needed: matplotlib
    (through :mod:`auvjax.viz.plots`) for any figure, scipy.stats for an interval (half a second
    each)."""
    if spec.plots:
        from ..viz import plots  # noqa: F401
    if _needs_intervals(spec):
        confidence.scipy_stats()


def _needs_intervals(spec: Spec) -> bool:
    """Whether :func:`success_interval` or a figure (:func:`write_plots`) gives an interval."""
    return not _grid_varies(spec) or any(_has_interval(p) for p in spec.plots)


def _grid_varies(spec: Spec) -> bool:
    """A varying ``[grid]``: the cases are a design, not an i.i.d. sample."""
    return any(len(a.values) > 1 for a in spec.grid)


def _has_interval(plot: Plot) -> bool:
    """A plotted success rate (exact interval) or median / quantile (order statistics)."""
    return plot.metric == "success" and plot.reduce == "mean" or plot.reduce in ("median", "quantile")


def _compile_trajectories(spec: Spec) -> None:
    """Compile the saved cases' and worst cases' trajectories (:func:`write_trajectories`) for as
    many cases as they will be, before the worst are known: the first cases stand in for them.
    Only for one controller (how compared controllers' worst cases split is not known yet)."""
    asked = sorted(set(spec.trajectories))
    n_worst = min(spec.worst_trajectories, spec.n_cases)
    if len(spec.systems) > 1 or not (asked or n_worst):
        return
    stand_ins = [c for c in range(n_worst + len(asked)) if c not in asked][:n_worst]
    try:
        trajectory.compile_cases(spec, [*asked, *stand_ins])
    except Exception:  # noqa: BLE001 - only a head start: the run proper reports any error where it belongs
        pass


def _computed(spec, source, system, chunk, store, resume, executor, progress, finish) -> engine.RunInfo:
    """Run the sweep's cases into ``store`` (with a progress bar)."""
    from tqdm import tqdm

    with tqdm(total=spec.n_cases, unit="case", unit_scale=True, disable=None if progress else True) as bar:
        _, info = engine.run(
            source,
            spec.base,
            spec.sim,
            system,
            chunk=chunk,
            store=store,
            resume=resume,
            progress=bar.update,
            executor=executor,
            warn=_stderr_warning,
            finish=finish,
            collect=False,
        )
    return info


def _sweep_with(
    background, spec, out, t0, resume, overwrite, devices, chunk, progress, scheduler, step, kept
) -> dict:
    from ..sim import executors

    source = SpecCases(spec)
    system = spec.engine_system()
    started: dict = {}

    def start_background() -> None:  # once the run's own kernel is traced (or nothing to run)
        if started:
            return
        started["figures"] = background.submit(_figure_libraries, spec)
        if spec.guard_samples:
            started["reference"] = background.submit(
                engine.guard_reference,
                source,
                spec.base,
                spec.sim,
                system,
                samples=spec.guard_samples,
                seed=spec.seed,
            )
        started["trajectories"] = background.submit(_compile_trajectories, spec)

    horizon = horizon_check(spec)  # warned of with the results (after every input is validated)
    client = None
    try:  # the cluster, once started, is closed whatever happens
        executor = None
        if kept is not None:  # nothing to compute: no cluster to start
            chunk = kept[1].chunk
        elif scheduler:
            client = executors.connect(scheduler)
            executor = executors.Dask(client)
            start_background()
        else:
            executor = executors.Local(devices or engine.local_devices(), lowered=start_background)
        if executor is not None:
            chunk = engine.round_chunk(min(chunk, spec.n_cases), executor.n_devices)
        single = spec.n_cases <= SINGLE_TABLE_MAX  # its chunks are joined into one file, then deleted
        store = ChunkStore(out, spec.key, spec.n_cases, chunk, name=RESULTS_DIR, kept=not single)
        earlier = _earlier_run(out)
        if overwrite:
            store.clear()
        else:  # refused before anything is written
            store.check(resume)
        (out / "spec.toml").write_text(spec.text)

        n_worst = max(WORST_SAVED, spec.worst_trajectories)
        sample = engine.guard_cases(spec.n_cases, spec.guard_samples, spec.seed)
        tally = Tally(spec.n_cases, n_worst, sample if spec.guard_samples else sample[:0])

        def finish(metrics: pd.DataFrame) -> pd.DataFrame:
            rows = results_table(spec, source.take(metrics["case"].to_numpy()), metrics)
            tally.add(rows)
            return rows

        if kept is not None:
            results, info, table_run = kept
        else:
            info = _computed(spec, source, system, chunk, store, resume, executor, progress, finish)
    finally:
        if client is not None:
            cluster = client.cluster
            client.close()
            if cluster is not None and scheduler.startswith("local:"):
                cluster.close()
    start_background()  # (when every chunk was resumed)
    joined = None
    if kept is None:
        store.finish()
        results = Results(sorted(store.dir.glob("part-*.parquet")))
        if single:  # one file as well, written beside what follows (which reads the parts)
            joined = background.submit(results.write_joined, out / "results.parquet")
        else:
            (out / "results.parquet").unlink(missing_ok=True)  # a smaller earlier run's

    guard = None
    if spec.guard_samples:
        guard = engine.accuracy_guard(
            source,
            spec.base,
            spec.sim,
            tally.rows if tally.complete else results.rows,
            system,
            samples=spec.guard_samples,
            seed=spec.seed,
            rtol=0.0 if spec.accuracy else spec.guard_rtol,
            atol=spec.accuracy or spec.guard_atol,
            judged=POSITION_METRICS if spec.accuracy else (),
            reference=started["reference"].result(),
        )
    figures = background.submit(write_plots, spec, results, out)  # drawn beside what follows
    worst = tally.worst.reset_index(drop=True) if tally.complete else worst_rows(results, n_worst)
    worst.to_parquet(out / "worst.parquet", index=False)
    trajectories = write_trajectories(spec, worst, out)
    status_counts, success_rate = tally.counts.result() if tally.complete else summary(results)
    figures = figures.result()
    if joined is not None:
        joined.result()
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
        "horizon": horizon,
        "systems": {c: s.describe() for c, s in spec.systems.items()},
        "controllers": list(spec.systems),
        "vehicle": vehicle_used(spec),
        "base": spec.base,
        "varying": [a.name for a in (*spec.grid, *spec.random)],
        "devices": info.devices,
        "chunk": info.chunk,
        "n_chunks": info.n_chunks,
        "chunks_resumed": info.chunks_resumed,
        "results": "results.parquet" if single else "results/",
        "status_counts": status_counts,
        "success_rate": success_rate,
        **success_interval(spec, success_rate),
        "accuracy_guard": guard,
        "figures": figures,
        "trajectories": trajectories["saved"],
        "worst_trajectories": trajectories["worst"],
        "spec_key": spec.key,
        "asked_key": spec.asked_key,
        "versions": _versions(),
        **({"table_run": table_run} if kept is not None else {}),  # (a kept table's own run)
    }
    write_atomically(out / "metadata.json", json.dumps(meta, indent=2, default=float) + "\n")
    if joined is not None:  # only now: the table and the metadata mark the finished sweep
        store.clear()
    _remove_stale(out, earlier, meta)
    return meta
