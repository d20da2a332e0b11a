"""How it is simulated: the horizon and settings (:mod:`~auvjax.sim.config`), RK4 under
``lax.scan`` (:mod:`~auvjax.sim.integrate`), the compiled kernels (:mod:`~auvjax.sim.kernels`)
and XLA's options for them (:mod:`~auvjax.sim.xla`), cases into chunks (:mod:`~auvjax.sim.cases`),
where chunks run (:mod:`~auvjax.sim.executors`), the run loop (:mod:`~auvjax.sim.engine`) and
the chunk store (:mod:`~auvjax.sim.store`). Knows nothing of any one controller: it runs
whatever :class:`~auvjax.systems.base.System` it is given.

Middle layer: imports :mod:`auvjax.systems` only.
"""

from .config import Horizon, SimConfig
from .engine import run
from .integrate import Metrics, Trajectory, metrics_run, n_steps_for, rk4_step
from .kernels import simulate
from .store import ChunkStore

__all__ = [
    "ChunkStore",
    "Horizon",
    "Metrics",
    "SimConfig",
    "Trajectory",
    "metrics_run",
    "n_steps_for",
    "rk4_step",
    "run",
    "simulate",
]
