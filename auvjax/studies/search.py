"""One search for the studies that optimise through the simulation (``falsify``, ``tune``,
``certify``): a box of inputs mapped to free parameters, Adam (optax) from a batch of restarts
moved together, and a baseline that spends the same budget of simulations on forward passes.

A :class:`Box` maps each searched input to a free parameter ``u`` in one of two ways: ``"unit"``
(``u`` in ``[margin, 1 - margin]``, projected back after each step; a ``"log"`` axis is
``lo (hi/lo)^u``, a ``"periodic"`` one wraps modulo 1) or ``"logit"`` (``u`` unconstrained, the
value ``lo + (hi - lo) sigmoid(u)``; a ``"periodic"`` input is ``u`` itself, in radians). An axis
whose box is one point stays there. :func:`adam` is the gradient search, :func:`sweep_points`
the baseline's forward passes (random points or grid cells of the same box).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from ..sim.cases import pad_rows

SCALES = ("linear", "log", "periodic")
FREE = ("unit", "logit")


@dataclass(frozen=True)
class Box:
    """The searched inputs ``names`` with their ranges ``[lo, hi]`` and each axis's ``scale``;
    ``free`` and ``margin`` say how the free parameters map into it (module docstring)."""

    names: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    scale: tuple[str, ...] = ()
    free: str = "unit"
    margin: float = 0.0

    def __post_init__(self):
        if not self.scale:
            object.__setattr__(self, "scale", ("linear",) * len(self.names))
        if len({len(self.names), len(self.lo), len(self.hi), len(self.scale)}) != 1:
            raise ValueError("names, lo, hi and scale must have one entry per searched input")
        if self.free not in FREE or any(s not in SCALES for s in self.scale):
            raise ValueError(f"free must be one of {FREE} and each scale one of {SCALES}")

    @property
    def dims(self) -> int:
        return len(self.names)

    def decode(self, u) -> dict:
        """Free parameters (last axis) -> the inputs."""
        out = {}
        for j, (name, lo, hi, scale) in enumerate(zip(self.names, self.lo, self.hi, self.scale, strict=True)):
            s = u[..., j]
            if self.free == "logit":
                out[name] = s if scale == "periodic" else lo + (hi - lo) * jax.nn.sigmoid(s)
            elif scale == "log":
                out[name] = lo * (hi / lo) ** s
            else:
                out[name] = lo + (hi - lo) * s
        return out

    def encode(self, values: dict):
        """The free parameters of inputs inside the box (the inverse of :meth:`decode`), on the
        last axis; for ``"unit"``, projected into ``[margin, 1 - margin]``."""
        if self.free == "logit":
            cols = []
            for name, lo, hi, scale in zip(self.names, self.lo, self.hi, self.scale, strict=True):
                v = jnp.asarray(values[name], jnp.float64)
                if scale == "periodic":
                    cols.append(v)
                    continue
                p = jnp.clip((v - lo) / (hi - lo), 1e-9, 1 - 1e-9)
                cols.append(jnp.log(p) - jnp.log1p(-p))
            return jnp.stack(cols, axis=-1)
        cols = []
        for name, lo, hi, scale in zip(self.names, self.lo, self.hi, self.scale, strict=True):
            v = np.asarray(values[name], float)
            with np.errstate(divide="ignore", invalid="ignore"):
                if scale == "log" and np.all(v > 0):
                    s = _log(v / lo) / math.log(hi / lo)
                else:
                    s = (v - lo) / (hi - lo) if hi > lo else np.zeros_like(v)
            cols.append(np.clip(s, self.margin, 1 - self.margin))
        return np.stack(cols, axis=-1)

    def project(self, u):
        """``u`` back into the box after a step: clipped to ``[margin, 1 - margin]``, a periodic
        axis wrapped modulo 1 (``"logit"``: unchanged)."""
        if self.free == "logit":
            return u
        periodic = np.array([s == "periodic" for s in self.scale])
        clipped = jnp.clip(u, self.margin, 1 - self.margin)
        return jnp.where(periodic, u % 1, clipped) if periodic.any() else clipped

    def sample(self, rng: np.random.Generator, n: int, inset: float = 1e-6) -> np.ndarray:
        """``n`` points drawn uniformly in the box, ``inset`` of each range away from its ends,
        as inputs ``(n, dims)`` (a periodic axis of ``"logit"`` over ``[0, 2 pi)``)."""
        lo = np.array([0.0 if self._angle(j) else a for j, a in enumerate(self.lo)])
        hi = np.array([2 * np.pi if self._angle(j) else b for j, b in enumerate(self.hi)])
        return rng.uniform(lo + inset * (hi - lo), hi - inset * (hi - lo), (n, self.dims))

    def _angle(self, j: int) -> bool:
        return self.free == "logit" and self.scale[j] == "periodic"

    def as_values(self, points: np.ndarray) -> dict:
        """Points ``(n, dims)`` as a dict of inputs."""
        return {name: points[:, j] for j, name in enumerate(self.names)}

    def cell_centres(self, per_axis: int) -> np.ndarray:
        """Free parameters ``(per_axis^dims, dims)`` of the centres of ``per_axis`` equal (log-)cells
        per axis, every combination: strictly inside the box."""
        axis = (np.arange(per_axis) + 0.5) / per_axis
        mesh = np.meshgrid(*([axis] * self.dims), indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=-1)


def _log(x):
    """``log`` of a scalar as Python's :mod:`math` takes it, of an array as NumPy's."""
    return math.log(float(x)) if np.ndim(x) == 0 else np.log(x)


@dataclass
class Ascent:
    """What :func:`adam` found: per restart the best value reached and where (``best``,
    ``best_u``), the final iterates ``u``, and per evaluation every restart's value (``values``)
    and the best over all restarts so far (``trace``)."""

    best: np.ndarray
    best_u: np.ndarray
    u: np.ndarray
    values: list[np.ndarray] = field(default_factory=list)
    trace: list[float] = field(default_factory=list)

    @property
    def winner(self) -> int:
        """The restart that found the overall best."""
        return int(np.argmax(self.best) if self.maximize else np.argmin(self.best))

    maximize: bool = False


def adam(
    value_and_grad: Callable,
    u0,
    *,
    steps: int,
    lr: float,
    maximize: bool = False,
    project: Callable | None = None,
    rank: Callable | None = None,
    on_step: Callable | None = None,
    restart_failed: bool = False,
    final: bool = False,
) -> Ascent:
    """Adam (optax) from the restarts ``u0`` (rows) for ``steps`` steps on
    ``value_and_grad(u) -> (values (R,), gradients (R, d))``.

    Args:
        maximize: ascend instead of descend.
        project: applied to the iterates after each step (a :class:`Box`'s projection).
        rank: ``rank(u, values) -> values`` that decide the best (default: the values; the
            worst-case search ranks by a metric whose gradient it follows another's of).
        on_step: ``on_step(i, u, values)`` after each evaluation, before the step.
        restart_failed: a restart whose value or gradient is not finite takes no step (its
            gradient zeroed) and starts again from its best.
        final: evaluate the last iterates too (``steps + 1`` evaluations).

    Returns:
        :class:`Ascent`; non-finite values never count as the best.
    """
    import optax

    sign = -1.0 if maximize else 1.0
    worse = -np.inf if maximize else np.inf
    u = jnp.asarray(u0)
    opt = optax.adam(lr)
    state = opt.init(u)
    found = Ascent(np.full(u.shape[0], worse), np.asarray(u).copy(), np.asarray(u), maximize=maximize)
    for i in range(steps + final):
        values, grads = value_and_grad(u)
        if on_step is not None:
            on_step(i, u, values)
        ranked = np.asarray(values if rank is None else rank(u, values))
        ranked = np.where(np.isfinite(ranked), ranked, worse)
        ok = np.isfinite(ranked)
        if restart_failed:
            ok &= np.all(np.isfinite(np.asarray(grads)), axis=-1)
        better = ok & (ranked > found.best if maximize else ranked < found.best)
        found.best = np.where(better, ranked, found.best)
        found.best_u[better] = np.asarray(u)[better]
        found.values.append(ranked)
        found.trace.append(float(found.best.max() if maximize else found.best.min()))
        if i == steps:
            break
        if restart_failed:
            grads = jnp.where(jnp.asarray(ok)[:, None], grads, 0.0)
        updates, state = opt.update(sign * grads, state, u)
        u = optax.apply_updates(u, updates)
        if project is not None:
            u = project(u)
        if restart_failed:
            u = jnp.where(jnp.asarray(ok)[:, None], u, jnp.asarray(found.best_u))
    found.u = np.asarray(u)
    return found


def sweep_points(evaluate: Callable, points, batch: int, *, worse: float = np.inf) -> np.ndarray:
    """``evaluate`` (a jitted function of a batch of free parameters) on every point, ``batch``
    at a time, each batch padded to one shape (one compilation); non-finite values are ``worse``."""
    points = np.asarray(points)
    batch = min(len(points), batch)
    out = []
    for s in range(0, len(points), batch):
        part = points[s : s + batch]
        values = np.asarray(evaluate(jnp.asarray(pad_rows(part, batch))))[: len(part)]
        out.append(np.where(np.isfinite(values), values, worse))
    return np.concatenate(out)
