"""The accuracy guard: re-run a random sample of a run's cases in float64 at half the step and say
whether the step or the precision moved its metrics (and, for a saturated loop, which cases no
step resolves)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from ..sim import engine
from ..sim.cases import FrameCases
from ..sim.config import SimConfig
from ..sim.executors import Local
from ..sim.kernels import local_devices
from ..systems import disturbance
from ..systems.base import System

GUARDED = ("final_pos_err", "tail_pos_err", "tail_err", "peak_F_u", "peak_F_r", "iae_pos", "energy")


def accuracy_guard(
    cases: pd.DataFrame,
    base: Mapping[str, Any],
    sim: SimConfig,
    table: pd.DataFrame,
    system: System | Mapping[str, System],
    *,
    samples: int = 64,
    seed: int = 0,
    rtol: float = 1e-2,
    atol: float = 1e-3,
    draw_ids: np.ndarray | None = None,
    judged: tuple[str, ...] = (),
    reference: pd.DataFrame | None = None,
) -> dict:
    """Re-run a random sample of cases and say whether the step or the precision is at fault.

    The sample is re-run in float64 at the run's own step (the **precision**'s effect: the run
    against it; skipped for a float64 run) and at half the step (the **step**'s effect: float64 at
    ``dt`` against ``dt/2``); a change of a judged metric beyond ``atol + rtol |value|`` warns, and
    the warning names which of the two moved it and what to do. Two kinds of loop are handled
    apart:

    - a **non-smooth** loop (saturation can engage) costs RK4 its order: the sample is re-run at
      ``dt/4`` too, the observed order on the tail position error is reported, and cases whose
      change does not shrink with the step (a saturated loop near a switching boundary lands on
      another orbit at every halving) are reported as step-sensitive and judged apart: no step
      resolves them;
    - with a **per-step random drive** (measurement noise, a Gauss-Markov current) halving the step
      draws another realisation, so the step's effect is reported, not judged.

    ``cases``: a table or a case source; ``table``: the run's rows, or a function of case indices
    that returns theirs (a sweep reads them from its store). ``draw_ids``: as in
    :func:`auvjax.sim.engine.run`, so the
    sampled cases keep their random draws; ``judged``: the metrics whose changes warn (default: all
    of :data:`GUARDED`; a sweep whose step was chosen from an accuracy judges the position errors);
    ``reference``: the sample's float64 rows at ``dt/2`` if already computed
    (:func:`guard_reference`, with the same arguments), else computed here.

    Returns:
        ``{"samples", "dt", "dt_ref", "max_abs_change": {metric: x}, "max_rel_change", "exceeds",
        "status_changes"`` (the run against float64 at ``dt/2``: both effects together),
        ``"precision": {"max_abs_change", "max_rel_change", "exceeds", "status_changes"}`` (None
        for a float64 run), ``"step": {...}`` (the same), ``"nonsmooth", "observed_order",
        "step_sensitive_cases", "stochastic_drive", "warning": str | None}``.
    """
    _check_tolerances(rtol, atol)
    idx, sub, keys = _guard_sample(cases, samples, seed, draw_ids)
    h = sim.steps[1]
    judged = tuple(judged or GUARDED)

    def rerun(dt: float) -> pd.DataFrame:
        return _rerun(sub, keys, base, sim, system, dt)

    def compare(a: pd.DataFrame, b: pd.DataFrame, rows: np.ndarray) -> dict:
        return _compare(a, b, rows, judged, atol, rtol)

    got = table(idx) if callable(table) else table.iloc[idx].reset_index(drop=True)
    half = rerun(h / 2) if reference is None else reference
    every = np.ones(len(idx), bool)
    sensitive, order = ~every, None
    total = compare(got, half, every)
    feats = disturbance.features({**base, **{c: sub[c].to_numpy() for c in sub.columns}})
    precision = step = None
    if _fails(total):  # which is at fault? (a run that agrees with the reference needs no split)
        same = rerun(h) if sim.dtype != "float64" else got
        precision = compare(got, same, every) if sim.dtype != "float64" else None
        step = compare(same, half, every)
        if feats.saturation and _fails(step) and not feats.stochastic:
            sensitive, order = step_sensitivity(same, half, rerun(h / 4), judged, atol, rtol)
            step = compare(same, half, ~sensitive)
            total = compare(got, half, ~sensitive)
        if feats.stochastic:  # halving the step draws another realisation: not an integration error
            step["exceeds"], step["status_changes"] = [], 0
            keep_p = precision or {"exceeds": [], "status_changes": 0}
            total["exceeds"], total["status_changes"] = keep_p["exceeds"], keep_p["status_changes"]
    report = {
        "samples": len(idx),
        "dt": h,
        "dt_ref": h / 2,
        "dtype_ref": "float64",
        "rtol": rtol,
        "atol": atol,
        **total,
        "judged": list(judged),
        "precision": precision,
        "step": step,
        "nonsmooth": bool(feats.saturation),
        "observed_order": order,
        "step_sensitive_cases": [int(c) for c in idx[sensitive]],
        "stochastic_drive": bool(feats.stochastic),
    }
    report["warning"] = guard_warning(report)
    return report


def _check_tolerances(rtol: float, atol: float) -> None:
    """Refuse a tolerance that judges nothing or everything: ``rtol >= 0``, ``atol > 0``, finite."""
    from ..systems.schema import InvalidInput

    if not (np.isfinite(rtol) and rtol >= 0):
        raise InvalidInput(f"{{rtol}} must be a finite number >= 0, got {rtol!r}", "rtol")
    if not (np.isfinite(atol) and atol > 0):
        raise InvalidInput(f"{{atol}} must be a finite number > 0, got {atol!r}", "atol")


def _compare(a: pd.DataFrame, b: pd.DataFrame, rows: np.ndarray, judged, atol: float, rtol: float) -> dict:
    """How far two runs of the same cases apart (on the ``rows`` that are ok in both): per metric
    the largest absolute and relative change, which ``judged`` metrics move beyond
    ``atol + rtol |value|``, and how many statuses changed."""
    ok = ((a["status"] == "ok") & (b["status"] == "ok")).to_numpy() & rows
    out = {"max_abs_change": {}, "max_rel_change": {}, "exceeds": []}
    for name in (*GUARDED, "settling_time"):
        x, y = a[name].to_numpy()[ok], b[name].to_numpy()[ok]
        finite = np.isfinite(x) & np.isfinite(y)
        diff, y = np.abs(x[finite] - y[finite]), y[finite]
        out["max_abs_change"][name] = float(diff.max()) if diff.size else 0.0
        out["max_rel_change"][name] = float((diff / np.maximum(np.abs(y), atol)).max()) if diff.size else 0.0
        if name in judged and np.any(diff > atol + rtol * np.abs(y)):
            out["exceeds"].append(name)
    out["status_changes"] = int(((a["status"] != b["status"]).to_numpy() & rows).sum())
    return out


def _fails(effect: dict | None) -> bool:
    return bool(effect and (effect["exceeds"] or effect["status_changes"]))


def guard_cases(n: int, samples: int, seed: int) -> np.ndarray:
    """The case indices, sorted, of the accuracy guard's random sample of ``n`` cases (a sweep
    keeps their rows as its chunks finish)."""
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=min(samples, n), replace=False))


def _guard_sample(cases, samples: int, seed: int, draw_ids=None):
    """``(case indices, their inputs, their draw keys)`` of the accuracy guard's random sample."""
    source = cases if hasattr(cases, "summary") else FrameCases(cases, draw_ids)
    idx = guard_cases(source.n, samples, seed)
    return idx, source.take(idx), source.draw_ids(idx)


def _rerun(sub: pd.DataFrame, keys, base, sim: SimConfig, system, dt: float) -> pd.DataFrame:
    """The guard's sample in float64 at step ``dt``, on one device."""
    cfg = sim.replace(dtype="float64", dt=dt)
    once = Local(local_devices()[:1], light=True)  # compiled light: a sample, run once
    return engine.run(sub, base, cfg, system, chunk=len(sub), executor=once, draw_ids=keys)[0]


def guard_reference(
    cases,
    base: Mapping[str, Any],
    sim: SimConfig,
    system: System | Mapping[str, System],
    *,
    samples: int = 64,
    seed: int = 0,
    draw_ids: np.ndarray | None = None,
) -> pd.DataFrame:
    """The :func:`accuracy_guard`'s reference: its sample re-run in float64 at half the step. It
    needs nothing of the run it judges, so a sweep computes it while its own cases run."""
    _, sub, keys = _guard_sample(cases, samples, seed, draw_ids)
    return _rerun(sub, keys, base, sim, system, sim.steps[1] / 2)


def step_sensitivity(
    same: pd.DataFrame, half: pd.DataFrame, quarter: pd.DataFrame, judged, atol: float, rtol: float
) -> tuple[np.ndarray, float | None]:
    """Cases whose outcome does not converge with the step, and the observed order of the others.

    ``same``, ``half``, ``quarter``: the same cases at ``dt``, ``dt/2``, ``dt/4``. A case is
    step-sensitive when one of the ``judged`` position errors (``final_pos_err``, ``tail_pos_err``,
    ``tail_err``: where the case ends up; sampled peaks and integrals of saturated inputs converge
    erratically and are left out) changes by more than ``atol + rtol |value|``
    from ``dt/2`` to ``dt/4`` and by at least 0.8 times its change from ``dt`` to ``dt/2`` (it does
    not shrink: the orbit it lands on changes with the step), or its status changes. The observed
    order is ``log2`` of the ratio of the two changes of ``tail_pos_err`` summed over the other
    cases (4 for RK4 on a smooth loop; None when neither changes)."""
    ok = ((same["status"] == "ok") & (half["status"] == "ok") & (quarter["status"] == "ok")).to_numpy()
    sensitive = (half["status"] != quarter["status"]).to_numpy() | (
        same["status"] != half["status"]
    ).to_numpy()
    where = [m for m in ("final_pos_err", "tail_pos_err", "tail_err") if m in judged] or ["tail_pos_err"]
    with np.errstate(invalid="ignore"):
        for name in where:
            d1 = np.abs(same[name] - half[name]).to_numpy()
            d2 = np.abs(half[name] - quarter[name]).to_numpy()
            sensitive |= ok & (d2 > atol + rtol * np.abs(quarter[name].to_numpy())) & (d2 >= 0.8 * d1)
    keep = ok & ~sensitive
    d1 = np.abs(same["tail_pos_err"] - half["tail_pos_err"]).to_numpy()[keep].sum()
    d2 = np.abs(half["tail_pos_err"] - quarter["tail_pos_err"]).to_numpy()[keep].sum()
    return sensitive, (float(np.log2(d1 / d2)) if d1 > 0 and d2 > 0 else None)


def guard_warning(report: dict) -> str | None:
    """The accuracy guard's verdict in words (which effect moved what, and what to do), or None
    when nothing moved beyond the tolerance."""
    tol = f"{report['atol']:g} + {report['rtol']:g}|value|"
    dt = report["dt"]
    what = []
    for name, eff, fix in (
        ("float32", report["precision"], 'float32 is not precise enough: set [sim] dtype = "float64"'),
        (
            "halving dt",
            report["step"],
            f"dt = {dt:g} s is too coarse: set a smaller [sim] dt, or [sim] accuracy",
        ),
    ):
        if eff is None or not (eff["exceeds"] or eff["status_changes"]):
            continue
        moved = [f"{m} by up to {eff['max_abs_change'][m]:.3g}" for m in eff["exceeds"]]
        if eff["status_changes"]:
            moved.append(f"the status of {eff['status_changes']} of {report['samples']} cases")
        what.append(f"{name} moves {', '.join(moved)} (beyond {tol}): {fix}")
    sensitive = report["step_sensitive_cases"]
    if sensitive:
        what.append(
            f"{len(sensitive)} of {report['samples']} cases of this saturated loop change by more than "
            f"{tol} at every halving of the step without shrinking (near a switching boundary of "
            "the saturation: steps of these sizes do not resolve them; read their cells as "
            f"uncertain), e.g. case {sensitive[0]}"
        )
    if not what:
        return None
    notes = []
    if report["stochastic_drive"]:
        notes.append("the step's effect is not judged: halving it draws another realisation of the noise")
    if report["observed_order"] is not None:
        notes.append(f"observed order of RK4 on this saturated loop: {report['observed_order']:.2g}")
    return "accuracy guard: " + "; ".join(what) + (f" ({'; '.join(notes)})" if notes else "")
