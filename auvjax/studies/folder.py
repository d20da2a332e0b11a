"""A sweep's output folder: what an earlier run left there, whether a new run may write it, which
finished table a resume keeps, and what a finished run writes last.

What marks a finished sweep: its ``metadata.json`` with, beside it, its one-file table
``results.parquet`` (the chunks are deleted once both are written) or its dataset ``results/``
(whose chunk store's manifest says finished). An unfinished run leaves chunks under ``results/``
with their manifest; a resume reuses those that read back whole.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..sim.engine import RunInfo
from ..sim.integrate import METRIC_NAMES
from ..sim.store import SWITCHES, ChunkStore, Results, finished_refusal, write_atomically
from ..systems.schema import InvalidInput
from .spec import Spec

#: The folder of a sweep's chunks, and of its table when that is a dataset (``results/``).
RESULTS_DIR = "results"


def versions() -> dict[str, str]:
    """The versions of auvjax and what computes and stores its rows (recorded with every sweep)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("auvjax", "jax", "jaxlib", "numpy", "pandas", "pyarrow", "matplotlib"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


@dataclass(frozen=True)
class KeptTable:
    """A finished one-file table a resume keeps: the table, the run info to record, and how it was
    computed (the timings and versions of the run that computed it)."""

    results: Results
    info: RunInfo
    table_run: dict


class SweepFolder:
    """One sweep's output folder, as an earlier run left it (read once, when made)."""

    def __init__(self, out: str | Path):
        self.out = Path(out)
        self.earlier = self._earlier_run()

    @property
    def table(self) -> Path:
        return self.out / "results.parquet"

    def _earlier_run(self) -> dict | None:
        """The metadata of the sweep last finished here, if any (and readable)."""
        try:
            meta = json.loads((self.out / "metadata.json").read_text())
        except (OSError, ValueError):
            return None
        return meta if isinstance(meta, dict) and isinstance(meta.get("spec_key"), str) else None

    def _finished_table(self) -> dict | None:
        """The earlier run's metadata when it finished with a one-file table."""
        meta = self.earlier
        if (
            meta is None
            or meta.get("results") != "results.parquet"
            or not isinstance(meta.get("n_cases"), int)
        ):
            return None
        return meta if self.table.is_file() else None

    def _kept_candidate(self) -> dict | None:
        """The metadata of the finished one-file sweep a resume would keep: none when chunks lie
        beside it (its own, not yet deleted, or a later run's: they are resumed, and their manifest
        judges the spec)."""
        earlier = self._finished_table()
        return None if earlier is None or (self.out / RESULTS_DIR).exists() else earlier

    def refuse_earlier(self, n_cases: int) -> None:
        """Refuse a run (with neither resume nor overwrite) that would replace an earlier sweep's
        results or finished chunks.

        Raises:
            InvalidInput: naming what the folder holds and the parameters that proceed.
        """
        ChunkStore(self.out, "", n_cases, 0, name=RESULTS_DIR).check(resume=False)
        earlier = self._finished_table()
        if earlier is not None:
            raise InvalidInput(
                finished_refusal(self.table, earlier["n_cases"]), names=("resume", "overwrite", "out")
            )

    def earlier_step(self, spec: Spec) -> Spec:
        """``spec`` with the step its ``[sim] accuracy`` chose for the finished one-file sweep it
        resumes, when this auvjax computed that sweep: its table was computed at that step, so the
        pilot is not run again (the metadata records the earlier pilot's evidence). Unchanged
        otherwise: without an accuracy, without such a sweep (or with a later run's chunks beside
        it), or without a record of it.

        Raises:
            InvalidInput: the finished sweep is another spec's (before the pilot runs).
        """
        earlier = self._kept_candidate()
        if spec.accuracy is None or earlier is None or not isinstance(earlier.get("asked_key"), str):
            return spec
        if earlier["asked_key"] != spec.asked_key:
            raise self._another_sweep(earlier["asked_key"], spec.asked_key)
        chosen = earlier.get("step_from_accuracy")
        if _other_version(earlier) or not isinstance(chosen, dict) or not isinstance(chosen.get("dt"), float):
            return spec  # (recomputed, or not recorded: the pilot runs)
        return replace(spec, sim=spec.sim.replace(dt=chosen["dt"]), chosen=chosen)

    def _another_sweep(self, was: str, now: str) -> InvalidInput:
        """Why a resume is refused for a finished sweep of another spec."""
        return InvalidInput(
            f"{self.table} holds another sweep's results (spec key {was}, now {now}); {{resume}} needs the "
            "same spec; pass {overwrite} to replace them, or write elsewhere ({out})",
            "resume",
            names=("overwrite", "out"),
            spelled=SWITCHES,
        )

    def kept_table(self, spec: Spec, warn) -> KeptTable | None:
        """The finished one-file table a resume keeps, when it is this spec's, this auvjax's, and
        reads back whole with a row per case; None when there is none. One that does not is
        recomputed (``warn`` says why), never trusted.

        Raises:
            InvalidInput: the table is another spec's.
        """
        earlier = self._kept_candidate()
        if earlier is None:
            return None
        if earlier["spec_key"] != spec.key:
            raise self._another_sweep(earlier["spec_key"], spec.key)
        why = _unreadable(self.table, spec) or _other_version(earlier)
        if why:
            warn(f"{self.table} cannot be trusted ({why}); recomputing it")
            return None
        n_steps, dt, _ = spec.sim.steps

        def count(name: str, default: int) -> int:  # as the earlier run recorded it, when it did
            v = earlier.get(name)
            return v if isinstance(v, int) and v >= 1 else default

        devices = earlier.get("devices")
        n_chunks = count("n_chunks", 1)
        info = RunInfo(
            n_cases=spec.n_cases,
            n_chunks=n_chunks,
            chunks_resumed=n_chunks,
            chunk=count("chunk", spec.n_cases),
            devices=[str(d) for d in devices] if isinstance(devices, list) else [],
            n_steps=n_steps,
            dt_used=dt,
            compute_s=0.0,
        )
        return KeptTable(Results([self.table]), info, _table_run(earlier))

    def remove_stale(self, meta: dict) -> None:
        """Delete what the earlier run wrote and this one did not (a figure that its spec no
        longer draws), once this run's outputs are written; only files inside the folder."""
        root = self.out.resolve()
        for name in sorted(outputs(self.earlier) - outputs(meta)):
            path = (self.out / name).resolve()
            if path.is_relative_to(root) and path.is_file():
                path.unlink()

    def write_metadata(self, meta: dict) -> None:
        write_atomically(self.out / "metadata.json", json.dumps(meta, indent=2, default=float) + "\n")


def _table_run(earlier: dict) -> dict:
    """How a kept table was computed: its run's timings and versions (from that run, or carried
    over by a resume before this one)."""
    if isinstance(earlier.get("table_run"), dict):
        return earlier["table_run"]
    return {k: earlier.get(k) for k in ("wall_s", "compute_s", "traj_steps_per_s", "devices", "versions")}


def _unreadable(path: Path, spec: Spec) -> str | None:
    """Why a one-file table is not a whole results table of ``spec`` (every column its rows
    have, a row per case), or None."""
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several kinds for a damaged file
        return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    need = {
        "case",
        "sample",
        "status",
        "success",
        *METRIC_NAMES,
        *(a.name for a in (*spec.grid, *spec.random)),
    }
    missing = sorted(need - set(table.column_names))
    if missing:
        return f"it lacks the column(s) {', '.join(missing)}"
    n, cases = spec.n_cases, table.column("case").to_numpy()
    if len(cases) != n or not np.array_equal(cases, np.arange(n)):
        return f"it holds {table.num_rows:,} rows, not one for each of the {n:,} cases"
    return None


def _other_version(earlier: dict) -> str | None:
    """Why a kept table's run is not this auvjax's (its rows could differ), or None."""
    was = (earlier.get("versions") or {}).get("auvjax") if isinstance(earlier.get("versions"), dict) else None
    now = versions()["auvjax"]
    return None if was == now else f"it was computed by auvjax {was}, this is {now}"


def outputs(meta: dict | None) -> set[str]:
    """The figures (each a PNG and its CSV) and saved trajectories (CSVs under ``trajectories/``)
    a sweep's metadata names, relative to its folder: only names a sweep writes, whatever else a
    damaged or edited metadata holds (never its tables, spec or lock)."""

    def listed(key: str) -> list:
        v = (meta or {}).get(key)
        return v if isinstance(v, list) else []

    names = set()
    for f in listed("figures"):
        if isinstance(f, str) and "/" not in f and f.endswith(".png") and len(f) > 4:
            names |= {f, f[:-4] + ".csv"}
    saved = [
        *listed("trajectories"),
        *(w.get("csv") for w in listed("worst_trajectories") if isinstance(w, dict)),
    ]
    for t in saved:
        if isinstance(t, str) and t.startswith("trajectories/") and t.endswith(".csv") and t.count("/") == 1:
            names.add(t)
    return names
