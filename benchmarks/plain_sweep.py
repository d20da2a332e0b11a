"""The peer of benchmarks/fixed_costs.sh: the same 262,144 cases x 600 steps as
sweeps/fixed_costs.toml, written as a plain script would be: the 12-state closed loop under
jit(vmap(scan)) in float32 on one device, the final and the tail's largest position error of each
case, and a parquet table. Only the cases and the closed-loop functions come from auvjax."""

import sys
import time

t0 = time.perf_counter()
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)  # the cases are built in float64, then cast
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from auvjax import errors  # noqa: E402
from auvjax.sim import rk4_step  # noqa: E402
from auvjax.studies import spec as spec_mod  # noqa: E402
from auvjax.systems import registry  # noqa: E402
from auvjax.systems.yang_li import closed_loop  # noqa: E402

spec = spec_mod.load(sys.argv[1] if len(sys.argv) > 1 else "sweeps/fixed_costs.toml")
cases = spec_mod.cases(spec)
y0, params = registry.paper().params({c: cases[c].to_numpy() for c in cases})
n = len(cases)
y0, params = jax.tree.map(lambda a: jnp.asarray(np.broadcast_to(a, (n,)), jnp.float32), (y0, params))
n_steps, dt, n_tail = spec.sim.steps


@jax.jit
def run(y0, params):
    def one(y, p):
        def step(carry, i):
            y_, tail = carry
            y_ = rk4_step(closed_loop, y_, jnp.float32(dt), p)
            e = errors(y_)
            pos = jnp.hypot(e.x_e, e.y_e)
            return (y_, jnp.where(i >= n_steps - n_tail, jnp.maximum(tail, pos), tail)), None

        (y_end, tail), _ = jax.lax.scan(step, (y, jnp.float32(0)), jnp.arange(n_steps))
        e = errors(y_end)
        return jnp.hypot(e.x_e, e.y_e), tail

    return jax.vmap(one)(y0, params)


final, tail = jax.device_get(run(y0, params))
table = cases.assign(final_pos_err=final, tail_pos_err=tail)
table.to_parquet("/tmp/plain_sweep.parquet", index=False)
print(
    f"plain script: {n:,} cases x {n_steps} steps, {time.perf_counter() - t0:.1f} s after interpreter start"
)
