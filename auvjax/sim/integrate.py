"""Fixed-step RK4 under ``lax.scan``: decimated saving, or metrics reduced on the fly.

Knows no physics: every function takes a right-hand side ``f(x, k, d) -> (dx/dt, inputs)`` of a
state pytree ``x``, per-case constants ``k`` and an optional per-step drive ``d`` (the signature
of :meth:`auvjax.systems.base.System.rhs`), like jax-md's simulators built from the user's
functions. The closed loops here are autonomous apart from the drive.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from ..systems.params import Array

RHS = Callable[..., Any]


class Trajectory(NamedTuple):
    """Saved samples of one simulation (or a batch): times, states, the inputs applied.

    ``t`` has shape ``(n_saved,)``; every leaf of ``y`` and ``controls`` has shape
    ``(n_saved, *batch)``. Sample 0 is the initial state; ``controls`` are the inputs the
    right-hand side applied at each saved state (its first RK4 stage), not recomputed.
    """

    t: Array
    y: Any
    controls: Any
    extras: Any = None  # name -> samples: what the System adds (:meth:`System.extras`), or None


def rk4_step(f: RHS, y: Any, dt: Array, params: Any, k1: Any = None) -> Any:
    """One classical Runge-Kutta step of order 4 on a pytree state, for ``f(y, params) -> dy/dt``.

    ``y+ = y + dt/6 (k1 + 2 k2 + 2 k3 + k4)`` with the usual stages; pass ``k1 = f(y, params)``
    when the caller has it already.
    """

    def axpy(a, k, base):
        return jax.tree.map(lambda b_, k_: b_ + a * k_, base, k)

    if k1 is None:
        k1 = f(y, params)
    k2 = f(axpy(dt / 2, k1, y), params)
    k3 = f(axpy(dt / 2, k2, y), params)
    k4 = f(axpy(dt, k3, y), params)
    return jax.tree.map(lambda y_, a, b, c, d: y_ + (dt / 6) * (a + 2 * b + 2 * c + d), y, k1, k2, k3, k4)


def rk4_step_staged(f: RHS, y: Any, dt: Array, params: Any, k1: Any) -> Any:
    """:func:`rk4_step` with its last three stages computed in a three-trip loop: the same
    arithmetic (equal to rounding; fused code may contract other multiply-adds), for compiled
    time loops. Written out, XLA's CPU backend emits one fusion per state, each recomputing
    every stage its update depends on (the fused sweep kernel held 6 times the operations of the
    program); a loop makes each stage's states a value computed once (the docs' performance page
    has what it saves)."""
    coef = jnp.stack([dt / 2, dt / 2, dt])
    weight = jnp.asarray([2, 2, 1], jnp.result_type(dt))

    def stage(i, carry):
        acc, k = carry
        ki = f(jax.tree.map(lambda b_, k_: b_ + coef[i] * k_, y, k), params)
        return jax.tree.map(lambda a_, k_: a_ + weight[i] * k_, acc, ki), ki

    acc, _ = lax.fori_loop(0, 3, stage, (k1, k1))
    return jax.tree.map(lambda y_, a_: y_ + (dt / 6) * a_, y, acc)


def n_steps_for(t_final: float, dt: float) -> tuple[int, float]:
    """Number of steps that lands exactly on ``t_final``, and the step that does it.

    ``n = ceil(t_final / dt)`` (to a relative 1e-9), ``dt_used = t_final / n <= dt``.
    """
    n = max(1, math.ceil(t_final / dt - 1e-9))
    return n, t_final / n


def require_x64(dtype: Any) -> None:
    """float64 needs JAX's 64-bit mode: auvjax never turns it on behind a caller's back."""
    if jnp.dtype(dtype) == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError(
            "float64 needs JAX's 64-bit mode: jax.config.update('jax_enable_x64', True) first, "
            "or run inside `with jax.enable_x64(True):`"
        )


def settle_shapes(f: RHS, x0, k, d=None):
    """``x0`` with each leaf broadcast to the shape of its rate under ``f``.

    A state whose rate does not depend on anything per case (the reference vehicle of cases that
    share the reference's inputs) stays a scalar: it is integrated once, not once per case, with
    the same arithmetic. Shapes are settled at trace time (no compute).
    """
    for _ in range(len(jax.tree.leaves(x0)) + 1):
        rates = jax.eval_shape(lambda x: f(x, k, d)[0], x0)
        grown = jax.tree.map(
            lambda a, r: jnp.broadcast_to(a, jnp.broadcast_shapes(jnp.shape(a), r.shape)), x0, rates
        )
        if all(
            jnp.shape(a) == jnp.shape(b)
            for a, b in zip(jax.tree.leaves(grown), jax.tree.leaves(x0), strict=True)
        ):
            return grown
        x0 = grown
    return x0


def trajectory_scan(f: RHS, x0, k, dt, n_steps: int, save_every: int, drive=None):
    """The saving time loop (traceable; :func:`simulate` jits it): ``(states, inputs)`` with
    ``n_steps // save_every + 1`` samples each. ``drive``: ``(state0, step)`` as in
    :func:`metrics_run`. States that need not be per case stay scalars (:func:`settle_shapes`)."""
    drive0, stepper = drive if drive is not None else (None, None)
    x0 = settle_shapes(f, x0, k, stepper(drive0, jnp.int32(0))[0] if stepper is not None else None)

    def step(carry, _):
        x, ds, i = carry
        d, ds = stepper(ds, i) if stepper is not None else (None, ds)
        dx, F = f(x, k, d)
        x = rk4_step_staged(lambda y, k_: f(y, k_, d)[0], x, dt, k, dx)
        return (x, ds, i + 1), F

    def segment(carry, _):
        carry, Fs = lax.scan(step, carry, None, length=save_every)
        return carry, (carry[0], jax.tree.map(lambda a: a[0], Fs))

    (x_n, ds_n, i_n), (xs, Fs) = lax.scan(
        segment, (x0, drive0, jnp.int32(0)), None, length=n_steps // save_every
    )
    _, F_n = f(x_n, k, stepper(ds_n, i_n)[0] if stepper is not None else None)
    # inputs of sample j are those applied at state j: the first of segment j, then the final one
    states = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), x0, xs)
    inputs = jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), Fs, F_n)
    return states, inputs


@partial(jax.jit, static_argnames=("f", "n_steps", "save_every"))
def _solve(f, x0, k, dt, n_steps, save_every):
    return trajectory_scan(f, x0, k, dt, n_steps, save_every)


def solve(
    f: RHS,
    x0: Any,
    k: Any,
    *,
    dt: float,
    n_steps: int,
    save_every: int = 1,
    dtype: Any = None,
) -> Trajectory:
    """Integrate ``f`` with fixed-step RK4 and return decimated samples with the applied inputs.

    The low-level integrator of any right-hand side; :func:`auvjax.sim.kernels.simulate` runs a
    System's cases through it.

    Args:
        f: right-hand side ``f(x, k, d) -> (dx/dt, inputs)`` (``d`` is None here), e.g.
            :func:`auvjax.systems.yang_li.closed_loop_inputs`.
        x0, k: initial state and constants; leaves scalars or arrays of one batch shape.
        dt: step [s], > 0. n_steps: number of steps, a multiple of ``save_every``.
        save_every: keep every ``save_every``-th state, and the inputs applied there.
        dtype: cast states and constants to ``jnp.float32`` or ``jnp.float64`` (the latter needs
            JAX's 64-bit mode); None: keep theirs.

    Returns:
        :class:`Trajectory` with ``n_steps // save_every + 1`` samples; the inputs at sample ``j``
        are those the first RK4 stage applied at state ``j``.
    """
    if n_steps < 1 or save_every < 1 or n_steps % save_every:
        raise ValueError(f"n_steps ({n_steps}) must be a positive multiple of save_every ({save_every})")
    if dtype is not None:
        require_x64(dtype)
        cast = partial(jnp.asarray, dtype=dtype)
        x0, k = jax.tree.map(cast, (x0, k))
    dt = jnp.asarray(dt, jnp.result_type(*jax.tree.leaves(x0)))
    states, inputs = _solve(f, x0, k, dt, n_steps, save_every)
    t = jnp.arange(0, n_steps + 1, save_every, dtype=dt.dtype) * dt
    return Trajectory(t=t, y=states, controls=inputs)


class Metrics(NamedTuple):
    """Per-case figures of merit, reduced inside the time loop (shapes of the batch).

    ``final_pos_err`` [m]: ``|(x_e, y_e)|`` at ``t_final``; ``tail_pos_err`` [m]: its max over the
    last ``tail`` seconds (the empirical ultimate bound); ``tail_err``: the same for the norm of all
    six errors; ``peak_F_u`` [N], ``peak_F_r`` [N m]: max ``|F|``; ``settling_time`` [s]: first
    sample time after which the position error stays below ``settle_tol`` to the end, finite only
    when it does so over the whole tail window (inf otherwise: a case still crossing the tolerance
    in the tail has not settled, whatever its error at ``t_final``);
    ``iae_pos`` [m s]: integral of the position error; ``energy``: integral of
    ``F_u^2 + F_r^2`` (trapezoid rule); ``peak_err``: the largest norm of all six errors over the
    whole run (a transient's size: a case may pass ``diverge`` and come back); ``max_V3_rise``:
    the largest increase of the system's Lyapunov-like value from one step to the next: for the
    paper's law the heading Lyapunov function
    ``V3 = psi_e^2/2 + r_e^2/2`` (Theorem 1 says V3 never increases: this is <= 0 up to the
    integrator's error), NaN for a controller that has none; ``status``: 0 ok, 1 nonfinite,
    2 diverged: the error norm is above ``diverge`` in the tail window (still there at the end of
    the run), or it passed ``diverge`` before the state became non-finite. A transient above
    ``diverge`` that comes back is ok (its size is ``peak_err``). Error metrics of a case that is
    not ok are +inf.

    Reduced from a System's :class:`~auvjax.systems.base.Gauges` (a 6-DOF plant's depth, attitude
    and actuators; None, that is NaN in a table, for a System without them, and ``status`` does
    not look at them): ``max_depth_err`` [m]: the largest ``|z - z_d|`` (an error metric: +inf
    for a case not ok); ``max_pitch``, ``max_roll`` [rad]: the largest ``|theta|``, ``|phi|``;
    ``t_fin_limit`` [s]: the time a fin's command (rudder or stern planes) is at its angle limit,
    ``t_rpm_limit`` [s]: the time the propeller's command is at its rpm limit (the trapezoid
    rule over the samples, as ``energy``: ``t_final`` when always there). Maxima are the largest
    value before a NaN.

    Reduced from a System's :class:`~auvjax.systems.base.Course` (a path reference's: lines,
    lawnmower surveys, waypoints; None, NaN in a table, for a System without one, and ``status``
    does not look at them), of the signed cross-track error ``c`` and the along-track error ``a``
    at each sample: ``cross_track_err`` [m]: ``max |c|`` over the tail window;
    ``along_track_err`` [m]: ``max |a|`` over it; ``cross_track_rms`` [m]: ``sqrt(sum w c^2 /
    sum w)`` over the samples on a straight leg (``w`` the trapezoid rule's weights; NaN when no
    sample is on one); ``turn_overshoot`` [m]: ``max |c|`` over the samples just after a turn (0
    when none is): these four are error metrics (+inf for a case not ok). ``mission_complete``:
    1.0 when the targets (the end of every leg, or every waypoint) were reached in order, each
    within its ``arrive`` radius (one per sample at most), else 0.0; ``mission_time`` [s]: the
    sample time the last one was reached (+inf when it never was).
    """

    final_pos_err: Array
    tail_pos_err: Array
    tail_err: Array
    peak_F_u: Array
    peak_F_r: Array
    settling_time: Array
    iae_pos: Array
    energy: Array
    peak_err: Array
    max_V3_rise: Array
    status: Array
    max_depth_err: Array | None = None
    max_pitch: Array | None = None
    max_roll: Array | None = None
    t_fin_limit: Array | None = None
    t_rpm_limit: Array | None = None
    cross_track_err: Array | None = None
    cross_track_rms: Array | None = None
    turn_overshoot: Array | None = None
    along_track_err: Array | None = None
    mission_complete: Array | None = None
    mission_time: Array | None = None


STATUS = ("ok", "nonfinite", "diverged")
#: Columns of a results table besides the inputs: the metrics (``status`` and ``success`` follow).
METRIC_NAMES = tuple(f for f in Metrics._fields if f != "status")
#: The metrics reduced from :class:`~auvjax.systems.base.Gauges` (None without them).
GAUGE_METRICS = ("max_depth_err", "max_pitch", "max_roll", "t_fin_limit", "t_rpm_limit")
#: The metrics reduced from a path reference's :class:`~auvjax.systems.base.Course` (None without one).
PATH_METRICS = (
    "cross_track_err",
    "cross_track_rms",
    "turn_overshoot",
    "along_track_err",
    "mission_complete",
    "mission_time",
)


class _Acc(NamedTuple):
    tail_pos2: Array
    tail_err2: Array
    peak_F_u: Array
    peak_F_r: Array
    last_above: Array
    iae: Array
    energy: Array
    v3_prev: Array
    v3_rise: Array
    peak_err2: Array
    pos2: Array  # the latest sample's: after the loop, the final state's
    err2: Array
    gauges: Any = None  # _GaugeAcc, or None for a System without gauges
    course: Any = None  # _CourseAcc, or None for a System without a path


class _GaugeAcc(NamedTuple):
    depth_err: Array  # maxima
    pitch: Array
    roll: Array
    fin_limit: Array  # trapezoid sums of the indicators
    rpm_limit: Array


class _CourseAcc(NamedTuple):
    tail_cross: Array  # maxima of |cross| and |along| over the tail window
    tail_along: Array
    leg_cross2: Array  # trapezoid sums of cross^2 and of the weight over the samples on a leg
    leg_w: Array
    overshoot: Array  # max |cross| after a turn
    next: Array  # the index of the next target (int32; n_targets when all are reached)
    done_at: Array  # the sample at which the last target was reached (int32; -1: not yet; -2: none)


def _course_step(ca: _CourseAcc, c, i, w, in_tail) -> _CourseAcc:
    """:class:`_CourseAcc` with sample ``i`` (trapezoid weight ``w``) of the Course ``c``."""
    cross, along = (jnp.abs(a).astype(ca.leg_w.dtype) for a in (c.cross, c.along))  # (the carry's)
    dist = jnp.broadcast_to(c.target_dist, ca.next.shape + c.target_dist.shape[-1:])
    n_targets = dist.shape[-1]
    nxt = ca.next
    if n_targets:  # (at most one target per sample: the next one, in order)
        here = jnp.take_along_axis(dist, jnp.minimum(nxt, n_targets - 1)[..., None], axis=-1)[..., 0]
        nxt = jnp.where((nxt < n_targets) & (here < c.arrive), nxt + 1, nxt)
    on_leg = jnp.broadcast_to(c.on_leg, ca.leg_w.shape)
    return _CourseAcc(
        tail_cross=jnp.where(in_tail, jnp.maximum(ca.tail_cross, cross), ca.tail_cross),
        tail_along=jnp.where(in_tail, jnp.maximum(ca.tail_along, along), ca.tail_along),
        leg_cross2=ca.leg_cross2 + jnp.where(on_leg, w * cross**2, 0),
        leg_w=ca.leg_w + jnp.where(on_leg, w, 0),
        overshoot=jnp.where(c.after_turn, jnp.fmax(ca.overshoot, cross), ca.overshoot),
        next=nxt,
        # -2: no mission (a reference without targets: a user's function of time), so NaN
        done_at=jnp.full_like(ca.done_at, -2)
        if not n_targets
        else jnp.where((ca.done_at < 0) & (nxt == n_targets), i, ca.done_at),
    )


def metrics_run(
    rhs: Callable,
    x0: Any,
    k: Any,
    observe: Callable,
    *,
    dt: Array,
    n_steps: int,
    n_tail: int,
    settle_tol: Array,
    diverge: Array,
    unroll: int = 1,
    drive: tuple[Any, Callable] | None = None,
    gauged: Callable | None = None,
    course: Callable | None = None,
) -> Metrics:
    """RK4 over ``n_steps`` with the metrics of :class:`Metrics` reduced on the fly.

    The controls and errors of each sample come out of the first RK4 stage, so the metrics cost
    a few operations per step and memory does not grow with ``n_steps``.

    Args:
        rhs: ``rhs(x, k, d) -> (dx/dt, Inputs)``; ``d`` is this step's drive (None without one).
        x0, k: initial state and per-case constants (pytrees of batch-shaped arrays or scalars;
            a state leaf stays a scalar when its rate does, :func:`settle_shapes`).
        observe: ``observe(x, k) -> (|(x_e, y_e)|^2, |e|^2, V)``, ``V`` a Lyapunov-like value
            whose largest one-step rise is ``max_V3_rise`` (NaN where there is none); a System's
            :meth:`~auvjax.systems.base.System.observe`.
        dt: step [s]; n_steps: number of steps; n_tail: steps in the tail window (<= n_steps).
        settle_tol: position error [m] for the settling time; diverge: error-norm bound.
        unroll: ``lax.scan`` unrolling of the time loop.
        drive: ``(state0, step)`` with ``step(state, i) -> (d, state')``: what is held over step
            ``i`` (a time-varying current, measurement noise), computed once per step.
        gauged: ``gauged(x, k, d) -> (dx/dt, Inputs, Gauges | None)``, ``rhs`` and a System's
            gauges at once (:meth:`~auvjax.systems.base.System.rhs_gauges`), called in ``rhs``'s
            place at the first stage: the metrics of :data:`GAUGE_METRICS`. None, or gauges that
            are None, trace nothing more: the time loop is the one without (those metrics None).
        course: ``course(x, k) -> Course | None``, how a path is followed at each sample's state
            (:meth:`~auvjax.systems.base.System.course`): the metrics of :data:`PATH_METRICS`.
            None, or a Course that is None, traces nothing more, as for ``gauged``.
    """
    d0 = drive[1](drive[0], jnp.int32(0))[0] if drive is not None else None
    x0 = settle_shapes(rhs, x0, k, d0)
    dtype = jax.tree.leaves(x0)[0].dtype
    tol2, bound2 = settle_tol**2, diverge**2
    if gauged is not None and jax.eval_shape(lambda x: gauged(x, k, d0), x0)[2] is None:
        gauged = None  # (decided at trace time: the time loop of a System without them is as before)
    if course is not None and jax.eval_shape(lambda x: course(x, k), x0) is None:
        course = None

    def stage1(x, d):
        dx, F, g = gauged(x, k, d) if gauged is not None else (*rhs(x, k, d), None)
        pos2, err2, v3 = observe(x, k)
        return dx, F, pos2, err2, v3, g, course(x, k) if course is not None else None

    def drive_at(ds, i):
        return drive[1](ds, i) if drive is not None else (None, ds)

    def accumulate(acc, i, F, pos2, err2, v3, in_tail, g, c):
        w = jnp.where((i == 0) | (i == n_steps), 0.5, 1.0).astype(dtype)  # the trapezoid rule's
        ga = acc.gauges
        if ga is not None:  # fmax: the largest value before a NaN
            ga = _GaugeAcc(
                depth_err=jnp.fmax(ga.depth_err, g.depth_err),
                pitch=jnp.fmax(ga.pitch, g.pitch),
                roll=jnp.fmax(ga.roll, g.roll),
                fin_limit=ga.fin_limit + jnp.where(g.fin_limit, w, 0),
                rpm_limit=ga.rpm_limit + jnp.where(g.rpm_limit, w, 0),
            )
        return _Acc(
            tail_pos2=jnp.where(in_tail, jnp.maximum(acc.tail_pos2, pos2), acc.tail_pos2),
            tail_err2=jnp.where(in_tail, jnp.maximum(acc.tail_err2, err2), acc.tail_err2),
            peak_F_u=jnp.maximum(acc.peak_F_u, jnp.abs(F.F_u)),
            peak_F_r=jnp.maximum(acc.peak_F_r, jnp.abs(F.F_r)),
            last_above=jnp.where(pos2 >= tol2, i, acc.last_above),
            iae=acc.iae + w * jnp.sqrt(pos2),
            energy=acc.energy + w * (F.F_u**2 + F.F_r**2),
            v3_prev=v3,
            v3_rise=jnp.maximum(acc.v3_rise, v3 - acc.v3_prev),
            peak_err2=jnp.fmax(acc.peak_err2, err2),  # fmax: the largest value before a NaN
            pos2=pos2,
            err2=err2,
            gauges=ga,
            course=None if c is None else _course_step(acc.course, c, i, w, in_tail),
        )

    def step(carry, _):
        x, acc, i, ds = carry
        d, ds_next = drive_at(ds, i)
        dx, F, pos2, err2, v3, g, c = stage1(x, d)
        acc = accumulate(acc, i, F, pos2, err2, v3, i >= n_steps - n_tail, g, c)
        x_next = rk4_step_staged(lambda y, k_: rhs(y, k_, d)[0], x, dt, k, dx)
        return (x_next, acc, i + 1, ds_next), None

    zeros = jnp.zeros(jnp.broadcast_shapes(*(jnp.shape(a) for a in observe(x0, k))), dtype)
    acc0 = _Acc(
        tail_pos2=zeros,
        tail_err2=zeros,
        peak_F_u=zeros,
        peak_F_r=zeros,
        last_above=jnp.full(zeros.shape, -1, jnp.int32),
        iae=zeros,
        energy=zeros,
        v3_prev=jnp.full(zeros.shape, jnp.inf, zeros.dtype),  # sample 0 has no step before it
        v3_rise=jnp.full(zeros.shape, -jnp.inf, zeros.dtype),
        peak_err2=zeros,
        pos2=zeros,
        err2=zeros,
        gauges=None if gauged is None else _GaugeAcc(zeros, zeros, zeros, zeros, zeros),
        course=None
        if course is None
        else _CourseAcc(*(zeros,) * 5, *(jnp.full(zeros.shape, v, jnp.int32) for v in (0, -1))),
    )
    ds0 = drive[0] if drive is not None else None
    carry = (x0, acc0, jnp.int32(0), ds0)
    # Each trip accumulates its sample, then steps: n + 1 trips accumulate samples 0 .. n (the
    # last trip's step, 1/(n + 1) of the work, is not used). Every sample is taken in the loop:
    # taking the first and the final one outside it compiled two more copies of the right-hand
    # side, a third of the kernel. One loop, the tail window a select: two loops (the tail maxima
    # skipped before the window) compiled two bodies, for no measurable speed.
    carry, _ = lax.scan(step, carry, None, length=n_steps + 1, unroll=unroll)
    return _metrics(carry[1], dt, n_steps, n_tail, bound2, dtype)


def _metrics(acc: _Acc, dt, n_steps: int, n_tail: int, bound2, dtype) -> Metrics:
    """The metrics of what :func:`metrics_run` accumulated over samples 0 .. n."""
    pos2_n, err2_n = acc.pos2, acc.err2
    iae, energy = acc.iae * dt, acc.energy * dt  # trapezoid rule over samples 0 .. n
    # settled: the position error stays below settle_tol over the whole tail window (samples
    # n - n_tail .. n), so success does not depend on where a rotating error is at t_final
    settled = acc.last_above < n_steps - n_tail
    settling = jnp.where(settled, (acc.last_above + 1).astype(dtype) * dt, jnp.inf)
    finite = jnp.isfinite(err2_n) & jnp.isfinite(acc.tail_err2) & jnp.isfinite(energy)
    # diverged: still past the bound in the tail (inf included), or past it before a NaN; a
    # transient past the bound that came back is ok
    diverged = (acc.tail_err2 > bound2) | (~finite & (acc.peak_err2 > bound2))
    status = jnp.where(diverged, 2, jnp.where(finite, 0, 1)).astype(jnp.int8)
    bad = status != 0
    inf = jnp.asarray(jnp.inf, dtype)
    ga = acc.gauges
    gauged = {}
    if ga is not None:
        gauged = dict(
            max_depth_err=jnp.where(bad, inf, ga.depth_err),
            max_pitch=ga.pitch,
            max_roll=ga.roll,
            t_fin_limit=ga.fin_limit * dt,
            t_rpm_limit=ga.rpm_limit * dt,
        )
    ca, path = acc.course, {}
    if ca is not None:
        rms = jnp.sqrt(ca.leg_cross2 / ca.leg_w)  # (0/0: NaN without a sample on a leg)
        done = ca.done_at >= 0
        path = dict(
            cross_track_err=jnp.where(bad, inf, ca.tail_cross),
            cross_track_rms=jnp.where(bad, inf, rms),
            turn_overshoot=jnp.where(bad, inf, ca.overshoot),
            along_track_err=jnp.where(bad, inf, ca.tail_along),
            mission_complete=jnp.where(ca.done_at == -2, jnp.nan, done.astype(dtype)),
            mission_time=jnp.where(
                ca.done_at == -2, jnp.nan, jnp.where(done, ca.done_at.astype(dtype) * dt, inf)
            ),
        )
    return Metrics(
        final_pos_err=jnp.where(bad, inf, jnp.sqrt(pos2_n)),
        tail_pos_err=jnp.where(bad, inf, jnp.sqrt(acc.tail_pos2)),
        tail_err=jnp.where(bad, inf, jnp.sqrt(acc.tail_err2)),
        peak_F_u=acc.peak_F_u,
        peak_F_r=acc.peak_F_r,
        settling_time=jnp.where(bad, inf, settling),
        iae_pos=jnp.where(bad, inf, iae),
        energy=energy,
        peak_err=jnp.where(bad, inf, jnp.sqrt(acc.peak_err2)),
        max_V3_rise=acc.v3_rise,
        status=status,
        **gauged,
        **path,
    )


def smooth_metrics_run(
    rhs: Callable,
    x0: Any,
    k: Any,
    observe: Callable,
    *,
    dt: Array,
    n_steps: int,
    n_tail: int,
    settle_tol: Array,
    drive: tuple[Any, Callable] | None = None,
) -> dict:
    """:func:`metrics_run`'s metrics as smooth functions of the inputs, for gradients: the tail
    maximum and final value of the position error (smoothed at zero by 1e-12 m^2), its integral
    (trapezoid rule), the soft time above ``settle_tol`` (a sigmoid of width ``settle_tol / 10``,
    standing for the settling time, which is piecewise constant), the peak ``|F_u|`` and the
    energy ``int F_u^2 + F_r^2``. The textbook RK4 step, each step rematerialised in the backward
    pass so memory does not grow with ``n_steps``. ``x0`` leaves share one batch shape.

    Returns:
        ``{"tail_pos_err", "final_pos_err", "iae_pos", "settling", "peak_F_u", "energy"}``.
    """
    shape = jnp.shape(jax.tree.leaves(x0)[0])
    tol, width = settle_tol, settle_tol / 10

    @jax.checkpoint
    def step(carry, i):
        x, ds, acc = carry
        d, ds = drive[1](ds, i) if drive is not None else (None, ds)
        dx, F = rhs(x, k, d)
        pos2 = observe(x, k).pos2
        e = jnp.sqrt(pos2 + 1e-12)
        tail, iae, above, peak, energy = acc
        acc = (
            jnp.where(i >= n_steps - n_tail, jnp.maximum(tail, pos2), tail),
            iae + e,
            above + jax.nn.sigmoid((e - tol) / width),
            jnp.maximum(peak, jnp.abs(F.F_u)),
            energy + F.F_u**2 + F.F_r**2,
        )
        return (rk4_step(lambda y, k_: rhs(y, k_, d)[0], x, dt, k, k1=dx), ds, acc), None

    zero = jnp.zeros(shape)
    acc0 = (zero, zero, zero, zero, zero)
    ds0 = drive[0] if drive is not None else None
    (x_n, ds_n, acc), _ = lax.scan(step, (x0, ds0, acc0), jnp.arange(n_steps, dtype=jnp.int32))
    tail, iae, above, peak, energy = acc

    def at(x, ds, i):  # the position error and the inputs at a sample
        d = drive[1](ds, jnp.int32(i))[0] if drive is not None else None
        return jnp.sqrt(observe(x, k).pos2 + 1e-12), rhs(x, k, d)[1]

    e_0, F_0 = at(x0, ds0, 0)
    e_n, F_n = at(x_n, ds_n, n_steps)
    # the trapezoid rule over samples 0 .. n (the loop summed 0 .. n - 1)
    return {
        "tail_pos_err": jnp.maximum(jnp.sqrt(tail + 1e-12), e_n),
        "final_pos_err": e_n,
        "iae_pos": (iae + (e_n - e_0) / 2) * dt,
        "settling": above * dt,
        "peak_F_u": jnp.maximum(peak, jnp.abs(F_n.F_u)),
        "energy": (energy + (F_n.F_u**2 + F_n.F_r**2 - F_0.F_u**2 - F_0.F_r**2) / 2) * dt,
    }


def __getattr__(name: str):
    if name == "simulate":  # its name until 0.3.0, beside the System-level ``auvjax.simulate``
        import warnings

        warnings.warn(
            "auvjax.sim.integrate.simulate is auvjax.sim.integrate.solve since 0.3.0",
            DeprecationWarning,
            stacklevel=2,
        )
        return solve
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
