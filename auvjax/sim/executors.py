"""Where chunks run: the local JAX devices, or the workers of a ``dask.distributed`` cluster.

An executor takes the chunks of a run (:class:`~auvjax.sim.engine.Chunk`) and yields each with its
rows as it finishes; the run loop of :func:`auvjax.sim.engine.run` (chunk store, resume,
progress) is the same for both. On a cluster, each task runs the compiled engine on one chunk on
whatever JAX devices its worker has; the client writes every finished chunk as it arrives, so an
interrupted sweep resumes like a local one, and a worker that dies loses only the chunks it was
running (the scheduler reruns them). Rows depend only on the cases and the seed, never on where
they ran.

The Dask executor needs the optional extra ``pip install 'auvjax[distributed]'``.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import pandas as pd

from ..systems.schema import InvalidInput
from . import engine

#: Chunks on the local devices (the engine's default executor).
Local = engine.Local


def _chunk_task(chunk: engine.Chunk, sim: engine.SimConfig) -> pd.DataFrame:
    """On a worker: one chunk through the engine (compiled once per worker process)."""
    with engine.precision(sim.dtype):
        runner = engine.Runner(chunk.system, sim, chunk.size, engine.local_devices())
        return chunk.rows(runner.submit(chunk.columns, chunk.draw_ids))


class Dask:
    """Chunks as tasks on a ``distributed.Client``'s cluster (retried when a worker dies)."""

    n_devices = 1  # chunk sizes do not depend on the client's devices

    def __init__(self, client, retries: int = 3):
        self.client = client
        self.retries = retries

    def describe(self) -> list[str]:
        return [f"dask worker {addr}" for addr in self.client.scheduler_info().get("workers", {})]

    def map(
        self, sim: engine.SimConfig, chunks: Iterable[engine.Chunk]
    ) -> Iterator[tuple[engine.Chunk, pd.DataFrame]]:
        from distributed import as_completed

        _ship_user_modules()
        futures = {}
        for c in chunks:
            futures[self.client.submit(_chunk_task, c, sim, retries=self.retries, pure=False)] = c
        for fut in as_completed(futures):
            # released once collected: a worker that dies later costs none of the chunks already
            # stored, and workers do not hold finished chunks' rows until the sweep ends
            chunk, rows = futures.pop(fut), fut.result()
            fut.release()
            del fut
            yield chunk, rows


def _ship_user_modules() -> None:
    """Controllers and plants imported from the user's files travel to the workers by value."""
    import sys

    import cloudpickle

    from ..systems.registry import USER_MODULES

    for name in USER_MODULES:
        if name in sys.modules:
            cloudpickle.register_pickle_by_value(sys.modules[name])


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
    _reachable(scheduler)
    try:
        return Client(scheduler, timeout=30)
    except (OSError, TimeoutError, ValueError) as exc:
        raise InvalidInput(f"cannot reach the dask scheduler at {scheduler!r}: {exc}") from None


def _reachable(scheduler: str, timeout: float = 5.0) -> None:
    """Fail fast when nothing listens at a tcp:// address (the client would retry for 30 s)."""
    import socket
    from urllib.parse import urlsplit

    if not scheduler.startswith("tcp://"):
        return
    try:
        parts = urlsplit(scheduler)
        host, port = parts.hostname, parts.port
    except ValueError:
        host, port = None, None
    if not host or port is None:
        raise InvalidInput(f"--scheduler must be tcp://HOST:PORT or local:N, got {scheduler!r}")
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        raise InvalidInput(
            f"cannot reach the dask scheduler at {scheduler!r}: {exc.strerror or exc}"
        ) from None
