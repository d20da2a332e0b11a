"""The stressors every System shares: which are compiled in, and the per-step drive.

A stressor is compiled into a kernel only when a batch uses it (:class:`Features`, static), so
the nominal loop compiles to the same code as without them. What changes once per step and is
held over it (:class:`Drive`): the current of a first-order Gauss-Markov process and the
measurement noise. Draws come from ``fold_in(case key, step)``, so a case's stressors depend only
on the seed and its index, never on the chunking.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import inputs
from .params import Array


class Features(NamedTuple):
    """Which stressors a compiled kernel contains (static)."""

    saturation: bool = False
    estimate: bool = False
    gauss_markov: bool = False
    noise: bool = False

    @property
    def stochastic(self) -> bool:
        return self.gauss_markov or self.noise


def features(columns: Mapping[str, Any]) -> Features:
    """Which stressors a batch needs compiled in: only those set to a value that changes something
    (an estimate is compiled in whenever one is given)."""
    act = inputs.active
    return Features(
        saturation=act(columns, "F_u_max") or act(columns, "F_r_max"),
        estimate=columns.get("V_C_hat") is not None or columns.get("beta_C_hat") is not None,
        gauss_markov=act(columns, "gm_sigma_V") or act(columns, "gm_sigma_beta"),
        noise=any(act(columns, f"noise_{n}") for n in ("pos", "psi", "vel", "r")),
    )


class Disturbance(NamedTuple):
    """Per-case settings of the drive, precomputed once per chunk."""

    cur_V: Array  # the true current's (mean) speed [m/s]
    gm_aV: Array  # Gauss-Markov: decay per step exp(-dt/tau) and stationary std, speed, direction
    gm_sV: Array
    gm_ab: Array
    gm_sbeta: Array
    noise_pos: Array  # std of the noise on the position [m], heading [rad], u, v [m/s], r [rad/s]
    noise_psi: Array
    noise_vel: Array
    noise_r: Array


class Stress(NamedTuple):
    """Stressor settings per case (any leaf may be an array); the defaults change nothing.

    ``plant``: the true vehicle (None: the nominal one); ``estimate``: the controller's current
    (None: the true one); ``F_u_max, F_r_max``: saturation; ``gm_tau_*`` [s] and ``gm_sigma_*``
    [m/s, rad]: time constants and stationary standard deviations of the Gauss-Markov speed and
    direction; ``noise_*``: standard deviations of the measurement noise.
    """

    plant: object = None
    estimate: object = None
    F_u_max: Array = float("inf")
    F_r_max: Array = float("inf")
    gm_tau_V: Array = 60.0
    gm_sigma_V: Array = 0.0
    gm_tau_beta: Array = 60.0
    gm_sigma_beta: Array = 0.0
    noise_pos: Array = 0.0
    noise_psi: Array = 0.0
    noise_vel: Array = 0.0
    noise_r: Array = 0.0


def stress(columns: Mapping[str, Any], xp=np) -> Stress:
    """The stressors of a batch of cases (defaults: none)."""
    rest = {n: inputs.value(columns, n, xp) for n in Stress._fields if n not in ("plant", "estimate")}
    return Stress(plant=inputs.plant_vehicle(columns, xp), estimate=inputs.estimate(columns, xp), **rest)


def disturbance(V_C: Array, s: Stress, dt: Any, xp=np) -> Disturbance:
    """The drive's settings: the mean current speed ``V_C`` [m/s], the stressors, the step [s]."""
    return Disturbance(
        cur_V=V_C,
        gm_aV=xp.exp(-dt / s.gm_tau_V),
        gm_sV=s.gm_sigma_V,
        gm_ab=xp.exp(-dt / s.gm_tau_beta),
        gm_sbeta=s.gm_sigma_beta,
        noise_pos=s.noise_pos,
        noise_psi=s.noise_psi,
        noise_vel=s.noise_vel,
        noise_r=s.noise_r,
    )


class Drive(NamedTuple):
    """What changes once per step and is held over it: the current and the measurement noise."""

    V: Array  # current speed, and its direction's deviation from the mean [rad] with cos, sin
    dbeta: Array
    c_b: Array
    s_b: Array
    n_x: Array  # noise on the position in {B} [m] (x, y), heading [rad] (with cos, sin), u, v, r
    n_y: Array
    n_psi: Array
    c_n: Array
    s_n: Array
    n_u: Array
    n_v: Array
    n_r: Array


def case_keys(draw_ids: Array, seed: Array) -> Array:
    """Per case, the PRNG key of its random draws: ``fold_in(PRNGKey(seed), draw_id)`` (a case's
    draws depend only on the seed and its draw index, never on the chunking)."""
    base = jax.random.PRNGKey(seed)
    return jax.vmap(lambda c: jax.random.fold_in(base, c))(draw_ids)


class DriveState(NamedTuple):
    V: Array  # Gauss-Markov speed [m/s]
    dbeta: Array  # direction's deviation from its mean [rad]
    key: Array  # per-case PRNG keys


def drive_init(k: Any, keys: Array) -> DriveState:
    """The Gauss-Markov processes start at their means (``k.dist``: :class:`Disturbance`)."""
    n = keys.shape[:1]
    V = k.dist.cur_V
    return DriveState(jnp.broadcast_to(V, n), jnp.zeros(n, jnp.result_type(V)), keys)


def drive_step(ds: DriveState, i: Array, k: Any, features: Features) -> tuple[Drive, DriveState]:
    """This step's drive, and the processes advanced by one step.

    Gauss-Markov (Fossen's marine-simulator current model), exactly discretised:
    ``V+ = V_mean + a (V - V_mean) + sigma sqrt(1 - a^2) w`` with ``a = exp(-dt/tau)``, the same
    for the direction's deviation; the speed used is ``max(V, 0)``. Noise: Gaussian, std
    ``noise_pos`` on each body-frame component of the position, ``noise_psi`` on the heading,
    ``noise_vel`` on ``u`` and ``v``, ``noise_r`` on ``r``. The standard normal draws are
    float32 in either precision (the same realisation for a float32 run and its float64 re-run).
    """
    g = k.dist
    # drawn in float32 whatever the state's precision, so that a float64 re-run (the accuracy
    # guard's) sees the same realisation of the noise, not another one
    normal = partial(jax.random.normal, shape=(8,), dtype=jnp.float32)
    draws = jax.vmap(lambda key: normal(jax.random.fold_in(key, i)))(ds.key).astype(ds.V.dtype)
    w = [draws[:, j] for j in range(8)]
    zero = jnp.zeros_like(ds.V)
    if features.gauss_markov:
        drive_current = (jnp.maximum(ds.V, 0.0), ds.dbeta, jnp.cos(ds.dbeta), jnp.sin(ds.dbeta))
        V = g.cur_V + g.gm_aV * (ds.V - g.cur_V) + g.gm_sV * jnp.sqrt(1 - g.gm_aV**2) * w[0]
        dbeta = g.gm_ab * ds.dbeta + g.gm_sbeta * jnp.sqrt(1 - g.gm_ab**2) * w[1]
    else:
        drive_current, V, dbeta = (g.cur_V + zero, zero, zero + 1, zero), ds.V, ds.dbeta
    if features.noise:
        n_psi = g.noise_psi * w[4]
        noise = (g.noise_pos * w[2], g.noise_pos * w[3], n_psi, jnp.cos(n_psi), jnp.sin(n_psi))
        noise += (g.noise_vel * w[5], g.noise_vel * w[6], g.noise_r * w[7])
    else:
        noise = (zero, zero, zero, zero + 1, zero, zero, zero, zero)
    return Drive(*drive_current, *noise), DriveState(V, dbeta, ds.key)


def drive(k: Any, keys: Array, features: Features):
    """``(state0, step)`` for :func:`auvjax.sim.integrate.metrics_run`, or None when nothing is
    stochastic."""
    if not features.stochastic:
        return None
    return drive_init(k, keys), lambda ds, i: drive_step(ds, i, k, features)
