"""A slow, plain-NumPy closed loop written from SPEC.md in matrix form (Fossen's 3-DOF notation).

Nothing of auvjax's dynamics is imported here: the plant is M nu' = tau - C(nu) nu - D nu with
eta' = R(psi) nu + current, the errors are R(psi)^T (p - p_d), and their rates come from
differentiating that product, not from eq. (2).
"""

import math

import numpy as np

import auvjax.studies.paper

M11, M22, M33, D11, D22, D33 = 50.0, 31.43, 30.0, 30.0, 262.0, 80.0
K1, K3, K4 = 1.0, 3.0, 2.0
K2 = K1 * M11 / M22
V_C, BETA_C = 0.01, math.pi / 3
M = np.diag([M11, M22, M33])
D = np.diag([D11, D22, D33])


def rot(psi):
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


def coriolis(nu):
    u, v, _ = nu
    return np.array([[0.0, 0.0, -M22 * v], [0.0, 0.0, M11 * u], [M22 * v, -M11 * u, 0.0]])


def body_rates(nu, tau):
    return np.linalg.solve(M, tau - coriolis(nu) @ nu - D @ nu)


def controls(s, d):
    """Laws (3), (4) from SPEC.md; s, d are 6-vectors (x, y, psi, u, v, r)."""
    p, psi, nu = s[:2], s[2], s[3:]
    p_d, psi_d, nu_d = d[:2], d[2], d[3:]
    u, v, r = nu
    u_d, v_d, r_d = nu_d
    current = V_C * np.array([math.cos(BETA_C), math.sin(BETA_C)])
    u_c, v_c = rot(psi).T @ current
    # reference inputs that keep u_d, r_d constant
    tau_d = D @ nu_d + coriolis(nu_d) @ nu_d
    tau_d[1] = 0.0
    # errors and their exact rates by the product rule on R(psi)^T (p - p_d)
    S = np.array([[0.0, -1.0], [1.0, 0.0]])
    pe = rot(psi).T @ (p - p_d)
    p_dot = rot(psi) @ nu[:2] + current
    p_d_dot = rot(psi_d) @ nu_d[:2]
    pe_dot = -r * S @ pe + rot(psi).T @ (p_dot - p_d_dot)
    x_e, y_e = pe
    psi_e, u_e, v_e, r_e = psi - psi_d, u - u_d, v - v_d, r - r_d
    z = x_e - K1 * y_e - v_c / r_d
    # d/dt (v_c / r_d) with v_c = [-sin psi, cos psi] . current
    dv_c = -r * np.array([math.cos(psi), math.sin(psi)]) @ current
    z_dot = pe_dot[0] - K1 * pe_dot[1] - dv_c / r_d
    z_u = u_e + K2 * z
    F_u = (
        tau_d[0]
        + M22 * v_e
        - M11 * z
        - M22 * (v * r - v_d * r_d)
        + D11 * u_e
        - K2 * M11 * z_dot
        - K3 * M11 * z_u
    )
    F_r = tau_d[2] - (M11 - M22) * (u * v - u_d * v_d) + D33 * r_e - M33 * psi_e - K4 * M33 * r_e
    return np.array([F_u, 0.0, F_r]), tau_d, current, u_c


def rhs(y):
    s, d = y[:6], y[6:]
    tau, tau_d, current, _ = controls(s, d)
    ds = np.concatenate([rot(s[2]) @ s[3:5] + current, [s[5]], body_rates(s[3:], tau)])
    dd = np.concatenate([rot(d[2]) @ d[3:5], [d[5]], body_rates(d[3:], tau_d)])
    return np.concatenate([ds, dd])


def simulate_numpy(y0, dt, n):
    ys = [np.asarray(y0, float)]
    for _ in range(n):
        y = ys[-1]
        a = rhs(y)
        b = rhs(y + dt / 2 * a)
        c = rhs(y + dt / 2 * b)
        e = rhs(y + dt * c)
        ys.append(y + dt / 6 * (a + 2 * b + 2 * c + e))
    return np.array(ys)


def test_numpy_reference_agrees_with_jax_along_the_paper_scenario():
    y0 = [1.0, 2.0, 0.0, 1.0, 0.0, 1.0, 3.0, 5.0, math.pi / 6, 5.0, 0.0, 0.4]
    ref = simulate_numpy(y0, 0.01, 3000)
    df = auvjax.studies.paper.timeseries(auvjax.studies.paper.run(dt=0.01, t_final=30.0))
    cols = "x y psi u v r x_d y_d psi_d u_d v_d r_d".split()
    np.testing.assert_allclose(df[cols].to_numpy(), ref, rtol=1e-9, atol=1e-9)
    forces = np.array([controls(y[:6], y[6:])[0][[0, 2]] for y in ref[::50]])
    np.testing.assert_allclose(df[["F_u", "F_r"]].to_numpy()[::50], forces, rtol=1e-9, atol=1e-8)
