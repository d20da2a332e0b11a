"""Fossen's REMUS 100 AUV in six degrees of freedom, with propeller, rudder and stern planes.

The model of PythonVehicleSimulator (``vehicles/remus100.py`` and ``lib/gnc.py`` at commit
c717e07; Fossen 2021, Handbook of Marine Craft Hydrodynamics and Motion Control, 2nd ed., Section
8.4.2), written again as a pure function of arrays: the equations and parameter values are his,
the code is not. State (15): ``eta = (x, y, z, phi, theta, psi)`` [m, rad] in {n}, ``nu = (u, v, w,
p, q, r)`` [m/s, rad/s] in {b} over ground, and the actual rudder angle ``delta_r``, stern-plane
angle ``delta_s`` [rad] and propeller speed ``n`` [rpm]. Command: ``(delta_r_c, delta_s_c, n_c)``.
Current: ``(V_c, beta_c)`` [m/s, rad], constant and irrotational in {n}.

The dynamics are ``M nu_r' + C(nu_r) nu_r + D(U_r) nu_r + g(eta) = tau + tau_ld + tau_cf`` with
``nu_r = nu - nu_c``; docs/remus100.md summarises them. Parameters are leaves of
:class:`Remus100Params`, so a sweep over them is a ``vmap``.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .once import once
from .params import Array, Vehicle

#: Number of cross-flow strips: the strip sum runs over ``n_strips + 1`` points (his ``range(0, n + 1)``).
N_STRIPS = 20


def _hoerner_half() -> float:
    """Hoerner's 2-D cross-flow coefficient at ``B / (2 T) = 0.5`` (a circle), his table interpolated."""
    b2t, cd = (0.4933, 0.5585), (1.2108, 1.0836)  # the two table rows around 0.5 (gnc.Hoerner)
    return cd[0] + (0.5 - b2t[0]) * (cd[1] - cd[0]) / (b2t[1] - b2t[0])


class Remus100Params(NamedTuple):
    """REMUS 100 parameters, the values of PythonVehicleSimulator at c717e07 (Fossen 2021, Sec. 8.4.2).

    Fields and units:
        rho: water density [kg/m^3]. g: gravity [m/s^2].
        L: length [m]. diam: hull diameter [m] (the spheroid's semi-axes are ``L/2``, ``diam/2``).
        x_g, y_g, z_g: CG relative to the CO [m]. x_b, y_b, z_b: CB relative to the CO [m].
        B_over_W: buoyancy over weight [-] (1: neutrally buoyant, as his ``B = W``).
        Cd: hull drag coefficient on the frontal area [-] (Allen et al. 2000).
        r44: added roll inertia over ``I_x`` [-].
        S_fin: area of one fin [m^2]; rudder and stern planes are two fins each at ``x = -L/2``.
        CL_delta_r, CL_delta_s: rudder and stern-plane lift coefficients [1/rad].
        T_surge, T_sway, T_heave, T_yaw: linear-damping time constants [s].
        zeta_roll, zeta_pitch: relative damping ratios in roll and pitch [-].
        fade: rate of the surge/sway linear-damping fade ``exp(-fade U_r)`` [s/m].
        oswald: Oswald efficiency of the hull as a wing [-].
        cd_2d: Hoerner's 2-D cross-flow coefficient for a circular section [-].
        delta_max_r, delta_max_s: rudder and stern-plane angle limits [rad].
        n_max: propeller speed limit [rpm].
        T_delta: fin time constant [s]. T_n: propeller time constant [s].
        D_prop: propeller diameter [m]. t_prop: thrust deduction [-].
        wake: advance speed over vehicle speed, ``V_a = wake U`` [-] (``1 - w = 0.944``).
        Ja_max: advance number at which the second K_T, K_Q points are taken [-].
        KT_0, KQ_0: thrust and torque coefficients at ``J = 0`` [-].
        KT_max, KQ_max: thrust and torque coefficients at ``J = Ja_max`` [-].
        K_prop_scale: factor on the propeller roll torque [-] (his ``K_prop / 10``).
    """

    rho: Array = 1026.0
    g: Array = 9.81
    L: Array = 1.6
    diam: Array = 0.19
    x_g: Array = 0.0
    y_g: Array = 0.0
    z_g: Array = 0.02
    x_b: Array = 0.0
    y_b: Array = 0.0
    z_b: Array = 0.0
    B_over_W: Array = 1.0
    Cd: Array = 0.42
    r44: Array = 0.3
    S_fin: Array = 0.00665
    CL_delta_r: Array = 0.5
    CL_delta_s: Array = 0.7
    T_surge: Array = 20.0
    T_sway: Array = 20.0
    T_heave: Array = 20.0
    T_yaw: Array = 1.0
    zeta_roll: Array = 0.3
    zeta_pitch: Array = 0.8
    fade: Array = 3.0
    oswald: Array = 0.7
    cd_2d: Array = _hoerner_half()
    delta_max_r: Array = 15.0 * math.pi / 180.0
    delta_max_s: Array = 15.0 * math.pi / 180.0
    n_max: Array = 1525.0
    T_delta: Array = 0.1
    T_n: Array = 1.0
    D_prop: Array = 0.14
    t_prop: Array = 0.1
    wake: Array = 0.944
    Ja_max: Array = 0.6632
    KT_0: Array = 0.4566
    KQ_0: Array = 0.0700
    KT_max: Array = 0.1798
    KQ_max: Array = 0.0312
    K_prop_scale: Array = 0.1


def _skew(a: Array, xp=jnp) -> Array:
    """Skew-symmetric ``S(a)`` with ``S(a) b = a x b``; ``a`` of shape (3,), result (3, 3)."""
    z = xp.zeros_like(a[0])
    return xp.array([[z, -a[2], a[1]], [a[2], z, -a[0]], [-a[1], a[0], z]])


def _safe_norm(sq: Array) -> Array:
    """``sqrt(sq)`` with a zero (not NaN) gradient at ``sq = 0``."""
    ok = sq > 0.0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def _safe_atan2(y: Array, x: Array) -> Array:
    """``atan2(y, x)``, 0 at the origin with a zero (not NaN) gradient there."""
    ok = (x * x + y * y) > 0.0
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0)), 0.0)


def _cos_sin_atan2(y: Array, x: Array) -> tuple[Array, Array]:
    """``cos`` and ``sin`` of :func:`_safe_atan2`'s angle without trigonometry:
    ``(x, y) / sqrt(x^2 + y^2)``, and ``(1, 0)`` at the origin (zero gradient there)."""
    sq = x * x + y * y
    ok = sq > 0.0
    inv = jax.lax.rsqrt(jnp.where(ok, sq, 1.0))
    return jnp.where(ok, x * inv, 1.0), jnp.where(ok, y * inv, 0.0)


class Derived(NamedTuple):
    """Constants that follow from :class:`Remus100Params` (all SI)."""

    m: Array  # spheroid mass [kg]
    W: Array  # weight [N]
    B: Array  # buoyancy [N]
    S: Array  # reference area 0.7 L diam [m^2]
    CD_0: Array  # parasitic drag on S [-]
    MRB: Array  # rigid-body mass at the CO, (6, 6)
    MA: Array  # added mass, (6, 6) diagonal
    M: Array  # MRB + MA, (6, 6)
    D_lin: Array  # linear damping diagonal before the fade, (6,)


def lamb_k_factors(params: Remus100Params, xp=jnp) -> tuple[Array, Array, Array]:
    """Lamb's k-factors of a prolate spheroid with semi-axes ``a = L/2 > b = diam/2``.

    ``e = sqrt(1 - (b/a)^2)``, ``alpha_0 = 2 (1 - e^2)/e^3 (ln((1+e)/(1-e))/2 - e)``,
    ``beta_0 = 1/e^2 - (1 - e^2)/(2 e^3) ln((1+e)/(1-e))``, ``k1 = alpha_0/(2 - alpha_0)``,
    ``k2 = beta_0/(2 - beta_0)``,
    ``k' = e^4 (beta_0 - alpha_0) / ((2 - e^2)(2 e^2 - (2 - e^2)(beta_0 - alpha_0)))``.

    Args:
        params: :class:`Remus100Params`. xp: the array namespace (``jax.numpy``, or NumPy for
            concrete float64 constants).

    Returns:
        ``(k1, k2, k_prime)`` [-], scalars.
    """
    a, b = params.L / 2, params.diam / 2
    e = xp.sqrt(1 - (b / a) ** 2)
    log = xp.log((1 + e) / (1 - e))
    alpha_0 = (2 * (1 - e**2) / e**3) * (0.5 * log - e)
    beta_0 = 1 / e**2 - (1 - e**2) / (2 * e**3) * log
    k1 = alpha_0 / (2 - alpha_0)
    k2 = beta_0 / (2 - beta_0)
    k_prime = e**4 * (beta_0 - alpha_0) / ((2 - e**2) * (2 * e**2 - (2 - e**2) * (beta_0 - alpha_0)))
    return k1, k2, k_prime


def derived(params: Remus100Params, xp=jnp) -> Derived:
    """Mass, inertia, areas and damping of the spheroid hull, Fossen 2021 Sec. 8.4.2.

    ``m = 4/3 pi rho a b^2`` [kg], ``I_x = 2/5 m b^2``, ``I_y = I_z = 1/5 m (a^2 + b^2)`` [kg m^2];
    ``M_RB = H(r_bg)^T diag(m, m, m, I_x, I_y, I_z) H(r_bg)``;
    ``M_A = diag(m k1, m k2, m k2, r44 I_x, k' I_y, k' I_y)``;
    ``D = diag(M11/T_surge, M22/T_sway, M33/T_heave, 2 zeta_roll w_roll M44, 2 zeta_pitch w_pitch M55,
    M66/T_yaw)`` with ``w_{roll,pitch} = sqrt(W (z_g - z_b) / M_{44,55})`` [rad/s].

    Args:
        params: :class:`Remus100Params`. xp: the array namespace (``jax.numpy``, or NumPy).

    Returns:
        :class:`Derived`, matrices of shape (6, 6), ``D_lin`` of shape (6,).
    """
    p = params
    a, b = p.L / 2, p.diam / 2
    S = 0.7 * p.L * p.diam
    CD_0 = p.Cd * math.pi * b**2 / S
    m = 4 / 3 * math.pi * p.rho * a * b**2
    Ix = (2 / 5) * m * b**2
    Iy = (1 / 5) * m * (a**2 + b**2)
    MRB_CG = xp.diag(xp.stack([m, m, m, Ix, Iy, Iy]))
    r_bg = xp.stack([xp.asarray(p.x_g, float), xp.asarray(p.y_g, float), xp.asarray(p.z_g, float)])
    I3, Z3 = xp.eye(3), xp.zeros((3, 3))
    H = xp.block([[I3, _skew(r_bg, xp).T], [Z3, I3]])
    MRB = H.T @ MRB_CG @ H
    k1, k2, k_prime = lamb_k_factors(p, xp)
    MA = xp.diag(xp.stack([m * k1, m * k2, m * k2, p.r44 * Ix, k_prime * Iy, k_prime * Iy]))
    M = MRB + MA
    W = m * p.g
    B = p.B_over_W * W
    # his natural frequencies use W for both weight and buoyancy (W = B)
    w_roll = xp.sqrt(W * (p.z_g - p.z_b) / M[3, 3])
    w_pitch = xp.sqrt(W * (p.z_g - p.z_b) / M[4, 4])
    D_lin = xp.stack(
        [
            M[0, 0] / p.T_surge,
            M[1, 1] / p.T_sway,
            M[2, 2] / p.T_heave,
            M[3, 3] * 2 * p.zeta_roll * w_roll,
            M[4, 4] * 2 * p.zeta_pitch * w_pitch,
            M[5, 5] / p.T_yaw,
        ]
    )
    return Derived(m=m, W=W, B=B, S=S, CD_0=CD_0, MRB=MRB, MA=MA, M=M, D_lin=D_lin)


def coriolis(M: Array, nu: Array) -> Array:
    """Coriolis-centripetal matrix of a mass matrix, Fossen 2021 Ch. 3 (his ``m2c``).

    ``C = [[0, -S(M11 nu1 + M12 nu2)], [-S(M11 nu1 + M12 nu2), -S(M21 nu1 + M22 nu2)]]`` with
    ``M`` symmetrised first.

    Args:
        M: mass matrix, shape (6, 6).
        nu: velocity ``(u, v, w, p, q, r)``, shape (6,).

    Returns:
        ``C``, shape (6, 6).
    """
    M = 0.5 * (M + M.T)
    h = M @ nu
    S1, S2 = -_skew(h[0:3]), -_skew(h[3:6])
    Z = jnp.zeros((3, 3), dtype=S1.dtype)
    return jnp.block([[Z, S1], [S1, S2]])


def _is_zero(c) -> bool:
    """Whether a coefficient is known to be 0 when the field is traced (a Python float 0)."""
    return isinstance(c, float) and c == 0.0


def _dot(coefficients, xs):
    """``sum_j c_j x_j`` written out, the terms whose ``c_j`` is a known 0 left out (0.0 if all are)."""
    out = 0.0
    for c, x in zip(coefficients, xs, strict=True):
        if _is_zero(c) or _is_zero(x):
            continue
        term = x if (isinstance(c, float) and c == 1.0) else c * x
        out = term if _is_zero(out) else out + term
    return out


def _sum(*xs):
    """``sum(xs)`` with known zeros (Python floats 0) left out."""
    return _dot([1.0] * len(xs), xs)


#: ``-S(a)`` entry by entry: ``(i, j) -> (k, sign)`` with ``-S(a)[i, j] = sign a[k]`` (zero diagonal).
_NEG_SKEW = {(0, 1): (2, 1.0), (0, 2): (1, -1.0), (1, 0): (2, -1.0), (1, 2): (0, 1.0), (2, 0): (1, 1.0),
             (2, 1): (0, -1.0)}  # fmt: skip


def _coriolis_rows(h: tuple, nu: tuple, zeroed: tuple = (), h1_zeroed: tuple | None = None) -> list:
    """``C nu`` for ``C = [[0, -S(h1)], [-S(h1), -S(h2)]]`` as sums of products of components
    (``C nu = (-h1 x nu2, -h1 x nu1 - h2 x nu2)``), the entries ``(i, j)`` of ``zeroed`` (in the
    ``-S(h1)`` blocks) taken with ``h1_zeroed`` instead of ``h1``, or left out if it is None.

    Args:
        h: ``sym(M) nu``, 6 components. nu: 6 components. zeroed: ``(row, column)`` pairs.
        h1_zeroed: 3 components or None.

    Returns:
        6 components (arrays, or a Python 0.0 for a row with no terms).
    """
    for i, j in zeroed:
        if (i < 3) == (j < 3) or (i % 3, j % 3) not in _NEG_SKEW:  # (only the h1 blocks are zeroed here)
            raise ValueError(f"cannot zero C[{i}, {j}]")
    out = []
    for i in range(6):
        terms = []
        for j in range(6):
            if i < 3 and j < 3:
                continue  # the zero block
            h_block = h[3:6] if (i >= 3 and j >= 3) else h[0:3]
            if (i, j) in zeroed:
                if h1_zeroed is None:
                    continue
                h_block = h1_zeroed
            entry = _NEG_SKEW.get((i % 3, j % 3))
            if entry is not None:
                k, sign = entry
                terms.append(h_block[k] * nu[j] if sign > 0 else -(h_block[k] * nu[j]))
        out.append(_sum(*terms))
    return out


def coriolis_force(M: Array, nu: Array, zeroed: tuple = ()) -> Array:
    """``C(nu) nu`` for :func:`coriolis`'s ``C``, as cross products (no 6x6 matrix per case):
    ``(-h1 x nu2, -h1 x nu1 - h2 x nu2)`` with ``h = sym(M) nu``, less ``C[i, j] nu_j`` for the
    entries ``(i, j)`` of ``zeroed`` (the model's zeroed ``C_A`` entries, :data:`CA_ZEROED`).

    Args:
        M: mass matrix, shape (6, 6). nu: velocity, shape (6,) (or ``(6, *batch)``).
        zeroed: ``(row, column)`` pairs.

    Returns:
        ``C nu``, shaped like ``nu``.
    """
    M = 0.5 * (M + M.T)
    v = tuple(nu[j] for j in range(6))
    h = [_dot([M[i, j] for j in range(6)], v) for i in range(6)]
    return _stack(_coriolis_rows(h, v, tuple(zeroed)) + [jnp.zeros_like(v[0])])[:6]


#: Entries of ``C_A`` that his model sets to zero (pitch quadratic terms, Munk moment in yaw).
CA_ZEROED = ((4, 0), (0, 4), (4, 2), (2, 4), (5, 0), (0, 5), (5, 1), (1, 5))
_CA_MASK = np.ones((6, 6))
_CA_MASK[tuple(zip(*CA_ZEROED, strict=True))] = 0.0


def _rotation_rows(phi: Array, theta: Array, psi: Array) -> tuple:
    """The rows of :func:`rotation`'s ``R``, entry by entry."""
    cf, sf, ct, st = jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta)
    cp, sp = jnp.cos(psi), jnp.sin(psi)
    return (
        (cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st),
        (sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf),
        (-st, ct * sf, ct * cf),
    )


def rotation(phi: Array, theta: Array, psi: Array) -> Array:
    """Rotation {b} -> {n}, zyx Euler angles (Fossen 2021, Ch. 2): ``R = Rz(psi) Ry(theta) Rx(phi)``."""
    return jnp.array(_rotation_rows(phi, theta, psi))


def attitude_transform(phi: Array, theta: Array) -> Array:
    """Euler-rate transform (Fossen 2021, Ch. 2): ``Theta' = T(phi, theta) omega``, (3, 3).

    Singular at ``theta = +-pi/2`` (as his ``Tzyx``).
    """
    cf, sf, ct, st = jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta)
    o, z = jnp.ones_like(phi), jnp.zeros_like(phi)
    return jnp.array([[o, sf * st / ct, cf * st / ct], [z, cf, -sf], [z, sf / ct, cf / ct]])


def _kinematics(trig: tuple, nu: tuple) -> tuple:
    """:func:`kinematics` from ``(cos phi, sin phi, cos theta, sin theta, cos psi, sin psi)``:
    ``R (u, v, w)`` one elementary rotation at a time (``Rx``, then ``Ry``, then ``Rz``: 18 flops,
    not the 15 of ``R`` times a vector plus the entries of ``R``), and ``T (p, q, r)``."""
    cf, sf, ct, st, cp, sp = trig
    u, v, w, p, q, r = nu
    v1, w1 = cf * v - sf * w, sf * v + cf * w  # Rx(phi)
    u2, w2 = ct * u + st * w1, ct * w1 - st * u  # Ry(theta)
    psi_dot = (sf * q + cf * r) / ct
    return (cp * u2 - sp * v1, sp * u2 + cp * v1, w2, p + st * psi_dot, cf * q - sf * r, psi_dot)


def kinematics(eta: Array, nu: Array) -> Array:
    """``eta' = J(eta) nu``: ``p' = R(phi, theta, psi) (u, v, w)``, ``Theta' = T(phi, theta) (p, q, r)``.

    Args:
        eta: ``(x, y, z, phi, theta, psi)`` [m, rad], shape (6,) (or ``(6, *batch)``).
        nu: ``(u, v, w, p, q, r)`` over ground [m/s, rad/s], shaped like ``eta``.

    Returns:
        ``eta'`` [m/s, rad/s], shaped like ``eta``.
    """
    phi, theta, psi = eta[3], eta[4], eta[5]
    trig = (jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta), jnp.cos(psi), jnp.sin(psi))
    return jnp.stack(_kinematics(trig, tuple(nu[i] for i in range(6))))


def _propeller(n_rpm: Array, U: Array, kT2, kT1, kQ2, kQ1) -> tuple[Array, Array]:
    """``X = |n| (kT2 n + [n > 0] kT1 U)``, ``K = |n| (kQ2 n + [n > 0] kQ1 U)``, ``n = n_rpm / 60``."""
    n = n_rpm * (1 / 60)
    an = jnp.abs(n)
    fwd = n > 0
    return an * (kT2 * n + jnp.where(fwd, kT1 * U, 0.0)), an * (kQ2 * n + jnp.where(fwd, kQ1 * U, 0.0))


def _propeller_coefficients(p: Remus100Params) -> tuple:
    """:func:`_propeller`'s ``(kT2, kT1, kQ2, kQ1)`` (before thrust deduction and torque scale)."""
    slope_T = (p.KT_max - p.KT_0) / p.Ja_max
    slope_Q = (p.KQ_max - p.KQ_0) / p.Ja_max
    d4, d5 = p.rho * p.D_prop**4, p.rho * p.D_prop**5
    return d4 * p.KT_0, d4 * slope_T * p.wake / p.D_prop, d5 * p.KQ_0, d5 * slope_Q * p.wake / p.D_prop


def propeller(n_rpm: Array, U: Array, params: Remus100Params) -> tuple[Array, Array]:
    """Propeller thrust [N] and roll torque [N m], linear ``K_T(J)``, ``K_Q(J)``, reverse branch.

    ``n > 0``: ``X = rho D^4 (K_T0 |n| n + (K_Tmax - K_T0)/J_max (V_a/D) |n|)``,
    ``K = rho D^5 (K_Q0 |n| n + (K_Qmax - K_Q0)/J_max (V_a/D) |n|)``; ``n <= 0``: the ``J = 0``
    terms only. ``n`` in rev/s (``n_rpm / 60``), ``V_a = wake U`` with ``U`` the speed over ground.

    Args:
        n_rpm: propeller speed [rpm], any shape.
        U: vehicle speed over ground [m/s], shaped like ``n_rpm``.
        params: :class:`Remus100Params`.

    Returns:
        ``(X_prop, K_prop)`` before thrust deduction and the torque scale, shaped like ``n_rpm``.
    """
    return _propeller(n_rpm, U, *_propeller_coefficients(params))


def _lift_drag_coefficients(p: Remus100Params, dv: Derived) -> tuple:
    """:func:`_lift_drag`'s ``(C_L / alpha, C_D0, 1 / (pi e AR), rho S / 2)``."""
    AR = p.diam**2 / dv.S
    return (
        math.pi * AR / (1 + (1 + (AR / 2) ** 2) ** 0.5),
        dv.CD_0,
        1 / (math.pi * p.oswald * AR),
        0.5 * p.rho * dv.S,
    )


def _lift_drag(alpha, ca, sa, U_r_sq, cL, CD_0, kD, qS) -> tuple[Array, Array]:
    """:func:`lift_drag` from ``alpha``, its cosine and sine, and :func:`_lift_drag_coefficients`."""
    CL = cL * alpha
    CD = CD_0 + kD * (CL * CL)
    q = qS * U_r_sq
    F_drag, F_lift = q * CD, q * CL
    return sa * F_lift - ca * F_drag, -(sa * F_drag + ca * F_lift)


def lift_drag(alpha: Array, U_r_sq: Array, params: Remus100Params, dv: Derived) -> tuple[Array, Array]:
    """Hull lift and drag in {b}, surge and heave (his ``forceLiftDrag`` with ``b = diam``, ``sigma = 0``).

    ``AR = diam^2/S``, ``C_L = pi AR / (1 + sqrt(1 + (AR/2)^2)) alpha``,
    ``C_D = C_D0 + C_L^2 / (pi e AR)``, ``F = rho U_r^2 S C / 2``;
    ``X = -cos(alpha) F_D + sin(alpha) F_L``, ``Z = -sin(alpha) F_D - cos(alpha) F_L`` [N].

    Returns:
        ``(X, Z)`` [N].
    """
    coef = _lift_drag_coefficients(params, dv)
    return _lift_drag(alpha, jnp.cos(alpha), jnp.sin(alpha), U_r_sq, *coef)


def _strip_sums(v: Array, r: Array, h, k) -> tuple[Array, Array]:
    """``k sum_i h |s_i| s_i`` and ``k sum_i h x_i |s_i| s_i``, ``s_i = v + x_i r``, over the
    ``2c + 1`` points ``x_i = (i - c) h``, ``i = 0..2c``, ``c = N_STRIPS / 2``, without the sum.

    ``s_i`` is monotone in ``i``, so its sign changes at most once along the strips: ``s_i < 0``
    exactly for the ``x_i < t = -v/r`` when ``r > 0`` (``s_i > 0`` for those when ``r < 0``).
    With ``|s| s = sign(s) (v^2 + 2 v r x + r^2 x^2)``, the sums are ``v^2 S_0 + 2 v r S_1 +
    r^2 S_2`` and ``v^2 S_1 + 2 v r S_2 + r^2 S_3``, ``S_k = sum_i sign(s_i) h x_i^k``. With ``j``
    the number of ``x_i < t`` and ``b = j - c - 1 = clip(ceil(t/h) - 1, -c - 1, c)``, Faulhaber's
    sums give, ``sigma = sign(r)``, ``P = b (b + 1)``:
    ``S_0 = -sigma h (2b + 1)``, ``S_1 = sigma h^2 (c(c + 1) - P)``, ``S_2 = -sigma h^3 P (2b + 1)/3``,
    ``S_3 = sigma h^4 (c^2 (c + 1)^2 - P^2) / 2``: integers (exact in floating point) times
    ``sigma h^(k+1)``. At ``r = 0`` every ``s_i = v``: ``sigma = sign(v)``, ``b = -c - 1``.

    Exact to rounding: a point within rounding of ``t`` may take the wrong sign, and changes the
    sums by ``2 h s_i^2`` with ``s_i`` itself at rounding level. ``b`` and ``sigma`` are
    piecewise constant (zero gradient), so the gradient is that of the polynomial, finite
    everywhere (at ``v = r = 0`` too) and equal to the strip sum's ``2 h |s_i|`` terms.
    """
    c = N_STRIPS // 2
    zero_r = r == 0
    t = jax.lax.stop_gradient(-v / jnp.where(zero_r, 1.0, r))
    b = jnp.where(zero_r, -c - 1.0, jnp.clip(jnp.ceil(t * (1 / h)) - 1.0, -c - 1.0, float(c)))
    sigma = jnp.sign(jnp.where(zero_r, v, r))
    P = b * (b + 1.0)
    e = 2.0 * b + 1.0
    Q = c * (c + 1.0) - P
    Pe = P * e
    R4 = (c * (c + 1.0)) ** 2 - P * P
    vv, vr, rr = v * v, v * r, r * r
    kh1, kh2, kh3, kh4 = k * h, k * h**2, k * h**3, k * h**4
    Y = (-kh1) * (vv * e) + (2 * kh2) * (vr * Q) - (kh3 / 3) * (rr * Pe)
    N = kh2 * (vv * Q) - (2 * kh3 / 3) * (vr * Pe) + (kh4 / 2) * (rr * R4)
    return sigma * Y, sigma * N


def _cross_flow_strips(v_r: Array, r: Array, params: Remus100Params) -> tuple[Array, Array]:
    """:func:`cross_flow` as his loop has it, the sum over the 21 points (the reference of the tests)."""
    dx = params.L / N_STRIPS
    x = -params.L / 2 + dx * jnp.arange(N_STRIPS + 1)
    x = jnp.reshape(x, x.shape + (1,) * jnp.ndim(v_r + r))  # (the strips first: batches trail)
    s = v_r + x * r
    ucf = jnp.abs(s) * s
    k = -0.5 * params.rho * params.diam * params.cd_2d * dx
    return k * jnp.sum(ucf, axis=0), k * jnp.sum(x * ucf, axis=0)


def cross_flow(v_r: Array, r: Array, params: Remus100Params) -> tuple[Array, Array]:
    """Cross-flow drag by strip theory (his ``crossFlowDrag`` with ``B = T = diam``), sway [N] and yaw [N m].

    ``Y = -rho/2 T C_D2D dx sum_i |v_r + x_i r| (v_r + x_i r)``, ``N = -rho/2 T C_D2D dx sum_i x_i |.|(.)``
    over the 21 points ``x_i = -L/2 + i dx``, ``i = 0..20``, ``dx = L/20`` (every point weighs ``dx``),
    evaluated without the sum: ``v + x r`` changes sign at most once along the strips, and each
    side's sum is a polynomial in ``v_r, r`` (:func:`_strip_sums`; exact to rounding).

    Returns:
        ``(Y, N)``.
    """
    v, r = jnp.asarray(v_r), jnp.asarray(r)
    return _strip_sums(v, r, params.L / N_STRIPS, -0.5 * params.rho * params.diam * params.cd_2d)


def _restoring(trig: tuple, W_B, xw, yw, zw) -> tuple:
    """:func:`restoring` from ``(cos phi, sin phi, cos theta, sin theta)``, ``W - B`` and the
    moments ``x_g W - x_b B`` etc.; the terms with a known zero coefficient left out."""
    cf, sf, ct, st = trig[:4]
    ctf, cts = ct * cf, ct * sf
    return (
        _dot([W_B], [st]),
        _dot([-W_B], [cts]),
        _dot([-W_B], [ctf]),
        _dot([-yw, zw], [ctf, cts]),
        _dot([zw, xw], [st, ctf]),
        _dot([-xw, -yw], [cts, st]),
    )


def _moments(p: Remus100Params, dv: Derived) -> tuple:
    W, B = dv.W, dv.B
    return W - B, p.x_g * W - p.x_b * B, p.y_g * W - p.y_b * B, p.z_g * W - p.z_b * B


def restoring(phi: Array, theta: Array, params: Remus100Params, dv: Derived) -> Array:
    """Restoring forces about the CO, Fossen 2021 Ch. 4 (his ``gvect``), shape (6,) [N, N m]."""
    trig = (jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta))
    return _stack((*_restoring(trig, *_moments(params, dv)), jnp.zeros_like(trig[0])))[:6]


class _Constants(NamedTuple):
    """What :func:`vector_field` multiplies by: Python floats when the parameters are known at
    trace time (the zeros of ``M``, ``M^-1`` and the moments then drop out of the sums), traced
    scalars otherwise (a ``vmap`` over the parameters)."""

    M: tuple  # sym(M), 6 rows of 6
    M_RB1: tuple  # rows 0..2 of sym(M_RB): C's zeroed C_A entries keep their C_RB part
    M_inv: tuple  # M^-1, 6 rows of 6
    D_lin: tuple  # (6,)
    fade: Array
    prop: tuple  # _propeller's coefficients, (1 - t) on thrust and the torque scale included
    lift: tuple  # _lift_drag's
    strips: tuple  # (h, k) of _strip_sums
    moments: tuple  # (W - B, x W - x B, y W - y B, z W - z B)
    fins: tuple  # (-rho/2 A CL_r, -rho/2 A CL_s, x_fin)
    limits: tuple  # (delta_max_r, delta_max_s, n_max)
    lags: tuple  # (T_delta, T_n)


def _block_inverse(M: np.ndarray) -> np.ndarray:
    """``M^-1`` in float64, block by block over the connected components of ``M``'s nonzeros (the
    structural zeros of ``M^-1`` stay exact zeros)."""
    n = M.shape[0]
    comp = list(range(n))

    def root(i):
        while comp[i] != i:
            i = comp[i]
        return i

    for i in range(n):
        for j in range(n):
            if M[i, j] != 0.0 or M[j, i] != 0.0:
                comp[root(i)] = root(j)
    out = np.zeros_like(M)
    for r in {root(i) for i in range(n)}:
        idx = [i for i in range(n) if root(i) == r]
        out[np.ix_(idx, idx)] = np.linalg.inv(M[np.ix_(idx, idx)])
    return out


def _inverse(M) -> tuple:
    """``M^-1`` of a symmetric positive-definite 6x6 by Gauss-Jordan elimination written out on
    its entries (no pivoting needed): scalar arithmetic, which XLA folds when the entries are
    constants of the trace, and which a ``vmap`` over the parameters batches.

    Returns:
        6 rows of 6 entries.
    """
    n = len(M)
    A = [[M[i, j] for j in range(n)] + [1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    for col in range(n):
        inv_p = 1.0 / A[col][col]
        A[col] = [a * inv_p for a in A[col]]
        for i in range(n):
            if i != col:
                f = A[i][col]
                A[i] = [a - f * b for a, b in zip(A[i], A[col], strict=True)]
    return tuple(tuple(row[n:]) for row in A)


def _build_constants(p: Remus100Params, dv: Derived, inverse, entry) -> _Constants:
    Ms, MRBs = 0.5 * (dv.M + dv.M.T), 0.5 * (dv.MRB + dv.MRB.T)
    Minv = inverse(dv.M)

    def rows(A, k=6):
        return tuple(tuple(entry(A[i][j]) for j in range(6)) for i in range(k))

    kT2, kT1, kQ2, kQ1 = _propeller_coefficients(p)
    t, ks = 1 - p.t_prop, p.K_prop_scale
    A_fin = 2 * p.S_fin
    return _Constants(
        M=rows(Ms),
        M_RB1=rows(MRBs, 3),
        M_inv=rows(Minv),
        D_lin=tuple(entry(dv.D_lin[i]) for i in range(6)),
        fade=entry(p.fade),
        prop=tuple(entry(x) for x in (t * kT2, t * kT1, ks * kQ2, ks * kQ1)),
        lift=tuple(entry(x) for x in _lift_drag_coefficients(p, dv)),
        strips=(entry(p.L / N_STRIPS), entry(-0.5 * p.rho * p.diam * p.cd_2d)),
        moments=tuple(entry(x) for x in _moments(p, dv)),
        fins=tuple(
            entry(x)
            for x in (-0.5 * p.rho * A_fin * p.CL_delta_r, -0.5 * p.rho * A_fin * p.CL_delta_s, -p.L / 2)
        ),
        limits=tuple(entry(x) for x in (p.delta_max_r, p.delta_max_s, p.n_max)),
        lags=(entry(p.T_delta), entry(p.T_n)),
    )


@functools.lru_cache(maxsize=16)
def _known_constants(values: tuple) -> _Constants:
    """:class:`_Constants` as Python floats, from float64 NumPy (``M^-1`` formed once, blockwise)."""
    p = Remus100Params(*values)
    return _build_constants(p, derived(p, np), lambda M: _block_inverse(np.asarray(M, np.float64)), float)


def _constants(params: Remus100Params) -> _Constants:
    leaves = tuple(params)
    if not any(isinstance(v, jax.core.Tracer) for v in leaves) and all(np.ndim(v) == 0 for v in leaves):
        return _known_constants(tuple(float(v) for v in leaves))
    return _build_constants(params, derived(params), _inverse, lambda x: x)


def vector_field(
    state: Array, command: Array, current: Array, params: Remus100Params = Remus100Params()
) -> Array:
    """Time derivative of the REMUS 100 state, PythonVehicleSimulator's ``dynamics`` at c717e07.

    ``eta' = J(eta) nu``; ``nu' = nu_c' + M^-1 (tau + tau_ld + tau_cf - (C_RB + C_A) nu_r - D nu_r - g)``
    with ``nu_c = (V_c cos(beta_c - psi), V_c sin(beta_c - psi), 0, 0, 0, 0)`` [m/s],
    ``nu_c' = (r v_c, -r u_c, 0, 0, 0, 0)``, ``nu_r = nu - nu_c``, ``C_A`` with :data:`CA_ZEROED`
    removed, ``D = diag(D_lin)`` with surge and sway scaled by ``exp(-fade U_r)``;
    ``tau = ((1 - t) X_prop + X_r + X_s, Y_r, Z_s, K_prop_scale K_prop, L/2 Z_s, -L/2 Y_r)`` with
    ``Y_r = -rho/2 U_rh^2 A_r CL_r delta_r``, ``Z_s = -rho/2 U_rv^2 A_s CL_s delta_s``,
    ``X_r = Y_r delta_r``, ``X_s = Z_s delta_s``. The forces use the actual fin angles and rpm
    saturated at their limits; the actuators follow ``delta' = (delta_c - sat(delta)) / T_delta``,
    ``n' = (n_c - sat(n)) / T_n`` [rad/s, rpm/s]: within the limits his Euler lag update exactly;
    beyond them his step also snaps the state back to the limit, which a vector field cannot.

    Written componentwise, every operation elementwise over the batch (no matrix per case):
    ``C(nu_r) nu_r`` as cross products of ``h = sym(M) nu_r`` (:func:`_coriolis_rows`; since ``C``
    is linear in ``M``, ``C_RB + C_A`` is ``C(M)`` with the zeroed entries taken from ``M_RB``),
    ``M^-1`` applied as sums of its entries, ``R v`` one elementary rotation at a time, the
    current by angle addition, ``cos``/``sin`` of the angle of attack as ``(u_r, w_r)/|(u_r, w_r)|``,
    and the strip sum in closed form (:func:`cross_flow`). With parameters known at trace time,
    ``M^-1`` is formed once in float64 and the products with zero entries are left out. Exact to
    rounding against the matrix forms.

    Args:
        state: ``(x, y, z, phi, theta, psi, u, v, w, p, q, r, delta_r, delta_s, n)``, shape (15,)
            (or ``(15, *batch)``: a batch on the trailing axes, state-major).
        command: ``(delta_r_c, delta_s_c, n_c)`` [rad, rad, rpm], shape (3,) (or ``(3, *batch)``),
            not saturated.
        current: ``(V_c, beta_c)`` [m/s, rad], shape (2,) (or ``(2, *batch)``).
        params: :class:`Remus100Params` (pytree leaves).

    Returns:
        ``d state / dt``, shape (15,) (or ``(15, *batch)``).
    """
    k = _constants(params)
    phi, theta, psi, u, v, w, p, q, r = (state[i] for i in range(3, 12))
    V_c, beta_c = current[0], current[1]
    trig = once((jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta), jnp.cos(psi), jnp.sin(psi)))
    cp, sp = trig[4], trig[5]
    cb, sb = once((jnp.cos(beta_c), jnp.sin(beta_c)))
    u_c = V_c * (cb * cp + sb * sp)  # V_c cos(beta_c - psi)
    v_c = V_c * (sb * cp - cb * sp)  # V_c sin(beta_c - psi)
    u_r, v_r, w_r = u - u_c, v - v_c, w
    nu_r = (u_r, v_r, w_r, p, q, r)
    U = _safe_norm(u * u + v * v + w * w)
    U_rh_sq = u_r * u_r + v_r * v_r
    U_rv_sq = u_r * u_r + w_r * w_r
    U_r_sq = U_rh_sq + w_r * w_r
    alpha = _safe_atan2(w_r, u_r)
    ca, sa = _cos_sin_atan2(w_r, u_r)

    lim_r, lim_s, n_max = k.limits
    delta_r = jnp.clip(state[12], -lim_r, lim_r)
    delta_s = jnp.clip(state[13], -lim_s, lim_s)
    n = jnp.clip(state[14], -n_max, n_max)

    X_prop, K_prop = once(_propeller(n, U, *k.prop))
    X_ld, Z_ld = once(_lift_drag(alpha, ca, sa, U_r_sq, *k.lift))
    Y_cf, N_cf = once(_strip_sums(v_r, r, *k.strips))
    kr, ks, x_fin = k.fins
    Y_r = kr * U_rh_sq * delta_r
    Z_s = ks * U_rv_sq * delta_s
    tau = (
        X_prop + Y_r * delta_r + Z_s * delta_s + X_ld,
        Y_r + Y_cf,
        Z_s + Z_ld,
        K_prop,
        (-x_fin) * Z_s,
        x_fin * Y_r + N_cf,
    )

    h = [_dot(k.M[i], nu_r) for i in range(6)]
    h_rb1 = [_dot(k.M_RB1[i], nu_r) for i in range(3)]
    C_nu = _coriolis_rows(h, nu_r, CA_ZEROED, h_rb1)
    fade = jnp.exp(-k.fade * _safe_norm(U_r_sq))
    d = k.D_lin
    damp = (d[0] * fade * u_r, d[1] * fade * v_r, d[2] * w_r, d[3] * p, d[4] * q, d[5] * r)
    g = _restoring(trig, *k.moments)
    f = once([_dot([1.0, -1.0, -1.0, -1.0], [tau[i], C_nu[i], damp[i], g[i]]) for i in range(6)])
    acc = [_dot(k.M_inv[i], f) for i in range(6)]
    acc[0] = _sum(acc[0], r * v_c)
    acc[1] = _sum(acc[1], -(r * u_c))

    T_delta, T_n = k.lags
    act = (
        (command[0] - delta_r) * (1 / T_delta),
        (command[1] - delta_s) * (1 / T_delta),
        (command[2] - n) * (1 / T_n),
    )
    return _stack((*_kinematics(trig, (u, v, w, p, q, r)), *acc, *act))


def _stack(rows) -> Array:
    """The components as one array, rows first; a row that is a known 0 (a Python float) as zeros."""
    arrays = [o for o in rows if not isinstance(o, float)]
    shape = jnp.broadcast_shapes(*(jnp.shape(o) for o in arrays))
    dtype = jnp.result_type(*arrays)
    return jnp.stack(
        [jnp.full(shape, o, dtype) if isinstance(o, float) else jnp.broadcast_to(o, shape) for o in rows]
    )


def mass_matrix(params: Remus100Params = Remus100Params()) -> Array:
    """The 6-DOF mass matrix ``M = M_RB + M_A`` at the CO [kg, kg m, kg m^2], shape (6, 6)."""
    return derived(params).M


def surge_resistance(u: Array, params: Remus100Params = Remus100Params()) -> Array:
    """Hull resistance [N] in straight, level motion at relative speed ``u > 0`` (no fins, no current).

    ``X_res(u) = D_11 exp(-fade u) u + rho/2 S C_D0 u^2``: the faded linear damping plus the
    lift-drag model's drag at ``alpha = 0`` (cross-flow and fin drag vanish there).
    """
    dv = derived(params)
    return dv.D_lin[0] * jnp.exp(-params.fade * u) * u + 0.5 * params.rho * dv.S * dv.CD_0 * u**2


def steady_rpm(u_d: Array, params: Remus100Params = Remus100Params()) -> Array:
    """Propeller speed [rpm] that holds straight, level motion at ``u_d > 0`` [m/s] in still water.

    Solves ``(1 - t) X_prop(n, V_a = wake u_d) = X_res(u_d)`` for ``n > 0``: with ``n`` in rev/s,
    ``K_T0 n^2 + s (V_a/D) n - X_res/((1 - t) rho D^4) = 0``, ``s = (K_Tmax - K_T0)/J_max``.
    """
    p = params
    s = (p.KT_max - p.KT_0) / p.Ja_max
    b = s * p.wake * u_d / p.D_prop
    c = -surge_resistance(u_d, p) / ((1 - p.t_prop) * p.rho * p.D_prop**4)
    n = (-b + jnp.sqrt(b**2 - 4 * p.KT_0 * c)) / (2 * p.KT_0)
    return 60 * n


def can_hold(u_d: Array, params: Remus100Params = Remus100Params()) -> Array:
    """Whether REMUS can hold ``u_d`` [m/s] in still water: ``steady_rpm(u_d) <= n_max`` (bool)."""
    return steady_rpm(u_d, params) <= params.n_max


def design_model(
    u_d: Array,
    params: Remus100Params = Remus100Params(),
    surge: str = "secant",
    v_amp: Array = 0.0,
    r_amp: Array = 0.0,
) -> Vehicle:
    """The paper's 3-DOF design model reduced from REMUS at the design speed ``u_d`` [m/s].

    ``m11, m22, m33 = M[0,0], M[1,1], M[5,5]`` (rigid body plus added mass). Damping from the
    horizontal-plane forces in straight, level motion at ``u = u_d``, ``v = r = 0``, no current,
    fins at zero: ``d11 = X_res(u_d) / u_d`` (``surge="secant"``: the linear model's drag equals
    REMUS's at ``u_d``, so ``F_u = d11 u_d`` holds the speed) or ``d11 = dX_res/du(u_d)`` (``"tangent"``);
    ``d22 = -dY/dv = D_22 exp(-fade u_d)``, ``d33 = -dN/dr = D_66`` (the cross-flow sum's
    slopes vanish at ``v = r = 0``, and hull lift acts in the vertical plane only). With
    ``v_amp, r_amp > 0`` the cross-flow drag's secants at those amplitudes are added,
    ``-Y_cf(v_amp, 0)/v_amp`` and ``-N_cf(0, r_amp)/r_amp`` (an equivalent linearisation).

    Args:
        u_d: design speed [m/s], positive scalar.
        params: :class:`Remus100Params`.
        surge: ``"secant"`` or ``"tangent"``, how ``d11`` linearises the surge resistance.
        v_amp: sway speed [m/s] for the cross-flow secant; 0 (default) leaves it out.
        r_amp: yaw rate [rad/s] for the cross-flow secant; 0 (default) leaves it out.

    Returns:
        :class:`auvjax.systems.params.Vehicle` [kg, kg, kg m^2, kg/s, kg/s, kg m^2/s].
    """
    dv = derived(params)
    M = dv.M
    if surge == "secant":
        d11 = surge_resistance(u_d, params) / u_d
    elif surge == "tangent":
        e = jnp.exp(-params.fade * u_d)
        d11 = dv.D_lin[0] * e * (1 - params.fade * u_d) + params.rho * dv.S * dv.CD_0 * u_d
    else:
        raise ValueError(f"surge must be 'secant' or 'tangent', got {surge!r}")
    v_amp, r_amp = jnp.asarray(v_amp, float), jnp.asarray(r_amp, float)
    v_safe, r_safe = jnp.where(v_amp > 0, v_amp, 1.0), jnp.where(r_amp > 0, r_amp, 1.0)
    d22_cf = jnp.where(v_amp > 0, -cross_flow(v_safe, 0.0, params)[0] / v_safe, 0.0)
    d33_cf = jnp.where(r_amp > 0, -cross_flow(0.0, r_safe, params)[1] / r_safe, 0.0)
    d22 = dv.D_lin[1] * jnp.exp(-params.fade * u_d) + d22_cf
    d33 = dv.D_lin[5] + d33_cf
    return Vehicle(m11=M[0, 0], m22=M[1, 1], m33=M[5, 5], d11=d11, d22=d22, d33=d33)
