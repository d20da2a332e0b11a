"""Theorem 1 as code: its gain conditions with margins, the reduced linear position subsystem, and
ISS bounds (the Lyapunov argument's and the exact asymptotic gain).

Everything here is vectorised NumPy over any batch shape of gains, ``r_d`` and vehicle parameters
(leaves broadcast together); it runs on the host, so it is the same on every JAX device.

Reduced subsystem (heading converged: ``psi_e = r_e = 0``, ``r = r_d``), ``x = (y_e, z, v_e, z_u)``::

    x' = A x + b u_c,   b = (0, 2, 0, 0),   u_c = V_C cos(beta_C - psi),  psi = psi_d0 + r_d t

with ``A`` from docs/model.md. ``V2 = x^T P x / 2``, ``P = diag(1, 1, m22^2/(m11^2 r_d), 1)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .params import Gains, Vehicle

Array = Any

#: Theorem 1's conditions, in the order they are reported.
CONDITIONS = ("k1>0", "(10) k2=k1*m11/m22", "k2>k1*r_d", "(12) C>0", "k3>0", "k4>0", "r_d>0", "r_d<m11/m22")
#: Relative tolerance within which the equality (10) counts as holding.
TIE_RTOL = 1e-9


def condition_12(k1: Array, r_d: Array, vehicle: Vehicle = Vehicle()) -> Array:
    """``C(k1, r_d) = 4 m22 d22 (m11 - m22 r_d) k1 - 2 r_d m22^2 d22 k1^3 - m11^2 (m11 - m22 r_d)``.

    Condition (12) with (10) substituted; ``C > 0`` is equivalent to the completed-square
    condition when ``0 < r_d < m11/m22`` (checked symbolically in the tests).
    """
    m11, m22, d22 = vehicle.m11, vehicle.m22, vehicle.d22
    a = m11 - m22 * r_d
    return 4 * m22 * d22 * a * k1 - 2 * r_d * m22**2 * d22 * k1**3 - m11**2 * a


def margins(gains: Gains, r_d: Array, vehicle: Vehicle = Vehicle()) -> dict[str, np.ndarray]:
    """Each condition's margin: positive inside, negative outside (for (10), minus the distance
    ``|k2 - k1 m11/m22|``, zero on the line). Arrays broadcast over the inputs."""
    k1, k2, k3, k4 = (np.asarray(g, float) for g in gains)
    r_d = np.asarray(r_d, float)
    ratio = np.asarray(vehicle.m11, float) / np.asarray(vehicle.m22, float)
    values = (
        k1,
        -np.abs(k2 - k1 * ratio) + 0.0,  # + 0.0: no -0
        k2 - k1 * r_d,
        condition_12(k1, r_d, vehicle),
        k3,
        k4,
        r_d,
        ratio - r_d,
    )
    shape = np.broadcast_shapes(*(np.shape(v) for v in values))
    return {name: np.broadcast_to(v, shape).astype(float) for name, v in zip(CONDITIONS, values, strict=True)}


def holds(gains: Gains, r_d: Array, vehicle: Vehicle = Vehicle()) -> dict[str, np.ndarray]:
    """Which conditions hold (booleans per condition), from :func:`margins`."""
    m = margins(gains, r_d, vehicle)
    tied = np.abs(
        np.asarray(gains.k1, float) * np.asarray(vehicle.m11, float) / np.asarray(vehicle.m22, float)
    )
    out = {name: v > 0 for name, v in m.items()}
    out["(10) k2=k1*m11/m22"] = -m["(10) k2=k1*m11/m22"] <= TIE_RTOL * np.maximum(tied, 1.0)
    return out


def all_hold(gains: Gains, r_d: Array, vehicle: Vehicle = Vehicle()) -> np.ndarray:
    """True where every condition of Theorem 1 holds."""
    return np.logical_and.reduce(list(holds(gains, r_d, vehicle).values()))


def verdict(gains: Gains, r_d: float, vehicle: Vehicle = Vehicle()) -> dict:
    """One gain set's verdict: ``{"holds", "failed", "margins", "inputs"}`` (JSON-ready)."""
    h = holds(gains, r_d, vehicle)
    m = margins(gains, r_d, vehicle)
    return {
        "holds": bool(all(bool(v) for v in h.values())),
        "failed": [name for name, v in h.items() if not bool(v)],
        "margins": {name: float(v) for name, v in m.items()},
        "inputs": {**{k: float(v) for k, v in gains._asdict().items()}, "r_d": float(r_d)},
    }


def reduced_system(gains: Gains, r_d: Array, vehicle: Vehicle = Vehicle()) -> tuple[np.ndarray, np.ndarray]:
    """The reduced position subsystem's ``A`` (shape ``(..., 4, 4)``) and input vector ``b``.

    ``y_e' = -k1 r_d y_e - r_d z + v_e``,
    ``z'   = r_d (1 + k1^2) y_e + (k1 r_d - k2) z + z_u - k1 v_e + 2 u_c``,
    ``v_e' = (m11/m22) r_d k2 z - (d22/m22) v_e - (m11/m22) r_d z_u``,
    ``z_u' = -z + (m22/m11) v_e - k3 z_u``.
    """
    k1, k2, k3, _ = (np.asarray(g, float) for g in gains)
    r_d = np.asarray(r_d, float)
    m11, m22, d22 = (np.asarray(v, float) for v in (vehicle.m11, vehicle.m22, vehicle.d22))
    shape = np.broadcast_shapes(k1.shape, k2.shape, k3.shape, r_d.shape, m11.shape, m22.shape, d22.shape)
    zero = np.zeros(shape)
    one = np.ones(shape)

    def row(*entries):
        return np.stack([np.broadcast_to(e, shape) for e in entries], axis=-1)

    A = np.stack(
        [
            row(-k1 * r_d, -r_d, one, zero),
            row(r_d * (1 + k1**2), k1 * r_d - k2, -k1, one),
            row(zero, (m11 / m22) * r_d * k2, -(d22 / m22), -(m11 / m22) * r_d),
            row(zero, -one, m22 / m11, -k3),
        ],
        axis=-2,
    )
    return A, np.array([0.0, 2.0, 0.0, 0.0])


def lyapunov_weights(r_d: Array, vehicle: Vehicle = Vehicle()) -> np.ndarray:
    """Diagonal of ``P`` in ``V2 = x^T P x / 2``: ``(1, 1, m22^2/(m11^2 r_d), 1)``."""
    c = np.asarray(vehicle.m22, float) ** 2 / (np.asarray(vehicle.m11, float) ** 2 * np.asarray(r_d, float))
    one = np.ones_like(c)
    return np.stack([one, one, c, one], axis=-1)


def max_real_eig(A: np.ndarray) -> np.ndarray:
    """Largest real part of the eigenvalues (Hurwitz where < 0)."""
    return np.linalg.eigvals(A).real.max(axis=-1)


def is_hurwitz(gains: Gains, r_d: Array, vehicle: Vehicle = Vehicle()) -> np.ndarray:
    """True where the reduced subsystem is exponentially stable."""
    return max_real_eig(reduced_system(gains, r_d, vehicle)[0]) < 0


def settle_time_linear(
    gains: Gains, r_d: Array, decades: float = 8.0, vehicle: Vehicle = Vehicle()
) -> np.ndarray:
    """Time [s] for the slowest linear mode to decay by ``e^-decades``: the reduced position
    subsystem's and the heading loop's (``r_e' = -psi_e - k4 r_e``, roots of ``s^2 + k4 s + 1``);
    inf where one does not decay."""
    sigma_pos = -max_real_eig(reduced_system(gains, r_d, vehicle)[0])
    k4 = np.asarray(gains.k4, float)
    sigma_head = np.where(k4 >= 2, (k4 - np.sqrt(np.maximum(k4**2 - 4, 0))) / 2, k4 / 2)
    sigma = np.minimum(sigma_pos, sigma_head)
    with np.errstate(divide="ignore"):
        return np.where(sigma > 0, decades / sigma, np.inf)


def decay_form(gains: Gains, r_d: Array, vehicle: Vehicle = Vehicle()) -> np.ndarray:
    """``Q = -(P A + A^T P)/2``: ``V2' = -x^T Q x + 2 z u_c`` for any gains (not only on (10))."""
    A, _ = reduced_system(gains, r_d, vehicle)
    P = lyapunov_weights(r_d, vehicle)
    PA = P[..., :, None] * A
    return -(PA + np.swapaxes(PA, -1, -2)) / 2


def v2_certifies(gains: Gains, r_d: Array, vehicle: Vehicle = Vehicle()) -> np.ndarray:
    """True where V2 is a Lyapunov certificate of the current-free reduced system (``Q > 0``)."""
    return np.linalg.eigvalsh(decay_form(gains, r_d, vehicle))[..., 0] > 0


def _position_map(k1):
    """``M`` with ``(z + k1 y_e, y_e) = M x``; ``x_e = z + k1 y_e + v_c/r_d``."""
    k1 = np.asarray(k1, float)
    zero, one = np.zeros_like(k1), np.ones_like(k1)
    return np.stack(
        [np.stack([k1, one, zero, zero], axis=-1), np.stack([one, zero, zero, zero], axis=-1)], axis=-2
    )


def lyapunov_bound(gains: Gains, r_d: Array, V_C: Array, vehicle: Vehicle = Vehicle()) -> np.ndarray:
    """Ultimate bound on the position error ``|(x_e, y_e)|`` [m] from the Lyapunov argument.

    With ``q = lambda_min(Q)`` and ``|u_c| <= V_C``: ``V2' <= -q |x|^2 + 2 V_C |z| < 0`` outside the
    ball ``|x| <= rho = 2 V_C / q``. The smallest level set of V2 containing that ball is entered
    and never left, so ultimately ``|x| <= sqrt(p_max / p_min) rho`` (``p`` the diagonal of ``P``),
    and ``|(x_e, y_e)| <= ||M||_2 |x| + V_C / r_d``. Infinite where V2 does not certify.
    """
    q = np.linalg.eigvalsh(decay_form(gains, r_d, vehicle))[..., 0]
    p = lyapunov_weights(r_d, vehicle)
    spread = np.sqrt(p.max(axis=-1) / p.min(axis=-1))
    M_norm = np.linalg.norm(_position_map(gains.k1), ord=2, axis=(-2, -1))
    V_C = np.asarray(V_C, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = M_norm * spread * 2 * V_C / q + V_C / np.asarray(r_d, float)
    return np.where(q > 0, bound, np.inf)


def analytic_bound(gains: Gains, r_d: Array, V_C: Array, vehicle: Vehicle = Vehicle()) -> np.ndarray:
    """Exact asymptotic bound on ``|(x_e, y_e)|`` [m] of the reduced system under the current.

    Once the heading has converged, ``psi = psi_d0 + r_d t``, so the body frame sees the current
    as the sinusoid ``u_c = V_C Re(e^{i theta} e^{-i r_d t})``, ``v_c = V_C Re(-i e^{i theta}
    e^{-i r_d t})``. The steady state is ``x = Re(X e^{-i r_d t})`` with
    ``X = (-i r_d I - A)^{-1} b V_C``, and ``(x_e, y_e) = Re(W e^{-i r_d t})`` with
    ``W = (X_z + k1 X_y - i V_C / r_d, X_y)``; the largest ``|(x_e, y_e)|`` over a period is the
    largest singular value of ``[Re W, Im W]``, whatever the direction ``theta``. Infinite where the
    reduced system is not Hurwitz (no steady state).
    """
    A, b = reduced_system(gains, r_d, vehicle)
    r_d = np.asarray(r_d, float)
    s = (-1j * r_d)[..., None, None] * np.eye(4) - A
    X = np.linalg.solve(s, np.broadcast_to(b, A.shape[:-1]).astype(complex)[..., None])[..., 0]
    k1 = np.asarray(gains.k1, float)
    W = np.stack([X[..., 1] + k1 * X[..., 0] - 1j / r_d, X[..., 0]], axis=-1)
    G = np.stack([W.real, W.imag], axis=-1)
    gain = np.linalg.norm(G, ord=2, axis=(-2, -1))
    return np.where(max_real_eig(A) < 0, gain * np.asarray(V_C, float), np.inf)


def largest_r_d(vehicle: Vehicle = Vehicle()) -> np.ndarray:
    """The supremum of the ``r_d`` [rad/s] at which some ``k1`` satisfies (12) with (10).

    ``C(k1) = -alpha k1^3 + beta k1 - gamma`` (:func:`condition_12`, ``a = m11 - m22 r_d > 0``,
    ``alpha = 2 r_d m22^2 d22``, ``beta = 4 m22 d22 a``, ``gamma = m11^2 a``) is largest over
    ``k1 > 0`` at ``k1* = sqrt(beta / (3 alpha))``, where it is ``2 beta k1* / 3 - gamma``; that is
    positive iff ``4 beta^3 > 27 alpha gamma^2``, i.e. iff
    ``128 m22 d22^2 (m11 - m22 r_d) > 27 r_d m11^4``, linear in ``r_d``::

        r_d < 128 m11 m22 d22^2 / (27 m11^4 + 128 m22^2 d22^2)   (< m11/m22, so k2 > k1 r_d holds too)
    """
    m11, m22, d22 = (np.asarray(v, float) for v in (vehicle.m11, vehicle.m22, vehicle.d22))
    return 128 * m11 * m22 * d22**2 / (27 * m11**4 + 128 * m22**2 * d22**2)


def k1_interval(r_d: Array, vehicle: Vehicle = Vehicle()) -> tuple[np.ndarray, np.ndarray]:
    """The open interval ``(lo, hi)`` of ``k1`` where (12) holds at ``r_d`` (NaN where none does).

    The two positive roots of ``C(k1) = 0`` (:func:`condition_12`), by the trigonometric solution
    of the depressed cubic ``k^3 + p k + q = 0``, ``p = -beta/alpha``, ``q = gamma/alpha`` (three
    real roots exactly when :func:`largest_r_d` exceeds ``r_d``). With (10) (``k2 = k1 m11/m22``)
    and ``k3, k4 > 0``, every ``k1`` inside satisfies all of Theorem 1's conditions.
    """
    m11, m22, d22 = (np.asarray(v, float) for v in (vehicle.m11, vehicle.m22, vehicle.d22))
    r_d = np.asarray(r_d, float)
    a = m11 - m22 * r_d
    ok = (r_d > 0) & (a > 0) & (r_d < largest_r_d(vehicle))
    a, r = np.where(ok, a, 1.0), np.where(ok, r_d, 1.0)
    # s = 2 sqrt(-p/3) = 2 sqrt(2 a / (3 r_d m22)), held as t = 1/s (s overflows as r_d -> 0);
    # 3 q / p = -3 m11^2 / (4 m22 d22) (alpha and a cancel)
    t = 0.5 * np.sqrt(3 * m22 / (2 * a)) * np.sqrt(r)  # (apart: a subnormal r_d keeps its bits)
    x = np.clip(-3 * m11**2 / (4 * m22 * d22) * t, -1.0, 1.0)  # cos(3 phi) = (3q / 2p) sqrt(-3/p)
    hi = np.cos(np.arccos(x) / 3) / t  # (the third root, s cos(phi + 2 pi / 3), is negative)
    # s cos(phi - 2 pi / 3) = -s sin(arcsin(x) / 3): no cancellation, finite as r_d -> 0, where it
    # tends to gamma / beta = m11^2 / (4 m22 d22)
    lo = -np.sin(np.arcsin(x) / 3) / t
    return np.where(ok, lo, np.nan), np.where(ok, hi, np.nan)
