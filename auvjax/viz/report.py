"""One sweep's output as a single self-contained HTML page: figures, spec, metadata, worst cases.

Everything is inlined (figures as base64 PNG, no external files or scripts), so the page can be
mailed or archived on its own. A tiny inline script records on load how many figures decoded
(``data-figures-loaded`` on ``<body>``), which the tests read from a real headless browser.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import pandas as pd

from ..systems.schema import InvalidInput

WORST_COLUMNS = ("status", "tail_pos_err", "final_pos_err", "peak_F_u", "peak_F_r", "settling_time")


def _img(png: bytes, name: str, caption: str) -> str:
    data = base64.b64encode(png).decode()
    return (
        f'<figure><img alt="{html.escape(name)}" src="data:image/png;base64,{data}">'
        f"<figcaption>{html.escape(caption)}</figcaption></figure>"
    )


def _figure(out: Path, name: str, caption: str) -> str:
    png = out / name
    return _img(png.read_bytes(), name, caption) if png.exists() else ""


def _trajectory_figure(out: Path, worst: dict) -> str:
    """A worst case's path and position error, drawn from the time series the sweep saved."""
    import io

    from . import plots  # matplotlib: imported where figures are drawn

    csv = out / worst["csv"]
    if not csv.exists():
        return ""
    df = pd.read_csv(csv)
    fig, _ = plots.case_figure(df, worst["title"], worst.get("lyapunov_bound"))
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    caption = f"worst case #{worst['rank']}: case {worst['case']} ({worst['csv']})"
    html = _img(buf.getvalue(), worst["csv"], caption)
    _, six_dof, needs = plots.SIX_DOF_FIGURE
    if set(needs) <= set(df.columns):  # a 6-DOF plant's case: its depth, attitude and actuators too
        fig, _ = six_dof(df, title=f"{worst['title']}: depth, attitude and actuators")
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100)
        html += _img(buf.getvalue(), worst["csv"], f"{caption}: depth, attitude and actuators")
    return html


def _throughput(meta: dict) -> str:
    """This run's trajectory-steps per second, or why it has none (every chunk was resumed)."""
    rate = meta.get("traj_steps_per_s")
    if rate:
        return f"{rate / 1e6:.3g} M trajectory-steps/s"
    said = f"none: this run computed nothing ({meta.get('chunks_resumed')} chunks resumed)"
    table = meta.get("table_run")
    earlier = table.get("traj_steps_per_s") if isinstance(table, dict) else None
    return said + (
        f"; the run that computed its table: {earlier / 1e6:.3g} M trajectory-steps/s" if earlier else ""
    )


def _rate_note(meta: dict) -> str:
    """The overall success rate's interval, or why it has none (older metadata: nothing)."""
    ci = meta.get("success_rate_ci")
    if ci:
        return f" (95% exact interval [{ci[0]:.1%}, {ci[1]:.1%}])"
    return f" ({meta['success_rate_is']})" if meta.get("success_rate_is") else ""


def _table(df: pd.DataFrame) -> str:
    return df.to_html(index=False, float_format=lambda v: f"{v:.4g}", border=0, classes="data")


def build(out: str | Path) -> str:
    """The HTML page of the sweep written in ``out`` (by ``auvjax sweep``)."""
    out = Path(out)
    # the sweep's worst cases, ranked by the sweep (worst.parquet)
    meta_path, table_path = out / "metadata.json", out / "worst.parquet"
    if not meta_path.exists() or not table_path.exists():
        raise InvalidInput(
            f"{out} holds no finished sweep (metadata.json and worst.parquet); run auvjax sweep first"
        )
    try:
        meta = json.loads(meta_path.read_text())
        if not isinstance(meta, dict):
            raise ValueError("not a JSON object")
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InvalidInput(f"{meta_path} is not a sweep's metadata ({type(exc).__name__}: {exc})") from None
    try:
        results = pd.read_parquet(table_path)
    except Exception as exc:  # pyarrow raises several kinds for a damaged file
        why = str(exc).splitlines()[0] if str(exc) else ""
        raise InvalidInput(
            f"{table_path} is not a readable results table ({type(exc).__name__}: {why})"
        ) from None
    missing = {"case", "status", "tail_pos_err"} - set(results.columns)
    if missing:
        raise InvalidInput(
            f"{table_path} is not a sweep's results table: no column {', '.join(sorted(missing))}"
        )
    try:
        return _page(out, meta, results)
    except (KeyError, TypeError, ValueError) as exc:
        raise InvalidInput(
            f"{meta_path} lacks what a report needs, or holds it with the wrong type ({type(exc).__name__}: "
            f"{exc}); run the sweep into {out} again"
        ) from None


def _page(out: Path, meta: dict, results: pd.DataFrame) -> str:
    spec = (out / "spec.toml").read_text() if (out / "spec.toml").exists() else ""

    figures = [_figure(out, name, name) for name in meta.get("figures", [])]
    figures = [f for f in figures if f]
    paths = [_trajectory_figure(out, w) for w in meta.get("worst_trajectories", [])]
    paths = [f for f in paths if f]
    inputs = [c for c in meta.get("varying", []) if c in results]
    worst = results[["case", *inputs, *[c for c in WORST_COLUMNS if c in results]]]  # in the sweep's rank
    vehicle = meta.get("vehicle", {})
    facts = {
        "controllers": ", ".join(meta.get("controllers", [])),
        "plants": ", ".join(meta.get("plants", [])) or "fossen-3dof",
        "vehicle": ", ".join(
            f"{k}={v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in vehicle.items()
        ),
        "cases": f"{meta['n_cases']:,}",
        "status": ", ".join(f"{k}: {v:,}" for k, v in meta["status_counts"].items()),
        "success rate": f"{meta['success_rate']:.1%}" + _rate_note(meta),
        "dtype, steps, dt": f"{meta['dtype']}, {meta['n_steps']:,}, {meta['dt_used']:g} s",
        "wall time": f"{meta['wall_s']:.1f} s",
        "throughput": _throughput(meta),
        "devices": ", ".join(meta["devices"]),
        "versions": ", ".join(f"{k} {v}" for k, v in meta["versions"].items()),
    }
    guard = meta.get("accuracy_guard")
    guard_html = "<p>accuracy guard off</p>"
    if guard:
        columns = {"max abs change": guard["max_abs_change"], "max rel change": guard["max_rel_change"]}
        for key, name in (("precision", "float32's effect"), ("step", "the step's effect")):
            if guard.get(key):  # split only when the run and its reference disagree
                columns[f"{name} (abs)"] = guard[key]["max_abs_change"]
        g = pd.DataFrame(columns)
        verdict = (
            html.escape(guard["warning"]) if guard["warning"] else "no metric moved beyond the tolerance"
        )
        guard_html = (
            f"<p>{guard['samples']} cases re-run at dt/2 = {guard['dt_ref']:g} s in float64: {verdict}.</p>"
            + _table(g.reset_index(names="metric"))
        )
    rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in facts.items())
    title = html.escape(f"auvjax sweep: {meta['name']}")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; padding: 0 1em; }}
figure {{ display: inline-block; margin: 0.5em; }} img {{ max-width: 520px; }}
table.data, table.facts {{ border-collapse: collapse; font-size: 0.85em; }}
td, th {{ padding: 2px 8px; border-bottom: 1px solid #ddd; text-align: right; }}
table.facts th {{ text-align: left; }}
pre {{ background: #f6f6f6; padding: 1em; overflow-x: auto; }}
</style></head>
<body data-figures="{len(figures) + len(paths)}">
<h1>{title}</h1>
<p>{html.escape(meta.get("description", ""))}</p>
<table class="facts">{rows}</table>
<h2>Figures</h2>
{"".join(figures) or "<p>the spec asks for no figure</p>"}
<h2>Worst cases</h2>
<p>Cases that are not ok first, then by the largest tail position error (20 at most).</p>
{_table(worst)}
{"<h3>Their trajectories</h3>" + "".join(paths) if paths else ""}
<h2>Accuracy guard</h2>
{guard_html}
<h2>Spec as run</h2>
<pre>{html.escape(spec)}</pre>
<script>
window.addEventListener("load", function () {{
  var ok = Array.prototype.filter.call(document.images, function (i) {{
    return i.complete && i.naturalWidth > 0;
  }});
  document.body.setAttribute("data-figures-loaded", String(ok.length));
}});
</script>
</body></html>
"""


def write(out: str | Path, path: str | Path | None = None) -> Path:
    """Write the page to ``path`` (default ``out/report.html``) and return the path."""
    target = Path(path) if path else Path(out) / "report.html"
    target.write_text(build(out))
    return target
