"""The reproduction matches what the paper's Section 4 and Figures 3-6 show (ranges from SPEC.md)."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from auvjax.studies import paper


@pytest.fixture(scope="module")
def df():
    return paper.timeseries(paper.run())


def test_initial_errors(df):
    first = df.iloc[0]
    # vehicle at (1, 2), heading 0; reference at (3, 5), heading pi/6: x_e = -2, y_e = -3
    want = {"x_e": -2.0, "y_e": -3.0, "psi_e": -np.pi / 6, "u_e": -4.0, "v_e": 0.0, "r_e": 0.6}
    for k, v in want.items():
        assert first[k] == pytest.approx(v, abs=1e-12), k


def test_figure3_path_ranges(df):
    # x about -15..15 m, y about 0..30 m; the reference circle has radius about u_d / r_d = 12.5 m
    for col in ("x", "x_d"):
        assert -16.0 < df[col].min() < -14.0 and df[col].max() < 15.0
    for col in ("y", "y_d"):
        assert 0.0 < df[col].min() and 27.0 < df[col].max() < 30.0


def test_figure4_to_6_ranges(df):
    pos = df[["x_e", "y_e", "psi_e"]].to_numpy()
    vel = df[["u_e", "v_e", "r_e"]].to_numpy()
    forces = df[["F_u", "F_r"]].to_numpy()
    assert -4.0 <= pos.min() and pos.max() <= 0.5
    assert -4.0 <= vel.min() and vel.max() <= 3.0
    assert 0.0 <= forces.min() and forces.max() <= 900.0
    # the figures' extremes are reached, not just bounded: the transient is as large as drawn
    assert pos.min() < -3.0 and forces.max() > 600.0


def test_errors_settle_in_a_small_neighbourhood(df):
    late = df[df["t"] >= 15.0]
    errs = late[["x_e", "y_e", "psi_e", "u_e", "v_e", "r_e"]].abs().to_numpy()
    assert errs.max() < 0.1
    assert paper.summary(df)["settling_time_s"] < 15.0


def test_without_current_the_errors_tend_to_zero():
    no_current = {"V_C": 0.0, "beta_C": 0.0}
    late = paper.timeseries(paper.run(no_current)).query("t >= 25")
    assert late[["x_e", "y_e", "psi_e", "u_e", "v_e", "r_e"]].abs().to_numpy().max() < 1e-3


def test_summary_settling_time_definition():
    t = np.arange(6.0)
    assert paper.settling_time(t, np.array([3, 2, 0.05, 0.2, 0.05, 0.01]), 0.1) == 4.0
    assert paper.settling_time(t, np.array([3, 2, 1, 1, 1, 1.0]), 0.1) is None
    assert paper.settling_time(t, np.zeros(6), 0.1) == 0.0


def test_reproduce_cli_writes_the_outputs(tmp_path):
    out = tmp_path / "paper"
    cmd = [sys.executable, "-m", "auvjax", "reproduce", "--out", str(out), "--t-final", "5"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    ts = pd.read_csv(out / "timeseries.csv")
    assert list(ts.columns) == (
        "t x y psi u v r x_d y_d psi_d u_d v_d r_d x_e y_e psi_e u_e v_e r_e F_u F_r".split()
    )
    assert ts["t"].iloc[0] == 0.0 and ts["t"].iloc[-1] == pytest.approx(5.0)
    summary = json.loads((out / "summary.json").read_text())
    for key in ("final_pos_err", "tail_pos_err", "tail_err", "peak_abs_F_u", "peak_abs_F_r"):
        assert np.isfinite(summary[key])
    for name in ("fig3_trajectory", "fig4_position_errors", "fig5_velocity_errors", "fig6_controls"):
        png = (out / f"{name}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


BAD = [
    (["reproduce", "--rd", "0"], "r_d must be > 0"),
    (["reproduce", "--rd", "-0.4"], "r_d must be > 0"),
    (["reproduce", "--dt", "0"], "dt must be a positive"),
    (["reproduce", "--dt", "-1"], "dt must be a positive"),
    (["reproduce", "--t-final", "0"], "t_final must be a positive"),
    (["reproduce", "--dt", "40"], "must not exceed t_final"),
    (["reproduce", "--dt", "abc"], "invalid float value"),
    (["reproduce", "--dt", "nan"], "dt must be a positive finite"),
    (["reproduce", "--bogus"], "unrecognized arguments"),
    (["frobnicate"], "invalid choice"),
]


@pytest.mark.parametrize(("argv", "message"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_is_one_line_and_exit_code_2(argv, message, tmp_path):
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "auvjax",
            *argv,
            *(["--out", str(tmp_path / "o")] if argv[0] == "reproduce" else []),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "o").exists()  # refused before any compute or output
