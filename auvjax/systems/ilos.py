"""A baseline from the literature: integral line-of-sight (ILOS) guidance with a heading autopilot
and a surge loop on the along-track error, adapted to tracking the paper's reference vehicle.

Sources: E. Børhaug, A. Pavlov and K. Y. Pettersen, "Integral LOS control for path following of
underactuated marine surface vessels in the presence of constant ocean currents", Proc. 47th IEEE
Conference on Decision and Control, 2008, pp. 4984-4991 (the integral LOS law); A. M. Lekkas and
T. I. Fossen, "Integral LOS path following for curved paths based on a monotone cubic Hermite
spline parametrization", IEEE Trans. Control Systems Technology 22(6), 2014, pp. 2287-2301 (the
same law on curved paths, with the path-tangential angle); T. I. Fossen, *Handbook of Marine Craft
Hydrodynamics and Motion Control*, Wiley 2011, ch. 10, and M. Breivik and T. I. Fossen,
"Guidance laws for planar motion control", Proc. 47th IEEE CDC, 2008, pp. 570-577 (a bounded
approach speed along the track, ``U_a s / sqrt(s^2 + Delta_s^2)``).

The law, with the path-tangential frame at the reference vehicle (angle
``gamma = psi_d + atan2(v_d, u_d)``, the reference's course), along-track and cross-track errors
``s = cos(gamma)(x - x_d) + sin(gamma)(y - y_d)``, ``e = -sin(gamma)(x - x_d) + cos(gamma)(y - y_d)``:

- guidance (ILOS): ``psi_los = gamma - atan((e + sigma e_i) / Delta)``,
  ``e_i' = Delta e / (Delta^2 + (e + sigma e_i)^2)``;
- heading autopilot, feedback-linearising the nominal yaw dynamics of eq. (1):
  ``F_r = d33 r - (m11 - m22) u v + m33 (-k_psi wrap(psi - psi_los) - k_r (r - r_d))``;
- surge loop on the along-track error, with the same integral law along the track:
  ``u_c = U_d - U_a (s + sigma_s s_i) / sqrt((s + sigma_s s_i)^2 + Delta_s^2)``,
  ``s_i' = Delta_s s / (Delta_s^2 + (s + sigma_s s_i)^2)``, ``U_d = sqrt(u_d^2 + v_d^2)`` the
  reference's speed (the command stays within ``U_d +- U_a``), and
  ``F_u = d11 u - m22 v r - m11 k_u (u - u_c)``.

What it must know: the nominal vehicle (as the paper's law does) and nothing of the current: the
integral action ``e_i`` finds the crab angle a constant current needs, so that on a straight
reference the cross-track error goes to zero where plain LOS (``sigma = 0``) keeps the offset
``Delta V_perp / (U_d - V_par)``; ``s_i`` does the same for the along-track error (as long as the
current is slower than ``U_a``). On a curved
reference the body frame sees the current turn, and the integral only partly follows it.
Unlike the paper's law it needs no ``r_d > 0``: a straight reference is fine.
"""

from __future__ import annotations

import jax.numpy as jnp

from .base import Controller, Model
from .params import Inputs, Joint

NAME = "ilos"

#: Defaults for the paper's reference (5 m/s on a 12.5 m circle) and vehicle: the best of a small
#: grid (Delta 4, 6, 8 m; sigma 0.25, 0.5; U_a 2, 3 m/s) on the largest tail error over random
#: initial poses with and without a 0.5 m/s current (a practitioner's tuning, not an optimum).
GAINS = (
    ("Delta", 4.0),  # lookahead distance [m]
    ("sigma", 0.5),  # integral gain of the guidance (0: plain LOS)
    ("k_psi", 4.0),  # heading loop [1/s^2]
    ("k_r", 4.0),  # yaw-rate loop [1/s]
    ("k_u", 2.0),  # surge loop [1/s]
    ("U_a", 3.0),  # largest approach speed along the track [m/s]
    ("Delta_s", 4.0),  # its transition distance [m]
    ("sigma_s", 0.5),  # integral gain along the track (0: none)
)
UNITS = (("Delta", "m"), ("k_psi", "1/s^2"), ("k_r", "1/s"), ("k_u", "1/s"), ("U_a", "m/s"), ("Delta_s", "m"))


def path_errors(y: Joint):
    """``(gamma, s, e)``: the reference's course [rad], and the along- and cross-track errors [m]."""
    s, d = y
    gamma = d.psi + jnp.arctan2(d.v, d.u)
    c, sn = jnp.cos(gamma), jnp.sin(gamma)
    dx, dy = s.x - d.x, s.y - d.y
    return gamma, c * dx + sn * dy, -sn * dx + c * dy


def law(y: Joint, model: Model, g: dict, xc: tuple) -> tuple[Inputs, tuple]:
    """ILOS guidance, heading autopilot and surge loop; ``xc = (e_i, s_i)``."""
    s, d = y
    m11, m22, m33, d11, _, d33 = model.vehicle
    e_i, s_i = xc
    gamma, along, cross = path_errors(y)
    lead = cross + g["sigma"] * e_i
    psi_los = gamma - jnp.arctan(lead / g["Delta"])
    err = s.psi - psi_los
    wrapped = err - (2 * jnp.pi) * jnp.round(err / (2 * jnp.pi))  # (in [-pi, pi]: no trigonometry)
    F_r = d33 * s.r - (m11 - m22) * s.u * s.v + m33 * (-g["k_psi"] * wrapped - g["k_r"] * (s.r - d.r))
    ahead = along + g["sigma_s"] * s_i
    u_c = jnp.sqrt(d.u**2 + d.v**2) - g["U_a"] * ahead / jnp.sqrt(ahead**2 + g["Delta_s"] ** 2)
    F_u = d11 * s.u - m22 * s.v * s.r - m11 * g["k_u"] * (s.u - u_c)
    de_i = g["Delta"] * cross / (g["Delta"] ** 2 + lead**2)
    ds_i = g["Delta_s"] * along / (g["Delta_s"] ** 2 + ahead**2)
    return Inputs(F_u, F_r), (de_i, ds_i)


def init(y0: Joint, model: Model, g: dict) -> tuple:
    """The integrators start at zero."""
    zero = 0.0 * (y0.vehicle.x + y0.ref.x)
    return zero, zero


CONTROLLER = Controller(
    name=NAME,
    law=law,
    gains=GAINS,
    init=init,
    units=UNITS,
    doc="integral LOS guidance (Borhaug et al. 2008; Lekkas and Fossen 2014), heading autopilot, "
    "along-track surge loop; knows nothing of the current",
)
