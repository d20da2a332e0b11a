"""Sweeps past one machine: the engine's chunks as tasks on a ``dask.distributed`` cluster.

Each task runs the compiled engine on one padded chunk on whatever JAX devices its worker has and
returns the chunk's rows; the client writes every finished chunk to the chunk store as soon as it
arrives, so an interrupted sweep resumes like a local one. A worker that dies loses only the
chunks it was running: the scheduler reruns them elsewhere. The table equals the local run's
because a chunk's rows depend only on its cases (and the seed), not on where it ran.

Needs the optional extra ``pip install 'auvjax[distributed]'``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from typing import Any

import pandas as pd

from . import engine
from .params import InvalidInput


def _chunk_task(
    columns: dict, start: int, n_valid: int, sim: engine.SimConfig, chunk: int, feats
) -> pd.DataFrame:
    """On a worker: one chunk through the engine (compiled once per worker process)."""
    runner = engine.Runner(sim, chunk, engine.local_devices(), feats)
    df = engine.metrics_frame(runner.submit(columns, start), n_valid)
    df.insert(0, "case", range(start, start + n_valid))
    return df


def connect(scheduler: str):
    """A ``distributed.Client`` for ``ADDRESS`` (e.g. ``tcp://host:8786``) or ``local:N`` (a local
    cluster of N single-threaded worker processes on loopback)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise InvalidInput("--scheduler needs dask.distributed: pip install 'auvjax[distributed]'") from None
    if scheduler.startswith("local:"):
        try:
            n = int(scheduler.split(":", 1)[1])
        except ValueError:
            n = 0
        if n < 1:
            raise InvalidInput(f"--scheduler local:N needs N >= 1 workers, got {scheduler!r}")
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        )
        return Client(cluster)
    try:
        return Client(scheduler, timeout=30)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InvalidInput(f"cannot reach the dask scheduler at {scheduler!r}: {exc}") from None


def run(
    client,
    cases: pd.DataFrame,
    base: Mapping[str, Any],
    sim: engine.SimConfig,
    *,
    chunk: int = 16384,
    store: engine.ChunkStore | None = None,
    resume: bool = False,
    progress: Callable[[int], None] | None = None,
    retries: int = 3,
) -> tuple[pd.DataFrame, engine.RunInfo]:
    """Like :func:`auvjax.engine.run`, with the chunks as tasks on ``client``'s cluster."""
    from distributed import as_completed

    sim.validate()
    everything = {**base, **{c: cases[c].to_numpy() for c in cases}}
    engine.validate_inputs(everything)
    feats = engine.features(everything)
    n = len(cases)
    chunk = engine.round_chunk(min(chunk, max(n, 1)), 1)
    n_chunks = max(1, math.ceil(n / chunk))
    done = store.open(resume) if store is not None else set()
    parts: dict[int, pd.DataFrame] = {i: store.read(i) for i in done}
    for i in done:
        if progress:
            progress(len(parts[i]))

    t0 = time.perf_counter()
    futures = {}
    for i in range(n_chunks):
        if i in done:
            continue
        start = i * chunk
        columns = engine._chunk_columns(cases, base, start, chunk)
        fut = client.submit(
            _chunk_task, columns, start, min(chunk, n - start), sim, chunk, feats, retries=retries, pure=False
        )
        futures[fut] = i
    for fut in as_completed(list(futures)):
        i = futures[fut]
        df = fut.result()
        if store is not None:
            store.write(i, df)
        parts[i] = df
        if progress:
            progress(len(df))
    compute_s = time.perf_counter() - t0
    workers = client.scheduler_info().get("workers", {})
    table = pd.concat([parts[i] for i in range(n_chunks)], ignore_index=True)
    info = engine.RunInfo(
        n_cases=n,
        n_chunks=n_chunks,
        chunks_resumed=len(done),
        chunk=chunk,
        devices=[f"dask worker {addr}" for addr in workers],
        n_steps=sim.steps[0],
        dt_used=sim.steps[1],
        compute_s=compute_s,
    )
    return table, info
