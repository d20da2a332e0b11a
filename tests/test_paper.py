"""The reproduction of the paper's Section 4. Where the model gives an exact truth the test asserts
it to the integrator's accuracy (say "Exact" below): the initial errors and inputs, the reference's
closed form, the heading errors' closed form, the settled error as the analytic ISS gain, the decay
rate without a current. Where only the paper's Figures 3-6 give a number, the test keeps their
ranges (from docs/model.md) and says so."""

import json
import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from conftest import auvjax_together

from auvjax import Gains
from auvjax.studies import paper
from auvjax.systems import theorem


@pytest.fixture(scope="module")
def df():
    return paper.timeseries(paper.scenario())


# Section 4, written out here (not read from auvjax): vehicle, reference, current, gains.
M11, M22, M33, D11, D22, D33 = 50.0, 31.43, 30.0, 30.0, 262.0, 80.0
X0, Y0, PSI0, U0, V0, R0 = 1.0, 2.0, 0.0, 1.0, 0.0, 1.0
XD0, YD0, PSID0, UD, VD0, RD = 3.0, 5.0, math.pi / 6, 5.0, 0.0, 0.4
VC, BETA = 0.01, math.pi / 3
K1, K3, K4 = 1.0, 3.0, 2.0
K2 = K1 * M11 / M22
DT = 0.01  # the reproduction's step


def test_initial_errors_and_inputs(df):
    """Exact: the errors are the definitions evaluated at the initial states, and the inputs are
    laws (3), (4) there (evaluated by hand from docs/model.md); both to round-off."""
    first = df.iloc[0]
    c, s = math.cos(PSI0), math.sin(PSI0)
    x_e, y_e = c * (X0 - XD0) + s * (Y0 - YD0), -s * (X0 - XD0) + c * (Y0 - YD0)
    psi_e, u_e, v_e, r_e = PSI0 - PSID0, U0 - UD, V0 - VD0, R0 - RD
    want = {"x_e": x_e, "y_e": y_e, "psi_e": psi_e, "u_e": u_e, "v_e": v_e, "r_e": r_e}
    assert want == pytest.approx(
        {"x_e": -2.0, "y_e": -3.0, "psi_e": -math.pi / 6, "u_e": -4.0, "v_e": 0.0, "r_e": 0.6}
    )
    u_c, v_c = VC * math.cos(BETA - PSI0), VC * math.sin(BETA - PSI0)
    dx_e = R0 * y_e + U0 - UD * math.cos(psi_e) - VD0 * math.sin(psi_e) + u_c
    dy_e = -R0 * x_e + V0 + UD * math.sin(psi_e) - VD0 * math.cos(psi_e) + v_c
    z = x_e - K1 * y_e - v_c / RD
    z_dot = dx_e - K1 * dy_e + u_c * R0 / RD
    z_u = u_e + K2 * z
    F_ud, F_rd = D11 * UD - M22 * VD0 * RD, D33 * RD - (M11 - M22) * UD * VD0
    F_u = (
        F_ud
        + M22 * v_e
        - M11 * z
        - M22 * (V0 * R0 - VD0 * RD)
        + D11 * u_e
        - K2 * M11 * z_dot
        - K3 * M11 * z_u
    )
    F_r = F_rd - (M11 - M22) * (U0 * V0 - UD * VD0) + D33 * r_e - M33 * psi_e - K4 * M33 * r_e
    for k, v in {**want, "F_u": F_u, "F_r": F_r}.items():
        assert first[k] == pytest.approx(v, rel=1e-14, abs=1e-14), k


def test_the_reference_is_the_analytic_solution(df):
    """Exact: with u_d, r_d held constant the reference has a closed form. psi_d = psi_d0 + r_d t,
    v_d = v_inf (1 - e^{-a t}) with a = d22/m22 and v_inf = -m11 u_d r_d / d22, and the position
    z = x_d + i y_d solves z' = (u_d + i v_d) e^{i psi_d}:
    z = z0 + (u_d + i v_inf) e^{i psi_d0} (e^{i r_d t} - 1)/(i r_d)
           - i v_inf e^{i psi_d0} (e^{(i r_d - a) t} - 1)/(i r_d - a).
    RK4's error is that on the fast mode e^{-a t} of v_d (a dt = 0.083): a step multiplies it by
    the degree-4 Taylor polynomial P of e^{-a dt}, so v_d is off by |v_inf| |P^n - e^{-a n dt}|
    after n steps (at most 6.1e-8), and the position by that summed over the transient,
    about dt |v_inf| (a dt)^3 / 120 (1.8e-8; measured 6e-9)."""
    t = df["t"].to_numpy()
    a, v_inf = D22 / M22, -M11 * UD * RD / D22
    e0 = np.exp(1j * PSID0)
    z = (
        XD0
        + 1j * YD0
        + (UD + 1j * v_inf) * e0 * (np.exp(1j * RD * t) - 1) / (1j * RD)
        - 1j * v_inf * e0 * (np.exp((1j * RD - a) * t) - 1) / (1j * RD - a)
    )
    h, n = a * DT, np.arange(len(t))
    P = 1 - h + h**2 / 2 - h**3 / 6 + h**4 / 24
    v_err, pos_err = abs(v_inf) * np.abs(P**n - np.exp(-h * n)).max(), DT * abs(v_inf) * h**3 / 120
    np.testing.assert_allclose(df["v_d"], v_inf * (1 - np.exp(-a * t)), rtol=0, atol=1.01 * v_err + 1e-15)
    np.testing.assert_allclose(df["x_d"], z.real, rtol=0, atol=1.1 * pos_err)
    np.testing.assert_allclose(df["y_d"], z.imag, rtol=0, atol=1.1 * pos_err)
    np.testing.assert_allclose(df["psi_d"], PSID0 + RD * t, rtol=0, atol=1e-11)
    assert (df["u_d"] == UD).all() and (df["r_d"] == RD).all()
    # and it settles on a circle of radius |u_d + i v_inf| / r_d = 12.54 m (Figure 3's "about
    # u_d / r_d = 12.5 m") around the limit of z - (u_d + i v_d) e^{i psi_d} / (i r_d)
    late = t >= 5.0  # v_d within e^{-5 a} of v_inf
    centre = z - (UD + 1j * df["v_d"].to_numpy()) * np.exp(1j * df["psi_d"].to_numpy()) / (1j * RD)
    radius = np.abs(z - centre[-1])[late]
    np.testing.assert_allclose(radius, abs(UD + 1j * v_inf) / RD, rtol=1e-9)


def test_figure3_path_ranges(df):
    # the paper's Figure 3 (its plot is the only source): x about -15..15 m, y about 0..30 m
    for col in ("x", "x_d"):
        assert -16.0 < df[col].min() < -14.0 and df[col].max() < 15.0
    for col in ("y", "y_d"):
        assert 0.0 < df[col].min() and 27.0 < df[col].max() < 30.0


def test_the_heading_errors_are_the_closed_form_of_the_heading_subsystem(df):
    """Exact: law (4) makes psi_e'' = -psi_e - k4 psi_e', with k4 = 2 a double root at -1, so
    psi_e = (A + B t) e^{-t} with A = psi_e(0), B = r_e(0) + psi_e(0), and r_e = psi_e'. Figure 4's
    psi_e and Figure 5's r_e curves; RK4 at dt = 0.01 s is within 1e-9."""
    t = df["t"].to_numpy()
    A, B = PSI0 - PSID0, (R0 - RD) + (PSI0 - PSID0)
    np.testing.assert_allclose(df["psi_e"], (A + B * t) * np.exp(-t), rtol=0, atol=1e-9)
    np.testing.assert_allclose(df["r_e"], (B - A - B * t) * np.exp(-t), rtol=0, atol=1e-9)


def test_figure4_to_6_ranges(df):
    # the paper's Figures 4-6 (only its plots give these numbers): position and heading errors in
    # -4..0.5, velocity errors in -4..3, inputs in 0..900
    pos = df[["x_e", "y_e", "psi_e"]].to_numpy()
    vel = df[["u_e", "v_e", "r_e"]].to_numpy()
    forces = df[["F_u", "F_r"]].to_numpy()
    assert -4.0 <= pos.min() and pos.max() <= 0.5
    assert -4.0 <= vel.min() and vel.max() <= 3.0
    assert 0.0 <= forces.min() and forces.max() <= 900.0
    # the figures' extremes are reached, not just bounded: the transient is as large as drawn
    assert pos.min() < -3.0 and forces.max() > 600.0


def test_errors_settle_in_a_small_neighbourhood(df):
    # the paper's text: "within about 10 s" (no exact number exists); docs/model.md's ranges, loosened
    late = df[df["t"] >= 15.0]
    errs = late[["x_e", "y_e", "psi_e", "u_e", "v_e", "r_e"]].abs().to_numpy()
    assert errs.max() < 0.1
    assert paper.summary(df)["settling_time_s"] < 15.0


def test_the_settled_error_is_the_analytic_iss_gain():
    """Exact: once the heading has converged the loop is the reduced LTI system driven by the
    current, a sinusoid at r_d, and its steady position error has the amplitude
    theorem.analytic_bound (0.0289 m at V_C = 0.01 m/s). Run for 120 s (the slowest mode decays as
    e^{-0.57 t}: gone to 1e-20 by the tail) and take the largest error over the last two turns of
    the body frame. A sampled orbit's largest sample is within a factor cos(r_d dt / 2) of its
    amplitude (dt = 0.01 s: 2e-6)."""
    df = paper.timeseries(paper.scenario(t_final=120.0))
    t = df["t"].to_numpy()
    pos = np.hypot(df["x_e"], df["y_e"]).to_numpy()[t >= 120.0 - 2 * (2 * np.pi / RD)]
    want = float(theorem.analytic_bound(Gains(), RD, VC))
    assert want * math.cos(RD * DT / 2) <= pos.max() <= want * (1 + 1e-9)


def test_without_current_the_errors_tend_to_zero_at_the_slowest_rate():
    """Exact: with V_C = 0 the errors go to zero, at late times as e^{lambda t} with lambda the
    slowest eigenvalue of the reduced system (-0.566 /s, real); the heading's modes (e^{-t})
    are faster. The rate measured from 20 s to 30 s is lambda to 1e-3."""
    no_current = {"V_C": 0.0, "beta_C": 0.0}
    df = paper.timeseries(paper.scenario(no_current))
    late = df.query("t >= 25")
    assert late[["x_e", "y_e", "psi_e", "u_e", "v_e", "r_e"]].abs().to_numpy().max() < 1e-3
    pos = np.hypot(df["x_e"], df["y_e"]).to_numpy()
    rate = math.log(pos[round(30.0 / DT)] / pos[round(20.0 / DT)]) / 10.0
    lam = float(theorem.max_real_eig(theorem.reduced_system(Gains(), RD)[0]))
    assert rate == pytest.approx(lam, rel=1e-3)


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
    (["reproduce", "--rd", "0"], "--rd must be > 0"),
    (["reproduce", "--rd", "-0.4"], "--rd must be > 0"),
    (["reproduce", "--dt", "0"], "dt must be a positive"),
    (["reproduce", "--dt", "-1"], "dt must be a positive"),
    (["reproduce", "--t-final", "0"], "t_final must be a positive"),
    (["reproduce", "--dt", "40"], "must not exceed t_final"),
    (["reproduce", "--dt", "abc"], "invalid float value"),
    (["reproduce", "--dt", "nan"], "dt must be a positive finite"),
    (["reproduce", "--bogus"], "unrecognized arguments"),
    (["frobnicate"], "invalid choice"),
]


@pytest.fixture(scope="module")
def refused(tmp_path_factory):
    """Each command of BAD, all run at once (conftest.auvjax_together), each with an output folder
    of its own: its arguments -> (its result, its folder)."""
    folders = {tuple(argv): tmp_path_factory.mktemp("bad") for argv, _ in BAD}
    commands = [[*a, *(["--out", d / "o"] if a[0] == "reproduce" else [])] for a, d in folders.items()]
    results = auvjax_together(commands, timeout=120)
    return {argv: (res, folders[argv]) for argv, res in zip(folders, results, strict=True)}


@pytest.mark.parametrize(("argv", "message"), BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_is_one_line_and_exit_code_2(argv, message, refused):
    res, folder = refused[tuple(argv)]
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], res.stderr
    assert "Traceback" not in res.stderr
    assert not (folder / "o").exists()  # refused before any compute or output
