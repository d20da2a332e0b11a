"""Run a sweep spec: plan (the step, the folder, what an earlier run left, the budget), run its cases
through the engine into a chunk store, then write the results table, the accuracy guard's verdict,
the figures, the worst cases' trajectories and the metadata.

Outputs in the sweep's folder: ``results.parquet`` (one row per case; beyond
:data:`SINGLE_TABLE_MAX` cases the dataset ``results/``), ``worst.parquet``, ``spec.toml`` (the spec
as run), ``metadata.json``, per ``[[plot]]`` a PNG and a CSV of the plotted values, under
``trajectories/`` the saved cases' time series and the worst cases', and ``trajectories.parquet``
the worst cases of every plotted cell (what ``auvjax explore`` draws; :func:`save_cells`).
:func:`sweep` is the same from Python, with the table returned.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..sim import engine, kernels
from ..sim.integrate import METRIC_NAMES
from ..sim.store import SWITCHES, ChunkStore, FolderLock, Results, output_folder
from ..systems import inputs as inputs_mod
from ..systems import yang_li
from ..systems.schema import InvalidInput
from . import budget, confidence, guard, trajectory
from . import explore as explore_mod
from . import horizon as horizon_mod
from . import spec as spec_mod
from .explore import PER_CELL
from .figures import has_interval, write_plots
from .folder import RESULTS_DIR, KeptTable, SweepFolder, versions
from .spec import Spec, SpecCases
from .step import POSITION_METRICS, choose_step
from .table import (
    WORST_SAVED,
    Tally,
    _grid_varies,
    _paper_law,
    nominal_bound,
    results_table,
    success_interval,
    summary,
    worst_rows,
)


@dataclass(frozen=True)
class SweepSettings:
    """How a sweep runs (not what it computes): into a folder that holds an earlier run's work
    (``resume`` it, or ``overwrite`` it), on which JAX ``devices`` (None: every local one) or a
    Dask ``scheduler`` (``tcp://host:port`` or ``local:N``), in chunks of ``chunk`` cases, with a
    progress bar or not; with the ``per_cell`` worst cases of every plotted cell and
    controller/plant saved as trajectories once the table is written (0: none)."""

    resume: bool = False
    overwrite: bool = False
    devices: tuple | None = None
    chunk: int = 16384
    progress: bool = False
    scheduler: str | None = None
    per_cell: int = PER_CELL

    def validate(self, spec: Spec) -> None:
        """Refuse settings that exclude each other or are out of range, and a sweep whose outputs
        would not fit in memory (:func:`feasible`), before any compute."""
        if self.resume and self.overwrite:
            raise InvalidInput(
                "{resume} and {overwrite} exclude each other",
                "resume",
                names=("overwrite",),
                spelled=SWITCHES,
            )
        if isinstance(self.chunk, bool) or not isinstance(self.chunk, int) or self.chunk < 1:
            raise InvalidInput(f"{{chunk}} must be >= 1, got {self.chunk!r}", "chunk")
        if isinstance(self.per_cell, bool) or not isinstance(self.per_cell, int) or self.per_cell < 0:
            raise InvalidInput(f"{{per_cell}} must be >= 0 (0: none), got {self.per_cell!r}", "per_cell")
        feasible(spec)

    def with_devices(self, devices) -> SweepSettings:
        return replace(self, devices=None if devices is None else tuple(devices))


#: Up to this many cases, the results table is also written as one ``results.parquet`` (read in
#: memory by whoever wants it); beyond, it stays the partitioned dataset ``results/``.
SINGLE_TABLE_MAX = 1_000_000
#: Bytes a results row takes on disk, at most (float64 columns, before compression).
ROW_BYTES_PER_COLUMN = 8


def _columns(spec: Spec) -> int:
    return len(spec.grid) + len(spec.random) + len(METRIC_NAMES) + 5


def feasible(spec: Spec) -> None:
    """Refuse, before any compute, a sweep whose in-memory outputs would not fit: its one-file
    results table (up to :data:`SINGLE_TABLE_MAX` cases; beyond, the table is only on disk) and
    its saved trajectories (the cases are checked against ``--max-cases`` when the spec is read)."""
    n = spec.n_cases
    if n <= SINGLE_TABLE_MAX:
        budget.check_memory(
            f"the results table of {n:,} cases", 3 * 8 * _columns(spec) * n + 64 * n, "split the sweep"
        )
    n_steps = spec.sim.steps[0]
    every = trajectory.every_for(spec)
    saved = len(spec.trajectories) + min(spec.worst_trajectories, n)
    budget.check_memory(
        f"{saved} saved trajectories of {n_steps // every + 1:,} samples",
        2 * 21 * 8 * saved * (n_steps // every + 1),
        "raise [sim].traj_every or save fewer ([sim].trajectories, worst_trajectories)",
    )


def check_disk(spec: Spec, out: Path) -> None:
    """Refuse a sweep whose results table could not fit on the output folder's disk: two copies
    of a one-file table (its parts and the joined file lie side by side until the parts are
    deleted), one of a dataset."""
    import shutil

    copies = 2 if spec.n_cases <= SINGLE_TABLE_MAX else 1
    need = copies * ROW_BYTES_PER_COLUMN * _columns(spec) * spec.n_cases
    free = shutil.disk_usage(out).free
    if need > free:
        raise InvalidInput(
            f"the results of {spec.n_cases:,} cases may take up to {need / 2**30:.3g} GiB and {out} has "
            f"{free / 2**30:.3g} GiB free; write elsewhere ({{out}}) or split the sweep",
            names=("out",),
        )


def horizon_check(spec: Spec, sample: int = 4096) -> dict | None:
    """Is the spec's horizon long enough for its tail metrics (and ``success``, judged over the
    tail window)? Judged on up to ``sample`` cases spread over the sweep, for the paper's law
    (:mod:`auvjax.studies.horizon`); None when no case runs it."""
    if yang_li.NAME not in spec.systems:
        return None
    rows = np.unique(np.linspace(0, spec.n_cases - 1, min(spec.n_cases, sample)).astype(np.int64))
    law = _paper_law(spec, SpecCases(spec).take(rows))
    if law is None:
        return None
    taken, cols, gains, vehicle = law
    n = int(taken.sum())
    settle, period = (
        np.broadcast_to(a, n) for a in horizon_mod.needs(gains, inputs_mod.value(cols, "r_d"), vehicle)
    )
    t_final, tail = spec.sim.t_final, spec.sim.tail
    short = horizon_mod.shortfalls(settle, period, t_final, tail)
    need_t, need_tail = horizon_mod.enough(settle, period)
    fix_tail = float(np.ceil(max(tail, need_tail)))
    fix_t = max(t_final, fix_tail + float(np.ceil(need_t - need_tail)))
    warning = None
    if short:
        warning = (
            f"the horizon (t_final = {t_final:g} s, tail = {tail:g} s) is short for the tail metrics and "
            f"success of the paper's law: {'; '.join(short)}; set [sim] t_final = {np.ceil(fix_t):g} "
            f"and tail = {np.ceil(fix_tail):g} or more"
        )
    return {
        "judged_cases": n,
        "decades": horizon_mod.DECADES,
        "settle_s_max": float(settle[np.isfinite(settle)].max()) if np.isfinite(settle).any() else None,
        "period_s_max": float(period.max()),
        "warning": warning,
    }


def label_name(label) -> str:
    """A System's label as text: its name, or the names of its choices joined (``ilos, remus100``)."""
    return label if isinstance(label, str) else ", ".join(map(str, label))


def vehicle_used(spec: Spec) -> dict:
    """The nominal vehicle (a 6-DOF plant's: its design model) and the reference's ``u_d``,
    ``r_d``: a value, or "varies"."""
    varying = {a.name for a in spec.grid} | {a.name for a in spec.random}
    system = next(iter(spec.systems.values()))  # (compared Systems share the design model)
    derived = system.derived(dict(spec.base))
    out = {}
    for n in (*inputs_mod.Vehicle._fields, "u_d", "r_d"):
        default = system.schema.default(n) if n in system.schema else inputs_mod.COMMON.default(n)
        value = spec.base.get(n, default if default is not None else derived.get(n))
        follows = default is None and n not in spec.base and bool(varying & {"u_d", "r_d"})
        out[n] = "varies" if n in varying or follows else float(value)
    return out


def write_trajectories(spec: Spec, worst: pd.DataFrame, out: Path) -> dict:
    """The saved cases' time series (``[sim] trajectories``) and those of the ``worst`` rows (the
    worst cases, :func:`worst_rows`), each as a CSV; ``auvjax report`` draws the worst. Every case
    runs with its own System, step and dtype, stressors included."""
    worst = worst.head(spec.worst_trajectories).reset_index(drop=True)
    ids = worst["case"].astype(int).tolist()
    asked = list(spec.trajectories)
    if not asked and not ids:
        return {"saved": [], "worst": []}
    folder = out / "trajectories"
    folder.mkdir(exist_ok=True)
    series = trajectory.run_cases(spec, [*asked, *ids])
    saved = []
    for c in asked:
        path = folder / f"case_{c}.csv"
        series[c].to_csv(path, index=False, float_format="%.9g")
        saved.append(str(path.relative_to(out)))
    records = []
    bounds = nominal_bound(spec, worst) if ids else []
    for rank, (c, b) in enumerate(zip(ids, bounds, strict=True), 1):
        row = worst.iloc[rank - 1]
        who = "".join(f", {row[c]}" for c in spec.choices)
        csv = folder / f"worst_{rank}.csv"
        series[c].to_csv(csv, index=False, float_format="%.9g")
        records.append(
            {
                "rank": rank,
                "case": c,
                "csv": str(csv.relative_to(out)),
                "title": f"{spec.name}: worst case #{rank}: case {c}{who}, status {row['status']}, "
                f"tail_pos_err {row['tail_pos_err']:.4g} m, peak_F_u {row['peak_F_u']:.4g} N",
                "lyapunov_bound": float(b) if np.isfinite(b) else None,
            }
        )
    return {"saved": saved, "worst": records}


def _figure_libraries(spec: Spec) -> None:
    """Import what the sweep's figures and intervals will need before they are needed: matplotlib
    (through :mod:`auvjax.viz.plots`) for any figure, scipy.stats for an interval (each takes a
    while to import)."""
    if spec.plots:
        from ..viz import plots  # noqa: F401
    if _needs_intervals(spec):
        confidence.scipy_stats()


def _needs_intervals(spec: Spec) -> bool:
    """Whether :func:`~auvjax.studies.table.success_interval` or a figure
    (:func:`~auvjax.studies.figures.write_plots`) gives an interval."""
    return not _grid_varies(spec) or any(has_interval(p) for p in spec.plots)


def _compile_trajectories(spec: Spec) -> None:
    """Compile the saved cases' and worst cases' trajectories (:func:`write_trajectories`) for as
    many cases as they will be, before the worst are known: the first cases stand in for them.
    Only for one controller (how compared controllers' worst cases split is not known yet)."""
    asked = sorted(set(spec.trajectories))
    n_worst = min(spec.worst_trajectories, spec.n_cases)
    if len(spec.systems) > 1 or not (asked or n_worst):
        return
    stand_ins = [c for c in range(n_worst + len(asked)) if c not in asked][:n_worst]
    try:
        trajectory.compile_cases(spec, [*asked, *stand_ins])
    except Exception:  # noqa: BLE001 - only a head start: the run proper reports any error where it belongs
        pass


def _stderr_warning(message: str) -> None:
    import sys

    print(f"auvjax: warning: {message}", file=sys.stderr)


@dataclass(frozen=True)
class Plan:
    """What a sweep will do, settled before any of its cases runs: the spec with its step chosen
    (and the pilot's evidence), the finished table a resume keeps (None: compute), the horizon's
    verdict, whether its table is one file, and its folder."""

    spec: Spec
    step: dict | None
    kept: KeptTable | None
    horizon: dict | None
    single: bool
    folder: SweepFolder


def plan(spec: Spec, folder: SweepFolder, settings: SweepSettings) -> Plan:
    """Settle the step (a kept table's, else the pilot's for ``[sim] accuracy``), what to keep,
    and refuse what does not fit or would replace an earlier run's work unasked."""
    if not (settings.resume or settings.overwrite):
        folder.refuse_earlier(spec.n_cases)  # before the step's pilot
    elif settings.resume:
        spec = folder.earlier_step(spec)  # a kept table's step: no pilot
    spec, step = choose_step(spec)
    kept = folder.kept_table(spec, _stderr_warning) if settings.resume else None
    feasible(spec)
    if kept is None:  # (a kept table writes nothing of its size)
        check_disk(spec, folder.out)
    horizon = horizon_check(spec)  # warned of with the results (after every input is validated)
    return Plan(spec, step, kept, horizon, spec.n_cases <= SINGLE_TABLE_MAX, folder)


@dataclass
class Computed:
    """What running a plan gives: the table, the run's info, the chunk store (None when a table
    was kept), the tally of every row seen, the file being joined, what ran beside the run."""

    results: Results
    info: engine.RunInfo
    store: ChunkStore | None
    tally: Tally
    joined: Any
    started: dict


@dataclass
class Metadata:
    """``metadata.json``: what a finished sweep computed, how, and what its rows say."""

    name: str
    description: str
    n_cases: int
    wall_s: float
    compute_s: float
    traj_steps_per_s: float | None
    dtype: str
    sim: dict
    n_steps: int
    dt_used: float
    step_from_accuracy: dict | None
    horizon: dict | None
    systems: dict
    controllers: list
    plants: list
    vehicle: dict
    base: dict
    varying: list
    devices: list
    chunk: int
    n_chunks: int
    chunks_resumed: int
    results: str
    status_counts: dict
    success_rate: float
    success_rate_ci: list | None
    success_rate_is: str
    accuracy_guard: dict | None
    figures: list
    trajectories: list
    worst_trajectories: list
    spec_key: str
    asked_key: str
    versions: dict
    table_run: dict | None = field(default=None)  # (a kept table's own run)
    stability: dict | None = field(default=None)  # (auvjax.studies.stability, over every case)
    cell_trajectories: dict | None = field(default=None)  # (save_cells: written after the rest)

    def to_dict(self) -> dict:
        d = asdict(self)
        if d["table_run"] is None:
            d.pop("table_run")
        return d


def run_sweep(
    spec: Spec,
    out: str | Path,
    settings: SweepSettings | None = None,
    *,
    announce: Callable[[Spec, dict | None], Any] | None = None,
    **options,
) -> dict:
    """Run a validated spec into ``out`` and return its metadata (``metadata.json``).

    ``settings`` (or its fields as keywords: ``resume``, ``overwrite``, ``devices``, ``chunk``,
    ``progress``, ``scheduler``): how it runs. Finished chunks are kept under ``DIR/results`` until
    the table is written, so an interrupted run loses at most the chunks in flight; ``resume``
    reuses them (a chunk that does not read back whole is recomputed, with a warning). The folder
    is locked while the sweep runs: a second writer is refused before it computes anything, the
    step's pilot (``[sim] accuracy``) included. ``announce(spec, step)``: called once the folder
    is locked and the step chosen.

    A folder that holds a finished sweep is refused unless ``resume`` (its table is kept when it
    is this spec's and reads back whole; the figures, worst cases and metadata are written again)
    or ``overwrite`` (recomputed). Files that an earlier run wrote there and this one does not (a
    figure its spec no longer draws) are deleted once this run's are written.
    """
    settings = settings or SweepSettings(**options)
    settings.validate(spec)  # (before the folder is made or locked)
    t0 = time.perf_counter()
    out = output_folder(out)
    with FolderLock(out):
        planned = plan(spec, SweepFolder(out), settings)
        if announce is not None:
            announce(planned.spec, planned.step)
        # What needs nothing of the sweep's rows is done beside it, on a core that compiling and
        # collecting chunks leave free: the figures' libraries, the accuracy guard's reference run
        # and the compilation of the worst cases' trajectories.
        background = ThreadPoolExecutor(2, thread_name_prefix="auvjax-sweep")
        try:
            computed = compute(planned, settings, background)
            meta = finish(planned, computed, background, t0)
            return save_cells(planned, meta, settings.per_cell).to_dict()
        finally:  # an interrupted sweep waits for what is running there, starts nothing more
            background.shutdown(wait=True, cancel_futures=True)


def _background(spec: Spec, pool: ThreadPoolExecutor, started: dict) -> Callable[[], None]:
    """``start()``: submit what runs beside the sweep, once (when its kernel is traced, or when
    nothing is to run)."""
    source, system = SpecCases(spec), spec.engine_system()

    def start() -> None:
        if started:
            return
        started["figures"] = pool.submit(_figure_libraries, spec)
        if spec.guard_samples:
            started["reference"] = pool.submit(
                guard.guard_reference,
                source,
                spec.base,
                spec.sim,
                system,
                samples=spec.guard_samples,
                seed=spec.seed,
            )
        started["trajectories"] = pool.submit(_compile_trajectories, spec)

    return start


def _executor(settings: SweepSettings, start: Callable[[], None]):
    """``(executor, Dask client or None)`` of the settings."""
    from ..sim import executors

    if settings.scheduler:
        client = executors.connect(settings.scheduler)
        start()
        return executors.Dask(client), client
    devices = list(settings.devices) if settings.devices else kernels.local_devices()
    return executors.Local(devices, lowered=start), None


def _close(client, scheduler: str | None) -> None:
    if client is not None:
        cluster = client.cluster
        client.close()
        if cluster is not None and scheduler.startswith("local:"):
            cluster.close()


def compute(p: Plan, settings: SweepSettings, background: ThreadPoolExecutor) -> Computed:
    """Run the plan's cases into its chunk store (nothing, for a kept table), each chunk's rows
    made into results rows and tallied as it finishes."""
    spec, out = p.spec, p.folder.out
    source = SpecCases(spec)
    started: dict = {}
    start = _background(spec, background, started)
    n_worst = max(WORST_SAVED, spec.worst_trajectories)
    sample = guard.guard_cases(spec.n_cases, spec.guard_samples, spec.seed)
    tally = Tally(spec.n_cases, n_worst, sample if spec.guard_samples else sample[:0])
    client = None
    try:  # the cluster, once started, is closed whatever happens
        executor, chunk = None, p.kept.info.chunk if p.kept is not None else settings.chunk
        if p.kept is None:  # (nothing to compute: no cluster to start)
            executor, client = _executor(settings, start)
            chunk = kernels.round_chunk(min(chunk, spec.n_cases), executor.n_devices)
        store = ChunkStore(out, spec.key, spec.n_cases, chunk, name=RESULTS_DIR, kept=not p.single)
        if settings.overwrite:
            store.clear()
        else:  # refused before anything is written
            store.check(settings.resume)
        (out / "spec.toml").write_text(spec.text)

        def rows(metrics: pd.DataFrame) -> pd.DataFrame:
            table = results_table(spec, source.take(metrics["case"].to_numpy()), metrics)
            tally.add(table)
            return table

        if p.kept is not None:
            info = p.kept.info
        else:
            info = _run_cases(spec, source, chunk, store, settings, executor, rows)
    finally:
        _close(client, settings.scheduler)
    start()  # (when every chunk was resumed)
    if p.kept is not None:
        return Computed(p.kept.results, info, None, tally, None, started)
    store.finish()
    results = Results(sorted(store.dir.glob("part-*.parquet")))
    joined = None
    if p.single:  # one file as well, written beside what follows (which reads the parts)
        joined = background.submit(results.write_joined, out / "results.parquet")
    else:
        (out / "results.parquet").unlink(missing_ok=True)  # a smaller earlier run's
    return Computed(results, info, store, tally, joined, started)


def _run_cases(spec, source, chunk, store, settings, executor, rows) -> engine.RunInfo:
    """Run the sweep's cases into ``store`` (with a progress bar)."""
    from tqdm import tqdm

    bar = tqdm(total=spec.n_cases, unit="case", unit_scale=True, disable=None if settings.progress else True)
    with bar:
        _, info = engine.run(
            source,
            spec.base,
            spec.sim,
            spec.engine_system(),
            chunk=chunk,
            store=store,
            resume=settings.resume,
            progress=bar.update,
            executor=executor,
            warn=_stderr_warning,
            finish=rows,
            collect=False,
        )
    return info


def finish(p: Plan, c: Computed, background: ThreadPoolExecutor, t0: float) -> Metadata:
    """Judge and write what the rows say: the accuracy guard, the figures, the worst cases and
    their trajectories, the summary, the metadata (last: with the table, it marks the sweep
    finished), then delete the chunks of a one-file table and what the earlier run left stale."""
    spec, out, tally = p.spec, p.folder.out, c.tally
    guarded = None
    if spec.guard_samples:
        guarded = guard.accuracy_guard(
            SpecCases(spec),
            spec.base,
            spec.sim,
            tally.rows if tally.complete else c.results.rows,
            spec.engine_system(),
            samples=spec.guard_samples,
            seed=spec.seed,
            rtol=0.0 if spec.accuracy else spec.guard_rtol,
            atol=spec.accuracy or spec.guard_atol,
            judged=POSITION_METRICS if spec.accuracy else (),
            reference=c.started["reference"].result(),
        )
    figures = background.submit(write_plots, spec, c.results, out)  # drawn beside what follows
    n_worst = max(WORST_SAVED, spec.worst_trajectories)
    worst = tally.worst.reset_index(drop=True) if tally.complete else worst_rows(c.results, n_worst)
    worst.to_parquet(out / "worst.parquet", index=False)
    trajectories = write_trajectories(spec, worst, out)
    status_counts, success_rate = tally.counts.result() if tally.complete else summary(c.results)
    diagnosis = stability_of(spec, c.results)
    figures = figures.result()
    if c.joined is not None:
        c.joined.result()
    info = c.info
    computed = info.n_cases - min(info.n_cases, info.chunks_resumed * info.chunk)
    meta = Metadata(
        name=spec.name,
        description=spec.description,
        n_cases=spec.n_cases,
        wall_s=time.perf_counter() - t0,
        compute_s=info.compute_s,
        traj_steps_per_s=computed * info.n_steps / info.compute_s if info.compute_s and computed else None,
        dtype=spec.sim.dtype,
        sim=spec.sim.to_dict(),
        n_steps=info.n_steps,
        dt_used=info.dt_used,
        step_from_accuracy=p.step,
        horizon=p.horizon,
        systems={label_name(c_): s.describe() for c_, s in spec.systems.items()},
        controllers=list(spec.system.controllers),
        plants=list(spec.system.plants),
        vehicle=vehicle_used(spec),
        base=spec.base,
        varying=[a.name for a in (*spec.grid, *spec.random)],
        devices=info.devices,
        chunk=info.chunk,
        n_chunks=info.n_chunks,
        chunks_resumed=info.chunks_resumed,
        results="results.parquet" if p.single else "results/",
        status_counts=status_counts,
        success_rate=success_rate,
        **success_interval(spec, success_rate),
        accuracy_guard=guarded,
        figures=figures,
        trajectories=trajectories["saved"],
        worst_trajectories=trajectories["worst"],
        spec_key=spec.key,
        asked_key=spec.asked_key,
        versions=versions(),
        table_run=p.kept.table_run if p.kept is not None else None,
        stability=diagnosis.to_dict(),
    )
    p.folder.write_metadata(meta.to_dict())
    if c.joined is not None:  # only now: the table and the metadata mark the finished sweep
        c.store.clear()
    p.folder.remove_stale(meta.to_dict())
    return meta


def save_cells(p: Plan, meta: Metadata, per_cell: int) -> Metadata:
    """Save the worst cases of every plotted cell as trajectories (:func:`auvjax.studies.explore.save`)
    after the finished sweep is written: an interruption here, or a failure, loses none of its
    results (a failure is warned of in one line; ``auvjax explore`` then re-simulates). What was
    saved is recorded in the metadata (``cell_trajectories``)."""
    out = p.folder.out
    try:  # (the table as written: a one-file table's chunks are gone)
        record = explore_mod.save(p.spec, Results.in_folder(out), out, per_cell, keep=p.kept is not None)
    except Exception as exc:  # noqa: BLE001 - the sweep's results are written: warn and go on
        (out / explore_mod.SAVED).unlink(missing_ok=True)  # (an earlier run's, now stale)
        first = (str(exc).splitlines() or [""])[0]
        _stderr_warning(
            f"the worst cases' trajectories per cell were not saved ({type(exc).__name__}: {first}); "
            "the sweep's results are; auvjax explore will re-simulate them"
        )
        return meta
    if record is None:
        return meta
    meta = replace(meta, cell_trajectories=record)
    p.folder.write_metadata(meta.to_dict())
    return meta


def stability_of(spec: Spec, results):
    """The stability diagnosis over every row of the table (:mod:`auvjax.studies.stability`): the
    columns it needs, read out of core; the verdict is recorded, the exit code kept (a map of
    where a loop fails is a result)."""
    from ..systems import inputs
    from . import stability

    have = set(results.columns)
    need = {"status", "settling_time", "peak_err", "peak_F_u", "peak_F_r", *spec.choices}
    need |= {n for n in inputs.COMMON.names if n in have}
    columns = [c for c in results.columns if c in need]
    table = pd.concat(list(results.batches(columns)), ignore_index=True)
    return stability.of_cases(table, spec.sim, spec.base, dict(spec.systems), decades=horizon_mod.DECADES)


# --- the library's entry point ------------------------------------------------------------------


def load_spec(spec: str | Path | Mapping[str, Any], max_cases: int = budget.MAX_CASES) -> Spec:
    """A validated spec from a TOML file's path, or from a dict of the same tables (its import
    paths are then looked up in the working directory)."""
    if isinstance(spec, Spec):
        return spec
    if isinstance(spec, Mapping):
        return spec_mod.parse(
            dict(spec), name=str(spec.get("name", "sweep")), base_dir=Path.cwd(), max_cases=max_cases
        )
    return spec_mod.load(spec, max_cases=max_cases)


@dataclass
class SweepResult:
    """A finished sweep: its results ``table`` (one row per case: ``case``, ``sample``, the inputs
    that vary, the metrics, ``status``, ``success``), the ``inputs`` every case shares (the spec's
    ``[base]``; every other input at its default), its ``metadata`` (``metadata.json``), its
    output ``folder`` and the ``spec`` as run (its step chosen)."""

    table: pd.DataFrame
    inputs: dict
    metadata: dict
    folder: Path
    spec: Spec


def sweep(
    spec: str | Path | Mapping[str, Any] | Spec,
    out: str | Path | None = None,
    *,
    resume: bool = False,
    overwrite: bool = False,
    devices: list | None = None,
    chunk: int = 16384,
    progress: bool = False,
    scheduler: str | None = None,
    per_cell: int = PER_CELL,
) -> SweepResult:
    """Run a sweep from Python as ``auvjax sweep`` does, and return its table.

    Args:
        spec: a TOML file's path, a dict of the same tables, or a loaded spec.
        out: the output folder (default: ``results/<name>``, as the command line's).
        resume, overwrite, chunk, progress, scheduler: as ``auvjax sweep``'s flags.
        per_cell: worst cases saved as trajectories per plotted cell and controller/plant, for
            ``auvjax explore`` (0: none).
        devices: the JAX devices to shard over (default: one per core on a CPU, as the command
            line's: :func:`~auvjax.sim.kernels.use_host_devices`, which warns when JAX has
            already started with fewer; every accelerator otherwise).
    """
    if devices is None and scheduler is None:
        devices = kernels.use_host_devices()
    s = load_spec(spec)
    settings = SweepSettings(resume, overwrite, None, chunk, progress, scheduler, per_cell)
    settings = settings.with_devices(devices)
    settings.validate(s)
    folder = Path("results") / s.name if out is None else Path(out)
    meta = run_sweep(s, folder, settings)
    for what in ("horizon", "accuracy_guard"):  # what the command line prints, as warnings
        found = meta.get(what)
        if found and found.get("warning"):
            warnings.warn(found["warning"], RuntimeWarning, stacklevel=2)
    ran = replace(s, sim=s.sim.replace(dt=meta["sim"]["dt"]))
    return SweepResult(Results.in_folder(folder).read(), dict(s.base), meta, folder, ran)
