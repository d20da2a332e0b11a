"""What sampled claims license: exact binomial bounds (Clopper-Pearson, from scipy.stats).

A claim tested on ``n`` i.i.d. cases drawn from a stated distribution, violated in ``k`` of them,
bounds the probability ``p`` of a violation under that distribution: ``p <= upper_bound(k, n, C)``
with confidence ``C`` (the one-sided Clopper-Pearson bound; for ``k = 0`` it is the scenario
bound ``1 - (1 - C)^(1/n)``). It says nothing about cases the distribution rarely draws: it is
not a worst case over the box.
"""

from __future__ import annotations

import math

import numpy as np


def scipy_stats():
    """``scipy.stats``, imported on first use (it takes a while to import)."""
    from scipy import stats

    return stats


def upper_bound(k: int, n: int, confidence: float) -> float:
    """One-sided exact (Clopper-Pearson) upper confidence bound on a binomial proportion: the
    largest ``p`` for which ``k`` or fewer violations in ``n`` draws has probability at least
    ``1 - confidence``. 1 for ``n = 0`` (nothing is known)."""
    if n == 0:
        return 1.0
    test = scipy_stats().binomtest(int(k), int(n), alternative="less")
    return float(test.proportion_ci(confidence_level=confidence, method="exact").high)


def interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided exact (Clopper-Pearson) interval on a binomial proportion; (0, 1) for ``n = 0``."""
    if n == 0:
        return 0.0, 1.0
    ci = scipy_stats().binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="exact")
    return float(ci.low), float(ci.high)


def samples_for(epsilon: float, confidence: float, claims: int = 1) -> int:
    """The fewest i.i.d. cases that certify ``p <= epsilon`` for each of ``claims`` claims at a
    shared ``confidence`` (Bonferroni: each at ``1 - (1 - confidence) / claims``) when no case
    violates any: the smallest ``n`` with ``(1 - epsilon)^n <= (1 - confidence) / claims``."""
    if not (0 < epsilon < 1 and 0 < confidence < 1 and claims >= 1):
        raise ValueError(
            f"need 0 < epsilon < 1, 0 < confidence < 1, claims >= 1; got {epsilon}, {confidence}, {claims}"
        )
    return math.ceil(math.log((1 - confidence) / claims) / math.log1p(-epsilon) - 1e-9)


def intervals(k, n, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """:func:`interval` for arrays of counts: the Clopper-Pearson limits as quantiles of the beta
    distribution (``scipy.stats.beta``; the same as ``binomtest``'s exact interval), 0 and 1 at the
    ends, NaN where ``n = 0``."""
    k, n = np.asarray(k, float), np.asarray(n, float)
    a = (1 - confidence) / 2
    with np.errstate(invalid="ignore", divide="ignore"):
        stats = scipy_stats()
        low = np.where(k > 0, stats.beta.ppf(a, k, n - k + 1), 0.0)
        high = np.where(k < n, stats.beta.ppf(1 - a, k + 1, n - k), 1.0)
    empty = n <= 0
    return np.where(empty, np.nan, low), np.where(empty, np.nan, high)


def quantile_interval(values, q: float, confidence: float = 0.95) -> tuple[float, float]:
    """Distribution-free interval for the ``q``-quantile of the distribution ``values`` were drawn
    from (i.i.d.): the order statistics ``x_(l) <= x_(u)`` (1-based) with ``l`` the largest and ``u``
    the smallest rank such that ``P(B < l) <= a`` and ``P(B >= u) <= a`` for ``B ~ Binomial(n, q)``
    and ``a = (1 - confidence) / 2`` (``scipy.stats.binom``), so that it covers the quantile with
    probability at least ``confidence``; -inf / +inf where ``n`` is too small for a rank."""
    x = np.sort(np.asarray(values, float)[~np.isnan(np.asarray(values, float))])
    n = len(x)
    if n == 0:
        return math.nan, math.nan
    a = (1 - confidence) / 2
    stats = scipy_stats()
    lo = int(stats.binom.ppf(a, n, q))  # smallest l with P(B <= l) >= a: P(B < l) < a
    hi = int(stats.binom.ppf(1 - a, n, q)) + 1  # P(B <= hi - 1) >= 1 - a: P(B >= hi) <= a
    return (x[lo - 1] if lo >= 1 else -math.inf), (x[hi - 1] if hi <= n else math.inf)
