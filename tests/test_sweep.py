"""Sweep specs: parsing, refusal of bad specs (also by fuzzing), cases, and the sweep CLI end to end."""

import json
import math
import signal
import subprocess
import sys
import time
import tomllib

import numpy as np
import pandas as pd
import pytest
from conftest import auvjax_together
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from auvjax.studies import spec as sweep
from auvjax.studies import table
from auvjax.systems.schema import InvalidInput

GOOD = """
name = "tiny"
[sim]
t_final = 4.0
dt = 0.02
tail = 1.0
worst_trajectories = 0
[base]
V_C = 0.3
[grid]
k1 = { linspace = [0.5, 2.0, 3] }
beta_C = { values = [0.0, 1.5] }
[random]
samples = 4
seed = 3
x0 = { uniform = [-2.0, 2.0] }
psi0 = { normal = [0.0, 0.5] }
[[plot]]
kind = "heatmap"
x = "k1"
y = "beta_C"
metric = "tail_pos_err"
reduce = "quantile"
q = 0.5
[[plot]]
kind = "line"
x = "k1"
metric = "success"
reduce = "mean"
"""


def parse(text):
    return sweep.parse(tomllib.loads(text), text=text)


def test_cases_are_the_grid_product_times_samples():
    spec = parse(GOOD)
    cases = sweep.cases(spec)
    assert spec.n_cases == len(cases) == 3 * 2 * 4
    assert list(cases.columns) == ["k1", "beta_C", "x0", "psi0"]
    # last grid axis varies fastest, samples innermost
    np.testing.assert_array_equal(cases["k1"][:8], [0.5] * 8)
    np.testing.assert_array_equal(cases["beta_C"][:8], [0.0] * 4 + [1.5] * 4)
    assert cases["x0"].between(-2, 2).all()
    pd.testing.assert_frame_equal(cases, sweep.cases(parse(GOOD)))  # same seed, same cases
    other = sweep.cases(parse(GOOD.replace("seed = 3", "seed = 4")))
    assert not np.allclose(other["x0"], cases["x0"])


BAD = [
    ("[sim]\ndtt = 0.1", "unknown key [sim].dtt"),
    ("speed = 1", "unknown key speed"),
    ("[grid]\nspeed = { values = [1.0] }", "unknown input [grid].speed"),
    ("[base]\nVC = 1.0", "unknown input [base].VC"),
    ("[random]\nsamples = 2\nxo = { uniform = [0.0, 1.0] }", "unknown input [random].xo"),
    ("[grid]\nV_C = { linspace = [0.0, 1.0, 0] }", "range is empty"),
    ("[grid]\nV_C = { values = [] }", "values is empty"),
    ("[grid]\nV_C = { linspace = [0.0, 1.0] }", "must be [start, stop, n]"),
    ("[grid]\nV_C = { range = [0.0, 1.0, 3] }", "exactly one of"),
    ("[random]\nsamples = 2\nx0 = { uniform = [1.0, 1.0] }", "low < high"),
    ("[random]\nsamples = 2\nx0 = { normal = [1.0, -1.0] }", "std >= 0"),
    ("[sim]\ndt = 0.0", "[sim].dt must be a positive"),
    ("[sim]\ndt = -0.01", "[sim].dt must be a positive"),
    ("[sim]\nt_final = 1.0\ndt = 2.0", "must not exceed"),
    ("[sim]\ndtype = 'float16'", "[sim].dtype must be one of"),
    ("[sim]\ndt = 'fast'", "[sim].dt must be a finite number"),
    ("[base]\nr_d = 0.0", "r_d must be > 0"),
    ("[grid]\nr_d = { values = [0.4, -0.1] }", "r_d must be > 0"),
    ("[random]\nsamples = 50\nr_d = { normal = [0.1, 1.0] }", "r_d must be > 0"),
    ("[base]\nV_C = 0.1\n[grid]\nV_C = { values = [0.2] }", "set in both [base] and [grid]"),
    ("[[plot]]\nkind = 'heatmap'\nx = 'V_C'\ny = 'k1'\nmetric = 'tail_pos_err'", "must be a [grid] axis"),
    (
        "[grid]\nk1 = { values = [1.0] }\n[[plot]]\nkind = 'line'\nx = 'k1'\nmetric = 'speed'",
        "metric must be one of",
    ),
    (
        "[grid]\nk1 = { values = [1.0] }\n[[plot]]\nkind = 'line'\nx = 'k1'\n"
        "metric = 'energy'\nreduce = 'quantile'",
        "needs q in [0, 1]",
    ),
    ("[random]\nsamples = 0", "samples must be >= 1"),
    ("[sim]\ntrajectories = [5]", "case indices in [0, 1)"),
    ("[base]\nnoise_pos = -1.0", "noise_pos must be >= 0"),
]


@pytest.mark.parametrize(("text", "message"), BAD, ids=[m for _, m in BAD])
def test_bad_specs_are_refused_with_the_key_named(text, message):
    with pytest.raises(InvalidInput) as exc:
        parse(text)
    assert message in str(exc.value)
    assert "\n" not in str(exc.value)


def test_malformed_toml_and_missing_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[sim\ndt = 1")
    with pytest.raises(InvalidInput, match="not valid TOML"):
        sweep.load(bad)
    with pytest.raises(InvalidInput, match="cannot read spec"):
        sweep.load(tmp_path / "missing.toml")


values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-10, 10),
    st.text(max_size=4),
    st.booleans(),
    st.lists(st.floats(-10, 10), max_size=4),
)
ranges = st.one_of(
    st.fixed_dictionaries({"linspace": st.lists(values, max_size=4)}),
    st.fixed_dictionaries(
        {"logspace": st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.integers(-1, 3)).map(list)}
    ),
    st.fixed_dictionaries({"values": st.lists(st.floats(allow_nan=True), max_size=3)}),
    values,
)
draws = st.one_of(
    st.fixed_dictionaries({"uniform": st.lists(values, max_size=3)}),
    st.fixed_dictionaries({"normal": st.tuples(st.floats(-1, 1), st.floats(-1, 1)).map(list)}),
    values,
)
names = st.sampled_from(["r_d", "V_C", "x0", "k1", "m22", "dt", "nope"])
specs = st.fixed_dictionaries(
    {
        "sim": st.dictionaries(
            st.sampled_from(["t_final", "dt", "tail", "dtype", "settle_tol", "diverge", "bogus"]),
            values,
            max_size=4,
        ),
        "base": st.dictionaries(names, values, max_size=2),
        "grid": st.dictionaries(names, ranges, max_size=2),
        "random": st.dictionaries(names, draws, max_size=2).map(lambda d: {"samples": 3, **d}),
    }
)


# derandomize: the same examples on every run, so that CI is deterministic; widen max_examples
# (or drop derandomize) locally to search further
@settings(max_examples=600, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(specs)
def test_fuzzed_specs_are_either_valid_or_refused_cleanly(data):
    try:
        spec = sweep.parse(data)
    except InvalidInput as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    # whatever was accepted can be simulated: positive finite step inside the horizon, valid inputs
    n, dt, n_tail = spec.sim.steps
    assert 0 < dt <= spec.sim.t_final and n >= 1 and 0 <= n_tail <= n
    cases = sweep.cases(spec)
    assert len(cases) == spec.n_cases >= 1
    if "r_d" in cases:
        assert (cases["r_d"] > 0).all()
    assert np.isfinite(cases.to_numpy()).all()
    assert math.isfinite(spec.sim.t_final)


def cli(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "auvjax", *args], capture_output=True, text=True, timeout=timeout
    )


def test_sweep_cli_writes_table_metadata_spec_and_figures(tmp_path):
    spec_path = tmp_path / "tiny.toml"
    spec_path.write_text(GOOD)
    out = tmp_path / "out"
    res = cli("sweep", str(spec_path), "--out", str(out), "--devices", "2", "--chunk", "8")
    assert res.returncode == 0, res.stderr
    table = pd.read_parquet(out / "results.parquet")
    assert len(table) == 24 and table["case"].tolist() == list(range(24))
    for col in ("k1", "k2", "beta_C", "x0", "psi0", "final_pos_err", "tail_pos_err", "status", "success"):
        assert col in table, col
    np.testing.assert_allclose(table["k2"], table["k1"] * 50 / 31.43)  # tied to k1 by default
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["n_cases"] == 24 and meta["dtype"] == "float32" and len(meta["devices"]) == 2
    assert meta["traj_steps_per_s"] > 0 and meta["versions"]["jax"]
    assert set(meta["accuracy_guard"]["max_abs_change"]) >= {"tail_pos_err", "peak_F_u"}
    assert (out / "spec.toml").read_text() == GOOD
    assert sorted(p.name for p in out.glob("*.png")) == [
        "heatmap_tail_pos_err_quantile_k1_beta_C.png",
        "line_success_mean_k1.png",
    ]
    summary = pd.read_csv(out / "heatmap_tail_pos_err_quantile_k1_beta_C.csv")
    assert len(summary) == 6
    assert not (out / "results").exists()


BAD_ARGS = [
    (["sweep", "missing.toml"], "cannot read spec"),
    (["sweep", "SPEC", "--devices", "0"], "--devices must be >= 1"),
    (["sweep", "SPEC", "--devices", "two"], "invalid int value"),
    (["sweep", "SPEC", "--chunk", "0"], "--chunk must be >= 1"),
    (["sweep", "SPEC", "--resume", "--overwrite"], "exclude each other"),
    (["sweep", "BAD"], "unknown key [sim].dtt"),
]


@pytest.fixture(scope="module")
def refused(tmp_path_factory):
    """Each command of BAD_ARGS, all run at once (conftest.auvjax_together), each in a folder of its
    own with the good and the bad spec: its arguments -> its result."""
    commands = []
    for args, _ in BAD_ARGS:
        d = tmp_path_factory.mktemp("bad")
        (d / "s.toml").write_text(GOOD)
        (d / "b.toml").write_text("[sim]\ndtt = 1.0\n")
        args = [{"SPEC": str(d / "s.toml"), "BAD": str(d / "b.toml")}.get(a, a) for a in args]
        commands.append([*args, "--out", d / "o"])
    results = auvjax_together(commands)
    return {tuple(args): res for (args, _), res in zip(BAD_ARGS, results, strict=True)}


@pytest.mark.parametrize(("args", "message"), BAD_ARGS)
def test_sweep_cli_bad_input_is_one_line_and_exit_code_2(args, message, refused):
    res = refused[tuple(args)]
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in res.stderr


KILL_SPEC = """
name = "killme"
[sim]
t_final = 30.0
dt = 0.01
guard_samples = 0
worst_trajectories = 0
[grid]
V_C = { linspace = [0.0, 1.0, 64] }
[random]
samples = 64
seed = 5
x0 = { uniform = [-3.0, 3.0] }
"""


@pytest.mark.slow
def test_resume_after_a_kill_equals_an_uninterrupted_run(tmp_path):
    spec_path = tmp_path / "k.toml"
    spec_path.write_text(KILL_SPEC)
    out = tmp_path / "killed"
    args = [sys.executable, "-m", "auvjax", "sweep", str(spec_path), "--out", str(out), "--chunk", "16"]
    proc = subprocess.Popen([*args, "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(list((out / "results").glob("part-*.parquet"))) < 5:
        assert proc.poll() is None, "the sweep ended before it could be killed"
        assert time.monotonic() < deadline
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / "results.parquet").exists()
    kept = len(list((out / "results").glob("part-*.parquet")))
    assert 5 <= kept < 256

    refused = cli("sweep", str(spec_path), "--out", str(out), "--chunk", "16")
    assert refused.returncode == 2 and "--resume" in refused.stderr
    resumed = cli("sweep", str(spec_path), "--out", str(out), "--chunk", "16", "--resume", "--no-progress")
    assert resumed.returncode == 0, resumed.stderr
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["chunks_resumed"] == kept  # every finished chunk reused, none lost

    clean = tmp_path / "clean"
    res = cli("sweep", str(spec_path), "--out", str(clean), "--chunk", "16", "--no-progress")
    assert res.returncode == 0, res.stderr
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "results.parquet"), pd.read_parquet(clean / "results.parquet")
    )


def test_found_by_fuzzing_negative_zero_std_and_non_string_dtype():
    spec = parse("[random]\nsamples = 3\nr_d = { normal = [0.4, -0.0] }")
    assert (sweep.cases(spec)["r_d"] == 0.4).all()
    with pytest.raises(InvalidInput, match="dtype must be one of"):
        sweep.parse({"sim": {"dtype": []}})
    with pytest.raises(InvalidInput, match="must be a finite number"):
        sweep.parse({"sim": {"dt": True}})


def test_the_bound_hatching_has_its_one_centimetre_of_slack():
    from auvjax.systems import theorem
    from auvjax.systems.params import Gains

    text = "[grid]\nV_C = { values = [0.0, 0.2] }\nk1 = { values = [1.0, 2.0] }\n[sim]\nt_final = 10.0"
    spec = sweep.parse(tomllib.loads(text))
    cases = sweep.cases(spec)
    # the bound of each case from the theorem module directly (the paper's tied gains, r_d = 0.4)
    expect = [
        float(theorem.lyapunov_bound(Gains.tied(k1), 0.4, v))
        for v, k1 in zip(cases["V_C"], cases["k1"], strict=True)
    ]
    np.testing.assert_allclose(table.nominal_bound(spec, cases), expect, rtol=1e-12)
    assert expect[0] == 0 and min(expect[2:]) > 0.1
    # 5 mm above the bound is within the slack, 15 mm is not; an infinite (diverged) case exceeds
    for excess, hatched in ((0.005, False), (0.015, True), (np.inf, True), (-0.5, False)):
        planted = cases.assign(tail_pos_err=np.asarray(expect) + excess)
        assert table.exceeds_nominal_bound(spec, planted).tolist() == [hatched] * len(cases)


AXES = """
name = "axes"
[sim]
t_final = 2.0
dt = 0.02
tail = 1.0
guard_samples = 0
worst_trajectories = 2
trajectories = [0]
[grid]
r_d = { values = [0.3, 0.4] }
k1 = { values = [1.0, 2.0] }
"""


def test_a_sweep_over_r_d_saves_its_trajectories_and_draws_any_case(tmp_path):
    """Found by a new user: a sweep with r_d as an axis computed everything, then died saving the
    worst cases' trajectories (the reference's heading rate was broadcast to the shape of v_d,
    still one shared scalar while the shapes settle). The reference's heading is psi_d0 + r_d t."""
    from auvjax.studies import trajectory

    (tmp_path / "axes.toml").write_text(AXES)
    res = cli("sweep", str(tmp_path / "axes.toml"), "--out", str(tmp_path / "out"), "--no-progress")
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in (tmp_path / "out" / "trajectories").glob("*.csv")) == [
        "case_0.csv",
        "worst_1.csv",
        "worst_2.csv",
    ]
    spec = parse(AXES)
    series = trajectory.run_cases(spec, range(spec.n_cases))
    rows = sweep.cases(spec)
    for case, df in series.items():
        r_d = rows["r_d"].iloc[case]
        np.testing.assert_allclose(df["psi_d"], np.pi / 6 + r_d * df["t"], atol=1e-5)


@pytest.mark.parametrize("controller", ["yang-li-2016", "ilos", "generic"])
def test_every_input_varied_alone_can_be_drawn(controller):
    """Any input can be a grid axis, so each one, varied alone while the others stay shared
    scalars, must trace through the trajectory kernel (shapes only: no compute)."""
    import jax

    from auvjax.sim import kernels
    from auvjax.sim.config import SimConfig
    from auvjax.systems import registry

    if controller == "generic":
        system = registry.system(registry.CONTROLLERS["yang-li-2016"], kernel="generic")
    else:
        system = registry.system(registry.CONTROLLERS[controller])
    sim = SimConfig(t_final=0.04, dt=0.02, tail=0.02)
    failed = []
    for spec in system.schema.specs:
        d = spec.default if spec.default is not None else 0.2
        values = np.array([100.0, 200.0]) if math.isinf(d) else np.array([d, d + 0.1]) * 1.1 + 0.01
        s, args, static = kernels._trajectory_args(system, {spec.name: values}, sim, 1, None)
        try:
            jax.eval_shape(lambda *a, s=s, st=static: kernels._trajectory_kernel(s, *a, **st), *args)
        except ValueError as exc:
            failed.append(f"{spec.name}: {exc}")
    assert not failed
