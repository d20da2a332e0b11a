"""REMUS 100 driven by a 3-DOF controller (auvjax.systems.actuated): the allocation inverts the
plant's own thrust and rudder maps, the depth autopilot holds depth, a plant axis runs identical
cases on the vehicle and on its design model, and a law may command the actuators itself."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import auvjax as aj
from auvjax.sim.config import SimConfig
from auvjax.systems import actuated as A
from auvjax.systems import ilos, remus100, yang_li
from auvjax.systems.params import Current, Inputs
from auvjax.systems.schema import InvalidInput

P = remus100.Remus100Params()


def _state(**kw) -> A.Vehicle15:
    base = dict.fromkeys(A.Vehicle15._fields, 0.0)
    base.update(kw)
    return A.Vehicle15(*(jnp.asarray(base[n], jnp.float64) for n in A.Vehicle15._fields))


@pytest.mark.parametrize("U", [0.0, 0.7, 1.5, 2.4])
def test_the_thrust_allocation_inverts_the_plants_propeller(U):
    """(1 - t) X_prop(thrust_rpm(F, U), U) = F, forward and reverse, at any speed."""
    with jax.enable_x64(True):
        F = jnp.linspace(-60.0, 60.0, 41)
        n = A.thrust_rpm(F, jnp.full_like(F, U), P)
        X, _ = remus100.propeller(n, jnp.full_like(F, U), P)
        np.testing.assert_allclose((1 - P.t_prop) * np.asarray(X), np.asarray(F), rtol=1e-10, atol=1e-10)
        assert np.all(np.sign(np.asarray(n)[F != 0]) == np.sign(np.asarray(F)[F != 0]))


def test_the_rudder_allocation_gives_the_asked_yaw_moment_through_the_vector_field():
    """The yaw moment the plant's own equations get from the allocated rudder angle,
    ``(M (nu' - nu'_0))[5]`` (everything but the rudder the same), is the asked ``F_r``."""
    with jax.enable_x64(True):
        M = np.asarray(remus100.mass_matrix(P))
        for F_r in (-1.0, 0.3, 1.2):
            s = _state(u=1.5, v=0.05, r=0.02, n=900.0)
            d_r, _ = A.allocate(Inputs(jnp.asarray(20.0), jnp.asarray(F_r)), s, Current(0.0, 0.0), P)
            assert abs(float(d_r)) < P.delta_max_r  # within the limit: no clipping here
            x = np.array(jnp.stack(s))
            cmd = jnp.asarray([0.0, 0.0, 900.0])
            with_rudder = x.copy()
            with_rudder[12] = float(d_r)
            f1 = np.asarray(remus100.vector_field(jnp.asarray(with_rudder), cmd, jnp.zeros(2), P))
            f0 = np.asarray(remus100.vector_field(jnp.asarray(x), cmd, jnp.zeros(2), P))
            tau = M @ (f1[6:12] - f0[6:12])
            assert tau[5] == pytest.approx(F_r, rel=1e-9)


def test_allocated_commands_stay_within_the_limits():
    with jax.enable_x64(True):
        s = _state(u=0.3, n=100.0)
        d_r, n_c = A.allocate(Inputs(jnp.asarray(1e4), jnp.asarray(-1e3)), s, Current(0.0, 0.0), P)
        assert float(n_c) == P.n_max and float(d_r) == -P.delta_max_r
        d_s = A.depth_autopilot(_state(z=50.0, theta=-1.0), A.Depth(10.0, 0.1, 2.0, 1.5, 0.35), P)
        assert abs(float(d_s)) == pytest.approx(P.delta_max_s)


def test_the_depth_autopilot_pitches_the_right_way():
    """Too deep: it asks for nose up (theta_d > 0), and its stern-plane angle then pitches the
    nose up in the plant (q' > 0): the loop closes with the right sign."""
    with jax.enable_x64(True):
        s = _state(z=12.0, u=1.5, n=900.0)
        d = A.Depth(jnp.asarray(10.0), 0.1, 2.0, 1.5, 0.35)
        d_s = A.depth_autopilot(s, d, P)
        assert float(d_s) < 0  # theta = 0 < theta_d
        x = np.array(jnp.stack(s))
        x[13] = float(d_s)
        f = remus100.vector_field(jnp.asarray(x), jnp.asarray([0.0, float(d_s), 900.0]), jnp.zeros(2), P)
        assert float(f[10]) > 0


def _sim(system, cols, t_final=120.0, every=50):
    return aj.simulate(system, cols, SimConfig(t_final=t_final, dt=0.02, dtype="float64"), save_every=every)


def test_ilos_on_remus_holds_depth_and_tracks_without_current():
    """The whole loop: depth within 0.2 m of z_d while turning, roll and pitch small, fins and
    rpm within their limits, and ILOS reaches the reference's circle (tail error under 2 m)."""
    tr = _sim(A.Actuated(ilos.CONTROLLER), {"V_C": 0.0, "z_d": 20.0}, t_final=200.0)
    ex = tr.extras
    assert set(ex) >= {"z", "theta", "phi", "delta_r", "delta_s", "n"}
    assert np.abs(ex["z"] - 20.0).max() < 0.2
    assert np.abs(ex["theta"]).max() < np.radians(3) and np.abs(ex["phi"]).max() < np.radians(6)
    assert np.abs(ex["delta_r"]).max() <= P.delta_max_r + 1e-9 and np.abs(ex["n"]).max() <= P.n_max + 1e-6
    e = aj.errors(tr.y, xp=np)
    tail = tr.t >= 150.0
    assert np.hypot(e.x_e, e.y_e)[tail].max() < 2.0


def test_a_law_may_command_the_actuators_itself():
    """A heading autopilot on the rudder with constant rpm (the README's example): REMUS turns to
    the asked heading and settles at the steady speed of that rpm (steady_rpm's inverse)."""

    with jax.enable_x64(True):
        rpm = float(remus100.steady_rpm(1.2))

    def heading_autopilot(y, model, k_psi=1.0):
        s = y.vehicle
        err = jnp.arctan2(jnp.sin(s.psi - 1.0), jnp.cos(s.psi - 1.0))
        return A.Actuators(delta_r=-k_psi * err - 2.0 * s.r, n=rpm + 0 * s.psi)

    law = aj.stateless(heading_autopilot, "heading")
    tr = _sim(A.Actuated(law), {"V_C": 0.0, "psi0": 0.0, "u0": 1.0}, t_final=150.0)
    assert tr.y.vehicle.psi[-1] == pytest.approx(1.0, abs=2e-3)
    assert tr.y.vehicle.u[-1] == pytest.approx(1.2, abs=5e-3)
    # a force limit would be ignored (the law bypasses the allocation): refused, not silent
    with pytest.raises(InvalidInput, match="F_u_max limits a 3-DOF law's force before the allocation"):
        A.Actuated(law).validate({"F_u_max": 40.0})
    A.Actuated(law).validate({"F_u_max": float("inf")})  # (no limit: nothing to ignore)


def test_on_the_design_model_the_3dof_plant_uses_remuss_reduction():
    """OnDesignModel(paper's plant) with nothing given equals the plain system given REMUS's
    design model explicitly (and the plant's defaults): the comparison isolates the plant."""
    from auvjax.systems import registry

    plain = registry.system(yang_li.CONTROLLER)
    wrapped = A.OnDesignModel(plain, A.REMUS100)
    veh = A.design_vehicle(1.5, 0.05)
    explicit = {
        **{n: float(getattr(veh, n)) for n in veh._fields},
        "u_d": 1.5,
        "r_d": 0.05,
        "u0": 1.5,
        "r0": 0.0,
    }
    cols = {"V_C": 0.2, "beta_C": 1.0}
    a = _sim(wrapped, cols, t_final=40.0)
    b = _sim(plain, {**cols, **explicit}, t_final=40.0)
    np.testing.assert_allclose(a.y.vehicle.x, b.y.vehicle.x, rtol=1e-12)
    assert wrapped.derived({})["m22"] == pytest.approx(float(veh.m22))


def test_the_design_models_reference_sway_is_its_own_fixed_point():
    """design_vehicle's d22 is the secant of REMUS's sway drag at the reference's steady sway
    speed, which that d22 itself gives: |v*| = m11 u_d r_d / d22, and the cross-flow drag there."""
    with jax.enable_x64(True):
        veh = A.design_vehicle(1.5, 0.05)
        v_star = float(veh.m11) * 1.5 * 0.05 / float(veh.d22)
        assert v_star == pytest.approx(float(A.sway_amplitude(1.5, 0.05, P)), rel=1e-9)
        lin = float(remus100.design_model(1.5, P).d22)
        Y_cf = float(remus100.cross_flow(jnp.asarray(v_star), jnp.asarray(0.0), P)[0])
        assert float(veh.d22) == pytest.approx(lin - Y_cf / v_star, rel=1e-9)


SPEC = """
name = "plants"
[sim]
t_final = 20.0
dt = 0.02
tail = 5.0
dtype = "float64"
[grid]
plant = {{ values = ["fossen-3dof", "remus100"] }}
V_C = {{ values = [0.0, 0.3] }}
[random]
samples = 3
seed = 1
x0 = {{ uniform = [-5.0, 5.0] }}
{extra}
"""


def test_a_plant_axis_runs_identical_cases_on_both_plants(tmp_path):
    """Identical cases on the vehicle and on its design model; REMUS's rows carry its depth,
    attitude and actuator metrics, NaN on the 3-DOF plant's rows (whose status stays ok), and a
    plot of one over both plants is drawn (the NaN lines said in words)."""
    from auvjax.cli import main
    from auvjax.sim.integrate import GAUGE_METRICS

    plot = '[[plot]]\nkind = "line"\nx = "V_C"\nmetric = "t_fin_limit"\nreduce = "median"\n'
    (tmp_path / "p.toml").write_text(SPEC.format(extra=plot))
    assert main(["sweep", str(tmp_path / "p.toml"), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    t = pd.read_parquet(tmp_path / "o" / "results.parquet")
    assert sorted(t["plant"].unique()) == ["fossen-3dof", "remus100"]
    a, b = (t[t["plant"] == p].reset_index(drop=True) for p in ("fossen-3dof", "remus100"))
    np.testing.assert_array_equal(a[["V_C", "x0", "sample"]], b[["V_C", "x0", "sample"]])
    gauged = list(GAUGE_METRICS)
    assert a[gauged].isna().all().all() and (a["status"] == "ok").all()
    assert np.isfinite(b[gauged].to_numpy()).all() and (b[gauged].to_numpy() >= 0).all()
    assert (b[["t_fin_limit", "t_rpm_limit"]].to_numpy() <= 20.0 + 1e-9).all()
    assert (tmp_path / "o" / "line_t_fin_limit_median_V_C.png").exists()
    meta = pd.read_json(tmp_path / "o" / "metadata.json", typ="series")
    assert meta["plants"] == ["fossen-3dof", "remus100"]
    assert meta["vehicle"]["m11"] == pytest.approx(float(A.design_vehicle(1.5, 0.05).m11))
    assert main(["report", str(tmp_path / "o")]) == 0  # a REMUS worst case shows its 6-DOF channels
    html = (tmp_path / "o" / "report.html").read_text()
    assert "depth, attitude and actuators" in html and "fossen-3dof, remus100" in html


def test_a_model_error_factor_is_refused_for_remus_in_one_line(tmp_path, capsys):
    """A model-error factor scales a 3-DOF plant's m11 ... d33: REMUS has none to scale."""
    from auvjax.cli import main

    for system in ('[system]\nplant = "remus100"\n', ""):
        text = SPEC.format(extra="[base]\nm11_factor = 1.2\n")
        if system:
            text = text.replace('plant = { values = ["fossen-3dof", "remus100"] }\n', "") + system
        (tmp_path / "p.toml").write_text(text)
        code = main(["sweep", str(tmp_path / "p.toml"), "--out", str(tmp_path / "o"), "--no-progress"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1 and "m11_factor" in err and "remus100" in err, err


@pytest.mark.parametrize("command", ["conditions", "iss", "regions", "certify", "reproduce"])
def test_the_theorem_tools_refuse_a_6dof_plant_in_one_line(tmp_path, capsys, command):
    """They speak for the 3-DOF design model (Theorem 1's): a spec on REMUS is refused, saying so."""
    from auvjax.cli import main

    (tmp_path / "s.toml").write_text('[system]\nplant = "remus100"\n[base]\nV_C = 0.2\n')
    out = [] if command == "conditions" else ["--out", str(tmp_path / "o")]
    code = main([command, "--spec", str(tmp_path / "s.toml"), *out])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "speaks for the 3-DOF design model" in err and "remus100" in err
    assert not (tmp_path / "o").exists()


def test_plants_lists_remus_with_its_states_actuators_and_design_model(capsys):
    from auvjax.cli import main

    assert main(["plants"]) == 0
    out = capsys.readouterr().out
    assert "remus100" in out and "fossen-3dof" in out and "delta_s [rad]" in out
    assert f"m22={float(A.design_vehicle(1.5, 0.05).m22):.4g}" in out


def test_float32_then_float64_in_one_process():
    """The plant's constants follow the run's precision: a float32 run, then a float64 one (the
    accuracy guard's order) compile and agree to float32's resolution."""
    cols = {"V_C": 0.2, "beta_C": 0.5}
    runs = [
        aj.simulate(
            A.Actuated(ilos.CONTROLLER), cols, SimConfig(t_final=4.0, dt=0.02, dtype=d), save_every=50
        )
        for d in ("float32", "float64")
    ]
    assert runs[0].extras["n"].dtype == np.float32 and runs[1].extras["n"].dtype == np.float64
    np.testing.assert_allclose(runs[0].y.vehicle.x, runs[1].y.vehicle.x, rtol=1e-4, atol=1e-4)


def test_a_remus_case_draws_depth_attitude_and_actuators_and_a_plot_can_pick_the_plant(tmp_path):
    """`auvjax trajectory` of a REMUS case writes the 6-DOF channels and their figure; a plot's
    ``where = { plant = ... }`` keeps that plant's rows only (one panel or line per controller)."""
    from auvjax.cli import main

    plot = (
        '[[plot]]\nkind = "line"\nx = "V_C"\nmetric = "tail_pos_err"\nreduce = "max"\n'
        'where = { plant = "remus100" }\n'
    )
    (tmp_path / "p.toml").write_text(SPEC.format(extra=plot))
    assert main(["sweep", str(tmp_path / "p.toml"), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    csv = pd.read_csv(tmp_path / "o" / "line_tail_pos_err_max_V_C_plant_remus100.csv")
    t = pd.read_parquet(tmp_path / "o" / "results.parquet")
    expect = t[t["plant"] == "remus100"].groupby("V_C")["tail_pos_err"].max()
    np.testing.assert_allclose(csv["tail_pos_err_max"], expect.to_numpy(), rtol=1e-5)  # (%.6g)
    case = int(t.loc[t["plant"] == "remus100", "case"].iloc[0])
    from auvjax.studies import spec as spec_mod
    from auvjax.studies import trajectory

    trajectory.write(spec_mod.load(str(tmp_path / "p.toml")), case, tmp_path / "c")  # (what the command does)
    df = pd.read_csv(tmp_path / "c" / "timeseries.csv")
    record = pd.read_json(tmp_path / "c" / "case.json", typ="series")
    assert record["plant"] == "remus100" and record["system"] == "yang-li-2016 on remus100"
    assert {"z", "phi", "theta", "delta_r", "delta_s", "n"} <= set(df.columns)
    assert (
        df["z"].iloc[0] == pytest.approx(10.0)
        and (tmp_path / "c" / "fig7_depth_attitude_actuators.png").exists()
    )


def test_the_readmes_remus_autopilot_runs_as_written(tmp_path):
    """The README's actuator-level law, saved as written, sweeps on REMUS and holds the heading."""
    import re

    from auvjax.cli import main

    text = (Path(__file__).parents[1] / "README.md").read_text()
    section = text[text.index("## A real vehicle") :]
    section = section[: section.index("\n## ", 1)]
    (code,) = re.findall(r"```python\n(.*?)```", section, re.S)
    (tmp_path / "my_autopilot.py").write_text(code)
    spec = (
        '[system]\nplant = "remus100"\ncontroller = "my_autopilot:autopilot"\n'
        '[sim]\nt_final = 20.0\ndt = 0.02\ntail = 5.0\ndtype = "float64"\n'
        "[grid]\npsi0 = { values = [-0.5, 0.5] }\n"
    )
    (tmp_path / "a.toml").write_text(spec)
    assert main(["sweep", str(tmp_path / "a.toml"), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    t = pd.read_parquet(tmp_path / "o" / "results.parquet")
    assert (t["status"] == "ok").all() and len(t) == 2


def test_a_law_that_commands_actuators_is_refused_on_a_3dof_plant(tmp_path, capsys):
    from auvjax.cli import main

    (tmp_path / "act_law.py").write_text(
        "from auvjax.systems.actuated import Actuators\n\n\n"
        "def law(y, model, *, rpm=900.0):\n"
        "    return Actuators(delta_r=0 * y.vehicle.psi, n=rpm + 0 * y.vehicle.psi)\n"
    )
    (tmp_path / "a.toml").write_text('[system]\ncontroller = "act_law:law"\n')
    code = main(["sweep", str(tmp_path / "a.toml"), "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "commands actuators" in err and "remus100" in err, err


def test_a_reference_speed_remus_cannot_hold_is_refused_before_any_compute(tmp_path, capsys):
    """u_d beyond the top speed (2.554 m/s: the rpm limit against the surge resistance) is refused
    in one line naming it, before any case runs; just below it runs."""
    from auvjax.cli import main

    assert A.top_speed() == pytest.approx(2.5536, abs=1e-3)
    spec = '[system]\nplant = "remus100"\n[sim]\nt_final = 2.0\ndt = 0.02\ntail = 1.0\n[base]\nu_d = {}\n'
    (tmp_path / "a.toml").write_text(spec.format(3.0))
    code = main(["sweep", str(tmp_path / "a.toml"), "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "u_d = 3 m/s" in err and "2.55 m/s" in err, err
    assert not (tmp_path / "o" / "results.parquet").exists()


def test_the_depth_is_a_grid_axis_and_bad_remus_inputs_are_refused(tmp_path, capsys):
    """A new user's trial: z_d as a grid axis runs (each case at its own depth); u_d <= 0, a
    negative depth, a model-error factor as a grid axis and a misspelt plant are refused in one line."""
    from auvjax.cli import main

    head = '[system]\nplant = "remus100"\ncontroller = "ilos"\n[sim]\nt_final = 4.0\ndt = 0.02\ntail = 1.0\n'
    (tmp_path / "z.toml").write_text(head + "[grid]\nz_d = { values = [5.0, 50.0] }\n")
    assert main(["sweep", str(tmp_path / "z.toml"), "--out", str(tmp_path / "z"), "--no-progress"]) == 0
    assert sorted(pd.read_parquet(tmp_path / "z" / "results.parquet")["z_d"]) == [5.0, 50.0]
    capsys.readouterr()
    for extra, says in [
        ("[base]\nu_d = 0.0\n", "u_d = 0 m/s"),
        ("[base]\nz_d = -5.0\n", "z_d"),
        ("[grid]\nm11_factor = { values = [1.0, 1.2] }\n", "model-error factors"),
    ]:
        (tmp_path / "b.toml").write_text(head + extra)
        code = main(["sweep", str(tmp_path / "b.toml"), "--out", str(tmp_path / "b"), "--no-progress"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1 and says in err, (extra, err)
    (tmp_path / "c.toml").write_text('[system]\nplant = "REMUS100"\n')
    code = main(["sweep", str(tmp_path / "c.toml"), "--out", str(tmp_path / "c"), "--no-progress"])
    assert code == 2 and "did you mean remus100" in capsys.readouterr().err
