"""Shared helpers: random closed-loop states and parameters in float64, what a test does when an
optional dependency (dask.distributed, a Chromium browser) is missing, and independent commands
run side by side."""

import importlib
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import jax
import numpy as np
import pandas as pd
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


def judge_claims(rows, *, tol_zero, v3_tol, decades, t_final, tail, vehicle=Vehicle()):
    """Theorem 1's claims on simulated cases, judged anew from each case's inputs and raw engine
    metrics as docs/model.md states them (independently of ``auvjax.studies.check.evaluate``):
    ``bounded`` (status ok), ``converges`` (V_C = 0: final position error <= tol_zero),
    ``within_lyapunov_bound`` (V_C > 0: tail error <= Lyapunov bound + tol_zero, only where the
    tail window covers a period 2 pi / r_d), both only where the slowest linear mode (reduced
    position system; heading loop s^2 + k4 s + 1) has decayed by e^-decades before the tail
    window (by ln(peak_err / tol_zero) after a larger transient), and ``V3_nonincreasing`` (no step rise above
    v3_tol (1 + V3(0)), V3(0) with the paper's psi_d(0) = pi/6). Returns a frame of booleans
    (True: the claim holds), with ``decided`` and the recomputed ``lyapunov_bound``."""
    from auvjax.systems import theorem

    col = {k: np.asarray(rows[k], float) for k in ("k1", "k2", "k3", "k4", "r_d", "V_C", "psi0", "r0")}
    gains = Gains(col["k1"], col["k2"], col["k3"], col["k4"])
    A, _ = theorem.reduced_system(gains, col["r_d"], vehicle)
    heading = np.zeros((len(col["k4"]), 2, 2))
    heading[:, 0, 1], heading[:, 1, 0], heading[:, 1, 1] = 1.0, -1.0, -col["k4"]
    rate = np.minimum(-np.linalg.eigvals(A).real.max(-1), -np.linalg.eigvals(heading).real.max(-1))
    with np.errstate(divide="ignore"):
        peak = np.asarray(rows["peak_err"], float)  # a large transient needs more decay: ln(peak / tol)
        need = np.maximum(
            decades, np.log(np.where(np.isfinite(peak), np.maximum(peak, tol_zero), np.inf) / tol_zero)
        )
        decided = (rate > 0) & (need / np.where(rate > 0, rate, 1.0) <= t_final - tail)
    bound = theorem.lyapunov_bound(gains, col["r_d"], col["V_C"], vehicle)
    v3_0 = 0.5 * ((col["psi0"] - np.pi / 6) ** 2 + (col["r0"] - col["r_d"]) ** 2)
    status = np.asarray(rows["status"])
    final, tail_err = np.asarray(rows["final_pos_err"], float), np.asarray(rows["tail_pos_err"], float)
    current = col["V_C"] > 0
    return pd.DataFrame(
        {
            "bounded": status == "ok",
            "converges": ~decided | current | (final <= tol_zero),
            "within_lyapunov_bound": ~(decided & (tail >= 2 * np.pi / col["r_d"] * (1 - 1e-9)))
            | ~current
            | (tail_err <= bound + tol_zero),
            "V3_nonincreasing": np.asarray(rows["max_V3_rise"], float) <= v3_tol * (1 + v3_0),
            "decided": decided,
            "lyapunov_bound": bound,
        }
    )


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


def run_together(commands, **kwargs):
    """``subprocess.run(argv, **kwargs)`` of each command, all started at once; their results, in
    order. A command is an argument list, or a pair of one and its own keyword arguments (e.g.
    ``(argv, {"cwd": folder})``). For independent commands only, each with its own output folder.
    Most of a command that refuses its input is starting Python and importing JAX, on one core:
    side by side (at most two per core) they take the time of a few, not of all."""

    def one(command):
        argv, own = command if isinstance(command, tuple) else (command, {})
        return subprocess.run(argv, **{**kwargs, **own})

    commands = list(commands)
    with ThreadPoolExecutor(max(1, min(len(commands), 2 * (os.cpu_count() or 1)))) as pool:
        return list(pool.map(one, commands))


def auvjax_together(commands, *, timeout=300, **kwargs):
    """:func:`run_together` of ``python -m auvjax ARGS`` for each of ``commands`` (argument lists,
    or pairs of one and its own keyword arguments), text captured."""

    def argv(command):
        args, own = command if isinstance(command, tuple) else (command, {})
        return [sys.executable, "-m", "auvjax", *map(str, args)], own

    return run_together(
        [argv(c) for c in commands], capture_output=True, text=True, timeout=timeout, **kwargs
    )


class Ran(Exception):
    """A command reached its computation (:func:`stop_before_computing`)."""


def ran(*args, **kwargs):
    raise Ran


#: What the commands compute with, replaced by :func:`ran` to test all that comes before.
COMPUTATIONS = (
    ("auvjax.sim.engine", "run"),
    ("auvjax.sim.kernels", "simulate"),
    ("auvjax.studies.falsify", "search"),
    ("auvjax.studies.bench", "benchmark"),
    ("auvjax.studies.remus_bench", "benchmark"),
    ("auvjax.studies.tune", "tune"),
    ("auvjax.studies.certify", "certify"),
    ("auvjax.studies.iss", "iss_runs"),
)


def stop_before_computing(mp: pytest.MonkeyPatch, folder) -> None:
    """In ``mp``'s context, ``cli.main`` runs in this process up to a computation, which raises
    :class:`Ran`; default output folders go under ``folder``; JAX's settings are left alone."""
    from auvjax import cli

    for module, name in COMPUTATIONS:
        mp.setattr(importlib.import_module(module), name, ran)
    mp.chdir(folder)
    mp.setattr(cli._common, "host_devices", lambda n: None)  # the backend has started in this process
    mp.setattr(cli, "_compile_cache", lambda: None)


def saved_run(system, cases, sim):
    """Every step's states and applied inputs of ``cases`` (a DataFrame of inputs) through the
    saving time loop (the one ``auvjax.simulate`` runs), and the cases' constants: the plain
    trajectory the in-loop metrics are held against."""
    import jax
    import numpy as np

    from auvjax.sim import integrate, xla

    n, dt, _ = sim.steps
    cols = {c: cases[c].to_numpy(float) for c in cases}
    system = system.specialise(cols)
    x0, k = system.prepare(cols, dt, np)
    run = jax.jit(
        lambda x0, k: integrate.trajectory_scan(system.rhs, x0, k, np.float64(dt), n, 1),
        compiler_options=xla.LIGHT_COMPILE,
    )
    states, inputs = jax.device_get(run(x0, k))
    return system, states, inputs, k
