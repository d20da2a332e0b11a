"""A run's cases -> the Systems they go to -> padded chunks, and a chunk's metrics -> rows.

A case is one row of inputs. A run simulates one System, or several: then the cases' text-valued
columns (``controller`` when controllers are compared, and any other choice a spec makes per case)
say which, a mapping from their values (one column: its value; several: the tuple of their values,
in column order) to Systems. Every System takes the numeric inputs its schema knows. Each chunk
holds the cases of one System, padded to one size so that one compilation serves a run.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np
import pandas as pd

from ..systems.base import System
from ..systems.references import Reference
from ..systems.schema import InvalidInput
from .integrate import METRIC_NAMES, STATUS, Metrics
from .kernels import round_chunk


def pad_rows(a, size: int) -> np.ndarray:
    """``a`` (rows on its first axis) padded to ``size`` rows with copies of its last row: a
    batch of one shape, one compilation (the copies' results are dropped, or equal a real row's)."""
    a = np.asarray(a)
    return np.pad(a, [(0, size - len(a))] + [(0, 0)] * (a.ndim - 1), mode="edge")


def text_columns(table: pd.DataFrame) -> tuple[str, ...]:
    """The columns of a cases table that choose a System (text-valued), in table order."""
    return tuple(
        c for c in table if pd.api.types.is_object_dtype(table[c]) or pd.api.types.is_string_dtype(table[c])
    )


def row_labels(table: pd.DataFrame, columns: tuple[str, ...]) -> np.ndarray | None:
    """Per row, the label of its System: the value of its one text column, or the tuple of its
    text columns' values; None without text columns."""
    if not columns:
        return None
    if len(columns) == 1:
        return table[columns[0]].to_numpy(object)
    out = np.empty(len(table), object)
    out[:] = list(zip(*(table[c].to_numpy(object) for c in columns), strict=True))
    return out


class FrameCases:
    """Cases held in a table, for :func:`auvjax.sim.engine.run`: one row per case, one column per
    input that varies, and the text-valued columns that choose each case's System when several
    run. Sweeps pass a source that computes the cases of any rows on demand instead
    (:class:`auvjax.studies.spec.SpecCases`), with the same methods."""

    def __init__(self, table: pd.DataFrame, draw_ids: np.ndarray | None = None):
        self._table = table
        self.n = len(table)
        self.choices = text_columns(table)
        self.names = tuple(c for c in table if c not in self.choices)
        self._arrays = {c: table[c].to_numpy() for c in self.names}
        self._labels = row_labels(table, self.choices)
        self._ids = None if draw_ids is None else np.asarray(draw_ids)
        self._rows: dict = {}
        if self._labels is not None:
            codes, uniques = pd.factorize(pd.Series(self._labels, dtype=object))
            self._rows = {u: np.flatnonzero(codes == i) for i, u in enumerate(uniques)}

    @property
    def labels(self) -> np.ndarray | None:
        """Every row's label (None when one System runs)."""
        return self._labels

    def group_rows(self, label) -> np.ndarray | slice:
        if self._labels is None:
            return slice(0, self.n)
        return self._rows.get(label, np.zeros(0, np.int64))

    def count(self, label) -> int:
        rows = self.group_rows(label)
        return self.n if isinstance(rows, slice) else len(rows)

    def rows(self, label, start: int, stop: int) -> np.ndarray:
        """The case indices (ascending) of the ``start``-th to ``stop``-th cases of ``label``."""
        rows = self.group_rows(label)
        return np.arange(start, stop) if isinstance(rows, slice) else rows[start:stop]

    def columns(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        contiguous = len(rows) and rows[-1] - rows[0] == len(rows) - 1
        pick = slice(int(rows[0]), int(rows[-1]) + 1) if contiguous else rows
        return {c: np.asarray(a[pick], np.float64) for c, a in self._arrays.items()}

    def draw_ids(self, rows: np.ndarray) -> np.ndarray:
        return rows if self._ids is None else self._ids[rows]

    def take(self, rows) -> pd.DataFrame:
        return self._table.iloc[np.asarray(rows)].reset_index(drop=True)

    def summary(self, label) -> dict[str, np.ndarray]:
        """Every value a group's inputs take (what validation and ``specialise`` look at)."""
        pick = self.group_rows(label)
        return {c: a[pick] for c, a in self._arrays.items()}


@dataclass(frozen=True)
class Group:
    """The cases of one System in a run."""

    system: System
    label: Any  # its cases' label (None when one System runs)
    n: int  # how many cases
    inputs: tuple[str, ...]  # the inputs it takes


def _mapping(cases, system: System | Mapping[Any, System]) -> tuple[dict, np.ndarray | None]:
    """The Systems of a run by label, and every row's label (None when one System runs)."""
    choices = ", ".join(getattr(cases, "choices", ())) or "text-valued"
    if isinstance(system, System):
        if cases.labels is not None:
            raise InvalidInput(
                f"the cases' {choices} column(s) choose among several Systems: give a mapping from "
                "their values to Systems"
            )
        return {system.name: system}, None
    if cases.labels is None:
        raise InvalidInput("several Systems need a text-valued column (e.g. 'controller') naming each case's")
    mapping = dict(system)
    unknown = sorted({v for v in cases.labels if v not in mapping}, key=str)
    if unknown:
        known = ", ".join(str(k) for k in mapping)
        raise InvalidInput(f"{choices} {unknown[0]!r} has no System; known: {known}")
    return mapping, cases.labels


def groups(cases, base: Mapping[str, Any], system: System | Mapping[Any, System]) -> list[Group]:
    """Split a run by System and validate every input against the schema of each System it goes to.

    An input must be known to at least one System of the run; each System takes the inputs it
    knows (``k1`` goes to the paper's law, ``Delta`` to ILOS). ``cases``: a table or a case source.
    """
    cases = cases if hasattr(cases, "summary") else FrameCases(cases)
    names = [*base, *(n for n in cases.names if n not in base)]
    mapping, labels = _mapping(cases, system)
    for name in names:
        if not any(name in s.schema for s in mapping.values()):
            allowed = sorted({n for s in mapping.values() for n in s.schema.names})
            raise InvalidInput(f"unknown input {name!r}; allowed: {', '.join(allowed)}")
    out = []
    for label, s in mapping.items():
        label = None if labels is None else label
        n = cases.count(label)
        if not n and labels is not None:
            continue
        summary = cases.summary(label)
        mine = {n: summary.get(n, base.get(n)) for n in names if n in s.schema}
        s.schema.validate(mine)
        s.validate(mine)
        out.append(Group(s.specialise(mine), label, n, tuple(mine)))
    return out


def plan(parts: list[Group], chunk: int, n_devices: int) -> list[tuple[int, Group, int, int, int]]:
    """``(chunk index, group, first, stop, padded size)`` of every chunk of a run, in order: the
    chunk holds the ``first``-th to ``stop``-th cases of its group."""
    out = []
    for g in parts:
        size = round_chunk(min(chunk, g.n), n_devices)
        for start in range(0, g.n, size):
            out.append((len(out), g, start, min(start + size, g.n), size))
    return out


def metrics_frame(m: Metrics, n: int) -> pd.DataFrame:
    """The first ``n`` rows of a chunk's metrics as a table with ``status`` strings and ``success``.

    ``success``: status ok and the position error below the tolerance over the whole tail window
    (a finite ``settling_time``; equivalently ``tail_pos_err < settle_tol``). A metric the
    System does not have (``None``: the gauges of a 3-DOF plant, the path metrics of a reference
    that is not a path) is NaN.
    """
    host = jax.device_get(m)
    absent = np.full(n, np.nan)
    out = {
        name: absent.copy() if (a := getattr(host, name)) is None else np.asarray(a)[:n].astype(np.float64)
        for name in METRIC_NAMES
    }
    codes = np.asarray(host.status)[:n]
    out["status"] = np.asarray(STATUS, dtype=object)[codes]
    out["success"] = (codes == 0) & np.isfinite(out["settling_time"])
    return pd.DataFrame(out)


@dataclass
class Chunk:
    """One compiled call's worth of cases: padded inputs, the case index of every row."""

    index: int
    system: System
    columns: dict
    case_ids: np.ndarray  # padded to the chunk size with the last case repeated
    n_valid: int
    draw_ids: np.ndarray  # the keys of the rows' random draws (padded alike)

    @property
    def size(self) -> int:
        return len(self.case_ids)

    def rows(self, m: Metrics) -> pd.DataFrame:
        df = metrics_frame(m, self.n_valid)
        df.insert(0, "case", self.case_ids[: self.n_valid].astype(np.int64))
        return df


def chunk_of(cases, base: Mapping[str, Any], item) -> Chunk:
    """The padded inputs of one planned chunk (edge values repeat the last case)."""
    i, g, start, stop, size = item
    idx = cases.rows(g.label, start, stop)
    arrays = cases.columns(idx)
    cols = {n: base[n] for n in g.inputs if n in base and n not in arrays}
    for n in g.inputs:
        if n in arrays:
            cols[n] = pad_rows(np.asarray(arrays[n], np.float64), size)
    if not any(np.ndim(v) for v in cols.values()) and isinstance(
        getattr(g.system, "reference", None), Reference
    ):
        # every input shared (a run of one case): a path is still built per case, along the axis
        # the chunk is sharded on, which a column per case gives it (scalars are replicated)
        name = next(iter(cols), "u_d")
        cols[name] = np.full(size, cols.get(name, g.system.schema.default(name)), np.float64)
    return Chunk(i, g.system, cols, pad_rows(idx, size), len(idx), pad_rows(cases.draw_ids(idx), size))
