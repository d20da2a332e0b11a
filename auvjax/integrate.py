"""Fixed-step RK4 for the closed loop under ``lax.scan``, with decimated saving.

The closed loop is autonomous (constant current, constant ``u_d, r_d``), so the right-hand side
is ``f(y, params)``. States and parameters are cast to one dtype (float32 or float64).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from .controller import closed_loop, control
from .params import Array, Inputs, Joint, Params

RHS = Callable[[Any, Params], Any]


class Trajectory(NamedTuple):
    """Saved samples of one simulation (or a batch): times, closed-loop states, controls.

    ``t`` has shape ``(n_saved,)``; every leaf of ``y`` and ``controls`` has shape
    ``(n_saved, *batch)``. Sample 0 is the initial state.
    """

    t: Array
    y: Joint
    controls: Inputs


def rk4_step(f: RHS, y: Any, dt: Array, params: Params) -> Any:
    """One classical Runge-Kutta step of order 4 on a pytree state.

    ``y+ = y + dt/6 (k1 + 2 k2 + 2 k3 + k4)`` with the usual stages.
    """

    def axpy(a, k, base):
        return jax.tree.map(lambda b_, k_: b_ + a * k_, base, k)

    k1 = f(y, params)
    k2 = f(axpy(dt / 2, k1, y), params)
    k3 = f(axpy(dt / 2, k2, y), params)
    k4 = f(axpy(dt, k3, y), params)
    return jax.tree.map(lambda y_, a, b, c, d: y_ + (dt / 6) * (a + 2 * b + 2 * c + d), y, k1, k2, k3, k4)


def n_steps_for(t_final: float, dt: float) -> tuple[int, float]:
    """Number of steps that lands exactly on ``t_final``, and the step that does it.

    ``n = ceil(t_final / dt)`` (to a relative 1e-9), ``dt_used = t_final / n <= dt``.
    """
    n = max(1, math.ceil(t_final / dt - 1e-9))
    return n, t_final / n


@partial(jax.jit, static_argnames=("f", "n_steps", "save_every"))
def _simulate(f, y0, params, dt, n_steps, save_every):
    def step(y, _):
        return rk4_step(f, y, dt, params), None

    def segment(y, _):
        y, _ = lax.scan(step, y, None, length=save_every)
        return y, y

    _, ys = lax.scan(segment, y0, None, length=n_steps // save_every)
    return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), y0, ys)


def simulate(
    y0: Joint,
    params: Params = Params(),
    *,
    dt: float,
    n_steps: int,
    save_every: int = 1,
    dtype: Any = jnp.float64,
    f: RHS = closed_loop,
) -> Trajectory:
    """Integrate the closed loop with fixed-step RK4 and return decimated samples.

    Args:
        y0: initial closed-loop state; leaves scalars or arrays of one batch shape.
        params: vehicle, gains and current; leaves broadcast against the state.
        dt: step [s], > 0.
        n_steps: number of steps, a multiple of ``save_every``.
        save_every: keep every ``save_every``-th state (and its controls).
        dtype: ``jnp.float32`` or ``jnp.float64`` (the latter needs JAX's x64 mode, which
            ``import auvjax`` turns on).
        f: right-hand side ``f(y, params)``; the paper's closed loop by default.

    Returns:
        :class:`Trajectory` with ``n_steps // save_every + 1`` samples.
    """
    if n_steps < 1 or save_every < 1 or n_steps % save_every:
        raise ValueError(f"n_steps ({n_steps}) must be a positive multiple of save_every ({save_every})")
    cast = partial(jnp.asarray, dtype=dtype)
    y0, params = jax.tree.map(cast, (y0, params))
    ys = _simulate(f, y0, params, cast(dt), n_steps, save_every)
    t = jnp.arange(0, n_steps + 1, save_every, dtype=dtype) * cast(dt)
    return Trajectory(t=t, y=ys, controls=control(ys, params))
