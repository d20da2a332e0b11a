"""The trajectory of any case of a sweep, stressors included: re-run with the sweep's own System,
step and dtype, saved, and drawn like the paper's Figures 3-6."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from ..sim import engine, kernels
from ..sim.integrate import Trajectory
from .paper import timeseries
from .spec import CONTROLLER, Spec, SpecCases
from .step import choose_step


def every_for(spec: Spec, every: int | None = None) -> int:
    """The saving stride: ``every`` (or the spec's ``traj_every``) if it divides the steps, else 1."""
    n = spec.sim.steps[0]
    k = every or spec.traj_every
    return k if n % k == 0 else 1


def _case_columns(spec: Spec, system, cases_df: pd.DataFrame) -> dict:
    cols = {n: v for n, v in spec.base.items() if n in system.schema}
    cols.update({c: cases_df[c].to_numpy() for c in cases_df if c in system.schema})
    return cols


def run_cases(spec: Spec, ids: Iterable[int], every: int | None = None):
    """``{case: time series}`` of the given cases (columns of :data:`auvjax.studies.paper.COLUMNS`).

    Each case runs with its own controller's System at the sweep's step and dtype, with its draw
    index as the key of its random draws: the trajectory its row's metrics were reduced from.
    """
    out = {}
    for system, columns, keys, cases in _batches(spec, ids):
        traj = kernels.simulate(system, columns, spec.sim, save_every=every_for(spec, every), draw_ids=keys)
        for j, c in enumerate(cases):
            out[int(c)] = timeseries(pick(traj, j))
    return out


def compile_cases(spec: Spec, ids: Iterable[int], every: int | None = None) -> None:
    """Compile what :func:`run_cases` runs for these cases without running it: a later call for as
    many cases of each controller, with the same inputs varying, starts at once."""
    for system, columns, keys, _ in _batches(spec, ids):
        kernels.compile_simulate(system, columns, spec.sim, save_every=every_for(spec, every), draw_ids=keys)


def _batches(spec: Spec, ids: Iterable[int]):
    """Per System of the cases: ``(System, the cases' inputs, their draw keys, their indices)``."""
    source = SpecCases(spec)
    ids = np.asarray(sorted(set(int(i) for i in ids)), dtype=np.int64)
    if not len(ids):
        return
    if ids.min() < 0 or ids.max() >= source.n:
        from ..systems.schema import InvalidInput

        bad = ids[(ids < 0) | (ids >= source.n)][0]
        raise InvalidInput(f"{{case}} must be a case index in [0, {source.n}), got {bad}", "case")
    rows = source.take(ids)
    keys = source.draw_ids(ids)
    for label, system in spec.systems.items():
        mine = spec.of(rows, [label])
        if mine.any():
            yield system, _case_columns(spec, system, rows[mine]), keys[mine], ids[mine]


def pick(traj: Trajectory, j: int) -> Trajectory:
    """Case ``j`` of a batch of saved trajectories."""
    parts = (traj.y, traj.controls, traj.extras)
    return Trajectory(traj.t, *jax.tree.map(lambda a: np.asarray(a)[:, j], parts))


def check_request(spec: Spec, case: int, every: int | None = None) -> None:
    """Refuse a case that is not one of the spec's, or a saving stride below 1."""
    from ..systems.schema import InvalidInput

    if every is not None and every < 1:
        raise InvalidInput(f"{{every}} must be >= 1, got {every}", "every")
    if not 0 <= case < spec.n_cases:
        raise InvalidInput(f"{{case}} must be a case index in [0, {spec.n_cases}), got {case}", "case")


def write(spec: Spec, case: int, out: Path, every: int | None = None) -> dict:
    """Re-run one case; write ``timeseries.csv``, ``case.json`` (its inputs, its metrics from the
    engine) and the paper-style figures (at the sweep's step: an ``accuracy`` chooses it again, the
    same way). Returns the case's record."""
    spec, _ = choose_step(spec)
    df = run_cases(spec, [case], every)[case]
    source = SpecCases(spec)
    row = source.take([case])
    system = spec.engine_system()
    base = spec.base
    table, _ = engine.run(row, base, spec.sim, system, draw_ids=source.draw_ids([case]))
    labels = spec.labels(row)
    label = labels[0] if labels is not None else next(iter(spec.systems))
    given = {**base, **row.drop(columns=list(spec.choices)).iloc[0]}
    inputs = {k: float(v) for k, v in given.items() if k in spec.systems[label].schema}
    controller = str(row[CONTROLLER].iloc[0]) if CONTROLLER in row else spec.system.controllers[0]
    plant = str(row["plant"].iloc[0]) if "plant" in row else spec.system.plants[0]
    metrics = {
        k: (v.item() if hasattr(v, "item") else v) for k, v in table.drop(columns="case").iloc[0].items()
    }
    record = {
        "spec": spec.name,
        "case": case,
        "controller": controller,
        "plant": plant,
        "system": spec.systems[label].name,
        "inputs": inputs,
        "sim": {
            "t_final": spec.sim.t_final,
            "dt": spec.sim.steps[1],
            "dtype": spec.sim.dtype,
            "seed": spec.seed,
        },
        "metrics": metrics,
    }
    out.mkdir(parents=True, exist_ok=True)
    df.to_csv(out / "timeseries.csv", index=False, float_format="%.9g")
    (out / "case.json").write_text(json.dumps(record, indent=2, default=float) + "\n")
    from ..viz import plots  # matplotlib: imported where figures are drawn

    name = f"{spec.name} case {case} ({spec.systems[label].name})"
    current = (float(given.get("V_C", 0.0)), float(given.get("beta_C", 0.0)))
    fname, six_dof, needs = plots.SIX_DOF_FIGURE
    actuated = set(needs) <= set(df.columns)
    titles = dict(plots.FIGURE_TITLES)
    if actuated:  # (a 6-DOF plant: F_u, F_r are the 3-DOF law's, before the allocation and its limits)
        titles["fig6_controls.png"] = "F_u, F_r the law asked for, before the allocation and its limits"
    for name_, plot in plots.PAPER_FIGURES.items():
        extra = {"current": current} if plot is plots.trajectory else {}
        fig, _ = plot(df, title=f"{name}: {titles[name_]}", **extra)
        plots.save(fig, out / name_)
    plot = six_dof
    if actuated:
        fig, _ = plot(df, title=f"{name}: depth, attitude and actuators")
        plots.save(fig, out / fname)
    return record
