"""The operating conditions the studies share: the initial-state box, the gain box, and the vehicle
and reference a study runs with (the paper's unless the user gives theirs)."""

from __future__ import annotations

import numpy as np

from ..systems.params import Vehicle

#: The initial-state box (uniform) around the paper's reference start (3, 5) m.
BOX = {
    "x0": (-4.0, 10.0),
    "y0": (-2.0, 12.0),
    "psi0": (-np.pi, np.pi),
    "u0": (0.0, 6.0),
    "v0": (-1.0, 1.0),
    "r0": (-1.0, 1.0),
}
#: The gain box the check samples from (k2 tied to k1 m11/m22 by (10)).
GAIN_BOX = {"k1": (0.05, 4.0), "r_d": (0.05, 1.55), "k3": (0.2, 5.0), "k4": (0.2, 5.0)}
#: The inputs of the vehicle and reference a study may be given (the ``--m11 ... --ud`` flags).
VEHICLE_INPUTS = (*Vehicle._fields, "u_d")


def vehicle_of(base: dict) -> Vehicle:
    """The nominal vehicle of a study's shared inputs (the paper's where not given)."""
    return Vehicle(*(float(base.get(n, d)) for n, d in Vehicle()._asdict().items()))


def describe(base: dict) -> str:
    """``m11=50, m22=31.43, ..., u_d=5`` for titles and messages."""
    v = vehicle_of(base)
    parts = [f"{n}={getattr(v, n):g}" for n in Vehicle._fields]
    return ", ".join([*parts, f"u_d={float(base.get('u_d', 5.0)):g}"])


def vehicle_line(base: dict) -> str:
    """``vehicle m11=50, ..., u_d=5`` (with "(the paper's)" when none is given), for outputs."""
    return f"vehicle {describe(base)}" + ("" if base else " (the paper's)")
