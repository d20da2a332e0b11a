"""A sweep's figures from its results table, read out of core: each ``[[plot]]`` reduced per cell
or point (max, min, mean, median, quantile), with what the sampling licenses (an exact interval
for a success rate, a distribution-free one for a median or quantile), drawn and tabulated."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..sim.store import Results
from . import confidence
from .spec import Plot, Spec, SpecCases
from .table import CI_LEVEL, exceeds_nominal_bound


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


def plotted_rows(spec: Spec, plot: Plot, cases_df: pd.DataFrame) -> np.ndarray:
    """The rows a plot shows: those with its ``where`` values, and of a System that does not take
    a grid axis (and so ran once per value of it, the same case each time) one copy."""
    keep = np.ones(len(cases_df), bool)
    where = dict(plot.where)
    for axis in spec.grid:
        if axis.name in (plot.x, plot.y):
            continue
        grid_value = cases_df[axis.name].to_numpy()
        if axis.choice:  # a controller or plant: only the chosen one, when where names it
            if axis.name in where:
                keep &= grid_value == where[axis.name]
            continue
        if axis.name in where:
            keep &= grid_value == where[axis.name]
        elif spec.compared:
            keep &= spec.taking(cases_df, axis.name) | (grid_value == axis.values[0])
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


def _joined(a, levels: list[str], name: str):
    """``a`` (indexed by the plot's keys) with the index levels ``levels`` joined into one, ``name``."""
    if a is None or not isinstance(getattr(a, "index", None), pd.MultiIndex):
        return a
    idx = a.index.to_frame(index=False)
    idx[name] = idx[levels].astype(str).agg(", ".join, axis=1)
    idx = idx.drop(columns=levels)
    out = a.copy()
    out.index = pd.MultiIndex.from_frame(idx) if idx.shape[1] > 1 else pd.Index(idx[name], name=name)
    return out


def write_plots(spec: Spec, results: Results, out: Path, rows: int = 1 << 18) -> list[str]:
    """Draw the spec's ``[[plot]]`` entries from the results table (read out of core); each PNG
    comes with a CSV of the plotted values. When controllers are compared and a plot does not use
    the controller as an axis, it shows one panel (heatmap) or one line per controller."""
    from ..viz import plots as P  # matplotlib: imported where figures are drawn

    source = SpecCases(spec)
    written = []
    for plot in spec.plots:
        by = [plot.x, plot.y] if plot.kind == "heatmap" else [plot.x]
        facets = [c for c in spec.choices if c not in by and c not in dict(plot.where)]  # a panel or line
        keys = [*by, *facets]
        values, n, contour, stats = plot_values(spec, plot, results, source, keys, rows, with_stats=True)
        facet = facets[0] if facets else None
        if len(facets) > 1:  # one level naming both choices: "ilos, remus100"
            facet = ", ".join(facets)
            values, contour, stats = (_joined(a, facets, facet) for a in (values, contour, stats))
        values = values.rename(f"{plot.metric}_{plot.reduce}")
        interval = has_interval(plot)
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


def has_interval(plot: Plot) -> bool:
    """A plotted success rate (exact interval) or median / quantile (order statistics)."""
    return plot.metric == "success" and plot.reduce == "mean" or plot.reduce in ("median", "quantile")
