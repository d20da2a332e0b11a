"""Theorem 1 as code: conditions and margins, the reduced system, the certificate, the ISS bounds."""

import json
import re
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pytest
from conftest import PAPER, auvjax_together, judge_claims, random_joint, random_params

from auvjax import Gains, Joint, Vehicle, errors
from auvjax.sim import config, engine
from auvjax.systems import theorem
from auvjax.systems.yang_li import backstepping, closed_loop


def test_the_paper_gains_satisfy_every_condition():
    v = theorem.verdict(Gains(), 0.4)
    assert v["holds"] and v["failed"] == []
    assert v["margins"]["(12) C>0"] > 0 and v["margins"]["(10) k2=k1*m11/m22"] == 0.0


# The exact set of failed conditions per case, derived by hand from docs/model.md's table and (12)
# with the paper's vehicle (m11 = 50, m22 = 31.43, d22 = 262, so m11/m22 = 1.5908,
# 4 m22 d22 = 32938.6, 2 m22^2 d22 = 517631; C(k1, r_d) = 32938.6 a k1 - 517631 r_d k1^3 - 2500 a with
# a = m11 - m22 r_d, a = 37.428 at r_d = 0.4). Each case is chosen so that its target condition
# fails with as few companions as the formulas allow: on the line (10),
# k2 - k1 r_d = k1 (m11/m22 - r_d), so k1 < 0 or r_d > m11/m22 also fails k2>k1*r_d, and off (10)
# the tie itself fails; nothing else does.
CONDITION_CASES = [
    # (10) holds, k2 - k1 r_d = -3 (1.19) < 0, C(-3, 0.4) = -3.70e6 + 5.59e6 - 9.4e4 = +1.80e6 > 0:
    # the cubic term wins for k1 < 0, so only k1>0 (and its consequence) rejects these gains
    (Gains.tied(k1=-3.0), 0.4, {"k1>0", "k2>k1*r_d"}),
    # k2 - k1 r_d = 1.6 > 0, C(1, 0.4) = 1.233e6 - 2.07e5 - 9.36e4 = +9.32e5 > 0
    (Gains.tied(k1=1.0)._replace(k2=2.0), 0.4, {"(10) k2=k1*m11/m22"}),
    # 0.3 - 0.4 < 0 needs k2 off (10); C(1, 0.4) > 0 as above. (The former case k1 = 3, k2 = 0.5
    # also failed (12): C(3, 0.4) = -1.99e6.)
    (Gains(k1=1.0, k2=0.3, k3=3.0, k4=2.0), 0.4, {"(10) k2=k1*m11/m22", "k2>k1*r_d"}),
    # C(3, 0.4) = 3.70e6 - 5.59e6 - 9.4e4 = -1.99e6 < 0 (C < 0 above k1 of about 2.4 at r_d = 0.4);
    # k2 - k1 r_d = 3 (1.19) > 0
    (Gains.tied(k1=3.0), 0.4, {"(12) C>0"}),
    # and below about 0.076: C(0.05, 0.4) = 6.16e4 - 26 - 9.36e4 = -3.2e4 < 0
    (Gains.tied(k1=0.05), 0.4, {"(12) C>0"}),
    (Gains.tied(k3=0.0), 0.4, {"k3>0"}),  # margin 0 is not > 0; k1 = 1: C > 0 as above
    # at r_d = 1.0, inside 0 < r_d < m11/m22 = 1.59 but above m22/m11 = 0.63 (so a swapped ratio
    # shows): a = 18.57, C(1, 1) = 6.12e5 - 5.18e5 - 4.64e4 = +4.76e4 > 0; k2 - k1 r_d = 0.59 > 0
    (Gains.tied(k4=-2.0), 1.0, {"k4>0"}),
    # a = 53.14: C(1, -0.1) = 1.750e6 + 5.2e4 - 1.33e5 = +1.67e6 > 0; k2 - k1 r_d = 1.69 > 0
    (Gains.tied(), -0.1, {"r_d>0"}),
    # on (10), r_d > m11/m22 fails k2>k1*r_d as well; a = -3.431: C(0.01, 1.7) = -1130 - 0.9 + 8577
    # = +7446 > 0. (The former case k1 = 1 also failed (12): C(1, 1.7) = -1.13e5 - 8.80e5 + 8577.)
    (Gains.tied(k1=0.01), 1.7, {"k2>k1*r_d", "r_d<m11/m22"}),
]


@pytest.mark.parametrize(("gains", "r_d", "failed"), CONDITION_CASES)
def test_each_condition_fails_where_it_should(gains, r_d, failed):
    v = theorem.verdict(gains, r_d)
    assert v["holds"] is False and set(v["failed"]) == failed
    assert v["failed"] == [c for c in theorem.CONDITIONS if c in failed]  # reported in order
    tie = "(10) k2=k1*m11/m22"
    tol = theorem.TIE_RTOL * max(abs(gains.k1 * 50.0 / 31.43), 1.0)
    for name, margin in v["margins"].items():  # the margins say the same, condition by condition
        inside = -margin <= tol if name == tie else margin > 0
        assert inside == (name not in failed), (name, margin)


def test_margins_are_vectorised_and_broadcast():
    k1 = np.linspace(0.01, 4, 50)[:, None]
    r_d = np.linspace(0.05, 1.5, 30)[None, :]
    ok = theorem.all_hold(Gains.tied(k1=k1), r_d)
    assert ok.shape == (50, 30) and ok.any() and not ok.all()
    # C is cubic in k1 with two positive roots at r_d = 0.4: the region in k1 is one interval
    row = theorem.condition_12(np.linspace(0.01, 4, 400), 0.4) > 0
    assert np.count_nonzero(np.diff(row.astype(int))) == 2


def test_condition_12_equals_the_completed_square_coefficient(rng):
    """C = Q * 4 m22 d22 (m11 - m22 r_d)/r_d with Q the y_e^2 coefficient left by the squares."""
    k1, r_d = rng.uniform(0.05, 4, 100), rng.uniform(0.05, 1.5, 100)
    m11, m22, d22 = 50.0, 31.43, 262.0
    c = k1 * m11 / m22 - k1 * r_d
    Q = k1 * r_d - m11**2 * r_d / (4 * m22 * d22) - k1**4 * r_d**2 / (2 * c)
    np.testing.assert_allclose(
        theorem.condition_12(k1, r_d), Q * 4 * m22 * d22 * (m11 - m22 * r_d) / r_d, rtol=1e-10, atol=1e-6
    )


def test_reduced_system_is_the_full_loop_with_the_heading_converged(rng):
    n = 64
    y = random_joint(rng, n)
    y = Joint(y.vehicle._replace(psi=y.ref.psi, r=y.ref.r), y.ref)
    params = random_params(rng, n)
    e, b = errors(y), backstepping(y, params)
    x = np.stack([e.y_e, b.z, e.v_e, b.z_u], axis=-1)

    def reduced_state(y_):
        e_, b_ = errors(y_), backstepping(y_, params)
        return (e_.y_e, b_.z, e_.v_e, b_.z_u)

    rate = np.stack(jax.jvp(reduced_state, (y,), (closed_loop(y, params),))[1], axis=-1)
    A, bvec = theorem.reduced_system(params.gains, y.ref.r, params.vehicle)
    want = np.einsum("nij,nj->ni", A, x) + bvec * np.asarray(b.u_c)[:, None]
    np.testing.assert_allclose(rate, want, rtol=1e-9, atol=1e-9)


def test_conditions_imply_the_certificate_and_the_certificate_implies_hurwitz(rng):
    n = 4000
    k = {name: rng.uniform(0.02, 5, n) for name in ("k1", "k2", "k3", "k4")}
    r_d = rng.uniform(0.02, 1.6, n)
    # random vehicles too (theorem is vectorised over them), each with its own tie (10)
    vehicle = Vehicle(*(v * rng.uniform(0.7, 1.3, n) for v in Vehicle()))
    tied_k2 = k["k1"] * vehicle.m11 / vehicle.m22
    # Gains with independent k2 never meet (10), so on them the implication is vacuous; the
    # conditions hold off the paper's exact tie only within TIE_RTOL of it: draw k2 there, a
    # relative 0.9e-9 at most (inside the tolerance for every k1), and just outside it, 1e-6 off
    near = tied_k2 * (1 + rng.uniform(-0.9e-9, 0.9e-9, n))
    off = tied_k2 * (1 + rng.choice([-1e-6, 1e-6], n))
    sets = {
        "independent k2": Gains(**k),
        "tied": Gains.tied(k1=k["k1"], k3=k["k3"], k4=k["k4"], vehicle=vehicle),
        "near the tie": Gains(k["k1"], near, k["k3"], k["k4"]),
        "just off the tie": Gains(k["k1"], off, k["k3"], k["k4"]),
    }
    cond = {}
    for what, g in sets.items():
        cond[what] = theorem.all_hold(g, r_d, vehicle)
        cert, hur = theorem.v2_certifies(g, r_d, vehicle), theorem.is_hurwitz(g, r_d, vehicle)
        assert np.all(~cond[what] | cert) and np.all(~cert | hur), what
    # not vacuous: many cases where every condition holds with a k2 that is not the exact tie
    untied = sets["near the tie"].k2 != tied_k2
    assert (cond["near the tie"] & untied).sum() > 0.25 * n
    assert not cond["independent k2"].any() and not cond["just off the tie"].any()
    # the near-tie cases are the tied ones, decided the same way
    np.testing.assert_array_equal(cond["near the tie"], cond["tied"])
    # and the certificate reaches beyond the conditions (the squares give away half of c z^2)
    tied = Gains.tied(k1=k["k1"], k3=k["k3"], k4=k["k4"])
    cert = theorem.v2_certifies(tied, r_d)
    assert (cert & ~theorem.all_hold(tied, r_d)).sum() > 0.05 * n


def test_lyapunov_bound_is_above_the_analytic_bound(rng):
    n = 2000
    gains = Gains.tied(k1=rng.uniform(0.1, 3, n), k3=rng.uniform(0.2, 5, n), k4=rng.uniform(0.2, 5, n))
    r_d, V_C = rng.uniform(0.1, 1.5, n), rng.uniform(0, 1, n)
    lyap, exact = theorem.lyapunov_bound(gains, r_d, V_C), theorem.analytic_bound(gains, r_d, V_C)
    cert = theorem.v2_certifies(gains, r_d)
    assert np.all(lyap[cert] >= exact[cert] * (1 - 1e-12))
    assert np.all(np.isinf(lyap[~cert]))


@pytest.mark.parametrize(("k1", "r_d", "V_C"), [(1.0, 0.4, 0.3), (2.0, 0.7, 0.8), (0.6, 0.25, 0.5)])
def test_nonlinear_simulation_reaches_the_analytic_asymptotic_gain(k1, r_d, V_C):
    """Once the heading has converged the loop is the reduced LTI system under a sinusoid: the
    simulated ultimate bound equals the frequency-response amplitude."""
    gains = Gains.tied(k1=k1)
    cases = pd.DataFrame({"beta_C": [0.0, 2.0, 4.0], "x0": [1.0, -3.0, 6.0]})
    sim = config.SimConfig(t_final=150.0, dt=0.01, dtype="float64", tail=40.0)
    table, _ = engine.run(cases, {**gains._asdict(), "r_d": r_d, "V_C": V_C}, sim, PAPER)
    want = theorem.analytic_bound(gains, r_d, V_C)
    np.testing.assert_allclose(table["tail_pos_err"], want, rtol=2e-4)


def test_analytic_bound_is_linear_in_the_current_and_infinite_when_unstable():
    g = Gains()
    np.testing.assert_allclose(theorem.analytic_bound(g, 0.4, 2.0), 2 * theorem.analytic_bound(g, 0.4, 1.0))
    assert np.isinf(theorem.analytic_bound(g._replace(k3=-3.0), 0.4, 1.0))
    assert np.isinf(theorem.lyapunov_bound(g._replace(k3=-3.0), 0.4, 1.0))


def test_conditions_cli_json_and_exit_codes():
    refusals = (["--rd", "0.4"], ["--k1", "x", "--rd", "0.4"], ["--k1", "nan", "--rd", "0.4"])
    ok, bad, text, *refused = auvjax_together(
        [
            ["conditions", "--k1", "1", "--rd", "0.4", "--json"],
            ["conditions", "--k1", "3", "--k2", "0.5", "--rd", "0.4", "--json"],
            ["conditions", "--k1", "3", "--rd", "0.4"],
            *(["conditions", *args] for args in refusals),
        ],
        timeout=120,
    )
    assert ok.returncode == 0
    v = json.loads(ok.stdout)
    assert v["holds"] is True and v["failed"] == [] and set(v["margins"]) == set(theorem.CONDITIONS)
    assert bad.returncode == 1  # a failed condition: exit 1, so that a script can test it
    v = json.loads(bad.stdout)
    assert v["holds"] is False and "k2>k1*r_d" in v["failed"] and v["margins"]["k2>k1*r_d"] < 0
    assert text.returncode == 1 and "FAILS  (12) C>0" in text.stdout
    lo, hi = theorem.k1_interval(0.4)  # k1 = 3 is outside; the interval is said
    assert f"for {lo:.4g} < k1 < {hi:.4g}" in text.stdout and not lo < 3 < hi
    for args, res in zip(refusals, refused, strict=True):
        assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, args


def test_vehicle_parameters_enter_the_conditions():
    heavy = Vehicle(m22=45.0)
    assert theorem.verdict(Gains.tied(vehicle=heavy), 0.4, heavy)["holds"]
    assert not theorem.all_hold(Gains.tied(vehicle=heavy), 1.2, heavy)  # m11/m22 = 1.11 < 1.2


def test_iss_and_regions_cli_write_their_tables_and_figures(tmp_path, monkeypatch):
    from auvjax.studies import regions

    res = subprocess.run(
        [sys.executable, "-m", "auvjax", "iss", "--vc-max", "0.5", "--out", str(tmp_path / "iss")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    df = pd.read_csv(tmp_path / "iss" / "iss.csv")
    assert list(df.columns) == ["V_C", "empirical_bound", "lyapunov_bound", "analytic_bound"]
    np.testing.assert_allclose(df["empirical_bound"][1:], df["analytic_bound"][1:], rtol=1e-3)
    assert (df["lyapunov_bound"] >= df["analytic_bound"]).all()
    assert (tmp_path / "iss" / "iss.png").stat().st_size > 10_000

    small = tmp_path / "small.toml"  # the shipped spec, with 5 x 5 cells and 2 states per cell
    text = (Path(__file__).parents[1] / "sweeps" / "regions.toml").read_text()
    small.write_text(text.replace("samples = 16", "samples = 2").replace(", 24]", ", 5]"))
    res = subprocess.run(
        [sys.executable, "-m", "auvjax", "regions", str(small), "--out", str(tmp_path / "rg")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    areas = pd.read_csv(tmp_path / "rg" / "areas.csv")
    assert set(areas["plane"]) == {"k1_rd", "k1_k2"}
    spec = regions.load(small)
    for plane in spec.planes:
        cells = pd.read_csv(tmp_path / "rg" / f"{plane.name}.csv")
        assert len(cells) == 25 and {
            "conditions",
            "V2_certifies",
            "hurwitz",
            "converge_rate",
            "counterexample",
        } <= set(cells)
        assert_region_cells(cells, plane, spec, monkeypatch)
        # areas.csv is the cells' table summarised: the share of each region, which contains which
        mine = areas[areas["plane"] == plane.name].set_index("region")
        for a in regions.REGIONS:
            assert mine.loc[a, "share_of_plane"] == pytest.approx(cells[a].mean(), rel=1e-3)
            for b in regions.REGIONS:
                inside = bool((~cells[a] | cells[b]).all()) if cells[a].any() else None
                got = mine.loc[a, f"inside_{b}"]
                assert pd.isna(got) if inside is None else bool(got) == inside, (plane.name, a, b)
    for name in ("k1_rd.png", "k1_k2.png"):
        assert (tmp_path / "rg" / name).stat().st_size > 10_000


def assert_region_cells(cells, plane, spec, monkeypatch):
    """One regions table against the theory, cell by cell, and against the cases behind it.

    Per cell: the theory columns are theorem's on the cell's exact gains (the CSV holds 6
    digits, too few for the tie (10)), conditions => V2 certificate => Hurwitz, a counterexample
    is a cell where the conditions hold and a claim failed (and there is none), ``converges`` is
    ``converge_rate >= 1``. Per case (the same cells rerun in this process, the check's per-case
    table captured): the claims judged anew from the raw metrics give the cell's
    ``any_claim_failed``, its ``converge_rate`` and ``undecided_share``; the Lyapunov bound is
    finite exactly in certified cells; in every certified cell (not only where the conditions hold)
    a decided case under a current ends within its Lyapunov bound + tol_zero, and in every Hurwitz
    cell within the exact asymptotic bound + 0.1 % + tol_zero (the tail starts after the slowest
    linear mode has decayed by e^-8; tol_zero covers what is left of the transient).
    """
    from auvjax.studies import check, regions

    # the grid by hand: y outer, x inner; k2 not on the plane is tied to k1 for the paper's vehicle
    ys, xs = np.meshgrid(plane.ys, plane.xs, indexing="ij")
    exact = pd.DataFrame({plane.y: ys.ravel(), plane.x: xs.ravel(), **plane.fixed})
    if "k2" not in exact:
        exact["k2"] = exact["k1"] * 50.0 / 31.43
    names = ["k1", "k2", "k3", "k4", "r_d"]
    np.testing.assert_allclose(cells[names], exact[names], rtol=1e-5)
    gains = Gains(*(exact[k].to_numpy() for k in ("k1", "k2", "k3", "k4")))
    r_d = exact["r_d"].to_numpy()
    cond, cert = theorem.all_hold(gains, r_d), theorem.v2_certifies(gains, r_d)
    hur = theorem.is_hurwitz(gains, r_d)
    np.testing.assert_array_equal(cells["conditions"], cond)
    np.testing.assert_array_equal(cells["V2_certifies"], cert)
    np.testing.assert_array_equal(cells["hurwitz"], hur)
    assert np.all(~cond | cert) and np.all(~cert | hur)
    if "k2" in (plane.x, plane.y):  # no cell of the (k1, k2) grid lies on the line (10)
        assert not cond.any()
    else:
        assert cond.sum() >= 5
    assert (cert & ~cond).sum() >= 1  # the certificate reaches beyond the conditions
    np.testing.assert_array_equal(cells["counterexample"], cells["conditions"] & cells["any_claim_failed"])
    assert not cells["counterexample"].any()
    np.testing.assert_array_equal(cells["converges"], cells["converge_rate"].fillna(0) >= 1.0)

    captured = []

    def spy(cases, cfg, system=None):
        captured.append((check_evaluate(cases, cfg, system), cfg))
        return captured[-1][0]

    check_evaluate = check.evaluate
    monkeypatch.setattr(check, "evaluate", spy)
    again = regions.evaluate_plane(plane, samples=spec.samples, vc_max=spec.vc_max, seed=spec.seed)
    monkeypatch.undo()
    ((table, cfg),) = captured
    for c in cells:  # the rerun is the CLI's table
        if cells[c].dtype == bool:
            np.testing.assert_array_equal(again[c], cells[c], err_msg=c)
        else:
            np.testing.assert_allclose(again[c], cells[c], rtol=1e-5, err_msg=c)
    cell = np.repeat(np.arange(len(cells)), spec.samples)
    assert len(table) == len(cell)
    judged = judge_claims(
        table,
        tol_zero=cfg.tol_zero,
        v3_tol=cfg.v3_tol,
        decades=cfg.decades,
        t_final=cfg.t_final,
        tail=cfg.tail,
    )
    failed = ~judged[list(check.CLAIMS)].all(axis=1)
    np.testing.assert_array_equal(failed.groupby(cell).any(), cells["any_claim_failed"])
    np.testing.assert_allclose((~judged["decided"]).groupby(cell).mean(), cells["undecided_share"], rtol=1e-5)
    zero = (table["V_C"] == 0).to_numpy()
    converged = (table["status"] == "ok") & (table["final_pos_err"] <= cfg.tol_zero)
    rate = converged[zero].groupby(cell[zero]).mean().reindex(range(len(cells)))
    np.testing.assert_allclose(rate, cells["converge_rate"], rtol=1e-5)  # NaN: no current-free case

    c_cert, c_hur, c_cond = cert[cell], hur[cell], cond[cell]
    bound = judged["lyapunov_bound"].to_numpy()
    np.testing.assert_array_equal(np.isfinite(bound), c_cert)
    np.testing.assert_allclose(table["lyapunov_bound"][c_cert], bound[c_cert], rtol=1e-12)
    tail_err, final = table["tail_pos_err"].to_numpy(), table["final_pos_err"].to_numpy()
    current = judged["decided"].to_numpy() & ~zero
    assert (current & c_cert).sum() >= 3
    assert np.all(tail_err[current & c_cert] <= bound[current & c_cert] + cfg.tol_zero)
    exact_bound = theorem.analytic_bound(gains, r_d, 1.0)[cell] * table["V_C"].to_numpy()
    assert np.all(tail_err[current & c_hur] <= exact_bound[current & c_hur] * 1.001 + cfg.tol_zero)
    at_rest = judged["decided"].to_numpy() & zero & c_cond
    assert at_rest.sum() >= (3 if cond.any() else 0) and np.all(final[at_rest] <= cfg.tol_zero)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[[plane]]\nx = 'k1'\ny = 'k1'", "two different names"),
        (
            "[[plane]]\nx = 'k1'\ny = 'r_d'\nx_range = { linspace = [0.1, 1.0, 3] }\n"
            "y_range = { linspace = [0.0, 1.0, 3] }\nfixed = { k3 = 1.0, k4 = 1.0 }",
            "r_d must be > 0",
        ),
        (
            "[[plane]]\nx = 'k1'\ny = 'k2'\nx_range = { values = [1.0] }\ny_range = { values = [1.0] }",
            "each of k1, k3, k4, r_d",
        ),
        ("[check]\nsamples = 0\n[[plane]]", "samples must be >= 1"),
        ("name = 'x'", "at least one [[plane]]"),
    ],
)
def test_bad_regions_specs_are_refused(text, message):
    import tomllib

    from auvjax.studies import regions
    from auvjax.systems.schema import InvalidInput

    with pytest.raises(InvalidInput, match=re.escape(message)):
        regions.parse(tomllib.loads(text))


def _lyapunov_bound_from_the_page(k1, k2, k3, r_d, V_C, m11=50.0, m22=31.43, d22=262.0):
    """docs/model.md's Lyapunov bound, built here from the page alone (sympy, none of
    theorem.py's helpers): the reduced system's rows as the page writes them, V2 with its
    weights, ``V2' = -x^T Q x`` (current-free) differentiated symbolically, ``q = lambda_min(Q)``,
    ``|(x_e, y_e)| <= ||M||_2 sqrt(p_max/p_min) 2 V_C / q + V_C / r_d`` with
    ``(z + k1 y_e, y_e) = M x``."""
    import sympy as sp

    y, z, v, u = x = sp.symbols("y_e z v_e z_u")
    K1, K2, K3, R = (sp.nsimplify(a) for a in (k1, k2, k3, r_d))
    M11, M22, D22 = (sp.nsimplify(a) for a in (m11, m22, d22))
    rhs = [
        -K1 * R * y - R * z + v,
        R * (1 + K1**2) * y + (K1 * R - K2) * z + u - K1 * v,
        (M11 / M22) * R * K2 * z - (D22 / M22) * v - (M11 / M22) * R * u,
        -z + (M22 / M11) * v - K3 * u,
    ]
    weights = [1, 1, M22**2 / (M11**2 * R), 1]
    V2 = sum(w * s**2 for w, s in zip(weights, x, strict=True)) / 2
    rate = sp.expand(sum(sp.diff(V2, s) * f for s, f in zip(x, rhs, strict=True)))
    Q = -sp.hessian(rate, x) / 2
    q = min(np.linalg.eigvalsh(np.array(Q.evalf(30), dtype=float)))
    spread = np.sqrt(float(max(weights)) / float(min(weights)))
    M_norm = np.linalg.svd(np.array([[k1, 1.0, 0, 0], [1.0, 0, 0, 0]]), compute_uv=False)[0]
    return M_norm * spread * 2 * V_C / q + V_C / r_d, q


def test_lyapunov_bound_is_pinned_at_the_paper_gains():
    """12.6 m per m/s at the paper's gains (k1 = 1, k2 = k1 m11/m22, k3 = 3, r_d = 0.4, the paper's
    vehicle), from docs/model.md's construction done here. By hand: under (10), V2' = -x^T Q x with
    Q's (y_e, z, v_e) block [[k1 r_d, -k1^2 r_d/2, -1/2], [-k1^2 r_d/2, k2 - k1 r_d, 0],
    [-1/2, 0, m22 d22/(m11^2 r_d)]] = [[0.4, -0.2, -0.5], [-0.2, 1.1908, 0], [-0.5, 0, 8.2347]]
    and Q_{z_u z_u} = k3 = 3, so q = 0.3223; p = (1, 1, 0.98784, 1), sqrt(p_max/p_min) = 1.0061;
    ||M||_2 = golden ratio 1.6180 (M = [[1, 1], [1, 0]] on (y_e, z)); 1.6180 x 1.0061 x 2 / 0.3223 +
    1 / 0.4 = 10.10 + 2.50 = 12.60. Any change of the bound by more than 1e-9, looser or tighter,
    fails; so do other gains, on and off (10), and the bound is linear in V_C."""
    tie = 50.0 / 31.43
    want, q = _lyapunov_bound_from_the_page(1.0, tie, 3.0, 0.4, 1.0)
    assert q == pytest.approx(0.3223, abs=1e-4)
    assert want == pytest.approx(12.6007, abs=1e-4)
    got = theorem.lyapunov_bound(Gains(k1=1.0, k2=tie, k3=3.0, k4=2.0), 0.4, 1.0)
    assert got == pytest.approx(want, rel=1e-9)
    assert theorem.lyapunov_bound(Gains.tied(), 0.4, 0.3) == pytest.approx(0.3 * want, rel=1e-9)
    for k1, k2, k3, r_d in [(0.5, 0.5 * tie, 1.0, 0.3), (1.5, 1.5 * tie, 0.7, 0.9), (1.0, 1.4, 3.0, 0.4)]:
        want, q = _lyapunov_bound_from_the_page(k1, k2, k3, r_d, 0.5)
        assert q > 0
        assert theorem.lyapunov_bound(Gains(k1, k2, k3, 2.0), r_d, 0.5) == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("r_d", [1e-3, 1e-12, 1e-300, 5e-324])
def test_k1_interval_for_a_vanishing_turn_rate_is_finite_and_a_root_without_warnings(r_d):
    """As ``r_d -> 0`` the lower root tends to ``gamma / beta = m11^2 / (4 m22 d22)`` and the
    upper one grows like ``1 / sqrt(r_d)``; the trigonometric solution overflowed at 1e-300 (the
    fuzzed CLI found it) and lost digits of the lower root to cancellation before that."""
    import warnings

    v = Vehicle()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lo, hi = (float(x) for x in theorem.k1_interval(r_d, v))
    a = v.m11 - v.m22 * r_d
    beta, gamma = 4 * v.m22 * v.d22 * a, v.m11**2 * a
    # C(lo) = -alpha lo^3 + beta lo - gamma = 0, relative to its terms (alpha lo^3 is negligible)
    alpha = 2 * r_d * v.m22**2 * v.d22
    assert abs(-alpha * lo**3 + beta * lo - gamma) <= 1e-12 * (beta * lo + gamma)
    assert lo == pytest.approx(v.m11**2 / (4 * v.m22 * v.d22), rel=10 * r_d + 1e-14)
    upper = np.sqrt(beta / (2 * v.m22**2 * v.d22)) / np.sqrt(r_d)  # sqrt(beta / alpha), not overflowing
    assert np.isfinite(hi) and hi == pytest.approx(upper, rel=1e-3 + 10 * np.sqrt(r_d))
