"""Every command that simulates or judges a loop takes the user's vehicle and reference (flags or
a spec's [base]) and names it; one case of any sweep can be re-run and drawn."""

import json
import subprocess
import sys
import tomllib

import numpy as np
import pandas as pd
import pytest
from conftest import auvjax_together

from auvjax.studies import spec as spec_mod
from auvjax.studies import table
from auvjax.systems import Gains, Vehicle, theorem

REMUS = {"m11": 31.4, "m22": 66.0, "m33": 8.33, "d11": 4.0, "d22": 70.0, "d33": 10.0}
FLAGS = [f for k, v in REMUS.items() for f in (f"--{k}", str(v))] + ["--ud", "1.5"]


def auvjax(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "auvjax", *args], capture_output=True, text=True, timeout=300, cwd=cwd
    )


@pytest.fixture(scope="module")
def by_flags():
    """The conditions of the vehicle given by flags, as JSON (both tests below read it)."""
    return auvjax("conditions", "--k1", "1", "--rd", "0.2", *FLAGS, "--json")


def test_conditions_judge_the_given_vehicle_and_name_it(by_flags):
    res = by_flags
    paper_05, remus_05, text, paper_text = auvjax_together(
        [
            ["conditions", "--k1", "1", "--rd", "0.5", "--json"],
            ["conditions", "--k1", "1", "--rd", "0.5", *FLAGS, "--json"],
            ["conditions", "--k1", "1", "--rd", "0.2", *FLAGS],
            ["conditions", "--k1", "1", "--rd", "0.2"],
        ]
    )
    assert res.returncode == 0, res.stderr
    v = json.loads(res.stdout)
    vehicle = Vehicle(**REMUS)
    assert v["vehicle"] == {**REMUS, "u_d": 1.5}
    assert v["inputs"]["k2"] == pytest.approx(REMUS["m11"] / REMUS["m22"])  # (10) for this vehicle
    assert v["margins"]["(12) C>0"] == pytest.approx(float(theorem.condition_12(1.0, 0.2, vehicle)))
    assert v["margins"]["r_d<m11/m22"] == pytest.approx(REMUS["m11"] / REMUS["m22"] - 0.2)
    # at r_d = 0.5 the paper's vehicle is inside (m11/m22 = 1.59), this one is not (0.48)
    assert json.loads(paper_05.stdout)["holds"]
    outside = json.loads(remus_05.stdout)
    assert not outside["holds"] and "r_d<m11/m22" in outside["failed"]
    assert "m22=66" in text.stdout.splitlines()[0] and "u_d=1.5" in text.stdout.splitlines()[0]
    assert "(the paper's)" in paper_text.stdout


def test_a_specs_base_gives_the_vehicle_and_flags_override_it(tmp_path, by_flags):
    spec = tmp_path / "remus.toml"
    spec.write_text("[base]\n" + "".join(f"{k} = {v}\n" for k, v in REMUS.items()) + "u_d = 1.5\nr_d = 0.2\n")
    by_spec, heavier = auvjax_together(
        [
            ["conditions", "--k1", "1", "--spec", spec, "--json"],
            ["conditions", "--k1", "1", "--spec", spec, "--m22", "80", "--json"],
        ]
    )
    assert json.loads(by_spec.stdout) == json.loads(by_flags.stdout)
    heavier = json.loads(heavier.stdout)
    assert heavier["vehicle"]["m22"] == 80.0 and heavier["vehicle"]["m11"] == 31.4


def test_reproduce_runs_the_given_vehicle(tmp_path):
    res = auvjax("reproduce", *FLAGS, "--rd", "0.1", "--t-final", "20", "--out", str(tmp_path))
    assert res.returncode == 0, res.stderr
    assert "m22=66" in res.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["inputs"] == {**REMUS, "u_d": 1.5, "r_d": 0.1} and "m22=66" in summary["vehicle"]
    ts = pd.read_csv(tmp_path / "timeseries.csv")
    assert ts["u_d"].eq(1.5).all() and ts["r_d"].eq(0.1).all()
    # the reference's sway settles at -m11 u_d r_d / d22 for this vehicle
    assert ts["v_d"].iloc[-1] == pytest.approx(-31.4 * 1.5 * 0.1 / 70.0, rel=1e-3)


BAD_VEHICLES = [
    (["conditions", "--k1", "1", "--rd", "0.4", "--m22", "-1"], "m22 must be > 0"),
    (["conditions", "--k1", "1", "--rd", "0.4", "--ud", "nan"], "--ud must be finite"),
    (["iss", "--d22", "0"], "d22 must be > 0"),
    (["reproduce", "--m33", "inf"], "m33 must be finite"),
    (["check", "--spec", "missing.toml"], "cannot read spec"),
    (["falsify", "--controller", "ilos", "--k1", "2"], "ilos does not take them"),
    (["conditions", "--rd", "0.4"], "--k1 is required"),
]


@pytest.fixture(scope="module")
def refused(tmp_path_factory):
    """Each command of BAD_VEHICLES, all run at once (conftest.auvjax_together), each with an
    output folder of its own: its arguments -> its result."""
    folders = [tmp_path_factory.mktemp("veh") for _ in BAD_VEHICLES]
    commands = [
        [*args, *(["--json"] if args[0] == "conditions" else ["--out", d / "o"])]
        for (args, _), d in zip(BAD_VEHICLES, folders, strict=True)
    ]
    results = auvjax_together(commands)
    return {tuple(args): res for (args, _), res in zip(BAD_VEHICLES, results, strict=True)}


@pytest.mark.parametrize(("args", "message"), BAD_VEHICLES)
def test_bad_vehicles_are_refused_in_one_line(args, message, refused):
    res = refused[tuple(args)]
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in res.stderr, res.stderr


SMALL_REGIONS = """
[check]
samples = 2
vc_max = 0.3
[[plane]]
name = "k1_rd"
x = "k1"
y = "r_d"
x_range = { linspace = [0.5, 2.0, 3] }
y_range = { linspace = [0.1, 0.4, 2] }
fixed = { k3 = 3.0, k4 = 2.0 }
"""


@pytest.mark.parametrize(
    "args",
    [
        ["iss", "--rd", "0.2", "--vc-max", "0.2"],
        ["check", "--samples", "16"],
        pytest.param(["falsify", "--rd", "0.2", "--budget", "48", "--restarts", "8"], marks=pytest.mark.slow),
        ["regions", "REGIONS"],
    ],
    ids=["iss", "check", "falsify", "regions"],
)
def test_studies_run_the_given_vehicle_and_name_it(args, tmp_path):
    (tmp_path / "r.toml").write_text(SMALL_REGIONS)
    args = [str(tmp_path / "r.toml") if a == "REGIONS" else a for a in args]
    res = auvjax(*args, *FLAGS, "--out", str(tmp_path / "o"))
    assert res.returncode == 0, res.stderr
    assert "m11=31.4, m22=66, m33=8.33, d11=4, d22=70, d33=10, u_d=1.5" in res.stdout
    out = tmp_path / "o"
    if args[0] == "check":
        report = json.loads((out / "check.json").read_text())
        assert report["config"]["base"] == {**REMUS, "u_d": 1.5} and "m22=66" in report["vehicle"]
        assert report["n_cases"] == 16 and report["counterexamples"] == []
    if args[0] == "iss":
        df = pd.read_csv(out / "iss.csv")
        g = Gains.tied(vehicle=Vehicle(**REMUS))
        np.testing.assert_allclose(
            df["analytic_bound"],
            theorem.analytic_bound(g, 0.2, df["V_C"].to_numpy(), Vehicle(**REMUS)),
            rtol=1e-5,  # the CSV's 6 digits
        )
        np.testing.assert_allclose(df["empirical_bound"][1:], df["analytic_bound"][1:], rtol=2e-3)
    if args[0] == "falsify":
        found = json.loads((out / "falsify.json").read_text())
        assert {k: found["worst_case"]["inputs"][k] for k in REMUS} == REMUS


def test_the_sweeps_bound_hatching_uses_the_specs_vehicle():
    text = "[base]\nm22 = 45.0\nV_C = 0.3\n[grid]\nk1 = { values = [0.5, 1.0] }\n"
    s = spec_mod.parse(tomllib.loads(text))
    results = pd.DataFrame({"k1": [0.5, 1.0], "tail_pos_err": [0.0, 0.0]})
    v = Vehicle(m22=45.0)
    want = theorem.lyapunov_bound(Gains.tied(k1=np.array([0.5, 1.0]), vehicle=v), 0.4, 0.3, v)
    np.testing.assert_allclose(table.nominal_bound(s, results), want)
    paper = theorem.lyapunov_bound(Gains.tied(k1=np.array([0.5, 1.0])), 0.4, 0.3)
    assert not np.allclose(want, paper)


STRESSED = """
name = "stressed"
[sim]
t_final = 10.0
dt = 0.02
tail = 5.0
guard_samples = 0
trajectories = [1]
[base]
F_u_max = 350.0
V_C_hat = 0.0
noise_psi = 0.02
gm_sigma_V = 0.05
[grid]
controller = { values = ["yang-li-2016", "ilos"] }
V_C = { values = [0.2, 0.4] }
[random]
samples = 2
seed = 3
psi0 = { uniform = [-2.0, 2.0] }
"""


@pytest.mark.slow
def test_any_case_of_a_stressed_sweep_can_be_rerun_and_drawn(tmp_path):
    path = tmp_path / "stressed.toml"
    path.write_text(STRESSED)
    res = auvjax("sweep", str(path), "--out", str(tmp_path / "sw"), "--no-progress")
    assert res.returncode == 0, res.stderr
    table = pd.read_parquet(tmp_path / "sw" / "results.parquet")
    meta = json.loads((tmp_path / "sw" / "metadata.json").read_text())
    assert meta["trajectories"] == ["trajectories/case_1.csv"] and len(meta["worst_trajectories"]) == 3
    for c in (1, 6):  # one case of each controller
        res = auvjax(
            "trajectory", str(path), "--case", str(c), "--every", "1", "--out", str(tmp_path / f"c{c}")
        )
        assert res.returncode == 0, res.stderr
        record = json.loads((tmp_path / f"c{c}" / "case.json").read_text())
        row = table.iloc[c]
        assert record["controller"] == row["controller"] and record["inputs"]["F_u_max"] == 350.0
        # a float32 sweep: other compiled shapes round differently, to about 1e-6 relative
        for m in ("tail_pos_err", "peak_F_u", "final_pos_err"):
            assert record["metrics"][m] == pytest.approx(row[m], rel=2e-5), m
        ts = pd.read_csv(tmp_path / f"c{c}" / "timeseries.csv")
        assert np.abs(ts["F_u"]).max() == pytest.approx(row["peak_F_u"], rel=2e-5)
        assert row["peak_F_u"] <= 350.0
        assert np.hypot(ts["x_e"], ts["y_e"]).iloc[-1] == pytest.approx(row["final_pos_err"], rel=2e-5)
        for name in ("fig3_trajectory", "fig4_position_errors", "fig5_velocity_errors", "fig6_controls"):
            assert (tmp_path / f"c{c}" / f"{name}.png").stat().st_size > 10_000
    saved = pd.read_csv(tmp_path / "sw" / "trajectories" / "case_1.csv")
    assert np.abs(saved["F_u"]).max() <= 350.0
    bad = auvjax("trajectory", str(path), "--case", "99")
    assert bad.returncode == 2 and "--case must be a case index in [0, 8)" in bad.stderr


def test_only_a_one_command_process_freezes_its_imports_for_the_collector(monkeypatch):
    # the console script (cli.entry) runs one command and exits: what it imported is frozen out of
    # the cyclic collector's walks; cli.main called from Python, perhaps many times, freezes nothing
    import gc

    from auvjax import cli

    argv = ["conditions", "--k1", "1", "--rd", "0.5", "--json"]
    assert gc.get_freeze_count() == 0
    assert cli.main(argv) == 0 and gc.get_freeze_count() == 0
    try:
        assert cli.main(argv, one_shot=True) == 0 and gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()
