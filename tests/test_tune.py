"""Gain design (auvjax tune): a planted optimum found, Theorem 1's certified set kept, fresh samples
kept apart, intervals from the libraries, and the command's outputs and refusals."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import optimize, stats

from auvjax.sim import config
from auvjax.studies import spec as spec_mod
from auvjax.studies import tune
from auvjax.systems import registry, theorem
from auvjax.systems.base import Controller, Observation, System
from auvjax.systems.params import Gains, Inputs, Vehicle
from auvjax.systems.schema import InputSpec, InvalidInput, Schema

T_FINAL, DT = 12.0, 0.01


@dataclass(frozen=True)
class Decay(System):
    """Two decoupled first-order loops ``x' = -k1 x``, ``y' = -k2 y`` with inputs ``F_u = k1 x``,
    ``F_r = k2 y`` and "position error" ``|x| + |y|``: over ``[0, T]`` the error's integral is
    ``sum_i |x_i0| (1 - e^{-k_i T}) / k_i`` and the energy ``sum_i k_i x_i0^2 (1 - e^{-2 k_i T}) / 2``,
    so a mean-error-plus-energy objective is convex in each gain with a minimum found in closed
    form (given the sample), independently of the tuner."""

    name: str = "decay"
    controller: Controller = Controller("decay", law=None, gains=(("k1", 1.0), ("k2", 1.0)))

    @property
    def schema(self) -> Schema:
        return Schema(
            (
                InputSpec("x0", 1.0),
                InputSpec("y0", 1.0),
                InputSpec("k1", 1.0, "positive"),
                InputSpec("k2", 1.0, "positive"),
            )
        )

    def prepare(self, columns, dt, xp):
        get = {
            n: xp.asarray(columns.get(n, self.schema.default(n)), dtype=xp.float64) for n in self.schema.names
        }
        return (get["x0"], get["y0"]), (get["k1"], get["k2"])

    def rhs(self, x, k, d=None):
        return (-k[0] * x[0], -k[1] * x[1]), Inputs(k[0] * x[0], k[1] * x[1])

    def observe(self, x, k):
        e = jnp.abs(x[0]) + jnp.abs(x[1])
        return Observation(e**2, x[0] ** 2 + x[1] ** 2, jnp.nan * e)

    def joint(self, x, k):
        raise NotImplementedError


SPEC = f"""
name = "decay"
[sim]
t_final = {T_FINAL}
dt = {DT}
tail = 2.0
[random]
samples = 1
x0 = {{ uniform = [-4.0, 6.0] }}
y0 = {{ uniform = [-1.0, 1.0] }}
"""


def _spec(text: str = SPEC):
    return spec_mod.parse(spec_mod.tomllib.loads(text), text=text)


def _exact_optimum(train: dict, weight: float) -> np.ndarray:
    """argmin of mean(iae) + weight J0 mean(energy) / E0 (J0, E0 at k = (1, 1)), by scipy on the
    closed forms: an independent truth for the tuner."""
    A = np.array([np.mean(np.abs(train["x0"])), np.mean(np.abs(train["y0"]))])
    B = np.array([np.mean(train["x0"] ** 2), np.mean(train["y0"] ** 2)])

    def iae(k):
        return np.sum(A * -np.expm1(-k * T_FINAL) / k)

    def energy(k):
        return np.sum(k * B * -np.expm1(-2 * k * T_FINAL) / 2)

    J0, E0 = iae(np.ones(2)), energy(np.ones(2))
    res = optimize.minimize(
        lambda lk: iae(np.exp(lk)) + weight * J0 * energy(np.exp(lk)) / E0,
        np.zeros(2),
        method="Nelder-Mead",
        options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 4000},
    )
    return np.exp(res.x)


def test_planted_optimum_is_found():
    weight = 0.3
    cfg = tune.TuneConfig(
        objective=tune.parse_objective("mean:iae_pos", energy_weight=weight),
        budget=3 * 2 * 16 * 200 + 16,
        restarts=2,
        batch=16,
        validation=False,  # the optimiser alone: the result is the training sample's optimum
        evaluate=64,
    )
    spec = _spec()
    result = tune.tune(spec, Decay(), cfg)
    truth = _exact_optimum(tune.draw(spec, cfg.batch, 0, cfg.seed), weight)
    found = np.array([result["tuned"]["gains"]["k1"], result["tuned"]["gains"]["k2"]])
    assert truth[0] != pytest.approx(truth[1], rel=0.1)  # two different optima, both inside the box
    assert np.all((0.1 < truth) & (truth < 10))
    np.testing.assert_allclose(found, truth, rtol=5e-3)
    assert result["tuned"]["on_box_face"] == {}
    assert result["tuned"]["training_objective"] <= result["grid"]["training_objective"]
    # the history is the best so far: it never rises, and it ends at the tuned gains' objective
    best = [v for _, v in result["history"]["gradient"]]
    assert all(b <= a for a, b in zip(best, best[1:], strict=False))
    assert best[-1] == pytest.approx(result["tuned"]["training_objective"])
    assert result["simulations"]["gradient"] <= cfg.budget and result["simulations"]["grid"] <= cfg.budget


def test_force_penalty_moves_the_optimum_to_the_limit():
    """mean(iae) falls with both gains, so unpenalised they go to the top of their box; a peak
    |F_u| = k1 |x0| above a limit is penalised, so k1 stops where the penalty's slope meets the
    error's: the exact minimiser of the closed form (scipy), while k2 (F_r, not limited) goes to
    the box's top."""
    limit, weight = 8.0, 10.0
    cfg = tune.TuneConfig(
        objective=tune.parse_objective("mean:iae_pos", force_limit=limit, force_weight=weight),
        budget=3 * 2 * 16 * 200 + 16,
        restarts=2,
        batch=16,
        validation=False,  # the optimiser alone: the result is the training sample's optimum
        evaluate=16,
    )
    spec = _spec()
    result = tune.tune(spec, Decay(), cfg)
    train = tune.draw(spec, cfg.batch, 0, cfg.seed)
    ax, ay = np.abs(train["x0"]), np.abs(train["y0"])

    def iae(k1, k2):
        return np.mean(ax) * -np.expm1(-k1 * T_FINAL) / k1 + np.mean(ay) * -np.expm1(-k2 * T_FINAL) / k2

    J0 = iae(1.0, 1.0)

    def total(k1):
        return iae(k1, 10.0) + weight * J0 * np.mean(np.maximum(k1 * ax / limit - 1, 0) ** 2)

    truth = optimize.minimize_scalar(total, bounds=(0.1, 10.0), method="bounded", options={"xatol": 1e-10}).x
    assert limit / ax.max() < truth < 10  # the penalty binds: above where the largest start saturates
    g = result["tuned"]["gains"]
    assert g["k1"] == pytest.approx(truth, rel=5e-3)
    assert g["k2"] == pytest.approx(10.0, rel=1e-4)  # projected onto the box's face, not short of it
    assert result["tuned"]["on_box_face"] == {"k2": {"face": "high", "set by": "box"}}  # and said so
    found = iae(g["k1"], g["k2"]) + weight * J0 * np.mean(np.maximum(g["k1"] * ax / limit - 1, 0) ** 2)
    assert found == pytest.approx(result["tuned"]["training_objective"], rel=1e-3)
    assert found <= total(truth) * (1 + 1e-5)


def test_validation_chooses_the_best_iterate_on_its_own_sample():
    """Early stopping: the result is the iterate (of any restart, every few steps) whose objective
    on a validation sample is smallest; recomputed there it is what was recorded, the record only
    falls, and the validation sample shares no case with the training and fresh ones."""
    cfg = tune.TuneConfig(
        objective=tune.parse_objective("mean:iae_pos", energy_weight=0.3),
        budget=(3 * tune.VALIDATE_EVERY + 1) * 2 * 16 * 8 + 16,
        restarts=2,
        batch=16,
        evaluate=16,
    )
    spec = _spec()
    result = tune.tune(spec, Decay(), cfg)
    hist = [v for _, v in result["history"]["validation"]]
    assert len(hist) == 8 and all(b <= a for a, b in zip(hist, hist[1:], strict=False))
    assert result["tuned"]["validation_objective"] == pytest.approx(hist[-1])
    assert result["tuned"]["chosen_by"] == "validation sample"
    with jax.enable_x64(True):
        p = tune.Problem(spec, Decay(), cfg)
        m0 = p.metrics(jnp.asarray(p.space.encode(p.defaults)))
        ref = {"J0": float(jnp.mean(m0["iae_pos"])), "energy": float(jnp.mean(m0["energy"]))}
        u = jnp.asarray(p.space.encode(result["tuned"]["gains"]))
        again = float(p.value(p.metrics(u, "valid"), ref)[0])
        train = float(p.value(p.metrics(u, "train"), ref)[0])
    assert again == pytest.approx(result["tuned"]["validation_objective"], rel=1e-9)
    assert train == pytest.approx(result["tuned"]["training_objective"], rel=1e-9)
    fresh = tune.draw(spec, 16, 1, 0)
    for other in (p.train, fresh):
        assert not np.intersect1d(p.valid["x0"], other["x0"]).size
    total = result["simulations"]["gradient"]
    assert total == 16 + 8 * (3 * tune.VALIDATE_EVERY + 1) * 2 * 16 <= cfg.budget


def test_loss_metrics_match_closed_forms():
    k = np.array([0.5, 2.0])
    cols = {"x0": jnp.array([3.0, -1.0]), "y0": jnp.array([0.5, 0.25]), "k1": k[0], "k2": k[1]}
    sim = config.SimConfig(t_final=T_FINAL, dt=DT, tail=2.0, settle_tol=0.5, dtype="float64")
    with jax.enable_x64(True):
        m = tune.loss_metrics(Decay(), cols, sim, np.arange(2))
        x0, y0 = np.asarray(cols["x0"]), np.asarray(cols["y0"])
        iae = np.abs(x0) * -np.expm1(-k[0] * T_FINAL) / k[0] + np.abs(y0) * -np.expm1(-k[1] * T_FINAL) / k[1]
        energy = (
            k[0] * x0**2 * -np.expm1(-2 * k[0] * T_FINAL) + k[1] * y0**2 * -np.expm1(-2 * k[1] * T_FINAL)
        ) / 2
        np.testing.assert_allclose(m["iae_pos"], iae, rtol=1e-4)  # trapezoid rule: O(dt^2)
        np.testing.assert_allclose(m["energy"], energy, rtol=1e-4)
        tail = np.abs(x0) * np.exp(-k[0] * (T_FINAL - 2.0)) + np.abs(y0) * np.exp(-k[1] * (T_FINAL - 2.0))
        np.testing.assert_allclose(m["tail_pos_err"], tail, rtol=1e-6)
        np.testing.assert_allclose(m["peak_F_u"], k[0] * np.abs(x0), rtol=1e-12)
        # the soft time above 0.5: within a sigmoid's width of the exact crossing time
        e = lambda t: np.abs(x0) * np.exp(-k[0] * t) + np.abs(y0) * np.exp(-k[1] * t)  # noqa: E731
        crossing = np.array([optimize.brentq(lambda t, j=j: e(t)[j] - 0.5, 0, T_FINAL) for j in range(2)])
        np.testing.assert_allclose(m["settling"], crossing, atol=0.05)


def test_theorem_space_is_certified():
    base = {}
    r_d = (0.2, 0.6)
    space = tune.space_for(registry.paper(), base, r_d, True, {})
    assert space.names == ("k1", "k3", "k4") and space.tied == pytest.approx(Vehicle().m11 / Vehicle().m22)
    assert space.end("k1", "high") == "(12)" and space.end("k3", "high") == "box"
    lo, hi = tune.k1_interval(r_d, base)
    for r in r_d:  # (12) is tight at the ends of the interval at one end of the r_d range or the other
        assert theorem.condition_12(np.array([lo * 1.001, hi * 0.999]), r).min() > 0
    assert min(theorem.condition_12(lo * 0.999, r) for r in r_d) < 0
    assert min(theorem.condition_12(hi * 1.001, r) for r in r_d) < 0
    theta = np.random.default_rng(0).uniform(tune.EPS, 1 - tune.EPS, (2000, 3))
    theta[:8] = np.array(np.meshgrid(*[[tune.EPS, 1 - tune.EPS]] * 3)).reshape(3, -1).T  # the corners
    with jax.enable_x64(True):
        g = space.decode(jnp.asarray(theta))
    gains = Gains(*(np.asarray(g[n]) for n in ("k1", "k2", "k3", "k4")))
    for r in np.linspace(*r_d, 9):  # every r_d of the range, not only its ends
        assert theorem.all_hold(gains, r).all()
    # the same search without the theorem leaves the certified set
    free = tune.space_for(registry.paper(), base, r_d, False, {})
    with jax.enable_x64(True):
        g = free.decode(jnp.asarray(np.random.default_rng(1).uniform(0, 1, (200, 4))))
    assert not theorem.all_hold(Gains(*(np.asarray(g[n]) for n in ("k1", "k2", "k3", "k4"))), 0.4).all()


def test_space_round_trip_and_cells():
    space = tune.Space(("a", "b"), (0.1, -1.0), (10.0, 1.0))
    g = {"a": 2.0, "b": 0.25}
    with jax.enable_x64(True):
        back = space.decode(jnp.asarray(space.encode(g)))
    assert back["a"] == pytest.approx(2.0) and back["b"] == pytest.approx(0.25)
    with jax.enable_x64(True):
        cells = space.decode(jnp.asarray(space.cell_centres(4)))
    a = np.unique(np.round(np.asarray(cells["a"]), 12))
    np.testing.assert_allclose(a, 0.1 * 100 ** ((np.arange(4) + 0.5) / 4))  # log-cell centres
    assert len(np.asarray(cells["b"])) == 16


def test_intervals_come_from_the_libraries():
    rng = np.random.default_rng(3)
    a, b = rng.normal(1.0, 1.0, 500), rng.normal(1.2, 1.0, 500)
    got = tune.judged(a, "mean")
    ref = stats.ttest_1samp(a, 0).confidence_interval(0.95)
    assert (got["ci_low"], got["ci_high"]) == pytest.approx((ref.low, ref.high))
    pair = tune.paired(a, b, "mean")
    ref = stats.ttest_rel(a, b).confidence_interval(0.95)
    assert (pair["ci_low"], pair["ci_high"]) == pytest.approx((ref.low, ref.high))
    # a quantile's paired difference: c is a shifted by 0.2 with a little noise, so the difference
    # of the 90th percentiles is about -0.2, and pairing makes its interval much narrower than
    # either design's own
    c = a + 0.2 + rng.normal(0, 0.02, 500)
    pq = tune.paired(a, c, "q90")
    assert -0.3 < pq["ci_low"] < pq["difference"] < pq["ci_high"] < -0.1
    own = tune.judged(a, "q90")
    assert pq["ci_high"] - pq["ci_low"] < 0.5 * (own["ci_high"] - own["ci_low"])
    assert tune.paired(a, c, "max") is None
    never = np.full(50, np.inf)  # cases that never settle: an infinite median, no NaN, no difference
    assert tune.judged(never, "q50")["value"] == math.inf and tune.paired(never, a[:50], "q50") is None
    q = tune.judged(a, "q90")
    assert q["value"] == pytest.approx(np.quantile(a, 0.9)) and q["ci_low"] < q["value"] < q["ci_high"]
    top = tune.judged(a, "max")
    assert top["ci_low"] == a.max() and math.isinf(top["ci_high"]) and "lower bound" in top["interval"]


def test_fresh_sample_is_independent_of_training():
    spec = _spec()
    train, fresh = tune.draw(spec, 100, 0, 0), tune.draw(spec, 100, 1, 0)
    assert not np.intersect1d(train["x0"], fresh["x0"]).size
    again = tune.draw(spec, 100, 0, 0)
    np.testing.assert_array_equal(train["x0"], again["x0"])  # the same seed, the same sample


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("q95", "STAT:METRIC"),
        ("p95:tail_pos_err", "statistic"),
        ("q100:tail_pos_err", "statistic"),
        ("mean:peak_F_u", "metric must be one of"),
    ],
)
def test_bad_objectives_are_refused(text, fragment):
    with pytest.raises(InvalidInput, match=fragment):
        tune.parse_objective(text)


def test_bad_problems_are_refused():
    grid = SPEC + "[grid]\nk1 = { values = [1.0, 2.0] }\n"
    with pytest.raises(InvalidInput, match="the \\[grid\\] varies k1"):
        tune.Problem(_spec(grid), Decay(), tune.TuneConfig(budget=10_000))
    with pytest.raises(InvalidInput, match="Theorem 1 is about the paper's law"):
        tune.space_for(registry.system(registry.CONTROLLERS["ilos"]), {}, (0.4, 0.4), True, {})
    drawn = SPEC.replace("[random]\n", "[random]\nm22 = { uniform = [30.0, 33.0] }\n")
    with pytest.raises(InvalidInput, match="fix the vehicle in \\[base\\]"):
        tune.Problem(_spec(drawn), registry.paper(), tune.TuneConfig(theorem=True))
    with pytest.raises(InvalidInput, match="r_d < m11/m22"):
        tune.k1_interval((0.4, 2.0), {})
    with pytest.raises(InvalidInput, match="--budget must be at least"):
        tune.TuneConfig(budget=10).validate()
    with pytest.raises(InvalidInput, match="has no gain"):
        tune.space_for(registry.paper(), {}, (0.4, 0.4), False, {"Delta": (1.0, 2.0)})


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "auvjax", *args], capture_output=True, text=True, cwd=cwd)


def _in_process(argv, monkeypatch, capsys):
    from auvjax import cli

    monkeypatch.setattr(cli, "_compile_cache", lambda: None)  # leave this process's JAX settings alone
    code = cli.main(argv)
    return code, capsys.readouterr().err


def test_cli_writes_a_design_and_refuses_in_one_line(tmp_path, monkeypatch, capsys):
    out = tmp_path / "t"
    r = _cli(
        "tune",
        "--budget",
        "300",
        "--restarts",
        "2",
        "--batch",
        "8",
        "--evaluate",
        "40",
        "--theorem",
        "--out",
        str(out),
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    assert {p.name for p in out.iterdir()} >= {
        "tune.json",
        "comparison.csv",
        "convergence.png",
        "comparison.png",
    }
    result = json.loads((out / "tune.json").read_text())
    assert result["theorem1"]["tuned"]["holds"] and result["theorem"]
    ev = result["evaluation"]
    assert ev["n"] == 40 and set(ev["tuned beats"]) == {"default", "grid search"}
    assert set(ev["tuned beats"]["default"]) == {"intervals apart", "paired", "worse"}
    assert "tuned gains on fossen-3dof: k1=" in r.stdout and "Theorem 1 holds" in r.stdout
    for bad, fragment in [
        (["--objective", "mean:nope"], "metric must be one of"),
        (["--box", "k1=3"], "--box must be GAIN=LO:HI"),
        (["--box", "k1=3:1"], "LO < HI"),
        (["--controller", "ilos", "--theorem"], "Theorem 1 is about the paper's law"),
        (["--batch", "1"], "--batch must be an integer >= 2"),
        (["--force-limit", "-5"], "--force-limit must be > 0"),
    ]:
        code, err = _in_process(["tune", *bad, "--out", str(tmp_path / "bad")], monkeypatch, capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1, (bad, err)
        assert fragment in err and "Traceback" not in err


SHORT = """
name = "short"
[sim]
t_final = 3.0
dt = 0.05
tail = 1.0
[base]
F_u_max = 400.0
[random]
samples = 1
V_C = { uniform = [0.0, 0.5] }
beta_C = { uniform = [0.0, 6.283185307179586] }
x0 = { uniform = [-4.0, 10.0] }
y0 = { uniform = [-2.0, 12.0] }
"""


@pytest.mark.parametrize("controller", ["yang-li-2016", "ilos"])
def test_objective_gradient_matches_finite_differences(controller):
    """Differentiating through any System of the seam: the fast kernel and the 12-state loop of
    the ILOS baseline, under saturation, against central differences."""
    spec = tune.with_controller(_spec(SHORT), controller)
    system = next(iter(spec.systems.values()))
    cfg = tune.TuneConfig(objective=tune.parse_objective("mean:iae_pos"), batch=4, budget=10_000)
    with jax.enable_x64(True):
        p = tune.Problem(spec, system, cfg)
        ref = {"J0": 1.0, "energy": 1.0}

        def f(t):
            return p.value(p.metrics(t), ref)[0]

        theta = jnp.asarray(p.space.encode(p.defaults)) + 0.1
        g = np.asarray(jax.jit(jax.grad(f))(theta))
        h = 1e-5
        steps = h * np.eye(len(theta))
        values = np.asarray(jax.jit(jax.vmap(f))(jnp.concatenate([theta + steps, theta - steps])))
        fd = (values[: len(theta)] - values[len(theta) :]) / (2 * h)
    assert len(g) == len(system.controller.gains if controller == "ilos" else "k1 k2 k3 k4".split())
    assert np.abs(g).max() > 1e-3  # the gains move the objective
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-7 * np.abs(fd).max())


def test_accuracy_check_flags_a_coarse_step():
    """The tuned gains re-run at half the step in float64: a step that moves the metric by more
    than 1e-3 + 1% in some case is flagged, a fine one is not."""
    for dt, flagged in ((0.6, True), (0.01, False)):
        text = SPEC.replace(f"dt = {DT}", f"dt = {dt}")
        cfg = tune.TuneConfig(objective=tune.parse_objective("mean:iae_pos"), batch=4, evaluate=32)
        with jax.enable_x64(True):
            p = tune.Problem(_spec(text), Decay(), cfg)
            acc = tune.accuracy_check(p, {"k1": 3.0, "k2": 1.0}, n=32)
        assert acc["ok"] is not flagged and (acc["cases_moved"] > 0) is flagged, (dt, acc)


def test_the_fresh_evaluation_is_the_designs_on_new_draws_and_the_tuned_one_beats_the_default():
    """The fresh-sample evaluation's numbers, not only its keys: on the decoupled loops every case's
    integrated error is a closed form of its draw and the gains, so each design's mean on the fresh
    stream (drawn here as tune.draw documents: numpy's generator seeded ``[seed, 1]``, the
    ``[random]`` inputs in order) and the paired Student t interval of tuned minus default
    (scipy's ttest_rel) are known without the tuner. The tuned gains (interior: mean error plus
    energy) beat the defaults k = (1, 1) by about 1.5 m s, with the paired interval wholly below
    zero; on the bare error the grid search's (higher gains, more energy) is better, and said so."""
    n = 200
    cfg = tune.TuneConfig(
        objective=tune.parse_objective("mean:iae_pos", energy_weight=0.3),
        budget=3 * 2 * 16 * 40 + 16,
        restarts=2,
        batch=16,
        validation=False,
        evaluate=n,
    )
    result = tune.tune(_spec(), Decay(), cfg)
    ev = result["evaluation"]
    rng = np.random.default_rng([cfg.seed, 1])
    x0, y0 = rng.uniform(-4.0, 6.0, n), rng.uniform(-1.0, 1.0, n)

    def iae(g):
        k1, k2 = g["k1"], g["k2"]
        return np.abs(x0) * -np.expm1(-k1 * T_FINAL) / k1 + np.abs(y0) * -np.expm1(-k2 * T_FINAL) / k2

    gains = {"default": {"k1": 1.0, "k2": 1.0}, "grid search": result["grid"]["gains"]}
    gains["tuned"] = result["tuned"]["gains"]
    assert gains["tuned"]["k1"] > 1.2 and gains["tuned"]["k2"] > 1.2  # moved off the defaults
    exact = {name: iae(g) for name, g in gains.items()}
    table = tune.comparison_table(result).set_index("design")
    for name, g in gains.items():
        assert ev[name]["gains"] == pytest.approx(g, rel=1e-12)
        want = stats.ttest_1samp(exact[name], 0).confidence_interval(0.95)
        got = ev[name]["objective"]
        # the engine's trapezoid rule at dt = 0.01 s: within 1e-4 of the integral
        assert got["value"] == pytest.approx(exact[name].mean(), rel=1e-4)
        assert (got["ci_low"], got["ci_high"]) == pytest.approx((want.low, want.high), rel=1e-4)
        assert table.loc[name, "objective value"] == pytest.approx(exact[name].mean(), rel=1e-4)
    for other in ("default", "grid search"):
        d = exact["tuned"] - exact[other]
        want = stats.ttest_rel(exact["tuned"], exact[other]).confidence_interval(0.95)
        got = ev["paired"][other]
        assert got["n"] == n and got["difference"] == pytest.approx(d.mean(), rel=1e-3, abs=1e-5)
        assert (got["ci_low"], got["ci_high"]) == pytest.approx((want.low, want.high), rel=1e-3, abs=1e-5)
    assert ev["paired"]["default"]["ci_high"] < -1.0  # wholly below zero, by a margin
    assert ev["tuned beats"]["default"] == {"intervals apart": True, "paired": True, "worse": False}
    assert ev["paired"]["grid search"]["ci_low"] > 0  # the grid's higher gains: less error
    assert ev["tuned beats"]["grid search"] == {"intervals apart": False, "paired": False, "worse": True}
