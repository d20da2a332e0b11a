"""Tune and estimate on the vehicle (issue 28): on REMUS 100 each judges what it claims on that
plant, independently recomputed with ``auvjax.run`` on the same plant; ILOS's approach speed is
never tuned past what REMUS can do; and each command's output names the plant it speaks for."""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pandas as pd
import pytest
from scipy import stats

import auvjax
from auvjax.studies import spec as spec_mod
from auvjax.studies import tune
from auvjax.systems import actuated, ilos, registry
from auvjax.systems.schema import InvalidInput

#: ILOS on REMUS 100 at its own reference (1.5 m/s on a 30 m circle), a short horizon; the
#: accuracy guard off (its reruns would compile another kernel), float64 as sweeps/remus.toml.
HEAD = """
name = "{name}"
[system]
plant = "remus100"
controller = "ilos"
[sim]
t_final = 30.0
dt = 0.05
tail = 10.0
settle_tol = 1.0
dtype = "float64"
guard_samples = 0
"""
#: The operating conditions tune designs for: currents and initial positions.
TUNE = (
    HEAD.format(name="remus-tune")
    + """
[random]
samples = 1
V_C = { uniform = [0.0, 0.3] }
beta_C = { uniform = [0.0, 6.283185307179586] }
x0 = { uniform = [-5.0, 5.0] }
y0 = { uniform = [-5.0, 5.0] }
"""
)
#: The estimate's random inputs: the current alone (from the paper's initial pose the tail error
#: exceeds 7 m in about 10% of the cases, rare enough to need a proposal, common enough for a
#: brute-force check of a few thousand runs).
ESTIMATE = (
    HEAD.format(name="remus-rare")
    + """
[random]
samples = 1
seed = 0
V_C = { uniform = [0.0, 0.5] }
beta_C = { uniform = [0.0, 6.283185307179586] }
"""
)
THRESHOLD = 7.0


def _spec(text):
    return spec_mod.parse(tomllib.loads(text), text=text)


def _vehicle():
    """ILOS on REMUS 100, built from the registry, not from the spec the study parsed."""
    return registry.system(registry.CONTROLLERS["ilos"], registry.PLANTS["remus100"])


def _fresh(spec, n, seed):
    """The fresh sample as tune documents it (numpy's generator seeded ``[seed, 1]``, the
    ``[random]`` inputs in order), drawn here without the tuner."""
    rng = np.random.default_rng([seed, 1])
    return pd.DataFrame({a.name: rng.uniform(a.a, a.b, n) for a in spec.random})


def _in_process(argv, monkeypatch, capsys, tmp_path):
    from auvjax import cli

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli, "_compile_cache", lambda: None)  # leave this process's JAX settings alone
    monkeypatch.setattr(cli._common, "host_devices", lambda n: None)  # (the backend has started)
    code = cli.main(list(map(str, argv)))
    out = capsys.readouterr()
    return code, out.out, out.err


# --- ILOS's approach speed, boxed by what the plant can do ----------------------------------------


def test_ilos_approach_speed_box_is_what_remus_can_do():
    """On REMUS 100 the surge command ``u_d + U_a`` stays below the top speed its propeller
    holds (2.55 m/s, not the 30 m/s of ten times ILOS's default); on the design model the box is
    a tenth to twice the reference's 5 m/s; every point the search can visit (any free parameter,
    projected) is inside; a --box beyond the top speed is refused in one line."""
    top = actuated.top_speed()
    assert 2.5 < top < 2.6  # docs/remus.md: 2.55 m/s
    spec = _spec(TUNE)
    system = next(iter(spec.systems.values()))
    assert system.plant.name == "remus100" and tune.controller_of(system) is ilos.CONTROLLER
    p = tune.Problem(spec, system, tune.TuneConfig(budget=10**6))
    lo, hi = p.space.describe()["boxes"]["U_a"]
    u_d = 1.5  # REMUS's own reference speed
    assert hi == pytest.approx(top - u_d, rel=1e-9) and 0 < lo < hi
    assert p.space.end("U_a", "high") == "top speed"  # (a tuned U_a there is no box to widen)
    rng = np.random.default_rng(0)
    theta = rng.uniform(-1.0, 2.0, (4000, len(p.space.names)))  # beyond the unit box too
    theta[:2, p.space.names.index("U_a")] = (-5.0, 5.0)
    g = p.space.decode(p.space.box.project(theta))
    assert np.all(u_d + np.asarray(g["U_a"]) <= top)
    assert np.asarray(g["U_a"]).max() == pytest.approx(top - u_d, rel=1e-5)  # the face is reachable
    # the other gains keep their default box, d/10 .. 10 d
    assert p.space.describe()["boxes"]["Delta"] == pytest.approx([0.4, 40.0])
    # the design model (the paper's 5 m/s reference): a tenth to twice it
    design = next(iter(tune.with_controller(tune.default_spec(), "ilos").systems.values()))
    q = tune.Problem(tune.with_controller(tune.default_spec(), "ilos"), design, tune.TuneConfig(budget=10**6))
    assert q.space.describe()["boxes"]["U_a"] == pytest.approx([0.5, 10.0])
    assert q.space.end("U_a", "high") == "box"
    # a uniform u_d of the conditions: the box of its fastest end
    drawn = _spec(TUNE + "u_d = { uniform = [1.0, 2.0] }\n")
    r = tune.Problem(drawn, next(iter(drawn.systems.values())), tune.TuneConfig(budget=10**6))
    want = [min(0.1 * 1.0, (top - 2.0) / 10), top - 2.0]  # (the low end: a tenth of the top one, lower)
    assert r.space.describe()["boxes"]["U_a"] == pytest.approx(want, rel=1e-9)
    with pytest.raises(InvalidInput, match="U_a can be at most 1.05 m/s") as e:
        tune.Problem(spec, system, tune.TuneConfig(budget=10**6, boxes=(("U_a", (0.3, 30.0)),)))
    assert "\n" not in str(e.value)


def test_the_papers_law_on_remus_is_tuned_at_remus_design_model():
    """The paper's law on REMUS 100: its default k2 tied by (10) with REMUS's design model (not
    the paper's vehicle), the reference's turn rate REMUS's own 0.05 rad/s, --theorem's k1
    interval and Theorem 1's verdict for that design model (recomputed here from
    :func:`actuated.design_vehicle` and :mod:`theorem`)."""
    from auvjax.systems import theorem
    from auvjax.systems.params import Gains

    text = TUNE.replace('controller = "ilos"', 'controller = "yang-li-2016"')
    spec = _spec(text)
    system = next(iter(spec.systems.values()))
    v = actuated.design_vehicle(1.5, 0.05)
    v = type(v)(*(float(x) for x in v))
    assert v.m22 > v.m11  # (REMUS's design model: m11/m22 about 0.53, the paper's 1.59)
    p = tune.Problem(spec, system, tune.TuneConfig(budget=10**6))
    assert p.r_d == (0.05, 0.05)
    assert p.defaults["k2"] == pytest.approx(p.defaults["k1"] * v.m11 / v.m22, rel=1e-9)
    c = tune.conditions_of(p.defaults, p.r_d, p.nominal)
    want = theorem.verdict(Gains(*(p.defaults[k] for k in ("k1", "k2", "k3", "k4"))), 0.05, v)
    assert c["holds"] == want["holds"] and c["margins"] == pytest.approx(want["margins"], rel=1e-9)
    space = tune.space_of(spec, system, tune.TuneConfig(theorem=True))
    assert space.tied == pytest.approx(v.m11 / v.m22, rel=1e-9)
    lo, hi = space.describe()["boxes"]["k1"]
    assert theorem.condition_12(np.array([lo * 1.001, hi * 0.999]), 0.05, v).min() > 0
    drawn = _spec(text + "u_d = { uniform = [1.0, 2.0] }\n")
    with pytest.raises(InvalidInput, match="draws u_d"):
        tune.Problem(drawn, next(iter(drawn.systems.values())), tune.TuneConfig(theorem=True))


def test_tune_judges_designs_on_fresh_remus_cases_as_auvjax_run_does():
    """The evaluation tune reports: each design run on REMUS 100 on fresh draws (not the
    training sample), its statistic and success rate what an independent ``auvjax.run`` of the
    same gains on independently drawn fresh cases on REMUS 100 gives; and it names the plant."""
    spec = _spec(TUNE)
    system = next(iter(spec.systems.values()))
    n = 64
    cfg = tune.TuneConfig(
        objective=tune.parse_objective("q90:tail_pos_err"), batch=n, evaluate=n, seed=3, budget=10**6
    )
    p = tune.Problem(spec, system, cfg)
    top_u_a = p.space.describe()["boxes"]["U_a"][1]
    designs = {
        "default": p.defaults,
        "grid search": {**p.defaults, "U_a": 0.5, "Delta": 8.0},
        "tuned": {**p.defaults, "U_a": top_u_a, "k_psi": 2.0},
    }
    ev = tune.evaluate(p, designs)
    assert ev["plant"] == "remus100" and tune.plant_name(p.system) == "remus100"
    fresh = _fresh(spec, n, cfg.seed)
    train = pd.DataFrame(tune.draw(spec, n, 0, cfg.seed))
    for k in fresh:  # the judging sample is not the design sample
        assert not np.intersect1d(fresh[k], train[k]).size
        assert not np.intersect1d(fresh[k], p.valid[k]).size
    vehicle = _vehicle()
    for name, gains in designs.items():
        cases = fresh.assign(**gains)
        table, _ = auvjax.run(cases, {}, spec.sim, vehicle)
        assert (table["status"] == "ok").all()
        v = table["tail_pos_err"].to_numpy(float)
        got = ev[name]["objective"]
        assert got["value"] == pytest.approx(np.quantile(v, 0.9), rel=1e-9), name
        assert got["n"] == n and got["ci_low"] <= got["value"] <= got["ci_high"]
        assert ev[name]["success_rate"]["value"] == pytest.approx(table["success"].mean())
        assert ev[name]["mean peak_F_u"]["value"] == pytest.approx(table["peak_F_u"].mean(), rel=1e-9)
    # the same gains on the training cases give another statistic: the fresh ones were judged
    table, _ = auvjax.run(train.assign(**designs["tuned"]), {}, spec.sim, vehicle)
    on_train = np.quantile(table["tail_pos_err"].to_numpy(float), 0.9)
    assert on_train != pytest.approx(ev["tuned"]["objective"]["value"], rel=1e-6)


def _summary(verdict: str, face: str | None) -> dict:
    """What ``auvjax tune`` prints from: a result of ILOS tuned on REMUS 100, its tuned design's
    stability ``verdict`` on the fresh cases, U_a on the box's ``face`` set by the top speed."""
    stab = {"verdict": verdict, "reason": "r", "evidence": {}, "counts": {verdict: 8}}
    judged = {"value": 1.0, "ci_low": 0.5, "ci_high": 2.0, "interval": "i"}
    design = {"stability": stab, "objective": judged, "gains": {"U_a": 1.05}}
    return {
        "plant": "remus100",
        "evaluation": {
            "n": 8,
            "metric": "tail_pos_err",
            "default": design,
            "grid search": design,
            "tuned": design,
            "paired": {"default": None, "grid search": None},
            "tuned beats": {
                o: {"intervals apart": False, "paired": False} for o in ("default", "grid search")
            },
        },
        "tuned": {
            "gains": {"U_a": 1.05},
            "on_box_face": {} if face is None else {"U_a": {"face": face, "set by": "top speed"}},
        },
        "theorem1": {"tuned": None},
        "space": {"boxes": {"U_a": [0.105, 1.054]}},
        "accuracy": {"ok": True},
    }


@pytest.mark.parametrize("verdict", ["converges", "undecided", "does-not-converge"])
def test_tune_prints_the_plant_and_gains_as_converged_only_when_judged_so(verdict, capsys):
    """The tuned gains are said to be judged on REMUS 100, with the caveat that the statistics are
    what the horizon showed unless the loop was judged to converge; a U_a at the top speed is a
    note, not a warning to widen a box that --box would refuse."""
    from auvjax.cli import tune as cli_tune

    cli_tune.summarise(_summary(verdict, "high"), tune.parse_objective("q95:tail_pos_err"))
    out = capsys.readouterr()
    assert "fresh cases on remus100:" in out.out and "tuned gains on remus100: U_a=1.05" in out.out
    assert ("not judged to converge on remus100" in out.out) is (verdict != "converges")
    assert "reaches remus100's top speed" in out.out and "--box" not in out.err


@pytest.mark.slow
def test_tune_on_remus_designs_on_the_vehicle_and_judges_on_fresh_cases(tmp_path, monkeypatch, capsys):
    """``auvjax tune`` on a spec with plant = "remus100", a small budget, as a user runs it: the
    gains it prints are the tuned ones, inside REMUS's reach (U_a at most its top speed less
    u_d), judged on fresh cases that an independent ``auvjax.run`` on REMUS reproduces, and
    every line that reports a design names the plant. (About 3 minutes on 2 cores, nearly all
    compilation of REMUS's gradient.)"""
    (tmp_path / "remus_tune.toml").write_text(TUNE)
    out = tmp_path / "t"
    argv = ["tune", "remus_tune.toml", "--objective", "q90:tail_pos_err", "--budget", 400]
    argv += ["--restarts", 2, "--batch", 8, "--evaluate", 48, "--seed", 5, "--no-progress", "--out", out]
    code, stdout, stderr = _in_process(argv, monkeypatch, capsys, tmp_path)
    assert code == 0, stderr
    result = json.loads((out / "tune.json").read_text())
    assert result["plant"] == "remus100" and result["evaluation"]["plant"] == "remus100"
    assert stdout.startswith("tuning ilos's gains on remus100 ")
    assert "fresh cases on remus100:" in stdout and "tuned gains on remus100: " in stdout
    top = actuated.top_speed()
    for design in ("default", "grid search", "tuned"):
        if design != "default":  # (the shipped default, 3 m/s, is the paper's and not searched)
            assert 1.5 + result["evaluation"][design]["gains"]["U_a"] <= top
    tuned = result["tuned"]["gains"]
    shown = dict(
        kv.split("=") for kv in stdout.split("tuned gains on remus100: ")[1].split(";")[0].split(", ")
    )
    assert {k: float(v) for k, v in shown.items()} == pytest.approx(tuned, rel=1e-3)
    spec = _spec(TUNE)
    fresh = _fresh(spec, 48, 5)
    table, _ = auvjax.run(fresh.assign(**tuned), {}, spec.sim, _vehicle())
    value = np.quantile(table["tail_pos_err"].to_numpy(float), 0.9)
    assert result["evaluation"]["tuned"]["objective"]["value"] == pytest.approx(value, rel=1e-9)
    if "U_a" in result["tuned"]["on_box_face"]:  # at the top speed: said so, no box to widen
        assert "reaches remus100's top speed" in stdout and "--box U_a" not in stderr
    converges = result["evaluation"]["tuned"]["stability"]["verdict"] == "converges"
    assert ("not judged to converge on remus100" in stdout) is not converges


# --- the probability of a failure on the vehicle ----------------------------------------------------


def _weights(x: pd.DataFrame, proposal: dict, spec) -> np.ndarray:
    """``f/g`` recomputed from the reported proposal: uniform nominals over normals truncated to
    their ranges (scipy), as estimate's module documents."""
    log_w = np.zeros(len(x))
    for a in spec.random:
        m, s = proposal[a.name]["mean"], proposal[a.name]["std"]
        g = stats.truncnorm((a.a - m) / s, (a.b - m) / s, loc=m, scale=s)
        log_w += stats.uniform(a.a, a.b - a.a).logpdf(x[a.name]) - g.logpdf(x[a.name])
    return np.exp(log_w)


def test_estimate_on_remus_agrees_with_brute_force_and_names_the_plant(tmp_path, monkeypatch, capsys):
    """``auvjax estimate`` on REMUS 100 (cross-entropy, 1,000 runs): what it prints is its
    estimate.json; that p, standard error and interval are recomputed from its final draws, their
    metric re-run by ``auvjax.run`` on REMUS and their weights from the reported proposal; and it
    agrees with a brute-force Monte Carlo of 2,700 nominal draws on REMUS to within 3.29 standard
    errors of the difference (a 99.9% two-sided test, decided before the numbers were seen). The
    plain Monte Carlo method's count and exact interval are recomputed likewise."""
    (tmp_path / "rare.toml").write_text(ESTIMATE)
    spec = _spec(ESTIMATE)
    out = tmp_path / "e"
    argv = ["estimate", "rare.toml", "--metric", "tail_pos_err", "--threshold", THRESHOLD]
    code, stdout, stderr = _in_process(
        [*argv, "--budget", 1000, "--seed", 1, "--out", out], monkeypatch, capsys, tmp_path
    )
    assert code == 0, stderr
    r = json.loads((out / "estimate.json").read_text())
    assert stdout.startswith(f"P(tail_pos_err > {THRESHOLD:g}) of ilos on remus100 under remus-rare's")
    assert [s["plant"] for s in r["systems"]] == ["remus100"]
    assert r["degenerate"] is None and r["method"] == "ce"
    assert f"{r['p']:.3g} (95% [{r['ci_low']:.3g}, {r['ci_high']:.3g}]" in stdout
    # the final draws, re-run on the vehicle, and the weights from the proposal
    samples = pd.read_parquet(out / "samples.parquet")
    n = r["n_final"]
    assert len(samples) == n
    vehicle = _vehicle()
    x = samples[[a.name for a in spec.random]]
    table, _ = auvjax.run(x, {}, spec.sim, vehicle)
    np.testing.assert_allclose(table["tail_pos_err"], samples["tail_pos_err"], rtol=1e-9)
    w = _weights(x, r["proposal"], spec)
    np.testing.assert_allclose(w, samples["weight"], rtol=1e-9)
    terms = np.where(table["tail_pos_err"].to_numpy() > THRESHOLD, w, 0.0)
    p, se = terms.mean(), terms.std(ddof=1) / math.sqrt(n)
    z = stats.norm.ppf(0.975)
    assert r["p"] == pytest.approx(p, rel=1e-9) and r["std_error"] == pytest.approx(se, rel=1e-9)
    assert (r["ci_low"], r["ci_high"]) == pytest.approx((max(0.0, p - z * se), p + z * se), rel=1e-9)
    # brute force: nominal draws in batches of the final batch's size (its compiled kernel serves)
    rng = np.random.default_rng(2026)
    hits, total = 0, 0
    for _ in range(3):
        draws = pd.DataFrame({a.name: rng.uniform(a.a, a.b, n) for a in spec.random})
        t, _ = auvjax.run(draws, {}, spec.sim, vehicle)
        hits += int((t["tail_pos_err"] > THRESHOLD).sum())
        total += n
    p_mc = hits / total
    assert 0.03 < p_mc < 0.3  # (the premise: neither so rare nor so common that the test is empty)
    se_mc = math.sqrt(p_mc * (1 - p_mc) / total)
    assert abs(r["p"] - p_mc) <= 3.29 * math.hypot(r["std_error"], se_mc), (r["p"], p_mc)
    # plain Monte Carlo through the command: its count and exact interval, recomputed
    code, stdout, stderr = _in_process(
        [*argv, "--method", "mc", "--budget", n, "--seed", 4, "--out", tmp_path / "m"],
        monkeypatch,
        capsys,
        tmp_path,
    )
    assert code == 0, stderr
    m = json.loads((tmp_path / "m" / "estimate.json").read_text())
    rng = np.random.default_rng(4)
    draws = pd.DataFrame({a.name: rng.uniform(a.a, a.b, n) for a in spec.random})
    t, _ = auvjax.run(draws, {}, spec.sim, vehicle)
    k = int((t["tail_pos_err"] > THRESHOLD).sum())
    ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    assert m["failures"] == k and m["p"] == pytest.approx(k / n)
    assert (m["ci_low"], m["ci_high"]) == pytest.approx((ci.low, ci.high), rel=1e-9)
    assert (
        "of ilos on remus100 under" in stdout and f"{k / n:.3g} (95% [{ci.low:.3g}, {ci.high:.3g}]" in stdout
    )


@pytest.mark.parametrize(
    ("command", "fragment"),
    [
        (["tune", "remus_tune.toml", "--box", "U_a=0.3:3"], "U_a can be at most 1.05 m/s"),
        (["tune", "remus_tune.toml", "--box", "k1=1:2"], "ilos has no gain of that name"),
        (["estimate", "rare.toml", "--metric", "tail_pos_err", "--threshold", -1], "must be > 0"),
        (["estimate", "rare.toml", "--metric", "cross_track", "--threshold", 1], "cross_track"),
    ],
)
def test_bad_inputs_on_remus_are_refused_in_one_line(command, fragment, tmp_path, monkeypatch, capsys):
    (tmp_path / "remus_tune.toml").write_text(TUNE)
    (tmp_path / "rare.toml").write_text(ESTIMATE)
    code, _, err = _in_process([*command, "--out", tmp_path / "bad"], monkeypatch, capsys, tmp_path)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert fragment in err and "Traceback" not in err
    assert not (tmp_path / "bad").exists()
