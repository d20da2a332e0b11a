"""auvjax explore: one self-contained interactive page per sweep, clicked in a real headless
Chromium driven over the DevTools protocol on a pipe (no driver, nothing downloaded)."""

import base64
import dataclasses
import json
import os
import re
import select
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import pandas as pd
import pytest
from conftest import require, require_module

SPEC = """
name = "exp"
description = "explore test"
[sim]
t_final = 6.0
dt = 0.02
tail = 2.0
[grid]
controller = { values = ["yang-li-2016", "ilos"] }
V_C = { values = [0.0, 0.5] }
beta_C = { values = [0.0, 1.5, 3.0] }
[random]
samples = 4
seed = 1
x0 = { uniform = [-3.0, 3.0] }
[[plot]]
kind = "heatmap"
x = "V_C"
y = "beta_C"
metric = "tail_pos_err"
reduce = "median"
[[plot]]
kind = "line"
x = "V_C"
metric = "peak_F_u"
reduce = "max"
"""

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
PER_CELL = 2
BOKEH = require_module("bokeh", "pip install 'auvjax[explore]'")


def auvjax(*args):
    return subprocess.run(
        [sys.executable, "-m", "auvjax", *map(str, args)], capture_output=True, text=True, timeout=300
    )


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    require(BOKEH, "the Python package 'bokeh'", "pip install 'auvjax[explore]'")
    d = tmp_path_factory.mktemp("exp")
    (d / "spec.toml").write_text(SPEC)
    res = auvjax("sweep", d / "spec.toml", "--out", d / "out", "--no-progress")
    assert res.returncode == 0, res.stderr
    res = auvjax("explore", d / "out", "--per-cell", PER_CELL)
    assert res.returncode == 0 and "re-simulating" not in res.stderr, res.stderr
    assert re.fullmatch(
        r"wrote .*explore\.html \([\d.]+ MB\): 2 plots, \d+ worst cases saved .*\n", res.stdout
    )
    return d / "out"


def data_of(page: str) -> dict:
    blob = re.search(r'<script type="application/json" id="auvjax-data">(.*?)</script>', page, re.S)
    return json.loads(blob.group(1))


def test_the_page_carries_names_warnings_and_each_cells_worst_cases(sweep):
    page = (sweep / "explore.html").read_text()
    for text in ("yang-li-2016, ilos", "fossen-3dof", "circle", "explore test", "stability", "horizon"):
        assert text in page, text
    assert "<script src=" not in page and "<link" not in page  # BokehJS inlined
    data = data_of(page)
    table = pd.read_parquet(sweep / "results.parquet")
    # heatmap cells: (V_C, beta_C), the two controllers each; worst = largest tail_pos_err
    assert len([k for k in data["cells"] if k.startswith("0|")]) == 6
    cell = data["cells"]["0|0.5|1.5"]
    for f in cell["facets"]:
        rows = table[(table.V_C == 0.5) & (table.beta_C == 1.5) & (table.controller == f["label"])]
        expected = rows.sort_values("tail_pos_err", ascending=False)["case"].tolist()[:PER_CELL]
        assert f["worst"] == expected and f["n"] == 4 and sum(f["counts"]) == 4
        for c in f["worst"]:
            tr = data["trajectories"][str(c)]
            ref = data["refs"][tr["ref"]]
            assert len(data["t"]) == len(tr["x"]) == len(ref["x"]) > 100 and data["t"][-1] == pytest.approx(
                6.0
            )
            # the saved trajectory is the sweep's case: its final position error as the table has it
            final = np.hypot(tr["x"][-1] - ref["x"][-1], tr["y"][-1] - ref["y"][-1])
            assert final == pytest.approx(rows.set_index("case").loc[c, "final_pos_err"], rel=1e-2, abs=1e-3)
    assert set(data["facets"]) == {"yang-li-2016", "ilos"}
    every = {str(c) for cell in data["cells"].values() for f in cell["facets"] for c in f["worst"]}
    assert set(data["trajectories"]) == every and len(every) >= 2 * 6 * PER_CELL


def test_refusals_are_one_line(sweep, tmp_path):
    res = [auvjax("explore", tmp_path), auvjax("explore", sweep, "--per-cell", "0")]
    for r in res:
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "holds no finished sweep" in res[0].stderr and "--per-cell must be >= 1" in res[1].stderr


def test_without_bokeh_one_line_names_the_extra(sweep, monkeypatch, capsys):
    from auvjax import cli

    monkeypatch.setitem(sys.modules, "bokeh", None)  # an import of it fails
    monkeypatch.setattr(cli, "_compile_cache", lambda: None)
    assert cli.main(["explore", str(sweep)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "auvjax: error: the explorer needs Bokeh, an optional extra: pip install 'auvjax[explore]'"


def test_the_sweep_saves_each_cells_worst_cases_by_each_plots_metric(sweep):
    """Three per cell and controller (the default), by the heatmap's tail_pos_err and by the
    line's peak_F_u, each the case's own trajectory, recorded in the metadata."""
    from auvjax.studies import explore

    record = json.loads((sweep / "metadata.json").read_text())["cell_trajectories"]
    assert record["file"] == "trajectories.parquet" and record["per_cell"] == 3 and record["cells"] == 16
    saved = pd.read_parquet(sweep / "trajectories.parquet")
    table = pd.read_parquet(sweep / "results.parquet")
    expected = set()
    for by, metric in (
        (["V_C", "beta_C", "controller"], "tail_pos_err"),
        (["V_C", "controller"], "peak_F_u"),
    ):
        for _, rows in table.groupby(by):
            expected |= set(rows.sort_values([metric, "case"], ascending=[False, True])["case"][:3])
    assert set(saved["case"]) == expected and record["cases"] == len(expected) < len(table)
    assert (saved.groupby("case").size() == record["samples"]).all() and record["samples"] == 301
    assert {"x", "y", "x_d", "y_d", "F_u", "F_r"} <= set(saved.columns) and "z" not in saved
    last = saved.groupby("case").tail(1).set_index("case")
    final = np.hypot(last["x"] - last["x_d"], last["y"] - last["y_d"])
    np.testing.assert_allclose(
        final, table.set_index("case").loc[final.index, "final_pos_err"], rtol=1e-3, atol=1e-4
    )
    # the same as re-simulating the case alone (another batch: float32 rounding apart)
    spec, meta, _ = explore.load(sweep)
    cases = sorted(expected)[:2]
    t, again = explore._resimulated(spec, cases, 1)
    for c in cases:
        mine = saved[saved["case"] == c]
        np.testing.assert_allclose(mine["t"], t)
        for name in ("x", "y", "F_u"):
            np.testing.assert_allclose(mine[name], again[c][name], rtol=1e-4, atol=1e-3, err_msg=name)


def test_without_saved_trajectories_explore_re_simulates_and_says_so_in_one_line(sweep, tmp_path):
    from auvjax.studies import explore

    old = tmp_path / "old"
    shutil.copytree(sweep, old)
    (old / "trajectories.parquet").unlink()
    res = auvjax("explore", old, "--per-cell", 1)
    assert res.returncode == 0, res.stderr
    note = res.stderr.strip()
    assert "\n" not in note and note.startswith("auvjax: note: re-simulating the worst cases: ")
    assert "trajectories.parquet is missing" in note and " worst cases re-simulated (1 per cell" in res.stdout
    data = data_of((old / "explore.html").read_text())
    worst = [f["worst"] for cell in data["cells"].values() for f in cell["facets"]]
    assert all(len(w) == 1 for w in worst) and {str(w[0]) for w in worst} == set(data["trajectories"])
    spec, meta, _ = explore.load(sweep)  # another run's file, or other plots': not used either
    assert "another run's" in explore.read_saved(sweep, spec, {**meta, "spec_key": "0" * 16})
    other = dataclasses.replace(spec, plots=spec.plots[:1])
    assert "other [[plot]]s" in explore.read_saved(sweep, other, meta)


def test_a_failure_saving_them_keeps_the_results_and_warns_in_one_line(sweep, tmp_path, monkeypatch, capsys):
    from auvjax.studies import explore
    from auvjax.studies import sweep as sweep_mod
    from auvjax.studies.folder import SweepFolder
    from auvjax.systems.schema import InvalidInput

    d = tmp_path / "d"
    shutil.copytree(sweep, d)
    spec, meta, results = explore.load(d)
    plan = sweep_mod.Plan(spec, None, None, None, True, SweepFolder(d))
    written = sweep_mod.Metadata(**meta)

    def fail(*args, **kwargs):
        raise RuntimeError("out of memory\nsecond line")

    monkeypatch.setattr(explore, "_simulate", fail)
    assert sweep_mod.save_cells(plan, written, 3) is written
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not saved (RuntimeError: out of memory); the sweep's results are" in err
    assert not (d / "trajectories.parquet").exists()  # (the earlier one: stale, deleted)
    assert json.loads((d / "metadata.json").read_text()) == meta and explore.load(d)[2].n_rows == 48

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(explore, "_simulate", interrupt)
    with pytest.raises(KeyboardInterrupt):
        sweep_mod.save_cells(plan, written, 3)
    assert json.loads((d / "metadata.json").read_text()) == meta and not list(d.glob(".trajectories*"))
    # a kept table keeps its file; per_cell = 0 saves none (and deletes an earlier one)
    monkeypatch.undo()
    shutil.copy(sweep / "trajectories.parquet", d)
    kept = explore.save(spec, results, d, 3, keep=True)
    assert kept["kept"] and kept["seconds"] == 0.0 and kept["cases"] == meta["cell_trajectories"]["cases"]
    assert explore.save(spec, results, d, 0) is None and not (d / "trajectories.parquet").exists()
    with pytest.raises(InvalidInput, match="per_cell must be >= 0"):
        sweep_mod.SweepSettings(per_cell=-1).validate(spec)


def test_past_the_pages_instants_every_cell_shows_one_case_at_fewer_instants(sweep, monkeypatch):
    from auvjax.studies import explore

    spec, meta, results = explore.load(sweep)
    saved = explore.read_saved(sweep, spec, meta)
    monkeypatch.setattr(explore, "PAGE_INSTANTS", 16 * 60)  # 16 groups (8 cells x 2 controllers)
    data = explore.gather(spec, meta, results, per_cell=3, saved=saved)
    worst = [f["worst"] for cell in data["cells"].values() for f in cell["facets"]]
    assert data["per_cell"] == 1 and data["cut"] == 0 and len(worst) == 16 and all(len(w) == 1 for w in worst)
    n = len(data["trajectories"])
    assert len(data["t"]) == 16 * 60 // n < 301 and data["t"][0] == 0 and data["t"][-1] == pytest.approx(6.0)
    assert all(len(tr["x"]) == len(data["t"]) for tr in data["trajectories"].values())
    monkeypatch.setattr(explore, "PAGE_INSTANTS", 8 * explore.MIN_SAMPLES)  # 8 trajectories at the fewest
    data = explore.gather(spec, meta, results, per_cell=3, saved=saved)
    shown = [f for cell in data["cells"].values() for f in cell["facets"] if f["worst"]]
    assert len(data["trajectories"]) <= 8 and data["cut"] == 16 - len(shown) > 0
    assert len(data["t"]) == explore.MIN_SAMPLES


def six_dof(sweep):
    """The sweep's page data with a 6-DOF plant's channels added to its saved trajectories (each
    channel k + 1 in its saved unit: z in m, angles in rad, n in rpm)."""
    from auvjax.studies import explore

    spec, meta, results = explore.load(sweep)
    saved = explore.read_saved(sweep, spec, meta)
    extra = {name: np.full_like(saved.channels["x"], k + 1.0) for k, (name, *_) in enumerate(explore.EXTRAS)}
    saved = dataclasses.replace(saved, channels={**saved.channels, **extra})
    return spec, meta, explore.gather(spec, meta, results, per_cell=1, saved=saved)


def test_a_six_dof_plants_depth_attitude_fins_and_propeller_are_drawn(sweep):
    from auvjax.studies import explore

    spec, meta, data = six_dof(sweep)
    tr = next(iter(data["trajectories"].values()))
    assert tr["z"][0] == 1.0 and tr["n"][0] == 6.0
    # in degrees on the page, 3 significant digits
    assert tr["phi"][0] == pytest.approx(2 * 180 / np.pi, rel=5e-3)
    assert tr["ds"][0] == pytest.approx(5 * 180 / np.pi, rel=5e-3)
    cell = data["cells"][explore._first_cell(data["plots"][0])]
    _, lines, shown = explore._detail_columns(cell, data)
    assert all(len(lines[n]["ys"]) == len(shown) == 2 for n in explore.SIX_DOF)
    page = explore.page(spec, meta, data)
    for title in (
        "depth z (down)",
        "roll phi",
        "rudder delta_r",
        "propeller speed n",
        "depth, attitude, fins",
    ):
        assert title in page, title


class Chromium:
    """A headless Chromium on the DevTools protocol over a pipe (``--remote-debugging-pipe``:
    commands on its fd 3, answers on its fd 4, each JSON ended by a NUL)."""

    def __init__(self, exe: str, width: int = 1400, height: int = 1800):
        to_chrome, self._w = os.pipe()
        self._r, from_chrome = os.pipe()

        self.profile = tempfile.mkdtemp()
        # the pipes onto its fd 3 and 4 by the shell that execs it: no preexec_fn, so no Python
        # fork in this (JAX-threaded) process, whose at-fork hook warns (an error under pytest)
        shell = f'exec "$0" "$@" 3<&{to_chrome} 4>&{from_chrome}'
        self.proc = subprocess.Popen(
            [
                "bash",  # (dash's redirections take fds 0-9 only)
                "-c",
                shell,
                exe,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--remote-debugging-pipe",
                f"--user-data-dir={self.profile}",
                "about:blank",
            ],
            pass_fds=(to_chrome, from_chrome),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(to_chrome)
        os.close(from_chrome)
        self.buf, self.n, self.events = b"", 0, []
        target = self.call("Target.createTarget", url="about:blank")["targetId"]
        self.session = self.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for domain in ("Page", "Runtime", "Network", "Log"):
            self.call(f"{domain}.enable", on_page=True)
        self.call(
            "Emulation.setDeviceMetricsOverride",
            on_page=True,
            width=width,
            height=height,
            deviceScaleFactor=1,
            mobile=False,
        )

    def _read(self, timeout: float) -> dict:
        while b"\0" not in self.buf:
            if not select.select([self._r], [], [], timeout)[0]:
                raise TimeoutError("Chromium did not answer")
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise EOFError("Chromium closed its pipe")
            self.buf += chunk
        message, self.buf = self.buf.split(b"\0", 1)
        return json.loads(message)

    def call(self, method: str, on_page: bool = False, timeout: float = 60, **params):
        self.n += 1
        message = {"id": self.n, "method": method, "params": params}
        if on_page:
            message["sessionId"] = self.session
        os.write(self._w, json.dumps(message).encode() + b"\0")
        while True:
            m = self._read(timeout)
            if m.get("id") == self.n:
                assert "error" not in m, f"{method}: {m['error']}"
                return m.get("result", {})
            self.events.append(m)

    def settle(self, seconds: float = 0.5) -> list[dict]:
        """The events so far, after ``seconds`` more."""
        end = time.time() + seconds
        try:
            while time.time() < end:
                self.events.append(self._read(max(0.05, end - time.time())))
        except TimeoutError:
            pass
        return self.events

    def open(self, url: str) -> None:
        self.call("Page.navigate", on_page=True, url=url)
        end = time.time() + 60
        while not any(e.get("method") == "Page.loadEventFired" for e in self.events):
            self.events.append(self._read(max(0.1, end - time.time())))

    def js(self, expression: str):
        r = self.call("Runtime.evaluate", on_page=True, expression=expression, returnByValue=True)
        assert "exceptionDetails" not in r, r["exceptionDetails"]
        return r["result"].get("value")

    def click(self, x: float, y: float) -> None:
        for kind in ("mouseMoved", "mousePressed", "mouseReleased"):
            self.call(
                "Input.dispatchMouseEvent", on_page=True, type=kind, x=x, y=y, button="left", clickCount=1
            )

    def screenshot(self, path) -> None:
        shot = self.call("Page.captureScreenshot", on_page=True, format="png", captureBeyondViewport=True)
        path.write_bytes(base64.b64decode(shot["data"]))

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout=10)
        except (TimeoutError, EOFError, OSError):
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        os.close(self._w)
        os.close(self._r)
        shutil.rmtree(self.profile, ignore_errors=True)


#: Where in the viewport a heatmap's cell is: the plot's view, its scales, its element's box.
WHERE = """(function (name, x, y) {
  function find(v) {
    if (v.model && v.model.name === name) return v;
    for (var k of (v.child_views ? [...v.child_views] : [])) { var f = find(k); if (f) return f; }
    return null;
  }
  var view = null;
  for (var r of Object.values(Bokeh.index)) { view = find(r); if (view) break; }
  view.el.scrollIntoView();
  var box = view.el.getBoundingClientRect();
  var at = function (range, v) { return range.synthetic ? range.synthetic(v) : Number(v); };
  return [box.left + view.frame.x_scale.compute(at(view.frame.x_range, x)),
          box.top + view.frame.y_scale.compute(at(view.frame.y_range, y))];
})"""


def test_a_click_shows_that_cells_worst_trajectories_and_a_second_replaces_them(sweep, tmp_path):
    require(CHROMIUM, "a Chromium browser", "`make browser` installs Debian's chromium when root")
    page = sweep / "explore.html"
    data = data_of(page.read_text())
    browser = Chromium(CHROMIUM)
    try:
        browser.open(page.as_uri())
        browser.settle(1.0)
        shown = []
        for x, y in (("0.5", "3"), ("0", "1.5")):
            key = f"0|{x}|{y}"
            expected = [c for f in data["cells"][key]["facets"] for c in f["worst"]]
            browser.click(*browser.js(f"{WHERE}('heatmap-0-0', {json.dumps(x)}, {json.dumps(y)})"))
            browser.settle(0.5)
            assert browser.js("document.body.getAttribute('data-shown')") == key
            assert browser.js("document.body.getAttribute('data-cases')") == ",".join(map(str, expected))
            lines = browser.js("Bokeh.documents[0].get_model_by_name('paths-0').data.xs.length")
            assert lines == len(expected) == 2 * PER_CELL  # both controllers overlaid
            shown.append(expected)
            browser.screenshot(tmp_path / f"click_{len(shown)}.png")
        assert set(shown[0]).isdisjoint(shown[1])  # the second cell's cases replaced the first's
        events = list(browser.settle(0.2))
        # a 6-DOF plant's page: a click fills its depth, attitude, fins and propeller panels too
        from auvjax.studies import explore

        spec, meta, six = six_dof(sweep)
        (tmp_path / "six.html").write_text(explore.page(spec, meta, six))
        browser.events.clear()
        browser.open((tmp_path / "six.html").as_uri())
        browser.settle(1.0)
        browser.click(*browser.js(f"{WHERE}('heatmap-0-0', '0.5', '3')"))
        browser.settle(0.5)
        assert browser.js("document.body.getAttribute('data-shown')") == "0|0.5|3"
        for name in explore.SIX_DOF:
            n = browser.js(f"Bokeh.documents[0].get_model_by_name('{name}-0').data.xs.length")
            assert n == 2, name  # one per controller
        browser.screenshot(tmp_path / "six.png")
        events += browser.settle(0.2)
    finally:
        browser.close()
    errors = [
        e["params"]
        for e in events
        if e.get("method") == "Runtime.exceptionThrown"
        or (e.get("method") == "Runtime.consoleAPICalled" and e["params"]["type"] in ("error", "warning"))
        or (e.get("method") == "Log.entryAdded" and e["params"]["entry"]["level"] == "error")
    ]
    assert not errors, errors
    urls = [e["params"]["request"]["url"] for e in events if e.get("method") == "Network.requestWillBeSent"]
    assert urls and all(u.startswith(("file:", "data:")) for u in urls), [u[:80] for u in urls]
    png = (tmp_path / "click_2.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 50_000
    if os.environ.get("AUVJAX_SCREENSHOTS"):  # to look at them
        shutil.copy(tmp_path / "click_2.png", os.environ["AUVJAX_SCREENSHOTS"])
        shutil.copy(tmp_path / "six.png", os.environ["AUVJAX_SCREENSHOTS"] + ".six.png")


def test_over_the_cap_fewer_per_cell_then_the_plots_take_turns(sweep):
    from auvjax.studies import explore

    spec, meta, results = explore.load(sweep)
    # 16 groups (6 heatmap cells and 2 line points, 2 controllers each): 3 each is 48 > 20
    data = explore.gather(spec, meta, results, per_cell=3, max_trajectories=20)
    assert data["per_cell"] == 1 and data["cut"] == 0 and len(data["trajectories"]) <= 20
    data = explore.gather(spec, meta, results, per_cell=3, max_trajectories=4)
    kept = {
        (k, f["label"]): f["worst"] for k, cell in data["cells"].items() for f in cell["facets"] if f["worst"]
    }
    assert len(data["trajectories"]) <= 4 and data["cut"] == 16 - len(kept) and len(kept) >= 2
    assert {k.split("|")[0] for k, _ in kept} == {"0", "1"}  # both plots, not the one in newtons
    heatmap = [(k, f) for k, f in kept if k.startswith("0|")]
    table = pd.read_parquet(sweep / "results.parquet").set_index("case")
    worst_kept = min(table.loc[kept[g][0], "tail_pos_err"] for g in heatmap)
    for k, cell in data["cells"].items():  # a heatmap group left out is less bad than those kept
        for f in cell["facets"]:
            if k.startswith("0|") and not f["worst"]:
                cases = [c for c, r in table.iterrows() if f"0|{r.V_C:g}|{r.beta_C:g}" == k]
                mine = table.loc[cases]
                assert mine[mine.controller == f["label"]]["tail_pos_err"].max() <= worst_kept


def test_the_warnings_a_sweep_printed_before_its_first_chunk_are_on_its_page():
    """A turn REMUS 100 cannot fly is warned of when the sweep starts (spec.check_systems); the
    page carries it too, whatever printed it."""
    import tomllib
    import warnings

    from auvjax.studies import explore
    from auvjax.studies import spec as spec_mod

    text = (
        'name = "w"\n[system]\ncontroller = "ilos"\nplant = "remus100"\n[sim]\nt_final = 2.0\n'
        "[base]\nu_d = 1.5\nr_d = 0.3\n[grid]\nV_C = { values = [0.0, 0.2] }\n"
    )
    spec = spec_mod.parse(tomllib.loads(text))
    with warnings.catch_warnings(record=True) as printed:
        warnings.simplefilter("always")
        spec_mod.check_systems(spec)
    said = [str(w.message) for w in printed if issubclass(w.category, RuntimeWarning)]
    assert said and "turn" in said[0]  # (what the sweep printed)
    assert explore.checked_warnings(spec) == list(dict.fromkeys(said))
    _, on_page = explore.facts(spec, {})
    assert said[0] in on_page
