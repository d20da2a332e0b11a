"""The batch engine: the error-coordinate closed loop, on-the-fly metrics, batching, sharding, chunks."""

import dataclasses

import jax
import numpy as np
import pandas as pd
import pytest
from conftest import PAPER, random_joint, random_params

from auvjax.sim import config, engine, kernels
from auvjax.sim.integrate import solve
from auvjax.sim.store import ChunkStore
from auvjax.studies import guard, paper
from auvjax.systems import errorsystem
from auvjax.systems.schema import InvalidInput
from auvjax.systems.yang_li import closed_loop, closed_loop_inputs, control

F64 = config.SimConfig(t_final=30.0, tail=10.0, dtype="float64")  # the paper's horizon


def test_error_system_is_the_closed_loop_in_error_coordinates(rng):
    """d/dt of the coordinate map along the 12-state closed loop equals errorsystem.rhs."""
    n = 256
    y, params = random_joint(rng, n), random_params(rng, n)
    phi = lambda y_: errorsystem.initial_state(y_, params)  # noqa: E731
    _, want = jax.jvp(phi, (y,), (closed_loop(y, params),))
    got, F = errorsystem.rhs(phi(y), errorsystem.coeffs(y, params))
    for name, g, w in zip(got._fields, got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-10, atol=1e-10, err_msg=name)
    F_ref = control(y, params)
    np.testing.assert_allclose(F.F_u, F_ref.F_u, rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(F.F_r, F_ref.F_r, rtol=1e-10, atol=1e-9)


def test_engine_metrics_match_the_reproduction():
    table, _ = engine.run(pd.DataFrame(index=range(1)), {}, F64, PAPER)
    summary = paper.summary(paper.timeseries(paper.scenario()))
    row = table.iloc[0]
    for got, want in [
        ("final_pos_err", "final_pos_err"),
        ("tail_pos_err", "tail_pos_err"),
        ("tail_err", "tail_err"),
        ("peak_F_u", "peak_abs_F_u"),
        ("peak_F_r", "peak_abs_F_r"),
    ]:
        assert row[got] == pytest.approx(summary[want], rel=1e-7), got
    assert row["settling_time"] == pytest.approx(summary["settling_time_s"], abs=1e-9)
    assert row["status"] == "ok" and row["success"]


def slow_metrics(y0, params, sim):
    """Metrics from a full saved 12-state trajectory, reduced afterwards in NumPy."""
    n, dt, n_tail = sim.steps
    traj = solve(closed_loop_inputs, y0, params, dt=dt, n_steps=n)
    df = paper.timeseries(traj)
    t = df["t"].to_numpy()
    pos = np.hypot(df["x_e"], df["y_e"]).to_numpy()
    err = np.sqrt((df[["x_e", "y_e", "psi_e", "u_e", "v_e", "r_e"]] ** 2).sum(axis=1)).to_numpy()
    F2 = (df["F_u"] ** 2 + df["F_r"] ** 2).to_numpy()
    settle = paper.settling_time(t, pos, sim.settle_tol)
    if pos[n - n_tail :].max() >= sim.settle_tol:  # not below the tolerance over the whole tail
        settle = None
    return {
        "final_pos_err": pos[-1],
        "tail_pos_err": pos[n - n_tail :].max(),
        "tail_err": err[n - n_tail :].max(),
        "peak_F_u": np.abs(df["F_u"]).max(),
        "peak_F_r": np.abs(df["F_r"]).max(),
        "settling_time": np.inf if settle is None else settle,
        "iae_pos": np.trapezoid(pos, t),
        "energy": np.trapezoid(F2, t),
    }


def test_on_the_fly_metrics_equal_metrics_of_the_saved_trajectory(rng):
    # RK4 on the error coordinates and on the 12 absolute states are different discretisations of
    # one ODE: they agree to O(dt^4), about 1e-8 relative at this step
    sim = config.SimConfig(t_final=12.0, dt=0.01, dtype="float64", tail=4.0, settle_tol=0.3)
    cases = pd.DataFrame(
        {"x0": rng.uniform(-3, 3, 6), "psi0": rng.uniform(-2, 2, 6), "V_C": rng.uniform(0, 0.5, 6)}
    )
    table, _ = engine.run(cases, {"k1": 1.3}, sim, PAPER)
    for i in range(len(cases)):
        y0, params = PAPER.params({"k1": 1.3, **cases.iloc[i].to_dict()})
        want = slow_metrics(y0, params, sim)
        for name, value in want.items():
            assert table.loc[i, name] == pytest.approx(value, rel=1e-7, abs=1e-9), (i, name)


@pytest.fixture(scope="module")
def cases():
    rng = np.random.default_rng(7)
    n = 10
    return pd.DataFrame(
        {
            "x0": rng.uniform(-5, 5, n),
            "y0": rng.uniform(-5, 5, n),
            "psi0": rng.uniform(-3, 3, n),
            "V_C": rng.uniform(0, 1, n),
            "beta_C": rng.uniform(0, 6, n),
            "k1": rng.uniform(0.5, 2, n),
        }
    )


SHORT = config.SimConfig(t_final=5.0, dt=0.02, dtype="float64", tail=2.0)


def assert_same(a: pd.DataFrame, b: pd.DataFrame, rtol=1e-12):
    assert list(a.columns) == list(b.columns) and len(a) == len(b)
    for col in a.columns:
        if not pd.api.types.is_float_dtype(a[col]):
            assert (a[col].to_numpy() == b[col].to_numpy()).all(), col
        else:
            np.testing.assert_allclose(a[col], b[col], rtol=rtol, atol=1e-12, err_msg=col)


def test_batch_equals_a_loop_over_single_cases(cases):
    batch, _ = engine.run(cases, {}, SHORT, PAPER)
    for i in range(len(cases)):
        single, _ = engine.run(cases.iloc[[i]].reset_index(drop=True), {}, SHORT, PAPER, chunk=1)
        single["case"] = i
        assert_same(batch.iloc[[i]].reset_index(drop=True), single)


def test_sharded_equals_unsharded(cases):
    assert len(jax.devices()) == 2
    one, i1 = engine.run(cases, {}, SHORT, PAPER, devices=kernels.local_devices(1))
    two, i2 = engine.run(cases, {}, SHORT, PAPER, devices=kernels.local_devices(2))
    assert len(i1.devices) == 1 and len(i2.devices) == 2
    assert_same(one, two)


def test_chunked_and_padded_equals_one_chunk(cases):
    whole, info = engine.run(cases, {}, SHORT, PAPER, chunk=len(cases))
    chunked, info3 = engine.run(cases, {}, SHORT, PAPER, chunk=4)  # 4 + 4 + 2 padded to 4
    assert info.n_chunks == 1 and info3.n_chunks == 3
    assert_same(whole, chunked)


def test_nothing_recompiles_across_chunks(cases):
    sim = config.SimConfig(t_final=2.0, dt=0.02, dtype="float32", tail=1.0)
    before = kernels.TRACE_COUNT
    engine.run(cases, {}, sim, PAPER, chunk=6)  # a chunk shape no other test uses: one compilation
    assert kernels.TRACE_COUNT - before == 1
    engine.run(cases.iloc[::-1].reset_index(drop=True), {}, sim, PAPER, chunk=6)
    assert kernels.TRACE_COUNT - before == 1


def test_diverged_cases_are_rows_not_exceptions():
    cases = pd.DataFrame({"k3": [3.0, -4.0], "k4": [2.0, -3.0]})  # the second loop is unstable
    table, _ = engine.run(cases, {}, config.SimConfig(t_final=30.0, dt=0.01, dtype="float32"), PAPER)
    assert list(table["status"]) == ["ok", "diverged"]
    assert np.isinf(table.loc[1, "tail_pos_err"]) and not table.loc[1, "success"]


def test_interrupted_run_keeps_its_chunks_and_resumes(cases, tmp_path):
    whole, _ = engine.run(cases, {}, SHORT, PAPER, chunk=2)
    store = ChunkStore(tmp_path, key="k", n_cases=len(cases), chunk=2)
    seen = []

    def interrupt(k):
        seen.append(k)
        if len(seen) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        engine.run(cases, {}, SHORT, PAPER, chunk=2, store=store, progress=interrupt)
    kept = sorted(p.name for p in store.dir.glob("part-*.parquet"))
    assert kept == ["part-000000.parquet", "part-000001.parquet", "part-000002.parquet"]
    with pytest.raises(InvalidInput, match="pass resume=True to finish it"):
        engine.run(cases, {}, SHORT, PAPER, chunk=2, store=store)
    resumed, info = engine.run(cases, {}, SHORT, PAPER, chunk=2, store=store, resume=True)
    assert info.chunks_resumed == 3
    assert_same(whole, resumed)
    with pytest.raises(InvalidInput, match="another sweep"):
        ChunkStore(tmp_path, key="other", n_cases=len(cases), chunk=2).open(resume=True)


@pytest.mark.slow  # tests/test_guard.py keeps the coarse and the agreeing step in the default suite
def test_accuracy_guard_flags_a_coarse_dt(cases):
    coarse = config.SimConfig(t_final=10.0, dt=0.25, dtype="float32", tail=4.0)
    table, _ = engine.run(cases, {}, coarse, PAPER)
    report = guard.accuracy_guard(cases, {}, coarse, table, PAPER, samples=8)
    assert report["warning"] and "too coarse" in report["warning"] and report["exceeds"]
    fine = config.SimConfig(t_final=10.0, dt=0.01, dtype="float64", tail=4.0)
    table, _ = engine.run(cases, {}, fine, PAPER)
    report = guard.accuracy_guard(cases, {}, fine, table, PAPER, samples=8)
    assert report["warning"] is None and report["max_abs_change"]["tail_pos_err"] < 1e-6


@pytest.mark.parametrize(
    ("columns", "message"),
    [
        ({"r_d": np.array([0.4, 0.0])}, "r_d must be > 0"),
        ({"m22": -1.0}, "m22 must be > 0"),
        ({"V_C": -0.1}, "V_C must be >= 0"),
        ({"x0": np.nan}, "x0 must be finite"),
        ({"speed": 1.0}, "unknown input 'speed'"),
    ],
)
def test_bad_inputs_are_refused(columns, message):
    with pytest.raises(InvalidInput, match=message):
        PAPER.schema.validate(columns)


def test_success_is_the_tolerance_held_over_the_whole_tail():
    """A loop under current ends on a bounded orbit; with the tolerance between the orbit's smallest
    and largest error, success must not depend on where the orbit is at t_final (issue 11)."""
    sim = config.SimConfig(t_final=60.0, dt=0.05, dtype="float64", tail=20.0, settle_tol=0.5)
    cases = pd.DataFrame({"V_C": np.full(24, 0.2), "beta_C": np.linspace(0, 2 * np.pi, 24, endpoint=False)})
    table, _ = engine.run(cases, {}, sim, PAPER)
    assert (table["final_pos_err"] < 0.5).any()  # some end inside the tolerance ...
    assert (table["tail_pos_err"] > 0.5).all()  # ... but every orbit leaves it in the tail
    assert not table["success"].any() and np.isinf(table["settling_time"]).all()
    settled = dataclasses.replace(sim, settle_tol=0.7)  # above the orbit: all settle
    table, _ = engine.run(cases, {}, settled, PAPER)
    assert table["success"].all() and (table["settling_time"] <= sim.t_final - sim.tail).all()
    np.testing.assert_array_equal(table["success"], table["tail_pos_err"] < 0.7)


def test_compiling_a_trajectory_ahead_makes_its_run_compile_nothing(cases):
    # a sweep compiles its worst cases' trajectories while its cases run, on stand-in cases
    compiled = []

    def listen(event, duration, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            compiled.append(duration)

    sim = config.SimConfig(t_final=1.3, dt=0.05, dtype="float32", tail=0.5)  # a horizon no other test uses
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        kernels.compile_simulate(PAPER, {c: cases[c].to_numpy()[:3] for c in cases}, sim)
        assert len(compiled) >= 1
        ahead = len(compiled)
        traj = kernels.simulate(PAPER, {c: cases[c].to_numpy()[3:6] for c in cases}, sim)  # as many, others
        assert len(compiled) == ahead
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    assert traj.y.vehicle.x.shape == (27, 3) and traj.y.vehicle.x.dtype == np.float32
