"""auvjax: brute-force, proof-carrying evaluation of AUV tracking controllers, starting with the
backstepping law of Yang and Li, "Trajectory Tracking Control of Underactuated AUV in the Presence
of Ocean Currents", IJCA 9(1), 2016.

Layers (each imports only those below it): :mod:`auvjax.systems` (what is simulated),
:mod:`auvjax.sim` (how), :mod:`auvjax.viz` (figures from tables), :mod:`auvjax.studies`
(questions asked of a System), :mod:`auvjax.cli`.

Importing auvjax changes no global setting: float64 work turns on JAX's 64-bit mode only while it
runs (``jax.enable_x64``), and figures are drawn without ``pyplot``.
"""

from .sim.engine import SimConfig, run, simulate
from .sim.integrate import Trajectory, rk4_step
from .systems import (
    CONTROLLERS,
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
    paper,
    paper_initial_state,
    resolve_controller,
    stateless,
    system,
)
from .systems.model import body_current, plant, reference, reference_inputs
from .systems.tracking import Errors, error_kinematics, errors
from .systems.yang_li import Backstepping, backstepping, closed_loop, closed_loop_inputs, control, lyapunov

__version__ = "0.2.0"

__all__ = [
    "CONTROLLERS",
    "Backstepping",
    "Controller",
    "Current",
    "ErrorKernel",
    "Errors",
    "Gains",
    "Inputs",
    "InvalidInput",
    "Joint",
    "Model",
    "Params",
    "Plant",
    "Reference",
    "SimConfig",
    "State",
    "System",
    "Trajectory",
    "TwelveState",
    "Vehicle",
    "backstepping",
    "body_current",
    "closed_loop",
    "closed_loop_inputs",
    "control",
    "error_kinematics",
    "errors",
    "lyapunov",
    "paper",
    "paper_initial_state",
    "plant",
    "reference",
    "reference_inputs",
    "resolve_controller",
    "rk4_step",
    "run",
    "simulate",
    "stateless",
    "system",
]
