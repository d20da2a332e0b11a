"""A sweep's results table: each case's inputs beside its metrics (:func:`results_table`), the
bound of Theorem 1 for the paper's law's cases, and what the end of a sweep needs of all its rows
(the worst cases, the status counts, the success rate and what it licenses), gathered as chunks
finish or read out of core."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..sim.store import Results
from ..systems import inputs as inputs_mod
from ..systems import theorem, yang_li
from . import confidence
from .spec import Spec

#: How many worst cases a sweep keeps (``worst.parquet``, in rank order) and a report lists.
WORST_SAVED = 20
#: Confidence of the intervals in a sweep's figures and summary.
CI_LEVEL = 0.95


def worst_cases(results: pd.DataFrame, n: int = WORST_SAVED) -> pd.DataFrame:
    """Cases that are not ok first, then by the largest tail position error (ties: the lowest case
    index first, so that the worst of a table read in batches are those of the whole)."""
    not_ok = results["status"] != "ok"
    # not ok first, then ok, then a missing status (a hand-made table's), as a pandas sort ranks them
    rank = np.where(not_ok.isna().to_numpy(), 2, np.where(not_ok.fillna(False).to_numpy(bool), 0, 1))
    tail = results["tail_pos_err"].to_numpy(np.float64)
    # lexsort sorts by its last key first, stably; a NaN tail sorts last, as a pandas sort puts it
    order = np.lexsort((results["case"].to_numpy(), -tail, rank))
    return results.iloc[order[:n]].copy()  # a copy: a slice keeps its whole table alive


def results_table(spec: Spec, cases_df: pd.DataFrame, metrics: pd.DataFrame) -> pd.DataFrame:
    """One row per case: ``case``, ``sample`` (its draw at its grid point), every input that
    varies (and an input its System derives from them, such as the paper's ``k2`` tied to a
    varying ``k1`` or mass), every metric, ``status`` and ``success``. When Systems are compared,
    an input a row's System does not take is NaN in that row."""
    inputs = cases_df.reset_index(drop=True).copy()
    numeric = [c for c in inputs if c not in spec.choices]
    for label, system in spec.systems.items():
        mine = spec.of(inputs, [label])
        if not mine.any():
            continue
        cols = {**spec.base, **{c: inputs[c].to_numpy()[mine] for c in numeric if c in system.schema}}
        for name, value in system.derived(cols).items():
            if np.ndim(value) and name not in inputs:  # (derived from inputs that vary)
                inputs[name] = np.nan
            if name in inputs:
                inputs.loc[mine, name] = np.broadcast_to(np.asarray(value, float), int(mine.sum()))
    if spec.compared:
        for c in inputs:
            if c not in spec.choices:
                inputs[c] = inputs[c].where(spec.taking(inputs, c))
    case = metrics["case"].to_numpy()
    head = pd.DataFrame({"case": case, "sample": case % spec.samples})
    return pd.concat([head, inputs, metrics.drop(columns="case").reset_index(drop=True)], axis=1)


def _paper_law(spec: Spec, cases: pd.DataFrame):
    """The rows of ``cases`` that run the paper's law, and their inputs, gains and vehicle (spec
    base and case columns); None when no row does."""
    if yang_li.NAME not in spec.systems:
        return None
    schema = spec.systems[yang_li.NAME].schema
    rows = spec.of(cases, [yang_li.NAME])
    sub = cases[rows]
    if not len(sub):
        return None
    cols = {
        **{k: v for k, v in spec.base.items() if k in schema},
        **{c: sub[c].to_numpy() for c in sub if c in schema},
    }
    vehicle = inputs_mod.vehicle(cols)
    g = yang_li.CONTROLLER.gain_values(cols, vehicle, np)
    return rows, cols, yang_li.Gains(g["k1"], g["k2"], g["k3"], g["k4"]), vehicle


def nominal_bound(spec: Spec, results: pd.DataFrame) -> np.ndarray:
    """Per case: the nominal theorem's Lyapunov bound for the case's gains, ``r_d``, ``V_C`` and
    vehicle (stressors are not in the bound); NaN for cases of other controllers."""
    out = np.full(len(results), np.nan)
    law = _paper_law(spec, results)
    if law is None:
        return out
    rows, cols, gains, vehicle = law
    bound = theorem.lyapunov_bound(
        gains, inputs_mod.value(cols, "r_d"), inputs_mod.value(cols, "V_C"), vehicle
    )
    out[rows] = np.broadcast_to(bound, int(rows.sum()))
    return out


#: Slack [m] above the nominal Lyapunov bound before a case counts as exceeding it.
BOUND_SLACK = 0.01


def exceeds_nominal_bound(spec: Spec, results: pd.DataFrame) -> pd.Series:
    """Per case: is the simulated ultimate bound above the nominal theorem's Lyapunov bound by
    more than :data:`BOUND_SLACK`? 1 cm of slack keeps what is left of a slow transient (the
    bound is 0 without current) out; False for cases of controllers the theorem is not about."""
    bound = nominal_bound(spec, results)
    with np.errstate(invalid="ignore"):
        over = results["tail_pos_err"].to_numpy() > bound + BOUND_SLACK
    return pd.Series(over & np.isfinite(bound), index=results.index)


def worst_rows(results: Results, n: int, rows: int = 1 << 18) -> pd.DataFrame:
    """The ``n`` worst cases (:func:`worst_cases`), read out of core."""
    best = None
    for b in results.batches(["case", "status", "tail_pos_err"], rows):  # merged as they come
        best = _worst_of(best, b, n)
    return results.rows(best["case"].to_numpy())


def _worst_of(best: pd.DataFrame | None, batch: pd.DataFrame, n: int) -> pd.DataFrame:
    """The ``n`` worst of the ``best`` so far and a batch (the worst of each part are the whole's)."""
    b = worst_cases(batch, n)
    return b if best is None else worst_cases(pd.concat([best, b], ignore_index=True), n)


class _Summary:
    """Status counts and success rate, batch by batch."""

    def __init__(self):
        self.counts: pd.Series | None = None
        self.success = self.n = 0

    def add(self, b: pd.DataFrame) -> None:
        c = b["status"].value_counts()
        self.counts = c if self.counts is None else self.counts.add(c, fill_value=0)
        self.success += int(b["success"].sum())
        self.n += len(b)

    def result(self) -> tuple[dict[str, int], float]:
        counts = self.counts
        counts = counts.sort_values(ascending=False, kind="stable") if counts is not None else pd.Series()
        return {k: int(v) for k, v in counts.items()}, self.success / self.n if self.n else float("nan")


def summary(results: Results, rows: int = 1 << 18) -> tuple[dict[str, int], float]:
    """Status counts and the success rate of the table, read out of core."""
    s = _Summary()
    for b in results.batches(["status", "success"], rows):
        s.add(b)
    return s.result()


class Tally:
    """What the end of a sweep needs of all its rows, gathered from each chunk as it finishes
    instead of reading the table back: the ``n`` worst rows (:func:`worst_rows`), the status
    counts and success rate (:func:`summary`) and the rows of the accuracy guard's sample. Valid
    when it has seen every case (:attr:`complete`); a resumed sweep's reused chunks are not
    seen, and it reads the table as before."""

    def __init__(self, n_cases: int, n_worst: int, sample: np.ndarray):
        self.n_cases, self.n_worst, self.sample = n_cases, n_worst, sample
        self.worst: pd.DataFrame | None = None
        self.counts = _Summary()
        self.kept: list[pd.DataFrame] = []

    def add(self, rows: pd.DataFrame) -> None:
        self.worst = _worst_of(self.worst, rows, self.n_worst)
        self.counts.add(rows)
        if len(self.sample):
            self.kept.append(rows[rows["case"].isin(self.sample)])

    @property
    def complete(self) -> bool:
        return self.counts.n == self.n_cases

    def rows(self, cases) -> pd.DataFrame:
        """The guard sample's rows of the given cases, in the order given."""
        kept = pd.concat(self.kept).set_index("case", drop=False)
        return kept.loc[np.asarray(cases, np.int64)].reset_index(drop=True)


def success_interval(spec: Spec, rate: float) -> dict:
    """What the sweep's overall success rate licenses: without a varying ``[grid]`` its cases are
    i.i.d. draws of the ``[random]`` inputs and the rate gets its exact 95% (Clopper-Pearson)
    interval; with one it is an average over the grid's design, not a sample, and gets none (the
    figures' cells carry theirs)."""
    if _grid_varies(spec) or not np.isfinite(rate):
        return {"success_rate_ci": None, "success_rate_is": "an average over the [grid] design (no interval)"}
    n = spec.n_cases
    low, high = confidence.interval(round(rate * n), n, CI_LEVEL)
    return {
        "success_rate_ci": [low, high],
        "success_rate_is": f"a proportion of {n:,} i.i.d. cases; {CI_LEVEL:.0%} exact interval",
    }


def _grid_varies(spec: Spec) -> bool:
    """A varying ``[grid]``: the cases are a design, not an i.i.d. sample."""
    return any(len(a.values) > 1 for a in spec.grid)
