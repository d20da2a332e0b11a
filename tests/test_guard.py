"""The accuracy guard says which of the step and the precision moved a metric, and handles
saturated loops (RK4 loses its order) and per-step random drives (halving the step redraws)."""

import numpy as np
import pandas as pd
import pytest
from conftest import PAPER

from auvjax.sim import config, engine, executors, kernels, xla
from auvjax.studies import guard


@pytest.fixture(scope="module")
def cases():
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
    )


def judged(cases, base, sim, **kw):
    # on the one device the guard re-runs its sample on: a float64 run at a step another test's
    # guard re-ran (test_a_run_that_agrees_... at test_float32_...'s) reuses that kernel
    table, _ = engine.run(cases, base, sim, PAPER, devices=kernels.local_devices()[:1])
    return guard.accuracy_guard(cases, base, sim, table, PAPER, samples=len(cases), **kw)


def test_a_coarse_step_is_blamed_on_the_step_not_the_precision(cases):
    r = judged(cases, {}, config.SimConfig(t_final=10.0, dt=0.25, dtype="float32", tail=4.0))
    assert r["step"]["exceeds"] and not r["precision"]["exceeds"]
    assert "dt = 0.25 s is too coarse" in r["warning"] and "float32" not in r["warning"]
    # the two effects add up to the whole change (to float32's round-off)
    whole, step = r["max_abs_change"]["tail_pos_err"], r["step"]["max_abs_change"]["tail_pos_err"]
    assert abs(whole - step) <= r["precision"]["max_abs_change"]["tail_pos_err"] + 1e-9


def test_float32_is_blamed_when_the_tolerance_is_below_its_round_off(cases):
    # at dt = 0.01 the step moves the position errors by < 1e-6 m, float32 by about 1e-5 m
    sim = config.SimConfig(t_final=10.0, dt=0.01, dtype="float32", tail=4.0)
    r = judged(cases, {}, sim, atol=1e-6, rtol=0.0, judged=("final_pos_err", "tail_pos_err"))
    assert r["precision"]["exceeds"] == ["final_pos_err", "tail_pos_err"] and r["step"]["exceeds"] == []
    assert (
        r["step"]["max_abs_change"]["tail_pos_err"] < 1e-6 < r["precision"]["max_abs_change"]["tail_pos_err"]
    )
    assert 'float32 is not precise enough: set [sim] dtype = "float64"' in r["warning"]
    assert "too coarse" not in r["warning"]


def test_a_run_that_agrees_with_the_reference_is_not_split(cases):
    r = judged(cases, {}, config.SimConfig(t_final=10.0, dt=0.01, dtype="float64", tail=4.0))
    assert r["warning"] is None and r["precision"] is None and r["step"] is None


@pytest.mark.slow
def test_noise_is_judged_on_the_precision_only_and_drawn_alike_in_both(cases):
    base = {"noise_pos": 0.05}
    r = judged(cases, base, config.SimConfig(t_final=10.0, dt=0.05, dtype="float32", tail=4.0))
    assert r["stochastic_drive"]
    # the same realisation in float32 and float64: only round-off apart; halving the step redraws
    assert r["precision"]["max_abs_change"]["tail_pos_err"] < 1e-4
    assert r["step"]["max_abs_change"]["tail_pos_err"] > 1e-3 and r["step"]["exceeds"] == []
    assert r["warning"] is None


@pytest.mark.slow
def test_a_saturated_loop_reports_its_observed_order(cases):
    base = {"F_u_max": 400.0, "F_r_max": 100.0}
    sim = config.SimConfig(t_final=20.0, dt=0.1, dtype="float64", tail=5.0)
    r = judged(cases, base, sim, atol=1e-4, rtol=0.0, judged=("final_pos_err", "tail_pos_err"))
    assert r["nonsmooth"] and r["step"]["exceeds"]
    # saturation costs RK4 its order 4 (the inputs' kinks): what is observed is well below it
    assert 1.0 < r["observed_order"] < 3.5
    assert "observed order of RK4 on this saturated loop" in r["warning"]


def table(values, status="ok"):
    return pd.DataFrame({"tail_pos_err": values, "final_pos_err": values, "status": status})


def test_step_sensitive_cases_are_those_whose_change_does_not_shrink():
    # case 0 converges at order 4 (changes 15e-3, 1e-3), case 1 at order 1 (8e-3, 4e-3 > tol);
    # case 2 lands elsewhere at every halving (changes 5, 5), case 3 changes status
    same = table([1.0 + 16e-3, 2.0 + 12e-3, 3.0, 4.0])
    half = table([1.0 + 1e-3, 2.0 + 4e-3, 8.0, 4.0])
    quarter = table([1.0, 2.0, 3.0, 4.0]).assign(status=["ok", "ok", "ok", "diverged"])
    sensitive, order = guard.step_sensitivity(same, half, quarter, ("tail_pos_err",), 1e-3, 0.0)
    assert sensitive.tolist() == [False, False, True, True]
    np.testing.assert_allclose(order, np.log2((15e-3 + 8e-3) / (1e-3 + 4e-3)))
    only_fast = guard.step_sensitivity(same[:1], half[:1], quarter[:1], ("tail_pos_err",), 1e-3, 0.0)
    assert only_fast[0].tolist() == [False] and only_fast[1] == pytest.approx(np.log2(15.0))


def test_a_reference_computed_apart_gives_the_same_verdict(cases):
    # a sweep computes the guard's float64 half-step run while its own cases run
    sim = config.SimConfig(t_final=10.0, dt=0.25, dtype="float32", tail=4.0)
    table, _ = engine.run(cases, {}, sim, PAPER, devices=kernels.local_devices()[:1])
    ref = guard.guard_reference(cases, {}, sim, PAPER, samples=4, seed=3)
    apart = guard.accuracy_guard(cases, {}, sim, table, PAPER, samples=4, seed=3, reference=ref)
    assert apart == guard.accuracy_guard(cases, {}, sim, table, PAPER, samples=4, seed=3)
    assert apart["step"]["exceeds"]  # the coarse step is still caught


def test_the_guards_reruns_compile_light_and_give_the_same_rows(cases):
    # the guard's sample runs once: on a CPU its kernel is compiled with the older loop emitters
    # (faster to compile, as fast to run); the rows agree with the default kernel's to round-off
    sim = config.SimConfig(t_final=10.0, dt=0.05, dtype="float64", tail=4.0)
    one = kernels.local_devices()[:1]
    light, _ = engine.run(cases, {}, sim, PAPER, executor=executors.Local(one, light=True))
    plain, _ = engine.run(cases, {}, sim, PAPER, devices=one)
    assert (light["status"] == plain["status"]).all()
    guarded = list(guard.GUARDED)
    np.testing.assert_allclose(light[guarded], plain[guarded], rtol=1e-12, atol=1e-12)
    # with per-step noise a float32 draw may differ in its last bit (the guard's kernel is not
    # optimised by LLVM): measured up to 6e-8 relative, 2e-8 m, below a float32 run's rounding
    noisy = {"noise_pos": 0.05, "noise_psi": 0.02, "noise_vel": 0.05}
    light, _ = engine.run(cases, noisy, sim, PAPER, executor=executors.Local(one, light=True))
    plain, _ = engine.run(cases, noisy, sim, PAPER, devices=one)
    assert (light["status"] == plain["status"]).all()
    np.testing.assert_allclose(light[guarded], plain[guarded], rtol=1e-6, atol=1e-7)
    cpu = one[0].platform == "cpu"
    assert kernels.Runner(PAPER, sim, 8, one, light=True).kernel is (
        kernels._kernel_light if cpu else kernels._kernel
    )
    # a sweep's own rows never, nor a run past the case-steps where running slower would cost more
    assert kernels.Runner(PAPER, sim, 8, one).kernel is kernels._kernel
    big = xla.LIGHT_MAX_CASE_STEPS // sim.steps[0] + 1
    assert kernels.Runner(PAPER, sim, big, one, light=True).kernel is kernels._kernel
