"""Certified tubes (auvjax certify): the model they certify is the engine's, the bound contains
every sampled trajectory and is exact where the method says it is, the Taylor-model core contains
known reachable sets and approaches them as cells refine, and the CLI writes and refuses."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from auvjax import cli
from auvjax.sim.config import Horizon
from auvjax.studies import certify as ct

SHORT = dict(horizon=Horizon(10.0, 0.05, 5.0))


def test_x_coordinates_reproduce_the_engines_rk4_steps():
    """Steps 1-2 of the method: A(r_e, v_d) is the engine's right-hand side, and the engine's RK4
    steps are the step matrices of the four stage matrices at the heading's exact stage values."""
    cfg = ct.CertifyConfig(**SHORT)
    mats = ct.system_matrices(cfg)
    rng = np.random.default_rng(1)
    k = ct._coeffs(cfg)
    for _ in range(5):
        X = np.append(rng.normal(size=8), 1.0)
        r, v = rng.normal(size=2)
        A = mats[0] + r * mats[1] + v * mats[2] + r * v * mats[3]
        np.testing.assert_allclose(A @ X, np.asarray(ct.x_rhs(jnp.asarray(X), r, v, cfg, k)), atol=1e-12)

    a, v_d, heading = ct.upstream(cfg)
    cases = np.column_stack([rng.uniform(-0.5, 0.5, (6, 6)), np.ones(6), rng.uniform(0, 6, 6)])
    x, kk = ct.engine_state(cases, cfg)  # V_C = 1: the carriers are u_c, v_c
    X = np.asarray(ct.from_engine(x, cfg))
    y0 = cases[:, 4:6]
    for n in range(40):
        P = [
            np.asarray(
                ct.step_matrix(ct.stage_matrices(jnp.asarray(a[n] @ y), jnp.asarray(v_d[n]), mats), cfg.dt)
            )
            for y in y0
        ]
        X = np.stack([P[i] @ X[:, i] for i in range(6)], axis=1)
        x = ct._step(x, kk, cfg.dt)
        np.testing.assert_allclose(X, np.asarray(ct.from_engine(x, cfg)), atol=1e-11)
        np.testing.assert_allclose(heading[n + 1] @ y0.T, np.stack([x.psi_e, x.r - cfg.r_d]), atol=1e-12)


@pytest.mark.parametrize("beta", [(0.0, 2 * math.pi), pytest.param((0.5, 2.0), marks=pytest.mark.slow)])
def test_without_heading_uncertainty_the_bound_is_the_exact_worst_case(beta):
    """With psi_e(0) and every velocity error fixed the loop is linear in what is left: the tube
    equals the brute-force maximum over the box's corners and the current set's extreme points
    (its circle or arc) to within the direction grid's factor, with no remainder."""
    cfg = ct.CertifyConfig(**SHORT, vc_max=0.3, psi_box=0.0, vel_box=0.0, beta_min=beta[0], beta_max=beta[1])
    tb = ct.tube(cfg, ode=False)  # (RK4's steps: the ODE's tube adds its truncation error)
    assert np.all(tb.deviation <= 1e-10 * tb.at_steps)  # no remainder but the rounding's
    m = 720
    if cfg.full_circle:
        betas = np.linspace(0, 2 * math.pi, m, endpoint=False)
    else:
        betas = np.linspace(*beta, m)
    grid = (
        np.array(np.meshgrid([-0.5, 0.5], [-0.5, 0.5], [0.0, cfg.vc_max], betas, indexing="ij"))
        .reshape(4, -1)
        .T
    )
    cases = np.zeros((len(grid), 8))
    cases[:, [0, 1, 6, 7]] = grid
    peaks, _ = ct.simulate_cases(cases, cfg)
    assert np.all(peaks <= tb.bound)
    spacing = math.pi / m if cfg.full_circle else (beta[1] - beta[0]) / (2 * (m - 1))
    slack = 1 / math.cos(math.pi / cfg.directions) / math.cos(spacing)
    assert np.all(tb.bound <= peaks * slack * (1 + 1e-8) + 1e-8)


@pytest.mark.parametrize(
    "kw, shrink",
    [
        (dict(), 0.97),
        # twice the heading box on the same 4 x 4 cells: a looser tube (12 cm of remainder at t = 0)
        pytest.param(
            dict(beta_min=0.5, beta_max=2.0, vc_max=0.5, psi_box=0.4, pos_box=1.0),
            0.9,
            marks=pytest.mark.slow,
        ),
    ],
    ids=["paper-box", "arc-of-currents"],
)
def test_no_sampled_trajectory_leaves_the_tube_and_a_shrunk_tube_is_caught(kw, shrink):
    """1e5 engine trajectories from the box and the current set, its corners first, never exceed
    the tube; the same check run on a tube shrunk by a few per cent finds violations."""
    cfg = ct.CertifyConfig(**SHORT, partitions=(4, 4), **kw)
    tb = ct.tube(cfg)
    cases = ct.draw(cfg, 100_000, seed=3)
    n_corners = 512 if cfg.full_circle else 320
    assert np.all(
        np.abs(cases[:n_corners, :6])
        == [1.0, 1.0, 0.2, 0.2, cfg.psi_box, 0.2] * np.array([cfg.pos_box] * 2 + [1] * 4)
    )
    peaks, _ = ct.simulate_cases(cases, cfg)
    assert np.all(peaks <= tb.at_steps), (peaks - tb.at_steps).max()
    assert np.any(peaks > shrink * tb.at_steps)
    assert np.all(tb.at_steps <= tb.bound)


@pytest.mark.parametrize("basis", ["modal-box", pytest.param("identity", marks=pytest.mark.slow)])
def test_every_basis_is_sound_and_the_modal_one_is_tightest(basis):
    """Boxes are sound too and slightly tighter in the first steps, but they wrap as the loop
    rotates: by 20 s the modal 2-norm bound is far tighter (1.5 m against 69 and 109 m here)."""
    cfg = ct.CertifyConfig(horizon=Horizon(20.0, 0.05, 5.0), partitions=(2, 2), basis=basis)
    tb = ct.tube(cfg)
    modal = ct.tube(ct._replace(cfg, basis="modal"))
    peaks, _ = ct.simulate_cases(ct.draw(cfg, 5000, seed=4), cfg)
    assert np.all(peaks <= tb.bound)
    assert modal.ultimate(cfg.tail) < tb.ultimate(cfg.tail) / 10  # boxes wrap; the modal 2-norm does not


def _reach(A0, A1, x0, lo, hi, cells, h, n):
    """propagate() on X' = (A0 + theta A1) X, theta in [lo, hi] split into ``cells``: the upper
    bound on |X_n| at every step."""
    m = len(A0)
    mats = jnp.asarray(np.stack([A0, A1, np.zeros_like(A0), np.zeros_like(A0)]))
    sys = ct.Linear(mats, jnp.asarray(np.tile([[1.0, 0.0]], (n, 4, 1))), jnp.zeros((n, 4)), h)
    width = (hi - lo) / cells
    half = np.array([width / 2, 0.0])

    def emit(Psi, J, eps):
        ends = [jnp.linalg.norm(Psi[:, 0] + s * half[0] * J[0, :, 0]) for s in (-1, 1)]
        return jnp.maximum(*ends) + eps[0, 0]

    def cell(c):
        Psi0, J0, eps0 = jnp.asarray(x0.reshape(m, 1)), jnp.zeros((2, m, 1)), jnp.zeros((1, 1))
        return ct.propagate(sys, jnp.stack([c, 0.0]), half, Psi0, J0, eps0, np.eye(m), [list(range(m))], emit)

    centres = jnp.asarray(lo + width * (np.arange(cells) + 0.5))
    return np.asarray(jax.jit(jax.vmap(cell))(centres)).max(axis=0)


@pytest.mark.parametrize(
    "A0, A1",
    [(np.array([[0.0]]), np.array([[-1.0]])), (-0.3 * np.eye(2), np.array([[0.0, 1.0], [-1.0, 0.0]]))],
    ids=["decay-at-an-uncertain-rate", "rotation-at-an-uncertain-rate"],
)
def test_a_linear_system_with_a_known_reachable_set_is_contained_and_approached(A0, A1):
    """x' = (A0 + theta A1) x with theta in [0.5, 1.5]: RK4's exact reachable |x_n| is
    |x0| max over theta of |x_n(theta)| (brute force over a fine theta grid); the bound contains
    it and its excess shrinks like the square of the cell width (a first-order model)."""
    h, n, lo, hi = 0.1, 60, 0.5, 1.5
    x0 = np.ones(len(A0)) / math.sqrt(len(A0))
    thetas = np.linspace(lo, hi, 2001)
    P = jax.vmap(lambda th: ct.step_matrix(jnp.tile(A0 + th * A1, (4, 1, 1)), h))(jnp.asarray(thetas))
    x, exact = np.tile(x0, (len(thetas), 1)), [1.0]
    for _ in range(n):
        x = np.einsum("tij,tj->ti", np.asarray(P), x)
        exact.append(np.linalg.norm(x, axis=1).max())
    exact = np.array(exact)
    excess = []
    for cells in (1, 2, 4, 8):
        b = _reach(A0, A1, x0, lo, hi, cells, h, n)
        assert np.all(b >= exact * (1 - 1e-12))
        excess.append((b - exact).max())
    assert all(e2 < e1 / 3 for e1, e2 in zip(excess, excess[1:], strict=False)), excess


def test_the_samples_tail_is_the_tubes_tail_window():
    """A tail that is not a whole number of steps: the samples' tail maxima and the tube's
    ultimate bound cover the same steps (the first with t >= t_final - tail)."""
    cfg = ct.CertifyConfig(horizon=Horizon(10.0, 0.03, 3.01), partitions=(1, 1))
    cases = ct.draw(cfg, 7, seed=5, corners=False)
    _, tails = ct.simulate_cases(cases, cfg)
    start = ct.tail_start(cfg.t_final, cfg.tail, cfg.steps[1])
    assert start * cfg.steps[1] >= cfg.t_final - cfg.tail > (start - 1) * cfg.steps[1]
    np.testing.assert_allclose(tails, ct.series(cases, cfg)[start:].max(axis=0), rtol=1e-12)


def test_arc_support_is_the_maximum_over_the_arc():
    rng = np.random.default_rng(2)
    for _ in range(200):
        g = rng.normal(size=2)
        lo = rng.uniform(-10, 10)
        hi = lo + rng.uniform(0, 7)
        phi = np.linspace(lo, hi, 20001)
        brute = np.max(g[0] * np.cos(phi) + g[1] * np.sin(phi))
        got = float(ct.arc_support(g[0], g[1], lo, hi))
        assert brute <= got + 1e-12 and got <= brute + 1e-6


def test_the_paper_box_is_certified_within_the_goal_of_the_worst_case_found():
    """The issue's goal: V_C <= 0.2, A = 0.5, P = 0.2, W = 0.2, the paper's gains: a certified
    ultimate bound within 1.5x of the largest value sampled or searched (Lyapunov's is 4.4x)."""
    cfg = ct.CertifyConfig(horizon=Horizon(40.0, 0.02, 16.0))
    tb = ct.tube(cfg)
    found = ct.worst_found(cfg, samples=1000, restarts=4, steps=10)
    lyap, analytic = ct.reference_bounds(cfg, cfg.vc_max)
    assert np.all(found["peaks"] <= tb.bound)
    assert found["worst"] <= tb.ultimate(cfg.tail) <= 1.5 * found["worst"]
    assert tb.ultimate(cfg.tail) < lyap
    assert analytic <= found["worst"] * 1.01  # the asymptotic gain is reached by the worst case


def _cli(capsys, *words):
    code = cli.main(["certify", *words])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_writes_the_tube_and_the_sandwich(tmp_path, capsys):
    out = tmp_path / "c"
    words = ["--dt", "0.05", "--partitions", "2", "--samples", "300", "--no-progress"]
    code, stdout, err = _cli(
        capsys, *words, "--restarts", "2", "--search-steps", "2", "--sandwich", "0.3", "--out", str(out)
    )
    assert code == 0, err
    rec = json.loads((out / "certify.json").read_text())
    for key in ("t", "pos_err_bound", "ultimate_bound", "soundness", "settings", "partitions", "wall_time_s"):
        assert key in rec
    assert rec["stability"]["verdict"] == "converges"
    assert rec["covers"] == ["rk4-steps", "ode", "rounding", "for-ever"] and rec["not_covered"] == []
    assert len(rec["t"]) == len(rec["pos_err_bound"]) and rec["t"][-1] == pytest.approx(80.0)
    assert rec["samples_inside"] and rec["found"]["worst"] <= rec["ultimate_bound"]
    assert [r["V_C"] for r in rec["sandwich"]] == [0.3]
    assert all(r["found"] <= r["certified"] for r in rec["sandwich"])
    assert (out / "tube.png").stat().st_size > 10_000 and (out / "sandwich.png").stat().st_size > 10_000
    assert "certified" in stdout


def test_a_tube_on_a_short_horizon_or_an_unstable_loop_gives_no_ultimate_bound(tmp_path, capsys):
    """8 s, where the slowest mode needs 21 s to decay: the tube is kept (it bounds [0, 8] s) but no
    ultimate bound is printed as valid, exit 1; likewise for a loop whose linearisation is unstable
    (the weakly damped vehicle at r_d = 0.4), whose tube grows."""
    short = ["--t-final", "8", "--tail", "4", "--dt", "0.05", "--partitions", "2", "--samples", "50"]
    code, stdout, err = _cli(
        capsys, *short, "--restarts", "0", "--sandwich", "", "--out", str(tmp_path / "s")
    )
    rec = json.loads((tmp_path / "s" / "certify.json").read_text())
    assert code == 1 and rec["ultimate_bound"] is None and rec["stability"]["verdict"] == "undecided"
    assert "no ultimate bound" in stdout and "certified" not in stdout.split("no ultimate bound")[0]
    weak = ["--m11", "31.9", "--m22", "60.5", "--m33", "7.45", "--d11", "1.6", "--d22", "3", "--d33", "7.5"]
    words = [*weak, "--ud", "1.5", "--dt", "0.05", "--partitions", "2", "--samples", "50", "--restarts", "0"]
    code, stdout, err = _cli(capsys, *words, "--sandwich", "", "--out", str(tmp_path / "w"))
    rec = json.loads((tmp_path / "w" / "certify.json").read_text())
    assert code == 1 and rec["ultimate_bound"] is None and rec["stability"]["verdict"] == "does-not-converge"
    assert rec["stability"]["evidence"]["tube_growth_into_tail"] > 1  # the tube itself grows
    assert rec["samples_inside"] and "no ultimate bound exists" in stdout


@pytest.mark.parametrize(
    "words, says",
    [
        (["--partitions", "0"], "--partitions"),
        (["--partitions", "1", "2", "3"], "--partitions"),
        (["--psi-box", "4"], "--psi-box"),
        (["--pos-box", "-1"], "--pos-box"),
        (["--beta-min", "2", "--beta-max", "1"], "--beta-min"),
        (["--partitions", "200", "--dt", "0.01"], "cell-steps"),
        (["--sandwich", "0.1,abc"], "--sandwich"),
        (["--basis", "nope"], "--basis"),
        (["--rd", "0"], "r_d"),
        (["--tail", "100", "--t-final", "10"], "--tail"),
    ],
)
def test_cli_refuses_bad_settings_in_one_line(tmp_path, capsys, words, says):
    code, _, err = _cli(capsys, *words, "--out", str(tmp_path / "x"))
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and says in err, err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    "text, says",
    [
        ("[base]\nF_u_max = 250.0\n", "saturation"),
        ("[base]\nm22_factor = 1.1\n", "m22_factor"),
        ("[system]\ncontroller = 'ilos'\n", "controller ilos"),
    ],
)
def test_cli_refuses_a_spec_whose_loop_it_does_not_certify(tmp_path, capsys, text, says):
    """A spec's [base] may give the vehicle; a stressor or another controller there would
    otherwise be silently left out of the certificate."""
    spec = tmp_path / "s.toml"
    spec.write_text(text)
    code, _, err = _cli(capsys, "--spec", str(spec), "--out", str(tmp_path / "x"))
    assert code == 2 and len(err.strip().splitlines()) == 1 and says in err, err
    assert not (tmp_path / "x").exists()


def test_without_restarts_the_worst_case_found_is_the_sampled_one():
    cfg = ct.CertifyConfig(horizon=Horizon(8.0, 0.05, 4.0), partitions=(2, 2))
    found = ct.worst_found(cfg, samples=20, restarts=0, steps=5, seed=3)
    assert found["searched"] == -np.inf and found["history"] == []  # no gradient ascent without a start
    assert found["worst"] == found["sampled"]
    cases = ct.draw(cfg, 20, 3)
    _, tails = ct.simulate_cases(cases, cfg)
    worst = cases[np.argmax(tails)]
    assert found["worst_case"] == dict(zip(ct.CASE_NAMES, map(float, worst), strict=True))


def test_the_bound_after_t_final_holds_for_ever_and_is_the_exact_steady_state():
    """The invariant set after t_final: trajectories run ten times as long never exceed it from
    t_final on, and it is within 0.5% of the RK4 loop's exact steady-state worst case (the analytic
    bound), which the samples reach."""
    cfg = ct.CertifyConfig(horizon=Horizon(20.0, 0.05, 10.0), partitions=(2, 2))
    tb = ct.tube(cfg)
    long = ct._replace(cfg, horizon=Horizon(200.0, 0.05, 180.0))
    peaks, _ = ct.simulate_cases(ct.draw(long, 3000, seed=6), long)
    after = peaks[cfg.steps[0] :]
    _, analytic = ct.reference_bounds(cfg, cfg.vc_max)
    assert np.all(after <= tb.after), (after.max(), tb.after)
    # RK4's steps alone: within 0.5% of the exact steady state; with the ODE at every time the
    # between-step term (h/2) |p'| adds 1.7% at dt = 0.05
    rk4_after = ct.tube(cfg, ode=False).after
    assert analytic * 0.999 <= after.max() <= rk4_after <= analytic * 1.005
    assert rk4_after <= tb.after <= analytic * 1.03
    # the ODE (scipy) at every time from t_final on: 16 of the box's corners, 4 samples per step
    times, p = _ode_positions(long, ct.draw(long, 16, seed=6), per_step=4)
    assert np.all(p[times >= cfg.t_final] <= tb.after), (p[times >= cfg.t_final].max(), tb.after)
    assert tb.ultimate(cfg.tail) == max(tb.window(cfg.tail), tb.after)
    # the steady-state basis is sound at every step too, and tighter than the plain one late
    peaks_h, _ = ct.simulate_cases(ct.draw(cfg, 3000, seed=6), cfg)
    assert np.all(peaks_h <= tb.bound)


def test_without_an_invariant_set_there_is_no_ultimate_bound():
    """A horizon so short that what is left of the transient keeps the invariant set from being
    shown would have no bound for ever; the diagnosis says so rather than report the window's."""
    cfg = ct.CertifyConfig(horizon=Horizon(10.0, 0.05, 5.0), partitions=(2, 2))
    tb = ct.tube(cfg)
    bad = ct.Tube(tb.t, tb.bound, tb.centre, tb.deviation, tb.cells, tb.seconds, math.inf)
    st = ct.diagnose(cfg, bad)
    assert st.verdict != "converges" and bad.ultimate(cfg.tail) == math.inf


# -- the ODE: against scipy's integration of the engine's right-hand side ----------------------


def _ode_positions(cfg, cases, per_step=20):
    """``|(x_e, y_e)|`` of the engine's right-hand side (:func:`auvjax.systems.errorsystem.rhs`,
    the full state, heading included) integrated by scipy's DOP853 (rtol = atol = 1e-12) from
    ``cases``, sampled ``per_step`` times per RK4 step: ``(times, |p|)`` ``(s,)``, ``(s, cases)``."""
    from scipy.integrate import solve_ivp

    from auvjax.systems.errorsystem import ErrorState, rhs

    n, h = cfg.steps
    with jax.enable_x64(True):
        x0, k = ct.engine_state(cases, cfg)
        m = len(cases)

        @jax.jit
        def f(y):
            dx, _ = rhs(ErrorState(*y.reshape(len(ErrorState._fields), m)), k)
            return jnp.concatenate([jnp.ravel(d) for d in dx])

        y0 = np.concatenate([np.ravel(v) for v in x0])
        times = np.linspace(0.0, n * h, n * per_step + 1)
        sol = solve_ivp(lambda t, y: np.asarray(f(jnp.asarray(y))), (0.0, n * h), y0, method="DOP853",
                        t_eval=times, rtol=1e-12, atol=1e-12)  # fmt: skip
    assert sol.success
    y = sol.y.reshape(len(ErrorState._fields), m, -1)
    return times, np.hypot(y[0], y[1]).T


def _interval_of(times, h):
    """The tube's entry for each time: ``n`` with ``t`` in ``[t_{n-1}, t_n]`` (``bound[n]``)."""
    return np.clip(np.ceil(times / h - 1e-9).astype(int), 0, None)


def test_the_odes_trajectories_stay_inside_the_tube_at_and_between_the_steps():
    """The tube is a statement about the ODE: 200 cases (the box's corners first) integrated by
    scipy to 1e-12 and sampled 20 times per RK4 step never leave ``bound`` over the interval
    containing each sample, nor ``at_steps`` at the step times; the tube is RK4's moved by its
    truncation error and the times between steps only (about 1% and 3% at dt = 0.05 here)."""
    cfg = ct.CertifyConfig(horizon=Horizon(6.0, 0.05, 3.0), partitions=(2, 2))
    tb = ct.tube(cfg)
    assert tb.ode
    rk4 = ct.tube(cfg, ode=False)
    times, p = _ode_positions(cfg, ct.draw(cfg, 200, seed=7))
    n = _interval_of(times, cfg.dt)
    assert np.all(p <= tb.bound[n][:, None]), (p - tb.bound[n][:, None]).max()
    on_steps = slice(None, None, 20)
    assert np.all(p[on_steps] <= tb.at_steps[:, None])
    assert np.all(rk4.bound <= tb.at_steps) and np.all(tb.at_steps <= rk4.bound * 1.02)
    assert np.all(tb.at_steps <= tb.bound) and np.median(tb.bound / tb.at_steps) < 1.05
    assert p.max() > 0.5 * tb.bound.max()  # (the samples reach the tube's scale)


#: No heading uncertainty and a fine direction grid: RK4's tube is its exact worst case (to 3e-7),
#: so RK4's error decides; dt = 0.2 is a stable RK4 step for this loop (``rk4_step_growth`` < 1).
EXACT = dict(
    horizon=Horizon(6.0, 0.2, 3.0), partitions=(1, 1), psi_box=0.0, vel_box=0.0, vc_max=0.2, directions=4096
)


def test_without_the_truncation_error_or_the_times_between_steps_the_ode_leaves_the_tube(monkeypatch):
    """The check bites. The box's position corners at the largest current in 128 directions: the
    ODE stays inside the tube; with Delta_n zeroed (the tube of RK4's steps, then its exact worst
    case) the ODE's values leave it at some step times (by 2e-5 m), and its values between the
    steps leave the larger of the two ends' step bounds by far more (4e-4 m): what the between-step
    term (h/2) L_n covers."""
    cfg = ct.CertifyConfig(**EXACT)
    growth, _ = ct.rk4_step_growth(cfg)
    assert growth < 1
    betas = np.linspace(0, 2 * math.pi, 128, endpoint=False)
    grid = np.meshgrid([-0.5, 0.5], [-0.5, 0.5], [0.2], betas, indexing="ij")
    cases = np.zeros((512, 8))
    cases[:, [0, 1, 6, 7]] = np.array(grid).reshape(4, -1).T
    times, p = _ode_positions(cfg, cases)
    n = _interval_of(times, cfg.dt)
    tb = ct.tube(cfg)
    assert np.all(p <= tb.bound[n][:, None]) and np.all(p[::20] <= tb.at_steps[:, None])
    real = ct.ode_defect

    def no_delta(cfg_, mats=None, **kw):
        d = real(cfg_, mats, **kw)
        return {**d, "delta": np.zeros_like(d["delta"])}

    monkeypatch.setattr(ct, "ode_defect", no_delta)
    cut = ct.tube(cfg)
    at_steps = p[::20].max(axis=1) - cut.at_steps
    assert np.sum(at_steps > 0) > 0, at_steps.max()
    ends = np.maximum(cut.at_steps[np.maximum(n - 1, 0)], cut.at_steps[n])
    between = (p.max(axis=1) - ends)[n > 0]
    assert between.max() > 10 * at_steps.max() > 0


def _exact_flow(mats, H, lam, v_star, y, t0, h):
    """``Phi`` over ``[t0, t0 + h]`` of ``X' = A(r_e(t), v_d(t)) X``, the heading ``expm(H t) y`` and
    ``v_d = v* (1 - exp(-lam t))`` exact, by scipy's DOP853 on the 9 x 9 matrix ODE (to 1e-13)."""
    from scipy.integrate import solve_ivp
    from scipy.linalg import expm

    def f(t, P):
        r, v = (expm(H * t) @ y)[1], v_star * (1 - math.exp(-lam * t))
        return ((mats[0] + r * mats[1] + v * mats[2] + r * v * mats[3]) @ P.reshape(9, 9)).ravel()

    sol = solve_ivp(f, (t0, t0 + h), np.eye(9).ravel(), method="DOP853", rtol=1e-13, atol=1e-15)
    return sol.y[:, -1].reshape(9, 9)


def test_delta_bounds_the_exact_flows_difference_from_rk4s_step_and_is_not_far_above_it():
    """``ode_defect``'s Delta_n against the exact flow ``Phi_n`` (scipy) minus the engine's RK4 step
    ``P_n`` (stage values from RK4's heading and v_d) at heading corners and inside the box, at a
    few steps, dt = 0.02 and 0.2: Delta_n >= |Phi_n - P_n| entrywise, and within 1e3 of it where
    the difference is visible (measured: 1.2x to 9x)."""
    for dt in (0.02, 0.2):
        cfg = ct.CertifyConfig(horizon=Horizon(6.0, dt, 3.0))
        mats = ct.system_matrices(cfg)
        d = ct.ode_defect(cfg, mats)
        n, h = cfg.steps
        a, v_rk, _ = ct.upstream(cfg)
        H = np.array([[0.0, 1.0], [-1.0, -float(cfg.gains.k4)]])
        veh = cfg.vehicle
        lam, v_star = veh.d22 / veh.m22, -veh.m11 * cfg.u_d * cfg.r_d / veh.d22
        for y in ([0.2, 0.2], [-0.2, 0.2], [0.07, -0.13]):
            y = np.array(y)
            for i in (0, 3, n - 1):
                Phi = _exact_flow(mats, H, lam, v_star, y, i * h, h)
                stages = ct.stage_matrices(jnp.asarray(a[i] @ y), jnp.asarray(v_rk[i]), mats)
                diff = np.abs(Phi - np.asarray(ct.step_matrix(stages, h)))
                assert np.all(diff <= d["delta"][i]), (dt, i, (diff - d["delta"][i]).max())
                seen = diff > 1e-3 * diff.max()
                assert np.all(d["delta"][i][seen] <= 1e3 * diff[seen])


@pytest.mark.parametrize("k4", [0.5, 2.0, 3.0])
def test_the_heading_flow_in_closed_form_is_scipys_expm(k4):
    """Under-, critically and over-damped heading loops: the closed form equals scipy's expm."""
    from scipy.linalg import expm

    H = np.array([[0.0, 1.0], [-1.0, -k4]])
    t = np.linspace(0.0, 60.0, 25)
    ref = np.stack([expm(H * s) for s in t])
    assert np.abs(ct.heading_flow(H, t) - ref).max() <= 1e-13 * np.abs(ref).max()
