"""``auvjax bench --plant remus100``: REMUS 100 trajectory-steps per second per core, the engine
against an in-repo NumPy batch of the same model and (given his code) PythonVehicleSimulator's
own per-vehicle loop, in one run (issue 28's "Speed and truth"; docs/remus_speed.md).

A trajectory-step is one case advanced by one step of its integrator. What is timed:

- ``auvjax engine``: :func:`auvjax.run` of ``Actuated(law)`` on ``remus100`` (the paper's law or
  ILOS through the allocation and the depth autopilot, the 6-DOF plant, the reference and the
  metrics), RK4 at ``dt = 0.02 s`` over 20 s (1,000 steps), one chunk of every case, cases drawn
  as in sweeps/remus.toml. Run twice, the second timed (compiled already); its fixed costs per
  run (the cases table, ``prepare``, the metrics table) are in, spread over 1,000 steps (the
  shipped sweep has 10,000; over 100 they were about a tenth of the time).
- ``NumPy batch RK4``: :mod:`auvjax.studies.numpy_remus`, vectorised over the cases, RK4 at the
  same step, commands held, float64.
- ``PythonVehicleSimulator loop``: his ``remus100.dynamics`` and ``gnc.attitudeEuler`` in a Python
  loop, one vehicle, forward Euler at 0.02 s as his ``mainLoop.simulate`` steps it (without its
  per-step ``np.vstack``), with his step inputs; timed before and after the others, the faster
  kept (the harder baseline). Needs a checkout of his repository (``--pvs PATH``; none of his
  code ships here).

Per core: every figure is also given per CPU-second of this process (``time.process_time``, all
threads), which is one core's figure whatever the threads did and steadier on a shared machine;
ratios are by CPU time. One precision per process (``--dtype``).
"""

from __future__ import annotations

import contextlib
import importlib
import math
import sys
import time
import types
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..sim.config import SimConfig
from ..sim.engine import run
from ..systems import actuated, ilos, yang_li
from ..systems.schema import InvalidInput
from . import numpy_remus

DT = 0.02
LAWS = ("paper", "ilos")


def engine_cases(n: int, seed: int = 28) -> pd.DataFrame:
    """Cases of sweeps/remus.toml's kind: currents to 0.5 m/s from any direction, random poses."""
    rng = np.random.default_rng(seed)
    return pd.DataFrame(
        {
            "V_C": rng.uniform(0.0, 0.5, n),
            "beta_C": rng.uniform(0.0, 2 * np.pi, n),
            "x0": rng.uniform(-10, 10, n),
            "y0": rng.uniform(-10, 10, n),
            "psi0": rng.uniform(-np.pi, np.pi, n),
        }
    )


def plant_cases(n: int, seed: int = 28) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cruise at 1.5 m/s and its steady rpm, any heading, small sway and yaw rate, rudder commands
    within +-0.1 rad, stern planes at 0, currents to 0.5 m/s: ``(N, 15), (N, 3), (N, 2)``."""
    rng = np.random.default_rng(seed)
    s = np.zeros((n, 15))
    s[:, 2] = 20.0
    s[:, 5] = rng.uniform(-np.pi, np.pi, n)
    s[:, 6] = 1.5
    s[:, 7] = rng.uniform(-0.1, 0.1, n)
    s[:, 11] = rng.uniform(-0.05, 0.05, n)
    s[:, 14] = 896.0
    c = np.column_stack([rng.uniform(-0.1, 0.1, n), np.zeros(n), np.full(n, 896.0)])
    v = np.column_stack([rng.uniform(0.0, 0.5, n), rng.uniform(-np.pi, np.pi, n)])
    return s, c, v


def best_of(f: Callable[[], object], repeats: int) -> tuple[float, float]:
    """The shortest wall time and the shortest CPU time (this process) of ``repeats`` calls [s]."""
    wall = cpu = math.inf
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        f()
        wall, cpu = min(wall, time.perf_counter() - t), min(cpu, time.process_time() - c)
    return wall, cpu


@dataclass(frozen=True)
class Timing:
    """One method's figure: ``cases`` advanced ``n_steps`` steps in ``wall_s`` (``cpu_s`` of CPU)."""

    method: str
    law: str
    dtype: str
    cases: int
    n_steps: int
    wall_s: float
    cpu_s: float
    compile_s: float = float("nan")

    @property
    def steps_per_s(self) -> float:
        return self.cases * self.n_steps / self.wall_s

    @property
    def steps_per_cpu_s(self) -> float:
        return self.cases * self.n_steps / self.cpu_s


def time_engine(law: str, n: int, dtype: str, t_final: float = 20.0, repeats: int = 2, plant=None) -> Timing:
    """The engine on ``n`` cases of :func:`engine_cases`, one chunk; the second run timed."""
    controller = {"paper": yang_li.CONTROLLER, "ilos": ilos.CONTROLLER}[law]  # (rows name it controller.name)
    system = actuated.Actuated(controller, plant or actuated.REMUS100)
    sim = SimConfig(t_final=t_final, dt=DT, dtype=dtype, tail=t_final / 2)
    cases = engine_cases(n)
    t = time.perf_counter()
    table, info = run(cases, {}, sim, system, chunk=n)
    first = time.perf_counter() - t
    if not np.isfinite(table["final_pos_err"]).all():
        raise RuntimeError(f"the engine went non-finite on REMUS ({law}, {dtype}): no timing")
    wall, cpu = best_of(lambda: run(cases, {}, sim, system, chunk=n), repeats)
    return Timing("auvjax engine", controller.name, dtype, n, info.n_steps, wall, cpu, max(first - wall, 0.0))


def time_numpy(n: int, n_steps: int = 25, repeats: int = 2) -> Timing:
    """:mod:`numpy_remus` under RK4 at fixed commands, ``n`` cases components-first, float64."""
    s, c, v = (a.T.copy() for a in plant_cases(n))
    numpy_remus.rk4(s, c, v, DT, 1)  # (warm)
    out = {}
    wall, cpu = best_of(lambda: out.setdefault("s", numpy_remus.rk4(s, c, v, DT, n_steps)), repeats)
    if not np.isfinite(out["s"]).all():
        raise RuntimeError("the NumPy REMUS batch went non-finite: no timing")
    return Timing("NumPy batch RK4 (numpy_remus)", "", "float64", n, n_steps, wall, cpu)


def load_pvs(path: str | Path):
    """PythonVehicleSimulator's ``gnc``, ``remus100`` and ``mainLoop`` modules from a checkout at
    ``path`` (under empty stand-ins for his package ``__init__`` files, which import every
    vehicle and matplotlib). Refused in one line if ``path`` holds no such checkout."""
    root = Path(path) / "src" / "python_vehicle_simulator"
    if not (root / "vehicles" / "remus100.py").is_file():
        raise InvalidInput(
            f"--pvs {path}: no PythonVehicleSimulator checkout there (expected "
            "src/python_vehicle_simulator/vehicles/remus100.py under it; his repository at c717e07)",
            "pvs",
        )
    for name, sub in (
        ("python_vehicle_simulator", root),
        ("python_vehicle_simulator.lib", root / "lib"),
        ("python_vehicle_simulator.vehicles", root / "vehicles"),
    ):
        mod = types.ModuleType(name)
        mod.__path__ = [str(sub)]
        sys.modules[name] = mod
    gnc = importlib.import_module("python_vehicle_simulator.lib.gnc")
    vehicle = importlib.import_module("python_vehicle_simulator.vehicles.remus100")
    main_loop = importlib.import_module("python_vehicle_simulator.lib.mainLoop")
    return gnc, vehicle, main_loop


def pvs_loop(modules, n_steps: int = 20000, mode: str = "stepInput") -> Timing:
    """His vehicle stepped ``n_steps`` times as his ``simulate`` does, without its storage:
    ``mode`` his ``stepInput`` or his ``depthHeadingAutopilot``."""
    gnc, mod, _ = modules
    if mode == "stepInput":
        veh = mod.remus100("stepInput", 0, 0, 1525, 0.5, 30)
    else:
        veh = mod.remus100("depthHeadingAutopilot", 30, 50, 1525, 0.5, 170)
    eta, nu, u_actual = np.zeros(6), veh.nu.copy(), veh.u_actual.copy()
    t0, c0 = time.perf_counter(), time.process_time()
    with np.errstate(all="ignore"), contextlib.redirect_stdout(None):
        for i in range(n_steps):
            if mode == "stepInput":
                u_control = veh.stepInput(i * DT)
            else:
                u_control = veh.depthHeadingAutopilot(eta, nu, DT)
            nu, u_actual = veh.dynamics(eta, nu, u_actual, u_control, DT)
            eta = gnc.attitudeEuler(eta, nu, DT)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if not (np.isfinite(eta).all() and np.isfinite(nu).all()):
        raise RuntimeError("PythonVehicleSimulator's loop went non-finite: no timing")
    return Timing(f"PythonVehicleSimulator loop ({mode})", "", "float64", 1, n_steps, wall, cpu)


def benchmark(
    cases: int = 16384,
    laws: tuple[str, ...] = LAWS,
    dtype: str = "float32",
    pvs: str | Path | None = None,
    repeats: int = 2,
    t_final: float = 20.0,
    numpy_cases: int = 4096,
    pvs_steps: int = 20000,
    log: Callable[[str], None] = print,
) -> pd.DataFrame:
    """Every method's figure and its ratio to PythonVehicleSimulator's loop (if timed) and to the
    NumPy batch, by CPU time; in that order: PVS, NumPy, the engine per law, PVS again."""
    modules = load_pvs(pvs) if pvs is not None else None
    rows: list[Timing] = []

    def add(t: Timing) -> None:
        rows.append(t)
        log(
            f"  {t.method:<40s} {t.law:<6s} {t.dtype:<8s} {t.cases:>6,} x {t.n_steps:>5,} steps: "
            f"{t.steps_per_s:>12,.0f} steps/s, {t.steps_per_cpu_s:>12,.0f} per CPU-s"
        )

    if modules is not None:
        add(pvs_loop(modules, pvs_steps))
    add(time_numpy(min(cases, numpy_cases), repeats=repeats))
    for law in laws:
        add(time_engine(law, cases, dtype, t_final, repeats))
    if modules is not None:  # (again: the load may have changed meanwhile; the faster is kept)
        add(pvs_loop(modules, pvs_steps))
    return table(rows)


def table(rows: list[Timing]) -> pd.DataFrame:
    """The figures, with ratios by CPU time to the faster PVS loop (NaN without one) and to the
    NumPy batch."""
    pvs = max((r.steps_per_cpu_s for r in rows if r.method.startswith("PythonVehicle")), default=math.nan)
    numpy_rate = next((r.steps_per_cpu_s for r in rows if r.method.startswith("NumPy")), math.nan)
    return pd.DataFrame(
        {
            "method": [r.method for r in rows],
            "law": [r.law for r in rows],
            "dtype": [r.dtype for r in rows],
            "cases": [r.cases for r in rows],
            "steps": [r.n_steps for r in rows],
            "wall_s": [r.wall_s for r in rows],
            "compile_s": [r.compile_s for r in rows],
            "steps_per_s": [r.steps_per_s for r in rows],
            "steps_per_cpu_s": [r.steps_per_cpu_s for r in rows],
            "vs_pvs_cpu": [r.steps_per_cpu_s / pvs for r in rows],
            "vs_numpy_cpu": [r.steps_per_cpu_s / numpy_rate for r in rows],
        }
    )
