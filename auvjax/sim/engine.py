"""The batch engine's run loop: cases -> padded chunks -> an executor -> rows, stored as they finish.

A *case* is one closed-loop run of a :class:`~auvjax.systems.base.System`, given by named inputs
(the System's schema; anything not given takes its default). Cases are split by System and into
chunks of one size (:mod:`auvjax.sim.cases`), each runs on an executor (:mod:`auvjax.sim.executors`:
the local devices, or a Dask cluster) through a compiled kernel (:mod:`auvjax.sim.kernels`), and
its rows go to a chunk store as it finishes, so an interrupted run resumes where it stopped. The
engine knows no controller: it calls the System's ``prepare``, ``rhs``, ``observe`` and ``drive``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pandas as pd

from ..systems.base import System
from ..systems.schema import InvalidInput
from .cases import FrameCases, chunk_of, groups, plan
from .config import SimConfig, precision
from .executors import Local
from .store import ChunkStore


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
    system: System | Mapping[Any, System],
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
            (:class:`~auvjax.sim.cases.FrameCases` is the table's), so that no table of all cases
            is ever held.
        base: inputs shared by every case (scalars).
        sim: horizon, step, dtype and metric settings.
        system: what to simulate, or a mapping from the values of the cases' text-valued columns
            (``controller``) to Systems (:mod:`auvjax.sim.cases`).
        chunk: cases per compiled call (rounded up to a multiple of the device count).
        devices: JAX devices to shard each chunk over (all local devices by default).
        store: where finished chunks go as they finish; with ``resume`` its chunks are reused.
        progress: called with the number of cases of each finished chunk.
        executor: where chunks run (:class:`~auvjax.sim.executors.Local` on ``devices`` by default, or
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
