"""Paths AUVs fly: straight lines, lawnmower surveys and waypoint routes, as chains of segments of
constant curvature, and the reference pose at an arc length along them.

A path is an array ``(n, 5)`` of segments ``(x0, y0, psi0, kappa, length)``: a segment starts at
``(x0, y0)`` with heading ``psi0`` [rad] and curvature ``kappa`` [1/m] (0 on a straight, ``1/R``
turning to port, ``-1/R`` to starboard; ``psi' = kappa`` per metre, counterclockwise in the
``(x, y)`` plane as ``r > 0`` is for the vehicle) and runs ``length`` [m]. At ``sigma`` metres into
a segment

    psi = psi0 + kappa sigma,
    (x, y) = (x0, y0) + sigma (cos, sin)(psi0 + kappa sigma / 2) sinc(kappa sigma / 2)

(``sin(a + b) - sin(a) = 2 cos(a + b/2) sin(b/2)``: exact for every ``kappa``, 0 included). Past
the end the path goes on along its last tangent. The builders (:func:`line`, :func:`lawnmower`,
:func:`waypoints`) run on the host in float64 and refuse nonsense with one line naming the input;
:func:`pose` is pure JAX, batched over ``s`` (and over paths of the same segment count).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from .schema import InvalidInput

#: The columns of a path's segments.
SEGMENT = ("x0", "y0", "psi0", "kappa", "length")


def _sinc(x):
    """``sin(x) / x`` with its limit 1 at 0 (and finite gradients there)."""
    safe = jnp.where(jnp.abs(x) < 1e-4, 1.0, x)
    return jnp.where(jnp.abs(x) < 1e-4, 1.0 - x * x / 6.0 + x**4 / 120.0, jnp.sin(safe) / safe)


def along(seg, sigma):
    """``(x, y, psi)`` at ``sigma`` metres along one segment ``(x0, y0, psi0, kappa, length)``
    (any ``sigma``: beyond its length the same arc or line continued)."""
    x0, y0, psi0, kappa, _ = (seg[..., i] for i in range(5))
    half = 0.5 * kappa * sigma
    chord = sigma * _sinc(half)
    mid = psi0 + half
    return x0 + chord * jnp.cos(mid), y0 + chord * jnp.sin(mid), psi0 + kappa * sigma


def starts(path) -> jnp.ndarray:
    """The arc length at which each segment starts and, last, the total: ``(..., n + 1)``."""
    lengths = path[..., 4]
    return jnp.concatenate([jnp.zeros_like(lengths[..., :1]), jnp.cumsum(lengths, axis=-1)], axis=-1)


def pose(path, s):
    """The reference on ``path`` at arc length ``s`` [m]: ``(x, y, psi, kappa)``; before 0 the first
    segment's line backwards, past the end the last tangent continued (curvature 0 there).

    Args:
        path: ``(..., n, 5)`` segments (:data:`SEGMENT`); leading axes broadcast with ``s``'s.
        s: arc length [m].
    Returns:
        ``(x, y, psi, kappa)``, each of the broadcast shape.
    """
    path = jnp.asarray(path)
    s = jnp.asarray(s, path.dtype)
    shape = jnp.broadcast_shapes(jnp.shape(s), path.shape[:-2])
    path = jnp.broadcast_to(path, shape + path.shape[-2:])
    s = jnp.broadcast_to(s, shape)
    edge = starts(path)
    total = edge[..., -1]
    i = jnp.sum(s[..., None] >= edge[..., 1:-1], axis=-1)  # the segment s is on (0 .. n - 1)
    seg = jnp.take_along_axis(path, i[..., None, None], axis=-2)[..., 0, :]
    start = jnp.take_along_axis(edge, i[..., None], axis=-1)[..., 0]
    sigma = jnp.minimum(s, total) - start
    x, y, psi = along(seg, sigma)
    past = jnp.maximum(s - total, 0.0)  # beyond the end: straight on along the last tangent
    x, y = x + past * jnp.cos(psi), y + past * jnp.sin(psi)
    kappa = jnp.where(s < total, seg[..., 3], 0.0)
    return x, y, psi, kappa


def end_points(path: np.ndarray) -> np.ndarray:
    """The end of every segment, ``(n, 3)``: ``(x, y, psi)`` (host, float64)."""
    path = np.asarray(path, float)
    out = [np.asarray(along(jnp.asarray(seg), seg[4]), float) for seg in path]
    return np.array(out)


def _finite(name: str, value, low=None, strictly=True) -> float:
    v = float(value)
    ok = math.isfinite(v) and (low is None or (v > low if strictly else v >= low))
    if not ok:
        bound = "" if low is None else f" {'>' if strictly else '>='} {low:g}"
        raise InvalidInput(f"{{{name}}} must be a finite number{bound}, got {value!r}", name)
    return v


def line(x0: float = 0.0, y0: float = 0.0, psi0: float = 0.0, length: float = 1000.0) -> np.ndarray:
    """A straight line from ``(x0, y0)`` along ``psi0`` for ``length`` metres (and on beyond)."""
    length = _finite("leg_length", length, 0.0)
    return np.array([[_finite("x_d0", x0), _finite("y_d0", y0), _finite("psi_d0", psi0), 0.0, length]])


def lawnmower(
    x0: float = 0.0,
    y0: float = 0.0,
    psi0: float = 0.0,
    legs: int = 4,
    leg_length: float = 200.0,
    leg_spacing: float = 40.0,
    turn_radius: float | None = None,
) -> np.ndarray:
    """A lawnmower survey: ``legs`` straight legs of ``leg_length`` [m], ``leg_spacing`` [m]
    apart, stacked to port of the first (which runs along ``psi0`` from ``(x0, y0)``), joined by
    turns of ``turn_radius`` (default ``leg_spacing / 2``: a semicircle; a smaller radius turns a
    quarter circle, runs a straight connector of ``leg_spacing - 2 R`` and turns another quarter).
    Turns alternate port and starboard, so the legs alternate ``psi0`` and ``psi0 + pi``."""
    x0, y0, psi0 = _finite("x_d0", x0), _finite("y_d0", y0), _finite("psi_d0", psi0)
    if isinstance(legs, bool) or int(legs) != legs or not 1 <= int(legs) <= 10_000:
        raise InvalidInput(f"{{legs}} must be an integer from 1 to 10,000, got {legs!r}", "legs")
    legs = int(legs)
    L = _finite("leg_length", leg_length, 0.0)
    w = _finite("leg_spacing", leg_spacing, 0.0)
    R = w / 2 if turn_radius is None else _finite("turn_radius", turn_radius, 0.0)
    if R > w / 2 * (1 + 1e-12):
        raise InvalidInput(
            f"{{turn_radius}} must be at most {{leg_spacing}} / 2 = {w / 2:g} m (the turn fits between "
            f"two legs), got {R:g}",
            "turn_radius",
        )
    R = min(R, w / 2)
    segs, x, y, psi = [], x0, y0, psi0
    for k in range(legs):
        segs.append([x, y, psi, 0.0, L])
        x, y = x + L * math.cos(psi), y + L * math.sin(psi)
        if k == legs - 1:
            break
        turn = 1.0 if k % 2 == 0 else -1.0  # port first, then starboard, ...
        pieces = [(turn / R, math.pi * R)] if w - 2 * R <= 1e-12 * w else [
            (turn / R, 0.5 * math.pi * R), (0.0, w - 2 * R), (turn / R, 0.5 * math.pi * R)
        ]  # fmt: skip
        for kappa, length in pieces:
            segs.append([x, y, psi, kappa, length])
            x, y, psi = (float(v) for v in along(jnp.asarray(np.array([x, y, psi, kappa, length])), length))
        psi = psi0 + math.pi * ((k + 1) % 2)  # (the exact heading of the next leg)
        x, y = _leg_start(x0, y0, psi0, L, w, k + 1)  # (and its exact start)
    return np.array(segs)


def _leg_start(x0, y0, psi0, L, w, k):
    """Where leg ``k`` of a lawnmower starts, exactly: ``k`` spacings to port, at the end of the
    previous leg (its far end for odd ``k``)."""
    c, s = math.cos(psi0), math.sin(psi0)
    along_ = L if k % 2 == 1 else 0.0
    return x0 + along_ * c - k * w * s, y0 + along_ * s + k * w * c


def waypoints(points, turn_radius: float = 10.0) -> np.ndarray:
    """Straight legs through ``points`` ``[(x, y), ...]`` (at least two), each corner rounded by a
    circular arc of ``turn_radius`` [m] tangent to both legs (it starts ``R tan(|theta| / 2)``
    before the corner, ``theta`` the turn), so the path passes inside the corners. Refused: repeated
    points, a reversal (``|theta| = pi``), a radius that is not > 0 (a sharp corner), or one whose
    arcs would overlap on a leg."""
    P = np.asarray(points, float)
    if P.ndim != 2 or P.shape[1] != 2 or len(P) < 2 or not np.all(np.isfinite(P)):
        raise InvalidInput(
            "{waypoints} must be at least two finite points [[x, y], ...], got "
            + repr(np.asarray(points).tolist() if isinstance(points, np.ndarray) else points)[:60],
            "waypoints",
        )
    R = _finite("turn_radius", turn_radius)
    if R <= 0:  # a corner without an arc is a jump in heading: no vehicle flies it
        raise InvalidInput(
            f"{{turn_radius}} must be > 0 m (each corner is rounded by an arc of this radius; sharp "
            f"corners are not flown), got {R:g}",
            "turn_radius",
        )
    d = np.diff(P, axis=0)
    lengths = np.hypot(d[:, 0], d[:, 1])
    if np.any(lengths <= 0):
        i = int(np.argmin(lengths))
        raise InvalidInput(f"{{waypoints}} {i} and {i + 1} are the same point", "waypoints")
    heads = np.arctan2(d[:, 1], d[:, 0])
    turns = np.angle(np.exp(1j * np.diff(heads)))  # in (-pi, pi]
    if np.any(np.abs(turns) > math.pi * (1 - 1e-9)):
        i = int(np.argmax(np.abs(turns))) + 1
        raise InvalidInput(f"{{waypoints}}: the path reverses at point {i} (a 180 degree turn)", "waypoints")
    cut = R * np.tan(np.abs(turns) / 2)  # tangent distance of each corner's arc
    before = np.concatenate([[0.0], cut])  # trimmed at each leg's start and end
    after = np.concatenate([cut, [0.0]])
    if np.any(before + after > lengths * (1 + 1e-12)):
        i = int(np.argmax(before + after - lengths))
        raise InvalidInput(
            f"{{turn_radius}} {R:g} m is too large for the leg from waypoint {i} to {i + 1} "
            f"({lengths[i]:.4g} m): its turns need {before[i] + after[i]:.4g} m of it",
            "turn_radius",
        )
    segs = []
    for i in range(len(d)):
        c, s = math.cos(heads[i]), math.sin(heads[i])
        start = P[i] + before[i] * np.array([c, s])
        segs.append([start[0], start[1], heads[i], 0.0, lengths[i] - before[i] - after[i]])
        if i < len(turns) and cut[i] > 0:
            corner = P[i + 1] - cut[i] * np.array([c, s])
            kappa = math.copysign(1.0 / R, turns[i])
            segs.append([corner[0], corner[1], heads[i], kappa, R * abs(turns[i])])
    return np.array([seg for seg in segs if seg[4] > 0 or len(segs) == 1])


def cross_track(path, x, y):
    """Signed distance [m] from ``(x, y)`` to the nearest point of ``path`` (positive to port of
    the path's direction), the arc length there and the index of its segment: the nearest point
    over every segment (a line's projection clipped to it, an arc's angular projection clipped to
    it), the smallest.

    Args:
        path: ``(..., n, 5)``; leading axes broadcast with ``x``'s and ``y``'s.
    Returns:
        ``(e, s, i)`` of the broadcast shape.
    """
    path = jnp.asarray(path)
    x, y = jnp.asarray(x, path.dtype)[..., None], jnp.asarray(y, path.dtype)[..., None]
    edge = starts(path)[..., :-1]
    x0, y0, psi0, kappa, length = (path[..., i] for i in range(5))
    c, s = jnp.cos(psi0), jnp.sin(psi0)
    dx, dy = x - x0, y - y0
    straight = jnp.abs(kappa) < 1e-12
    t_line = dx * c + dy * s  # a line: the projection on it
    # an arc: its centre is 1/kappa to port of the start; the point's angle around it
    k_safe = jnp.where(straight, 1.0, kappa)
    cx, cy = x0 - s / k_safe, y0 + c / k_safe
    ang = jnp.arctan2(y - cy, x - cx) - jnp.arctan2(y0 - cy, x0 - cx)
    sweep = jnp.abs(kappa) * length
    rel = jnp.mod(jnp.sign(k_safe) * ang + jnp.pi, 2 * jnp.pi) - jnp.pi  # in the arc's direction
    rel = jnp.where(rel < -0.5 * (2 * jnp.pi - sweep), rel + 2 * jnp.pi, rel)  # the gap split midway
    t = jnp.clip(jnp.where(straight, t_line, rel / jnp.abs(k_safe)), 0.0, length)
    px, py, ppsi = along(jnp.stack(jnp.broadcast_arrays(x0, y0, psi0, kappa, length), axis=-1), t)
    ex, ey = x - px, y - py
    dist = jnp.hypot(ex, ey)
    signed = jnp.where(-jnp.sin(ppsi) * ex + jnp.cos(ppsi) * ey >= 0, dist, -dist)
    best = jnp.argmin(dist, axis=-1)
    take = lambda a: jnp.take_along_axis(jnp.broadcast_to(a, dist.shape), best[..., None], axis=-1)[..., 0]  # noqa: E731
    return take(signed), take(edge + t), best
