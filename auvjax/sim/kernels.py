"""The compiled kernels: a chunk of cases through RK4 with metrics reduced on the fly (the
:class:`Runner`, one compilation per System, chunk size and horizon), and saved trajectories of a
few cases (:func:`simulate`).

Every kernel takes a :class:`~auvjax.systems.base.System` as a static argument and calls only its
``prepare``, ``rhs``, ``observe``, ``drive`` and ``joint`` (and, for the optional metrics,
``rhs_gauges`` and ``course``): it knows no controller. A chunk's arrays are sharded by case over
a one-axis mesh of the devices given; inputs that are the same for every case stay scalars
(replicated), so they cost no memory traffic in the time loop.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ..systems.base import System
from ..systems.disturbance import case_keys
from ..systems.schema import InvalidInput
from . import xla
from .config import DTYPES, SimConfig, precision
from .integrate import Metrics, Trajectory, metrics_run, smooth_metrics_run, trajectory_scan

TRACE_COUNT = 0


def _metrics_kernel(system, x0, k, draw_ids, seed, dt, settle_tol, diverge, *, n_steps, n_tail):
    global TRACE_COUNT
    TRACE_COUNT += 1
    m = metrics_run(
        system.rhs,
        x0,
        k,
        system.observe,
        dt=dt,
        n_steps=n_steps,
        n_tail=n_tail,
        settle_tol=settle_tol,
        diverge=diverge,
        drive=system.drive(k, case_keys(draw_ids, seed)),
        gauged=system.rhs_gauges,
        course=system.course,
    )
    return jax.tree.map(lambda a: jnp.broadcast_to(a, draw_ids.shape), m)


_KERNEL_STATIC = ("system", "n_steps", "n_tail")
_kernel = jax.jit(_metrics_kernel, static_argnames=_KERNEL_STATIC, compiler_options=xla.KERNEL_COMPILE)
_kernel_light = jax.jit(_metrics_kernel, static_argnames=_KERNEL_STATIC, compiler_options=xla.GUARD_COMPILE)


def metrics_of(system: System, columns: Mapping[str, Any], sim: SimConfig, *, draw_ids=None, smooth=False):
    """The metrics of a batch of cases as a traceable function of their inputs (for gradients:
    ``jax.grad`` through it, in float64 under :func:`~auvjax.sim.config.precision`), with the
    System's stressors and their draws (keyed by ``draw_ids``, default 0 .. N-1).

    Args:
        system: specialised already (:meth:`~auvjax.systems.base.System.specialise`: its features
            are static).
        columns: inputs, scalars or arrays (traced) of one batch shape.
        smooth: :func:`~auvjax.sim.integrate.smooth_metrics_run`'s smooth metrics (a dict), not the
            engine's :class:`~auvjax.sim.integrate.Metrics`.
    """
    n, dt, n_tail = sim.steps
    x0, k = system.prepare(columns, dt, jnp)
    shape = jnp.broadcast_shapes(*(jnp.shape(a) for a in jax.tree.leaves((x0, k))))
    x0 = jax.tree.map(lambda a: jnp.broadcast_to(a, shape), x0)
    ids = jnp.arange(shape[0] if shape else 1) if draw_ids is None else draw_ids
    drive = system.drive(k, case_keys(jnp.asarray(ids, jnp.uint32), sim.seed))
    if smooth:
        return smooth_metrics_run(
            system.rhs,
            x0,
            k,
            system.observe,
            dt=dt,
            n_steps=n,
            n_tail=n_tail,
            settle_tol=sim.settle_tol,
            drive=drive,
        )
    f64 = jnp.float64
    return metrics_run(
        system.rhs,
        x0,
        k,
        system.observe,
        dt=f64(dt),
        n_steps=n,
        n_tail=n_tail,
        settle_tol=f64(sim.settle_tol),
        diverge=f64(sim.diverge),
        drive=drive,
        gauged=system.rhs_gauges,
        course=system.course,
    )


def _backend_started() -> bool:
    try:
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:  # (a private function; without it, assume started: nothing is changed)
        return True
    return backends_are_initialized()


def use_host_devices(n: int | None = None) -> list:
    """Run ``n`` host devices on a CPU (default: one per core), so that a run shards over every
    core as the command line's does; JAX otherwise has one CPU device. It takes effect only
    before JAX's first computation in the process: later it warns and changes nothing. Returns
    the local devices."""
    import os
    import warnings

    cores = os.cpu_count() or 1
    n = cores if n is None else n
    if not _backend_started():
        jax.config.update("jax_num_cpu_devices", n)
    elif jax.default_backend() == "cpu" and len(jax.local_devices()) < n:
        warnings.warn(
            f"JAX started with {len(jax.local_devices())} CPU device(s) before auvjax could ask for {n}: "
            "runs use that many cores; call auvjax.use_host_devices() before any JAX work for all of them",
            RuntimeWarning,
            stacklevel=2,
        )
    return jax.local_devices()


def local_devices(n: int | None = None) -> list:
    """The first ``n`` local JAX devices (all when None)."""
    devices = jax.local_devices()
    if n is None:
        return devices
    if not 1 <= n <= len(devices):
        raise InvalidInput(f"{{devices}} must be between 1 and {len(devices)} here, got {n}", "devices")
    return devices[:n]


def round_chunk(chunk: int, n_devices: int) -> int:
    """Chunk size rounded up to a multiple of the device count (at least one case per device)."""
    if chunk < 1:
        raise InvalidInput(f"{{chunk}} must be >= 1, got {chunk}", "chunk")
    return max(n_devices, math.ceil(chunk / n_devices) * n_devices)


class Runner:
    """Runs padded chunks of one System on a set of devices with one compiled kernel."""

    def __init__(
        self,
        system: System,
        sim: SimConfig,
        chunk: int,
        devices: list | None = None,
        *,
        light: bool = False,
    ):
        """``light``: the kernel runs a few cases once (the accuracy guard's sample): compile it
        light where that pays (:func:`auvjax.sim.xla.light`)."""
        self.system = system
        self.sim = sim
        self.devices = devices or local_devices()
        self.chunk = round_chunk(chunk, len(self.devices))
        self.mesh = Mesh(np.array(self.devices), ("case",))
        self.dtype = DTYPES[sim.dtype]
        self.n_steps, self.dt, self.n_tail = sim.steps
        light = light and xla.light(self.devices, self.chunk * self.n_steps)
        self.kernel = _kernel_light if light else _kernel

    def _sharding(self, a: np.ndarray) -> NamedSharding:
        return NamedSharding(self.mesh, PartitionSpec("case") if a.ndim else PartitionSpec())

    def submit(self, columns: Mapping[str, Any], draw_ids: np.ndarray) -> Metrics:
        """Start one chunk (``columns`` padded to ``self.chunk`` rows, ``draw_ids`` the index that
        keys each row's random draws, by default its case index); returns device futures."""
        with precision(self.sim.dtype):  # JAX's 64-bit mode is per thread: a worker sets its own
            args, static = self._arguments(columns, draw_ids)
            return self.kernel(*args, **static)

    def lower(self, columns: Mapping[str, Any], draw_ids: np.ndarray) -> None:
        """Trace and lower the kernel for such a chunk now: the first :meth:`submit` reuses both
        and only compiles (or loads the compiled kernel)."""
        with precision(self.sim.dtype):
            args, static = self._arguments(columns, draw_ids)
            self.kernel.lower(*args, **static)

    def _arguments(self, columns: Mapping[str, Any], draw_ids: np.ndarray) -> tuple[tuple, dict]:
        """The kernel's arguments for a chunk, on the devices, and its static ones."""
        x0, k = self.system.prepare(columns, self.dt, np)
        # scalars stay scalars (replicated), the rest is sharded by case; one transfer call
        leaves, tree = jax.tree.flatten((x0, k))
        leaves = [np.asarray(a, self.dtype) for a in leaves] + [np.asarray(draw_ids, np.uint32)]
        *leaves, ids = jax.device_put(leaves, [self._sharding(a) for a in leaves])
        x0, k = jax.tree.unflatten(tree, leaves)

        def cast(v):  # a NumPy scalar: jnp.asarray would compile a conversion first
            return np.asarray(v, self.dtype)

        sim = self.sim
        settings = (np.uint32(sim.seed), cast(self.dt), cast(sim.settle_tol), cast(sim.diverge))
        return (self.system, x0, k, ids, *settings), {"n_steps": self.n_steps, "n_tail": self.n_tail}


def _trajectory_kernel(system, x0, k, draw_ids, seed, dt, *, n_steps, save_every):
    drive = system.drive(k, case_keys(draw_ids, seed))
    states, inputs = trajectory_scan(system.rhs, x0, k, dt, n_steps, save_every, drive)
    shape = (n_steps // save_every + 1, *draw_ids.shape)

    def per_case(a):  # a state that stayed a scalar has shape (n_saved,)
        return jnp.broadcast_to(jnp.reshape(a, a.shape + (1,) * (len(shape) - a.ndim)), shape)

    states, inputs = jax.tree.map(per_case, (states, inputs))
    extras = jax.tree.map(per_case, system.extras(states, k))
    return jax.tree.map(per_case, system.joint(states, k)), inputs, extras


_TRAJECTORY_STATIC = ("system", "n_steps", "save_every")
_trajectory = jax.jit(
    _trajectory_kernel, static_argnames=_TRAJECTORY_STATIC, compiler_options=xla.KERNEL_COMPILE
)
_trajectory_light = jax.jit(
    _trajectory_kernel, static_argnames=_TRAJECTORY_STATIC, compiler_options=xla.LIGHT_COMPILE
)


def _trajectory_for(n_cases: int, n_steps: int):
    """Saved trajectories are a few cases: light (:func:`auvjax.sim.xla.light`) up to its case-steps."""
    return _trajectory_light if xla.light([jax.devices()[0]], n_cases * n_steps) else _trajectory


def simulate(
    system: System,
    columns: Mapping[str, Any],
    sim: SimConfig | None = None,
    *,
    save_every: int = 1,
    draw_ids: Any = None,
) -> Trajectory:
    """Saved trajectories of a batch of cases of a System, stressors included.

    The states are the System's own (for the fast kernel, with the reference's pose carried
    beside them and the 12 absolute states rebuilt exactly), so the trajectory is the one the
    sweep's metrics come from; ``controls`` are the inputs its right-hand side applied.

    Args:
        system: what to simulate.
        columns: inputs (scalars or arrays of shape ``(N,)``); validated against its schema.
        sim: horizon, step and dtype (default :class:`~auvjax.sim.config.SimConfig`'s, a sweep
            spec's: 36 s at 0.01 s, float32).
        save_every: keep every this many steps (must divide the number of steps).
        draw_ids: the keys of the cases' random draws in their sweep (default 0 .. N-1).

    Returns:
        :class:`~auvjax.sim.integrate.Trajectory` of NumPy arrays: ``t`` ``(n_saved,)``, ``y`` a
        :class:`~auvjax.systems.params.Joint` and ``controls`` an
        :class:`~auvjax.systems.params.Inputs`, their leaves ``(n_saved,)`` when every input is a
        scalar (one case), else ``(n_saved, N)``, ``n_saved = n_steps // save_every + 1``.
    """
    sim = SimConfig() if sim is None else sim
    with precision(sim.dtype):
        system, args, static = _trajectory_args(system, columns, sim, save_every, draw_ids)
        kernel = _trajectory_for(args[2].shape[0], static["n_steps"])
        y, F, ex = jax.device_get(kernel(system, *args, **static))
    n_steps, dt, _ = sim.steps
    t = np.arange(0, n_steps + 1, save_every, dtype=np.float64) * dt
    if draw_ids is None and all(np.ndim(v) == 0 for v in columns.values()):  # one case
        y, F, ex = jax.tree.map(lambda a: np.asarray(a)[:, 0], (y, F, ex))
    return Trajectory(t=t.astype(DTYPES[sim.dtype]), y=y, controls=F, extras=ex or None)


def compile_simulate(
    system: System,
    columns: Mapping[str, Any],
    sim: SimConfig | None = None,
    *,
    save_every: int = 1,
    draw_ids: Any = None,
) -> None:
    """Compile :func:`simulate` for such a batch without running it: a later call with inputs of
    the same names and sizes (and so the same specialised System) starts at once. A sweep compiles
    its worst cases' trajectories this way while its cases run."""
    sim = SimConfig() if sim is None else sim
    with precision(sim.dtype):
        system, args, static = _trajectory_args(system, columns, sim, save_every, draw_ids)
        _trajectory_for(args[2].shape[0], static["n_steps"]).lower(system, *args, **static).compile()


def _trajectory_args(system: System, columns, sim: SimConfig, save_every: int, draw_ids):
    """``(System, arguments, static arguments)`` of the trajectory kernel for a batch (validated)."""
    sim.validate()
    system.schema.validate(columns)
    n = max((np.size(v) for v in columns.values()), default=1)
    n_steps, dt, _ = sim.steps
    if n_steps % save_every:
        raise ValueError(f"save_every ({save_every}) must divide the number of steps ({n_steps})")
    ids = np.arange(n) if draw_ids is None else np.broadcast_to(np.asarray(draw_ids), (n,))
    system = system.specialise(columns).tracking()
    dtype = DTYPES[sim.dtype]
    x0, k = system.prepare(columns, dt, np)
    # NumPy arrays, transferred by the call: jnp.asarray compiles a small conversion for each
    x0, k = jax.tree.map(lambda a: np.asarray(a, dtype), (x0, k))
    args = (x0, k, np.asarray(ids, np.uint32), np.uint32(sim.seed), np.asarray(dt, dtype))
    return system, args, {"n_steps": n_steps, "save_every": save_every}
