"""The inputs every closed loop here shares, and the one builder of case pytrees from them.

Inputs: the vehicle's initial state ``x0 ... r0``; the reference ``x_d0, y_d0, psi_d0, u_d, v_d0,
r_d``; the current ``V_C, beta_C``; the vehicle ``m11 ... d33`` (what the controller and the
reference know, and the plant unless a model error scales it); and the stressors (issue 5), whose
defaults change nothing: saturation ``F_u_max, F_r_max``; model error ``m11_factor ... d33_factor``
(the plant's parameters are the nominal ones times these); the controller's current estimate
``V_C_hat, beta_C_hat`` (default: the true current); a Gauss-Markov current ``gm_*``; sensor noise
``noise_*``. A controller adds its gains (:class:`~auvjax.systems.base.Controller`).

The builders take ``xp`` (``numpy`` on the host, ``jax.numpy`` when traced, e.g. differentiated by
the worst-case search) and return leaves as given: scalars stay scalars, arrays stay arrays.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .params import PAPER_VEHICLE0, Current, Joint, Reference, State, Vehicle
from .schema import InputSpec, Schema

_STATE_UNITS = {"x": "m", "y": "m", "psi": "rad", "u": "m/s", "v": "m/s", "r": "rad/s"}
_REF_UNITS = {"x_d0": "m", "y_d0": "m", "psi_d0": "rad", "u_d": "m/s", "v_d0": "m/s", "r_d": "rad/s"}
_VEHICLE_UNITS = {"m11": "kg", "m22": "kg", "m33": "kg m^2", "d11": "kg/s", "d22": "kg/s", "d33": "kg m^2/s"}

STATE0 = tuple(
    InputSpec(f"{n}0", float(v), "real", _STATE_UNITS[n], f"vehicle's initial {n}")
    for n, v in PAPER_VEHICLE0._asdict().items()
)
REFERENCE = tuple(
    InputSpec(n, float(v), "real", _REF_UNITS[n], f"reference {n}") for n, v in Reference()._asdict().items()
)
CURRENT = (
    InputSpec("V_C", float(Current().V_C), "nonnegative", "m/s", "current speed", "a speed"),
    InputSpec("beta_C", float(Current().beta_C), "real", "rad", "current direction in {I}"),
)
VEHICLE = tuple(
    InputSpec(n, float(v), "positive", _VEHICLE_UNITS[n], f"vehicle {n}", "a mass or damping")
    for n, v in Vehicle()._asdict().items()
)
FACTORS = tuple(f"{n}_factor" for n in Vehicle._fields)
STRESSORS = (
    InputSpec("F_u_max", math.inf, "limit", "N", "surge force limit", "a limit"),
    InputSpec("F_r_max", math.inf, "limit", "N m", "yaw torque limit", "a limit"),
    *(InputSpec(f, 1.0, "positive", "x nominal", f"plant's {f[:3]} / nominal", "a factor") for f in FACTORS),
    InputSpec("V_C_hat", None, "nonnegative", "m/s", "controller's current speed estimate", "a speed"),
    InputSpec("beta_C_hat", None, "real", "rad", "controller's current direction estimate"),
    InputSpec("gm_tau_V", 60.0, "positive", "s", "Gauss-Markov speed time constant", "a time constant"),
    InputSpec("gm_sigma_V", 0.0, "nonnegative", "m/s", "Gauss-Markov speed std", "a standard deviation"),
    InputSpec(
        "gm_tau_beta", 60.0, "positive", "s", "Gauss-Markov direction time constant", "a time constant"
    ),
    InputSpec(
        "gm_sigma_beta", 0.0, "nonnegative", "rad", "Gauss-Markov direction std", "a standard deviation"
    ),
    InputSpec("noise_pos", 0.0, "nonnegative", "m", "position noise std", "a standard deviation"),
    InputSpec("noise_psi", 0.0, "nonnegative", "rad", "heading noise std", "a standard deviation"),
    InputSpec("noise_vel", 0.0, "nonnegative", "m/s", "u, v noise std", "a standard deviation"),
    InputSpec("noise_r", 0.0, "nonnegative", "rad/s", "yaw-rate noise std", "a standard deviation"),
)
STRESSOR_NAMES = tuple(s.name for s in STRESSORS)
#: Inputs whose inf means no limit (shown as "unlimited").
LIMITS = frozenset(s.name for s in STRESSORS if s.kind == "limit")


def common_schema(gains: tuple[InputSpec, ...] = ()) -> Schema:
    """The shared inputs, with a controller's ``gains`` after the reference."""
    return Schema((*STATE0, *REFERENCE, *gains, *CURRENT, *VEHICLE, *STRESSORS))


COMMON = common_schema()


def value(columns: Mapping[str, Any], name: str, xp=np) -> Any:
    """An input as a float64 array (scalar or batch), its default when not given."""
    v = columns.get(name)
    if v is None:
        v = COMMON.default(name)
    return xp.asarray(v, dtype=xp.float64)


def vehicle(columns: Mapping[str, Any], xp=np) -> Vehicle:
    """The nominal vehicle (the controller's and the reference's)."""
    return Vehicle(*(value(columns, n, xp) for n in Vehicle._fields))


def plant_vehicle(columns: Mapping[str, Any], xp=np) -> Vehicle:
    """The true vehicle: the nominal one times the model-error factors."""
    nominal = vehicle(columns, xp)
    return Vehicle(*(getattr(nominal, n) * value(columns, f"{n}_factor", xp) for n in Vehicle._fields))


def current(columns: Mapping[str, Any], xp=np) -> Current:
    """The true (mean) current."""
    return Current(value(columns, "V_C", xp), value(columns, "beta_C", xp))


def estimate(columns: Mapping[str, Any], xp=np) -> Current | None:
    """The controller's estimate of the current; None when neither part is given (it knows the
    true one)."""
    if columns.get("V_C_hat") is None and columns.get("beta_C_hat") is None:
        return None
    true = current(columns, xp)
    V = value(columns, "V_C_hat", xp) if columns.get("V_C_hat") is not None else true.V_C
    b = value(columns, "beta_C_hat", xp) if columns.get("beta_C_hat") is not None else true.beta_C
    return Current(V, b)


def reference(columns: Mapping[str, Any], xp=np) -> Reference:
    return Reference(*(value(columns, n, xp) for n in Reference._fields))


def initial_joint(columns: Mapping[str, Any], xp=np) -> Joint:
    """The closed loop's initial state: the vehicle's and the reference's."""
    s0 = State(*(value(columns, f"{n}0", xp) for n in State._fields))
    return Joint(s0, reference(columns, xp).initial_state())


def active(columns: Mapping[str, Any], name: str) -> bool:
    """Is a stressor input given with a value that changes something (not its neutral default)?"""
    v = columns.get(name)
    return v is not None and bool(np.any(np.asarray(v, dtype=float) != COMMON.default(name)))
