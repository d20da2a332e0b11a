"""Sweep specs (TOML) -> validated spec -> table of cases -> engine -> results table and summaries.

A spec has ``[sim]`` (horizon, step, dtype, metric settings, accuracy guard), ``[base]`` (inputs
that override the paper's for every case), ``[grid]`` (axes combined as a cartesian product), and
``[random]`` (``samples`` per grid point, ``seed``, and axes drawn per case), and ``[[plot]]``
entries. Everything is checked before any compute; a mistake is one :class:`InvalidInput` line
that names the key and what is allowed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .engine import INPUT_NAMES, METRIC_NAMES, SimConfig, validate_inputs
from .params import InvalidInput

TOP_KEYS = ("name", "description", "sim", "base", "grid", "random", "plot")
SIM_KEYS = (
    "t_final",
    "dt",
    "dtype",
    "tail",
    "settle_tol",
    "diverge",
    "guard_samples",
    "guard_rtol",
    "guard_atol",
    "trajectories",
    "traj_every",
)
GRID_KINDS = ("linspace", "logspace", "values")
RANDOM_KINDS = ("uniform", "normal")
PLOT_KINDS = ("heatmap", "line")
REDUCTIONS = ("max", "mean", "min", "median", "quantile")
#: Metrics a plot may show: the engine's, and ``success`` (its mean is the success rate).
PLOT_METRICS = (*METRIC_NAMES, "success")


@dataclass(frozen=True)
class GridAxis:
    name: str
    values: tuple[float, ...]


@dataclass(frozen=True)
class RandomAxis:
    name: str
    dist: str  # "uniform" (low, high) or "normal" (mean, std)
    a: float
    b: float


@dataclass(frozen=True)
class Plot:
    kind: str
    metric: str
    x: str
    y: str | None = None
    reduce: str = "max"
    q: float | None = None
    log: bool = False
    bound_contour: bool = False

    @property
    def reduced(self) -> str:
        """How the cases behind one pixel or point are combined, in words."""
        how = f"quantile {self.q:g}" if self.reduce == "quantile" else self.reduce
        if self.metric == "success" and self.reduce == "mean":
            how = "rate"
        return how

    @property
    def stem(self) -> str:
        axes = f"{self.x}_{self.y}" if self.y else self.x
        return f"{self.kind}_{self.metric}_{self.reduce}_{axes}"


@dataclass(frozen=True)
class Spec:
    name: str
    description: str
    sim: SimConfig
    base: dict[str, float]
    grid: tuple[GridAxis, ...]
    samples: int
    seed: int
    random: tuple[RandomAxis, ...]
    plots: tuple[Plot, ...]
    guard_samples: int = 64
    guard_rtol: float = 1e-2
    guard_atol: float = 1e-3
    trajectories: tuple[int, ...] = ()
    traj_every: int = 10
    text: str = field(default="", compare=False)

    @property
    def n_cases(self) -> int:
        return math.prod(len(a.values) for a in self.grid) * self.samples

    @property
    def key(self) -> str:
        """A hash of everything that affects the computed rows (not the plots)."""
        d = asdict(self)
        for k in ("plots", "text", "description", "name", "trajectories", "traj_every"):
            d.pop(k)
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _number(where: str, value: Any, *, integer: bool = False) -> float:
    ok = isinstance(value, int) if integer else isinstance(value, int | float)
    if isinstance(value, bool) or not ok or not math.isfinite(value):
        kind = "an integer" if integer else "a finite number"
        raise InvalidInput(f"{where} must be {kind}, got {value!r}")
    return value


def _table(where: str, value: Any) -> dict:
    if not isinstance(value, dict):
        raise InvalidInput(f"{where} must be a table, got {value!r}")
    return value


def _unknown(where: str, keys, allowed) -> None:
    for k in keys:
        if k not in allowed:
            raise InvalidInput(f"unknown key {where}{k}; allowed: {', '.join(allowed)}")


def _input_name(where: str, name: str) -> None:
    if name not in INPUT_NAMES:
        raise InvalidInput(f"unknown input {where}.{name}; allowed: {', '.join(INPUT_NAMES)}")


def _grid_axis(name: str, value: Any) -> GridAxis:
    where = f"[grid].{name}"
    d = _table(where, value)
    if len(d) != 1 or next(iter(d)) not in GRID_KINDS:
        raise InvalidInput(f"{where} must be exactly one of {{{', '.join(GRID_KINDS)} = [...]}}, got {d!r}")
    kind, args = next(iter(d.items()))
    if not isinstance(args, list):
        raise InvalidInput(f"{where}.{kind} must be a list, got {args!r}")
    if kind == "values":
        if not args:
            raise InvalidInput(f"{where}.values is empty; give at least one value")
        vals = [_number(f"{where}.values[{i}]", v) for i, v in enumerate(args)]
    else:
        if len(args) != 3:
            raise InvalidInput(f"{where}.{kind} must be [start, stop, n], got {args!r}")
        start = _number(f"{where}.{kind}[0] (start)", args[0])
        stop = _number(f"{where}.{kind}[1] (stop)", args[1])
        n = _number(f"{where}.{kind}[2] (n)", args[2], integer=True)
        if n < 1:
            raise InvalidInput(f"{where}.{kind} has n = {n}; the range is empty, n must be >= 1")
        if kind == "logspace" and (start <= 0 or stop <= 0):
            raise InvalidInput(f"{where}.logspace needs start > 0 and stop > 0 (values, not exponents)")
        fn = np.linspace if kind == "linspace" else np.geomspace
        vals = fn(start, stop, n).tolist()
    return GridAxis(name, tuple(float(v) for v in vals))


def _random_axis(name: str, value: Any) -> RandomAxis:
    where = f"[random].{name}"
    d = _table(where, value)
    if len(d) != 1 or next(iter(d)) not in RANDOM_KINDS:
        raise InvalidInput(
            f"{where} must be exactly one of {{uniform = [low, high]}} or {{normal = [mean, std]}}"
        )
    dist, args = next(iter(d.items()))
    if not isinstance(args, list) or len(args) != 2:
        raise InvalidInput(f"{where}.{dist} must be a list of two numbers, got {args!r}")
    a, b = (_number(f"{where}.{dist}[{i}]", v) for i, v in enumerate(args))
    if dist == "uniform" and not a < b:
        raise InvalidInput(f"{where}.uniform needs low < high, got [{a}, {b}] (an empty range)")
    if dist == "normal" and b < 0:
        raise InvalidInput(f"{where}.normal needs std >= 0, got {b}")
    return RandomAxis(name, dist, float(a), float(b) + 0.0)  # + 0.0: numpy refuses std = -0.0


def _plot(i: int, value: Any, grid_names: tuple[str, ...]) -> Plot:
    where = f"[[plot]] #{i + 1}"
    d = _table(where, value)
    _unknown(f"{where} ", d, ("kind", "metric", "x", "y", "reduce", "q", "log", "bound_contour"))
    log = d.get("log", False)
    bound_contour = d.get("bound_contour", False)
    for key, value in (("log", log), ("bound_contour", bound_contour)):
        if not isinstance(value, bool):
            raise InvalidInput(f"{where} {key} must be true or false, got {value!r}")
    kind = d.get("kind")
    if kind not in PLOT_KINDS:
        raise InvalidInput(f"{where} kind must be one of {', '.join(PLOT_KINDS)}, got {kind!r}")
    metric = d.get("metric")
    if metric not in PLOT_METRICS:
        raise InvalidInput(f"{where} metric must be one of {', '.join(PLOT_METRICS)}, got {metric!r}")
    axes = ("x", "y") if kind == "heatmap" else ("x",)
    if kind == "line" and "y" in d:
        raise InvalidInput(f"{where} is a line; it takes x only, not y")
    for ax in axes:
        if d.get(ax) not in grid_names:
            raise InvalidInput(
                f"{where} {ax} must be a [grid] axis ({', '.join(grid_names) or 'none defined'}), "
                f"got {d.get(ax)!r}"
            )
    if kind == "heatmap" and d["x"] == d["y"]:
        raise InvalidInput(f"{where} x and y must be different axes")
    reduce = d.get("reduce", "max")
    if reduce not in REDUCTIONS:
        raise InvalidInput(f"{where} reduce must be one of {', '.join(REDUCTIONS)}, got {reduce!r}")
    q = d.get("q")
    if reduce == "quantile":
        if q is None or not (isinstance(q, int | float) and 0 <= q <= 1):
            raise InvalidInput(f"{where} reduce = 'quantile' needs q in [0, 1], got {q!r}")
    elif q is not None:
        raise InvalidInput(f"{where} q is only used with reduce = 'quantile'")
    q = None if q is None else float(q)
    return Plot(kind, metric, d["x"], d.get("y"), reduce, q, log, bound_contour and kind == "heatmap")


def parse(data: dict, name: str = "sweep", text: str = "") -> Spec:
    """Validate a spec already read from TOML; raises :class:`InvalidInput` on the first mistake."""
    _unknown("", data, TOP_KEYS)
    name = data.get("name", name)
    if not isinstance(name, str) or not name or "/" in name:
        raise InvalidInput(f"name must be a non-empty string without '/', got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise InvalidInput(f"description must be a string, got {description!r}")

    sim_d = dict(_table("[sim]", data.get("sim", {})))
    _unknown("[sim].", sim_d, SIM_KEYS)
    extra = {k: sim_d.pop(k) for k in SIM_KEYS[6:] if k in sim_d}
    for k in ("t_final", "dt", "tail", "settle_tol", "diverge"):
        if k in sim_d:
            _number(f"[sim].{k}", sim_d[k])
    if "tail" not in sim_d and isinstance(sim_d.get("t_final"), int | float):
        sim_d["tail"] = min(SimConfig.tail, sim_d["t_final"])  # an unset tail fits the horizon
    sim = SimConfig(**sim_d)
    sim.validate()
    guard_samples = int(_number("[sim].guard_samples", extra.get("guard_samples", 64), integer=True))
    if guard_samples < 0:
        raise InvalidInput(f"[sim].guard_samples must be >= 0, got {guard_samples}")
    guard_rtol = _number("[sim].guard_rtol", extra.get("guard_rtol", 1e-2))
    guard_atol = _number("[sim].guard_atol", extra.get("guard_atol", 1e-3))
    traj_every = int(_number("[sim].traj_every", extra.get("traj_every", 10), integer=True))
    if traj_every < 1:
        raise InvalidInput(f"[sim].traj_every must be >= 1, got {traj_every}")
    trajectories = extra.get("trajectories", [])
    if not isinstance(trajectories, list):
        raise InvalidInput(f"[sim].trajectories must be a list of case indices, got {trajectories!r}")

    base = {}
    for k, v in _table("[base]", data.get("base", {})).items():
        _input_name("[base]", k)
        if k == "k2" and v == "tied":
            continue
        base[k] = float(_number(f"[base].{k}", v))
    validate_inputs(base)

    grid = tuple(_grid_axis(k, v) for k, v in _table("[grid]", data.get("grid", {})).items())
    rnd_d = dict(_table("[random]", data.get("random", {})))
    samples = int(_number("[random].samples", rnd_d.pop("samples", 1), integer=True))
    seed = int(_number("[random].seed", rnd_d.pop("seed", 0), integer=True))
    if samples < 1:
        raise InvalidInput(f"[random].samples must be >= 1, got {samples}")
    random = tuple(_random_axis(k, v) for k, v in rnd_d.items())
    sim = dataclasses.replace(sim, seed=seed)  # the stochastic stressors draw from it too
    if samples > 1 and not random:
        raise InvalidInput("[random].samples > 1 needs at least one random axis")

    seen: dict[str, str] = {k: "[base]" for k in base}
    for where, names in (("[grid]", [a.name for a in grid]), ("[random]", [a.name for a in random])):
        for n in names:
            _input_name(where, n)
            if n in seen:
                raise InvalidInput(f"{n} is set in both {seen[n]} and {where}; set it in one place")
            seen[n] = where
    for axis in grid:
        try:
            validate_inputs({axis.name: np.array(axis.values)})
        except InvalidInput as exc:
            raise InvalidInput(f"[grid].{exc}") from None

    plots_d = data.get("plot", [])
    if not isinstance(plots_d, list):
        raise InvalidInput("plot must be an array of tables: write [[plot]]")
    plots = tuple(_plot(i, p, tuple(a.name for a in grid)) for i, p in enumerate(plots_d))
    from .engine import STRESSOR_DEFAULTS

    stressed = sorted(n for n in seen if n in STRESSOR_DEFAULTS)
    if trajectories and stressed:
        raise InvalidInput(
            f"[sim].trajectories cannot be saved in a sweep with stressors ({', '.join(stressed)}): "
            "the saved trajectories come from the 12-state loop, which has none"
        )
    n_traj = math.prod(len(a.values) for a in grid) * samples
    for c in trajectories:
        if isinstance(c, bool) or not isinstance(c, int) or not 0 <= c < n_traj:
            raise InvalidInput(f"[sim].trajectories entries must be case indices in [0, {n_traj}), got {c!r}")

    spec = Spec(
        name=name,
        description=description,
        sim=sim,
        base=base,
        grid=grid,
        samples=samples,
        seed=seed,
        random=random,
        plots=plots,
        guard_samples=guard_samples,
        guard_rtol=float(guard_rtol),
        guard_atol=float(guard_atol),
        trajectories=tuple(trajectories),
        traj_every=traj_every,
        text=text,
    )
    cases(spec)  # draws the random axes once to check their values (cheap next to the sweep)
    return spec


def load(path: str | Path) -> Spec:
    """Read and validate a spec file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InvalidInput(f"cannot read spec {path}: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInput(f"{path} is not valid TOML: {exc}") from None
    return parse(data, name=path.stem, text=text)


def cases(spec: Spec) -> pd.DataFrame:
    """The cases of a spec: the grid's cartesian product, ``samples`` random draws per point.

    Row ``g * samples + s`` is draw ``s`` at grid point ``g`` (grid axes in file order, the last
    varying fastest). The draws depend only on ``seed``, so a spec always gives the same cases.
    """
    n_grid = math.prod(len(a.values) for a in spec.grid)
    cols: dict[str, np.ndarray] = {}
    if spec.grid:
        mesh = np.array(list(itertools.product(*(a.values for a in spec.grid))), dtype=np.float64)
        for j, axis in enumerate(spec.grid):
            cols[axis.name] = np.repeat(mesh[:, j], spec.samples)
    rng = np.random.default_rng(spec.seed)
    n = n_grid * spec.samples
    for axis in spec.random:
        draw = rng.uniform if axis.dist == "uniform" else rng.normal
        cols[axis.name] = draw(axis.a, axis.b, n)
        try:
            validate_inputs({axis.name: cols[axis.name]})
        except InvalidInput as exc:
            raise InvalidInput(f"[random].{exc} (drawn from {axis.dist} [{axis.a}, {axis.b}])") from None
    return pd.DataFrame(cols, index=pd.RangeIndex(n))


def reduce(table: pd.DataFrame, by: list[str], plot: Plot) -> pd.Series:
    """The plot's metric grouped by ``by`` and reduced as the plot says (NaN-free: inf stays inf)."""
    values = table[plot.metric].astype(float)
    grouped = values.groupby([table[b] for b in by], sort=True)
    if plot.reduce == "quantile":
        return grouped.quantile(plot.q)
    return grouped.agg(plot.reduce)


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("auvjax", "jax", "jaxlib", "numpy", "pandas", "pyarrow", "matplotlib"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def results_table(spec: Spec, cases_df: pd.DataFrame, metrics: pd.DataFrame) -> pd.DataFrame:
    """One row per case: ``case``, every input that varies (and ``k2`` when it is tied to a varying
    ``k1`` or mass), every metric, ``status`` and ``success``."""
    inputs = cases_df.reset_index(drop=True)
    tied_varies = "k2" not in spec.base and "k2" not in inputs and {"k1", "m11", "m22"} & set(inputs)
    if tied_varies:
        from .engine import case_pytrees

        _, params = case_pytrees({**spec.base, **{c: inputs[c].to_numpy() for c in inputs}})
        inputs["k2"] = np.broadcast_to(params.gains.k2, len(inputs))
    out = pd.concat([metrics[["case"]].reset_index(drop=True), inputs, metrics.drop(columns="case")], axis=1)
    return out


def exceeds_nominal_bound(spec: Spec, results: pd.DataFrame) -> pd.Series:
    """Per case: is the simulated ultimate bound above the nominal theorem's Lyapunov bound for
    the case's gains, ``r_d`` and ``V_C`` (the paper's vehicle; stressors are not in the bound)?
    1 cm of slack keeps what is left of a slow transient (the bound is 0 without current) out."""
    from . import theorem
    from .engine import case_pytrees

    cols = {**spec.base, **{c: results[c].to_numpy() for c in results if c in INPUT_NAMES}}
    y0, params = case_pytrees(cols)
    bound = theorem.lyapunov_bound(params.gains, y0.ref.r, params.current.V_C)
    return pd.Series(
        np.broadcast_to(results["tail_pos_err"].to_numpy() > bound, len(results)), index=results.index
    )


def write_plots(spec: Spec, results: pd.DataFrame, out: Path) -> list[str]:
    """Draw the spec's ``[[plot]]`` entries; each PNG comes with a CSV of the plotted values."""
    from . import plots as P

    written = []
    for plot in spec.plots:
        by = [plot.x, plot.y] if plot.kind == "heatmap" else [plot.x]
        values = reduce(results, by, plot).rename(f"{plot.metric}_{plot.reduce}")
        per = spec.n_cases // len(values)
        title = f"{spec.name}: {spec.description}" if spec.description else spec.name
        if plot.kind == "heatmap":
            contour = None
            if plot.bound_contour:
                exceeded = exceeds_nominal_bound(spec, results)
                contour = exceeded.groupby([results[b] for b in by]).any()
            fig, _ = P.heatmap(
                values,
                plot.x,
                plot.y,
                plot.metric,
                plot.reduced,
                per,
                title=title,
                log=plot.log,
                contour=contour,
            )
        else:
            fig, _ = P.line(values, plot.x, plot.metric, plot.reduced, per, title=title, log=plot.log)
        P.save(fig, out / f"{plot.stem}.png")
        values.reset_index().to_csv(out / f"{plot.stem}.csv", index=False, float_format="%.6g")
        written.append(f"{plot.stem}.png")
    return written


def write_trajectories(spec: Spec, cases_df: pd.DataFrame, out: Path) -> list[str]:
    """Decimated float64 trajectories (the 12-state closed loop) of the chosen cases."""
    if not spec.trajectories:
        return []
    import jax.numpy as jnp

    from .engine import case_pytrees
    from .integrate import simulate
    from .paper import timeseries

    folder = out / "trajectories"
    folder.mkdir(exist_ok=True)
    n, dt, _ = spec.sim.steps
    every = spec.traj_every if n % spec.traj_every == 0 else 1
    written = []
    for c in spec.trajectories:
        row = cases_df.iloc[c].to_dict()
        y0, params = case_pytrees({**spec.base, **row})
        traj = simulate(y0, params, dt=dt, n_steps=n, save_every=every, dtype=jnp.float64)
        path = folder / f"case_{c}.csv"
        timeseries(traj).to_csv(path, index=False, float_format="%.9g")
        written.append(str(path.relative_to(out)))
    return written


def run_sweep(
    spec: Spec,
    out: str | Path,
    *,
    resume: bool = False,
    overwrite: bool = False,
    devices: list | None = None,
    chunk: int = 16384,
    progress: bool = True,
    scheduler: str | None = None,
) -> dict:
    """Run a validated spec and write ``results.parquet``, ``spec.toml``, ``metadata.json``, figures.

    Finished chunks are kept under ``DIR/chunks`` until the table is written, so an interrupted
    run loses at most the chunks in flight; ``resume=True`` reuses them.
    """
    import time

    from tqdm import tqdm

    from . import engine

    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    client = None
    if scheduler:
        from . import distributed

        client = distributed.connect(scheduler)
        devices = []
        chunk = engine.round_chunk(min(chunk, spec.n_cases), 1)
    else:
        devices = devices or engine.local_devices()
        chunk = engine.round_chunk(min(chunk, spec.n_cases), len(devices))
    store = engine.ChunkStore(out, spec.key, spec.n_cases, chunk)
    if overwrite:
        store.clear()
    cases_df = cases(spec)
    (out / "spec.toml").write_text(spec.text)
    with tqdm(total=spec.n_cases, unit="case", unit_scale=True, disable=None if progress else True) as bar:
        if client is not None:
            from . import distributed

            try:
                metrics, info = distributed.run(
                    client,
                    cases_df,
                    spec.base,
                    spec.sim,
                    chunk=chunk,
                    store=store,
                    resume=resume,
                    progress=bar.update,
                )
            finally:
                cluster = client.cluster
                client.close()
                if cluster is not None and scheduler.startswith("local:"):
                    cluster.close()
        else:
            metrics, info = engine.run(
                cases_df,
                spec.base,
                spec.sim,
                chunk=chunk,
                devices=devices,
                store=store,
                resume=resume,
                progress=bar.update,
            )
    results = results_table(spec, cases_df, metrics)
    results.to_parquet(out / "results.parquet", index=False)
    guard = None
    if spec.guard_samples:
        guard = engine.accuracy_guard(
            cases_df,
            spec.base,
            spec.sim,
            metrics,
            samples=spec.guard_samples,
            seed=spec.seed,
            rtol=spec.guard_rtol,
            atol=spec.guard_atol,
        )
    figures = write_plots(spec, results, out)
    trajectories = write_trajectories(spec, cases_df, out)
    computed = info.n_cases - min(info.n_cases, info.chunks_resumed * info.chunk)
    meta = {
        "name": spec.name,
        "description": spec.description,
        "n_cases": spec.n_cases,
        "wall_s": time.perf_counter() - t0,
        "compute_s": info.compute_s,
        "traj_steps_per_s": computed * info.n_steps / info.compute_s if info.compute_s and computed else None,
        "dtype": spec.sim.dtype,
        "sim": asdict(spec.sim),
        "n_steps": info.n_steps,
        "dt_used": info.dt_used,
        "base": spec.base,
        "varying": [c for c in cases_df.columns],
        "devices": info.devices,
        "chunk": info.chunk,
        "n_chunks": info.n_chunks,
        "chunks_resumed": info.chunks_resumed,
        "status_counts": results["status"].value_counts().to_dict(),
        "success_rate": float(results["success"].mean()),
        "accuracy_guard": guard,
        "figures": figures,
        "trajectories": trajectories,
        "spec_key": spec.key,
        "versions": _versions(),
    }
    (out / "metadata.json").write_text(json.dumps(meta, indent=2, default=float) + "\n")
    store.clear()
    return meta
