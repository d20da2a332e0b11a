"""The public API and the shapes it promises: the short top-level namespace and the 0.2.0 names kept
as deprecated aliases, one Horizon with each study's defaults, errors that name the parameter and
are worded by who reads them, the one search's box and optimiser, and the command modules' shape."""

import dataclasses
import math
import os
import subprocess
import sys
import warnings

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import auvjax
from auvjax import cli
from auvjax.sim import config, engine, integrate
from auvjax.sim.config import Horizon, SimConfig
from auvjax.studies import certify, check, falsify, search
from auvjax.studies import horizon as horizon_mod
from auvjax.systems import model, tracking, yang_li
from auvjax.systems.schema import InvalidInput, worded


def test_every_public_name_resolves_and_the_studies_import_when_first_used():
    for name in auvjax.__all__:
        assert getattr(auvjax, name) is not None, name
    for name in auvjax.STUDIES:
        assert getattr(auvjax, name).__name__ == f"auvjax.studies.{name}"
    assert auvjax.yang_li is yang_li and auvjax.model is model and auvjax.tracking is tracking
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        auvjax.nope  # noqa: B018


@pytest.mark.parametrize("name", sorted(auvjax._RENAMED))
def test_a_renamed_name_still_works_and_says_where_it_went(name):
    where = auvjax._RENAMED[name]
    with pytest.warns(DeprecationWarning, match=rf"auvjax\.{name} is auvjax\.{where}\.{name} since 0\.3\.0"):
        old = getattr(auvjax, name)
    assert old is getattr(getattr(auvjax, where), name)


def test_the_low_level_integrator_is_solve_and_its_old_name_warns():
    with pytest.warns(DeprecationWarning, match="is auvjax.sim.integrate.solve"):
        assert integrate.simulate is integrate.solve
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert auvjax.simulate is not integrate.solve  # the System-level one, no warning


def test_one_horizon_with_each_studys_default_stated_once():
    assert SimConfig().horizon == horizon_mod.SWEEP == Horizon(36.0, 0.01, 16.0)
    assert check.CheckConfig().horizon == horizon_mod.CHECK == Horizon(120.0, 0.02, 30.0)
    assert falsify.SearchConfig().horizon == horizon_mod.SEARCH == Horizon(40.0, 0.02, 16.0)
    assert certify.CertifyConfig().horizon == horizon_mod.CERTIFY == Horizon(80.0, 0.02, 30.0)
    # the horizon's fields as keywords: a short horizon's unset tail fits it
    short = SimConfig(t_final=5.0)
    short.validate()
    assert short.tail == 5.0 and short.dt == 0.01 and Horizon(5.0).tail == 5.0
    assert SimConfig(t_final=60.0, dt=0.02).horizon == Horizon(60.0, 0.02, 16.0)
    assert check.CheckConfig(t_final=124.0, tail=34.0).horizon == Horizon(124.0, 0.02, 34.0)
    assert dataclasses.replace(SimConfig(), dt=0.05).horizon == Horizon(36.0, 0.05, 16.0)
    assert SimConfig(Horizon(10.0, 0.1, 2.0), "float64").steps == (100, 0.1, 20)


@pytest.mark.parametrize(
    "cfg",
    [SimConfig(t_final=12.0, dtype="float64"), check.CheckConfig(samples=7), falsify.SearchConfig(budget=99)],
    ids=["sim", "check", "falsify"],
)
def test_a_configs_flat_dict_rebuilds_it(cfg):
    d = cfg.to_dict()
    assert {"t_final", "dt", "tail"} <= set(d) and "horizon" not in d
    assert type(cfg).from_dict(d) == cfg == type(cfg)(**d)


def test_an_error_names_its_parameter_and_is_worded_by_who_reads_it():
    cases = pd.DataFrame({"V_C": [0.1]})
    with pytest.raises(InvalidInput) as exc:
        engine.run(cases, {}, SimConfig(t_final=1.0), auvjax.paper(), chunk=0)
    assert str(exc.value) == "chunk must be >= 1, got 0" and exc.value.key == "chunk"
    assert str(exc.value.named(lambda n: "--" + n)) == "--chunk must be >= 1, got 0"
    with pytest.raises(InvalidInput) as exc:
        SimConfig(t_final=1.0, dt=2.0).validate()
    assert str(exc.value) == "dt (2.0) must not exceed t_final (1.0)"
    assert (
        str(exc.value.named(lambda n: f"[sim].{n}")) == "[sim].dt (2.0) must not exceed [sim].t_final (1.0)"
    )
    # braces that are not a parameter (a TOML inline table) are left as they are
    assert worded("{x} must be {values = [...]}", str.upper) == "X must be {values = [...]}"
    # a switch reads as the library writes it, a flag on the command line
    err = InvalidInput("pass {resume} or {overwrite}", names=("resume",), spelled={"resume": "resume=True"})
    assert str(err) == "pass resume=True or overwrite"
    assert (
        str(err.named({"resume": "--resume", "overwrite": "--overwrite"}.get))
        == "pass --resume or --overwrite"
    )


def test_the_command_line_writes_a_studys_parameter_as_its_flag(capsys):
    assert cli.main(["--no-compile-cache", "iss", "--rd", "0"]) == 2
    assert capsys.readouterr().err.startswith("auvjax: error: --rd must be")
    assert cli.main(["--no-compile-cache", "certify", "--psi-box", "4"]) == 2
    assert "--psi-box must be <= pi" in capsys.readouterr().err


def test_every_command_is_a_module_with_its_parser_and_its_run():
    parser = cli.build_parser()
    names = set(parser._subparsers._group_actions[0].choices)
    assert names == {c.NAME for c in cli.COMMANDS}
    for command in cli.COMMANDS:
        assert command.__name__ == f"auvjax.cli.{command.NAME}" and callable(command.run)


def test_a_box_maps_free_parameters_both_ways():
    unit = search.Box(
        ("a", "b", "c", "d"),
        (0.1, -1.0, 0.0, 2.0),
        (10.0, 1.0, 1.0, 2.0),
        ("log", "linear", "periodic", "linear"),
    )
    values = {
        "a": np.array([0.2, 5.0]),
        "b": np.array([-0.5, 0.9]),
        "c": np.array([0.25, 0.75]),
        "d": np.array([2.0, 2.0]),
    }
    u = unit.encode(values)
    back = unit.decode(jnp.asarray(u))
    for k, v in values.items():
        np.testing.assert_allclose(np.asarray(back[k]), v, rtol=1e-12)
    # a step past the box is projected back; a periodic axis wraps; a point-box stays put
    moved = np.asarray(unit.project(jnp.asarray(u) + np.array([2.0, -3.0, 0.5, 0.3])))
    assert moved[:, 0].tolist() == [1.0, 1.0] and moved[:, 1].tolist() == [0.0, 0.0]
    np.testing.assert_allclose(moved[:, 2], [0.75, 0.25])
    assert np.asarray(unit.decode(jnp.asarray(moved))["d"]).tolist() == [2.0, 2.0]
    logit = search.Box(("x", "beta"), (0.0, 0.0), (4.0, 2 * math.pi), ("linear", "periodic"), free="logit")
    t = logit.encode({"x": np.array([1.0, 3.0]), "beta": np.array([0.5, 7.0])})
    got = logit.decode(t)
    np.testing.assert_allclose(np.asarray(got["x"]), [1.0, 3.0], rtol=1e-9)
    assert np.asarray(got["beta"]).tolist() == [0.5, 7.0]  # a direction is its own parameter
    points = logit.sample(np.random.default_rng(0), 1000)
    assert points[:, 0].min() > 0 and points[:, 0].max() < 4 and points[:, 1].max() < 2 * math.pi


def test_adam_finds_a_known_minimum_inside_the_box_and_stops_at_its_face():
    """f(u) = sum (u - c)^2 with c inside, and one coordinate's c outside: the search ends at c
    and on the face, from every restart; a restart whose value is not finite starts again from
    its best without moving."""
    import jax

    c = jnp.asarray([0.3, 1.4])
    box = search.Box(("p", "q"), (0.0, 0.0), (1.0, 1.0))
    value_and_grad = jax.jit(jax.vmap(jax.value_and_grad(lambda u: jnp.sum((u - c) ** 2))))
    starts = np.random.default_rng(1).uniform(0.1, 0.9, (5, 2))
    found = search.adam(value_and_grad, starts, steps=400, lr=0.05, project=box.project)
    np.testing.assert_allclose(found.best_u, np.tile([0.3, 1.0], (5, 1)), atol=2e-3)
    assert found.trace == sorted(found.trace, reverse=True) and found.best.min() == pytest.approx(
        0.16, abs=1e-5
    )

    def poisoned(u):
        v, g = value_and_grad(u)
        return v.at[0].set(jnp.nan), g.at[0].set(jnp.nan)

    kept = search.adam(poisoned, starts, steps=3, lr=0.05, project=box.project, restart_failed=True)
    assert (
        kept.best[0] == np.inf and np.array_equal(kept.u[0], starts[0]) and np.isfinite(kept.best[1:]).all()
    )
    # the baseline's forward passes: padding to one batch changes no value
    grid = box.cell_centres(7)
    f = jax.jit(jax.vmap(lambda u: jnp.sum((u - c) ** 2)))
    np.testing.assert_array_equal(search.sweep_points(f, grid, 10), np.asarray(f(jnp.asarray(grid))))


def test_a_sweeps_table_has_each_cases_draw_at_its_grid_point(tmp_path):
    spec = {
        "sim": {"t_final": 2.0, "dt": 0.1, "guard_samples": 0, "worst_trajectories": 0},
        "grid": {"V_C": {"values": [0.0, 0.3]}},
        "random": {"samples": 3, "x0": {"uniform": [0.0, 1.0]}},
    }
    with pytest.warns(RuntimeWarning, match="the horizon .* is short for the tail metrics"):
        result = auvjax.sweep(spec, out=tmp_path / "s", devices=auvjax.sim.kernels.local_devices()[:1])
    t = result.table
    assert list(t.columns[:4]) == ["case", "sample", "V_C", "x0"] and len(t) == 6
    assert t["sample"].tolist() == [0, 1, 2, 0, 1, 2]
    pd.testing.assert_frame_equal(t, pd.read_parquet(tmp_path / "s" / "results.parquet"))
    assert result.inputs == {} and result.metadata["n_cases"] == 6 and result.folder == tmp_path / "s"


def test_the_library_shards_over_every_core_as_the_command_line_does(tmp_path):
    code = (
        "import os, warnings, auvjax\n"
        "spec = {'sim': {'t_final': 1.0, 'dt': 0.1, 'guard_samples': 0},\n"
        "        'grid': {'V_C': {'values': [0.0, 0.1]}}}\n"
        f"r = auvjax.sweep(spec, out={str(tmp_path / 'x')!r})\n"
        "assert len(r.metadata['devices']) == os.cpu_count(), r.metadata['devices']\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    auvjax.use_host_devices(os.cpu_count() + 1)\n"
        "assert 'before any JAX work' in str(w[0].message)\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert res.returncode == 0, res.stderr
    assert os.cpu_count() >= 1


def test_simulate_returns_one_case_flat_and_a_batch_by_case():
    sim = SimConfig(t_final=1.0, dt=0.1, dtype="float64")
    one = auvjax.simulate(auvjax.paper(), {"V_C": 0.2}, sim)
    many = auvjax.simulate(auvjax.paper(), {"V_C": np.array([0.2, 0.3])}, sim)
    assert one.y.vehicle.x.shape == (11,) == one.t.shape and many.y.vehicle.x.shape == (11, 2)
    np.testing.assert_allclose(many.y.vehicle.x[:, 0], one.y.vehicle.x, rtol=1e-12)
    assert config.SimConfig().dtype == "float32"  # the default of simulate too
