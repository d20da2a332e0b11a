"""Rounding in certify's tube, enclosed: each input's distance from the exact model against exact
or 50-digit arithmetic, and the Taylor model's propagation against the exact model computed in
50 digits, in a cell so small that rounding is all its remainder has to cover (the tube without
its rounding terms fails there; with them it holds)."""

import math
from fractions import Fraction

import jax
import mpmath
import numpy as np
import pytest

from auvjax.sim.config import Horizon
from auvjax.studies import certify as ct

mp = mpmath.mp
#: 20 s of RK4 steps of 0.02 s, one cell.
CFG = ct.CertifyConfig(horizon=Horizon(20.0, 0.02, 5.0), partitions=(1, 1))
#: A heading cell of 1e-9 rad and rad/s: its second-order remainder is ~1e-20, far below rounding.
TINY_CELL = ct.CertifyConfig(
    horizon=Horizon(1.0, 0.05, 0.5), partitions=(1, 1), psi_box=1e-9, vel_box=1e-9, pos_box=0.5, vc_max=0.2
)


def _mats(cfg):
    with jax.enable_x64(True):
        return np.asarray(ct.system_matrices(cfg))


def _mpf(q) -> mpmath.mpf:
    q = Fraction(q)
    return mp.mpf(q.numerator) / q.denominator


def test_the_exact_system_matrices_are_the_floats_within_the_stated_bound_and_it_is_not_vacuous():
    """The engine's right-hand side in exact rationals gives the four system matrices; the float
    ones (read off the float right-hand side by jacfwd) differ from them by at most
    ``matrix_rounding``, entrywise, in exact arithmetic. The difference is not zero everywhere
    (so a zero bound would be wrong) and the bound is at the level of rounding (not vacuous)."""
    mats = _mats(CFG)
    exact = ct.exact_system_matrices(CFG)
    bound = ct.matrix_rounding(CFG, mats)
    diff = [abs(Fraction(float(f)) - q) for f, q in zip(mats.ravel(), exact.ravel(), strict=True)]
    assert all(d <= Fraction(float(b)) for d, b in zip(diff, bound.ravel(), strict=True))
    assert sum(d > 0 for d in diff) >= 5  # rounding is there: dropping the bound is caught
    assert 0 < bound.max() <= 1e-14 * np.abs(mats).max()
    # the exact matrices are the model's: A00's structural zeros are exact zeros
    assert all(q == 0 for f, q in zip(mats.ravel(), exact.ravel(), strict=True) if f == 0 and q == 0)


def _mp_stage_maps(H, h):
    eye = mp.eye(2)
    S1 = eye
    S2 = eye + h / 2 * H * S1
    S3 = eye + h / 2 * H * S2
    S4 = eye + h * H * S3
    return [S1, S2, S3, S4], eye + h / 6 * H * (S1 + 2 * S2 + 2 * S3 + S4)


def _mp_upstream(cfg):
    """The heading's and v_d's RK4 stage values (a, v) in 50 digits, the parameters and the step
    as exact reals."""
    n, h = cfg.steps
    veh = cfg.vehicle
    with mp.workdps(50):
        hh = mp.mpf(h)
        H = mp.matrix([[0, 1], [-1, -mp.mpf(float(cfg.gains.k4))]])
        S, P = _mp_stage_maps(H, hh)
        m11, m22, d22 = (mp.mpf(float(x)) for x in (veh.m11, veh.m22, veh.d22))
        Hv = mp.matrix([[-d22 / m22, -(m11 / m22) * mp.mpf(cfg.u_d) * mp.mpf(cfg.r_d)], [0, 0]])
        Sv, Pv = _mp_stage_maps(Hv, hh)
        X, w = mp.eye(2), mp.matrix([[0], [1]])
        a, v = [], []
        for _ in range(n):
            a.append([[(S[k] * X)[1, j] for j in range(2)] for k in range(4)])
            v.append([(Sv[k] * w)[0, 0] for k in range(4)])
            X, w = P * X, Pv * w
    return a, v


def test_the_heading_and_v_d_enclosures_contain_a_50_digit_computation_of_the_same_recursion():
    """``upstream_enclosure``'s radii contain the exact RK4 recursion of the heading and of v_d
    (mpmath at 50 digits) at every stage of every step, the floats do differ from it (a zero radius
    would be wrong), and the radii are at the level of rounding."""
    a, v_d, _ = ct.upstream(CFG)
    enc = ct.upstream_enclosure(CFG)
    a_mp, v_mp = _mp_upstream(CFG)
    da = np.array([[[float(abs(mp.mpf(a[n, k, j]) - a_mp[n][k][j])) for j in range(2)] for k in range(4)]
                   for n in range(len(a))])  # fmt: skip
    dv = np.array([[float(abs(mp.mpf(v_d[n, k]) - v_mp[n][k])) for k in range(4)] for n in range(len(v_d))])
    assert np.all(da <= enc["a_rad"]) and np.all(dv <= enc["v_rad"])
    assert da.max() > 0 and dv.max() > 0
    assert enc["a_rad"].max() < 1e-10 and enc["v_rad"].max() < 1e-10


def test_the_heading_enclosure_decays_with_the_heading_where_an_entrywise_one_explodes(monkeypatch):
    """Over the default 80 s an entrywise midpoint-radius recursion grows as the powers of ``|P|``
    (the heading step rotates): its radius passes 1e-3 rad; the contracting basis keeps it at the
    level of rounding and decaying."""
    cfg = ct.CertifyConfig()
    rad = ct.upstream_enclosure(cfg)["heading_rad"]
    assert rad.max() < 1e-10 and rad[-1].max() < 1e-30
    monkeypatch.setattr(ct, "_contracting_radius", lambda *a: None)
    assert ct.upstream_enclosure(cfg)["heading_rad"].max() > 1e-3


def test_the_basis_inverse_defect_bounds_the_exact_one():
    """``coordinates``: ``S^-1 = T (I + W)`` with ``||W||_2 <= w``, checked by inverting ``S T`` in
    50 digits; ``w`` is at the level of rounding, not 0."""
    mats = _mats(CFG)
    for steady in (False, True):
        T, _ = ct.basis(CFG, mats[0], steady)
        T, S, w = ct.coordinates(T)
        with mp.workdps(50):
            ST = mp.matrix(S.tolist()) * mp.matrix(T.tolist())
            W = ST**-1 - mp.eye(9)
            assert 0 < float(mp.mnorm(W, "f")) <= w  # (S is not T's exact inverse: w = 0 would be wrong)
        assert w < 1e-12


def _covers(centres, h: Fraction, P: float) -> bool:
    iv = sorted((Fraction(float(c)) - h, Fraction(float(c)) + h) for c in np.unique(centres))
    ends = iv[0][0] <= -Fraction(P) and iv[-1][1] >= Fraction(P)
    return ends and all(iv[i + 1][0] <= iv[i][1] for i in range(len(iv) - 1))


@pytest.mark.parametrize("P", [0.2, 0.1, 1.0, math.pi])
def test_the_float_cells_cover_the_heading_box_exactly(P):
    """With ``covering_half`` the float cells' union covers ``[-P, P]`` in exact arithmetic, for
    every number of cells up to 64; with the float half-width alone most leave a gap of an ulp."""
    gaps = 0
    for n in range(1, 65):
        cfg = ct.CertifyConfig(psi_box=P, vel_box=P, partitions=(n, 1))
        centres, half = ct.cells(cfg)
        assert _covers(centres[:, 0], Fraction(float(ct.covering_half(cfg, half)[0])), P)
        gaps += not _covers(centres[:, 0], Fraction(float(half[0])), P)
    assert gaps >= 32


def _exact_model(cfg):
    """The exact model's ingredients in 50 digits: system matrices, the heading's and v_d's stage
    values per step, and ``L`` (:func:`~auvjax.studies.certify.initial_parts`) from exact rationals."""
    mats = [[[_mpf(q) for q in row] for row in M] for M in ct.exact_system_matrices(cfg)]
    a, v = _mp_upstream(cfg)
    k1, k2, r_d = (Fraction(float(x)) for x in (cfg.gains.k1, cfg.gains.k2, cfg.r_d))
    L = [[[Fraction(0)] * 7 for _ in range(9)] for _ in range(3)]
    L[0][0][1] = Fraction(1)
    L[0][1][0], L[0][1][1] = Fraction(1), -k1
    L[1][1][5], L[2][1][4] = -1 / r_d, 1 / r_d
    L[0][2][3] = Fraction(1)
    L[0][3][2] = Fraction(1)
    for i in range(3):
        for j in range(7):
            L[i][3][j] += k2 * L[i][1][j]
    L[0][4][6], L[1][4][6] = Fraction(-1), Fraction(1)
    L[2][5][6] = Fraction(1)
    L[1][6][4], L[2][6][5] = Fraction(1), Fraction(1)
    L[1][7][5], L[2][7][4] = Fraction(1), Fraction(-1)
    L[0][8][6] = Fraction(1)
    return mats, a, v, [mp.matrix([[_mpf(q) for q in row] for row in M]) for M in L]


def _exact_trajectory(cfg, y, model):
    """``X_n(y) = Phi_n(y) L(psi_e) `` (9 x 7) of the exact model at every step, in 50 digits."""
    mats, a, v, L = model
    n, h = cfg.steps
    with mp.workdps(50):
        hh = mp.mpf(h)
        M = [mp.matrix(m) for m in mats]
        y0, y1 = mp.mpf(y[0]), mp.mpf(y[1])
        X = L[0] + mp.cos(y0) * L[1] + mp.sin(y0) * L[2]
        out = [X]
        eye = mp.eye(9)
        for i in range(n):
            A = []
            for k in range(4):
                r = a[i][k][0] * y0 + a[i][k][1] * y1
                A.append(M[0] + r * M[1] + v[i][k] * M[2] + r * v[i][k] * M[3])
            K1 = A[0]
            K2 = A[1] * (eye + hh / 2 * K1)
            K3 = A[2] * (eye + hh / 2 * K2)
            K4 = A[3] * (eye + hh * K3)
            X = (eye + hh / 6 * (K1 + 2 * K2 + 2 * K3 + K4)) * X
            out.append(X)
    return out


def _model_of(cfg, rounding: bool):
    """The Taylor model ``(Psi_n, J_n, eps_n)`` of the cell at every step as the tube computes it,
    with or without its rounding terms, and the coordinates ``S`` and blocks it is bounded in."""
    import jax.numpy as jnp

    with jax.enable_x64(True):
        mats = np.asarray(ct.system_matrices(cfg))
        a, v, _ = ct.upstream(cfg)
        rnd = ct.rounding_inputs(cfg, mats) if rounding else None
        T, blocks = ct.basis(cfg, mats[0])
        T, S, _ = ct.coordinates(T, rounding)
        centres, half = ct.cells(cfg)
        if rounding:
            half = ct.covering_half(cfg, half)
        centre = centres[0]
        idx = jnp.asarray(ct._padded_index(blocks))
        Lp = ct.initial_parts(cfg)
        cs = jnp.asarray([math.cos(centre[0]), math.sin(centre[0])])
        E0 = ct.initial_remainder(Lp, half, rounding)
        Psi0, J0, eps0 = ct.initial_model(Lp, E0, jnp.asarray(np.abs(S)), idx, cs, rounding)
        sys = ct.Linear(jnp.asarray(mats), jnp.asarray(a), jnp.asarray(v), cfg.steps[1], None, rnd)
        out = ct.propagate(sys, jnp.asarray(centre), half, Psi0, J0, eps0, T, blocks, lambda *m: m)
        return [np.asarray(o) for o in out], S, blocks, centre, half


def _excess(cfg, rounding: bool, model) -> float:
    """The largest ratio, over the cell's corners and centre, steps, blocks and columns, of the
    exact remainder's block norm ``||(S (X_n(y) - Psi_n - J_n dy))_b||`` to its bound ``eps_n``."""
    (Psi, J, eps), S, blocks, centre, half = _model_of(cfg, rounding)
    worst = 0.0
    with mp.workdps(50):
        Smp = mp.matrix(S.tolist())
        for sx, sy in ((0, 0), (-1, -1), (-1, 1), (1, -1), (1, 1)):  # the centre and the corners
            dy = [sx * float(half[0]), sy * float(half[1])]  # y = centre + dy, exactly, in 50 digits
            y = [mp.mpf(float(c)) + mp.mpf(d) for c, d in zip(centre, dy, strict=True)]
            for n, X in enumerate(_exact_trajectory(cfg, y, model)):
                lin = mp.matrix(Psi[n].tolist())
                for i in range(2):
                    lin += mp.mpf(dy[i]) * mp.matrix(J[n][i].tolist())
                E = Smp * (X - lin)
                for b, blk in enumerate(blocks):
                    for j in range(7):
                        nb = mp.sqrt(sum(E[i, j] ** 2 for i in blk))
                        bound = float(eps[n][b, j])
                        worst = max(worst, float(nb / bound) if bound > 0 else (math.inf if nb > 0 else 0.0))
    return worst


def test_the_taylor_model_encloses_the_exact_model_only_with_its_rounding_terms():
    """In a cell of 1e-9 the exact model (50 digits: exact system matrices, exact heading and v_d
    recursions, exact ``L``, mpmath's cos and sin) differs from the float Taylor model by rounding
    alone. With the rounding terms every block of the remainder is within its ``eps_n`` at every
    step, at the cell's corners and centre; without them (the float model as if exact) the
    remainder leaves its bound (by orders of magnitude): the rounding terms are what holds it."""
    model = _exact_model(TINY_CELL)
    assert _excess(TINY_CELL, True, model) <= 1.0
    assert _excess(TINY_CELL, False, model) > 10.0


def test_the_goal_tube_moves_by_rounding_only():
    """The rounding terms raise a tube by at most 1e-7 relative, and never lower it."""
    cfg = ct.CertifyConfig(horizon=Horizon(6.0, 0.05, 3.0), partitions=(1, 1))
    plain = ct.tube(cfg, ode=False, rounding=False)
    rigorous = ct.tube(cfg, ode=False)
    change = rigorous.at_steps / plain.at_steps - 1
    assert np.all(change >= 0) and change.max() < 1e-7


def test_the_odes_rigorous_delta_is_the_float_one_raised_by_rounding_only():
    """``ode_defect(rigorous=True)`` (exact flows in 40 digits with radii, exact ``H^j``, every
    input's radius) is at least the float ``Delta_n`` everywhere and above it by rounding only."""
    mats = _mats(CFG)
    plain = ct.ode_defect(CFG, mats)["delta"]
    rigorous = ct.ode_defect(CFG, mats, rigorous=True)["delta"]
    assert np.all(rigorous >= plain)
    assert np.all(rigorous - plain <= 1e-12 + 1e-9 * plain)
    flows = ct._exact_flows(CFG)
    t = np.arange(CFG.steps[0] + 1) * CFG.steps[1]
    E = ct.heading_flow(ct._heading_matrix(CFG), t)
    assert np.all(np.abs(E - flows["E"]) <= 1e-13) and 0 < flows["E_rad"].max() < 1e-15


def _mp_matrix(M):
    return mp.matrix([[_mpf(x) for x in row] for row in np.asarray(M, dtype=object)])


def _mp_norm(M):
    return max(mp.svd_r(M, compute_uv=False))


def test_the_bound_for_ever_rests_on_inputs_above_their_50_digit_values():
    """Every input of the bound after ``t_final`` (:func:`certify.after_inputs`) against the exact
    model in 50 digits: RK4's limit step from the exact rational system matrices, the ODE's by
    mpmath's ``expm``; the steady state's residual for the computed ``Z``; ``sup`` and ``sum`` of
    the position loop's powers; the heading's powers and its size at ``t_final``; the norms. Each
    is at or above the 50-digit value and within 1e-8 of it (so a bound that drops a term, or
    one computed by LAPACK alone, below the exact value, fails here)."""
    cfg = ct.CertifyConfig(horizon=Horizon(20.0, 0.05, 10.0), partitions=(1, 1))
    with jax.enable_x64(True):
        lim = ct.limit(cfg)
    pre = ct.after_inputs(cfg, lim)
    n, h = cfg.steps
    ex = ct.exact_system_matrices(cfg)
    veh = cfg.vehicle
    v_star = -Fraction(veh.m11) * Fraction(cfg.u_d) * Fraction(cfg.r_d) / Fraction(veh.d22)
    assert pre["v_star"] == v_star
    close = lambda bound, exact: exact <= bound <= exact * (1 + 1e-8) + 1e-140  # noqa: E731
    with mp.workdps(50):
        A = _mp_matrix(ex[0] + v_star * ex[2])
        hh = _mpf(h)
        B = A * hh
        steps = {"rk4": mp.eye(9) + B + B**2 / 2 + B**3 / 6 + B**4 / 24, "ode": mp.expm(B)}
        C = _mp_matrix(ct.position_map_exact(cfg))
        for name, P in steps.items():
            part = pre[name]
            pp, pn, nn = P[0:4, 0:4], P[0:4, 4:9], P[4:9, 4:9]
            Z = _mp_matrix(part["Z"])
            assert _mp_norm(pp * Z + pn - Z * nn) <= part["rho"]
            norms, Pk = [], mp.eye(4)
            for _ in range(300):  # (the sum's rest is below 1e-3 of it: a lower bound either way)
                norms.append(_mp_norm(Pk))
                Pk = pp * Pk
            assert close(part["kappa"], max(norms)) and sum(norms) <= part["sigma"] <= 3 * sum(norms)
            G = C[0:2, 0:4] * Z + C[0:2, 4:9]
            assert close(part["nG"], _mp_norm(G)) and close(part["nZ"], _mp_norm(Z))
            assert close(part["nCA"], _mp_norm(C[0:2, 0:4] * A[0:4, 0:4]))
            assert close(part["nGA_cur"], _mp_norm((G * A[4:9, 4:9])[0:2, 2:4]))
            assert _mp_norm(nn) <= 1 + mp.mpf(10) ** -40  # (shown exactly: non-expansive)
        k4 = _mpf(float(cfg.gains.k4))
        H = mp.matrix([[0, 1], [-1, -k4]])
        Hb = H * hh
        heading = {"rk4": mp.eye(2) + Hb + Hb**2 / 2 + Hb**3 / 6 + Hb**4 / 24, "ode": mp.expm(Hb)}
        for name, Ph in heading.items():
            hd = pre["heading"][name]
            assert close(hd["at_end"], _mp_norm(Ph**n))
            norms, Pk = [], mp.eye(2)
            for _ in range(400):
                norms.append(_mp_norm(Pk))
                Pk = Ph * Pk
            assert close(hd["power"][0], max(norms)) and sum(norms) <= hd["power"][1] <= 3 * sum(norms)
        lam = _mpf(Fraction(veh.d22) / Fraction(veh.m22))
        assert _mpf(pre["heading"]["ode"]["q_v"]) >= mp.exp(-lam * hh)
        for key, M in (("nA", A), ("nAr", _mp_matrix(ex[1])), ("nArv", _mp_matrix(ex[3]))):
            assert close(pre[key], _mp_norm(M)), key


def test_a_tube_lists_only_what_it_covers():
    t = np.arange(3.0)
    make = lambda **kw: ct.Tube(t, t, t, t, 1, 0.0, **kw)  # noqa: E731
    assert make(after=1.0, ode=True).covers == ["rk4-steps", "ode", "rounding", "for-ever"]
    assert make(after=math.inf, ode=False, rounding=False).covers == ["rk4-steps"]
    assert make(after=1.0, rounding=False).covers == ["rk4-steps", "for-ever"]
