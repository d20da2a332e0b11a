"""REMUS 100's per-row metrics of depth, attitude and actuators (System.gauges): reduced inside
the time loop, they equal the same quantities computed afterwards from a saved trajectory of the
same cases (commands rebuilt from the saved states with the allocation and the depth autopilot);
a law at full rudder spends the whole run at the fin limit and a case far from the limits none;
a System without gauges (the paper's fast kernel) traces nothing more."""

from __future__ import annotations

import jax
import numpy as np
import pandas as pd
import pytest
from conftest import saved_run

import auvjax as aj
from auvjax.sim import integrate, kernels
from auvjax.sim.config import SimConfig
from auvjax.sim.executors import Local
from auvjax.systems import actuated as A
from auvjax.systems import ilos, registry, remus100
from auvjax.systems.params import Current, Inputs

P = remus100.Remus100Params()
SIM = SimConfig(t_final=30.0, dt=0.02, tail=10.0, dtype="float64")


def engine_rows(system, cases: pd.DataFrame) -> pd.DataFrame:
    """The engine's rows (one chunk on one device, compiled light like the accuracy guard's)."""
    once = Local(kernels.local_devices()[:1], light=True)
    rows, _ = aj.run(cases, {}, SIM, system, chunk=len(cases), executor=once)
    return rows


def saved(system, cases: pd.DataFrame):
    """The raw states (every step) and applied inputs of the same cases, through the saving time
    loop (the one :func:`auvjax.simulate` runs), and the cases' constants."""
    _, (s, _, _), F, k = saved_run(system, cases, SIM)
    return A.Vehicle15(*(np.asarray(a) for a in s)), Inputs(*(np.asarray(a) for a in F)), k


def trapezoid_time(at_limit: np.ndarray) -> np.ndarray:
    """Time [s] an indicator over samples 0 .. n is on (the trapezoid rule, as the energy's)."""
    w = np.ones(len(at_limit))
    w[[0, -1]] = 0.5
    return SIM.steps[1] * (w[:, None] * at_limit).sum(axis=0)


def test_in_loop_metrics_equal_those_of_a_saved_trajectory():
    """max |z - z_d|, |theta|, |phi| from the saved states; the time at a fin or rpm limit from
    the commands rebuilt out of the saved states and inputs (allocation, depth autopilot, both
    clipped: at the limit means the clipped command equals it), integrated like the engine's.
    A turn the rudder cannot make holds it at its limit most of the run; a case started on a
    gentle turn's reference, without current, never reaches a limit (rudder <= 6 deg, <= 910 rpm)."""
    cases = pd.DataFrame(
        {
            "V_C": [0.0, 0.3, 0.3, 0.0],
            "beta_C": [0.0, 1.0, 2.5, 0.0],
            "r_d": [0.05, 0.05, 0.2, 0.02],  # 0.2 rad/s: beyond what the rudder holds at 1.5 m/s
            "x0": [-5.0, 5.0, 0.0, 3.0],
            "y0": [2.0, 2.0, 2.0, 5.0],
            "psi0": [0.5, -1.0, 2.0, 0.5],
            "psi_d0": [0.5, 0.5, 0.5, 0.5],  # (x_d0, y_d0 = 3, 5 by default)
            "z_d": [10.0, 20.0, 10.0, 5.0],
        }
    )
    system = A.Actuated(ilos.CONTROLLER)
    with pytest.warns(RuntimeWarning, match="asks a yaw rate of 0.2 rad/s"):  # (and says so)
        rows = engine_rows(system, cases)
    s, F, k = saved(system, cases)
    assert (rows["status"] == "ok").all()

    np.testing.assert_allclose(rows["max_depth_err"], np.abs(s.z - cases["z_d"].to_numpy()).max(0), rtol=1e-9)
    np.testing.assert_allclose(rows["max_pitch"], np.abs(s.theta).max(0), rtol=1e-9)
    np.testing.assert_allclose(rows["max_roll"], np.abs(s.phi).max(0), rtol=1e-9)

    cur = Current(cases["V_C"].to_numpy(), cases["beta_C"].to_numpy())
    with jax.enable_x64(True):
        d_r, n_c = (np.asarray(a) for a in A.allocate(F, s, cur, P))
        d_s = np.asarray(A.depth_autopilot(s, k.depth, P))
    assert np.abs(d_r).max() <= P.delta_max_r and np.abs(n_c).max() <= P.n_max
    fins = (np.abs(d_r) >= P.delta_max_r) | (np.abs(d_s) >= P.delta_max_s)
    np.testing.assert_allclose(rows["t_fin_limit"], trapezoid_time(fins), atol=1e-9)
    np.testing.assert_allclose(rows["t_rpm_limit"], trapezoid_time(np.abs(n_c) >= P.n_max), atol=1e-9)
    assert rows["t_fin_limit"].iloc[2] > 0.5 * SIM.t_final and rows["t_rpm_limit"].iloc[:3].min() > 0
    quiet = rows.iloc[3]
    assert quiet["t_fin_limit"] == 0.0 and quiet["t_rpm_limit"] == 0.0
    assert quiet["max_depth_err"] < 0.05 and quiet["max_pitch"] < 0.01


def test_a_law_at_full_rudder_or_rpm_is_at_the_limit_all_the_run():
    """A law commanding 1 rad of rudder (clipped at 15 deg) spends t_final at the fin limit and
    none at the rpm limit; one asking +-2000 rpm (clipped at +-1525) t_final at the rpm limit
    (and ahead, with the rudder at 0, none at a fin limit)."""

    def fixed(y, model, rudder=0.0, rpm=900.0):
        return A.Actuators(delta_r=rudder + 0 * y.vehicle.psi, n=rpm + 0 * y.vehicle.psi)

    law = aj.stateless(fixed, "fixed")
    cases = pd.DataFrame({"rudder": [1.0, 0.0, 0.0], "rpm": [900.0, 2000.0, -2000.0]})
    rows = engine_rows(A.Actuated(law), cases)
    T = SIM.t_final
    # (going astern, the depth autopilot's stern planes saturate: only the first two are known)
    assert rows["t_fin_limit"].tolist()[:2] == [pytest.approx(T, abs=1e-9), 0.0]
    assert rows["t_rpm_limit"].tolist() == [0.0, pytest.approx(T, abs=1e-9), pytest.approx(T, abs=1e-9)]


def test_a_system_without_gauges_traces_nothing_more():
    """The paper's fast kernel lowers to the same program whether the time loop is offered its
    (absent) gauges or not, and its gauge metrics are None: NaN in a table, beside status ok."""
    system = registry.paper()
    cols = {"V_C": np.linspace(0.0, 0.5, 4)}
    n, dt, n_tail = SIM.steps
    system = system.specialise(cols)
    x0, k = system.prepare(cols, dt, np)
    assert system.gauges(x0, k) is None

    def lowered(**gauged):
        def run(x0, k):
            return integrate.metrics_run(
                system.rhs, x0, k, system.observe, dt=dt, n_steps=n, n_tail=n_tail,
                settle_tol=1.0, diverge=1e3, **gauged,
            )  # fmt: skip

        return jax.jit(run).lower(x0, k).as_text()

    assert lowered(gauged=system.rhs_gauges) == lowered()
    m = jax.jit(
        lambda x0, k: integrate.metrics_run(
            system.rhs,
            x0,
            k,
            system.observe,
            dt=dt,
            n_steps=10,
            n_tail=5,
            settle_tol=1.0,
            diverge=1e3,
            gauged=system.rhs_gauges,
        )  # fmt: skip
    )(x0, k)
    assert all(getattr(m, g) is None for g in integrate.GAUGE_METRICS)
    from auvjax.sim.cases import metrics_frame

    df = metrics_frame(m, 4)
    assert df[list(integrate.GAUGE_METRICS)].isna().all().all() and (df["status"] == "ok").all()
