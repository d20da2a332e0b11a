"""Certified tubes against truths that do not come from certify's own JAX code: a slow plain-NumPy
reference of the tube (the remainder's recursion and the bound, written from the docstrings'
formulas) equals ``tube()`` at every step to round-off, and the engine itself, given cases in
absolute coordinates converted here from the error definitions, stays inside the tube.

Sampling alone cannot catch a remainder bound that is too small: the heading remainder is
conservative by 10x or more, so a tube with it cut to 0.1x still holds every sampled trajectory.
The reference catches any change of the recursion beyond round-off (a term dropped, a factor, a
step from which it changes); the engine check catches a tube for another reference heading than
the loop's (cases leave a tube too small, and a tube too loose fails its tightness check).
"""

import math

import numpy as np
import pandas as pd
import pytest

from auvjax.sim import engine
from auvjax.sim.config import Horizon, SimConfig
from auvjax.studies import certify as ct
from auvjax.systems import registry

SHORT = Horizon(4.0, 0.05, 2.0)
#: How closely the remainder matches: certify's closed-form 2 x 2 spectral norm is accurate to about
#: sqrt(float64's eps) on a block whose singular values (nearly) coincide (its ``s^2 - 4 det^2``
#: cancels; the modal basis makes a complex pair's block a scaled rotation): measured 2e-9 per step
#: under jit, 1.1e-8 over 80 steps (the centre agrees to 7e-16). Every fault this file is meant
#: to catch changes the remainder by 1e-3 or more.
REMAINDER_RTOL = 1e-7
#: The complex step of the derivatives in the cell parameter (exact to round-off: no cancellation).
COMPLEX_STEP = 1e-30


# -- the reference ------------------------------------------------------------------------------


def _rk4_matrix(A, h):
    """RK4's step matrix of ``X' = A_k X`` with stage matrices ``A`` (4, m, m), real or complex,
    as the map of one step applied to every column of the identity:
    ``k1 = A1 X``, ``k2 = A2 (X + h/2 k1)``, ``k3 = A3 (X + h/2 k2)``, ``k4 = A4 (X + h k3)``,
    ``X+ = X + h/6 (k1 + 2 k2 + 2 k3 + k4)``."""
    X = np.eye(A.shape[-1], dtype=A.dtype)
    k1 = A[0] @ X
    k2 = A[1] @ (X + h / 2 * k1)
    k3 = A[2] @ (X + h / 2 * k2)
    k4 = A[3] @ (X + h * k3)
    return X + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _stage_A(mats, r, v):
    """``A(r_k, v_k) = A00 + r Ar + v Av + r v Arv`` at the four stages (r may be complex)."""
    r, v = np.asarray(r)[:, None, None], np.asarray(v)[:, None, None]
    return mats[0] + r * mats[1] + v * mats[2] + r * v * mats[3]


def _d_step(mats, r_c, a_j, v, h):
    """The derivative of the step matrix along the stage values ``r_c + t a_j`` at ``t = 0``, by a
    complex step (the step matrix is a polynomial in t with real coefficients)."""
    return _rk4_matrix(_stage_A(mats, r_c + 1j * COMPLEX_STEP * a_j, v), h).imag / COMPLEX_STEP


def _second_order(r_c, rho, v, mats, h):
    """``F''(1) / 2`` for ``F(s)`` the step matrix of ``|A(r_c)| + s rho_k |Ar + v_k Arv|``.

    Each entry of F is a polynomial of degree 4 in s (a product of at most four stage matrices):
    interpolated exactly through s = 0 .. 4, checked at s = 5 and for nonnegative coefficients
    (the docstring's premise), then differentiated."""
    Ac = np.abs(_stage_A(mats, r_c, v))
    B = np.abs(mats[1] + v[:, None, None] * mats[3]) * rho[:, None, None]
    F = lambda s: _rk4_matrix(Ac + s * B, h)  # noqa: E731
    nodes = np.arange(5.0)
    vals = np.stack([F(s) for s in nodes]).reshape(5, -1)
    coef = np.linalg.solve(np.vander(nodes, increasing=True), vals)  # F(s) = sum_k coef_k s^k
    scale = np.abs(vals).max()
    assert np.all(coef >= -1e-12 * scale)
    assert np.allclose(coef.T @ 5.0 ** np.arange(5), F(5.0).ravel(), rtol=1e-10, atol=1e-12 * scale)
    return (coef[2] + 3 * coef[3] + 6 * coef[4]).reshape(Ac.shape[1:])  # sum_k k(k-1)/2 coef_k


def _block_norms(M, blocks):
    """``N[..., i, j] = ||M[..., block i, block j]||_2`` (spectral norms, by SVD; each block zero-padded
    to 2 x 2, which leaves its norm unchanged)."""
    pad = np.zeros((*M.shape[:-2], len(blocks), 2, len(blocks), 2))
    for i, bi in enumerate(blocks):
        for j, bj in enumerate(blocks):
            pad[..., i, : len(bi), j, : len(bj)] = M[..., bi, :][..., bj]
    return np.linalg.norm(np.swapaxes(pad, -3, -2), ord=2, axis=(-2, -1))


def _column_norms(M, blocks):
    """``c[i, j] = |M[block i, j]|`` (the 2-norm of each column's part in each block)."""
    return np.array([np.linalg.norm(M[bi], axis=0) for bi in blocks])


def _arc_max(gx, gy, lo, hi):
    """``max g . (cos phi, sin phi)`` over ``phi`` in ``[lo, hi]``: ``|g|`` if g's angle is on the
    arc, else the better end (``|g| cos(phi - theta)`` is unimodal on the circle)."""
    if hi - lo >= 2 * math.pi:
        return np.hypot(gx, gy)
    on = np.mod(np.arctan2(gy, gx) - lo, 2 * math.pi) <= hi - lo
    ends = np.maximum(gx * math.cos(lo) + gy * math.sin(lo), gx * math.cos(hi) + gy * math.sin(hi))
    return np.where(on, np.hypot(gx, gy), ends)


def _support(g, cfg):
    """``max g . w`` over ``|x_e|, |y_e| <= A``, ``|u_e|, |v_e| <= W``, the currents
    ``V (cos, sin)(beta - psi_d0)``, ``0 <= V <= vc_max``, ``beta`` on its arc, and the constant 1."""
    A, W = cfg.pos_box, cfg.vel_box
    lo, hi = cfg.beta_min - cfg.psi_d0, cfg.beta_max - cfg.psi_d0
    box = A * (np.abs(g[..., 0]) + np.abs(g[..., 1])) + W * (np.abs(g[..., 2]) + np.abs(g[..., 3]))
    return g[..., 6] + box + cfg.vc_max * np.maximum(_arc_max(g[..., 4], g[..., 5], lo, hi), 0.0)


def _bases(cfg, mats):
    """The bases ``tube()`` bounds the remainder in (:func:`~auvjax.studies.certify.basis`): the
    chosen one, and for the modal basis also the same basis about the loop's steady state
    (``steady``: the tube is the smaller of the two per cell and step)."""
    steady = (False, True) if cfg.basis == "modal" else (False,)
    return [ct.basis(cfg, mats[0], s) for s in steady]


def reference_cells(cfg, mats, T, blocks):
    """Per cell and step ``(centre, deviation)`` ``(cells, n + 1, 2)`` of the loop ``mats``
    (:func:`~auvjax.studies.certify.system_matrices`) with the remainder bounded block by block in
    the basis ``T``, by NumPy loops over cells and steps."""
    n, h = cfg.steps
    Tinv = np.linalg.inv(T)
    C, (L0, Lc, Ls) = ct.position_map(cfg), ct.initial_parts(cfg)
    a, v_d, _ = ct.upstream(cfg)
    # the ODE's Delta_n (certify's own, checked against scipy in test_certify) joins Q_n
    delta = ct.ode_defect(cfg, mats)["delta"]
    centres, half = ct.cells(cfg)
    w = ct.weights(cfg)
    D = cfg.directions
    ang = 2 * math.pi * np.arange(D) / D
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    corners = np.array([[s0, s1] for s0 in (-1, 1) for s1 in (-1, 1)]) * half
    # |C E w| <= sum_j |w_j| sum_b ||C T[:, b]|| |(T^-1 E)[b, j]|
    c_blocks = np.array([np.linalg.norm(C @ T[:, b], 2) for b in blocks])

    def emit(Psi, J, eps):
        M = Psi[None] + np.einsum("ci,ijk->cjk", corners, J)  # the first-order model at dy's corners
        g = np.einsum("dp,pj,cjk->cdk", dirs, C, M)
        return _support(g, cfg).max() / math.cos(math.pi / D), w @ (c_blocks @ eps)

    per_cell = []
    for y in centres:
        p0 = y[0]
        Psi = L0 + math.cos(p0) * Lc + math.sin(p0) * Ls  # X_0 = L(psi_e(0)) w
        J = np.stack([-math.sin(p0) * Lc + math.cos(p0) * Ls, np.zeros_like(L0)])
        # cos(p0 + d) and sin(p0 + d) differ from their tangents by at most d^2 / 2
        eps = _column_norms(np.abs(Tinv) @ (half[0] ** 2 / 2 * (np.abs(Lc) + np.abs(Ls))), blocks)
        out = [emit(Psi, J, eps)]
        for i in range(n):
            r_c = a[i] @ y
            P = _rk4_matrix(_stage_A(mats, r_c, v_d[i]), h).real
            dP = [_d_step(mats, r_c, a[i, :, j], v_d[i], h) for j in range(2)]
            Q = _second_order(r_c, np.abs(a[i]) @ half, v_d[i], mats, h) + delta[i]
            similar = [Tinv @ M @ T for M in (P, *dP)] + [np.abs(Tinv) @ Q @ np.abs(T)]
            N, N1a, N1b, N2 = _block_norms(np.stack(similar), blocks)
            N1 = half[0] * N1a + half[1] * N1b
            psi_n = _column_norms(Tinv @ Psi, blocks)
            psi_J = sum(half[j] * _column_norms(Tinv @ J[j], blocks) for j in range(2))
            eps = (N + N1 + N2) @ eps + N1 @ psi_J + N2 @ (psi_n + psi_J)
            J = np.stack([P @ J[j] + dP[j] @ Psi for j in range(2)])
            Psi = P @ Psi
            out.append(emit(Psi, J, eps))
        per_cell.append(np.array(out))
    return np.array(per_cell)


def reference_tube(cfg):
    """``(bound, centre, deviation)`` at every step: per cell and step the smaller total
    ``(centre + deviation)(1 + MARGIN) + MARGIN`` over the bases, then the largest over the cells,
    with the parts of the cell (and basis) that sets it."""
    mats = ct.system_matrices(cfg)
    parts = np.stack([reference_cells(cfg, mats, T, blocks) for T, blocks in _bases(cfg, mats)])
    total = (parts[..., 0] + parts[..., 1]) * (1 + ct.MARGIN) + ct.MARGIN  # (bases, cells, n + 1)
    best = np.argmin(total, axis=0)
    total = np.min(total, axis=0)
    parts = np.take_along_axis(parts, best[None, ..., None], axis=0)[0]
    worst = np.argmax(total, axis=0)
    steps = np.arange(total.shape[1])
    return total[worst, steps], parts[worst, steps, 0], parts[worst, steps, 1]


#: A box small enough that the current sets the tube at 6 s (its remainder about a tenth of it).
SMALL_BOX = dict(pos_box=0.2, psi_box=0.1, vel_box=0.1, vc_max=0.5)
#: The tubes checked, each once per process (a tube is ~10 s of compilation here): the paper's box
#: in one cell, every current direction; 2 x 2 cells, a reference heading of 1 rad and an arc of
#: currents, on a horizon where that heading decides which cases leave the tube.
CONFIGS = {
    "one-cell-paper-box": dict(horizon=SHORT, partitions=(1, 1)),
    "2x2-cells-heading-1-arc": dict(
        horizon=Horizon(6.0, 0.05, 2.0),
        partitions=(2, 2),
        psi_d0=1.0,
        beta_min=0.0,
        beta_max=0.5,
        **SMALL_BOX,
    ),
}


@pytest.fixture(scope="module", params=list(CONFIGS))
def certified(request):
    cfg = ct.CertifyConfig(**CONFIGS[request.param])
    return cfg, ct.tube(cfg)


def test_the_tube_is_the_plain_numpy_reference_of_its_recursion(certified):
    """Every step's bound, exact-in-w centre and heading remainder of ``tube()`` equal a NumPy
    reference (RK4's step matrices re-derived, their derivatives by complex steps, the second-order
    bound by exact interpolation, block norms by SVD, the support function's closed form) to
    round-off. A remainder changed anywhere (a term, a factor, after some step) fails here, where
    sampling cannot see it (the remainder is 10x conservative)."""
    cfg, tb = certified
    bound, centre, deviation = reference_tube(cfg)
    assert tb.cells == int(np.prod(cfg.partitions))
    np.testing.assert_allclose(tb.t, np.arange(cfg.steps[0] + 1) * cfg.steps[1], rtol=1e-12)
    assert np.all(deviation[1:] > 0.05 * bound[1:])  # the remainder is a visible part of the bound
    np.testing.assert_allclose(tb.centre, centre, rtol=1e-12, atol=0)
    np.testing.assert_allclose(tb.deviation, deviation, rtol=REMAINDER_RTOL, atol=0)
    np.testing.assert_allclose(tb.at_steps, bound, rtol=REMAINDER_RTOL, atol=0)
    assert np.all(tb.bound >= tb.at_steps)  # (the interval's bound adds the times between steps)


# -- the engine ---------------------------------------------------------------------------------


def engine_table(cases, cfg, psi_d0):
    """The engine's metrics of certify ``cases`` (:data:`~auvjax.studies.certify.CASE_NAMES`),
    converted to absolute inputs for a reference starting at the origin with heading ``psi_d0``,
    ``v_d0 = 0``: ``psi = psi_d0 + psi_e``, ``(x, y) = R(psi) (x_e, y_e)`` (the inverse of
    ``x_e = cos psi x + sin psi y``, ``y_e = -sin psi x + cos psi y``), ``u = u_d + u_e``,
    ``v = v_e``, ``r = r_d + r_e``; the current absolute (``beta_C`` in {I})."""
    x_e, y_e, u_e, v_e, psi_e, r_e, V, beta = np.asarray(cases).T
    psi = psi_d0 + psi_e
    table = pd.DataFrame(
        {
            "x0": np.cos(psi) * x_e - np.sin(psi) * y_e,
            "y0": np.sin(psi) * x_e + np.cos(psi) * y_e,
            "psi0": psi,
            "u0": cfg.u_d + u_e,
            "v0": v_e,
            "r0": cfg.r_d + r_e,
            "V_C": V,
            "beta_C": beta,
        }
    )
    shared = {
        "x_d0": 0.0,
        "y_d0": 0.0,
        "v_d0": 0.0,
        "psi_d0": psi_d0,
        "u_d": cfg.u_d,
        "r_d": cfg.r_d,
        **{k: float(v) for k, v in cfg.gains._asdict().items()},
        **{k: float(v) for k, v in cfg.vehicle._asdict().items()},
    }
    sim = SimConfig(t_final=cfg.t_final, dt=cfg.dt, tail=cfg.tail, dtype="float64")
    out, _ = engine.run(table, shared, sim, registry.paper(), chunk=len(table))
    assert np.all(out["status"] == "ok")
    return out


def test_engine_cases_in_absolute_coordinates_stay_inside_the_tube(certified):
    """400 certify cases (the box's corners first) through ``engine.run`` from absolute initial
    states: each case's final error is within the tube at t_final and its tail maximum within the
    tube's maximum over the tail window. With an arc of currents the tube depends on the reference
    heading: the same cases run for a reference at pi/6 leave the tube made for 1.0 (the check
    would catch a tube computed for the wrong heading)."""
    cfg, tb = certified
    cases = ct.draw(cfg, 400, seed=1)
    out = engine_table(cases, cfg, cfg.psi_d0)
    final, tail = out["final_pos_err"].to_numpy(), out["tail_pos_err"].to_numpy()
    assert np.all(final <= tb.bound[-1]), (final.max(), tb.bound[-1])
    window = tb.bound[tb.t >= cfg.t_final - cfg.tail - 1e-9].max()  # the tube's tail window
    assert np.all(tail <= window), (tail.max(), window)
    assert window <= tb.ultimate(cfg.tail)
    assert final.max() > 0.3 * tb.bound[-1]  # (a check with teeth: the cases reach the tube's scale)
    if not cfg.full_circle:
        assert final.max() > 0.75 * tb.bound[-1]
        wrong = engine_table(cases, cfg, math.pi / 6)["final_pos_err"].to_numpy()
        assert np.sum(wrong > tb.bound[-1]) >= 10, (wrong.max(), tb.bound[-1])
