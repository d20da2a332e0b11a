"""An independent plain-NumPy REMUS 100 vector field, batch-vectorised: the truth peer of
:func:`auvjax.systems.remus100.vector_field` (tests/test_remus_numpy.py) and the NumPy batch
peer of ``auvjax bench --plant remus100`` and ``benchmarks/remus_speed.py``. It imports nothing
of auvjax.

Written from ``docs/remus100.md`` and Fossen's equations (PythonVehicleSimulator c717e07,
``vehicles/remus100.py`` and ``lib/gnc.py``; Fossen 2021, Sec. 8.4.2), not from auvjax's port. It
follows Fossen's own forms where his differ from auvjax's: the inverse mass matrix is formed once
(his ``Minv``) and multiplied, Hoerner's coefficient is ``np.interp`` over his whole table, the
added-mass Coriolis matrix is the full ``m2c`` product minus the eight zeroed entries' terms, and
the Coriolis products are written as cross products (``C(nu) nu = (nu2 x a1, nu1 x a1 + nu2 x a2)``,
``a1 = M11 nu1 + M12 nu2``, ``a2 = M21 nu1 + M22 nu2``), which is ``m2c(M, nu) @ nu`` exactly.

Layout: every batch array is components-first, shape ``(15, N)`` for the state, ``(3, N)`` for
the command and ``(2, N)`` for the current (a single vehicle's 1-D vectors work too, and anything
that broadcasts against ``(N,)``). :func:`vector_field_rows` takes and returns ``(N, 15)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Hoerner's 2-D cross-flow coefficient table (gnc.Hoerner): B/(2T) against C_D.
HOERNER_B2T = np.array(
    [0.0109, 0.1766, 0.3530, 0.4519, 0.4728, 0.4929, 0.4933, 0.5585, 0.6464, 0.8336,
     0.9880, 1.3081, 1.6392, 1.8600, 2.3129, 2.6000, 3.0088, 3.4508, 3.7379, 4.0031]
)  # fmt: skip
HOERNER_CD = np.array(
    [1.9661, 1.9657, 1.8976, 1.7872, 1.5837, 1.2786, 1.2108, 1.0836, 0.9986, 0.8796,
     0.8284, 0.7599, 0.6914, 0.6571, 0.6307, 0.5962, 0.5868, 0.5859, 0.5599, 0.5593]
)  # fmt: skip

#: The added-mass Coriolis entries Fossen sets to zero (row, column).
ZEROED = ((4, 0), (0, 4), (4, 2), (2, 4), (5, 0), (0, 5), (5, 1), (1, 5))


def skew(a):
    """Fossen's ``Smtrx``: ``S(a) b = a x b`` (a 3-vector, 3x3 result)."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


@dataclass
class Remus:
    """REMUS 100's constants (Fossen's values at c717e07) and what is built from them once."""

    rho: float = 1026.0
    g: float = 9.81
    L: float = 1.6
    diam: float = 0.19
    r_bg: tuple = (0.0, 0.0, 0.02)
    r_bb: tuple = (0.0, 0.0, 0.0)
    Cd: float = 0.42
    r44: float = 0.3
    S_fin: float = 0.00665
    CL_delta_r: float = 0.5
    CL_delta_s: float = 0.7
    T_surge: float = 20.0
    T_sway: float = 20.0
    T_heave: float = 20.0
    T_yaw: float = 1.0
    zeta_roll: float = 0.3
    zeta_pitch: float = 0.8
    oswald: float = 0.7
    delta_max: float = 15.0 * math.pi / 180.0
    n_max: float = 1525.0
    T_delta: float = 0.1
    T_n: float = 1.0
    D_prop: float = 0.14
    t_prop: float = 0.1
    Ja_max: float = 0.6632
    KT_0: float = 0.4566
    KQ_0: float = 0.0700
    KT_max: float = 0.1798
    KQ_max: float = 0.0312
    n_strips: int = 20

    def __post_init__(self):
        a, b = self.L / 2, self.diam / 2
        self.S = 0.7 * self.L * self.diam
        self.CD_0 = self.Cd * math.pi * b**2 / self.S
        m = 4 / 3 * math.pi * self.rho * a * b**2
        Ix = 2 / 5 * m * b**2
        Iy = 1 / 5 * m * (a**2 + b**2)
        H = np.eye(6)
        H[0:3, 3:6] = skew(np.asarray(self.r_bg, float)).T
        self.MRB = H.T @ np.diag([m, m, m, Ix, Iy, Iy]) @ H
        e = math.sqrt(1 - (b / a) ** 2)
        log = math.log((1 + e) / (1 - e))
        alpha_0 = 2 * (1 - e**2) / e**3 * (0.5 * log - e)
        beta_0 = 1 / e**2 - (1 - e**2) / (2 * e**3) * log
        k1 = alpha_0 / (2 - alpha_0)
        k2 = beta_0 / (2 - beta_0)
        kp = e**4 * (beta_0 - alpha_0) / ((2 - e**2) * (2 * e**2 - (2 - e**2) * (beta_0 - alpha_0)))
        self.MA = np.diag([m * k1, m * k2, m * k2, self.r44 * Ix, kp * Iy, kp * Iy])
        self.M = self.MRB + self.MA
        self.Minv = np.linalg.inv(self.M)
        self.m = m
        self.W = m * self.g
        self.B = self.W
        dz = self.r_bg[2] - self.r_bb[2]
        w_roll = math.sqrt(self.W * dz / self.M[3, 3])
        w_pitch = math.sqrt(self.W * dz / self.M[4, 4])
        Md = np.diag(self.M)
        self.D_lin = np.array(
            [
                Md[0] / self.T_surge,
                Md[1] / self.T_sway,
                Md[2] / self.T_heave,
                Md[3] * 2 * self.zeta_roll * w_roll,
                Md[4] * 2 * self.zeta_pitch * w_pitch,
                Md[5] / self.T_yaw,
            ]
        )
        self.AR = self.diam**2 / self.S
        self.CL_alpha = math.pi * self.AR / (1 + math.sqrt(1 + (self.AR / 2) ** 2))
        self.cd_2d = float(np.interp(self.diam / (2 * self.diam), HOERNER_B2T, HOERNER_CD))
        dx = self.L / self.n_strips
        self.dx = dx
        self.x_strip = -self.L / 2 + dx * np.arange(self.n_strips + 1)


def _cross(a, b):
    """Row-wise cross product of two 3-lists of batch arrays."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def coriolis_times(M, nu, zeroed=()):
    """``m2c(M, nu) @ nu`` with the entries ``zeroed`` of ``m2c(M, nu)`` set to 0 first.

    ``nu``: 6 batch arrays. ``C = [[0, -S(a1)], [-S(a1), -S(a2)]]`` with ``a1 = M11 nu1 + M12 nu2``,
    ``a2 = M21 nu1 + M22 nu2`` (``M`` symmetrised, as ``m2c`` does), so ``C nu = (nu2 x a1,
    nu1 x a1 + nu2 x a2)``; a zeroed entry ``(i, j)`` removes ``C[i, j] nu[j]`` from row ``i``.
    """
    Ms = 0.5 * (M + M.T)
    a = [sum(float(Ms[i, j]) * nu[j] for j in range(6) if Ms[i, j] != 0.0) for i in range(6)]
    a = [x if not isinstance(x, int) else 0.0 * nu[0] for x in a]
    a1, a2 = a[0:3], a[3:6]
    nu1, nu2 = nu[0:3], nu[3:6]
    top = _cross(nu2, a1)
    bottom = [x + y for x, y in zip(_cross(nu1, a1), _cross(nu2, a2), strict=True)]
    out = list(top) + bottom
    if zeroed:
        # -S(a1) as entries: [[0, a1z, -a1y], [-a1z, 0, a1x], [a1y, -a1x, 0]]; the same block
        # stands at rows 0:3, columns 3:6 and at rows 3:6, columns 0:3.
        def neg_s(v, i, j):
            return {
                (0, 1): v[2],
                (0, 2): -v[1],
                (1, 0): -v[2],
                (1, 2): v[0],
                (2, 0): v[1],
                (2, 1): -v[0],
            }.get((i, j), 0.0)

        for i, j in zeroed:
            if i < 3 <= j:
                c = neg_s(a1, i, j - 3)
            elif j < 3 <= i:
                c = neg_s(a1, i - 3, j)
            elif i >= 3 and j >= 3:
                c = neg_s(a2, i - 3, j - 3)
            else:
                c = 0.0
            out[i] = out[i] - c * nu[j]
    return out


def vector_field(state, command, current, rm: Remus | None = None, xp=np):
    """``d state / dt`` of REMUS 100, components first.

    Args:
        state: ``(x, y, z, phi, theta, psi, u, v, w, p, q, r, delta_r, delta_s, n)``, shape
            ``(15, ...)``; ``u .. r`` over ground in {b}; fins [rad], propeller [rpm].
        command: ``(delta_r_c, delta_s_c, n_c)`` [rad, rad, rpm], shape ``(3, ...)``.
        current: ``(V_c, beta_c)`` [m/s, rad], shape ``(2, ...)``.
        rm: the constants (:class:`Remus` defaults).
        xp: the array namespace: NumPy, or ``jax.numpy`` to trace the same forms with JAX (then the
            arrays keep their dtype; with NumPy they are float64).

    Returns:
        an array of ``state``'s shape.
    """
    rm = rm or _DEFAULT
    if xp is np:
        s, cmd, cur = (np.asarray(a, float) for a in (state, command, current))
    else:
        s, cmd, cur = (xp.asarray(a) for a in (state, command, current))
    x, y, z, phi, theta, psi, u, v, w, p, q, r, dr, ds, n = s
    V_c, beta_c = cur[0], cur[1]

    u_c = V_c * xp.cos(beta_c - psi)
    v_c = V_c * xp.sin(beta_c - psi)
    u_r, v_r, w_r = u - u_c, v - v_c, w
    nu_r = [u_r, v_r, w_r, p, q, r]
    alpha = xp.arctan2(w_r, u_r)
    U = xp.sqrt(u * u + v * v + w * w)
    U_r2 = u_r * u_r + v_r * v_r + w_r * w_r
    U_r = xp.sqrt(U_r2)

    # actual actuator states at their limits (his sign(.) * max when |.| >= max)
    dr = xp.clip(dr, -rm.delta_max, rm.delta_max)
    ds = xp.clip(ds, -rm.delta_max, rm.delta_max)
    n = xp.clip(n, -rm.n_max, rm.n_max)

    # propeller
    n_rps = n / 60.0
    Va = 0.944 * U
    fwd = n_rps > 0
    lin = xp.where(fwd, Va / rm.D_prop * xp.abs(n_rps), 0.0)
    quad = xp.abs(n_rps) * n_rps
    X_prop = rm.rho * rm.D_prop**4 * (rm.KT_0 * quad + (rm.KT_max - rm.KT_0) / rm.Ja_max * lin)
    K_prop = rm.rho * rm.D_prop**5 * (rm.KQ_0 * quad + (rm.KQ_max - rm.KQ_0) / rm.Ja_max * lin)

    # Coriolis and centripetal, linear damping
    c_rb = coriolis_times(rm.MRB, nu_r)
    c_a = coriolis_times(rm.MA, nu_r, ZEROED)
    fade = xp.exp(-3.0 * U_r)
    d = [float(x) for x in rm.D_lin]
    damp = [d[0] * fade, d[1] * fade] + d[2:]

    # hull lift and drag
    CL = rm.CL_alpha * alpha
    CD = rm.CD_0 + CL**2 / (math.pi * rm.oswald * rm.AR)
    q_dyn = 0.5 * rm.rho * U_r2 * rm.S
    F_drag, F_lift = q_dyn * CD, q_dyn * CL
    ca, sa = xp.cos(alpha), xp.sin(alpha)
    X_ld = ca * (-F_drag) - sa * (-F_lift)
    Z_ld = sa * (-F_drag) + ca * (-F_lift)

    # cross-flow drag, his strip loop as one sum over the 21 points
    xs = xp.asarray(rm.x_strip.reshape((-1,) + (1,) * np.ndim(v_r)), v_r.dtype)
    vl = v_r + xs * r
    ucf = xp.abs(vl) * vl
    k_cf = 0.5 * rm.rho * rm.diam * rm.cd_2d * rm.dx
    Y_cf = -k_cf * ucf.sum(axis=0)
    N_cf = -k_cf * (xs * ucf).sum(axis=0)

    # restoring (gvect)
    sth, cth, sph, cph = xp.sin(theta), xp.cos(theta), xp.sin(phi), xp.cos(phi)
    W, B = rm.W, rm.B
    xg, yg, zg = rm.r_bg
    xb, yb, zb = rm.r_bb
    g = [
        (W - B) * sth,
        -(W - B) * cth * sph,
        -(W - B) * cth * cph,
        -(yg * W - yb * B) * cth * cph + (zg * W - zb * B) * cth * sph,
        (zg * W - zb * B) * sth + (xg * W - xb * B) * cth * cph,
        -(xg * W - xb * B) * cth * sph - (yg * W - yb * B) * sth,
    ]

    # fins at x = -L/2
    U_rh2 = u_r * u_r + v_r * v_r
    U_rv2 = u_r * u_r + w_r * w_r
    A_r = A_s = 2 * rm.S_fin
    Y_r = -0.5 * rm.rho * U_rh2 * A_r * rm.CL_delta_r * dr
    Z_s = -0.5 * rm.rho * U_rv2 * A_s * rm.CL_delta_s * ds
    X_r = -0.5 * rm.rho * U_rh2 * A_r * rm.CL_delta_r * dr**2
    X_s = -0.5 * rm.rho * U_rv2 * A_s * rm.CL_delta_s * ds**2
    x_fin = -rm.L / 2
    tau = [
        (1 - rm.t_prop) * X_prop + X_r + X_s + X_ld,
        Y_r + Y_cf,
        Z_s + Z_ld,
        K_prop / 10.0,
        -x_fin * Z_s,
        x_fin * Y_r + N_cf,
    ]
    tau_sum = [tau[i] - c_rb[i] - c_a[i] - damp[i] * nu_r[i] - g[i] for i in range(6)]
    acc = [sum(float(rm.Minv[i, j]) * tau_sum[j] for j in range(6)) for i in range(6)]
    acc[0] = acc[0] + r * v_c
    acc[1] = acc[1] - r * u_c

    # kinematics: p' = Rzyx (u, v, w), Theta' = Tzyx (p, q, r)
    cps, sps = xp.cos(psi), xp.sin(psi)
    x_dot = cps * cth * u + (-sps * cph + cps * sth * sph) * v + (sps * sph + cps * cph * sth) * w
    y_dot = sps * cth * u + (cps * cph + sph * sth * sps) * v + (-cps * sph + sth * sps * cph) * w
    z_dot = -sth * u + cth * sph * v + cth * cph * w
    phi_dot = p + sph * sth / cth * q + cph * sth / cth * r
    theta_dot = cph * q - sph * r
    psi_dot = sph / cth * q + cph / cth * r

    act = [(cmd[0] - dr) / rm.T_delta, (cmd[1] - ds) / rm.T_delta, (cmd[2] - n) / rm.T_n]
    out = [x_dot, y_dot, z_dot, phi_dot, theta_dot, psi_dot] + acc + act
    shape = np.broadcast_shapes(*(np.shape(o) for o in out))
    return xp.stack([xp.broadcast_to(o, shape) for o in out])


def vector_field_rows(state, command, current, rm: Remus | None = None):
    """:func:`vector_field` for rows of cases: ``(N, 15)``, ``(N, 3)``, ``(N, 2)`` -> ``(N, 15)``."""
    return vector_field(np.asarray(state).T, np.asarray(command).T, np.asarray(current).T, rm).T


def rk4(state, command, current, dt, n_steps, rm: Remus | None = None):
    """``n_steps`` classical RK4 steps of the batch at fixed command and current (components first)."""
    s = np.array(state, float)
    h = float(dt)
    for _ in range(n_steps):
        k1 = vector_field(s, command, current, rm)
        k2 = vector_field(s + 0.5 * h * k1, command, current, rm)
        k3 = vector_field(s + 0.5 * h * k2, command, current, rm)
        k4 = vector_field(s + h * k3, command, current, rm)
        s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


_DEFAULT = Remus()
