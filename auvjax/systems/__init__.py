"""What is simulated: vehicle models, controllers (the paper's law and baselines), the paper's
theorem beside its controller, and the System seam the engine runs.

Lower layer: imports nothing of :mod:`auvjax.sim`, :mod:`auvjax.studies` or :mod:`auvjax.viz`.
"""

from . import ilos, model, theorem, tracking, yang_li
from .base import Controller, Model, Observation, Plant, System, stateless
from .disturbance import Features, Stress
from .errorsystem import ErrorKernel
from .generic import FOSSEN, TwelveState
from .params import Current, Gains, Inputs, Joint, Params, Reference, State, Vehicle, paper_initial_state
from .registry import CONTROLLERS, PLANTS, paper, resolve_controller, resolve_plant, system
from .schema import InputSpec, InvalidInput, Schema

__all__ = [
    "CONTROLLERS",
    "FOSSEN",
    "PLANTS",
    "Controller",
    "Current",
    "ErrorKernel",
    "Features",
    "Gains",
    "InputSpec",
    "Inputs",
    "InvalidInput",
    "Joint",
    "Model",
    "Observation",
    "Params",
    "Plant",
    "Reference",
    "Schema",
    "State",
    "Stress",
    "System",
    "TwelveState",
    "Vehicle",
    "paper",
    "paper_initial_state",
    "resolve_controller",
    "ilos",
    "model",
    "resolve_plant",
    "stateless",
    "system",
    "theorem",
    "tracking",
    "yang_li",
]
