"""auvjax: brute-force, proof-carrying evaluation of a backstepping AUV tracking controller.

Source: Yang and Li, "Trajectory Tracking Control of Underactuated AUV in the Presence of Ocean
Currents", IJCA 9(1), 2016. Importing auvjax turns on JAX's 64-bit mode so that float64 runs are
possible; float32 runs cast their inputs explicitly (see :func:`auvjax.integrate.simulate`).
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from .controller import Backstepping as Backstepping  # noqa: E402
from .controller import backstepping as backstepping  # noqa: E402
from .controller import closed_loop as closed_loop  # noqa: E402
from .controller import control as control  # noqa: E402
from .controller import lyapunov as lyapunov  # noqa: E402
from .integrate import Trajectory as Trajectory  # noqa: E402
from .integrate import rk4_step as rk4_step  # noqa: E402
from .integrate import simulate as simulate  # noqa: E402
from .model import body_current as body_current  # noqa: E402
from .model import plant as plant  # noqa: E402
from .model import reference as reference  # noqa: E402
from .model import reference_inputs as reference_inputs  # noqa: E402
from .params import Current as Current  # noqa: E402
from .params import Gains as Gains  # noqa: E402
from .params import Inputs as Inputs  # noqa: E402
from .params import InvalidInput as InvalidInput  # noqa: E402
from .params import Joint as Joint  # noqa: E402
from .params import Params as Params  # noqa: E402
from .params import Reference as Reference  # noqa: E402
from .params import State as State  # noqa: E402
from .params import Vehicle as Vehicle  # noqa: E402
from .params import paper_initial_state as paper_initial_state  # noqa: E402
from .tracking import Errors as Errors  # noqa: E402
from .tracking import error_kinematics as error_kinematics  # noqa: E402
from .tracking import errors as errors  # noqa: E402

__version__ = "0.1.0"
