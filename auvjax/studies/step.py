"""The step from an accuracy: ``[sim] accuracy`` chooses ``dt`` by a pilot of the sweep's own cases."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..sim import engine, kernels
from ..systems.schema import InvalidInput
from .spec import STEP_LADDER, Spec, SpecCases

#: Metrics an ``accuracy`` is judged on (metres).
POSITION_METRICS = ("final_pos_err", "tail_pos_err")


def choose_step(spec: Spec) -> tuple[Spec, dict | None]:
    """The spec with its step chosen from ``[sim] accuracy`` (unchanged without one), and the
    evidence: the largest step of :data:`~auvjax.studies.spec.STEP_LADDER` at which a pilot sample
    of the sweep's own cases, run in the sweep's dtype, and re-run at half the step in float64,
    agree to within the accuracy on the position-error metrics, with no status changed.

    Raises:
        InvalidInput: no step of the ladder meets the accuracy (with the finest one's change).
    """
    if spec.accuracy is None or spec.chosen is not None:
        return spec, spec.chosen
    source = SpecCases(spec)
    rng = np.random.default_rng(spec.seed + 1)
    idx = np.sort(rng.choice(source.n, size=min(spec.pilot_samples, source.n), replace=False))
    sub = source.take(idx)
    keys = source.draw_ids(idx)
    system = spec.engine_system()
    ladder = [h for h in STEP_LADDER if h <= spec.sim.t_final] or [spec.sim.t_final]
    trials = []

    def metrics(sim):
        table, _ = engine.run(
            sub, spec.base, sim, system, chunk=len(sub), devices=kernels.local_devices()[:1], draw_ids=keys
        )
        return table

    for h in ladder:
        coarse = metrics(dataclasses.replace(spec.sim, dt=h))
        fine = metrics(dataclasses.replace(spec.sim, dt=h / 2, dtype="float64"))
        status_changes = int((coarse["status"] != fine["status"]).sum())
        ok = (coarse["status"] == "ok") & (fine["status"] == "ok")
        change = max(
            (float(np.abs(coarse.loc[ok, m] - fine.loc[ok, m]).max()) if ok.any() else 0.0)
            for m in POSITION_METRICS
        )
        trials.append({"dt": h, "max_change_m": change, "status_changes": status_changes})
        if change <= spec.accuracy and not status_changes:
            evidence = {"accuracy_m": spec.accuracy, "pilot_samples": len(sub), "dt": h, "trials": trials}
            return dataclasses.replace(
                spec, sim=dataclasses.replace(spec.sim, dt=h), chosen=evidence
            ), evidence
    last = trials[-1]
    also = f" and {last['status_changes']} statuses" if last["status_changes"] else ""
    raise InvalidInput(
        f"[sim].accuracy = {spec.accuracy:g} m: no step down to {ladder[-1]:g} s meets it on a pilot of "
        f"{len(sub)} cases (the finest changes the position errors by {last['max_change_m']:.3g} m{also} at "
        "half the step in float64); loosen it, use dtype = 'float64', or set [sim].dt"
    )
