"""The path-following metrics (System.course): reduced inside the time loop, they equal the same
quantities computed afterwards from a saved trajectory of the same cases; on a toy loop they are
known in closed form (targets taken in order only, the error metrics +inf for a case not ok); a
System without a path (the paper's circle) traces nothing more and its rows are NaN beside
status ok; estimate refuses them there.

The path here is the test's own, in closed form (the line y = 0 along x, flown by ILOS tracking
a straight reference from the origin): ``cross = y``, ``along = x - x_d``, a leg up to x = 20 m,
a turn window 12 <= x < 16 m, targets on the line at x = 8, 16, 24 m within 2 m."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from conftest import saved_run

import auvjax as aj
from auvjax.sim import integrate, kernels
from auvjax.sim.cases import metrics_frame
from auvjax.sim.config import SimConfig
from auvjax.sim.executors import Local
from auvjax.studies import estimate
from auvjax.systems import ilos, registry
from auvjax.systems.base import Course, System
from auvjax.systems.params import Inputs

SIM = SimConfig(t_final=30.0, dt=0.02, tail=10.0, dtype="float64")
TARGETS, ARRIVE, LEG_END, TURN = (8.0, 16.0, 24.0), 2.0, 20.0, (12.0, 16.0)
PATH = list(integrate.PATH_METRICS)


def line_course(x, y, x_d) -> Course:
    """The closed-form Course of the line y = 0 (works on NumPy and JAX arrays alike)."""
    T = np.asarray(TARGETS)
    return Course(
        cross=y,
        along=x - x_d,
        on_leg=x < LEG_END,
        after_turn=(x >= TURN[0]) & (x < TURN[1]),
        target_dist=((x[..., None] - T) ** 2 + y[..., None] ** 2) ** 0.5,
        arrive=ARRIVE,
    )


@dataclass(frozen=True)
class OnLine(System):
    """A System that is ``inner`` with the line's Course (everything else delegated)."""

    inner: System

    @property
    def name(self) -> str:
        return f"{self.inner.name} on the line"

    @property
    def schema(self):
        return self.inner.schema

    def prepare(self, columns, dt, xp=np):
        return self.inner.prepare(columns, dt, xp)

    def rhs(self, x, k, d=None):
        return self.inner.rhs(x, k, d)

    def observe(self, x, k):
        return self.inner.observe(x, k)

    def joint(self, x, k):
        return self.inner.joint(x, k)

    def derived(self, columns):
        return self.inner.derived(columns)

    def specialise(self, columns):
        return OnLine(self.inner.specialise(columns))

    def tracking(self):
        return OnLine(self.inner.tracking())

    def drive(self, k, keys):
        return self.inner.drive(k, keys)

    def validate(self, columns):
        return self.inner.validate(columns)

    def course(self, x, k):
        y = self.inner.joint(x, k)
        return line_course(y.vehicle.x, y.vehicle.y, y.ref.x)


ILOS = registry.system(ilos.CONTROLLER)


def line_cases() -> pd.DataFrame:
    """ILOS on the straight reference from the origin along x: three fast enough to reach every
    target (one under a current across the line, one against it), one at 0.3 m/s that reaches
    only the first before the horizon (9 m by 30 s)."""
    return pd.DataFrame(
        {
            "u_d": [1.0, 1.2, 1.0, 0.3],
            "r_d": [0.0, 0.0, 0.0, 0.0],
            "x0": [-3.0, 2.0, 0.0, -1.0],
            "y0": [4.0, -3.0, 1.0, 2.0],
            "psi0": [0.3, -0.5, 0.0, 0.2],
            "u0": [1.0, 1.2, 1.0, 0.3],
            "V_C": [0.0, 0.3, 0.2, 0.0],
            "beta_C": [0.0, np.pi / 2, np.pi, 0.0],
            "x_d0": 0.0,
            "y_d0": 0.0,
            "psi_d0": 0.0,
        }
    )


def saved_states(system, cases: pd.DataFrame):
    """The raw vehicle and reference states (every step) of the cases through the saving time
    loop (the one :func:`auvjax.simulate` runs)."""
    system, states, _, k = saved_run(system, cases, SIM)
    y = system.joint(states, k)
    return jax.tree.map(np.asarray, (y.vehicle, y.ref))


def reduced(v, ref, n_tail: int, dt: float) -> dict:
    """The path metrics of saved samples 0 .. n (axis 0), reduced in plain NumPy."""
    c = line_course(v.x, v.y, ref.x)
    tail = slice(len(v.x) - 1 - n_tail, None)
    w = np.ones(len(v.x))
    w[[0, -1]] = 0.5
    w = w[:, None] * c.on_leg
    out = {
        "cross_track_err": np.abs(c.cross[tail]).max(0),
        "along_track_err": np.abs(c.along[tail]).max(0),
        "cross_track_rms": np.sqrt((w * c.cross**2).sum(0) / w.sum(0)),
        "turn_overshoot": np.where(c.after_turn, np.abs(c.cross), 0.0).max(0),
    }
    done, when = [], []
    for j in range(v.x.shape[1]):  # the targets in order, one per sample at most
        nxt, at = 0, np.inf
        for i in range(len(v.x)):
            if nxt < len(TARGETS) and c.target_dist[i, j, nxt] < ARRIVE:
                nxt += 1
                if nxt == len(TARGETS):
                    at = i * dt
        done.append(float(nxt == len(TARGETS)))
        when.append(at)
    return {**out, "mission_complete": np.array(done), "mission_time": np.array(when)}


def test_in_loop_path_metrics_equal_those_of_a_saved_trajectory():
    """The engine's rows against the same quantities of the saved states: the largest |cross|
    and |along| over the tail, the rms of cross on the leg (the trapezoid rule's weights), the
    largest |cross| in the turn window, and the targets reached in order. The three cases fast
    enough complete (the last target at x = 24 m, after 20 s), the slow one does not."""
    cases = line_cases()
    once = Local(kernels.local_devices()[:1], light=True)
    rows, _ = aj.run(cases, {}, SIM, OnLine(ILOS), chunk=len(cases), executor=once)
    assert (rows["status"] == "ok").all()
    n, dt, n_tail = SIM.steps
    want = reduced(*saved_states(OnLine(ILOS), cases), n_tail, dt)
    for name in PATH:
        np.testing.assert_allclose(rows[name], want[name], rtol=1e-9, atol=1e-12, err_msg=name)
    assert rows["mission_complete"].tolist() == [1.0, 1.0, 1.0, 0.0]
    assert (rows["mission_time"].iloc[:3] > 15.0).all() and rows["mission_time"].iloc[3] == np.inf
    assert (rows["turn_overshoot"].iloc[:3] > 0).all() and rows["turn_overshoot"].iloc[3] == 0.0
    assert (rows["cross_track_err"].iloc[:3] < 0.5).all()  # ILOS at speed has closed on the line


def toy(targets, window, grow, leg=1.005):
    """metrics_run on ``p' = 1, q' = grow q`` from ``p = 0, q = 1`` over 4 s at 0.01 s (float64)
    with the Course ``cross = q``, ``along = p - 2``, on a leg while ``p < leg``, after a turn
    while ``window[0] < p < window[1]``, targets at ``p = targets`` within 0.055."""
    targets, window, grow = (jnp.asarray(a, jnp.float64) for a in (targets, window, grow))

    def rhs(x, k, d):
        p, q = x
        return (jnp.ones_like(p), grow * q), Inputs(F_u=0 * p, F_r=0 * p)

    def observe(x, k):
        q = x[1]
        return q**2, q**2, jnp.full_like(q, jnp.nan)

    def course(x, k):
        p, q = x
        return Course(
            cross=q,
            along=p - 2,
            on_leg=p < leg,
            after_turn=(window[:, 0] < p) & (p < window[:, 1]),
            target_dist=jnp.abs(p[:, None] - targets),
            arrive=jnp.float64(0.055),
        )

    n, h = integrate.n_steps_for(4.0, 0.01)
    x0 = (jnp.zeros(len(grow)), jnp.ones(len(grow)))
    m = integrate.metrics_run(
        rhs, x0, None, observe, dt=jnp.float64(h), n_steps=n, n_tail=n // 4,
        settle_tol=jnp.float64(0.1), diverge=jnp.float64(10.0), course=course,
    )  # fmt: skip
    return jax.tree.map(np.asarray, m)


def test_the_path_metrics_of_a_toy_loop_in_closed_form():
    """q = e^-t (RK4 to 1e-9): cross_track_err e^-3 (the tail is t >= 3), along_track_err 2, the
    rms over the leg t <= 1 the trapezoid rule's, the overshoot e^-2.01 (the first sample past
    p = 2.005). Targets at p = 1, 2, 3 are reached at samples 95, 195, 295 (the first within
    0.055): complete at 2.95 s; in the order 2, 1, 3 the first is reached, then 1 is behind:
    never complete, however close the vehicle came to each. A growing q (e^4 > 10 over the
    tail: diverged) has its four error metrics +inf, its mission still reported."""
    m = toy([[1, 2, 3], [2, 1, 3], [1, 2, 3]], [[2.005, 2.505], [10, 11], [2.005, 2.505]], [-1, -1, 1])
    assert m.status.tolist() == [0, 0, 2]
    np.testing.assert_allclose(m.cross_track_err[:2], np.exp(-3.0), rtol=1e-9)
    np.testing.assert_allclose(m.along_track_err[:2], 2.0, rtol=1e-12)
    t = np.arange(101) * 0.01
    w = np.r_[0.5, np.ones(100)]
    np.testing.assert_allclose(
        m.cross_track_rms[:2], np.sqrt((w * np.exp(-2 * t)).sum() / w.sum()), rtol=1e-9
    )
    assert m.turn_overshoot[0] == pytest.approx(np.exp(-2.01), rel=1e-9) and m.turn_overshoot[1] == 0.0
    assert m.mission_complete.tolist() == [1.0, 0.0, 1.0]
    assert m.mission_time[0] == pytest.approx(2.95, abs=1e-12) and m.mission_time[1] == np.inf
    assert m.mission_time[2] == pytest.approx(2.95, abs=1e-12)
    errors = ("cross_track_err", "cross_track_rms", "turn_overshoot", "along_track_err")
    assert all(getattr(m, e)[2] == np.inf for e in errors)


def test_no_sample_on_a_leg_is_nan_and_targets_at_one_point_take_a_sample_each():
    """cross_track_rms is NaN when no sample is on a leg, and status stays ok; a first target
    that is never reached (behind the start) leaves the mission incomplete; two targets at the
    start are reached at samples 0 and 1, the third (p = 0.5) at sample 45."""
    m = toy([[-1.0, 0.0, 0.0], [0.0, 0.0, 0.5]], [[10, 11]] * 2, [-1.0, -1.0], leg=-1.0)
    assert m.status.tolist() == [0, 0] and np.isnan(m.cross_track_rms).all()
    assert m.mission_complete.tolist() == [0.0, 1.0]
    assert m.mission_time[0] == np.inf and m.mission_time[1] == pytest.approx(0.45, abs=1e-12)
    assert metrics_frame(m._replace(status=m.status.astype(np.int8)), 2)["status"].tolist() == ["ok", "ok"]


def lowered(system, cols, **optional) -> str:
    """The program metrics_run lowers to for ``system``'s cases, offered the optional channels."""
    n, dt, n_tail = SIM.steps
    x0, k = system.prepare(cols, dt, np)

    def run(x0, k):
        return integrate.metrics_run(
            system.rhs, x0, k, system.observe, dt=dt, n_steps=n, n_tail=n_tail,
            settle_tol=1.0, diverge=1e3, **optional,
        )  # fmt: skip

    return jax.jit(run).lower(x0, k).as_text()


@pytest.mark.parametrize("which", ["paper", "ilos"])
def test_a_system_without_a_path_traces_nothing_more(which):
    """The paper's fast kernel and ILOS's 12-state System on the circle lower to the same program
    whether the time loop is offered their (absent) course or not (with their absent gauges too)."""
    system = registry.paper() if which == "paper" else ILOS
    cols = {"V_C": np.linspace(0.0, 0.5, 4)}
    system = system.specialise(cols)
    x0, k = system.prepare(cols, SIM.steps[1], np)
    assert system.course(x0, k) is None
    plain = lowered(system, cols)
    assert lowered(system, cols, course=system.course) == plain
    assert lowered(system, cols, course=system.course, gauged=system.rhs_gauges) == plain


def test_circle_rows_are_nan_beside_status_ok_and_estimate_refuses_them():
    """The engine's rows of the paper's circle: the six path metrics NaN, status ok; estimate
    refuses a path metric there (NaN never exceeds a threshold) and takes it on a path."""
    sim = SimConfig(t_final=3.0, dt=0.02, tail=1.0, dtype="float64")
    once = Local(kernels.local_devices()[:1], light=True)
    rows, _ = aj.run(pd.DataFrame({"V_C": [0.0, 0.3]}), {}, sim, registry.paper(), chunk=2, executor=once)
    assert rows[PATH].isna().all().all() and (rows["status"] == "ok").all()
    for metric in PATH:
        assert "the reference is the paper's circle" in estimate.undefined_for(registry.paper(), metric)
        assert "the reference is the paper's circle" in estimate.undefined_for(ILOS, metric)
        assert estimate.undefined_for(OnLine(ILOS), metric) is None
    assert estimate.undefined_for(OnLine(ILOS), "max_depth_err") is not None  # (no gauges on it)
