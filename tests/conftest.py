"""Shared helpers: random closed-loop states and parameters in float64, and what a test does when
an optional dependency (dask.distributed, a Chromium browser) is missing."""

import importlib
import os

import jax
import numpy as np
import pytest

# two host devices, so that sharded runs can be compared with unsharded ones on a CPU
jax.config.update("jax_num_cpu_devices", 2)
# the identities are checked in float64 (importing auvjax does not turn it on)
jax.config.update("jax_enable_x64", True)

from auvjax import Current, Gains, Joint, Params, State, Vehicle  # noqa: E402
from auvjax.systems import registry  # noqa: E402

#: The paper's loop on the fast kernel, what the engine tests run.
PAPER = registry.paper()


def random_state(rng, n):
    return State(
        x=rng.uniform(-20, 20, n),
        y=rng.uniform(-20, 20, n),
        psi=rng.uniform(-np.pi, np.pi, n),
        u=rng.uniform(-2, 6, n),
        v=rng.uniform(-1, 1, n),
        r=rng.uniform(-1, 1, n),
    )


def random_joint(rng, n):
    ref = random_state(rng, n)._replace(r=rng.uniform(0.05, 1.0, n))  # r_d > 0
    return Joint(vehicle=random_state(rng, n), ref=ref)


def random_params(rng, n):
    vehicle = Vehicle(*(v * rng.uniform(0.5, 1.5, n) for v in Vehicle()))
    gains = Gains(*(rng.uniform(0.2, 4.0, n) for _ in range(4)))
    current = Current(V_C=rng.uniform(0, 1.0, n), beta_C=rng.uniform(-np.pi, np.pi, n))
    return Params(vehicle=vehicle, gains=gains, current=current)


@pytest.fixture
def rng():
    return np.random.default_rng(20161)


#: Values of the environment variable CI that make a missing optional dependency a failure.
CI_TRUE = ("1", "true", "yes", "on")


def in_ci() -> bool:
    """Is CI set to a true value (``CI=true``, ``1``, ``yes``, ``on``, any case)?"""
    return os.environ.get("CI", "").strip().lower() in CI_TRUE


def require(available, what: str, how: str, *, module_level: bool = False) -> None:
    """Skip the test (or, with ``module_level``, the module) when ``what`` is not ``available``,
    saying so and how to get it; under CI (:func:`in_ci`) fail instead: there the environment is
    meant to have everything, so a missing dependency must not pass as a skip."""
    if available:
        return
    if in_ci():
        pytest.fail(f"{what} is missing and CI={os.environ['CI']!r} requires it: {how}", pytrace=False)
    pytest.skip(f"{what} is missing ({how}); with CI=true this is a failure", allow_module_level=module_level)


def require_module(name: str, how: str):
    """The module ``name``; when it does not import, :func:`require`'s skip of the whole test
    module, or under CI None, so that the module's tests run and fail (``require(module, ...)``
    in an autouse fixture) while the rest of the suite still runs."""
    try:
        return importlib.import_module(name)
    except ImportError:
        if in_ci():
            return None
        require(False, f"the Python package {name!r}", how, module_level=True)
