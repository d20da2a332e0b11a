"""A plain-NumPy closed loop written from docs/model.md in matrix form (Fossen's 3-DOF
notation), stressors included, with the engine's metrics reduced from its samples.

Nothing of auvjax's dynamics is imported here: the plant is M nu' = tau - C(nu) nu - D nu with
eta' = R(psi) nu + current, the errors are R(psi)^T (p - p_d), and their rates come from
differentiating that product, not from eq. (2). The 12 absolute states (vehicle and reference) are
integrated with the classical RK4, vectorised over a batch of cases (every array has the batch as
its last axis).

Stressors, as docs/model.md "Stressors" states them: saturation clips the commanded inputs; the
plant uses the nominal parameters times the model-error factors while the controller and the
reference keep the nominal ones; the controller uses its current estimate, rotated into the
measured body frame; a Gauss-Markov current is held over each step; the controller measures the
position plus body-frame noise rotated by the true heading, the heading, u, v and r plus noise,
the reference exactly. The only thing taken from JAX is the sequence of random draws
(:func:`engine_draws`), which docs/model.md specifies as 8 standard normals per case and step from
``fold_in(case key, step)``, the case key ``fold_in(PRNGKey(seed), case index)``.
"""

from __future__ import annotations

import math

import numpy as np

#: Section 4 of the paper, written out here (not read from auvjax).
DEFAULTS = {
    "x0": 1.0,
    "y0": 2.0,
    "psi0": 0.0,
    "u0": 1.0,
    "v0": 0.0,
    "r0": 1.0,
    "x_d0": 3.0,
    "y_d0": 5.0,
    "psi_d0": math.pi / 6,
    "u_d": 5.0,
    "v_d0": 0.0,
    "r_d": 0.4,
    "k1": 1.0,
    "k3": 3.0,
    "k4": 2.0,
    "V_C": 0.01,
    "beta_C": math.pi / 3,
    "m11": 50.0,
    "m22": 31.43,
    "m33": 30.0,
    "d11": 30.0,
    "d22": 262.0,
    "d33": 80.0,
    "F_u_max": math.inf,
    "F_r_max": math.inf,
    "gm_tau_V": 60.0,
    "gm_sigma_V": 0.0,
    "gm_tau_beta": 60.0,
    "gm_sigma_beta": 0.0,
    "noise_pos": 0.0,
    "noise_psi": 0.0,
    "noise_vel": 0.0,
    "noise_r": 0.0,
}
VEHICLE = ("m11", "m22", "m33", "d11", "d22", "d33")
METRICS = (
    "final_pos_err",
    "tail_pos_err",
    "tail_err",
    "peak_F_u",
    "peak_F_r",
    "settling_time",
    "iae_pos",
    "energy",
    "max_V3_rise",
    "peak_err",
)


def rot(psi):
    """R(psi) with shape (2, 2, N)."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s], [s, c]])


def mv(A, x):
    """Batched matrix-vector product: A (i, j, N), x (j, N)."""
    return np.einsum("ijn,jn->in", A, x)


def mtv(A, x):
    """Batched A^T x."""
    return np.einsum("jin,jn->in", A, x)


def coriolis(nu, m):
    """C(nu) of the diagonal-inertia 3-DOF model, shape (3, 3, N); m = (m11, m22, m33)."""
    u, v, _ = nu
    z = np.zeros_like(u)
    return np.array([[z, z, -m[1] * v], [z, z, m[0] * u], [m[1] * v, -m[0] * u, z]])


def body_rates(nu, tau, m, d):
    """M nu' = tau - C(nu) nu - D nu, M = diag(m), D = diag(d)."""
    return (tau - mv(coriolis(nu, m), nu) - d * nu) / m


class Loop:
    """A batch of cases of the stressed closed loop, given by auvjax's input names (scalars or
    arrays of shape (N,)); inputs not given (or NaN) take the paper's values, neutral stressors and
    an exact knowledge of the current."""

    def __init__(self, columns: dict, n: int):
        def given(name, default):
            v = np.broadcast_to(np.asarray(columns.get(name, default), float), (n,))
            return np.where(np.isnan(v), default, v)

        col = {k: given(k, v) for k, v in DEFAULTS.items()}
        self.n = n
        self.col = col
        self.m = np.array([col[k] for k in VEHICLE[:3]])  # nominal: controller and reference
        self.d = np.array([col[k] for k in VEHICLE[3:]])
        factor = {k: given(f"{k}_factor", 1.0) for k in VEHICLE}
        self.m_true = np.array([col[k] * factor[k] for k in VEHICLE[:3]])
        self.d_true = np.array([col[k] * factor[k] for k in VEHICLE[3:]])
        k1 = col["k1"]
        self.k1, self.k3, self.k4 = k1, col["k3"], col["k4"]
        k2 = columns.get("k2")
        self.k2 = k1 * col["m11"] / col["m22"] if k2 is None else given("k2", np.nan)
        # the controller's estimate of the current: a part not given (or NaN) takes the true value;
        # neither given: it knows the true current, also a Gauss-Markov one
        V_hat, b_hat = given("V_C_hat", np.nan), given("beta_C_hat", np.nan)
        self.knows = np.isnan(V_hat) & np.isnan(b_hat)
        V_hat = np.where(np.isnan(V_hat), col["V_C"], V_hat)
        b_hat = np.where(np.isnan(b_hat), col["beta_C"], b_hat)
        self.estimate = V_hat * np.array([np.cos(b_hat), np.sin(b_hat)])

    def y0(self):
        names = ("x0", "y0", "psi0", "u0", "v0", "r0", "x_d0", "y_d0", "psi_d0", "u_d", "v_d0", "r_d")
        return np.array([self.col[k] for k in names])

    def controls(self, s, dref, current_hat):
        """Laws (3), (4) on the measured vehicle state ``s`` and the reference ``dref`` (6 x N),
        with the controller's inertial current ``current_hat`` (2 x N) and the nominal vehicle;
        the commanded inputs clipped at the limits. Returns (tau (3 x N), tau_d (3 x N))."""
        m, d = self.m, self.d
        k1, k2, k3, k4 = self.k1, self.k2, self.k3, self.k4
        M11, M22, M33 = m
        D11, _, D33 = d
        p, psi, nu = s[:2], s[2], s[3:]
        p_d, psi_d, nu_d = dref[:2], dref[2], dref[3:]
        u, v, r = nu
        u_d, v_d, r_d = nu_d
        R = rot(psi)
        u_c, v_c = mtv(R, current_hat)
        # reference inputs that keep u_d and r_d constant: the sway row is unactuated
        tau_d = d * nu_d + mv(coriolis(nu_d, m), nu_d)
        tau_d[1] = 0.0
        # errors and their exact rates by the product rule on R(psi)^T (p - p_d)
        pe = mtv(R, p - p_d)
        p_dot = mv(R, nu[:2]) + current_hat
        p_d_dot = mv(rot(psi_d), nu_d[:2])
        pe_dot = np.array([r * pe[1], -r * pe[0]]) + mtv(R, p_dot - p_d_dot)
        x_e, y_e = pe
        psi_e, u_e, v_e, r_e = psi - psi_d, u - u_d, v - v_d, r - r_d
        z = x_e - k1 * y_e - v_c / r_d
        # d/dt (v_c / r_d), v_c = (-sin psi, cos psi) . current
        dv_c = -r * (np.cos(psi) * current_hat[0] + np.sin(psi) * current_hat[1])
        z_dot = pe_dot[0] - k1 * pe_dot[1] - dv_c / r_d
        z_u = u_e + k2 * z
        F_u = (
            tau_d[0]
            + M22 * v_e
            - M11 * z
            - M22 * (v * r - v_d * r_d)
            + D11 * u_e
            - k2 * M11 * z_dot
            - k3 * M11 * z_u
        )
        F_r = tau_d[2] - (M11 - M22) * (u * v - u_d * v_d) + D33 * r_e - M33 * psi_e - k4 * M33 * r_e
        F_u = np.clip(F_u, -self.col["F_u_max"], self.col["F_u_max"])
        F_r = np.clip(F_r, -self.col["F_r_max"], self.col["F_r_max"])
        return np.array([F_u, np.zeros_like(F_u), F_r]), tau_d

    def rhs(self, y, drive):
        """d/dt of the 12 states and the applied (F_u, F_r), under this step's drive."""
        s, dref = y[:6], y[6:]
        V, beta, (n_x, n_y, n_psi, n_u, n_v, n_r) = drive
        current = V * np.array([np.cos(beta), np.sin(beta)])
        noise_I = mv(rot(s[2]), np.array([n_x, n_y]))  # drawn in {B}, rotated by the true heading
        seen = np.concatenate([s[:2] + noise_I, [s[2] + n_psi, s[3] + n_u, s[4] + n_v, s[5] + n_r]])
        current_hat = np.where(self.knows, current, self.estimate)
        tau, tau_d = self.controls(seen, dref, current_hat)
        ds = np.concatenate(
            [mv(rot(s[2]), s[3:5]) + current, [s[5]], body_rates(s[3:], tau, self.m_true, self.d_true)]
        )
        dd = np.concatenate(
            [mv(rot(dref[2]), dref[3:5]), [dref[5]], body_rates(dref[3:], tau_d, self.m, self.d)]
        )
        return np.concatenate([ds, dd]), tau[[0, 2]]

    def drives(self, n_steps, dt, draws):
        """Per step k = 0 .. n_steps: (current speed, direction, noise) held over step k."""
        c = self.col
        zero = np.zeros(self.n)
        a_V, a_b = np.exp(-dt / c["gm_tau_V"]), np.exp(-dt / c["gm_tau_beta"])
        V, dbeta = c["V_C"].copy(), zero.copy()
        gm = np.any(c["gm_sigma_V"] != 0) or np.any(c["gm_sigma_beta"] != 0)
        for k in range(n_steps + 1):
            w = draws[k].T if draws is not None else np.zeros((8, self.n))
            speed = np.maximum(V, 0.0) if gm else c["V_C"]
            noise = (
                c["noise_pos"] * w[2],
                c["noise_pos"] * w[3],
                c["noise_psi"] * w[4],
                c["noise_vel"] * w[5],
                c["noise_vel"] * w[6],
                c["noise_r"] * w[7],
            )
            yield speed, c["beta_C"] + dbeta, noise
            V = c["V_C"] + a_V * (V - c["V_C"]) + c["gm_sigma_V"] * np.sqrt(1 - a_V**2) * w[0]
            dbeta = a_b * dbeta + c["gm_sigma_beta"] * np.sqrt(1 - a_b**2) * w[1]

    def simulate(self, dt, n_steps, draws=None):
        """RK4 with the drive held over each step. Returns the states (n+1, 12, N) and the applied
        inputs at every sample (n+1, 2, N), those of sample k computed with step k's drive."""
        y = self.y0()
        ys, Fs = [], []
        for k, d in enumerate(self.drives(n_steps, dt, draws)):
            a, F = self.rhs(y, d)
            ys.append(y)
            Fs.append(F)
            if k == n_steps:
                break
            b = self.rhs(y + dt / 2 * a, d)[0]
            c = self.rhs(y + dt / 2 * b, d)[0]
            e = self.rhs(y + dt * c, d)[0]
            y = y + dt / 6 * (a + 2 * b + 2 * c + e)
        return np.array(ys), np.array(Fs)


def tracking_errors(ys):
    """(x_e, y_e, psi_e, u_e, v_e, r_e) of states (..., 12, N)."""
    s, d = ys[..., :6, :], ys[..., 6:, :]
    psi = s[..., 2, :]
    dx, dy = s[..., 0, :] - d[..., 0, :], s[..., 1, :] - d[..., 1, :]
    x_e = np.cos(psi) * dx + np.sin(psi) * dy
    y_e = -np.sin(psi) * dx + np.cos(psi) * dy
    return np.array([x_e, y_e, *(s[..., j, :] - d[..., j, :] for j in range(2, 6))])


def metrics(ys, Fs, dt, n_tail, settle_tol=0.1):
    """The engine's metrics, from their definitions in ``auvjax.sim.integrate.Metrics``, over the
    samples 0 .. n (the tail window is the last ``n_tail`` steps: samples n - n_tail .. n)."""
    n = len(ys) - 1
    e = tracking_errors(ys)
    pos = np.hypot(e[0], e[1])
    err = np.sqrt((e**2).sum(axis=0))
    v3 = 0.5 * (e[2] ** 2 + e[5] ** 2)
    power = Fs[:, 0] ** 2 + Fs[:, 1] ** 2
    above = pos >= settle_tol
    last_above = np.where(above.any(axis=0), n - np.argmax(above[::-1], axis=0), -1)
    settled = last_above < n - n_tail
    return {
        "final_pos_err": pos[-1],
        "tail_pos_err": pos[n - n_tail :].max(axis=0),
        "tail_err": err[n - n_tail :].max(axis=0),
        "peak_F_u": np.abs(Fs[:, 0]).max(axis=0),
        "peak_F_r": np.abs(Fs[:, 1]).max(axis=0),
        "settling_time": np.where(settled, (last_above + 1) * dt, np.inf),
        "iae_pos": np.trapezoid(pos, dx=dt, axis=0),
        "energy": np.trapezoid(power, dx=dt, axis=0),
        "max_V3_rise": np.diff(v3, axis=0).max(axis=0),
        "peak_err": err.max(axis=0),
    }


def engine_draws(seed: int, draw_ids, n_steps: int):
    """The standard normals the engine draws, shape (n_steps + 1, N, 8): 8 per case and step from
    ``fold_in(fold_in(PRNGKey(seed), case), step)``, drawn in float32 and cast to float64 as the
    engine does."""
    import jax
    import jax.numpy as jnp

    base = jax.random.PRNGKey(seed)
    keys = jax.vmap(lambda c: jax.random.fold_in(base, c))(jnp.asarray(draw_ids, jnp.uint32))

    def at(i):
        return jax.vmap(lambda key: jax.random.normal(jax.random.fold_in(key, i), (8,), jnp.float32))(
            keys
        ).astype(jnp.float64)

    return np.asarray(jax.vmap(at)(jnp.arange(n_steps + 1, dtype=jnp.int32)))
