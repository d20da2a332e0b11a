"""Where chunks run: the local JAX devices, or the workers of a ``dask.distributed`` cluster.

An executor takes the chunks of a run (:class:`~auvjax.sim.cases.Chunk`) and yields each with its
rows as it finishes; the run loop of :func:`auvjax.sim.engine.run` (chunk store, resume,
progress) is the same for both. On a cluster, each task runs the compiled engine on one chunk on
whatever JAX devices its worker has; the client writes every finished chunk as it arrives, so an
interrupted sweep resumes like a local one, and a worker that dies loses only the chunks it was
running (the scheduler reruns them). Rows depend only on the cases and the seed, never on where
they ran.

The Dask executor needs the optional extra ``pip install 'auvjax[distributed]'``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pandas as pd

from ..systems.schema import InvalidInput
from .cases import Chunk
from .config import SimConfig, precision
from .kernels import Runner, local_devices


class Local:
    """Chunks on the local devices (the engine's default executor), one in flight while the
    previous one's rows are collected.

    JAX dispatches CPU computations asynchronously only when they run on one device; a call of a
    computation sharded over several blocks for most of its run. Chunks are therefore started from
    a worker thread, and the calling thread collects, tabulates and stores the previous chunk's
    rows meanwhile instead of leaving the devices idle. The first call compiles there too.
    """

    def __init__(
        self, devices: list | None = None, *, light: bool = False, lowered: Callable[[], Any] | None = None
    ):
        """``light``: as :class:`~auvjax.sim.kernels.Runner`'s (the accuracy guard's reruns).
        ``lowered``: called once, when the first chunk's kernel is traced and lowered, before it
        compiles: a caller that runs other Python work beside the run starts it then, so that the
        GIL does not make the run's tracing, on its critical path, take turns with it."""
        self.devices = devices or local_devices()
        self.light = light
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
            self._runners[key] = Runner(system, sim, size, self.devices, light=self.light)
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


def _chunk_task(chunk: Chunk, sim: SimConfig) -> pd.DataFrame:
    """On a worker: one chunk through the engine (compiled once per worker process)."""
    with precision(sim.dtype):
        runner = Runner(chunk.system, sim, chunk.size, local_devices())
        return chunk.rows(runner.submit(chunk.columns, chunk.draw_ids))


class Dask:
    """Chunks as tasks on a ``distributed.Client``'s cluster (retried when a worker dies)."""

    n_devices = 1  # chunk sizes do not depend on the client's devices

    def __init__(self, client, retries: int = 3):
        self.client = client
        self.retries = retries

    def describe(self) -> list[str]:
        return [f"dask worker {addr}" for addr in self.client.scheduler_info().get("workers", {})]

    def map(self, sim: SimConfig, chunks: Iterable[Chunk]) -> Iterator[tuple[Chunk, pd.DataFrame]]:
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
        raise InvalidInput(
            "{scheduler} needs dask.distributed: pip install 'auvjax[distributed]'", "scheduler"
        ) from None
    if scheduler.startswith("local:"):
        try:
            n = int(scheduler.split(":", 1)[1])
        except ValueError:
            n = 0
        if n < 1:
            raise InvalidInput(f"{{scheduler}} local:N needs N >= 1 workers, got {scheduler!r}", "scheduler")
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
        raise InvalidInput(
            f"{{scheduler}} must be tcp://HOST:PORT or local:N, got {scheduler!r}", "scheduler"
        )
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        raise InvalidInput(
            f"cannot reach the dask scheduler at {scheduler!r}: {exc.strerror or exc}"
        ) from None
