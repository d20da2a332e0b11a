"""Values computed once: a fusion boundary for XLA's CPU backend, the identity elsewhere.

XLA's CPU fusion has no multi-output loop fusion, so every output of a right-hand side (the 15
rates of a 6-DOF plant, the RK4 stage's updated states) becomes a fusion of its own, and a value
two of them share is computed in each: its instruction fusion lets an elementwise producer be
duplicated into every consumer whenever that does not add memory traffic, whatever it costs to
compute. A sine, an exponential, or REMUS's six generalised forces (each row of ``M^-1 f`` reads
all six) were computed up to ten times per stage. :func:`once` makes its value a reduction's
result, which the CPU backend does not fuse into its consumers: computed once, read from memory.
(``lax.optimization_barrier`` does not do this: the CPU pipeline removes it before fusion.)

The reduction is ``max(a, -inf)`` over a length-2 axis: the same bits for every value (NaN,
``+-inf`` and ``-0.0`` included; tested). Under differentiation it is the identity (a custom JVP);
on other platforms (a GPU recomputes for less than it costs to store) it is not there at all
(``lax.platform_dependent``). Measured in docs/remus_speed.md.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp


def _stored(a):
    return jnp.max(jnp.stack([a, jnp.full_like(a, -jnp.inf)]), axis=0)


@jax.custom_jvp
def _once(a):
    if not jnp.issubdtype(a.dtype, jnp.floating):
        return a
    return jax.lax.platform_dependent(a, cpu=_stored, default=lambda x: x)


@_once.defjvp
def _once_jvp(primals, tangents):
    return _once(primals[0]), tangents[0]


def once(tree: Any) -> Any:
    """``tree`` unchanged in value, each floating leaf computed once on a CPU (module docstring).
    Python numbers (constants known at trace time) and other leaves pass through. One reduction
    per leaf: stacking the leaves into one (one fusion) ran 1.8x slower through the engine, its
    fused concatenation a branch per element."""
    return jax.tree.map(lambda a: a if isinstance(a, int | float) else _once(jnp.asarray(a)), tree)
