"""Two path-following laws for sweeps/survey.toml, written as a user would write them.

- ``LOS``: plain line-of-sight guidance, ILOS with its integral actions off (``sigma = sigma_s =
  0``): a current across a leg leaves the closed-form offset ``Delta V_perp / (u_d - V_par)``.
- ``pursuit``: a plain function ``(y, model, *, gain=default, ...) -> Inputs``, the way the README
  shows a user's own controller: it steers at a point ``lookahead`` metres ahead of the reference
  on its own course (pure pursuit of a carrot), with a PD heading loop and a proportional surge
  loop on the distance to the reference; no model of the current, no integral.
"""

from dataclasses import replace

import jax.numpy as jnp

from auvjax.systems import ilos
from auvjax.systems.params import Inputs

LOS = replace(
    ilos.CONTROLLER,
    name="los",
    gains=tuple((n, 0.0 if n in ("sigma", "sigma_s") else v) for n, v in ilos.GAINS),
    doc="plain LOS: ILOS without its integral actions",
)


def pursuit(y, model, *, lookahead=8.0, k_psi=1.0, k_r=2.0, k_s=0.3):
    """Steer at the carrot ``lookahead`` metres ahead of the reference point; hold the reference's
    speed plus ``k_s`` times the along-track gap."""
    s, d = y
    m11, m22, m33, d11, _, d33 = model.vehicle
    cx, cy = d.x + lookahead * jnp.cos(d.psi), d.y + lookahead * jnp.sin(d.psi)
    aim = jnp.arctan2(cy - s.y, cx - s.x)
    err = jnp.arctan2(jnp.sin(s.psi - aim), jnp.cos(s.psi - aim))
    F_r = d33 * s.r - (m11 - m22) * s.u * s.v + m33 * (-k_psi * err - k_r * (s.r - d.r))
    gap = jnp.cos(d.psi) * (d.x - s.x) + jnp.sin(d.psi) * (d.y - s.y)  # the reference ahead: > 0
    u_c = d.u + jnp.clip(k_s * gap, -1.0, 1.0)
    F_u = d11 * s.u - m22 * s.v * s.r - m11 * 1.0 * (s.u - u_c)
    return Inputs(F_u, F_r)
