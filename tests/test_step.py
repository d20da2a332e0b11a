"""The step from an accuracy: the largest step of the ladder at which a pilot of the sweep's own
cases agrees with a float64 re-run at half the step, to within the accuracy."""

import dataclasses
import tomllib

import numpy as np
import pytest
from conftest import PAPER

from auvjax.sim import engine, kernels
from auvjax.studies import folder, step, sweep
from auvjax.studies import spec as spec_mod
from auvjax.systems.schema import InvalidInput

TEXT = """
[sim]
t_final = 20.0
accuracy = 1e-4
pilot_samples = 24
[grid]
V_C = { values = [0.0, 0.5] }
[random]
samples = 24
seed = 3
x0 = { uniform = [-4.0, 6.0] }
psi0 = { uniform = [-3.0, 3.0] }
"""


def test_the_step_is_the_largest_that_meets_the_accuracy_on_the_pilot(tmp_path):
    spec = spec_mod.parse(tomllib.loads(TEXT))
    chosen, evidence = step.choose_step(spec)
    trials = evidence["trials"]
    assert [t["dt"] for t in trials] == list(spec_mod.STEP_LADDER[: len(trials)])
    assert chosen.sim.dt == trials[-1]["dt"] == evidence["dt"]
    assert trials[-1]["max_change_m"] <= 1e-4 and trials[-1]["status_changes"] == 0
    assert all(t["max_change_m"] > 1e-4 or t["status_changes"] for t in trials[:-1])
    assert len(trials) >= 2  # (large initial headings: 0.1 s is too coarse for 0.1 mm here)
    # independently: the whole sweep at the chosen step, and at the next larger one, against float64
    # at half the step: position errors within the accuracy at the chosen, beyond it at the larger
    cases = spec_mod.cases(spec)
    # in chunks of the pilot's size on its one device: the kernels the pilot compiled for these
    # steps serve (the engine's rows do not depend on the chunking beyond float32 round-off)
    same = {"chunk": evidence["pilot_samples"], "devices": kernels.local_devices()[:1]}

    def change(dt):
        a, _ = engine.run(cases, {}, dataclasses.replace(spec.sim, dt=dt), PAPER, **same)
        fine = dataclasses.replace(spec.sim, dt=dt / 2, dtype="float64")
        b, _ = engine.run(cases, {}, fine, PAPER, **same)
        return max(float(np.abs(a[m] - b[m]).max()) for m in step.POSITION_METRICS)

    assert change(chosen.sim.dt) <= 2e-4  # the pilot sampled a quarter of the cases
    assert change(trials[-2]["dt"]) > 1e-4
    # the sweep runs at the chosen step and records the pilot; the guard judges positions by it
    meta = sweep.run_sweep(spec, tmp_path / "out", progress=False, **same)
    assert meta["dt_used"] == chosen.sim.dt and meta["step_from_accuracy"]["trials"] == trials
    guard = meta["accuracy_guard"]
    assert guard["judged"] == list(step.POSITION_METRICS) and guard["atol"] == 1e-4 and guard["rtol"] == 0


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[sim]\ndt = 0.01\naccuracy = 1e-3", "sets both dt and accuracy"),
        ("[sim]\naccuracy = 0.0", "[sim].accuracy must be > 0"),
        ("[sim]\naccuracy = 'fine'", "[sim].accuracy must be a finite number"),
        ("[sim]\naccuracy = 1e-3\npilot_samples = 0", "pilot_samples must be >= 1"),
    ],
)
def test_bad_accuracies_are_refused(text, message):
    with pytest.raises(InvalidInput, match=message.replace("[", r"\[").replace("]", r"\]")):
        spec_mod.parse(tomllib.loads(text))


@pytest.mark.slow
def test_an_accuracy_float32_cannot_meet_is_refused_naming_the_finest_change():
    text = TEXT.replace("accuracy = 1e-4", "accuracy = 1e-9").replace("t_final = 20.0", "t_final = 2.0")
    spec = spec_mod.parse(tomllib.loads(text.replace("pilot_samples = 24", "pilot_samples = 8")))
    with pytest.raises(InvalidInput) as exc:
        step.choose_step(spec)
    msg = str(exc.value)
    assert "no step down to 0.003125 s meets it" in msg and "dtype = 'float64'" in msg and "\n" not in msg


def test_a_kept_sweep_resumes_at_its_step_without_a_pilot_and_another_spec_is_refused_before_one(
    tmp_path, monkeypatch
):
    spec = spec_mod.parse(tomllib.loads(TEXT))
    same = {"chunk": 24, "devices": kernels.local_devices()[:1]}  # (the first test's kernels serve)
    out = tmp_path / "out"
    first = sweep.run_sweep(spec, out, progress=False, **same)
    chosen, _ = step.choose_step(spec)
    assert chosen.asked_key == spec.asked_key == first["asked_key"] != chosen.key == first["spec_key"]

    def pilot(*args):
        raise AssertionError("the step's pilot ran")

    monkeypatch.setattr(step, "SpecCases", pilot)
    again = spec_mod.parse(tomllib.loads(TEXT))
    resumed = sweep.run_sweep(again, out, resume=True, progress=False, **same)
    assert resumed["chunks_resumed"] == resumed["n_chunks"] and resumed["compute_s"] == 0  # kept
    assert resumed["dt_used"] == first["dt_used"] and resumed["spec_key"] == first["spec_key"]
    assert resumed["step_from_accuracy"] == first["step_from_accuracy"]
    other = spec_mod.parse(tomllib.loads(TEXT.replace("accuracy = 1e-4", "accuracy = 2e-4")))
    with pytest.raises(InvalidInput, match="holds another sweep's results"):
        sweep.run_sweep(other, out, resume=True, progress=False, **same)
    # a later run's chunks beside the finished table: resumed by their own manifest, after a pilot
    (out / "results").mkdir()
    assert folder.SweepFolder(out).earlier_step(other) is other and other.chosen is None
