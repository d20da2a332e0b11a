"""One stability diagnosis in every command (auvjax.studies.stability), and where Theorem 1's
conditions hold for a vehicle (theorem.k1_interval, theorem.largest_r_d), against sympy and brute
force; the commands refuse to print a number that needs convergence for a loop that does not."""

import json

import numpy as np
import pandas as pd
import pytest
import sympy as sp
from conftest import auvjax_together

from auvjax.sim.config import SimConfig
from auvjax.studies import stability
from auvjax.systems import registry, theorem
from auvjax.systems.params import Gains, Vehicle

#: The weakly damped REMUS-like vehicle of the new-user trial: at r_d = 0.4 its loop diverges.
WEAK = Vehicle(m11=31.9, m22=60.5, m33=7.45, d11=1.6, d22=3.0, d33=7.5)
WEAK_FLAGS = ["--m11", "31.9", "--m22", "60.5", "--m33", "7.45", "--d11", "1.6", "--d22", "3.0"]
WEAK_FLAGS += ["--d33", "7.5", "--ud", "1.5"]


def _c12(k1, r_d, m11, m22, d22):
    a = m11 - m22 * r_d
    return 4 * m22 * d22 * a * k1 - 2 * r_d * m22**2 * d22 * k1**3 - m11**2 * a


def test_the_largest_r_d_is_where_the_cubic_gets_a_double_root():
    # symbolically: at r_d = largest_r_d the cubic C(k1) has a double root (discriminant 0), and
    # the closed form is below m11/m22
    k1, r, m11, m22, d22 = sp.symbols("k1 r m11 m22 d22", positive=True)
    top = 128 * m11 * m22 * d22**2 / (27 * m11**4 + 128 * m22**2 * d22**2)
    disc = sp.discriminant(sp.expand(_c12(k1, r, m11, m22, d22)), k1)
    assert sp.simplify(disc.subs(r, top)) == 0
    assert sp.simplify(m11 / m22 - top - 27 * m11**5 / (m22 * (27 * m11**4 + 128 * m22**2 * d22**2))) == 0
    for v in (Vehicle(), WEAK):
        value = float(top.subs({m11: v.m11, m22: v.m22, d22: v.d22}))
        assert theorem.largest_r_d(v) == pytest.approx(value, rel=1e-12)


@pytest.mark.parametrize(
    ("vehicle", "r_d"), [(Vehicle(), 0.4), (Vehicle(), 1.2), (WEAK, 0.05), (WEAK, 0.068)]
)
def test_the_k1_interval_is_where_condition_12_holds(vehicle, r_d):
    lo, hi = (float(x) for x in theorem.k1_interval(r_d, vehicle))
    # the positive real roots of C(k1), by sympy's polynomial roots
    k1 = sp.symbols("k1")
    poly = sp.Poly(
        _c12(
            k1, sp.Rational(str(r_d)), *(sp.Rational(str(x)) for x in (vehicle.m11, vehicle.m22, vehicle.d22))
        ),
        k1,
    )
    roots = sorted(float(sp.re(x)) for x in poly.nroots(n=30) if abs(sp.im(x)) < 1e-20 and sp.re(x) > 0)
    np.testing.assert_allclose([lo, hi], roots, rtol=1e-9)
    # brute force: C > 0 exactly inside
    grid = np.linspace(lo / 2, 2 * hi, 20001)
    inside = theorem.condition_12(grid, r_d, vehicle) > 0
    np.testing.assert_array_equal(inside[(grid > lo * 1.0001) & (grid < hi * 0.9999)], True)
    np.testing.assert_array_equal(inside[(grid < lo * 0.9999) | (grid > hi * 1.0001)], False)
    # and every gain inside satisfies all of Theorem 1's conditions with k2 tied
    k = np.linspace(lo, hi, 9)[1:-1]
    assert theorem.all_hold(Gains(k, k * vehicle.m11 / vehicle.m22, 3.0, 2.0), r_d, vehicle).all()


def test_no_k1_beyond_the_largest_r_d():
    top = float(theorem.largest_r_d(WEAK))
    assert np.isnan(theorem.k1_interval(top * 1.001, WEAK)[0])
    assert np.isfinite(theorem.k1_interval(top * 0.999, WEAK)[0])
    k = np.geomspace(1e-3, 1e3, 100001)  # brute force: no k1 at all a little above it
    assert (theorem.condition_12(k, top * 1.001, WEAK) <= 0).all()
    assert (theorem.condition_12(k, top * 0.999, WEAK) > 0).any()


def test_one_gain_set_is_judged_by_its_linearisation():
    weak = stability.of_gains(Gains(1.0, 31.9 / 60.5, 3.0, 2.0), 0.4, WEAK)
    assert weak.verdict == "does-not-converge"
    # the independent eigenvalues of the reduced system (docs/model.md), not theorem's helper
    m11, m22, d22, k1, k2, k3, r = 31.9, 60.5, 3.0, 1.0, 31.9 / 60.5, 3.0, 0.4
    A = np.array(
        [
            [-k1 * r, -r, 1, 0],
            [r * (1 + k1**2), k1 * r - k2, -k1, 1],
            [0, m11 / m22 * r * k2, -d22 / m22, -m11 / m22 * r],
            [0, -1, m22 / m11, -k3],
        ]
    )
    assert weak.evidence["reduced_max_real_eig"] == pytest.approx(np.linalg.eigvals(A).real.max(), rel=1e-12)
    assert weak.evidence["reduced_max_real_eig"] > 0
    assert "some k1 does only for r_d < 0.0691" in weak.helps[0]
    paper = stability.of_gains(Gains.tied(), 0.4)
    assert paper.converges and "Theorem 1's conditions hold" in paper.reason
    # conditions that fail are sufficient, not necessary: a stable linearisation still converges
    loose = stability.of_gains(Gains(3.0, 3.0 * 50 / 31.43, 3.0, 2.0), 0.4)
    assert loose.converges and "(12) C>0" in loose.reason
    assert stability.of_gains(Gains(1.0, 50 / 31.43, 3.0, -1.0), 0.4).verdict == "does-not-converge"


def _rows(**columns):
    n = len(next(iter(columns.values())))
    base = {"status": ["ok"] * n, "settling_time": [np.inf] * n, "peak_err": [10.0] * n}
    return pd.DataFrame({**base, **columns})


def test_cases_are_judged_each_by_its_evidence():
    sim = SimConfig(t_final=50.0, dt=0.02, tail=20.0)
    g = Gains.tied()
    t = _rows(
        k1=[1.0, 1.0, 1.0, 0.02, 1.0],
        status=["ok", "diverged", "nonfinite", "ok", "ok"],
        peak_err=[10.0, np.inf, np.inf, 10.0, 1e12],
    )
    got = stability.judge(t, sim, {"k3": g.k3, "k4": g.k4}, registry.paper())
    # k1 = 0.02: its slowest mode needs 39.4 s to decay by e^-8, more than the 30 s before the tail
    # (k1 = 1: 14.1 s); a 1e12 m transient needs ln(1e12 / 0.1) = 29.9 e-foldings, 52.8 s at k1 = 1
    assert list(got) == ["linearisation-stable", "diverged", "nonfinite", "horizon-short", "horizon-short"]
    # the weak vehicle: unstable whatever the simulation says
    weak = {k: getattr(WEAK, k) for k in Vehicle._fields}
    assert list(stability.judge(_rows(k1=[1.0]), sim, weak, registry.paper())) == ["linearisation-unstable"]
    # another law has no linearisation here: settled converges, bounded-but-not-settled is undecided
    ilos = registry.system(registry.resolve_controller("ilos"))
    t = _rows(settling_time=[12.0, np.inf], V_C=[0.0, 0.3])
    assert list(stability.judge(t, sim, {}, ilos)) == ["settled", "not-settled"]
    # a stressor that changes the loop: the nominal linearisation no longer describes it
    t = _rows(k1=[1.0, 1.0], F_u_max=[np.inf, 50.0])
    assert list(stability.judge(t, sim, {}, registry.paper())) == ["linearisation-stable", "not-settled"]


def test_many_cases_read_converges_only_when_every_judged_case_does():
    sim = SimConfig(t_final=50.0, dt=0.02, tail=20.0)
    ok = stability.of_cases(_rows(k1=[1.0, 1.2]), sim)
    assert ok.verdict == "converges" and ok.counts == {"converges": 2, "does-not-converge": 0, "undecided": 0}
    one_bad = stability.of_cases(_rows(k1=[1.0, 1.2], status=["ok", "diverged"]), sim)
    assert one_bad.verdict == "does-not-converge" and "1 of 2 cases diverged" in one_bad.reason
    slow = stability.of_cases(_rows(k1=[0.02, 0.02]), sim)
    assert slow.verdict == "undecided" and "longer horizon" in slow.helps[0]
    mixed = stability.of_cases(_rows(k1=[1.0, 0.02]), sim)  # the undecided one is counted, not judged
    assert (
        mixed.verdict == "converges"
        and mixed.counts["undecided"] == 1
        and "1 of 2 cases are undecided" in mixed.reason
        and mixed.reason.startswith("every judged case (1 of 2) converges")
    )
    assert stability.Stability.from_dict(mixed.to_dict()).to_dict() == mixed.to_dict()


def test_compared_systems_read_converges_only_when_each_had_a_case_judged():
    """A plant axis (the design model and REMUS): settled design-model cases do not speak for a
    vehicle none of whose cases was judged (the new-user trial's sweep read "converges" on 5 of
    96 cases, all of the design model)."""
    sim = SimConfig(t_final=50.0, dt=0.02, tail=20.0)
    ilos = registry.system(registry.resolve_controller("ilos"))
    systems = {"fossen-3dof": ilos, "remus100": ilos}
    t = _rows(
        plant=["fossen-3dof"] * 2 + ["remus100"] * 2,
        settling_time=[12.0, np.inf, np.inf, np.inf],
        V_C=[0.0, 0.3, 0.0, 0.3],
    )
    s = stability.of_cases(t, sim, {}, systems)
    assert s.verdict == "undecided" and not s.converges
    assert "no case of remus100 was judged" in s.reason and s.evidence["unjudged"] == ["remus100"]
    # one current-free case left unsettled: the horizon is what would help, not a current-free run
    assert "1 current-free case(s) did not settle" in s.helps[0] and "{t_final}" in s.helps[0]
    t.loc[2, "settling_time"] = 20.0  # (a REMUS case settles: each System has a judged case)
    s = stability.of_cases(t, sim, {}, systems)
    assert s.verdict == "converges" and s.reason.startswith("every judged case (2 of 4) converges")
    t.loc[0, "V_C"] = t.loc[2, "V_C"] = 0.1  # (no current-free case at all: the old advice)
    s = stability.of_cases(t, sim, {}, systems)
    assert s.helps[0].startswith("a current-free run judges convergence")


def test_the_commands_say_the_weak_loop_does_not_converge(tmp_path):
    """The new-user trial's loop: conditions exits 1 and says where they hold; iss prints no slope and
    exits 1 with the verdict in iss.json; check fails its claims judged on no case and says which
    horizon would judge them; certify refuses an unstable RK4 step and inputs it would ignore."""
    (tmp_path / "vd.toml").write_text("[base]\nv_d0 = 0.8\n")
    (tmp_path / "x0.toml").write_text("[base]\nx0 = 3.0\n")
    cond, cond_json, iss_, check, dt, vd, x0 = auvjax_together(
        [
            ["conditions", *WEAK_FLAGS, "--k1", "1", "--rd", "0.4"],
            ["conditions", *WEAK_FLAGS, "--k1", "1", "--rd", "0.4", "--json"],
            ["iss", *WEAK_FLAGS, "--rd", "0.4", "--out", tmp_path / "iss"],
            ["check", *WEAK_FLAGS, "--samples", "64", "--out", tmp_path / "check"],
            ["certify", "--dt", "0.4", "--out", tmp_path / "c1"],
            ["certify", "--spec", tmp_path / "vd.toml", "--out", tmp_path / "c2"],
            ["certify", "--spec", tmp_path / "x0.toml", "--out", tmp_path / "c3"],
        ],
        timeout=600,
    )
    assert cond.returncode == 1 and "FAILS  (12) C>0" in cond.stdout
    assert (
        "no k1 satisfies (12) at r_d = 0.4 for this vehicle; some k1 does only for r_d < 0.0691"
        in cond.stdout
    )
    assert "stability: does-not-converge" in cond.stdout
    v = json.loads(cond_json.stdout)
    assert cond_json.returncode == 1 and v["stability"]["verdict"] == "does-not-converge"
    assert v["largest_r_d"] == pytest.approx(float(theorem.largest_r_d(WEAK)))

    assert iss_.returncode == 1, iss_.stderr
    assert "empirical slope" not in iss_.stdout and "no ultimate bound and no ISS gain" in iss_.stdout
    rec = json.loads((tmp_path / "iss" / "iss.json").read_text())
    assert rec["stability"]["verdict"] == "does-not-converge" and rec["empirical_slope"] is None
    assert rec["stability"]["counts"]["does-not-converge"] == 11 * 8 * 32

    assert check.returncode == 1
    assert "UNDECIDED: converges, within_lyapunov_bound judged on 0 cases" in check.stderr
    report = json.loads((tmp_path / "check" / "check.json").read_text())
    assert report["guarantee"]["claims"]["converges"]["undecided"] is True
    assert report["stability"]["verdict"] == "undecided"

    for res, words in (
        (dt, "--dt 0.4 s makes the RK4 loop unstable"),
        (vd, "reference starts with v_d0 = 0"),
        (x0, "would ignore [base] x0"),
    ):
        assert res.returncode == 2 and words in res.stderr, res.stderr
        assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1


USER_LAW = """from auvjax import Params, Gains
from auvjax.systems.yang_li import control as paper_control


def control(y, model, *, k1=1.0, k2=1.59, k3=3.0, k4=2.0):
    return paper_control(y, Params(model.vehicle, Gains(k1, k2, k3, k4), model.current))
"""


def test_check_does_not_count_a_missing_v3_as_a_counterexample(tmp_path):
    """A user's implementation of laws (3), (4) reports no V3 (NaN): the claim is not judged
    (it counted as failed: 'COUNTEREXAMPLES: 4' where the paper's law on the same cases had none)."""
    (tmp_path / "user_law.py").write_text(USER_LAW)
    (res,) = auvjax_together(
        [(["check", "--controller", "user_law:control", "--samples", "24", "--out", "o"], {"cwd": tmp_path})],
        timeout=600,
    )
    report = json.loads((tmp_path / "o" / "check.json").read_text())
    v3 = report["guarantee"]["claims"]["V3_nonincreasing"]
    assert v3["applies"] is False and v3["n_cases"] == 0 and not v3["undecided"]
    assert report["counterexamples"] == [] and "V3_nonincreasing: not judged" in res.stdout
    assert res.returncode == 0, res.stderr
