"""auvjax: brute-force, proof-carrying evaluation of AUV tracking controllers, starting with the
backstepping law of Yang and Li, "Trajectory Tracking Control of Underactuated AUV in the Presence
of Ocean Currents", IJCA 9(1), 2016.

The public API is what this module names: run a sweep (:func:`sweep`, :func:`load_spec`) and read
its results as an xarray dataset (:func:`open_sweep`),
simulate cases (:func:`run`, :func:`simulate`, :class:`SimConfig`, :class:`Horizon`), the System
seam and the shipped controllers and plants (from :mod:`auvjax.systems`), the paper's reproduction
(:func:`reproduce`), the paper's law,
model and theorem under their own names (:mod:`~auvjax.systems.yang_li`,
:mod:`~auvjax.systems.model`, :mod:`~auvjax.systems.tracking`, :mod:`~auvjax.systems.theorem`,
:mod:`~auvjax.systems.ilos`), and each study (:data:`STUDIES`, imported when first used).

Layers (each imports only those below it): :mod:`auvjax.systems` (what is simulated),
:mod:`auvjax.sim` (how), :mod:`auvjax.viz` (figures from tables), :mod:`auvjax.studies`
(questions asked of a System), :mod:`auvjax.cli`. Importing auvjax changes no global setting:
float64 work turns on JAX's 64-bit mode only while it runs, and figures are drawn without
``pyplot``.
"""

import importlib as _importlib

from .sim.config import Horizon, SimConfig
from .sim.engine import run
from .sim.integrate import Trajectory
from .sim.kernels import simulate, use_host_devices
from .systems import (
    CONTROLLERS,
    PLANTS,
    Controller,
    Current,
    ErrorKernel,
    Gains,
    Inputs,
    InvalidInput,
    Joint,
    Model,
    Params,
    Plant,
    Reference,
    State,
    System,
    TwelveState,
    Vehicle,
    ilos,
    model,
    paper,
    paper_initial_state,
    resolve_controller,
    resolve_plant,
    stateless,
    system,
    theorem,
    tracking,
    yang_li,
)
from .systems.tracking import Errors, errors

__version__ = "0.3.0"

#: The studies, each a module of :mod:`auvjax.studies` (``auvjax.check.run_check(...)``),
#: imported when first used: some need optional extras or take a while to import.
STUDIES = ("bench", "certify", "check", "estimate", "falsify", "iss", "regions", "tune")
#: The library's entry points to a sweep (:mod:`auvjax.studies.sweep`), to its results as an
#: xarray dataset (:mod:`auvjax.studies.dataset`, the extra ``auvjax[xarray]``) and to the paper's
#: reproduction (:mod:`auvjax.studies.paper`; ``auvjax.paper`` is the paper's loop, a System).
_LAZY = {
    "sweep": "sweep",
    "load_spec": "sweep",
    "SweepResult": "sweep",
    "open_sweep": "dataset",
    "reproduce": "paper",
}
#: Names of 0.2.0 kept for a release (CHANGELOG.md): the paper's law, model and integrator under
#: generic names.
_RENAMED = {
    "control": "yang_li",
    "lyapunov": "yang_li",
    "backstepping": "yang_li",
    "Backstepping": "yang_li",
    "closed_loop": "yang_li",
    "closed_loop_inputs": "yang_li",
    "plant": "model",
    "reference": "model",
    "reference_inputs": "model",
    "body_current": "model",
    "error_kinematics": "tracking",
    "rk4_step": "sim",
}

__all__ = [
    "CONTROLLERS",
    "PLANTS",
    "STUDIES",
    "Controller",
    "Current",
    "ErrorKernel",
    "Errors",
    "Gains",
    "Horizon",
    "Inputs",
    "InvalidInput",
    "Joint",
    "Model",
    "Params",
    "Plant",
    "Reference",
    "SimConfig",
    "State",
    "SweepResult",
    "System",
    "Trajectory",
    "TwelveState",
    "Vehicle",
    "errors",
    "ilos",
    "load_spec",
    "model",
    "open_sweep",
    "paper",
    "paper_initial_state",
    "resolve_controller",
    "reproduce",
    "resolve_plant",
    "run",
    "simulate",
    "stateless",
    "sweep",
    "system",
    "theorem",
    "tracking",
    "use_host_devices",
    "yang_li",
]


def __getattr__(name: str):
    if name in STUDIES:
        return _importlib.import_module(f".studies.{name}", __name__)
    if name in _LAZY:
        return getattr(_importlib.import_module(f".studies.{_LAZY[name]}", __name__), name)
    if name in _RENAMED:
        import warnings

        where = _RENAMED[name]
        warnings.warn(f"auvjax.{name} is auvjax.{where}.{name} since 0.3.0", DeprecationWarning, stacklevel=2)
        return getattr(globals()[where], name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted({*globals(), *__all__, *STUDIES})
