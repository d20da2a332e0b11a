"""auvjax report: one self-contained HTML page, checked in a real headless browser."""

import os
import shutil
import subprocess
import sys
import tempfile

import pytest
from conftest import require

SPEC = """
name = "rep"
description = "report test"
[sim]
t_final = 6.0
dt = 0.02
tail = 2.0
[base]
F_u_max = 300.0
[grid]
V_C = { values = [0.0, 0.5] }
k1 = { values = [0.5, 1.5] }
[random]
samples = 3
seed = 1
x0 = { uniform = [-3.0, 3.0] }
[[plot]]
kind = "heatmap"
x = "V_C"
y = "k1"
metric = "tail_pos_err"
reduce = "max"
bound_contour = true
[[plot]]
kind = "line"
x = "V_C"
metric = "peak_F_u"
"""

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def auvjax(*args):
    return subprocess.run(
        [sys.executable, "-m", "auvjax", *args], capture_output=True, text=True, timeout=300
    )


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    d = tmp_path_factory.mktemp("rep")
    (d / "spec.toml").write_text(SPEC)
    assert auvjax("sweep", str(d / "spec.toml"), "--out", str(d / "out"), "--no-progress").returncode == 0
    res = auvjax("report", str(d / "out"))
    assert res.returncode == 0, res.stderr
    return d / "out" / "report.html"


def test_the_page_is_self_contained(report):
    page = report.read_text()
    # the spec's 2 figures and the trajectories of the 3 worst cases
    assert page.count("data:image/png;base64,") == 2 + 3
    assert "Their trajectories" in page and "worst case #1" in page
    assert 'src="http' not in page and 'href="http' not in page and "<link" not in page
    for text in (
        "Worst cases",
        "Accuracy guard",
        "Spec as run",
        "F_u_max = 300.0",
        "report test",
        "tail_pos_err",
    ):
        assert text in page, text


def test_a_real_browser_renders_every_figure(report, tmp_path):
    require(CHROMIUM, "a Chromium browser", "`make browser` installs Debian's chromium when root")
    profile = tempfile.mkdtemp()
    dom = subprocess.run(
        [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", "--dump-dom", report.as_uri()],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert 'data-figures="5"' in dom.stdout and 'data-figures-loaded="5"' in dom.stdout, dom.stdout[:500]
    assert "<table" in dom.stdout
    shot = tmp_path / "page.png"
    subprocess.run(
        [
            CHROMIUM,
            *FLAGS,
            f"--user-data-dir={profile}",
            "--window-size=1200,1600",
            f"--screenshot={shot}",
            report.as_uri(),
        ],
        capture_output=True,
        timeout=120,
    )
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and os.path.getsize(shot) > 50_000


def test_report_of_a_folder_without_a_sweep_is_refused(tmp_path):
    res = auvjax("report", str(tmp_path))
    assert (
        res.returncode == 2
        and "holds no finished sweep" in res.stderr
        and len(res.stderr.strip().splitlines()) == 1
    )


def test_the_worst_cases_are_ranked_as_a_plain_sort_ranks_them():
    """Not ok first, then the largest tail position error (NaN last), then the lowest case: a
    Python sort of tuples is the reference, on statuses, ties, infinities and NaN."""
    import numpy as np
    import pandas as pd

    from auvjax.studies.table import worst_cases

    rng = np.random.default_rng(3)
    n = 500
    tail = np.where(rng.random(n) < 0.5, rng.choice([0.1, 0.2, np.inf, np.nan], n), rng.random(n))  # ties
    table = pd.DataFrame(
        {
            "case": rng.permutation(n),
            "status": pd.array(rng.choice(["ok", "ok", "ok", "diverged", "nonfinite"], n), dtype="str"),
            "tail_pos_err": tail,
            "peak_F_u": rng.random(n),
        }
    )

    def key(i):
        t, ok = table["tail_pos_err"].iloc[i], table["status"].iloc[i] == "ok"
        return (ok, np.isnan(t), -t if not np.isnan(t) else 0.0, table["case"].iloc[i])

    expected = sorted(range(n), key=key)
    for k in (1, 7, 60, n):
        got = worst_cases(table, k)
        pd.testing.assert_frame_equal(got, table.iloc[expected[:k]])
    # a hand-made table may lack a status: ranked after the ok rows (as a pandas sort ranks NA)
    table["status"] = pd.array(["ok", None, "diverged", "ok"] * (n // 4), dtype="string")
    got = worst_cases(table, n)["status"].tolist()
    assert got == ["diverged"] * (n // 4) + ["ok"] * (n // 2) + [pd.NA] * (n // 4)


def test_a_run_that_computed_nothing_reports_no_throughput_rather_than_zero():
    from auvjax.viz import report

    assert report._throughput({"traj_steps_per_s": 2.5e7, "chunks_resumed": 0}) == "25 M trajectory-steps/s"
    resumed = report._throughput({"traj_steps_per_s": None, "chunks_resumed": 8})  # a finished sweep resumed
    assert resumed == "none: this run computed nothing (8 chunks resumed)"
    kept = report._throughput(
        {"traj_steps_per_s": None, "chunks_resumed": 8, "table_run": {"traj_steps_per_s": 3e7}}
    )
    assert kept.endswith("; the run that computed its table: 30 M trajectory-steps/s")
