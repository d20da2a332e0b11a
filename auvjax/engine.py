"""The batch engine: cases -> padded chunks -> sharded, compiled RK4 with on-the-fly metrics -> rows.

A *case* is one closed-loop run. Its inputs are named columns (``x0 ... r0``, the reference
``x_d0 ... r_d``, the gains ``k1 ... k4``, the current ``V_C, beta_C``, the vehicle ``m11 ... d33``);
any input not given takes the paper's value, and ``k2`` not given is tied to ``k1 m11 / m22`` (10).
An input that is the same for every case is passed to the kernel as a scalar, so it costs no memory
traffic in the time loop. Every chunk is padded to one shape, so one compilation serves a sweep.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import errorsystem
from .integrate import STATUS, Metrics, metrics_run, n_steps_for
from .params import PAPER_VEHICLE0, Current, Gains, InvalidInput, Joint, Params, Reference, State, Vehicle

#: Case inputs and their defaults (the paper's Section 4); ``k2`` None means tied to ``k1 m11/m22``.
INPUT_DEFAULTS: dict[str, float | None] = {
    **{f"{name}0": float(v) for name, v in PAPER_VEHICLE0._asdict().items()},
    **{name: float(v) for name, v in Reference()._asdict().items()},
    **{name: float(v) for name, v in Gains()._asdict().items()},
    **{name: float(v) for name, v in Current()._asdict().items()},
    **{name: float(v) for name, v in Vehicle()._asdict().items()},
}
INPUT_DEFAULTS["k2"] = None
#: Stressor inputs (issue 5); their defaults change nothing. ``*_factor`` scale the plant's
#: parameters (the controller keeps the nominal ones); ``V_C_hat, beta_C_hat`` (None: the true
#: current) are the controller's estimate; ``gm_*`` the Gauss-Markov current; ``noise_*`` the
#: standard deviations of the measurement noise on position, heading, u and v, r.
STRESSOR_DEFAULTS: dict[str, float | None] = {
    "F_u_max": math.inf,
    "F_r_max": math.inf,
    **{f"{name}_factor": 1.0 for name in Vehicle._fields},
    "V_C_hat": None,
    "beta_C_hat": None,
    "gm_tau_V": 60.0,
    "gm_sigma_V": 0.0,
    "gm_tau_beta": 60.0,
    "gm_sigma_beta": 0.0,
    "noise_pos": 0.0,
    "noise_psi": 0.0,
    "noise_vel": 0.0,
    "noise_r": 0.0,
}
INPUT_DEFAULTS.update(STRESSOR_DEFAULTS)
INPUT_NAMES = tuple(INPUT_DEFAULTS)
#: Columns of the results table besides the inputs: the metrics, ``status`` and ``success``.
METRIC_NAMES = tuple(f for f in Metrics._fields if f != "status")
POSITIVE_INPUTS = (
    "r_d",
    *Vehicle._fields,
    *(f"{n}_factor" for n in Vehicle._fields),
    "F_u_max",
    "F_r_max",
    "gm_tau_V",
    "gm_tau_beta",
)
NONNEGATIVE_INPUTS = (
    "V_C",
    "V_C_hat",
    "gm_sigma_V",
    "gm_sigma_beta",
    "noise_pos",
    "noise_psi",
    "noise_vel",
    "noise_r",
)
DTYPES = {"float32": jnp.float32, "float64": jnp.float64}


@dataclass(frozen=True)
class SimConfig:
    """Per-sweep settings: horizon and step [s], dtype, tail window [s], settling tolerance [m],
    divergence bound on the error norm."""

    t_final: float = 30.0
    dt: float = 0.01
    dtype: str = "float32"
    tail: float = 10.0
    settle_tol: float = 0.1
    diverge: float = 1e3
    seed: int = 0  # of the stochastic stressors (Gauss-Markov current, sensor noise)

    def validate(self) -> None:
        """Raises :class:`InvalidInput` naming the first setting out of range."""
        for name in ("t_final", "dt", "settle_tol", "diverge"):
            value = getattr(self, name)
            if isinstance(value, bool) or not (
                isinstance(value, int | float) and math.isfinite(value) and value > 0
            ):
                raise InvalidInput(f"[sim].{name} must be a positive finite number, got {value!r}")
        if self.dt > self.t_final:
            raise InvalidInput(f"[sim].dt ({self.dt}) must not exceed [sim].t_final ({self.t_final})")
        if isinstance(self.tail, bool) or not (
            isinstance(self.tail, int | float) and 0 <= self.tail <= self.t_final
        ):
            raise InvalidInput(f"[sim].tail must be in [0, t_final = {self.t_final}], got {self.tail!r}")
        if not isinstance(self.dtype, str) or self.dtype not in DTYPES:
            raise InvalidInput(f"[sim].dtype must be one of {', '.join(DTYPES)}, got {self.dtype!r}")

    @property
    def steps(self) -> tuple[int, float, int]:
        """``(n_steps, dt_used, n_tail)``: the step lands on ``t_final``; tail in whole steps."""
        n, dt = n_steps_for(self.t_final, self.dt)
        return n, dt, min(n, round(self.tail / dt))


def validate_inputs(columns: Mapping[str, Any]) -> None:
    """Refuse unknown input names and values the model cannot take, before any compute."""
    for name, value in columns.items():
        if name not in INPUT_DEFAULTS:
            raise InvalidInput(f"unknown input {name!r}; allowed: {', '.join(INPUT_NAMES)}")
        a = np.asarray(value, dtype=float)
        finite = np.isfinite(a) | (np.isposinf(a) if name in ("F_u_max", "F_r_max") else False)
        if not np.all(finite):
            raise InvalidInput(f"{name} must be finite, got a non-finite value")
        if name in POSITIVE_INPUTS and np.any(a <= 0):
            what = {"r_d": "the controller divides by r_d", "F_u_max": "a limit", "F_r_max": "a limit"}
            what = what.get(
                name, "a time constant" if name.startswith("gm_tau") else "a mass, damping or factor"
            )
            raise InvalidInput(f"{name} must be > 0 ({what}), got min {a.min():.6g}")
        if name in NONNEGATIVE_INPUTS and np.any(a < 0):
            raise InvalidInput(
                f"{name} must be >= 0 (a speed or a standard deviation), got min {a.min():.6g}"
            )


def case_pytrees(columns: Mapping[str, Any]) -> tuple[Joint, Params]:
    """The closed-loop initial state and parameters of a batch of cases.

    Args:
        columns: input name -> scalar or array of shape ``(N,)``; missing inputs take defaults.

    Returns:
        ``(y0, params)`` whose leaves are those scalars and arrays (float64).
    """

    def get(name):
        value = columns.get(name, INPUT_DEFAULTS[name])
        return np.asarray(value, dtype=np.float64)

    vehicle = Vehicle(*(get(n) for n in Vehicle._fields))
    k1 = get("k1")
    k2 = get("k2") if columns.get("k2") is not None else k1 * vehicle.m11 / vehicle.m22
    gains = Gains(k1, k2, get("k3"), get("k4"))
    current = Current(get("V_C"), get("beta_C"))
    s0 = State(*(get(f"{n}0") for n in State._fields))
    ref = Reference(*(get(n) for n in Reference._fields)).initial_state()
    return Joint(s0, ref), Params(vehicle, gains, current)


def case_stress(columns: Mapping[str, Any], params: Params) -> errorsystem.Stress:
    """The stressors of a batch of cases (defaults: none)."""

    def get(name):
        return np.asarray(columns.get(name, INPUT_DEFAULTS[name]), dtype=np.float64)

    plant = Vehicle(*(getattr(params.vehicle, n) * get(f"{n}_factor") for n in Vehicle._fields))
    est = None
    if columns.get("V_C_hat") is not None or columns.get("beta_C_hat") is not None:
        V_hat = get("V_C_hat") if columns.get("V_C_hat") is not None else params.current.V_C
        b_hat = get("beta_C_hat") if columns.get("beta_C_hat") is not None else params.current.beta_C
        est = Current(V_hat, b_hat)
    rest = {n: get(n) for n in errorsystem.Stress._fields if n not in ("plant", "estimate")}
    return errorsystem.Stress(plant=plant, estimate=est, **rest)


def features(columns: Mapping[str, Any]) -> errorsystem.Features:
    """Which stressors a batch needs compiled in: only those set to a value that changes something."""

    def active(name, neutral):
        v = columns.get(name)
        return v is not None and bool(np.any(np.asarray(v, dtype=float) != neutral))

    return errorsystem.Features(
        saturation=active("F_u_max", math.inf) or active("F_r_max", math.inf),
        estimate=columns.get("V_C_hat") is not None or columns.get("beta_C_hat") is not None,
        gauss_markov=active("gm_sigma_V", 0.0) or active("gm_sigma_beta", 0.0),
        noise=any(active(f"noise_{n}", 0.0) for n in ("pos", "psi", "vel", "r")),
    )


def prepare(
    columns: Mapping[str, Any], dtype: Any, dt: float = 0.01
) -> tuple[errorsystem.ErrorState, errorsystem.Coeffs]:
    """Initial error-coordinate state and per-case constants, cast to ``dtype``.

    Leaves computed only from inputs that are the same for every case stay scalars.
    """
    y0, params = case_pytrees(columns)
    x0 = errorsystem.initial_state(y0, params)
    k = errorsystem.coeffs(y0, params, case_stress(columns, params), dt)
    n = max((np.size(v) for v in columns.values()), default=1)
    x0 = jax.tree.map(lambda a: np.broadcast_to(np.asarray(a, dtype), (n,)), x0)
    k = jax.tree.map(lambda a: np.asarray(a, dtype), k)
    return x0, k


#: Number of times the kernel has been traced (compiled) in this process; tests read it.
TRACE_COUNT = 0


@partial(jax.jit, static_argnames=("n_steps", "n_tail", "features"))
def _kernel(x0, k, case_ids, seed, dt, settle_tol, diverge, *, n_steps, n_tail, features):
    global TRACE_COUNT
    TRACE_COUNT += 1
    drive = None
    if features.gauss_markov or features.noise:
        base = jax.random.PRNGKey(seed)
        keys = jax.vmap(lambda c: jax.random.fold_in(base, c))(case_ids)
        drive = (
            errorsystem.drive_init(k, keys),
            lambda ds, i: errorsystem.drive_step(ds, i, k, features),
        )
    return metrics_run(
        partial(errorsystem.rhs, features=features),
        x0,
        k,
        errorsystem.errors2,
        dt=dt,
        n_steps=n_steps,
        n_tail=n_tail,
        settle_tol=settle_tol,
        diverge=diverge,
        drive=drive,
    )


def local_devices(n: int | None = None) -> list:
    """The first ``n`` local JAX devices (all when None)."""
    devices = jax.local_devices()
    if n is None:
        return devices
    if not 1 <= n <= len(devices):
        raise InvalidInput(f"--devices must be between 1 and {len(devices)} here, got {n}")
    return devices[:n]


def round_chunk(chunk: int, n_devices: int) -> int:
    """Chunk size rounded up to a multiple of the device count (at least one case per device)."""
    if chunk < 1:
        raise InvalidInput(f"--chunk must be >= 1, got {chunk}")
    return max(n_devices, math.ceil(chunk / n_devices) * n_devices)


class Runner:
    """Runs padded chunks of one sweep on a set of devices with one compiled kernel."""

    def __init__(
        self,
        sim: SimConfig,
        chunk: int,
        devices: list | None = None,
        features: errorsystem.Features = errorsystem.Features(),
    ):
        self.sim = sim
        self.features = features
        self.devices = devices or local_devices()
        self.chunk = round_chunk(chunk, len(self.devices))
        self.mesh = Mesh(np.array(self.devices), ("case",))
        self.dtype = DTYPES[sim.dtype]
        self.n_steps, self.dt, self.n_tail = sim.steps

    def _put(self, a: np.ndarray):
        spec = PartitionSpec("case") if a.ndim else PartitionSpec()
        return jax.device_put(a, NamedSharding(self.mesh, spec))

    def submit(self, columns: Mapping[str, Any], start: int = 0) -> Metrics:
        """Start one chunk (``columns`` already padded to ``self.chunk``; its first case has index
        ``start``); returns device futures."""
        x0, k = prepare(columns, self.dtype, self.dt)
        x0 = jax.tree.map(
            lambda a: self._put(np.broadcast_to(a, (self.chunk,)) if a.shape[0] == 1 else a), x0
        )
        k = jax.tree.map(self._put, k)

        def cast(v):
            return jnp.asarray(v, self.dtype)

        ids = self._put(np.arange(start, start + self.chunk, dtype=np.uint32))
        return _kernel(
            x0,
            k,
            ids,
            jnp.uint32(self.sim.seed),
            cast(self.dt),
            cast(self.sim.settle_tol),
            cast(self.sim.diverge),
            n_steps=self.n_steps,
            n_tail=self.n_tail,
            features=self.features,
        )


def metrics_frame(m: Metrics, n: int) -> pd.DataFrame:
    """The first ``n`` rows of a chunk's metrics as a table with ``status`` strings and ``success``.

    ``success``: status ok and the position error has settled below the tolerance by ``t_final``.
    """
    host = jax.device_get(m)
    out = {name: np.asarray(getattr(host, name))[:n].astype(np.float64) for name in METRIC_NAMES}
    codes = np.asarray(host.status)[:n]
    out["status"] = np.asarray(STATUS, dtype=object)[codes]
    out["success"] = (codes == 0) & np.isfinite(out["settling_time"])
    return pd.DataFrame(out)


def _chunk_columns(cases: pd.DataFrame, base: Mapping[str, Any], start: int, size: int) -> dict:
    """Inputs of cases ``start .. start+size`` padded (edge values) to ``size`` rows."""
    part = cases.iloc[start : start + size]
    cols = {
        name: np.pad(part[name].to_numpy(np.float64), (0, size - len(part)), mode="edge") for name in part
    }
    return {**base, **cols}


class ChunkStore:
    """Finished chunks as parquet files under ``DIR/chunks``, written atomically as they finish.

    A manifest ties them to one sweep (its hash, case count and chunk size), so a resumed run can
    only reuse chunks of the same sweep.
    """

    def __init__(self, out: Path, key: str, n_cases: int, chunk: int):
        self.dir = Path(out) / "chunks"
        self.manifest = {"key": key, "n_cases": n_cases, "chunk": chunk}

    def _path(self, i: int) -> Path:
        return self.dir / f"part-{i:06d}.parquet"

    def existing(self) -> dict | None:
        path = self.dir / "manifest.json"
        return json.loads(path.read_text()) if path.exists() else None

    def open(self, resume: bool) -> set[int]:
        """Prepare the store; returns the indices of chunks already done (only when resuming)."""
        old = self.existing()
        done = sorted(self.dir.glob("part-*.parquet")) if old else []
        if old and not resume and done:
            raise InvalidInput(
                f"{self.dir} holds {len(done)} finished chunk(s) of an unfinished run; pass --resume "
                f"to finish it or --overwrite to discard it"
            )
        if resume and old and old != self.manifest:
            raise InvalidInput(
                f"{self.dir} belongs to another sweep or chunk size ({old}); --resume needs the same "
                f"spec and --chunk (now {self.manifest}); use --overwrite to discard it"
            )
        if not resume or not old:
            shutil.rmtree(self.dir, ignore_errors=True)
            self.dir.mkdir(parents=True)
            (self.dir / "manifest.json").write_text(json.dumps(self.manifest))
            return set()
        return {int(p.stem.split("-")[1]) for p in done}

    def write(self, i: int, df: pd.DataFrame) -> None:
        tmp = self._path(i).with_suffix(".tmp")
        df.to_parquet(tmp, index=False)
        os.replace(tmp, self._path(i))

    def read(self, i: int) -> pd.DataFrame:
        return pd.read_parquet(self._path(i))

    def clear(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


@dataclass
class RunInfo:
    n_cases: int
    n_chunks: int
    chunks_resumed: int
    chunk: int
    devices: list[str]
    n_steps: int
    dt_used: float
    compute_s: float

    def to_dict(self) -> dict:
        return asdict(self)


def run(
    cases: pd.DataFrame,
    base: Mapping[str, Any],
    sim: SimConfig,
    *,
    chunk: int = 16384,
    devices: list | None = None,
    store: ChunkStore | None = None,
    resume: bool = False,
    progress: Callable[[int], None] | None = None,
) -> tuple[pd.DataFrame, RunInfo]:
    """Run every case and return one row of metrics per case, in case order.

    Args:
        cases: one row per case, one column per input that varies.
        base: inputs shared by every case (scalars).
        sim: horizon, step, dtype and metric settings.
        chunk: cases per compiled call (rounded up to a multiple of the device count).
        devices: JAX devices to shard each chunk over (all local devices by default).
        store: where finished chunks go as they finish; with ``resume`` its chunks are reused.
        progress: called with the number of cases of each finished chunk.

    Returns:
        ``(metrics table with a ``case`` column, RunInfo)``.
    """
    sim.validate()
    everything = {**base, **{c: cases[c].to_numpy() for c in cases}}
    validate_inputs(everything)
    n = len(cases)
    runner = Runner(sim, min(chunk, max(n, 1)), devices, features(everything))
    n_chunks = max(1, math.ceil(n / runner.chunk))
    done = store.open(resume) if store is not None else set()
    parts: dict[int, pd.DataFrame] = {}
    for i in done:
        parts[i] = store.read(i)
        if progress:
            progress(len(parts[i]))

    def finish(i: int, futures: Metrics) -> None:
        start = i * runner.chunk
        df = metrics_frame(futures, min(runner.chunk, n - start))
        df.insert(0, "case", np.arange(start, start + len(df)))
        if store is not None:
            store.write(i, df)
        parts[i] = df
        if progress:
            progress(len(df))

    t0 = time.perf_counter()
    pending: list[tuple[int, Metrics]] = []
    for i in _todo(n_chunks, done):
        start = i * runner.chunk
        pending.append((i, runner.submit(_chunk_columns(cases, base, start, runner.chunk), start)))
        if len(pending) > 1:  # keep one chunk in flight while the previous one is written
            finish(*pending.pop(0))
    for item in pending:
        finish(*item)
    compute_s = time.perf_counter() - t0

    table = pd.concat([parts[i] for i in range(n_chunks)], ignore_index=True)
    info = RunInfo(
        n_cases=n,
        n_chunks=n_chunks,
        chunks_resumed=len(done),
        chunk=runner.chunk,
        devices=[str(d) for d in runner.devices],
        n_steps=runner.n_steps,
        dt_used=runner.dt,
        compute_s=compute_s,
    )
    return table, info


def _todo(n_chunks: int, done: set[int]) -> Iterator[int]:
    return (i for i in range(n_chunks) if i not in done)


#: Metrics the accuracy guard compares (settling time jumps by whole steps and is reported only).
GUARDED = ("final_pos_err", "tail_pos_err", "tail_err", "peak_F_u", "peak_F_r", "iae_pos", "energy")


def accuracy_guard(
    cases: pd.DataFrame,
    base: Mapping[str, Any],
    sim: SimConfig,
    table: pd.DataFrame,
    *,
    samples: int = 64,
    seed: int = 0,
    rtol: float = 1e-2,
    atol: float = 1e-3,
) -> dict:
    """Re-run a random sample of cases at ``dt/2`` in float64 and report the largest changes.

    Returns:
        ``{"samples", "dt_ref", "max_abs_change": {metric: x}, "max_rel_change": {...},
        "status_changes", "exceeds": [metrics over atol + rtol |value|], "warning": str | None}``.
    """
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(len(cases), size=min(samples, len(cases)), replace=False))
    fine = SimConfig(**{**asdict(sim), "dtype": "float64", "dt": sim.steps[1] / 2})
    sub = cases.iloc[idx].reset_index(drop=True)
    ref, _ = run(sub, base, fine, chunk=len(sub), devices=local_devices()[:1])
    got = table.iloc[idx].reset_index(drop=True)
    ok = (got["status"] == "ok") & (ref["status"] == "ok")
    abs_change, rel_change, exceeds = {}, {}, []
    for name in (*GUARDED, "settling_time"):
        a, b = got.loc[ok, name].to_numpy(), ref.loc[ok, name].to_numpy()
        finite = np.isfinite(a) & np.isfinite(b)
        a, b = a[finite], b[finite]
        diff = np.abs(a - b)
        abs_change[name] = float(diff.max()) if diff.size else 0.0
        rel_change[name] = float((diff / np.maximum(np.abs(b), atol)).max()) if diff.size else 0.0
        if name in GUARDED and np.any(diff > atol + rtol * np.abs(b)):
            exceeds.append(name)
    report = {
        "samples": len(idx),
        "dt": fine.dt * 2,
        "dt_ref": fine.dt,
        "dtype_ref": "float64",
        "rtol": rtol,
        "atol": atol,
        "max_abs_change": abs_change,
        "max_rel_change": rel_change,
        "status_changes": int((got["status"] != ref["status"]).sum()),
        "exceeds": exceeds,
    }
    report["warning"] = (
        f"accuracy guard: {', '.join(exceeds)} changed by more than {atol:g} + {rtol:g}|value| "
        f"when re-run at dt/2 in float64; dt = {fine.dt * 2:g} s is too coarse"
        if exceeds or report["status_changes"]
        else None
    )
    return report
