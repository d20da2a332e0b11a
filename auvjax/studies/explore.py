"""One sweep as a self-contained interactive page: each ``[[plot]]`` of its spec as a heatmap or
line chart; a click on a cell (or a point) shows, beside it, that cell's metric distribution and
the paths, position errors and inputs (and a 6-DOF plant's depth, attitude, fins and propeller)
of its worst cases, the compared controllers and plants overlaid.

The worst cases' trajectories are saved by the sweep (:func:`save`, into :data:`SAVED`): the
``per_cell`` worst cases of every cell and controller/plant by each plot's metric, simulated once
with the sweep's own Systems, step and dtype, each kept at about :data:`SAMPLES` instants. The
page reads them (:func:`read_saved`); for a folder without them (a sweep run before they were
saved, or with ``per_cell = 0``) it re-simulates the worst cases itself, :data:`MAX_TRAJECTORIES`
in all.

The page is written with Bokeh's standalone ``file_html`` and its INLINE resources: BokehJS and
every number are inside the file, which opens from disk with no server and makes no request.
Bokeh is the optional extra ``auvjax[explore]``.

:func:`gather` computes what the page shows (plain dicts and lists); :func:`page` draws it.
"""

from __future__ import annotations

import html
import json
import math
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from ..sim.store import Results
from ..systems.schema import InvalidInput
from . import spec as spec_mod
from .figures import has_interval, plot_values, plotted_rows
from .folder import versions
from .spec import Spec, SpecCases
from .table import CI_LEVEL

#: How to get what this module needs.
EXTRA = "pip install 'auvjax[explore]'"
#: Worst cases per cell and per controller/plant, by default (saved by the sweep, and shown).
PER_CELL = 3
#: The file in a sweep's folder with its cells' worst trajectories (:func:`save`).
SAVED = "trajectories.parquet"
#: Cases simulated at once when saving them (a last, smaller batch is padded: one compilation).
BATCH = 1024
#: Without saved trajectories, at most this many are re-simulated for one page.
MAX_TRAJECTORIES = 400
#: About this many saved instants per trajectory (the sweep's step, strided).
SAMPLES = 250
#: A page holds at most about this many trajectory instants in all: past it, fewer worst cases
#: per cell (down to one), then fewer instants per trajectory (down to :data:`MIN_SAMPLES`).
PAGE_INSTANTS = 250_000
#: The fewest instants a trajectory keeps on a page; beyond ``PAGE_INSTANTS // MIN_SAMPLES``
#: trajectories, the cells whose worst case is least bad get none on the page (the file has them).
MIN_SAMPLES = 50
#: Bins of a cell's histogram.
BINS = 20
#: Metrics where a small value is the bad one.
HIGHER_IS_BETTER = ("success", "mission_complete")
#: Colours of the compared controllers / plants (Bokeh's Category10).
PALETTE = (
    "#1f77b4",
    "#ff7f0e",
    "#2ca02c",
    "#d62728",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#7f7f7f",
    "#bcbd22",
    "#17becf",
)


def _bokeh():
    try:
        import bokeh
    except ImportError:
        raise InvalidInput(f"the explorer needs Bokeh, an optional extra: {EXTRA}") from None
    return bokeh


def _meta(out: Path) -> dict:
    path = out / "metadata.json"
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError):
        raise InvalidInput(
            f"{out} holds no finished sweep (a readable metadata.json); run auvjax sweep first"
        ) from None
    if not isinstance(meta, dict) or not isinstance(meta.get("sim"), dict):
        raise InvalidInput(f"{path} is not a sweep's metadata")
    return meta


def load(out: str | Path, spec: str | Path | None = None) -> tuple[Spec, dict, Results]:
    """The spec a sweep folder ran (``spec``, else ``out/spec.toml``) at the step it ran, its
    metadata and its results table.

    Raises:
        InvalidInput: the folder holds no finished sweep, its spec cannot be loaded (a user's
            controller lives beside the spec that was run: pass that file as ``spec``), or the
            spec given counts other cases than the sweep.
    """
    out = Path(out)
    if not out.is_dir():
        raise InvalidInput(f"{out} is not a sweep's output folder (no such folder)")
    meta = _meta(out)
    results = Results.in_folder(out)
    path = Path(spec) if spec is not None else out / "spec.toml"
    if spec is None and (not path.is_file() or not path.read_text().strip()):
        raise InvalidInput(
            f"{path} is missing or empty (a sweep run from a dict); pass the spec as {{spec}}", "spec"
        )
    try:
        s = spec_mod.load(path)  # (as auvjax.studies.sweep.load_spec reads a file)
    except InvalidInput as exc:
        hint = "" if spec is not None else "; pass the spec file the sweep ran as {spec}"
        raise InvalidInput(f"{path}: {exc}{hint}", names=("spec",)) from None
    if s.n_cases != meta.get("n_cases"):
        raise InvalidInput(
            f"{path} has {s.n_cases:,} cases and the sweep in {out} {meta.get('n_cases')}: another spec's",
            names=("spec",),
        )
    dt = meta["sim"].get("dt")
    if isinstance(dt, float):  # the step the sweep ran (an accuracy chose it)
        s = replace(s, sim=s.sim.replace(dt=dt))
    return s, meta, results


def _text(v) -> str:
    if isinstance(v, float | np.floating):
        return f"{v:g}"
    return str(v)


def _num(v, digits: int = 4):
    """A JSON number of ``digits`` significant digits (None for NaN; inf as a string)."""
    v = float(v)
    if math.isnan(v):
        return None
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return float(f"{v:.{digits}g}")


def _stride(n_steps: int) -> int:
    """The largest divisor of ``n_steps`` that still saves about :data:`SAMPLES` instants."""
    target = max(1, n_steps // SAMPLES)
    return max(d for d in range(1, target + 1) if n_steps % d == 0)


def _worst_order(values: np.ndarray, ok: np.ndarray, metric: str, cases: np.ndarray) -> np.ndarray:
    """Row order, worst first: cases that are not ok, then the plotted metric's worst (NaN last),
    ties by case index (:func:`worst_cases` picks the same)."""
    return np.lexsort((cases, _badness(values, metric), ok))


def _badness(values: np.ndarray, metric: str) -> np.ndarray:
    """A sort key, smallest for the worst value of ``metric`` (NaN: the largest)."""
    v = np.where(np.isnan(values), -np.inf, values if metric not in HIGHER_IS_BETTER else -values)
    return -v


def _groups(spec: Spec, plot) -> tuple[list[str], list[str]]:
    """A plot's cell axes (x, and y for a heatmap) and its facets (the compared controllers or
    plants it does not fix): a cell's cases are compared per facet."""
    by = [plot.x, plot.y] if plot.kind == "heatmap" else [plot.x]
    return by, [c for c in spec.choices if c not in by and c not in dict(plot.where)]


def worst_cases(spec: Spec, results: Results, per_cell: int = PER_CELL) -> list[pd.DataFrame]:
    """Per ``[[plot]]``: the ``per_cell`` worst cases of each of its cells and facets (columns: the
    cell's axes, the facets, ``case``), worst first by the plot's metric as the page orders them;
    the table read batch by batch (a few columns of the rows of one batch in memory)."""
    metrics = sorted({p.metric for p in spec.plots})
    source = SpecCases(spec)
    kept: list[pd.DataFrame | None] = [None] * len(spec.plots)
    for batch in results.batches(["case", "status", *metrics]):
        case = batch["case"].to_numpy(np.int64)
        grid = pd.DataFrame(source.grid_columns(case))
        ok = (batch["status"] == "ok").to_numpy()
        for i, plot in enumerate(spec.plots):
            by, facets = _groups(spec, plot)
            keep = plotted_rows(spec, plot, grid)
            frame = grid.loc[keep, [*by, *facets]].reset_index(drop=True)
            frame["case"] = case[keep]
            frame["_ok"] = ok[keep]
            frame["_bad"] = _badness(batch[plot.metric].to_numpy(np.float64)[keep], plot.metric)
            frame = frame.dropna(subset=[*by, *facets])
            if kept[i] is not None:
                frame = pd.concat([kept[i], frame], ignore_index=True)
            frame = frame.sort_values(["_ok", "_bad", "case"], kind="stable")
            kept[i] = frame.groupby([*by, *facets], sort=False).head(per_cell).reset_index(drop=True)
    empty = pd.DataFrame(columns=["case"])
    return [empty if k is None else k.drop(columns=["_ok", "_bad"]) for k in kept]


def _plots_key(spec: Spec) -> list[dict]:
    """What of the spec's plots chooses the saved cases (a page with other plots re-simulates)."""
    return [
        {"kind": p.kind, "x": p.x, "y": p.y, "metric": p.metric, "where": [list(w) for w in p.where]}
        for p in spec.plots
    ]


#: The channels saved per trajectory (then a 6-DOF System's extras), and the page's names for them.
CHANNELS = {"x": "x", "y": "y", "x_d": "xd", "y_d": "yd", "F_u": "fu", "F_r": "fr"}
#: A 6-DOF plant's extras the page draws: (saved name, page name, scale to the page's unit).
EXTRAS = (
    ("z", "z", 1.0),
    ("phi", "phi", 180 / math.pi),
    ("theta", "theta", 180 / math.pi),
    ("delta_r", "dr", 180 / math.pi),
    ("delta_s", "ds", 180 / math.pi),
    ("n", "n", 1.0),
)


def _simulate(spec: Spec, cases: np.ndarray, every: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``(t, {channel: (len(cases), n_saved) float32})`` of the given sorted cases, each with its
    own System, step, dtype and random draws (the trajectory its row's metrics came from), in
    batches of :data:`BATCH` (the last padded to it, so each System compiles once); a channel a
    System lacks (a 3-DOF plant's depth) is NaN."""
    from ..sim import kernels
    from . import trajectory

    position = {int(c): j for j, c in enumerate(cases)}
    t, out = None, {}
    for system, columns, keys, mine in trajectory._batches(spec, cases):
        n = len(mine)
        for start in range(0, n, BATCH):
            take = np.arange(start, min(n, start + BATCH))
            real = len(take)
            if n > BATCH and real < BATCH:
                take = np.concatenate([take, np.full(BATCH - real, take[-1])])
            cols = {k: (np.asarray(v)[take] if np.ndim(v) else v) for k, v in columns.items()}
            traj = kernels.simulate(system, cols, spec.sim, save_every=every, draw_ids=np.asarray(keys)[take])
            rows = np.array([position[int(c)] for c in mine[take[:real]]])
            t = np.asarray(traj.t, np.float64)
            found = {
                "x": traj.y.vehicle.x,
                "y": traj.y.vehicle.y,
                "x_d": traj.y.ref.x,
                "y_d": traj.y.ref.y,
                "F_u": traj.controls.F_u,
                "F_r": traj.controls.F_r,
                **(traj.extras or {}),
            }
            for name, a in found.items():
                if name not in out:
                    out[name] = np.full((len(cases), len(t)), np.nan, np.float32)
                out[name][rows] = np.asarray(a, np.float32)[:, :real].T
    return t, out


def save(
    spec: Spec, results: Results, out: str | Path, per_cell: int = PER_CELL, keep: bool = False
) -> dict | None:
    """Simulate and save the ``per_cell`` worst cases of every cell and controller/plant of each
    ``[[plot]]`` (:func:`worst_cases`) into ``out``/:data:`SAVED`, each at about :data:`SAMPLES`
    instants. With ``keep`` (a resumed sweep whose table was kept), a file of the same cases,
    stride, sweep and auvjax is kept as it is. ``per_cell = 0`` or no plot: no file (an earlier
    one is deleted).

    The file: one row per case and instant (``case``, ``t``, ``x``, ``y``, ``x_d``, ``y_d``,
    ``F_u``, ``F_r``, and a 6-DOF plant's ``z``, ``phi``, ``theta``, ``delta_r``, ``delta_s``,
    ``n``; float32 but ``t``), in case order, zstd-compressed (the floats split by byte); its
    schema metadata ``auvjax`` (JSON) says which sweep and plots chose them.

    Returns:
        ``{"file", "per_cell", "cases", "cells", "samples", "bytes", "seconds", "kept"}``, or
        None when nothing is saved.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)
    target = out / SAVED
    if per_cell < 1 or not spec.plots:
        target.unlink(missing_ok=True)
        return None
    t0 = time.perf_counter()
    picks = worst_cases(spec, results, per_cell)
    cells = sum(len(p.drop(columns="case").drop_duplicates()) for p in picks)
    cases = np.unique(np.concatenate([p["case"].to_numpy(np.int64) for p in picks]))
    n_steps, dt, _ = spec.sim.steps
    every = _stride(n_steps)
    info = {
        "spec_key": spec.key,
        "n_cases": spec.n_cases,
        "per_cell": per_cell,
        "every": every,
        "dt": dt,
        "plots": _plots_key(spec),
        "cells": cells,
        "versions": versions(),
    }
    record = {"file": SAVED, "per_cell": per_cell, "cases": len(cases), "cells": cells}
    earlier = _saved_info(target) if keep else None
    if earlier is not None and earlier == {**info, "cases": len(cases)}:
        have = pq.read_table(target, columns=["case"]).column("case").to_numpy()
        if np.array_equal(np.unique(have), cases):
            samples = len(have) // max(1, len(cases))
            size = target.stat().st_size
            return {**record, "samples": samples, "bytes": size, "seconds": 0.0, "kept": True}
    t, channels = _simulate(spec, cases, every) if len(cases) else (np.zeros(0), {})
    m = len(t)
    columns = {"case": np.repeat(cases, m), "t": np.tile(t, len(cases))}
    columns.update({name: a.reshape(-1) for name, a in channels.items()})
    table = pa.table(columns).replace_schema_metadata(
        {"auvjax": json.dumps({**info, "cases": len(cases), "samples": m})}
    )
    tmp = target.with_name(f".{SAVED}.tmp")
    try:
        # (the floats split by byte, the repeated columns as dictionaries: 40.6 against 62.7 MB
        # for fixed_costs' 12,288 trajectories of 301 instants)
        repeated = ["case", "t", "x_d", "y_d"]  # (a reference is mostly every case's)
        floats = [c for c in table.column_names if c not in ("case", "t")]
        pq.write_table(table, tmp, compression="zstd", use_dictionary=repeated, use_byte_stream_split=floats)
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    seconds = time.perf_counter() - t0
    return {**record, "samples": m, "bytes": target.stat().st_size, "seconds": seconds, "kept": False}


def _saved_info(path: Path) -> dict | None:
    """The ``auvjax`` schema metadata of a saved file (less ``samples``), or None."""
    import pyarrow.parquet as pq

    try:
        meta = pq.read_schema(path).metadata or {}
        info = json.loads(meta[b"auvjax"])
    except Exception:  # noqa: BLE001 - no file, not parquet, no or bad metadata: none usable
        return None
    if not isinstance(info, dict):
        return None
    info.pop("samples", None)
    return info


@dataclass(frozen=True)
class Saved:
    """A sweep's saved worst trajectories (:func:`save`), as read back: their cases (sorted), the
    shared instants ``t``, and each channel as ``(len(cases), len(t))``."""

    per_cell: int
    every: int
    t: np.ndarray
    cases: np.ndarray
    channels: dict[str, np.ndarray]

    def row(self, case: int) -> int:
        return int(np.searchsorted(self.cases, case))


def read_saved(out: str | Path, spec: Spec, meta: dict) -> Saved | str:
    """The saved worst trajectories of the sweep in ``out``, or why there are none to use (one
    clause): no file, another run's or another spec's plots, or a file that does not read."""
    import pyarrow.parquet as pq

    path = Path(out) / SAVED
    if not path.is_file():
        return f"{path} is missing (a sweep before auvjax saved them, or one run with --per-cell 0)"
    info = _saved_info(path)
    if info is None:
        return f"{path} has no auvjax metadata"
    if info.get("spec_key") != meta.get("spec_key") or info.get("n_cases") != meta.get("n_cases"):
        return f"{path} is another run's (its sweep key differs from metadata.json's)"
    if info.get("plots") != _plots_key(spec):
        return f"{path} was chosen by other [[plot]]s than this spec's"
    try:
        table = pq.read_table(path).to_pandas()
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several kinds for a damaged file
        return f"{path} does not read ({type(exc).__name__})"
    cases, counts = np.unique(table["case"].to_numpy(np.int64), return_counts=True)
    if not len(cases) or (counts != counts[0]).any() or not table["case"].is_monotonic_increasing:
        return f"{path} holds no trajectories or not one per case"
    m = int(counts[0])
    names = [c for c in table.columns if c not in ("case", "t")]
    channels = {c: table[c].to_numpy(np.float32).reshape(len(cases), m) for c in names}
    t = table["t"].to_numpy(np.float64)[:m]
    return Saved(int(info.get("per_cell", PER_CELL)), int(info.get("every", 1)), t, cases, channels)


def _histogram(values: np.ndarray, log: bool) -> tuple[list, list]:
    """Common bin edges of a cell's finite values, and the count per bin (a constant: one bin)."""
    finite = values[np.isfinite(values)]
    if not len(finite):
        return [], []
    lo, hi = float(finite.min()), float(finite.max())
    if log and lo > 0 and hi > lo:
        edges = np.geomspace(lo, hi, BINS + 1)
    elif hi > lo:
        edges = np.linspace(lo, hi, BINS + 1)
    else:
        edges = np.array([lo - 0.5 * (abs(lo) or 1.0) * 0.01, hi + 0.5 * (abs(hi) or 1.0) * 0.01])
    return [_num(e, 10) for e in edges], edges.tolist()


def gather(
    spec: Spec,
    meta: dict,
    results: Results,
    per_cell: int = PER_CELL,
    max_trajectories: int | None = None,
    saved: Saved | None = None,
) -> dict:
    """What the page shows: per ``[[plot]]`` its cells (value, interval, case count, per
    controller/plant the histogram and worst cases), and the worst cases' trajectories: the
    ``saved`` ones (:func:`read_saved`), or without them re-simulated here.

    ``per_cell`` worst cases per cell and controller/plant (at most the saved ones), fewer when
    the page's trajectories would exceed ``max_trajectories`` (re-simulated: default
    :data:`MAX_TRAJECTORIES`) or :data:`PAGE_INSTANTS` instants (saved: then fewer instants each,
    down to :data:`MIN_SAMPLES`, and at most ``PAGE_INSTANTS // MIN_SAMPLES`` trajectories).

    Returns:
        ``{"plots": [...], "cells": {key: ...}, "trajectories": {case: ...}, "t": instants,
        "refs": [reference paths], "per_cell": n, "cut": number of cells left without
        trajectories, "every": stride, "source": "saved" or "re-simulated", "facets": {label:
        colour}}``.
    """
    if per_cell < 1:
        raise InvalidInput(f"{{per_cell}} must be >= 1, got {per_cell}", "per_cell")
    source = SpecCases(spec)
    metrics = sorted({p.metric for p in spec.plots})
    table = results.read(["case", "status", *metrics])
    grid = pd.DataFrame(source.grid_columns(table["case"].to_numpy()))
    plots, cells, wanted = [], {}, []
    facet_labels: list[str] = []
    have = None if saved is None else saved.cases
    for i, plot in enumerate(spec.plots):
        by, facets = _groups(spec, plot)
        values, _, _, stats = plot_values(spec, plot, results, source, [*by, *facets], with_stats=True)
        frame = pd.concat([values.rename("value"), stats], axis=1).reset_index()
        frame["facet"] = frame[facets].astype(str).agg(", ".join, axis=1) if facets else ""
        keep = plotted_rows(spec, plot, grid)
        rows = pd.concat([grid[keep].reset_index(drop=True), table[keep].reset_index(drop=True)], axis=1)
        rows = rows.loc[:, ~rows.columns.duplicated()]
        rows["facet"] = rows[facets].astype(str).agg(", ".join, axis=1) if facets else ""
        marks = []
        for _, r in frame.iterrows():
            key = f"{i}|" + "|".join(_text(r[b]) for b in by)
            facet_labels.append(r["facet"])
            marks.append(
                {
                    "key": key,
                    **{b: (_text(r[b]) if plot.kind == "heatmap" else r[b]) for b in by},
                    "facet": r["facet"],
                    "value": float(r["value"]),
                    "n": int(r["n"]) if pd.notna(r["n"]) else 0,
                    "ci_low": float(r["ci_low"]) if pd.notna(r["ci_low"]) else None,
                    "ci_high": float(r["ci_high"]) if pd.notna(r["ci_high"]) else None,
                }
            )
        for cell, group in rows.groupby(by, sort=True):
            cell = cell if isinstance(cell, tuple) else (cell,)
            key = f"{i}|" + "|".join(_text(c) for c in cell)
            values_all = group[plot.metric].to_numpy(np.float64)
            shown, edges = _histogram(values_all, plot.log)
            entry = {
                "title": f"{plot.metric} ({plot.reduced}) at "
                + ", ".join(f"{b} = {_text(c)}" for b, c in zip(by, cell, strict=True)),
                "edges": shown,
                "nonfinite": int((~np.isfinite(values_all)).sum()),
                "facets": [],
            }
            for facet, sub in group.groupby("facet", sort=True):
                v = sub[plot.metric].to_numpy(np.float64)
                case = sub["case"].to_numpy(np.int64)
                order = _worst_order(v, (sub["status"] == "ok").to_numpy(), plot.metric, case)
                counts = np.histogram(v[np.isfinite(v)], bins=edges)[0].tolist() if edges else []
                worst = case[order]
                if have is not None:  # the saved ones, in the same order (each cell's first ones)
                    worst = worst[np.isin(worst, have)][:per_cell]
                entry["facets"].append(
                    {"label": facet, "n": len(sub), "counts": counts, "worst": worst[:per_cell].tolist()}
                )
                wanted.append(
                    (float(np.nan_to_num(-_worst_value(v[order[:1]], plot.metric), nan=np.inf)), key, facet)
                )
            cells[key] = entry
        plots.append(
            {
                "index": i,
                "kind": plot.kind,
                "x": plot.x,
                "y": plot.y,
                "metric": plot.metric,
                "reduced": plot.reduced,
                "log": plot.log,
                "where": plot.subset if plot.where else "",
                "facet_name": ", ".join(facets),
                "interval": f"{CI_LEVEL:.0%} interval" if has_interval(plot) else "",
                "marks": marks,
            }
        )
    # the worst cases shown: per_cell of each cell and facet, fewer when over the page's cap
    n_groups = len(wanted)
    if saved is None:
        every = _stride(spec.sim.steps[0])
        cap = max_trajectories or MAX_TRAJECTORIES
        full = cap  # (re-simulated: all at full resolution)
    else:
        every = saved.every
        per_cell = min(per_cell, saved.per_cell)
        cap = max_trajectories or PAGE_INSTANTS // MIN_SAMPLES
        full = max(1, PAGE_INSTANTS // max(1, len(saved.t)))
    per = per_cell
    while per > 1 and per * n_groups > full:
        per -= 1
    budget, cut, chosen = cap, 0, set()
    for key, facet in _ranked(wanted):
        f = next(f for f in cells[key]["facets"] if f["label"] == facet)
        mine = f["worst"][:per]
        new = [c for c in mine if c not in chosen]
        if len(new) > budget:
            f["worst"] = []
            cut += 1
            continue
        f["worst"] = mine
        chosen.update(new)
        budget -= len(new)
    if saved is None:
        t, series = _resimulated(spec, sorted(chosen), every)
    else:
        t, series = _from_saved(saved, sorted(chosen))
    t, trajectories, refs = _page_series(t, series, table, spec, metrics)
    labels = list(dict.fromkeys(facet_labels))
    return {
        "plots": plots,
        "cells": cells,
        "trajectories": trajectories,
        "t": t,
        "refs": refs,
        "per_cell": per,
        "cut": cut,
        "every": every,
        "source": "re-simulated" if saved is None else "saved",
        "facets": {label: PALETTE[k % len(PALETTE)] for k, label in enumerate(labels)},
    }


def _ranked(wanted: list[tuple[float, str, str]]) -> list[tuple[str, str]]:
    """The (cell, facet) groups in the order they get trajectories when even one each is too
    many: taking turns between the plots (their metrics do not compare), each plot's worst
    first."""
    by_plot: dict[str, list] = {}
    for badness, key, facet in wanted:
        by_plot.setdefault(key.split("|", 1)[0], []).append((badness, key, facet))
    turns = [sorted(groups) for groups in by_plot.values()]
    return [
        (key, facet)
        for _, _, (_, key, facet) in sorted(
            (k, p, g) for p, groups in enumerate(turns) for k, g in enumerate(groups)
        )
    ]


def _worst_value(v: np.ndarray, metric: str) -> float:
    if not len(v):
        return np.nan
    return float(v[0]) if metric not in HIGHER_IS_BETTER else -float(v[0])


def _resimulated(spec: Spec, cases: list[int], every: int) -> tuple[np.ndarray, dict]:
    """``(t, {case: {channel: values}})``: each case re-run (the sweep's System, step, dtype)."""
    if not cases:
        return np.zeros(0), {}
    from .trajectory import run_cases

    frames = run_cases(spec, cases, every)
    names = [*CHANNELS, *(e for e, *_ in EXTRAS)]
    t = next(iter(frames.values()))["t"].to_numpy(np.float64)
    return t, {c: {n: df[n].to_numpy() for n in names if n in df} for c, df in frames.items()}


def _from_saved(saved: Saved, cases: list[int]) -> tuple[np.ndarray, dict]:
    """``(t, {case: {channel: values}})`` of saved trajectories, each with about
    ``PAGE_INSTANTS / len(cases)`` instants (at least :data:`MIN_SAMPLES`, at most all): evenly
    spaced, the first and the last kept."""
    m = len(saved.t)
    keep = max(MIN_SAMPLES, PAGE_INSTANTS // max(1, len(cases)))
    idx = np.arange(m) if keep >= m else np.unique(np.linspace(0, m - 1, keep).round().astype(np.int64))
    out = {}
    for c in cases:
        j = saved.row(c)
        out[c] = {n: a[j, idx] for n, a in saved.channels.items() if not np.isnan(a[j]).all()}
    return saved.t[idx], out


def _page_series(t: np.ndarray, series: dict, table: pd.DataFrame, spec: Spec, metrics: list[str]):
    """The page's trajectories: ``(t, {case: {x, y, ref, fu, fr, [z, phi, theta, dr, ds, n],
    label}}, [references])``; the instants shared, each distinct reference path once (a cell's
    cases mostly share theirs), angles in degrees, 3 to 5 significant digits."""
    if not series:
        return [], {}, []
    rows = table.set_index("case")
    cases = sorted(series)
    grid = pd.DataFrame(SpecCases(spec).grid_columns(np.asarray(cases, np.int64)), index=cases)
    refs: list[dict] = []
    seen: dict[tuple, int] = {}
    out = {}
    for c in cases:
        s = series[c]
        ref = {"x": [_num(v, 5) for v in s["x_d"]], "y": [_num(v, 5) for v in s["y_d"]]}
        r = seen.setdefault((tuple(ref["x"]), tuple(ref["y"])), len(refs))
        if r == len(refs):
            refs.append(ref)
        names = [_text(grid.loc[c, k]) for k in spec.choices if k in grid]
        said = ", ".join(f"{m} {_text(_num(rows.loc[c, m]))}" for m in metrics)
        tr = {
            "x": [_num(v, 5) for v in s["x"]],
            "y": [_num(v, 5) for v in s["y"]],
            "ref": r,
            "fu": [_num(v, 3) for v in s["F_u"]],
            "fr": [_num(v, 3) for v in s["F_r"]],
        }
        for name, short, scale in EXTRAS:
            if name in s:
                tr[short] = [_num(v * scale, 4 if name == "z" else 3) for v in s[name]]
        tr["label"] = (
            f"case {c}" + (f" ({', '.join(names)})" if names else "") + f": {rows.loc[c, 'status']}, {said}"
        )
        out[str(c)] = tr
    return [_num(v) for v in t], out, refs


def facts(spec: Spec, meta: dict) -> tuple[dict, list[str]]:
    """The sweep's names and numbers, and every warning it printed (horizon, accuracy guard)."""
    systems = meta.get("systems") or {}
    references = sorted(
        {s.get("reference") for s in systems.values() if isinstance(s, dict) and s.get("reference")}
    )
    vehicle = meta.get("vehicle") or {}
    names = {
        "controllers": ", ".join(meta.get("controllers") or []) or "yang-li-2016",
        "plants": ", ".join(meta.get("plants") or []) or "fossen-3dof",
        "reference": ", ".join(references) or "circle",
        "vehicle": ", ".join(f"{k}={_text(v)}" for k, v in vehicle.items()),
        "cases": f"{meta.get('n_cases', spec.n_cases):,}",
        "status": ", ".join(f"{k}: {v:,}" for k, v in (meta.get("status_counts") or {}).items()),
        "step": f"{meta.get('dtype', spec.sim.dtype)}, dt {spec.sim.steps[1]:g} s, {spec.sim.t_final:g} s",
    }
    stability = meta.get("stability")
    if isinstance(stability, dict) and stability.get("verdict"):
        names["stability"] = f"{stability['verdict']}: {stability.get('reason', '')}"
    if meta.get("success_rate") is not None:
        ci = meta.get("success_rate_ci")
        rate = f"{meta['success_rate']:.1%}"
        names["success rate"] = rate + (
            f" ({CI_LEVEL:.0%} exact interval [{ci[0]:.1%}, {ci[1]:.1%}])"
            if ci
            else f" ({meta.get('success_rate_is', '')})"
        )
    warnings = []
    for what in ("horizon", "accuracy_guard"):
        found = meta.get(what)
        if isinstance(found, dict) and found.get("warning"):
            said, prefix = found["warning"], f"{what.replace('_', ' ')}: "
            warnings.append(said if said.startswith(prefix) else prefix + said)  # (the guard's says so)
    bad = {k: v for k, v in (meta.get("status_counts") or {}).items() if k != "ok" and v}
    if bad:
        warnings.append("cases not ok: " + ", ".join(f"{k} {v:,}" for k, v in bad.items()))
    warnings += checked_warnings(spec)
    return names, warnings


def checked_warnings(spec: Spec) -> list[str]:
    """What the sweep warned of before its first chunk (a turn the plant cannot fly, a waypoint a
    rounded corner misses): :func:`~auvjax.studies.spec.check_systems` again, which printed them,
    its warnings recorded (a spec refused now is said so)."""
    import warnings as py_warnings

    with py_warnings.catch_warnings(record=True) as caught:
        py_warnings.simplefilter("always")
        try:
            spec_mod.check_systems(spec)
        except InvalidInput as exc:
            return [f"the spec is refused by this version of auvjax: {exc}"]
    said = dict.fromkeys(str(w.message) for w in caught if issubclass(w.category, RuntimeWarning))
    return list(said)


#: The detail panel's line sources: (name, x of a trajectory, y of it, what its label says first).
#: ``t`` is the page's shared instants, ``xd``/``yd`` the trajectory's reference path, ``e`` the
#: position error |p - p_d| (computed in the browser); the last six are a 6-DOF plant's.
LINES = (
    ("paths", "x", "y", ""),
    ("refs", "xd", "yd", "reference of "),
    ("errs", "t", "e", ""),
    ("fus", "t", "fu", "F_u of "),
    ("frs", "t", "fr", "F_r of "),
    ("zs", "t", "z", "depth of "),
    ("phis", "t", "phi", "roll of "),
    ("thetas", "t", "theta", "pitch of "),
    ("drs", "t", "dr", "rudder of "),
    ("dss", "t", "ds", "stern planes of "),
    ("ns", "t", "n", "propeller of "),
)
#: The sources only a 6-DOF plant's trajectories fill.
SIX_DOF = ("zs", "phis", "thetas", "drs", "dss", "ns")

#: The page's script: a click fills that plot's detail panel from the page's data.
SCRIPT = r"""
var LINES = %s;
window.auvjaxData = null;
window.auvjaxSeries = function (data, tr, name) {
  if (name === "t") { return data.t; }
  if (name === "xd") { return data.refs[tr.ref].x; }
  if (name === "yd") { return data.refs[tr.ref].y; }
  if (name === "e" && tr.e === undefined) {
    var r = data.refs[tr.ref];
    tr.e = tr.x.map(function (x, k) {
      var y = tr.y[k], xd = r.x[k], yd = r.y[k];
      return x === null || y === null || xd === null || yd === null ? NaN : Math.hypot(x - xd, y - yd);
    });
  }
  return tr[name];
};
window.auvjaxShow = function (index, key) {
  if (!window.auvjaxData) {
    window.auvjaxData = JSON.parse(document.getElementById("auvjax-data").textContent);
  }
  var data = window.auvjaxData, cell = data.cells[key], doc = Bokeh.documents[0];
  if (!cell) { return; }
  function model(name) { return doc.get_model_by_name(name + "-" + index); }
  var hist = {left: [], right: [], top: [], color: [], label: []};
  var lines = {};
  LINES.forEach(function (l) { lines[l[0]] = {xs: [], ys: [], color: [], label: []}; });
  var shown = [];
  var num = function (v) { return v === "inf" ? Infinity : v === "-inf" ? -Infinity : v; };
  cell.facets.forEach(function (f) {
    var color = data.facets[f.label] || "#1f77b4", name = f.label || "cases";
    for (var b = 0; b < f.counts.length; b++) {
      hist.left.push(num(cell.edges[b])); hist.right.push(num(cell.edges[b + 1]));
      hist.top.push(f.counts[b]); hist.color.push(color); hist.label.push(name + " (" + f.n + " cases)");
    }
    f.worst.forEach(function (c) {
      var tr = data.trajectories[String(c)];
      if (!tr) { return; }
      shown.push(c);
      LINES.forEach(function (l) {
        var ys = window.auvjaxSeries(data, tr, l[2]);
        if (ys === undefined) { return; }
        var target = lines[l[0]];
        target.xs.push(window.auvjaxSeries(data, tr, l[1])); target.ys.push(ys); target.color.push(color);
        target.label.push(l[3] + tr.label);
      });
    });
  });
  model("hist").data = hist;
  LINES.forEach(function (l) { var m = model(l[0]); if (m) { m.data = lines[l[0]]; } });
  var note = cell.nonfinite ? " (" + cell.nonfinite + " non-finite values not binned)" : "";
  var legend = cell.facets.map(function (f) {
    return '<span style="color:' + (data.facets[f.label] || "#1f77b4") + '">&#9632; ' +
      (f.label || "cases") + " (" + f.n + " cases)</span>";
  }).join(" &nbsp; ");
  model("title").text = "<b>" + cell.title + "</b>" + note + "<br>" + legend + "<br>worst cases shown: " +
    (shown.length ? shown.join(", ") : "none (over the page's cap)");
  document.body.setAttribute("data-shown-" + index, key);
  document.body.setAttribute("data-cases-" + index, shown.join(","));
  document.body.setAttribute("data-shown", key);
  document.body.setAttribute("data-cases", shown.join(","));
};
"""
SCRIPT = SCRIPT % json.dumps(LINES)


def _tooltips(p: dict) -> list[tuple[str, str]]:
    tips = [(p["x"], "@" + p["x"] if p["kind"] == "heatmap" else "@x_text")]
    if p["y"]:
        tips.append((p["y"], "@" + p["y"]))
    if p["facet_name"]:
        tips.append((p["facet_name"], "@facet"))
    tips += [(f"{p['metric']} ({p['reduced']})", "@value_text"), ("cases", "@n")]
    if p["interval"]:
        tips.append((p["interval"], "@interval"))
    return tips


def _mark_columns(p: dict, marks: list[dict]) -> dict:
    cols = {k: [m.get(k) for m in marks] for k in ("key", "facet", "n")}
    cols["value_text"] = [_text(_num(m["value"])) for m in marks]
    cols["interval"] = [
        f"[{_text(_num(m['ci_low']))}, {_text(_num(m['ci_high']))}]" if m["ci_low"] is not None else "none"
        for m in marks
    ]
    finite = [m["value"] if math.isfinite(m["value"]) else float("nan") for m in marks]
    cols["value"] = finite
    return cols


def _tap(i: int, source):
    from bokeh.models import CustomJS

    return CustomJS(
        args={"src": source},
        code=f"var s = src.selected.indices; if (s.length) {{ window.auvjaxShow({i}, src.data.key[s[0]]); }}",
    )


def _main_figures(p: dict, data: dict, title: str) -> list:
    """A plot's figures: one heatmap panel per compared controller/plant, or one line chart."""
    from bokeh.models import ColorBar, ColumnDataSource, HoverTool, LinearColorMapper, LogColorMapper, TapTool
    from bokeh.palettes import Viridis256
    from bokeh.plotting import figure

    i, marks = p["index"], p["marks"]
    if p["kind"] == "heatmap":
        xs = list(dict.fromkeys(m[p["x"]] for m in sorted(marks, key=lambda m: _order(m[p["x"]]))))
        ys = list(dict.fromkeys(m[p["y"]] for m in sorted(marks, key=lambda m: _order(m[p["y"]]))))
        finite = [m["value"] for m in marks if math.isfinite(m["value"])]
        positive = [v for v in finite if v > 0]
        if p["log"] and positive:
            mapper = LogColorMapper(
                palette=Viridis256, low=min(positive), high=max(positive), nan_color="#bbbbbb"
            )
        else:
            mapper = LinearColorMapper(
                palette=Viridis256,
                low=min(finite, default=0),
                high=max(finite, default=1),
                nan_color="#bbbbbb",
            )
        facets = list(dict.fromkeys(m["facet"] for m in marks))
        x_num, y_num = _fine(xs), _fine(ys)  # a fine numeric grid: a numeric axis, not 64 names
        figs = []
        width = max(260, min(420, 900 // max(1, len(facets))))
        for k, facet in enumerate(facets):
            mine = [m for m in marks if m["facet"] == facet]
            cols = _mark_columns(p, mine)
            cols[p["x"]] = [float(m[p["x"]]) if x_num else m[p["x"]] for m in mine]
            cols[p["y"]] = [float(m[p["y"]]) if y_num else m[p["y"]] for m in mine]
            source = ColumnDataSource(cols, name=f"cells-{i}-{k}")
            f = figure(
                x_range=_span(xs) if x_num else xs,
                y_range=_span(ys) if y_num else ys,
                width=width + (90 if k == len(facets) - 1 else 0),
                height=width,
                title=facet or title,
                x_axis_label=p["x"],
                y_axis_label=p["y"] if k == 0 else None,
                tools="tap,hover,save",
                toolbar_location=None,
                name=f"heatmap-{i}-{k}",
            )
            f.rect(
                x=p["x"],
                y=p["y"],
                width=_step(xs) if x_num else 1,
                height=_step(ys) if y_num else 1,
                source=source,
                fill_color={"field": "value", "transform": mapper},
                line_color=None,
                selection_line_color="black",
                selection_line_width=3,
                nonselection_fill_alpha=1.0,
            )
            f.select_one(HoverTool).tooltips = _tooltips(p)
            f.select_one(TapTool).behavior = "select"
            f.xaxis.major_label_orientation = 0.8
            f.grid.visible = False
            source.selected.js_on_change("indices", _tap(i, source))
            figs.append(f)
        figs[-1].add_layout(ColorBar(color_mapper=mapper, title=p["metric"]), "right")
        return figs
    numeric = all(isinstance(m[p["x"]], int | float) and math.isfinite(m[p["x"]]) for m in marks)
    xs = sorted({m[p["x"]] for m in marks}, key=_order)
    f = figure(
        width=560,
        height=400,
        title=title,
        x_axis_label=p["x"],
        y_axis_label=f"{p['metric']} ({p['reduced']})",
        y_axis_type="log" if p["log"] else "linear",
        **({} if numeric else {"x_range": [_text(x) for x in xs]}),
        tools="tap,hover,pan,wheel_zoom,reset,save",
        name=f"line-{i}",
    )
    for facet in dict.fromkeys(m["facet"] for m in marks):
        mine = sorted((m for m in marks if m["facet"] == facet), key=lambda m: _order(m[p["x"]]))
        cols = _mark_columns(p, mine)
        cols["x"] = [m[p["x"]] if numeric else _text(m[p["x"]]) for m in mine]
        cols["x_text"] = [_text(m[p["x"]]) for m in mine]
        cols["lo"] = [_clip(m["ci_low"], m["value"]) for m in mine]
        cols["hi"] = [_clip(m["ci_high"], m["value"]) for m in mine]
        source = ColumnDataSource(cols)
        color = data["facets"].get(facet, PALETTE[0])
        legend = {"legend_label": facet} if facet else {}
        f.line("x", "value", source=source, color=color, line_width=2, **legend)
        if p["interval"]:
            f.segment("x", "lo", "x", "hi", source=source, color=color, line_width=6, alpha=0.3)
        r = f.scatter(
            "x", "value", source=source, color=color, size=11, nonselection_fill_alpha=0.6, **legend
        )
        r.selection_glyph = None
        source.selected.js_on_change("indices", _tap(i, source))
    f.select_one(HoverTool).tooltips = _tooltips(p)
    f.select_one(TapTool).behavior = "select"
    if any(m["facet"] for m in marks):
        f.legend.location = "top_left"
        f.legend.click_policy = "hide"
    return [f]


#: A numeric grid axis of more values than this is drawn on a numeric axis (its names overlap).
FINE = 16


def _fine(factors: list[str]) -> bool:
    """Is a heatmap axis a fine grid of finite numbers, evenly spaced (to 0.1%: its names have 6
    significant digits)?"""
    try:
        v = np.array([float(f) for f in factors])
    except ValueError:
        return False
    if len(v) <= FINE or not np.isfinite(v).all():
        return False
    d = np.diff(v)
    return bool(np.all(d > 0) and np.ptp(d) <= 1e-3 * d.max())


def _step(factors: list[str]) -> float:
    return float(np.diff([float(f) for f in factors]).min())


def _span(factors: list[str]) -> tuple[float, float]:
    half = _step(factors) / 2
    return float(factors[0]) - half, float(factors[-1]) + half


def _clip(v, value):
    if v is None or not math.isfinite(v):
        return value if math.isfinite(value) else float("nan")
    return v


def _order(v):
    try:
        return (0, float(v), "")
    except (TypeError, ValueError):
        return (1, 0.0, str(v))


def _first_cell(p: dict) -> str | None:
    """The key of the plot's worst cell (shown before any click)."""
    marks = [m for m in p["marks"] if not math.isnan(m["value"])]
    if not marks:
        return p["marks"][0]["key"] if p["marks"] else None
    sign = -1.0 if p["metric"] in HIGHER_IS_BETTER else 1.0
    return max(marks, key=lambda m: sign * m["value"])["key"]


def _detail_columns(cell: dict | None, data: dict) -> tuple[dict, dict, list[int]]:
    """What :data:`SCRIPT` puts in a detail panel for ``cell`` (the same columns, in Python): the
    histogram's, each of :data:`LINES`'s, and the cases shown."""

    def num(v):
        return float(v) if not isinstance(v, str) else float(v.replace("inf", "Infinity"))

    def value(v):
        return float("nan") if v is None else v

    hist = {"left": [], "right": [], "top": [], "color": [], "label": []}
    lines = {name: {"xs": [], "ys": [], "color": [], "label": []} for name, *_ in LINES}
    shown: list[int] = []
    for f in (cell or {}).get("facets", []):
        color = data["facets"].get(f["label"], PALETTE[0])
        name = f["label"] or "cases"
        for b, count in enumerate(f["counts"]):
            hist["left"].append(num(cell["edges"][b]))
            hist["right"].append(num(cell["edges"][b + 1]))
            hist["top"].append(count)
            hist["color"].append(color)
            hist["label"].append(f"{name} ({f['n']} cases)")
        for c in f["worst"]:
            tr = data["trajectories"].get(str(c))
            if tr is None:
                continue
            shown.append(c)
            for target, x, y, said in LINES:
                ys = _series(data, tr, y)
                if ys is None:
                    continue
                lines[target]["xs"].append([value(v) for v in _series(data, tr, x)])
                lines[target]["ys"].append([value(v) for v in ys])
                lines[target]["color"].append(color)
                lines[target]["label"].append(said + tr["label"])
    return hist, lines, shown


def _series(data: dict, tr: dict, name: str) -> list | None:
    """A trajectory's series ``name`` on the page, as :data:`SCRIPT`'s ``auvjaxSeries`` reads it
    (None where the trajectory has none)."""
    if name == "t":
        return data["t"]
    if name in ("xd", "yd"):
        return data["refs"][tr["ref"]][name[0]]
    if name == "e":
        ref = data["refs"][tr["ref"]]
        parts = zip(tr["x"], tr["y"], ref["x"], ref["y"], strict=True)
        return [float("nan") if None in p else math.hypot(p[0] - p[2], p[1] - p[3]) for p in parts]
    return tr.get(name)


def _title_text(cell: dict | None, shown: list[int], colours: dict) -> str:
    """The detail panel's heading, as :data:`SCRIPT` writes it: the cell, a colour key, the cases."""
    if cell is None:
        return "<i>click a cell to see its cases</i>"
    note = f" ({cell['nonfinite']} non-finite values not binned)" if cell["nonfinite"] else ""
    key = " &nbsp; ".join(
        f'<span style="color:{colours.get(f["label"], PALETTE[0])}">&#9632; '
        f"{html.escape(f['label'] or 'cases')} ({f['n']} cases)</span>"
        for f in cell["facets"]
    )
    cases = ", ".join(map(str, shown)) or "none (over the page's cap)"
    return f"<b>{html.escape(cell['title'])}</b>{note}<br>{key}<br>worst cases shown: {cases}"


def _detail(p: dict, data: dict) -> tuple[list, list]:
    """A plot's detail panel: the clicked cell's heading, histogram, worst paths, position errors
    and inputs (the plot's worst cell before any click), and a 6-DOF plant's panels (or none)."""
    from bokeh.models import ColumnDataSource, Div, HoverTool
    from bokeh.plotting import figure

    i = p["index"]
    first = _first_cell(p)
    cell = data["cells"].get(first) if first else None
    h0, lines, shown = _detail_columns(cell, data)
    title = Div(text=_title_text(cell, shown, data["facets"]), width=520, name=f"title-{i}")
    hist = ColumnDataSource(h0, name=f"hist-{i}")
    six_dof = any("z" in tr for tr in data["trajectories"].values())
    src = {n: ColumnDataSource(lines[n], name=f"{n}-{i}") for n, *_ in LINES if n not in SIX_DOF or six_dof}
    h = figure(
        width=520,
        height=200,
        title=f"the cell's {p['metric']}: distribution of its cases",
        x_axis_type="log" if p["log"] else "linear",
        x_axis_label=p["metric"],
        y_axis_label="cases",
        tools="hover,save",
        toolbar_location=None,
    )
    h.quad(left="left", right="right", top="top", bottom=0, color="color", alpha=0.45, source=hist)
    h.select_one(HoverTool).tooltips = [("", "@label"), ("bin", "[@left, @right]"), ("cases", "@top")]
    path = figure(
        width=520,
        height=360,
        title="worst cases: path (solid) against the reference (dashed)",
        x_axis_label="x (m)",
        y_axis_label="y (m)",
        match_aspect=True,
        tools="pan,wheel_zoom,reset,hover,save",
    )
    path.multi_line(
        "xs", "ys", color="color", line_dash="dashed", line_width=1, alpha=0.7, source=src["refs"]
    )
    path.multi_line("xs", "ys", color="color", line_width=2, source=src["paths"])
    path.select_one(HoverTool).tooltips = [("", "@label")]
    err = figure(
        width=520,
        height=240,
        title="worst cases: position error over time",
        x_axis_label="t (s)",
        y_axis_label="|p - p_d| (m)",
        tools="pan,wheel_zoom,reset,hover,save",
    )
    err.multi_line("xs", "ys", color="color", line_width=2, source=src["errs"])
    err.select_one(HoverTool).tooltips = [("", "@label")]
    inputs = figure(
        width=520,
        height=240,
        title="worst cases: inputs, F_u (solid) and F_r (dashed)",
        x_axis_label="t (s)",
        y_axis_label="F_u (N), F_r (N m)",
        tools="pan,wheel_zoom,reset,hover,save",
    )
    inputs.multi_line("xs", "ys", color="color", line_width=2, source=src["fus"])
    inputs.multi_line("xs", "ys", color="color", line_width=1, line_dash="dashed", source=src["frs"])
    inputs.select_one(HoverTool).tooltips = [("", "@label")]
    return [title, h, path, err, inputs], (_six_dof_figures(src) if six_dof else [])


def _six_dof_figures(src: dict) -> list:
    """A 6-DOF plant's channels of the worst cases: depth, attitude, fins, propeller."""
    from bokeh.models import HoverTool
    from bokeh.plotting import figure

    panels = (  # (title, axis label, its sources: the first solid, the second dashed)
        ("depth z (down)", "z (m)", ("zs",)),
        ("roll phi (solid), pitch theta (dashed)", "angle (deg)", ("phis", "thetas")),
        ("rudder delta_r (solid), stern delta_s (dashed)", "fin (deg)", ("drs", "dss")),
        ("propeller speed n", "n (rpm)", ("ns",)),
    )
    figs = []
    for title, label, names in panels:
        f = figure(
            width=520,
            height=180,
            title=f"worst cases (6-DOF plants): {title}",
            x_axis_label="t (s)",
            y_axis_label=label,
            tools="pan,wheel_zoom,reset,hover,save",
        )
        for name, width, dash in zip(names, (2, 1), ("solid", "dashed"), strict=False):
            f.multi_line("xs", "ys", color="color", line_width=width, line_dash=dash, source=src[name])
        f.select_one(HoverTool).tooltips = [("", "@label")]
        figs.append(f)
    figs[0].y_range.flipped = True  # (z is down)
    return figs


def page(spec: Spec, meta: dict, data: dict) -> str:
    """The HTML page of :func:`gather`'s data, everything inlined."""
    _bokeh()
    from bokeh.embed import file_html
    from bokeh.layouts import column, row
    from bokeh.models import Div
    from bokeh.resources import INLINE
    from jinja2 import Template

    names, warnings = facts(spec, meta)
    sections = []
    for p in data["plots"]:
        title = f"{p['metric']} ({p['reduced']})" + (f", {p['where']}" if p["where"] else "")
        head = Div(
            text=f"<h2>{html.escape(title)}</h2><p>{_plot_note(p, data)}</p>",
            width=1100,
            name=f"head-{p['index']}",
        )
        figs = _main_figures(p, data, title)
        main = row(*figs) if len(figs) > 1 else figs[0]
        (title_div, hist, path, err, inputs), six = _detail(p, data)
        if p["kind"] == "heatmap" and len(figs) > 1:  # wide panels: the detail below them
            if six:  # (a 6-DOF plant's four more panels: a third column)
                detail = row(column(title_div, hist, path), column(err, inputs), column(*six))
            else:
                detail = row(column(title_div, hist), path, column(err, inputs))
            sections.append(column(head, main, detail))
        else:
            more = [column(*six)] if six else []
            sections.append(column(head, row(main, column(title_div, hist, path, err, inputs), *more)))
    root = column(*sections) if sections else Div(text="<p>the spec asks for no [[plot]]</p>")
    rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in names.items())
    warn = "".join(f"<li>{html.escape(w)}</li>" for w in warnings) or "<li>none</li>"
    per = data["per_cell"]
    cut = f" {data['cut']} cells' cases were left out (the page's cap)." if data["cut"] else ""
    n_t = len(data["t"])
    if data["source"] == "saved":
        how = f"saved by the sweep (its {SAVED})"
        kept = f", {n_t} instants each on this page (the sweep's step strided by {data['every']})"
    else:
        how = "re-simulated"
        kept = f", the sweep's step strided by {data['every']}"
    six = (
        " (a 6-DOF plant's depth, attitude, fins and propeller too)"
        if any("z" in tr for tr in data["trajectories"].values())
        else ""
    )
    header = f"""<h1>{html.escape(f"auvjax sweep: {spec.name}")}</h1>
<p>{html.escape(spec.description)}</p>
<table class="facts">{rows}</table>
<h3>Warnings the sweep printed</h3><ul class="warnings">{warn}</ul>
<p class="how">Hover a cell for its value, its case count and, for a median, quantile or success rate,
its {CI_LEVEL:.0%} interval (order statistics; exact for a rate; a maximum has none: it is the
largest sampled value). Grey cells hold no finite value. Click a cell or point: beside it appear
the distribution of the cell's cases and the paths, position errors and inputs{six} of its {per}
worst case(s) per controller/plant, {how} with the sweep's System, step ({spec.sim.steps[1]:g} s)
and dtype{kept}.{cut}</p>"""
    blob = json.dumps(
        {k: data[k] for k in ("cells", "trajectories", "t", "refs", "facets")},
        separators=(",", ":"),
        allow_nan=False,
    ).replace("</", "<\\/")
    template = Template(
        """{% extends base %}
{% block preamble %}<style>
body { font-family: system-ui, sans-serif; margin: 1.5em; }
table.facts { border-collapse: collapse; font-size: 0.9em; }
table.facts th { text-align: left; padding: 2px 10px 2px 0; vertical-align: top; }
table.facts td { padding: 2px 0; border-bottom: 1px solid #eee; }
ul.warnings li { color: #8a4b00; }
</style>
<script>{{ script }}</script>{% endblock %}
{% block contents %}{{ header }}{{ super() }}
<script type="application/json" id="auvjax-data">{{ blob }}</script>{% endblock %}"""
    )
    return file_html(
        root,
        INLINE,
        f"auvjax explore: {spec.name}",
        template=template,
        template_variables={"header": header, "blob": blob, "script": SCRIPT},
    )


def _plot_note(p: dict, data: dict) -> str:
    n = sum(m["n"] for m in p["marks"])
    by = (
        f"; one {'panel' if p['kind'] == 'heatmap' else 'line'} per {p['facet_name']}"
        if p["facet_name"]
        else ""
    )
    return html.escape(
        f"{n:,} cases{by}. "
        + (f"{p['interval']} shown on hover." if p["interval"] else f"No interval (a {p['reduced']}).")
    )


def write(
    out: str | Path,
    output: str | Path | None = None,
    per_cell: int = PER_CELL,
    spec: str | Path | None = None,
) -> tuple[Path, dict]:
    """Write the page of the sweep in ``out`` to ``output`` (default ``out/explore.html``).

    The worst cases' trajectories are those the sweep saved (:data:`SAVED`); without them (or
    with another run's) they are re-simulated, and ``data["why"]`` says why.

    Returns:
        the page's path and what :func:`gather` computed.
    """
    _bokeh()
    s, meta, results = load(out, spec)
    data = collect(out, s, meta, results, per_cell)
    target = Path(output) if output else Path(out) / "explore.html"
    target.write_text(page(s, meta, data))
    return target, data


def collect(out: str | Path, spec: Spec, meta: dict, results: Results, per_cell: int = PER_CELL) -> dict:
    """:func:`gather` with the sweep's saved trajectories when it has usable ones, else
    re-simulating; ``"why"``: None, or why none were usable (one clause)."""
    saved = read_saved(out, spec, meta)
    why = saved if isinstance(saved, str) else None
    data = gather(spec, meta, results, per_cell, saved=None if why else saved)
    data["why"] = why
    return data
