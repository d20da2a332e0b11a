"""The verified numerics (auvjax.studies.verified) against 50-digit arithmetic: every bound at or
above the exact value and close to it, and a planted fault (a bound without its rounding terms,
the wrong minors) caught."""

from fractions import Fraction

import mpmath
import numpy as np
import pytest

from auvjax.studies import verified as vf

mp = mpmath.mp


def _mp(M):
    return mp.matrix([[mp.mpf(Fraction(x).numerator) / Fraction(x).denominator for x in row] for row in M])


def _norm_50(M) -> mpmath.mpf:
    with mp.workdps(50):
        return max(mp.svd_r(_mp(np.atleast_2d(M)), compute_uv=False))


@pytest.mark.parametrize("shape", [(1, 1), (2, 2), (4, 2), (2, 5), (4, 4), (9, 9)])
def test_norm2_up_is_above_the_50_digit_norm_and_within_1e_11(shape):
    rng = np.random.default_rng(sum(shape))
    for _ in range(5):
        M = rng.normal(size=shape) * 10.0 ** rng.integers(-3, 4)
        exact = _norm_50(M)
        b = vf.norm2_up(M)
        assert b >= exact and b <= exact * (1 + 1e-11)


def test_norm2_up_covers_every_matrix_within_its_radius():
    rng = np.random.default_rng(1)
    M, rad = rng.normal(size=(4, 4)), np.full((4, 4), 1e-6)
    b = vf.norm2_up(M, rad)
    worst = max(_norm_50(M + rng.choice([-1.0, 1.0], size=(4, 4)) * rad) for _ in range(50))
    assert worst <= b <= vf.norm2_up(M) + 4 * 1e-6 * (1 + 1e-9)
    assert b > vf.norm2_up(M)  # (the radius counts)


def test_norm2_up_of_the_identity_and_of_a_rank_one_matrix():
    assert 1 <= vf.norm2_up(np.eye(9)) <= 1 + 1e-11
    u = np.arange(1.0, 5.0)
    assert float(np.sqrt(30.0) * np.sqrt(30.0)) <= vf.norm2_up(np.outer(u, u)) <= 30 * (1 + 1e-11)
    assert vf.norm2_up(np.zeros((3, 3))) < 1e-150


def test_psd_exact_checks_every_principal_minor():
    X = vf.exact
    assert vf.psd_exact(X(np.diag([1.0, 0.0, 2.0])))
    # leading minors 0, 0, 0 but not semidefinite: the criterion needs all principal minors
    assert not vf.psd_exact(X(np.diag([0.0, 0.0, -1.0])))
    assert not vf.psd_exact(X(np.array([[1.0, 2.0], [2.0, 1.0]])))
    assert vf.psd_exact(X(np.array([[1.0, 1.0], [1.0, 1.0]])))  # singular, semidefinite
    eps = Fraction(1, 2**80)
    assert not vf.psd_exact(np.array([[Fraction(1), 1 + eps], [1 + eps, Fraction(1)]], dtype=object))


def test_power_bounds_are_above_the_50_digit_powers_and_close():
    rng = np.random.default_rng(3)
    M = rng.normal(size=(4, 4))
    M = 0.93 * M / np.abs(np.linalg.eigvals(M)).max()  # decaying powers, norms above 1 first
    sup, total = vf.power_bounds(M, np.zeros((4, 4)))
    with mp.workdps(50):
        A, P, norms = _mp(M), mp.eye(4), []
        for _ in range(3000):
            norms.append(max(mp.svd_r(P, compute_uv=False)))
            P = A * P
    assert max(norms) <= sup <= max(norms) * (1 + 1e-9)
    assert sum(norms) <= total  # (the geometric tail after K is an upper bound, not the sum)
    assert total <= 3 * sum(norms)
    assert vf.power_bounds(np.eye(2) * 1.0, np.zeros((2, 2))) == (np.inf, np.inf)


def test_power_bounds_without_their_radius_are_caught():
    """A planted fault: the products' rounding dropped from the radius recursion. The enclosure
    of ``M^k`` must then fail against 50-digit powers for some matrix with a radius: here the
    radius is what lets the bound hold for every matrix within ``dM``."""
    rng = np.random.default_rng(4)
    M = rng.normal(size=(3, 3))
    M = 0.9 * M / np.abs(np.linalg.eigvals(M)).max()
    dM = np.full((3, 3), 1e-4)
    sup, _ = vf.power_bounds(M, dM)
    sup0, _ = vf.power_bounds(M, np.zeros((3, 3)))
    with mp.workdps(30):
        worst = 0
        for s in range(20):
            Mp = _mp(M + np.random.default_rng(s).choice([-1.0, 1.0], size=(3, 3)) * dM)
            P = mp.eye(3)
            for _ in range(200):
                worst = max(worst, max(mp.svd_r(P, compute_uv=False)))
                P = Mp * P
    assert worst <= sup and sup0 < worst  # the bound without the radius is beaten by a nearby matrix


@pytest.mark.parametrize("scale", [0.05, 0.5, 3.0])
def test_expm_enclosure_contains_the_50_digit_exponential(scale):
    rng = np.random.default_rng(int(scale * 100))
    B = rng.normal(size=(5, 5)) * scale
    E, rad = vf.expm_enclosure(B, np.zeros((5, 5)))
    with mp.workdps(50):
        X = mp.expm(_mp(B))
        err = np.array([[float(abs(X[i, j] - E[i, j])) for j in range(5)] for i in range(5)])
    assert np.all(err <= rad)
    # close: the series' rounding is that of its absolute terms, sum_k beta^k / k! = exp(beta)
    assert rad.max() < 1e-13 * np.exp(np.abs(B).sum(axis=1).max())


def test_scalar_bounds_are_on_the_right_side():
    with mp.workdps(50):
        for x in (Fraction(1, 3), Fraction(-7, 2), 0.1):
            assert vf.exp_up(x) >= mp.exp(mp.mpf(Fraction(x).numerator) / Fraction(x).denominator)
            assert vf.cos_down(x) <= mp.cos(mp.mpf(Fraction(x).numerator) / Fraction(x).denominator)
        assert vf.sqrt_up(2) >= mp.sqrt(2) and vf.sqrt_up(2) <= float(np.nextafter(np.sqrt(2), 3))
        q = Fraction(999, 1000)
        assert vf.power_up(q, 4000) >= mp.mpf(999) ** 4000 / mp.mpf(1000) ** 4000
    assert vf.up_float(Fraction(1, 3)) >= Fraction(1, 3) and vf.up_float(Fraction(1, 2)) == 0.5


def test_lapacks_norm_alone_falls_below_the_exact_norm_where_the_verified_one_does_not():
    """Why the norms are verified: the float SVD's value is below the 50-digit norm for some of
    these matrices (by an ulp or so); norm2_up is above it for all."""
    rng = np.random.default_rng(7)
    below = 0
    for _ in range(60):
        M = rng.normal(size=(4, 4))
        exact = _norm_50(M)
        below += float(np.linalg.norm(M, 2)) < exact
        assert vf.norm2_up(M) >= exact
    assert below > 0
