"""Benchmarks: the engine against its peers on the same cases, at equal accuracy.

Methods: the engine on the paper's fast kernel (error coordinates), the engine on the generic
12-state System with the paper's law (what any user's controller runs on), and the peers: a plain
``jit(vmap(scan))`` RK4 of the 12-state closed loop (batch-major, one device), a NumPy
batch-vectorised RK4 of the 12-state loop in float64, and diffrax ``Tsit5`` with a PID step
controller, vmapped (float64; optional, ``pip install auvjax[bench]``).

Equal accuracy: each method's setting (its step, or diffrax's tolerances) is the cheapest on its
list whose final position error ``|(x_e, y_e)|(t_final)`` is within ``tol`` of a float64 RK4
solution at ``dt = 1/800 s`` on a calibration subset of the cases. Each method is then timed at that
setting (median of ``repeats``, compilation excluded). Trajectories/s at equal accuracy is the fair
ratio; trajectory-steps/s is reported per method as well.
"""

from __future__ import annotations

import math
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache, partial

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..sim import engine
from ..sim.config import SimConfig, precision
from ..sim.integrate import n_steps_for, rk4_step
from ..systems import registry, yang_li
from ..systems.base import System
from ..systems.generic import TwelveState
from ..systems.params import Joint, Params
from ..systems.schema import InvalidInput
from ..systems.tracking import errors
from ..systems.yang_li import closed_loop

#: The generic System with the paper's law: the path every other controller takes.
GENERIC = TwelveState(yang_li.CONTROLLER)

T_FINAL = 30.0
STEPS = (0.1, 0.05, 0.04, 0.025, 0.02, 0.0125, 0.01, 0.005)
RTOLS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)


def bench_cases(n: int, seed: int = 0) -> pd.DataFrame:
    """Random initial poses around the paper's, currents up to 1 m/s from any direction."""
    rng = np.random.default_rng(seed)
    return pd.DataFrame(
        {
            "x0": rng.uniform(-4, 6, n),
            "y0": rng.uniform(-3, 7, n),
            "psi0": rng.uniform(-np.pi, np.pi, n),
            "V_C": rng.uniform(0, 1, n),
            "beta_C": rng.uniform(0, 2 * np.pi, n),
        }
    )


def case_params(cases: pd.DataFrame) -> tuple[Joint, Params]:
    """The 12-state initial states and the paper's parameters of the cases (host float64)."""
    return registry.paper().params({c: cases[c].to_numpy() for c in cases})


def _pytrees(cases: pd.DataFrame, dtype) -> tuple[Joint, Params]:
    n = len(cases)
    return jax.tree.map(lambda a: jnp.asarray(np.broadcast_to(a, (n,)), dtype), case_params(cases))


# --- the methods: each maps (cases, setting) -> final position errors -------------------------


def run_engine(
    cases: pd.DataFrame, dt: float, dtype: str = "float32", system: System | None = None
) -> np.ndarray:
    sim = SimConfig(t_final=T_FINAL, dt=dt, dtype=dtype, tail=0.0)
    table, _ = engine.run(cases, {}, sim, system or registry.paper(), chunk=min(len(cases), 16384))
    return table["final_pos_err"].to_numpy()


@partial(jax.jit, static_argnames=("n_steps",))
def _plain(y0, params, dt, n_steps):
    def one(y, p):
        def step(y_, _):
            return rk4_step(closed_loop, y_, dt, p), None

        y_end, _ = jax.lax.scan(step, y, None, length=n_steps)
        e = errors(y_end)
        return jnp.hypot(e.x_e, e.y_e)

    return jax.vmap(one)(y0, params)


def run_plain(cases: pd.DataFrame, dt: float) -> np.ndarray:
    n, dt = n_steps_for(T_FINAL, dt)
    y0, params = _pytrees(cases, jnp.float32)
    return np.asarray(_plain(y0, params, jnp.float32(dt), n_steps=n))


def _numpy_rhs(Y: np.ndarray, P: dict) -> np.ndarray:
    """The 12-state closed loop (docs/model.md), vectorised over the last axis in plain NumPy."""
    x, y, psi, u, v, r, xd, yd, psid, ud, vd, rd = Y
    m11, m22, m33, d11, d22, d33 = (P[k] for k in ("m11", "m22", "m33", "d11", "d22", "d33"))
    k1, k2, k3, k4, VC, bC = (P[k] for k in ("k1", "k2", "k3", "k4", "V_C", "beta_C"))
    c, s, cd, sd = np.cos(psi), np.sin(psi), np.cos(psid), np.sin(psid)
    uc, vc = VC * np.cos(bC - psi), VC * np.sin(bC - psi)
    dx, dy = x - xd, y - yd
    xe, ye = c * dx + s * dy, -s * dx + c * dy
    pe, ue, ve, re = psi - psid, u - ud, v - vd, r - rd
    ce, se = np.cos(pe), np.sin(pe)
    dxe = r * ye + u - ud * ce - vd * se + uc
    dye = -r * xe + v + ud * se - vd * ce + vc
    z = xe - k1 * ye - vc / rd
    zd = dxe - k1 * dye + uc * r / rd
    zu = ue + k2 * z
    Fud = d11 * ud - m22 * vd * rd
    Frd = d33 * rd - (m11 - m22) * ud * vd
    Fu = Fud + m22 * ve - m11 * z - m22 * (v * r - vd * rd) + d11 * ue - k2 * m11 * zd - k3 * m11 * zu
    Fr = Frd - (m11 - m22) * (u * v - ud * vd) + d33 * re - m33 * pe - k4 * m33 * re

    def body(uu, vv, rr, fu, fr):
        return (
            (m22 * vv * rr - d11 * uu + fu) / m11,
            (-m11 * uu * rr - d22 * vv) / m22,
            ((m11 - m22) * uu * vv - d33 * rr + fr) / m33,
        )

    du, dv, dr = body(u, v, r, Fu, Fr)
    dud, dvd, drd = body(ud, vd, rd, Fud, Frd)
    return np.stack(
        [
            u * c - v * s + VC * np.cos(bC),
            u * s + v * c + VC * np.sin(bC),
            r,
            du,
            dv,
            dr,
            ud * cd - vd * sd,
            ud * sd + vd * cd,
            rd,
            dud,
            dvd,
            drd,
        ]
    )


def run_numpy(cases: pd.DataFrame, dt: float) -> np.ndarray:
    n, dt = n_steps_for(T_FINAL, dt)
    y0, params = case_params(cases)
    N = len(cases)
    Y = np.stack([np.broadcast_to(np.asarray(a, float), (N,)) for a in (*y0.vehicle, *y0.ref)])
    P = {
        **{k: np.asarray(v, float) for k, v in params.vehicle._asdict().items()},
        **{k: np.asarray(v, float) for k, v in params.gains._asdict().items()},
        **{k: np.asarray(v, float) for k, v in params.current._asdict().items()},
    }
    for _ in range(n):
        a = _numpy_rhs(Y, P)
        b = _numpy_rhs(Y + dt / 2 * a, P)
        c = _numpy_rhs(Y + dt / 2 * b, P)
        d = _numpy_rhs(Y + dt * c, P)
        Y = Y + dt / 6 * (a + 2 * b + 2 * c + d)
    return np.hypot(Y[0] - Y[6], Y[1] - Y[7])  # the norm is rotation-invariant


@cache
def _diffrax_solver(rtol: float):
    import diffrax

    term = diffrax.ODETerm(lambda t, y, p: closed_loop(y, p))
    controller = diffrax.PIDController(rtol=rtol, atol=rtol * 1e-2)

    def one(y, p):
        sol = diffrax.diffeqsolve(
            term,
            diffrax.Tsit5(),
            0.0,
            T_FINAL,
            0.05,
            y,
            args=p,
            stepsize_controller=controller,
            max_steps=100_000,
            throw=False,
        )
        e = errors(jax.tree.map(lambda a: a[-1], sol.ys))
        return jnp.hypot(e.x_e, e.y_e), sol.stats["num_accepted_steps"]

    return jax.jit(jax.vmap(one))


def run_diffrax(cases: pd.DataFrame, rtol: float) -> tuple[np.ndarray, float]:
    """Returns the final position errors and the mean number of accepted steps."""
    err, steps = _diffrax_solver(rtol)(*_pytrees(cases, jnp.float64))
    return np.asarray(err), float(np.mean(steps))


# --- calibration and timing -------------------------------------------------------------------


@dataclass
class Row:
    method: str
    dtype: str
    setting: str
    accuracy: float
    n_cases: int
    seconds: float
    steps_per_traj: float

    @property
    def traj_per_s(self) -> float:
        return self.n_cases / self.seconds

    @property
    def steps_per_s(self) -> float:
        return self.n_cases * self.steps_per_traj / self.seconds


def _median_time(fn: Callable[[], object], repeats: int) -> float:
    fn()  # compile / warm up on the same shapes
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _calibrate(run: Callable, settings, calib: pd.DataFrame, ref: np.ndarray, tol: float):
    """The first (cheapest) setting whose error is within tol, and that error."""
    err = math.inf
    for s in settings:
        out = run(calib, s)
        out = out[0] if isinstance(out, tuple) else out
        err = float(np.max(np.abs(out - ref)))
        if err <= tol:
            return s, err
    return settings[-1], err


def benchmark(
    n_cases: int = 16384,
    n_numpy: int = 1024,
    n_diffrax: int = 2048,
    tol: float = 1e-4,
    n_calib: int = 128,
    repeats: int = 3,
    seed: int = 0,
    log: Callable[[str], None] = print,
) -> list[Row]:
    """Time every method at equal accuracy on the same cases (the slow peers on a prefix)."""
    with precision("float64"):  # the float64 references and peers
        return _benchmark(n_cases, n_numpy, n_diffrax, tol, n_calib, repeats, seed, log)


def _benchmark(n_cases, n_numpy, n_diffrax, tol, n_calib, repeats, seed, log) -> list[Row]:
    cases = bench_cases(n_cases, seed)
    calib = cases.iloc[:n_calib].reset_index(drop=True)
    ref = run_engine(calib, 1 / 800, "float64")
    rows = []

    def add(method, dtype, run, settings, n, fmt, steps_of):
        setting, acc = _calibrate(run, settings, calib, ref, tol)
        sub = cases.iloc[:n].reset_index(drop=True)
        seconds = _median_time(lambda: run(sub, setting), repeats)
        rows.append(Row(method, dtype, fmt(setting), acc, n, seconds, steps_of(sub, setting)))
        log(f"  {method:<28s} {fmt(setting):>14s}  accuracy {acc:.1e}  {rows[-1].traj_per_s:>12,.0f} traj/s")

    def fixed(_, dt):
        return float(n_steps_for(T_FINAL, dt)[0])

    log(
        f"cases: {n_cases:,} (NumPy on the first {n_numpy:,}, diffrax on the first {n_diffrax:,}); "
        f"tol {tol:g} m"
    )
    add("auvjax engine", "float32", run_engine, STEPS, n_cases, lambda s: f"dt={s:g}", fixed)
    add(
        "auvjax engine",
        "float64",
        lambda c, dt: run_engine(c, dt, "float64"),
        STEPS,
        n_cases,
        lambda s: f"dt={s:g}",
        fixed,
    )
    add(
        "auvjax engine, generic System (paper's law, 12 states)",
        "float32",
        lambda c, dt: run_engine(c, dt, "float32", GENERIC),
        STEPS,
        n_cases,
        lambda s: f"dt={s:g}",
        fixed,
    )
    add("plain jit(vmap(scan)) RK4", "float32", run_plain, STEPS, n_cases, lambda s: f"dt={s:g}", fixed)
    add("NumPy batch RK4", "float64", run_numpy, STEPS, n_numpy, lambda s: f"dt={s:g}", fixed)
    try:
        import diffrax  # noqa: F401
    except ImportError:
        log("  diffrax not installed (pip install 'auvjax[bench]'): skipped")
    else:
        add(
            "diffrax Tsit5 + PID, vmapped",
            "float64",
            run_diffrax,
            RTOLS,
            n_diffrax,
            lambda s: f"rtol={s:g}",
            lambda sub, s: run_diffrax(sub, s)[1],
        )
    return rows


@dataclass(frozen=True)
class BenchConfig:
    """``cases`` for the JAX methods (NumPy on the first 1,024 of them, diffrax on the first
    2,048), the accuracy every method meets [m], and the timed repeats (their median)."""

    cases: int = 65536
    tol: float = 1e-4
    repeats: int = 3

    def validate(self) -> None:
        for name in ("cases", "repeats"):
            if getattr(self, name) < 1:
                raise InvalidInput(f"{{{name}}} must be >= 1, got {getattr(self, name)}", name)
        if not (math.isfinite(self.tol) and self.tol > 0):
            raise InvalidInput(f"{{tol}} must be a finite number > 0 m, got {self.tol}", "tol")

    def arguments(self) -> dict:
        """The keyword arguments of :func:`benchmark`."""
        return {
            "n_cases": self.cases,
            "n_numpy": min(self.cases, 1024),
            "n_diffrax": min(self.cases, 2048),
            "tol": self.tol,
            "repeats": self.repeats,
        }


def write(results: pd.DataFrame, out) -> None:
    """``bench.csv`` and ``bench.md`` (a Markdown table when tabulate is installed), each naming
    the machine."""
    from pathlib import Path

    out = Path(out)
    results.to_csv(out / "bench.csv", index=False, float_format="%.6g")
    try:
        md = results.to_markdown(index=False, floatfmt=",.3g")
    except ImportError:  # (pandas' to_markdown needs tabulate)
        md = results.to_string(index=False)
    (out / "bench.md").write_text(f"Machine: {machine()}\n\n{md}\n")


def table(rows: list[Row]) -> pd.DataFrame:
    """The results with the fast kernel's (float32) trajectories/s over each method's, and each
    method's over the plain ``jit(vmap(scan))`` peer's."""
    best = rows[0].traj_per_s
    plain = next((r.traj_per_s for r in rows if r.method.startswith("plain")), float("nan"))
    return pd.DataFrame(
        {
            "method": [r.method for r in rows],
            "dtype": [r.dtype for r in rows],
            "setting": [r.setting for r in rows],
            "final_pos_err_accuracy_m": [r.accuracy for r in rows],
            "cases": [r.n_cases for r in rows],
            "seconds": [r.seconds for r in rows],
            "traj_per_s": [r.traj_per_s for r in rows],
            "traj_steps_per_s": [r.steps_per_s for r in rows],
            "engine_speedup": [best / r.traj_per_s for r in rows],
            "vs_plain": [r.traj_per_s / plain for r in rows],
        }
    )


def cpu_model(cpuinfo: str) -> str | None:
    """The first CPU of a ``/proc/cpuinfo`` text: its model name, family and model numbers and its
    widest vector instructions. "AMD EPYC" alone names several generations (a Zen 3 with AVX2, a
    Zen 4 with AVX-512), whose speeds differ for the same code. None when the text has no model."""
    first = cpuinfo.split("\n\n", 1)[0]
    fields = dict(
        (k.strip(), v.strip()) for k, _, v in (line.partition(":") for line in first.splitlines()) if _
    )
    if "model name" not in fields:
        return None
    flags = set(fields.get("flags", "").split())
    vector = next((name for flag, name in (("avx512f", "AVX-512"), ("avx2", "AVX2")) if flag in flags), None)
    generation = ", ".join(f"{k.split()[-1]} {fields[k]}" for k in ("cpu family", "model") if k in fields)
    detail = [generation] if generation else []
    detail += [vector] if vector else []
    return fields["model name"] + (f" ({'; '.join(detail)})" if detail else "")


def machine(devices: bool = True) -> str:
    """CPU model, core count, JAX devices (unless ``devices`` is False) and version, in one line."""
    import os

    try:
        with open("/proc/cpuinfo") as info:
            cpu = cpu_model(info.read()) or platform.machine()
    except OSError:
        cpu = platform.machine()
    if not devices:
        return f"{cpu}, {os.cpu_count()} cores, jax {jax.__version__}"
    found = jax.local_devices()
    return (
        f"{cpu}, {os.cpu_count()} cores, {len(found)} x {found[0].platform} device(s), jax {jax.__version__}"
    )
