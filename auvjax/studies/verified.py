"""Verified numerics for small matrices: upper bounds that hold for the exact values.

What is computed in float64 (IEEE binary64, round to nearest, unit roundoff :data:`U`) is either
enclosed by a-priori rounding bounds (Higham, Accuracy and Stability of Numerical Algorithms, 2nd
ed.: :func:`gamma`, :func:`up`) or checked in exact rational arithmetic (``fractions.Fraction``:
a float is an exact rational, so products and sums of floats are exact there). Transcendental
scalars come from ``mpmath``'s interval arithmetic (outward rounding, :func:`exp_up`).

- :func:`norm2_up`: the spectral norm of every matrix within ``rad`` of ``M``: the float SVD's
  value, raised by ``2^-40``, verified by an exact ``LDL^T`` of ``s^2 I - M^T M`` (positive
  pivots), plus ``||rad||_F``;
- :func:`psd_exact`: positive semidefiniteness of an exact symmetric matrix (every principal minor);
- :func:`power_bounds`: ``sup_k ||M^k||_2`` and ``sum_k ||M^k||_2`` over every ``M`` of an
  entrywise enclosure, from midpoint-radius powers;
- :func:`expm_enclosure`: ``expm(B)`` of an enclosed ``B`` by its Taylor series with the products'
  rounding and the series' tail.
"""

from __future__ import annotations

import itertools
import math
from fractions import Fraction

import numpy as np

#: The unit roundoff of IEEE binary64 with rounding to nearest.
U = 2.0**-53
#: An absolute term added to every computed majorant and to every step of a recursion: it covers
#: what gradual underflow can lose (``|eta| <= 2^-1075`` per product, amplified by the later
#: factors of a majorant, at most ``(9 max(1, |entry|))^8 <= 2^300`` for entries below ``2^30``,
#: over at most 2^40 products: below 2^-700).
TINY = 2.0**-700
#: The same for 2-norms computed as square roots of sums of squares (a square below 2^-1022 is
#: lost: at most 2^-500 over the at most 81 entries of a norm).
TINY_NORM = 2.0**-500


def gamma(k: int) -> float:
    """An upper bound of Higham's ``gamma_k = k u / (1 - k u)`` (Lemma 3.1): ``(k + 1) u``, exact
    in floats, valid for ``k (k + 1) u <= 1``. A product ``A B`` with inner dimension ``k``
    computed in floats, in any order of summation and with or without fused multiply-adds, is
    within ``gamma_k |A| |B|`` entrywise of the exact one (eq. (3.13)); a straight-line program of
    ``+, -, *`` (and ``/``, ``sqrt``) of depth ``d`` is within ``gamma_d`` times the same program
    evaluated on absolute values (subtractions as additions) of the exact value (Lemma 3.3)."""
    return (k + 1) * U


def up(x, d: int = 0):
    """``x >= 0``, computed by a program of ``+, *, /, sqrt`` of depth at most ``d`` on
    nonnegative numbers, raised to an upper bound of the exact value: every operation multiplies
    by some ``1 + delta``, ``|delta| <= u``, so the exact value is at most ``x / (1 - u)^d <= x
    (1 + 2 d u)``, and ``fl(x c) >= x c (1 - u) >= x (1 + 2 d u)`` for the constant ``c = 1 +
    (d + 2) 2^-52`` (exact in floats)."""
    return x * (1.0 + (d + 2) * 2.0**-52)


def up_float(q: Fraction) -> float:
    """The smallest float ``>= q`` (``float()`` rounds to nearest; one step up where it rounded down)."""
    f = float(q)
    return f if Fraction(f) >= q else float(np.nextafter(f, math.inf))


def exact(M) -> np.ndarray:
    """A float array as an object array of ``Fraction`` (the same values, exactly)."""
    M = np.asarray(M)
    if M.dtype == object:
        return M
    return np.array([Fraction(float(x)) for x in M.ravel()], dtype=object).reshape(M.shape)


def radius_of(approx: np.ndarray, exact_values) -> np.ndarray:
    """``|approx - exact|`` rounded up, entrywise (exact: an array or nested lists of Fractions)."""
    approx = np.asarray(approx, float)
    ex = np.array(exact_values, dtype=object)
    return np.array(
        [up_float(abs(Fraction(float(f)) - q)) for f, q in zip(approx.ravel(), ex.ravel(), strict=True)]
    ).reshape(approx.shape)


def rounded(M_exact) -> tuple[np.ndarray, np.ndarray]:
    """``(float, radius)`` of an exact (Fraction) array: the nearest floats and ``|float - exact|``
    rounded up."""
    ex = np.asarray(M_exact, dtype=object)
    f = np.array([float(q) for q in ex.ravel()]).reshape(ex.shape)
    return f, radius_of(f, ex)


def frob_up(M) -> float:
    """An upper bound of ``||M||_F`` (floats)."""
    M = np.abs(np.asarray(M, float))
    return float(up(math.sqrt(float(np.sum(M * M))), M.size + 4)) + TINY_NORM


def _pd_exact(S) -> bool:
    """An exact symmetric matrix (Fractions) is positive definite: ``LDL^T`` without pivoting has
    only positive pivots (it exists and does so exactly for positive definite matrices)."""
    S = [list(row) for row in S]
    n = len(S)
    for k in range(n):
        piv = S[k][k]
        if not piv > 0:
            return False
        for i in range(k + 1, n):
            f = S[i][k] / piv
            if f:
                for j in range(k + 1, i + 1):
                    S[i][j] -= f * S[k][j]
                    S[j][i] = S[i][j]
    return True


def _det_exact(S) -> Fraction:
    """The determinant of an exact square matrix (Gaussian elimination in Fractions)."""
    S = [list(row) for row in S]
    n, det = len(S), Fraction(1)
    for k in range(n):
        p = next((i for i in range(k, n) if S[i][k] != 0), None)
        if p is None:
            return Fraction(0)
        if p != k:
            S[k], S[p] = S[p], S[k]
            det = -det
        det *= S[k][k]
        for i in range(k + 1, n):
            f = S[i][k] / S[k][k]
            if f:
                for j in range(k, n):
                    S[i][j] -= f * S[k][j]
    return det


def psd_exact(S) -> bool:
    """An exact symmetric matrix (Fractions) is positive semidefinite: every principal minor is
    ``>= 0`` (the criterion for semidefiniteness; the leading ones alone do not suffice)."""
    S = np.asarray(S, dtype=object)
    n = len(S)
    return all(
        _det_exact(S[np.ix_(idx, idx)]) >= 0
        for r in range(1, n + 1)
        for idx in itertools.combinations(range(n), r)
    )


def norm2_up(M, rad=None) -> float:
    """An upper bound of ``||M'||_2`` for every ``M'`` with ``|M' - M| <= rad`` entrywise (``M``
    floats taken as exact): ``s`` from the float SVD raised by ``2^-40`` and verified by an exact
    ``LDL^T`` of ``s^2 I - G`` (``G`` the exact Gram matrix of ``M``'s shorter side; raised
    further where that fails, Frobenius as the last resort), plus ``||rad||_F``."""
    M = np.atleast_2d(np.asarray(M, float))
    extra = 0.0 if rad is None else frob_up(rad)
    if M.size == 0 or not np.any(M):
        return float(up(extra, 1)) + TINY_NORM
    X = exact(M)
    G = X.T @ X if M.shape[0] >= M.shape[1] else X @ X.T
    s0 = float(np.linalg.norm(M, 2))
    bound = frob_up(M)
    for slack in (2.0**-40, 2.0**-30, 2.0**-20, 2.0**-10):
        s = float(up(s0 * (1 + slack), 2)) + TINY_NORM
        if s >= bound:
            break
        S = -G
        for i in range(len(G)):
            S[i, i] += Fraction(s) ** 2
        if _pd_exact(S):
            bound = s
            break
    return float(up(bound + extra, 1))


def power_bounds(M: np.ndarray, dM: np.ndarray, limit: int = 100_000) -> tuple[float, float]:
    """Upper bounds of ``(sup_k ||M'^k||_2, sum_k ||M'^k||_2)`` over ``k >= 0`` for every ``M'``
    with ``|M' - M| <= dM``: the powers ``P_k = fl(M P_{k-1})`` with radii ``R_k >= |M'^k - P_k|``
    (``R_k = (|M| + dM) R_{k-1} + (dM + gamma_m |M|) |P_{k-1}|``, raised), their norms by
    :func:`norm2_up`, up to the first ``K`` whose bound is ``<= 1/2`` (then ``||M'^(qK + r)|| <=
    2^-q ||M'^r||``). ``(inf, inf)`` where the powers do not decay within ``limit``."""
    M, dM = np.asarray(M, float), np.asarray(dM, float)
    m = len(M)
    if not np.abs(np.linalg.eigvals(M)).max() < 1:  # (its powers do not decay: nothing to show)
        return math.inf, math.inf
    aM, eM = np.abs(M) + dM, dM + gamma(m) * np.abs(M)
    P, R = np.eye(m), np.zeros((m, m))
    bounds = []
    for k in range(limit):
        b = norm2_up(P, R)
        if not b < 1e100:
            break
        if k >= 1 and b <= 0.5:
            total = Fraction(float(up(math.fsum(bounds), len(bounds) + 2)))
            return max(bounds), up_float(total / (1 - Fraction(b)))
        bounds.append(b)
        P, R = M @ P, up(aM @ R + eM @ np.abs(P), 2 * m + 6) + TINY
    return math.inf, math.inf


def expm_enclosure(B: np.ndarray, dB: np.ndarray, tol: float = 2.0**-80) -> tuple[np.ndarray, np.ndarray]:
    """``(E, rad)`` with ``|expm(B') - E| <= rad`` entrywise for every ``B'`` with ``|B' - B| <=
    dB``: the Taylor terms ``T_k = fl(fl(T_{k-1} B) / k)`` with radii (the factor's radius, the
    product's ``gamma_m`` and the division's ``u``), their float sum's ``gamma_N``, and the tail
    ``sum_{k > N} beta^k / k! <= beta^(N+1) / (N+1)! / (1 - beta / (N + 2))`` (``beta`` an upper
    bound of ``||B'||_inf``, which bounds every entry of ``B'^k``'s row sums)."""
    B, dB = np.asarray(B, float), np.asarray(dB, float)
    m = len(B)
    beta = float(up(np.max(np.sum(np.abs(B) + dB, axis=1)), m + 2))
    if not beta < 64:
        raise ValueError(f"expm_enclosure: ||B||_inf = {beta:.3g} is too large for its series (scale it)")
    aB, eB = np.abs(B) + dB, dB + gamma(m) * np.abs(B)
    T, R = np.eye(m), np.zeros((m, m))
    terms, radii = [T], [R]
    term = Fraction(1)
    for k in range(1, 1000):
        term *= Fraction(beta) / k
        if k > beta and term * Fraction(beta) / (k + 1) / (1 - Fraction(beta) / (k + 2)) <= tol * 1e-3:
            break
        T, R = (T @ B) / k, up((aB @ R + eB @ np.abs(T)) / k + U * np.abs(T @ B) / k, 2 * m + 8) + TINY
        terms.append(T)
        radii.append(R)
    N = len(terms) - 1
    tail = up_float((Fraction(beta) ** (N + 1) / math.factorial(N + 1)) / (1 - Fraction(beta) / (N + 2)))
    E = np.zeros((m, m))
    for T in terms:
        E = E + T
    absum = np.sum([np.abs(T) for T in terms], axis=0)
    rad = up(np.sum(radii, axis=0) + gamma(N + 1) * absum, N + 4) + tail + TINY
    return E, rad


def exp_up(x: float | Fraction) -> float:
    """An upper bound of ``exp(x)`` (mpmath's interval arithmetic, outward rounded)."""
    return _hi(_iv().exp(_iv_of(x)))


def sqrt_up(x: float | Fraction) -> float:
    """An upper bound of ``sqrt(x)``, ``x >= 0``."""
    return _hi(_iv().sqrt(_iv_of(x)))


def power_up(x: float | Fraction, n: int) -> float:
    """An upper bound of ``x^n``, ``x >= 0`` (without the exact rational's growth in ``n``)."""
    return _hi(_iv_of(x) ** int(n))


def cos_down(x: float | Fraction) -> float:
    """A lower bound of ``cos(x)``."""
    return -_hi(-_iv().cos(_iv_of(x)))


def _iv():
    import mpmath

    mpmath.iv.prec = 80
    return mpmath.iv


def _iv_of(x):
    iv = _iv()
    q = Fraction(x)
    return iv.mpf(q.numerator) / iv.mpf(q.denominator)


def _hi(v) -> float:
    """The smallest float at or above an interval's upper end."""
    sign, man, exp, _ = v._mpi_[1]  # mpmath's raw upper end: (-1)^sign man 2^exp
    if man == 0:
        return 0.0 if exp == 0 else math.inf  # (zero, or one of mpmath's special values)
    q = Fraction(int(man)) * Fraction(2) ** int(exp)
    return up_float(-q if sign else q)
