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

import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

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


def _skew(a: Array) -> Array:
    """Skew-symmetric ``S(a)`` with ``S(a) b = a x b``; ``a`` of shape (3,), result (3, 3)."""
    z = jnp.zeros_like(a[0])
    return jnp.array([[z, -a[2], a[1]], [a[2], z, -a[0]], [-a[1], a[0], z]])


def _safe_norm(sq: Array) -> Array:
    """``sqrt(sq)`` with a zero (not NaN) gradient at ``sq = 0``."""
    ok = sq > 0.0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1.0)), 0.0)


def _safe_atan2(y: Array, x: Array) -> Array:
    """``atan2(y, x)``, 0 at the origin with a zero (not NaN) gradient there."""
    ok = (x * x + y * y) > 0.0
    return jnp.where(ok, jnp.arctan2(jnp.where(ok, y, 0.0), jnp.where(ok, x, 1.0)), 0.0)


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


def lamb_k_factors(params: Remus100Params) -> tuple[Array, Array, Array]:
    """Lamb's k-factors of a prolate spheroid with semi-axes ``a = L/2 > b = diam/2``.

    ``e = sqrt(1 - (b/a)^2)``, ``alpha_0 = 2 (1 - e^2)/e^3 (ln((1+e)/(1-e))/2 - e)``,
    ``beta_0 = 1/e^2 - (1 - e^2)/(2 e^3) ln((1+e)/(1-e))``, ``k1 = alpha_0/(2 - alpha_0)``,
    ``k2 = beta_0/(2 - beta_0)``,
    ``k' = e^4 (beta_0 - alpha_0) / ((2 - e^2)(2 e^2 - (2 - e^2)(beta_0 - alpha_0)))``.

    Returns:
        ``(k1, k2, k_prime)`` [-], scalars.
    """
    a, b = params.L / 2, params.diam / 2
    e = jnp.sqrt(1 - (b / a) ** 2)
    log = jnp.log((1 + e) / (1 - e))
    alpha_0 = (2 * (1 - e**2) / e**3) * (0.5 * log - e)
    beta_0 = 1 / e**2 - (1 - e**2) / (2 * e**3) * log
    k1 = alpha_0 / (2 - alpha_0)
    k2 = beta_0 / (2 - beta_0)
    k_prime = e**4 * (beta_0 - alpha_0) / ((2 - e**2) * (2 * e**2 - (2 - e**2) * (beta_0 - alpha_0)))
    return k1, k2, k_prime


def derived(params: Remus100Params) -> Derived:
    """Mass, inertia, areas and damping of the spheroid hull, Fossen 2021 Sec. 8.4.2.

    ``m = 4/3 pi rho a b^2`` [kg], ``I_x = 2/5 m b^2``, ``I_y = I_z = 1/5 m (a^2 + b^2)`` [kg m^2];
    ``M_RB = H(r_bg)^T diag(m, m, m, I_x, I_y, I_z) H(r_bg)``;
    ``M_A = diag(m k1, m k2, m k2, r44 I_x, k' I_y, k' I_y)``;
    ``D = diag(M11/T_surge, M22/T_sway, M33/T_heave, 2 zeta_roll w_roll M44, 2 zeta_pitch w_pitch M55,
    M66/T_yaw)`` with ``w_{roll,pitch} = sqrt(W (z_g - z_b) / M_{44,55})`` [rad/s].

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
    MRB_CG = jnp.diag(jnp.stack([m, m, m, Ix, Iy, Iy]))
    r_bg = jnp.stack([jnp.asarray(p.x_g, float), jnp.asarray(p.y_g, float), jnp.asarray(p.z_g, float)])
    H = jnp.eye(6).at[0:3, 3:6].set(_skew(r_bg).T)
    MRB = H.T @ MRB_CG @ H
    k1, k2, k_prime = lamb_k_factors(p)
    MA = jnp.diag(jnp.stack([m * k1, m * k2, m * k2, p.r44 * Ix, k_prime * Iy, k_prime * Iy]))
    M = MRB + MA
    W = m * p.g
    B = p.B_over_W * W
    # his natural frequencies use W for both weight and buoyancy (W = B)
    w_roll = jnp.sqrt(W * (p.z_g - p.z_b) / M[3, 3])
    w_pitch = jnp.sqrt(W * (p.z_g - p.z_b) / M[4, 4])
    D_lin = jnp.stack(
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


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def coriolis_force(M: Array, nu: Array, zeroed: tuple = ()) -> Array:
    """``C(nu) nu`` for :func:`coriolis`'s ``C``, as cross products (no 6x6 matrix per case):
    ``(-h1 x nu2, -h1 x nu1 - h2 x nu2)`` with ``h = sym(M) nu``, less ``C[i, j] nu_j`` for the
    entries ``(i, j)`` of ``zeroed`` (the model's zeroed ``C_A`` entries, :data:`CA_ZEROED`).

    Args:
        M: mass matrix, shape (6, 6). nu: velocity, shape (6,). zeroed: ``(row, column)`` pairs.

    Returns:
        ``C nu``, shape (6,).
    """
    M = 0.5 * (M + M.T)
    h = M @ nu
    h1, h2, v1, v2 = h[0:3], h[3:6], nu[0:3], nu[3:6]
    top = [-c for c in _cross(h1, v2)]
    bottom = [-a - b for a, b in zip(_cross(h1, v1), _cross(h2, v2), strict=True)]
    out = top + bottom
    # C's off-diagonal blocks are -S(h1): entry (i, j) of -S(a) is a[k] with sign by (i, j)
    neg_skew = {(0, 1): (2, 1.0), (0, 2): (1, -1.0), (1, 0): (2, -1.0), (1, 2): (0, 1.0), (2, 0): (1, 1.0),
                (2, 1): (0, -1.0)}  # fmt: skip
    for i, j in zeroed:
        bi, bj = i % 3, j % 3
        if (i < 3) == (j < 3) or (bi, bj) not in neg_skew:  # (only the h1 blocks are zeroed here)
            raise ValueError(f"cannot zero C[{i}, {j}]")
        k, sign = neg_skew[(bi, bj)]
        out[i] = out[i] - sign * h1[k] * nu[j]
    return jnp.stack(out)


#: Entries of ``C_A`` that his model sets to zero (pitch quadratic terms, Munk moment in yaw).
CA_ZEROED = ((4, 0), (0, 4), (4, 2), (2, 4), (5, 0), (0, 5), (5, 1), (1, 5))
_CA_MASK = np.ones((6, 6))
_CA_MASK[tuple(zip(*CA_ZEROED, strict=True))] = 0.0


def _rotation_rows(phi: Array, theta: Array, psi: Array) -> tuple:
    """The rows of :func:`rotation`'s ``R``, entry by entry (what :func:`kinematics` multiplies out)."""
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


def kinematics(eta: Array, nu: Array) -> Array:
    """``eta' = J(eta) nu``: ``p' = R(phi, theta, psi) (u, v, w)``, ``Theta' = T(phi, theta) (p, q, r)``.

    Args:
        eta: ``(x, y, z, phi, theta, psi)`` [m, rad], shape (6,).
        nu: ``(u, v, w, p, q, r)`` over ground [m/s, rad/s], shape (6,).

    Returns:
        ``eta'`` [m/s, rad/s], shape (6,).
    """
    phi, theta, psi = eta[3], eta[4], eta[5]
    cf, sf, ct, st = jnp.cos(phi), jnp.sin(phi), jnp.cos(theta), jnp.sin(theta)
    u, v, w, p, q, r = (nu[i] for i in range(6))
    # R (u, v, w) and T(phi, theta) (p, q, r), written out (no 3x3 matrices per case)
    lin = [a * u + b * v + c * w for a, b, c in _rotation_rows(phi, theta, psi)]
    return jnp.stack([*lin, p + (sf * q + cf * r) * st / ct, cf * q - sf * r, (sf * q + cf * r) / ct])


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
    p = params
    n = n_rpm / 60
    Va = p.wake * U
    an = jnp.abs(n)
    slope_T = (p.KT_max - p.KT_0) / p.Ja_max
    slope_Q = (p.KQ_max - p.KQ_0) / p.Ja_max
    fwd = n > 0
    X = p.rho * p.D_prop**4 * (p.KT_0 * an * n + jnp.where(fwd, slope_T * (Va / p.D_prop) * an, 0.0))
    K = p.rho * p.D_prop**5 * (p.KQ_0 * an * n + jnp.where(fwd, slope_Q * (Va / p.D_prop) * an, 0.0))
    return X, K


def lift_drag(alpha: Array, U_r_sq: Array, params: Remus100Params, dv: Derived) -> tuple[Array, Array]:
    """Hull lift and drag in {b}, surge and heave (his ``forceLiftDrag`` with ``b = diam``, ``sigma = 0``).

    ``AR = diam^2/S``, ``C_L = pi AR / (1 + sqrt(1 + (AR/2)^2)) alpha``,
    ``C_D = C_D0 + C_L^2 / (pi e AR)``, ``F = rho U_r^2 S C / 2``;
    ``X = -cos(alpha) F_D + sin(alpha) F_L``, ``Z = -sin(alpha) F_D - cos(alpha) F_L`` [N].

    Returns:
        ``(X, Z)`` [N].
    """
    AR = params.diam**2 / dv.S
    CL = math.pi * AR / (1 + jnp.sqrt(1 + (AR / 2) ** 2)) * alpha
    CD = dv.CD_0 + CL**2 / (math.pi * params.oswald * AR)
    q = 0.5 * params.rho * U_r_sq * dv.S
    F_drag, F_lift = q * CD, q * CL
    ca, sa = jnp.cos(alpha), jnp.sin(alpha)
    return -ca * F_drag + sa * F_lift, -sa * F_drag - ca * F_lift


def cross_flow(v_r: Array, r: Array, params: Remus100Params) -> tuple[Array, Array]:
    """Cross-flow drag by strip theory (his ``crossFlowDrag`` with ``B = T = diam``), sway [N] and yaw [N m].

    ``Y = -rho/2 T C_D2D dx sum_i |v_r + x_i r| (v_r + x_i r)``, ``N = -rho/2 T C_D2D dx sum_i x_i |.|(.)``
    over the 21 points ``x_i = -L/2 + i dx``, ``i = 0..20``, ``dx = L/20`` (every point weighs ``dx``).

    Returns:
        ``(Y, N)``.
    """
    dx = params.L / N_STRIPS
    x = -params.L / 2 + dx * jnp.arange(N_STRIPS + 1)
    x = jnp.reshape(x, x.shape + (1,) * jnp.ndim(v_r + r))  # (the strips first: batches trail)
    s = v_r + x * r
    ucf = jnp.abs(s) * s
    k = -0.5 * params.rho * params.diam * params.cd_2d * dx
    return k * jnp.sum(ucf, axis=0), k * jnp.sum(x * ucf, axis=0)


def restoring(phi: Array, theta: Array, params: Remus100Params, dv: Derived) -> Array:
    """Restoring forces about the CO, Fossen 2021 Ch. 4 (his ``gvect``), shape (6,) [N, N m]."""
    W, B, p = dv.W, dv.B, params
    st, ct, sf, cf = jnp.sin(theta), jnp.cos(theta), jnp.sin(phi), jnp.cos(phi)
    xw, yw, zw = p.x_g * W - p.x_b * B, p.y_g * W - p.y_b * B, p.z_g * W - p.z_b * B
    return jnp.stack(
        [
            (W - B) * st,
            -(W - B) * ct * sf,
            -(W - B) * ct * cf,
            -yw * ct * cf + zw * ct * sf,
            zw * st + xw * ct * cf,
            -xw * ct * sf - yw * st,
        ]
    )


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
    p = params
    dv = derived(p)
    eta, nu = state[0:6], state[6:12]
    V_c, beta_c = current[0], current[1]
    psi, r = eta[5], nu[5]
    u_c = V_c * jnp.cos(beta_c - psi)
    v_c = V_c * jnp.sin(beta_c - psi)
    zero = jnp.zeros_like(u_c)
    nu_c = jnp.stack([u_c, v_c, zero, zero, zero, zero])
    dnu_c = jnp.stack([r * v_c, -r * u_c, zero, zero, zero, zero])
    nu_r = nu - nu_c
    u_r, v_r, w_r = nu_r[0], nu_r[1], nu_r[2]
    alpha = _safe_atan2(w_r, u_r)
    U = _safe_norm(nu[0] ** 2 + nu[1] ** 2 + nu[2] ** 2)
    U_r_sq = u_r**2 + v_r**2 + w_r**2
    U_r = _safe_norm(U_r_sq)

    delta_r = jnp.clip(state[12], -p.delta_max_r, p.delta_max_r)
    delta_s = jnp.clip(state[13], -p.delta_max_s, p.delta_max_s)
    n = jnp.clip(state[14], -p.n_max, p.n_max)

    X_prop, K_prop = propeller(n, U, p)

    C_nu = coriolis_force(dv.MRB, nu_r) + coriolis_force(dv.MA, nu_r, CA_ZEROED)
    fade = jnp.exp(-p.fade * U_r)
    one = jnp.ones_like(fade)
    D_diag = jnp.reshape(dv.D_lin, (6,) + (1,) * fade.ndim) * jnp.stack([fade, fade, one, one, one, one])

    X_ld, Z_ld = lift_drag(alpha, U_r_sq, p, dv)
    Y_cf, N_cf = cross_flow(v_r, nu_r[5], p)
    g = restoring(eta[3], eta[4], p, dv)

    U_rh_sq = u_r**2 + v_r**2
    U_rv_sq = u_r**2 + w_r**2
    A_fin = 2 * p.S_fin
    Y_r = -0.5 * p.rho * U_rh_sq * A_fin * p.CL_delta_r * delta_r
    Z_s = -0.5 * p.rho * U_rv_sq * A_fin * p.CL_delta_s * delta_s
    X_r = Y_r * delta_r
    X_s = Z_s * delta_s
    x_fin = -p.L / 2
    tau = jnp.stack(
        [
            (1 - p.t_prop) * X_prop + X_r + X_s + X_ld,
            Y_r + Y_cf,
            Z_s + Z_ld,
            p.K_prop_scale * K_prop,
            -x_fin * Z_s,
            x_fin * Y_r + N_cf,
        ]
    )
    tau_sum = tau - C_nu - D_diag * nu_r - g
    nu_dot = dnu_c + jnp.linalg.solve(dv.M, tau_sum)

    act_dot = jnp.stack(
        [(command[0] - delta_r) / p.T_delta, (command[1] - delta_s) / p.T_delta, (command[2] - n) / p.T_n]
    )
    return jnp.concatenate([kinematics(eta, nu), nu_dot, act_dot])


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
