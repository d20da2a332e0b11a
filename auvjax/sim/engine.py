"""The batch engine: cases -> padded chunks -> sharded, compiled RK4 with on-the-fly metrics -> rows.

A *case* is one closed-loop run of a :class:`~auvjax.systems.base.System`, given by named inputs
(the System's schema; anything not given takes its default). An input that is the same for every
case is passed to the kernel as a scalar, so it costs no memory traffic in the time loop. Every
chunk is padded to one shape, so one compilation per System serves a sweep. Several Systems (e.g.
controllers compared on identical cases) run in one sweep: ``system`` is then a mapping from the
``controller`` column's values to Systems, and each chunk holds the cases of one of them.

The engine knows no controller: it calls the System's ``prepare``, ``rhs``, ``observe`` and
``drive``. Chunks run on an executor (:mod:`auvjax.sim.executors`): the local devices, or a Dask
cluster; the run loop, the chunk store and the progress are the same for both.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ..systems.base import System
from ..systems.schema import InvalidInput
from .integrate import STATUS, Metrics, Trajectory, metrics_run, n_steps_for, trajectory_scan
from .store import ChunkStore

#: Columns of the results table besides the inputs: the metrics, ``status`` and ``success``.
METRIC_NAMES = tuple(f for f in Metrics._fields if f != "status")
DTYPES = {"float32": jnp.float32, "float64": jnp.float64}
#: The column that names a case's controller when a run compares several Systems.
CONTROLLER = "controller"
#: Steps per case beyond which a person's run is refused (hours for one trajectory; checked where
#: a spec or a command's settings are read, :func:`auvjax.studies.budget.check_steps`).
MAX_STEPS_PER_CASE = 100_000_000
#: Steps per case beyond which every run is refused (:meth:`SimConfig.validate`): the accuracy
#: guard re-runs its sample of a run that passed :data:`MAX_STEPS_PER_CASE` at a half and a
#: quarter of its step, which must not be refused after the run's cases are computed.
HARD_MAX_STEPS = 4 * MAX_STEPS_PER_CASE


@dataclass(frozen=True)
class SimConfig:
    """Per-sweep settings: horizon and step [s], dtype, tail window [s], settling tolerance [m],
    divergence bound on the error norm."""

    t_final: float = 30.0
    dt: float = 0.01
    dtype: str = "float32"
    tail: float = 10.0
    settle_tol: float = 0.1
    diverge: float = 1e3
    seed: int = 0  # of the stochastic stressors (Gauss-Markov current, sensor noise)

    def validate(self) -> None:
        """Raises :class:`InvalidInput` naming the first setting out of range."""
        for name in ("t_final", "dt", "settle_tol", "diverge"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (
                isinstance(value, int | float) and math.isfinite(value) and value > 0
            ):
                raise InvalidInput(f"[sim].{name} must be a positive finite number, got {value!r}")
        if self.dt > self.t_final:
            raise InvalidInput(f"[sim].dt ({self.dt}) must not exceed [sim].t_final ({self.t_final})")
        if not isinstance(self.dtype, str) or self.dtype not in DTYPES:
            raise InvalidInput(f"[sim].dtype must be one of {', '.join(DTYPES)}, got {self.dtype!r}")
        if self.dt < np.finfo(DTYPES[self.dtype]).tiny:
            tiny = np.finfo(DTYPES[self.dtype]).tiny
            raise InvalidInput(
                f"[sim].dt must be at least {tiny:.3g} s, the smallest {self.dtype} step, got {self.dt!r}"
            )
        if not self.t_final / self.dt <= HARD_MAX_STEPS:
            raise InvalidInput(
                f"t_final / dt = {self.t_final:g} s / {self.dt:g} s is {self.t_final / self.dt:.3g} steps "
                f"per case, more than {HARD_MAX_STEPS:,} (hours for one trajectory); raise dt or "
                "shorten t_final"
            )
        if isinstance(self.tail, bool) or not (
            isinstance(self.tail, int | float) and 0 <= self.tail <= self.t_final
        ):
            raise InvalidInput(f"[sim].tail must be in [0, t_final = {self.t_final}], got {self.tail!r}")

    @property
    def steps(self) -> tuple[int, float, int]:
        """``(n_steps, dt_used, n_tail)``: the step lands on ``t_final``; tail in whole steps."""
        n, dt = n_steps_for(self.t_final, self.dt)
        return n, dt, min(n, round(self.tail / dt))


def precision(dtype: str):
    """A context in which ``dtype`` computes: float64 turns on JAX's 64-bit mode for its duration
    only (importing auvjax changes no global setting)."""
    if dtype == "float64" and not jax.config.jax_enable_x64:
        return jax.enable_x64(True)
    return contextlib.nullcontext()


#: Number of times the kernel has been traced (compiled) in this process; tests read it.
TRACE_COUNT = 0


def _keys(draw_ids, seed):
    base = jax.random.PRNGKey(seed)
    return jax.vmap(lambda c: jax.random.fold_in(base, c))(draw_ids)


#: XLA options for every kernel here: copy insertion with region analysis, off by default on a
#: CPU. Without it a sweep's time loop copied 73 per-case buffers each RK4 step (17 on each trip
#: of the three-stage loop, 22 around it): perf found a fifth of the compute threads' time in
#: memmove. With it 30, and a 16,384-case chunk of the fixed-costs sweep runs in 119-124 ms
#: instead of 142-147 (AMD EPYC, 2 devices), to the same bits: it only changes which buffers
#: alias.
KERNEL_COMPILE = {"xla_cpu_copy_insertion_use_region_analysis": True}
#: XLA options for a kernel that runs few case-steps (the accuracy guard's reruns of its sample,
#: saved trajectories) on a CPU, where compiling costs more than running. Such a kernel compiles
#: beside a sweep's chunks, so the CPU it takes is what counts. Measured on the fixed-costs sweep
#: (AMD EPYC, 2 cores; CPU-seconds of the guard's float64 kernel, a trajectory's float32 kernel):
#: XLA's defaults 1.04 and 0.75; the older loop emitters instead of the fusion emitters, in one
#: LLVM module instead of XLA's parallel split, 0.67-0.80 and 0.48-0.72, to the same bits. A
#: sweep's own rows never use it, so that they do not depend on the chunk size.
LIGHT_COMPILE = {
    **KERNEL_COMPILE,
    "xla_cpu_use_fusion_emitters": False,
    "xla_cpu_parallel_codegen_split_count": 1,
}
#: The guard's kernel also skips LLVM's optimisation: 0.32-0.39 CPU-seconds instead of 0.67-0.80.
#: It runs the 64 cases in 0.035 s instead of 0.02 s, and about three times slower at
#: :data:`LIGHT_MAX_CASE_STEPS`, where the two costs meet. Its rows are not the same bits: other
#: multiply-add contractions move them by at most 1.5e-13 relative (the position errors of the
#: fixed-costs sweep's sample), and with per-step noise a float32 draw can differ in its last bit,
#: which moves a float64 run's metrics by up to 6e-8 relative (2e-8 m). No judgement of the guard
#: can turn on it: without noise it is far below any tolerance; with noise the step's effect is
#: not judged, and the precision's compares a float32 run, whose own rounding is larger. Saved
#: trajectories, compared state by state with the NumPy loop to 1e-10, keep
#: :data:`LIGHT_COMPILE` (-O1 saves nothing on either kernel).
GUARD_COMPILE = {**LIGHT_COMPILE, "xla_backend_optimization_level": 0}
#: Cases times steps up to which :data:`LIGHT_COMPILE` is used where it is asked for.
LIGHT_MAX_CASE_STEPS = 1 << 21


def light(devices: list, case_steps: int) -> bool:
    """Whether a kernel of ``case_steps`` cases times steps on ``devices`` compiles light."""
    return case_steps <= LIGHT_MAX_CASE_STEPS and all(d.platform == "cpu" for d in devices)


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
        drive=system.drive(k, _keys(draw_ids, seed)),
    )
    return jax.tree.map(lambda a: jnp.broadcast_to(a, draw_ids.shape), m)


_KERNEL_STATIC = ("system", "n_steps", "n_tail")
_kernel = jax.jit(_metrics_kernel, static_argnames=_KERNEL_STATIC, compiler_options=KERNEL_COMPILE)
_kernel_light = jax.jit(_metrics_kernel, static_argnames=_KERNEL_STATIC, compiler_options=GUARD_COMPILE)


def local_devices(n: int | None = None) -> list:
    """The first ``n`` local JAX devices (all when None)."""
    devices = jax.local_devices()
    if n is None:
        return devices
    if not 1 <= n <= len(devices):
        raise InvalidInput(f"--devices must be between 1 and {len(devices)} here, got {n}")
    return devices[:n]


def round_chunk(chunk: int, n_devices: int) -> int:
    """Chunk size rounded up to a multiple of the device count (at least one case per device)."""
    if chunk < 1:
        raise InvalidInput(f"--chunk must be >= 1, got {chunk}")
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
        few: bool = False,
    ):
        """``few``: the kernel runs a few cases once (a guard's sample): compile it light
        (:func:`light`)."""
        self.system = system
        self.sim = sim
        self.devices = devices or local_devices()
        self.chunk = round_chunk(chunk, len(self.devices))
        self.mesh = Mesh(np.array(self.devices), ("case",))
        self.dtype = DTYPES[sim.dtype]
        self.n_steps, self.dt, self.n_tail = sim.steps
        few = few and light(self.devices, self.chunk * self.n_steps)
        self.kernel = _kernel_light if few else _kernel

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


def metrics_frame(m: Metrics, n: int) -> pd.DataFrame:
    """The first ``n`` rows of a chunk's metrics as a table with ``status`` strings and ``success``.

    ``success``: status ok and the position error below the tolerance over the whole tail window
    (a finite ``settling_time``; equivalently ``tail_pos_err < settle_tol``).
    """
    host = jax.device_get(m)
    out = {name: np.asarray(getattr(host, name))[:n].astype(np.float64) for name in METRIC_NAMES}
    codes = np.asarray(host.status)[:n]
    out["status"] = np.asarray(STATUS, dtype=object)[codes]
    out["success"] = (codes == 0) & np.isfinite(out["settling_time"])
    return pd.DataFrame(out)


@dataclass
class Chunk:
    """One compiled call's worth of cases: padded inputs, the case index of every row."""

    index: int
    system: System
    columns: dict
    case_ids: np.ndarray  # padded to the chunk size with the last case repeated
    n_valid: int
    draw_ids: np.ndarray  # the keys of the rows' random draws (padded alike)

    @property
    def size(self) -> int:
        return len(self.case_ids)

    def rows(self, m: Metrics) -> pd.DataFrame:
        df = metrics_frame(m, self.n_valid)
        df.insert(0, "case", self.case_ids[: self.n_valid].astype(np.int64))
        return df


class Local:
    """Chunks on the local devices, one in flight while the previous one's rows are collected.

    JAX dispatches CPU computations asynchronously only when they run on one device; a call of a
    computation sharded over several blocks for most of its run (measured: 0.2 s of a 0.26 s
    chunk). Chunks are therefore started from a worker thread, and the calling thread collects,
    tabulates and stores the previous chunk's rows meanwhile instead of leaving the devices idle.
    The first call compiles there too.
    """

    def __init__(
        self, devices: list | None = None, *, few: bool = False, lowered: Callable[[], Any] | None = None
    ):
        """``few``: as :class:`Runner`'s (the accuracy guard's reruns). ``lowered``: called once,
        when the first chunk's kernel is traced and lowered, before it compiles: a caller that
        runs other Python work beside the run starts it then, so that the GIL does not make the
        run's tracing, on its critical path, take turns with it."""
        self.devices = devices or local_devices()
        self.few = few
        self.lowered = lowered
        self._runners: dict = {}

    @property
    def n_devices(self) -> int:
        return len(self.devices)

    def describe(self) -> list[str]:
        return [str(d) for d in self.devices]

    def _runner(self, system, sim, size) -> Runner:
        key = (system, sim, size)
        if key not in self._runners:
            self._runners[key] = Runner(system, sim, size, self.devices, few=self.few)
        return self._runners[key]

    def map(self, sim: SimConfig, chunks: Iterable[Chunk]) -> Iterator[tuple[Chunk, pd.DataFrame]]:
        pending: deque = deque()
        pool = ThreadPoolExecutor(1, thread_name_prefix="auvjax-chunks")
        try:
            for c in chunks:
                runner = self._runner(c.system, sim, c.size)
                if self.lowered is not None:
                    runner.lower(c.columns, c.draw_ids)
                    lowered, self.lowered = self.lowered, None
                    lowered()
                pending.append((c, pool.submit(runner.submit, c.columns, c.draw_ids)))
                if len(pending) > 1:  # the next chunk computes while this one's rows are collected
                    done, future = pending.popleft()
                    yield done, done.rows(future.result())
            while pending:
                done, future = pending.popleft()
                yield done, done.rows(future.result())
        finally:  # an interrupted run waits for the chunk computing, never starts another
            pool.shutdown(wait=True, cancel_futures=True)


class FrameCases:
    """Cases held in a table, for :func:`run`: one row per case, one column per input that varies
    (and ``controller`` when several Systems run). Sweeps pass a source that computes the cases of
    any rows on demand instead (:class:`auvjax.studies.spec.SpecCases`), with the same methods."""

    def __init__(self, table: pd.DataFrame, draw_ids: np.ndarray | None = None):
        self._table = table
        self.n = len(table)
        self.names = tuple(c for c in table if c != CONTROLLER)
        self._arrays = {c: table[c].to_numpy() for c in self.names}
        self._labels = table[CONTROLLER].to_numpy() if CONTROLLER in table else None
        self._ids = None if draw_ids is None else np.asarray(draw_ids)
        self._rows: dict = {}

    @property
    def labels(self) -> np.ndarray | None:
        return self._labels

    def group_rows(self, label) -> np.ndarray | slice:
        if self._labels is None:
            return slice(0, self.n)
        if label not in self._rows:
            self._rows[label] = np.flatnonzero(self._labels == label)
        return self._rows[label]

    def count(self, label) -> int:
        rows = self.group_rows(label)
        return self.n if isinstance(rows, slice) else len(rows)

    def rows(self, label, start: int, stop: int) -> np.ndarray:
        """The case indices (ascending) of the ``start``-th to ``stop``-th cases of ``label``."""
        rows = self.group_rows(label)
        return np.arange(start, stop) if isinstance(rows, slice) else rows[start:stop]

    def columns(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        contiguous = len(rows) and rows[-1] - rows[0] == len(rows) - 1
        pick = slice(int(rows[0]), int(rows[-1]) + 1) if contiguous else rows
        return {c: np.asarray(a[pick], np.float64) for c, a in self._arrays.items()}

    def draw_ids(self, rows: np.ndarray) -> np.ndarray:
        return rows if self._ids is None else self._ids[rows]

    def take(self, rows) -> pd.DataFrame:
        return self._table.iloc[np.asarray(rows)].reset_index(drop=True)

    def summary(self, label) -> dict[str, np.ndarray]:
        """Every value a group's inputs take (what validation and ``specialise`` look at)."""
        pick = self.group_rows(label)
        return {c: a[pick] for c, a in self._arrays.items()}


@dataclass(frozen=True)
class Group:
    """The cases of one System in a run."""

    system: System
    label: Any  # its value of the controller column (None when one System runs)
    n: int  # how many cases
    inputs: tuple[str, ...]  # the inputs it takes


def groups(cases, base: Mapping[str, Any], system: System | Mapping[str, System]) -> list[Group]:
    """Split a run by System and validate every input against the schema of each System it goes to.

    An input must be known to at least one System of the run; each System takes the inputs it
    knows (``k1`` goes to the paper's law, ``Delta`` to ILOS). ``cases``: a table or a case source.
    """
    cases = cases if hasattr(cases, "summary") else FrameCases(cases)
    names = [*base, *(n for n in cases.names if n not in base)]
    if isinstance(system, System):
        if cases.labels is not None:
            raise InvalidInput("a 'controller' column needs a mapping of controller names to Systems")
        mapping, labels = {system.name: system}, None
    else:
        if cases.labels is None:
            raise InvalidInput("several Systems need a 'controller' column naming each case's")
        mapping, labels = dict(system), cases.labels
        unknown = sorted(set(labels) - set(mapping))
        if unknown:
            raise InvalidInput(f"controller {unknown[0]!r} has no System; known: {', '.join(mapping)}")
    for name in names:
        if not any(name in s.schema for s in mapping.values()):
            allowed = sorted({n for s in mapping.values() for n in s.schema.names})
            raise InvalidInput(f"unknown input {name!r}; allowed: {', '.join(allowed)}")
    out = []
    for label, s in mapping.items():
        label = None if labels is None else label
        n = cases.count(label)
        if not n and labels is not None:
            continue
        summary = cases.summary(label)
        mine = {n: summary.get(n, base.get(n)) for n in names if n in s.schema}
        s.schema.validate(mine)
        out.append(Group(s.specialise(mine), label, n, tuple(mine)))
    return out


def plan(parts: list[Group], chunk: int, n_devices: int) -> list[tuple[int, Group, int, int, int]]:
    """``(chunk index, group, first, stop, padded size)`` of every chunk of a run, in order: the
    chunk holds the ``first``-th to ``stop``-th cases of its group."""
    out = []
    for g in parts:
        size = round_chunk(min(chunk, g.n), n_devices)
        for start in range(0, g.n, size):
            out.append((len(out), g, start, min(start + size, g.n), size))
    return out


def chunk_of(cases, base: Mapping[str, Any], item) -> Chunk:
    """The padded inputs of one planned chunk (edge values repeat the last case)."""
    i, g, start, stop, size = item
    idx = cases.rows(g.label, start, stop)
    pad = size - len(idx)
    arrays = cases.columns(idx)
    cols = {n: base[n] for n in g.inputs if n in base and n not in arrays}
    for n in g.inputs:
        if n in arrays:
            cols[n] = np.pad(np.asarray(arrays[n], np.float64), (0, pad), mode="edge")
    ids = np.pad(idx, (0, pad), mode="edge")
    return Chunk(i, g.system, cols, ids, len(idx), np.pad(cases.draw_ids(idx), (0, pad), mode="edge"))


def _warn(message: str) -> None:
    import warnings

    warnings.warn(message, RuntimeWarning, stacklevel=3)


@dataclass
class RunInfo:
    n_cases: int
    n_chunks: int
    chunks_resumed: int
    chunk: int
    devices: list[str]
    n_steps: int
    dt_used: float
    compute_s: float

    def to_dict(self) -> dict:
        return asdict(self)


def run(
    cases: pd.DataFrame,
    base: Mapping[str, Any],
    sim: SimConfig,
    system: System | Mapping[str, System],
    *,
    chunk: int = 16384,
    devices: list | None = None,
    store: ChunkStore | None = None,
    resume: bool = False,
    progress: Callable[[int], None] | None = None,
    executor=None,
    draw_ids: np.ndarray | None = None,
    warn: Callable[[str], None] | None = None,
    finish: Callable[[pd.DataFrame], pd.DataFrame] | None = None,
    collect: bool = True,
) -> tuple[pd.DataFrame | None, RunInfo]:
    """Run every case and return one row of metrics per case, in case order.

    Args:
        cases: one row per case, one column per input that varies (and ``controller`` when
            ``system`` is a mapping); or a case source that computes the cases of any rows
            (:class:`FrameCases` is the table's), so that no table of all cases is ever held.
        base: inputs shared by every case (scalars).
        sim: horizon, step, dtype and metric settings.
        system: what to simulate, or a mapping from the ``controller`` column's values to Systems.
        chunk: cases per compiled call (rounded up to a multiple of the device count).
        devices: JAX devices to shard each chunk over (all local devices by default).
        store: where finished chunks go as they finish; with ``resume`` its chunks are reused.
        progress: called with the number of cases of each finished chunk.
        executor: where chunks run (:class:`Local` on ``devices`` by default, or
            :class:`~auvjax.sim.executors.Dask`).
        draw_ids: per case, the key of its random draws (stochastic stressors); default its
            index. Cases compared across controllers share theirs.
        warn: called with a message when a finished chunk cannot be trusted (a warning by default).
        finish: applied to each finished chunk's rows before they are stored (a sweep adds the
            cases' inputs, so that its store holds the results table).
        collect: return the table of all rows; with ``False`` (a store needed) nothing of all
            cases is held in memory and the table returned is None: the store holds it.

    Returns:
        ``(metrics table with a ``case`` column or None, RunInfo)``.
    """
    sim.validate()
    if not collect and store is None:
        raise ValueError("collect=False needs a store to hold the rows")
    cases = cases if hasattr(cases, "summary") else FrameCases(cases, draw_ids)
    if not cases.n:
        raise InvalidInput("no cases to run")
    parts = groups(cases, base, system)
    executor = executor or Local(devices)
    n = cases.n
    items = plan(parts, chunk, executor.n_devices)
    done = store.open(resume) if store is not None else set()
    rows: dict[int, pd.DataFrame] = {}
    kept = set()
    for i in sorted(done):
        planned = cases.rows(items[i][1].label, *items[i][2:4]) if i < len(items) else np.zeros(0, int)
        df, why = store.read_checked(i, planned)
        if df is None:
            (warn or _warn)(f"finished chunk {i} cannot be trusted ({why}); recomputing it")
            continue
        kept.add(i)
        if collect:
            rows[i] = df
        if progress:
            progress(len(df))
    done = kept

    t0 = time.perf_counter()
    todo = (chunk_of(cases, base, item) for item in items if item[0] not in done)
    with precision(sim.dtype):
        for c, df in executor.map(sim, todo):
            if finish is not None:
                df = finish(df)
            if store is not None:
                store.write(c.index, df)
            if collect:
                rows[c.index] = df
            if progress:
                progress(len(df))
    compute_s = time.perf_counter() - t0

    table = None
    if collect:
        table = pd.concat([rows[i] for i in range(len(items))], ignore_index=True)
        table = table.sort_values("case", kind="stable").reset_index(drop=True)
    info = RunInfo(
        n_cases=n,
        n_chunks=len(items),
        chunks_resumed=len(done),
        chunk=max(item[-1] for item in items),
        devices=executor.describe(),
        n_steps=sim.steps[0],
        dt_used=sim.steps[1],
        compute_s=compute_s,
    )
    return table, info


def _trajectory_kernel(system, x0, k, draw_ids, seed, dt, *, n_steps, save_every):
    drive = system.drive(k, _keys(draw_ids, seed))
    states, inputs = trajectory_scan(system.rhs, x0, k, dt, n_steps, save_every, drive)
    shape = (n_steps // save_every + 1, *draw_ids.shape)

    def per_case(a):  # a state that stayed a scalar has shape (n_saved,)
        return jnp.broadcast_to(jnp.reshape(a, a.shape + (1,) * (len(shape) - a.ndim)), shape)

    states, inputs = jax.tree.map(per_case, (states, inputs))
    return jax.tree.map(per_case, system.joint(states, k)), inputs


_TRAJECTORY_STATIC = ("system", "n_steps", "save_every")
_trajectory = jax.jit(_trajectory_kernel, static_argnames=_TRAJECTORY_STATIC, compiler_options=KERNEL_COMPILE)
_trajectory_light = jax.jit(
    _trajectory_kernel, static_argnames=_TRAJECTORY_STATIC, compiler_options=LIGHT_COMPILE
)


def _trajectory_for(n_cases: int, n_steps: int):
    """Saved trajectories are a few cases: light (:func:`light`) up to its case-steps."""
    return _trajectory_light if light([jax.devices()[0]], n_cases * n_steps) else _trajectory


def simulate(
    system: System,
    columns: Mapping[str, Any],
    sim: SimConfig = SimConfig(dtype="float64"),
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
        sim: horizon, step and dtype.
        save_every: keep every this many steps (must divide the number of steps).
        draw_ids: the keys of the cases' random draws in their sweep (default 0 .. N-1).

    Returns:
        :class:`~auvjax.sim.integrate.Trajectory` of NumPy arrays: ``t`` ``(n_saved,)``, ``y`` a
        :class:`~auvjax.systems.params.Joint` and ``controls`` an
        :class:`~auvjax.systems.params.Inputs` with leaves ``(n_saved, N)``.
    """
    with precision(sim.dtype):
        system, args, static = _trajectory_args(system, columns, sim, save_every, draw_ids)
        kernel = _trajectory_for(args[2].shape[0], static["n_steps"])
        y, F = jax.device_get(kernel(system, *args, **static))
    n_steps, dt, _ = sim.steps
    t = np.arange(0, n_steps + 1, save_every, dtype=np.float64) * dt
    return Trajectory(t=t.astype(DTYPES[sim.dtype]), y=y, controls=F)


def compile_simulate(
    system: System,
    columns: Mapping[str, Any],
    sim: SimConfig = SimConfig(dtype="float64"),
    *,
    save_every: int = 1,
    draw_ids: Any = None,
) -> None:
    """Compile :func:`simulate` for such a batch without running it: a later call with inputs of
    the same names and sizes (and so the same specialised System) starts at once. A sweep compiles
    its worst cases' trajectories this way while its cases run."""
    with precision(sim.dtype):
        system, args, static = _trajectory_args(system, columns, sim, save_every, draw_ids)
        _trajectory_for(args[2].shape[0], static["n_steps"]).lower(system, *args, **static).compile()


def _trajectory_args(system: System, columns, sim: SimConfig, save_every: int, draw_ids):
    """``(System, arguments, static arguments)`` of :func:`_trajectory` for a batch (validated)."""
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


#: Metrics the accuracy guard compares (settling time jumps by whole steps and is reported only).
GUARDED = ("final_pos_err", "tail_pos_err", "tail_err", "peak_F_u", "peak_F_r", "iae_pos", "energy")


def accuracy_guard(
    cases: pd.DataFrame,
    base: Mapping[str, Any],
    sim: SimConfig,
    table: pd.DataFrame,
    system: System | Mapping[str, System],
    *,
    samples: int = 64,
    seed: int = 0,
    rtol: float = 1e-2,
    atol: float = 1e-3,
    draw_ids: np.ndarray | None = None,
    judged: tuple[str, ...] = (),
    reference: pd.DataFrame | None = None,
) -> dict:
    """Re-run a random sample of cases and say whether the step or the precision is at fault.

    The sample is re-run in float64 at the run's own step (the **precision**'s effect: the run
    against it; skipped for a float64 run) and at half the step (the **step**'s effect: float64 at
    ``dt`` against ``dt/2``); a change of a judged metric beyond ``atol + rtol |value|`` warns, and
    the warning names which of the two moved it and what to do. Two kinds of loop are handled
    apart:

    - a **non-smooth** loop (saturation can engage) costs RK4 its order: the sample is re-run at
      ``dt/4`` too, the observed order on the tail position error is reported, and cases whose
      change does not shrink with the step (a saturated loop near a switching boundary lands on
      another orbit at every halving) are reported as step-sensitive and judged apart: no step
      resolves them;
    - with a **per-step random drive** (measurement noise, a Gauss-Markov current) halving the step
      draws another realisation, so the step's effect is reported, not judged.

    ``cases``: a table or a case source; ``table``: the run's rows, or a function of case indices
    that returns theirs (a sweep reads them from its store). ``draw_ids``: as in :func:`run`, so the
    sampled cases keep their random draws; ``judged``: the metrics whose changes warn (default: all
    of :data:`GUARDED`; a sweep whose step was chosen from an accuracy judges the position errors);
    ``reference``: the sample's float64 rows at ``dt/2`` if already computed
    (:func:`guard_reference`, with the same arguments), else computed here.

    Returns:
        ``{"samples", "dt", "dt_ref", "max_abs_change": {metric: x}, "max_rel_change", "exceeds",
        "status_changes"`` (the run against float64 at ``dt/2``: both effects together),
        ``"precision": {"max_abs_change", "max_rel_change", "exceeds", "status_changes"}`` (None
        for a float64 run), ``"step": {...}`` (the same), ``"nonsmooth", "observed_order",
        "step_sensitive_cases", "stochastic_drive", "warning": str | None}``.
    """
    from ..systems import disturbance

    idx, sub, keys = _guard_sample(cases, samples, seed, draw_ids)
    h = sim.steps[1]
    judged = tuple(judged or GUARDED)

    def rerun(dt: float) -> pd.DataFrame:
        return _rerun(sub, keys, base, sim, system, dt)

    def tol(ref):
        return atol + rtol * np.abs(ref)

    def compare(a: pd.DataFrame, b: pd.DataFrame, rows: np.ndarray) -> dict:
        ok = ((a["status"] == "ok") & (b["status"] == "ok")).to_numpy() & rows
        out = {"max_abs_change": {}, "max_rel_change": {}, "exceeds": []}
        for name in (*GUARDED, "settling_time"):
            x, y = a[name].to_numpy()[ok], b[name].to_numpy()[ok]
            finite = np.isfinite(x) & np.isfinite(y)
            diff, y = np.abs(x[finite] - y[finite]), y[finite]
            out["max_abs_change"][name] = float(diff.max()) if diff.size else 0.0
            out["max_rel_change"][name] = (
                float((diff / np.maximum(np.abs(y), atol)).max()) if diff.size else 0.0
            )
            if name in judged and np.any(diff > tol(y)):
                out["exceeds"].append(name)
        out["status_changes"] = int(((a["status"] != b["status"]).to_numpy() & rows).sum())
        return out

    def fails(effect: dict | None) -> bool:
        return bool(effect and (effect["exceeds"] or effect["status_changes"]))

    got = table(idx) if callable(table) else table.iloc[idx].reset_index(drop=True)
    half = rerun(h / 2) if reference is None else reference
    every = np.ones(len(idx), bool)
    sensitive, order = ~every, None
    total = compare(got, half, every)
    feats = disturbance.features({**base, **{c: sub[c].to_numpy() for c in sub.columns}})
    precision = step = None
    if fails(total):  # which is at fault? (a run that agrees with the reference needs no split)
        same = rerun(h) if sim.dtype != "float64" else got
        precision = compare(got, same, every) if sim.dtype != "float64" else None
        step = compare(same, half, every)
        if feats.saturation and fails(step) and not feats.stochastic:
            sensitive, order = step_sensitivity(same, half, rerun(h / 4), judged, atol, rtol)
            step = compare(same, half, ~sensitive)
            total = compare(got, half, ~sensitive)
        if feats.stochastic:  # halving the step draws another realisation: not an integration error
            step["exceeds"], step["status_changes"] = [], 0
            keep_p = precision or {"exceeds": [], "status_changes": 0}
            total["exceeds"], total["status_changes"] = keep_p["exceeds"], keep_p["status_changes"]
    report = {
        "samples": len(idx),
        "dt": h,
        "dt_ref": h / 2,
        "dtype_ref": "float64",
        "rtol": rtol,
        "atol": atol,
        **total,
        "judged": list(judged),
        "precision": precision,
        "step": step,
        "nonsmooth": bool(feats.saturation),
        "observed_order": order,
        "step_sensitive_cases": [int(c) for c in idx[sensitive]],
        "stochastic_drive": bool(feats.stochastic),
    }
    report["warning"] = guard_warning(report)
    return report


def guard_cases(n: int, samples: int, seed: int) -> np.ndarray:
    """The case indices, sorted, of the accuracy guard's random sample of ``n`` cases (a sweep
    keeps their rows as its chunks finish)."""
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=min(samples, n), replace=False))


def _guard_sample(cases, samples: int, seed: int, draw_ids=None):
    """``(case indices, their inputs, their draw keys)`` of the accuracy guard's random sample."""
    source = cases if hasattr(cases, "summary") else FrameCases(cases, draw_ids)
    idx = guard_cases(source.n, samples, seed)
    return idx, source.take(idx), source.draw_ids(idx)


def _rerun(sub: pd.DataFrame, keys, base, sim: SimConfig, system, dt: float) -> pd.DataFrame:
    """The guard's sample in float64 at step ``dt``, on one device."""
    cfg = SimConfig(**{**asdict(sim), "dtype": "float64", "dt": dt})
    few = Local(local_devices()[:1], few=True)  # compiled light: a sample, run once
    return run(sub, base, cfg, system, chunk=len(sub), executor=few, draw_ids=keys)[0]


def guard_reference(
    cases,
    base: Mapping[str, Any],
    sim: SimConfig,
    system: System | Mapping[str, System],
    *,
    samples: int = 64,
    seed: int = 0,
    draw_ids: np.ndarray | None = None,
) -> pd.DataFrame:
    """The :func:`accuracy_guard`'s reference: its sample re-run in float64 at half the step. It
    needs nothing of the run it judges, so a sweep computes it while its own cases run."""
    _, sub, keys = _guard_sample(cases, samples, seed, draw_ids)
    return _rerun(sub, keys, base, sim, system, sim.steps[1] / 2)


def step_sensitivity(
    same: pd.DataFrame, half: pd.DataFrame, quarter: pd.DataFrame, judged, atol: float, rtol: float
) -> tuple[np.ndarray, float | None]:
    """Cases whose outcome does not converge with the step, and the observed order of the others.

    ``same``, ``half``, ``quarter``: the same cases at ``dt``, ``dt/2``, ``dt/4``. A case is
    step-sensitive when one of the ``judged`` position errors (``final_pos_err``, ``tail_pos_err``,
    ``tail_err``: where the case ends up; sampled peaks and integrals of saturated inputs converge
    erratically and are left out) changes by more than ``atol + rtol |value|``
    from ``dt/2`` to ``dt/4`` and by at least 0.8 times its change from ``dt`` to ``dt/2`` (it does
    not shrink: the orbit it lands on changes with the step), or its status changes. The observed
    order is ``log2`` of the ratio of the two changes of ``tail_pos_err`` summed over the other
    cases (4 for RK4 on a smooth loop; None when neither changes)."""
    ok = ((same["status"] == "ok") & (half["status"] == "ok") & (quarter["status"] == "ok")).to_numpy()
    sensitive = (half["status"] != quarter["status"]).to_numpy() | (
        same["status"] != half["status"]
    ).to_numpy()
    where = [m for m in ("final_pos_err", "tail_pos_err", "tail_err") if m in judged] or ["tail_pos_err"]
    with np.errstate(invalid="ignore"):
        for name in where:
            d1 = np.abs(same[name] - half[name]).to_numpy()
            d2 = np.abs(half[name] - quarter[name]).to_numpy()
            sensitive |= ok & (d2 > atol + rtol * np.abs(quarter[name].to_numpy())) & (d2 >= 0.8 * d1)
    keep = ok & ~sensitive
    d1 = np.abs(same["tail_pos_err"] - half["tail_pos_err"]).to_numpy()[keep].sum()
    d2 = np.abs(half["tail_pos_err"] - quarter["tail_pos_err"]).to_numpy()[keep].sum()
    return sensitive, (float(np.log2(d1 / d2)) if d1 > 0 and d2 > 0 else None)


def guard_warning(report: dict) -> str | None:
    """The accuracy guard's verdict in words (which effect moved what, and what to do), or None
    when nothing moved beyond the tolerance."""
    tol = f"{report['atol']:g} + {report['rtol']:g}|value|"
    dt = report["dt"]
    what = []
    for name, eff, fix in (
        ("float32", report["precision"], 'float32 is not precise enough: set [sim] dtype = "float64"'),
        (
            "halving dt",
            report["step"],
            f"dt = {dt:g} s is too coarse: set a smaller [sim] dt, or [sim] accuracy",
        ),
    ):
        if eff is None or not (eff["exceeds"] or eff["status_changes"]):
            continue
        moved = [f"{m} by up to {eff['max_abs_change'][m]:.3g}" for m in eff["exceeds"]]
        if eff["status_changes"]:
            moved.append(f"the status of {eff['status_changes']} of {report['samples']} cases")
        what.append(f"{name} moves {', '.join(moved)} (beyond {tol}): {fix}")
    sensitive = report["step_sensitive_cases"]
    if sensitive:
        what.append(
            f"{len(sensitive)} of {report['samples']} cases of this saturated loop change by more than "
            f"{tol} at every halving of the step without shrinking (near a switching boundary of "
            "the saturation: steps of these sizes do not resolve them; read their cells as "
            f"uncertain), e.g. case {sensitive[0]}"
        )
    if not what:
        return None
    notes = []
    if report["stochastic_drive"]:
        notes.append("the step's effect is not judged: halving it draws another realisation of the noise")
    if report["observed_order"] is not None:
        notes.append(f"observed order of RK4 on this saturated loop: {report['observed_order']:.2g}")
    return "accuracy guard: " + "; ".join(what) + (f" ({'; '.join(notes)})" if notes else "")
