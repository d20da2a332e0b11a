"""One sweep as a self-contained interactive page: each ``[[plot]]`` of its spec as a heatmap or
line chart; a click on a cell (or a point) shows, beside it, that cell's metric distribution and
the paths, position errors and inputs (and a 6-DOF plant's depth) of its worst cases, the
compared controllers and plants overlaid.

The page is written with Bokeh's standalone ``file_html`` and its INLINE resources: BokehJS and
every number are inside the file, which opens from disk with no server and makes no request.
The sweep does not save trajectories per cell, so the worst cases of every cell are re-simulated
here, with the sweep's own Systems, step and dtype (:func:`auvjax.studies.trajectory.run_cases`),
``per_cell`` per cell and controller/plant, :data:`MAX_TRAJECTORIES` in all, each saved at about
:data:`SAMPLES` instants. Bokeh is the optional extra ``auvjax[explore]``.

:func:`gather` computes what the page shows (plain dicts and lists); :func:`page` draws it.
"""

from __future__ import annotations

import html
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from ..sim.store import Results
from ..systems.schema import InvalidInput
from .figures import has_interval, plot_values, plotted_rows
from .spec import Spec, SpecCases
from .table import CI_LEVEL

#: How to get what this module needs.
EXTRA = "pip install 'auvjax[explore]'"
#: Worst cases per cell and per controller/plant, by default.
PER_CELL = 3
#: At most this many trajectories are re-simulated for one page (per cell fewer, when needed).
MAX_TRAJECTORIES = 400
#: About this many saved instants per trajectory (the sweep's step, strided).
SAMPLES = 250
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
    from .sweep import load_spec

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
        s = load_spec(path)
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


def _worst_order(values: np.ndarray, ok: np.ndarray, metric: str) -> np.ndarray:
    """Row order, worst first: cases that are not ok, then the plotted metric's worst (NaN last)."""
    v = np.where(np.isnan(values), -np.inf, values if metric not in HIGHER_IS_BETTER else -values)
    return np.lexsort((-v, ok))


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
    max_trajectories: int = MAX_TRAJECTORIES,
) -> dict:
    """What the page shows: per ``[[plot]]`` its cells (value, interval, case count, per
    controller/plant the histogram and worst cases), and the worst cases' trajectories, re-run.

    Returns:
        ``{"plots": [...], "cells": {key: ...}, "trajectories": {case: ...}, "per_cell": n,
        "cut": number of cells left without trajectories, "every": stride, "facets": {label: colour}}``.
    """
    if per_cell < 1:
        raise InvalidInput(f"{{per_cell}} must be >= 1, got {per_cell}", "per_cell")
    source = SpecCases(spec)
    metrics = sorted({p.metric for p in spec.plots})
    table = results.read(["case", "status", *metrics])
    grid = pd.DataFrame(source.grid_columns(table["case"].to_numpy()))
    plots, cells, wanted = [], {}, []
    facet_labels: list[str] = []
    for i, plot in enumerate(spec.plots):
        by = [plot.x, plot.y] if plot.kind == "heatmap" else [plot.x]
        facets = [c for c in spec.choices if c not in by and c not in dict(plot.where)]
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
                order = _worst_order(v, (sub["status"] == "ok").to_numpy(), plot.metric)
                counts = np.histogram(v[np.isfinite(v)], bins=edges)[0].tolist() if edges else []
                worst = sub["case"].to_numpy()[order].tolist()
                entry["facets"].append({"label": facet, "n": len(sub), "counts": counts, "worst": worst})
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
    # the worst cases to re-run: per_cell of each cell and facet, fewer when over the cap
    n_groups = len(wanted)
    per = per_cell
    while per > 1 and per * n_groups > max_trajectories:
        per -= 1
    budget, cut, chosen = max_trajectories, 0, set()
    for key, facet in _ranked(wanted):
        f = next(f for f in cells[key]["facets"] if f["label"] == facet)
        mine = [c for c in f["worst"][:per]]
        new = [c for c in mine if c not in chosen]
        if len(new) > budget:
            f["worst"] = []
            cut += 1
            continue
        f["worst"] = mine
        chosen.update(new)
        budget -= len(new)
    for key in cells:  # the others (beyond per) are not kept
        for f in cells[key]["facets"]:
            f["worst"] = f["worst"][:per]
    every = _stride(spec.sim.steps[0])
    trajectories = _trajectories(spec, sorted(chosen), every, table, metrics)
    labels = list(dict.fromkeys(facet_labels))
    return {
        "plots": plots,
        "cells": cells,
        "trajectories": trajectories,
        "per_cell": per,
        "cut": cut,
        "every": every,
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


def _trajectories(spec: Spec, cases: list[int], every: int, table: pd.DataFrame, metrics: list[str]) -> dict:
    """``{case: {t, x, y, xd, yd, e, label}}``: each case re-run (the sweep's System, step, dtype)."""
    if not cases:
        return {}
    from .trajectory import run_cases

    series = run_cases(spec, cases, every)
    rows = table.set_index("case")
    source = SpecCases(spec)
    grid = pd.DataFrame(source.grid_columns(np.asarray(cases, np.int64)), index=cases)
    out = {}
    for c, df in series.items():
        err = np.hypot(df["x"] - df["x_d"], df["y"] - df["y_d"])
        names = [_text(grid.loc[c, k]) for k in spec.choices if k in grid]
        said = ", ".join(f"{m} {_text(_num(rows.loc[c, m]))}" for m in metrics)
        out[str(c)] = {
            "t": [_num(v) for v in df["t"]],
            "x": [_num(v, 5) for v in df["x"]],
            "y": [_num(v, 5) for v in df["y"]],
            "xd": [_num(v, 5) for v in df["x_d"]],
            "yd": [_num(v, 5) for v in df["y_d"]],
            "e": [_num(v) for v in err],
            "fu": [_num(v, 3) for v in df["F_u"]],
            "fr": [_num(v, 3) for v in df["F_r"]],
            **({"z": [_num(v) for v in df["z"]]} if "z" in df else {}),
            "label": f"case {c}"
            + (f" ({', '.join(names)})" if names else "")
            + f": {rows.loc[c, 'status']}, {said}",
        }
    return out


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
            warnings.append(f"{what.replace('_', ' ')}: {found['warning']}")
    bad = {k: v for k, v in (meta.get("status_counts") or {}).items() if k != "ok" and v}
    if bad:
        warnings.append("cases not ok: " + ", ".join(f"{k} {v:,}" for k, v in bad.items()))
    return names, warnings


#: The detail panel's line sources: (name, x of a trajectory, y of it, what its label says first).
LINES = (
    ("paths", "x", "y", ""),
    ("refs", "xd", "yd", "reference of "),
    ("errs", "t", "e", ""),
    ("fus", "t", "fu", "F_u of "),
    ("frs", "t", "fr", "F_r of "),
    ("zs", "t", "z", "depth of "),
)

#: The page's script: a click fills that plot's detail panel from the page's data.
SCRIPT = r"""
var LINES = %s;
window.auvjaxData = null;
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
        if (tr[l[2]] === undefined) { return; }
        var target = lines[l[0]];
        target.xs.push(tr[l[1]]); target.ys.push(tr[l[2]]); target.color.push(color);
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
    (shown.length ? shown.join(", ") : "none re-run (over the page's cap)");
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
                if y not in tr:
                    continue
                lines[target]["xs"].append([value(v) for v in tr[x]])
                lines[target]["ys"].append([value(v) for v in tr[y]])
                lines[target]["color"].append(color)
                lines[target]["label"].append(said + tr["label"])
    return hist, lines, shown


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
    cases = ", ".join(map(str, shown)) or "none re-run (over the page's cap)"
    return f"<b>{html.escape(cell['title'])}</b>{note}<br>{key}<br>worst cases shown: {cases}"


def _detail(p: dict, data: dict) -> list:
    """A plot's detail panel: the clicked cell's histogram, worst paths and position errors (the
    plot's worst cell before any click)."""
    from bokeh.models import ColumnDataSource, Div, HoverTool
    from bokeh.plotting import figure

    i = p["index"]
    first = _first_cell(p)
    cell = data["cells"].get(first) if first else None
    h0, lines, shown = _detail_columns(cell, data)
    title = Div(text=_title_text(cell, shown, data["facets"]), width=520, name=f"title-{i}")
    hist = ColumnDataSource(h0, name=f"hist-{i}")
    six_dof = any("z" in tr for tr in data["trajectories"].values())
    src = {n: ColumnDataSource(lines[n], name=f"{n}-{i}") for n, *_ in LINES if n != "zs" or six_dof}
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
    time_plots = [err, inputs]
    if six_dof:
        depth = figure(
            width=520,
            height=200,
            title="worst cases: depth z (6-DOF plants)",
            x_axis_label="t (s)",
            y_axis_label="z (m)",
            tools="pan,wheel_zoom,reset,hover,save",
        )
        depth.multi_line("xs", "ys", color="color", line_width=2, source=src["zs"])
        depth.select_one(HoverTool).tooltips = [("", "@label")]
        time_plots.append(depth)
    return [title, h, path, *time_plots]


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
        if p["kind"] == "heatmap" and len(figs) > 1:  # wide panels: the detail below them
            title_div, hist, path, *time_plots = _detail(p, data)
            sections.append(column(head, main, row(column(title_div, hist), path, column(*time_plots))))
        else:
            sections.append(column(head, row(main, column(*_detail(p, data)))))
    root = column(*sections) if sections else Div(text="<p>the spec asks for no [[plot]]</p>")
    rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in names.items())
    warn = "".join(f"<li>{html.escape(w)}</li>" for w in warnings) or "<li>none</li>"
    per = data["per_cell"]
    cut = f" {data['cut']} cells' cases were left out (the page's cap)." if data["cut"] else ""
    header = f"""<h1>{html.escape(f"auvjax sweep: {spec.name}")}</h1>
<p>{html.escape(spec.description)}</p>
<table class="facts">{rows}</table>
<h3>Warnings the sweep printed</h3><ul class="warnings">{warn}</ul>
<p class="how">Hover a cell for its value, its case count and, for a median, quantile or success rate,
its {CI_LEVEL:.0%} interval (order statistics; exact for a rate; a maximum has none: it is the
largest sampled value). Grey cells hold no finite value. Click a cell or point: beside it appear
the distribution of the cell's cases and the paths and position errors of its {per} worst case(s)
per controller/plant, re-simulated with the sweep's System, step ({spec.sim.steps[1]:g} s) and
dtype, saved every {data["every"]} steps.{cut}</p>"""
    blob = json.dumps(
        {"cells": data["cells"], "trajectories": data["trajectories"], "facets": data["facets"]},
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

    Returns:
        the page's path and what :func:`gather` computed.
    """
    _bokeh()
    s, meta, results = load(out, spec)
    data = gather(s, meta, results, per_cell)
    target = Path(output) if output else Path(out) / "explore.html"
    target.write_text(page(s, meta, data))
    return target, data
