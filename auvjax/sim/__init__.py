"""How it is simulated: integrators, the batch engine (chunks, padding, sharding), the chunk store,
executors for local and Dask runs, the accuracy guard. Knows nothing of any one controller: it
runs whatever :class:`~auvjax.systems.base.System` it is given.

Middle layer: imports :mod:`auvjax.systems` only.
"""

from .engine import SimConfig, accuracy_guard, run, simulate
from .integrate import Metrics, Trajectory, metrics_run, n_steps_for, rk4_step
from .store import ChunkStore

__all__ = [
    "ChunkStore",
    "Metrics",
    "SimConfig",
    "Trajectory",
    "accuracy_guard",
    "metrics_run",
    "n_steps_for",
    "rk4_step",
    "run",
    "simulate",
]
