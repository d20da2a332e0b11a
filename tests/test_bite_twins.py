"""Fast twins of slow tests: each guarantee a ``@pytest.mark.slow`` test alone carried, asserted
again in the default suite on a smaller problem (fewer cases, a shorter horizon, the guard's own
light kernels), so that a fault there fails ``make test`` and not only ``make test-all``."""

import tomllib

import numpy as np
import pandas as pd
import pytest
from conftest import PAPER
from test_sweep import KILL_SPEC
from test_systems import GENERIC, STRESSORS, rel_diff

from auvjax.sim import config, engine, executors, kernels
from auvjax.studies import guard, step
from auvjax.studies import spec as spec_mod
from auvjax.systems.schema import InvalidInput


@pytest.fixture(scope="module")
def cases():
    """Three of tests/test_guard.py's cases (the same draws)."""
    rng = np.random.default_rng(1)
    n = 6
    return pd.DataFrame(
        {
            "x0": rng.uniform(-4, 10, n),
            "y0": rng.uniform(-2, 12, n),
            "psi0": rng.uniform(-3, 3, n),
            "V_C": 0.2,
            "beta_C": rng.uniform(0, 6.28, n),
        }
    )[:3]


def _guarded(cases, base, sim, **kw):
    """The run's rows with the guard's light kernel (rows equal to the default kernel's to
    round-off, tests/test_guard.py), then the guard on every case."""
    one = executors.Local(kernels.local_devices()[:1], light=True)
    table, _ = engine.run(cases, base, sim, PAPER, executor=one)
    return guard.accuracy_guard(cases, base, sim, table, PAPER, samples=len(cases), **kw)


def test_twin_a_saturated_loop_reports_its_observed_order(cases):
    """Twin of test_guard.py::test_a_saturated_loop_reports_its_observed_order (10 s, 3 cases):
    saturation makes the loop non-smooth, the guard re-runs at dt/4 and reports RK4's observed
    order, well below 4 (measured 1.9 here, 1.8 on the slow test's six cases over 20 s)."""
    base = {"F_u_max": 400.0, "F_r_max": 100.0}
    sim = config.SimConfig(t_final=10.0, dt=0.1, dtype="float64", tail=5.0)
    r = _guarded(cases, base, sim, atol=1e-4, rtol=0.0, judged=("final_pos_err", "tail_pos_err"))
    assert r["nonsmooth"] and r["step"]["exceeds"]
    assert 1.0 < r["observed_order"] < 3.5
    assert f"observed order of RK4 on this saturated loop: {r['observed_order']:.2g}" in r["warning"]


def test_twin_noise_is_judged_on_the_precision_only_and_drawn_alike_in_both(cases):
    """Twin of test_guard.py::test_noise_is_judged_on_the_precision_only_and_drawn_alike_in_both
    (6 s, 3 cases): with measurement noise the float32 run and its float64 re-run draw the same
    realisation (only round-off apart), halving the step draws another (a change well above the
    tolerance), which is reported and not judged."""
    base = {"noise_pos": 0.05}
    r = _guarded(cases, base, config.SimConfig(t_final=6.0, dt=0.05, dtype="float32", tail=3.0))
    assert r["stochastic_drive"]
    assert r["precision"]["max_abs_change"]["tail_pos_err"] < 1e-4
    assert r["step"]["max_abs_change"]["tail_pos_err"] > 1e-3 and r["step"]["exceeds"] == []
    assert r["warning"] is None


#: tests/test_step.py's spec at an accuracy of 1e-9 m over one coarse step.
ONE_STEP = """
[sim]
t_final = 0.00625
accuracy = 1e-9
pilot_samples = 8
[grid]
V_C = { values = [0.0, 0.5] }
[random]
samples = 24
seed = 3
x0 = { uniform = [-4.0, 6.0] }
psi0 = { uniform = [-3.0, 3.0] }
"""


def test_twin_an_accuracy_float32_cannot_meet_is_refused_naming_the_finest_change():
    """Twin of test_step.py::test_an_accuracy_float32_cannot_meet_is_refused_naming_the_finest_change:
    a horizon of one coarse step keeps the ladder to its last two rungs (0.00625 and 0.003125 s,
    the steps no longer than t_final), so the pilot runs 4 times instead of 12. float32 rounds
    the position errors by about 3e-7 m at every step, above 1e-9: refused, naming the finest
    step and its change and float64 as a way out."""
    with pytest.raises(InvalidInput) as exc:
        step.choose_step(spec_mod.parse(tomllib.loads(ONE_STEP)))
    msg = str(exc.value)
    assert "no step down to 0.003125 s meets it" in msg and "dtype = 'float64'" in msg and "\n" not in msg
    change = float(msg.split("the position errors by ")[1].split(" m")[0])
    assert 1e-9 < change < 1e-5  # float32's rounding, not a wrong model


def test_the_same_accuracy_in_float64_is_met():
    """The refusal above is float32's, not every spec's: in float64 the coarsest rung meets 1e-9."""
    as64 = ONE_STEP.replace("[sim]\n", '[sim]\ndtype = "float64"\n')
    chosen, evidence = step.choose_step(spec_mod.parse(tomllib.loads(as64)))
    assert chosen.sim.dt == evidence["dt"] == 0.00625 and evidence["trials"][-1]["max_change_m"] <= 1e-9


def test_twin_gradients_of_the_peak_force_and_the_integrated_error_match_finite_differences():
    """Twin of test_falsify.py::test_gradients_through_the_simulation_match_finite_differences's
    slow cases (peak_F_u, iae_pos; only tail_pos_err runs by default): the gradient through the
    simulation against central differences, both metrics from one compiled function over a 3 s
    horizon (the transient, where the peak force and most of the integrated error are)."""
    import jax
    import jax.numpy as jnp

    from auvjax.studies import falsify

    c = falsify.SearchConfig(t_final=3.0, tail=1.0)
    system = falsify.specialised(c)

    def f(t):
        m = falsify.simulate_metrics(falsify.decode(t, c), c, system)
        return jnp.stack([m.peak_F_u, m.iae_pos])

    theta = jnp.array([0.3, -0.2, 0.5, 0.1, -0.4, 0.2, 0.7, 1.0])
    g = np.asarray(jax.jit(jax.jacrev(f))(theta))
    eps = 1e-6
    steps = eps * np.eye(len(theta))
    values = np.asarray(jax.jit(jax.vmap(f))(jnp.concatenate([theta + steps, theta - steps])))
    fd = ((values[: len(theta)] - values[len(theta) :]) / (2 * eps)).T
    for name, gi, fdi in zip(("peak_F_u", "iae_pos"), g, fd, strict=True):
        assert np.abs(fdi).max() > 1e-2, name  # the inputs move the metric
        np.testing.assert_allclose(gi, fdi, rtol=1e-5, atol=1e-7 * np.abs(fdi).max(), err_msg=name)


@pytest.mark.parametrize(
    "stress",
    [STRESSORS[2], STRESSORS[4]],
    ids=["estimate", "noise"],
)
def test_twin_the_generic_system_gives_the_fast_kernels_metrics_under_a_current_estimate_and_noise(stress):
    """Twin of test_systems.py::test_generic_system_gives_the_fast_kernels_metrics_in_float64's slow
    cases (a wrong current estimate, sensor noise): the 12-state System with the paper's law and
    the fast error kernel, two discretisations of one ODE, agree to 1e-8 (1e-7 with noise, the
    same draws in both) and, deterministic, their difference falls with order 4 in dt (a quarter
    of the step: 256x at order 4; > 50 asked, measured 264); six of its cases over 5 s, on the
    light kernels."""
    rng = np.random.default_rng(1)
    n = 24
    cases = pd.DataFrame(
        {
            "x0": rng.uniform(-4, 10, n),
            "y0": rng.uniform(-2, 12, n),
            "psi0": rng.uniform(-3, 3, n),
            "V_C": rng.uniform(0, 1, n),
            "beta_C": rng.uniform(0, 6, n),
            "k1": rng.uniform(0.5, 2, n),
        }
    )[:6]
    one = executors.Local(kernels.local_devices()[:1], light=True)
    stochastic = "noise_pos" in stress
    diffs = []
    for dt in (0.0025,) if stochastic else (0.01, 0.0025):
        sim = config.SimConfig(t_final=5.0, dt=dt, dtype="float64", tail=2.5)
        fast, _ = engine.run(cases, stress, sim, PAPER, executor=one)
        gen, _ = engine.run(cases, stress, sim, GENERIC, executor=one)
        assert (fast["status"] == gen["status"]).all()
        assert (fast["settling_time"] == gen["settling_time"]).all()
        diffs.append(rel_diff(fast, gen))
    assert diffs[-1] < (1e-7 if stochastic else 1e-8)
    if not stochastic:
        assert diffs[0] / diffs[1] > 50


def test_twin_the_checks_gradient_search_tests_the_bound_on_the_cases_it_finds(monkeypatch):
    """Twin of test_falsify.py::test_check_with_gradient_search_tests_the_bound_on_the_worst_cases_found
    (which runs a 120 s check and a 16-restart search): check.gradient_search's own logic, with
    the search (tested against known worst cases in test_falsify.py) replaced by one that reports
    a planted worst case. It searches the judged gain set whose tail error came closest to its
    Lyapunov bound (not a current-free or undecided one, whatever their ratio), holds that row's
    gains and r_d fixed, and judges the case found against the Lyapunov bound at the found
    current: above bound + tol_zero it is a counterexample, found by the gradient search; below,
    none, and the ratio is reported."""
    from auvjax import Gains
    from auvjax.studies import check, falsify
    from auvjax.systems import theorem

    gains = [Gains.tied(k1=k1, k3=k3, k4=2.0) for k1, k3 in ((0.6, 1.0), (1.2, 3.0), (0.9, 2.0), (1.5, 0.5))]
    table = pd.DataFrame([g._asdict() for g in gains]).assign(
        r_d=[0.3, 0.4, 0.5, 0.35],
        V_C=[0.0, 0.3, 0.3, 0.3],  # row 0: no current (the bound claim is not judged there)
        decided=[True, True, False, True],  # row 2: undecided
        covers_period=True,
    )
    table["lyapunov_bound"] = theorem.lyapunov_bound(
        Gains(*(table[k] for k in Gains._fields)), table["r_d"], 0.3
    )
    table["tail_pos_err"] = table["lyapunov_bound"] * [5.0, 0.5, 9.0, 0.2]  # judged: rows 1 (0.5), 3
    cfg = check.CheckConfig(samples=4)
    want = theorem.lyapunov_bound(gains[1], 0.4, 0.45)
    for found, counter in ((1.2 * want, True), (0.9 * want, False)):
        searched = []

        def search(scfg, system=None, found=found, searched=searched):
            searched.append(dict(scfg.fixed))
            case = {**dict(scfg.fixed), "V_C": 0.45, "beta_C": 1.0}
            return {"gradient": {"best": found, "inputs": case}, "random": {"best": 0.0, "inputs": case}}

        monkeypatch.setattr(falsify, "search", search)
        report = check.gradient_search({"counterexamples": []}, table, cfg, top=1, budget=48)
        assert len(searched) == 1 and searched[0]["r_d"] == 0.4
        assert {k: searched[0][k] for k in Gains._fields} == pytest.approx(gains[1]._asdict(), rel=1e-12)
        gs = report["gradient_search"]
        assert gs["gain_sets"] == 1 and gs["max_tail_over_lyapunov_bound"] == pytest.approx(found / want)
        assert gs["cases"][0]["lyapunov_bound"] == pytest.approx(want, rel=1e-12)
        if counter:
            (c,) = report["counterexamples"]
            assert c["failed"] == ["within_lyapunov_bound"] and c["found_by"] == "gradient search"
        else:
            assert report["counterexamples"] == []


def test_twin_a_stressed_worst_case_reproduces_in_the_engine_and_the_twelve_state_loop():
    """Twin of test_falsify.py::test_stressor_search_reproduces_in_the_engine_and_the_twelve_state_loop
    without the search (its gradient with twenty searched inputs takes 20 s to compile): a point
    of the stressor search's space (model error, a current estimate), reported as the search
    reports its best (falsify._inputs, with gains and r_d held fixed off the defaults), the value
    the search ascends there; the reproducer's engine run gives that value, and the 12-state
    System's trajectory's tail its maximum."""
    import jax
    import jax.numpy as jnp

    from auvjax import TwelveState
    from auvjax.studies import falsify
    from auvjax.systems import yang_li

    fixed = (("k1", 1.5), ("k2", 1.5 * 50.0 / 31.43), ("k3", 2.0), ("k4", 1.5), ("r_d", 0.3))
    cfg = falsify.SearchConfig(
        t_final=4.0,
        tail=1.0,
        dt=0.005,
        fixed=fixed,
        search=(*falsify.BOXED, "V_C", "beta_C", *falsify.STRESSOR_SEARCH),
    )
    theta = jnp.asarray(np.random.default_rng(5).normal(0, 1, len(cfg.search)))
    value = float(jax.jit(lambda t: falsify.objective(t, cfg))(theta))
    inputs = falsify._inputs(np.asarray(theta), cfg)
    assert {"m11_factor", "V_C_hat", "beta_C_hat"} <= set(inputs) and inputs["k1"] == 1.5
    result = {"gradient": {"best": value, "inputs": inputs}, "random": {"best": -np.inf, "inputs": None}}
    worst = falsify.reproducer(result, cfg)
    assert worst["found_by"] == "gradient" and worst["status"] == "ok"
    assert worst["metrics"]["tail_pos_err"] == pytest.approx(value, rel=1e-6)  # the engine agrees
    df = falsify.trajectory(worst["inputs"], cfg, TwelveState(yang_li.CONTROLLER), save_every=1)
    pos = np.hypot(df["x_e"], df["y_e"]).to_numpy()
    assert pos[-round(1.0 / 0.005) - 1 :].max() == pytest.approx(value, rel=1e-3)  # and the 12-state loop


class Killed(BaseException):
    """The run stopped between two chunks (a BaseException: no handler of the sweep's catches it)."""


def test_twin_resume_after_an_interruption_reuses_every_finished_chunk_and_equals_an_uninterrupted_run(
    tmp_path, monkeypatch
):
    """Twin of test_sweep.py::test_resume_after_a_kill_equals_an_uninterrupted_run (a SIGKILLed
    256-chunk CLI sweep), in this process on its spec at 256 cases over 2 s: the run stops after
    its third chunk is written; the same sweep into that folder is refused without resume, naming
    it, and resumed reuses exactly the chunks that were written and gives the uninterrupted run's
    table. (A real kill, a stale lock and damaged chunks: test_safety.py's default test.)"""
    from auvjax.sim import store as store_mod
    from auvjax.studies import sweep

    text = KILL_SPEC.replace("t_final = 30.0", "t_final = 2.0").replace("dt = 0.01", "dt = 0.02")
    spec = spec_mod.parse(
        tomllib.loads(text.replace("linspace = [0.0, 1.0, 64]", "linspace = [0.0, 1.0, 4]"))
    )
    same = {"chunk": 16, "progress": False, "devices": kernels.local_devices()[:1]}
    write = store_mod.ChunkStore.write
    written = []

    def stop_after_three(self, i, df):
        if len(written) == 3:
            raise Killed
        write(self, i, df)
        written.append(i)

    out = tmp_path / "killed"
    with monkeypatch.context() as m:
        m.setattr(store_mod.ChunkStore, "write", stop_after_three)
        with pytest.raises(Killed):
            sweep.run_sweep(spec, out, **same)
    assert not (out / "results.parquet").exists()
    assert len(list((out / "results").glob("part-*.parquet"))) == 3 < spec.n_cases // 16
    with pytest.raises(InvalidInput, match="3 finished chunk\\(s\\) of an unfinished run; pass resume"):
        sweep.run_sweep(spec, out, **same)
    meta = sweep.run_sweep(spec, out, resume=True, **same)
    assert meta["chunks_resumed"] == 3  # every finished chunk reused, none lost
    sweep.run_sweep(spec, tmp_path / "clean", **same)
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "results.parquet"), pd.read_parquet(tmp_path / "clean" / "results.parquet")
    )


def test_twin_falsify_searches_the_vehicle_its_flags_give(tmp_path, monkeypatch, capsys):
    """Twin of test_cli_vehicle.py::test_studies_run_the_given_vehicle_and_name_it[falsify] (a
    48-simulation search in a subprocess): the command, run in this process up to its search
    (conftest.stop_before_computing), hands the search the vehicle, u_d and r_d of its flags and
    the paper's gains with k2 tied for that vehicle (10), not the paper's vehicle."""
    from conftest import Ran, stop_before_computing
    from test_cli_vehicle import FLAGS, REMUS

    from auvjax import cli
    from auvjax.studies import falsify

    searched = []

    def search(cfg, system=None):
        searched.append(cfg)
        raise Ran

    stop_before_computing(monkeypatch, tmp_path)
    monkeypatch.setattr(falsify, "search", search)
    with pytest.raises(Ran):
        cli.main(["falsify", "--rd", "0.2", "--budget", "48", "--restarts", "8", *FLAGS, "--out", "o"])
    (cfg,) = searched
    fixed = dict(cfg.fixed)
    assert {k: fixed[k] for k in REMUS} == REMUS and fixed["u_d"] == 1.5 and fixed["r_d"] == 0.2
    assert (fixed["k1"], fixed["k3"], fixed["k4"]) == (1.0, 3.0, 2.0)
    assert fixed["k2"] == pytest.approx(REMUS["m11"] / REMUS["m22"], rel=1e-12)
    assert (cfg.budget, cfg.restarts) == (48, 8)


def test_twin_any_case_of_a_stressed_sweep_can_be_rerun(tmp_path):
    """Twin of test_cli_vehicle.py::test_any_case_of_a_stressed_sweep_can_be_rerun_and_drawn (a CLI
    sweep and two CLI re-runs with their figures), in this process over 4 s: one case of each
    controller of a float32 sweep under saturation, a wrong current estimate, heading noise and a
    Gauss-Markov current, re-run by the trajectory study with its draw keys, gives back its row:
    the peak surge force (within the limit) and the final position error."""
    from test_cli_vehicle import STRESSED

    from auvjax.studies import sweep, trajectory

    text = STRESSED.replace("t_final = 10.0", "t_final = 4.0").replace("tail = 5.0", "tail = 2.0")
    # no trajectories saved by the sweep (the re-run is what is tested): two compilations fewer
    spec = spec_mod.parse(tomllib.loads(text.replace("trajectories = [1]\n", "worst_trajectories = 0\n")))
    sweep.run_sweep(spec, tmp_path / "sw", progress=False, devices=kernels.local_devices()[:1])
    table = pd.read_parquet(tmp_path / "sw" / "results.parquet")
    series = trajectory.run_cases(spec, [1, 6], every=1)
    assert table["controller"].iloc[1] != table["controller"].iloc[6]
    for c, ts in series.items():
        row = table.iloc[c]
        assert row["peak_F_u"] <= 350.0
        # a float32 sweep: other compiled shapes round differently, to about 1e-6 relative
        assert np.abs(ts["F_u"]).max() == pytest.approx(row["peak_F_u"], rel=2e-5)
        assert np.hypot(ts["x_e"], ts["y_e"]).iloc[-1] == pytest.approx(row["final_pos_err"], rel=2e-5)


#: tests/test_distributed.py's user law, in a module of another name (the two may share a process).
BLIND_LAW = """
from auvjax import Current, Gains, Params
from auvjax.systems.yang_li import control as paper_control


def control(y, model, *, k1=1.0, k3=3.0, k4=2.0):
    gains = Gains(k1, k1 * model.vehicle.m11 / model.vehicle.m22, k3, k4)
    return paper_control(y, Params(model.vehicle, gains, Current(0.0, 0.0)))
"""

#: A worker's part, in a fresh process: unpickle the engine's arguments, run them, pickle the rows.
WORKER = """
import sys, cloudpickle
from auvjax.sim import engine
system, cases, base, sim = cloudpickle.loads(sys.stdin.buffer.read())
sys.stdout.buffer.write(cloudpickle.dumps(engine.run(cases, base, sim, system)[0]))
"""


def test_twin_a_users_controller_file_travels_by_value_to_a_process_that_cannot_import_it(tmp_path):
    """Twin of test_distributed.py::test_a_users_controller_file_runs_on_workers_that_cannot_import_it
    without a cluster: what the Dask executor ships (executors._ship_user_modules registers the
    modules imported from the user's files with cloudpickle by value) is unpickled and run in a
    fresh process in another folder, which cannot import the user's module, and gives the rows
    computed here."""
    import subprocess
    import sys

    import cloudpickle

    from auvjax.sim import executors

    folder, elsewhere = tmp_path / "spec", tmp_path / "elsewhere"
    folder.mkdir()
    elsewhere.mkdir()
    (folder / "bite_blind_law.py").write_text(BLIND_LAW)
    text = (
        '[system]\ncontroller = "bite_blind_law:control"\n'
        "[sim]\nt_final = 2.0\ndt = 0.02\nguard_samples = 0\nworst_trajectories = 0\n"
        "[grid]\nV_C = { values = [0.0, 0.5] }\nk1 = { values = [0.8, 1.2] }\n"
    )
    spec = spec_mod.parse(tomllib.loads(text), text=text, base_dir=folder)
    system, cases = spec.engine_system(), spec_mod.cases(spec)
    here, _ = engine.run(cases, spec.base, spec.sim, system)
    executors._ship_user_modules()
    payload = cloudpickle.dumps((system, cases, spec.base, spec.sim))
    env = {k: v for k, v in __import__("os").environ.items() if k != "PYTHONPATH"}
    blind = subprocess.run(
        [sys.executable, "-c", "import bite_blind_law"], cwd=elsewhere, capture_output=True, env=env
    )
    assert blind.returncode != 0 and b"No module named 'bite_blind_law'" in blind.stderr
    remote = subprocess.run(
        [sys.executable, "-c", WORKER],
        input=payload,
        cwd=elsewhere,
        capture_output=True,
        env=env,
        timeout=120,
    )
    assert remote.returncode == 0, remote.stderr.decode()[-2000:]
    pd.testing.assert_frame_equal(cloudpickle.loads(remote.stdout), here)


def test_twin_a_sweep_on_a_dask_scheduler_equals_the_local_sweep(tmp_path):
    """Twin of test_distributed.py::test_sweep_cli_on_a_cluster (a CLI sweep against a scheduler
    and two worker processes): the same spec run by run_sweep with ``scheduler`` the address of a
    scheduler whose workers are threads of this process (nothing to start or import), its chunks
    computed as Dask tasks, equals the local sweep's table."""
    from conftest import require_module

    distributed = require_module("distributed", "pip install 'auvjax[distributed]'")
    from auvjax.studies import sweep

    text = (
        "[sim]\nt_final = 5.0\ndt = 0.02\nguard_samples = 0\nworst_trajectories = 0\n"
        "[grid]\nV_C = { linspace = [0.0, 1.0, 5] }\n"
        "[random]\nsamples = 20\nseed = 2\nx0 = { uniform = [-2.0, 2.0] }\n"
    )
    spec = spec_mod.parse(tomllib.loads(text), text=text)
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=False,
        protocol="tcp://",
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        meta = sweep.run_sweep(
            spec, tmp_path / "c", chunk=16, progress=False, scheduler=cluster.scheduler_address
        )
    assert any("dask worker" in d for d in meta["devices"]), meta["devices"]
    sweep.run_sweep(spec, tmp_path / "l", chunk=16, progress=False)
    pd.testing.assert_frame_equal(
        pd.read_parquet(tmp_path / "c" / "results.parquet"),
        pd.read_parquet(tmp_path / "l" / "results.parquet"),
    )
