"""Bad input found by a new user's trial, each refused in one line with exit code 2 before anything
is computed (the computations are replaced by a sentinel: reaching one is :class:`conftest.Ran`):
tolerances of the accuracy guard, an estimate's threshold, misspelt spec keys (with a
did-you-mean), and a ``--controller`` module looked up next to ``--spec``."""

import contextlib
import io
import tomllib

import pytest
from conftest import Ran, stop_before_computing

from auvjax import cli
from auvjax.studies import estimate, guard
from auvjax.studies import spec as spec_mod
from auvjax.systems import registry
from auvjax.systems.schema import InvalidInput

TINY = """name = "tiny"
[sim]
t_final = 2.0
dt = 0.05
guard_samples = 0
[grid]
k1 = { values = [1.0, 2.0] }
[random]
samples = 3
seed = 1
x0 = { uniform = [-1.0, 1.0] }
"""
#: A spec an estimate can draw from: [random] inputs at one point of everything else.
RARE = """name = "rare"
[sim]
t_final = 2.0
dt = 0.1
[random]
samples = 10
V_C = { uniform = [0.0, 0.5] }
"""
#: A law of one's own, the paper's with the current ignored (module names are unique to this file:
#: Python caches a module by name).
LAW = """from auvjax import Current, Params, Gains
from auvjax.systems.yang_li import control as paper_control


def control(y, model, *, k1=1.0, k2=1.59, k3=3.0, k4=2.0):
    return paper_control(y, Params(model.vehicle, Gains(k1, k2, k3, k4), Current(0.0, 0.0)))
"""


@pytest.fixture(scope="module")
def d(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad_input")
    files = {
        "tiny.toml": TINY,
        "rare.toml": RARE,
        "rare_remus.toml": RARE.replace("[sim]", '[system]\nplant = "remus100"\n[sim]'),
        "rare_line.toml": RARE.replace("[sim]", '[system]\ncontroller = "ilos"\nreference = "line"\n[sim]'),
        "rtol_neg.toml": TINY.replace("guard_samples = 0", "guard_rtol = -0.01"),
        "atol_neg.toml": TINY.replace("guard_samples = 0", "guard_atol = -1.0"),
        "atol_zero.toml": TINY.replace("guard_samples = 0", "guard_atol = 0.0"),
        "rtol_inf.toml": TINY.replace("guard_samples = 0", "guard_rtol = inf"),
        "samles.toml": TINY.replace("samples = 3", "samles = 3"),
    }
    for name, text in files.items():
        (d / name).write_text(text)
    (d / "specs").mkdir()
    (d / "specs" / "spec.toml").write_text("[base]\nV_C = 0.1\n")
    (d / "specs" / "bad_input_law.py").write_text(LAW)
    return d


def main(words, d):
    """``(exit code, stderr)`` of ``auvjax WORDS`` run in ``d``, every computation a sentinel."""
    err = io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        stop_before_computing(mp, d)
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            code = cli.main([str(w) for w in words])
    return code, err.getvalue().strip()


def refused(words, d) -> str:
    """The one line ``auvjax WORDS`` is refused with (exit code 2, before any compute)."""
    try:
        code, err = main(words, d)
    except Ran:
        pytest.fail(f"{words} reached its computation")
    assert code == 2 and len(err.splitlines()) == 1 and err.startswith("auvjax: error: "), err
    assert "Traceback" not in err
    return err


def parse(text):
    return spec_mod.parse(tomllib.loads(text), text=text)


# --- the accuracy guard's tolerances --------------------------------------------------------------

GUARD = [
    (
        "rtol_neg.toml",
        "[sim].guard_rtol must be a finite number >= 0 (0: the absolute tolerance alone), got -0.01",
    ),
    ("atol_neg.toml", "[sim].guard_atol must be a finite number > 0, got -1.0"),
    ("atol_zero.toml", "[sim].guard_atol must be a finite number > 0, got 0.0"),
    ("rtol_inf.toml", "[sim].guard_rtol must be a finite number, got inf"),
]


@pytest.mark.parametrize(("spec", "says"), GUARD, ids=[s for s, _ in GUARD])
def test_a_guard_tolerance_that_judges_nothing_or_everything_is_refused(spec, says, d):
    """A negative tolerance made every sampled case 'move' (and the warning blamed float32)."""
    assert says in refused(["sweep", spec, "--out", "o"], d)


def test_a_relative_tolerance_of_zero_is_the_absolute_one_alone():
    """(What a sweep with an accuracy judges by.)"""
    spec = parse(TINY.replace("guard_samples = 0", "guard_rtol = 0.0\nguard_atol = 0.05"))
    assert (spec.guard_rtol, spec.guard_atol) == (0.0, 0.05)


@pytest.mark.parametrize(("rtol", "atol", "says"), [(-0.01, 1e-3, "rtol"), (1e-2, -1.0, "atol")])
def test_the_guard_refuses_such_tolerances_from_python_too(rtol, atol, says):
    with pytest.raises(InvalidInput, match=f"^{says} must be a finite number"):
        guard.accuracy_guard(None, {}, None, None, None, rtol=rtol, atol=atol)


# --- an estimate's threshold -----------------------------------------------------------------------


def test_a_threshold_every_case_exceeds_is_refused_before_any_simulation(d):
    """--threshold -1 spent the whole budget to report P = 1."""
    err = refused(["estimate", "rare.toml", "--metric", "tail_pos_err", "--threshold", "-1", "--out", "o"], d)
    assert err == (
        "auvjax: error: --threshold must be > 0 for tail_pos_err, which is never negative "
        "(a threshold <= 0 leaves nothing to estimate: P = 1), got -1"
    )


#: The engine's metrics that are never negative: norms, peaks of |F|, a time, integrals of norms and
#: squares (+inf for a case that is not ok), a 6-DOF plant's excursions and times at a limit, a
#: path's cross- and along-track errors, mission completion (0 or 1) and time.
NONNEGATIVE = (
    "final_pos_err",
    "tail_pos_err",
    "tail_err",
    "peak_F_u",
    "peak_F_r",
    "settling_time",
    "iae_pos",
    "energy",
    "peak_err",
    "max_depth_err",
    "max_pitch",
    "max_roll",
    "t_fin_limit",
    "t_rpm_limit",
    "cross_track_err",
    "cross_track_rms",
    "turn_overshoot",
    "along_track_err",
    "mission_complete",
    "mission_time",
)


@pytest.mark.parametrize("metric", NONNEGATIVE)
def test_a_threshold_of_zero_is_refused_for_every_nonnegative_metric(metric, d):
    """On a spec whose System has the metric (REMUS 100 for the gauges, ILOS along a line for the
    path metrics): elsewhere it is NaN on every case, and refused for that first."""
    from auvjax.sim.integrate import GAUGE_METRICS, PATH_METRICS

    where = {
        **dict.fromkeys(GAUGE_METRICS, "rare_remus.toml"),
        **dict.fromkeys(PATH_METRICS, "rare_line.toml"),
    }
    spec = where.get(metric, "rare.toml")
    err = refused(["estimate", spec, "--metric", metric, "--threshold", "0", "--out", "o"], d)
    assert f"--threshold must be > 0 for {metric}" in err


def test_the_nonnegative_metrics_are_every_engine_metric_but_the_lyapunov_rise():
    """Error norms, peaks of |F|, times and integrals of squares are >= 0 (+inf when not ok); the
    largest step-to-step rise of V3 is <= 0 for the paper's law, so a negative threshold is a
    question there."""
    from auvjax.sim.integrate import METRIC_NAMES

    assert set(estimate.NONNEGATIVE) == set(NONNEGATIVE) == set(METRIC_NAMES) - {"max_V3_rise"}


def test_a_negative_threshold_of_a_metric_that_may_be_negative_runs(d):
    with pytest.raises(Ran):
        main(["estimate", "rare.toml", "--metric", "max_V3_rise", "--threshold", "-1", "--out", "o"], d)


# --- misspelt spec keys: a did-you-mean ------------------------------------------------------------

PLOT = "[grid]\nk1 = { values = [1.0] }\nV_C = { values = [0.0] }\n[[plot]]\n"
LINE = "kind = 'line'\nx = 'k1'\n"
MISSPELT = [
    (
        "[random]\nsamles = 64\nx0 = { uniform = [0.0, 1.0] }",
        "unknown key [random].samles; did you mean samples?",
    ),
    ("[random]\nseeed = 3\nx0 = { uniform = [0.0, 1.0] }", "unknown key [random].seeed; did you mean seed?"),
    (
        "[random]\nsamples = 2\nV_c = { uniform = [0.0, 1.0] }",
        "unknown input [random].V_c; did you mean V_C?",
    ),
    ("[random]\nx0 = { unifrom = [0.0, 1.0] }", "got {'unifrom': [0.0, 1.0]}; did you mean uniform?"),
    ("[sim]\nt_fianl = 2.0", "unknown key [sim].t_fianl; did you mean t_final?"),
    ("[sim]\nguard_rtl = 0.1", "unknown key [sim].guard_rtl; did you mean guard_rtol?"),
    ("[base]\nm111 = 50.0", "unknown input [base].m111; did you mean m11?"),
    ("[grid]\nk11 = 3", "unknown input [grid].k11; did you mean k1?"),
    ("[grid]\nk11 = { values = [1.0] }", "unknown input [grid].k11; did you mean k1?"),
    ("[grid]\ncontroler = { values = ['ilos'] }", "unknown input [grid].controler; did you mean controller?"),
    ("[grid]\nk1 = { linspce = [0.5, 2.0, 3] }", "got {'linspce': [0.5, 2.0, 3]}; did you mean linspace?"),
    ("[system]\nkernl = 'auto'", "unknown key [system].kernl; did you mean kernel?"),
    ("[system]\nkernel = 'generc'", "got 'generc'; did you mean generic?"),
    ("[system]\ncontroller = 'yang-li'", "unknown controller 'yang-li'; did you mean yang-li-2016?"),
    ("[systm]\ncontroller = 'ilos'", "unknown key systm; did you mean system?"),
    (
        PLOT + LINE + "metrc = 'success'",
        "unknown key [[plot]] #1 metrc; did you mean metric?",
    ),
    (
        PLOT + "kind = 'lin'\nx = 'k1'\nmetric = 'success'",
        "got 'lin'; did you mean line?",
    ),
    (
        PLOT + LINE + "metric = 'tail_pos_er'",
        "got 'tail_pos_er'; did you mean tail_pos_err?",
    ),
    (
        PLOT + "kind = 'line'\nx = 'k_1'\nmetric = 'success'",
        "got 'k_1'; did you mean k1?",
    ),
    (
        PLOT + LINE + "metric = 'success'\nreduce = 'maen'",
        "got 'maen'; did you mean mean?",
    ),
    (
        PLOT + LINE + "metric = 'success'\nwhere = { V_c = 0.0 }",
        "where.V_c must be a [grid] axis other than the plot's own; did you mean V_C?",
    ),
]


@pytest.mark.parametrize(("text", "says"), MISSPELT, ids=[s.split(";")[0] for _, s in MISSPELT])
def test_a_misspelt_name_is_refused_with_the_name_it_is_closest_to(text, says):
    with pytest.raises(InvalidInput) as exc:
        parse(text)
    message = str(exc.value)
    assert says in message and len(message.splitlines()) == 1, message


def test_a_name_close_to_nothing_gets_no_guess():
    with pytest.raises(InvalidInput) as exc:
        parse("[base]\nspeed = 1.0")
    assert str(exc.value).startswith("unknown input [base].speed (allowed: ") and "did you mean" not in str(
        exc.value
    )


def test_the_cli_refuses_a_misspelt_random_key_in_one_line(d):
    """It read '[random].samles must be a table, got 3'."""
    err = refused(["sweep", "samles.toml", "--out", "o"], d)
    assert err.startswith("auvjax: error: unknown key [random].samles; did you mean samples?")


# --- a --controller module next to --spec ----------------------------------------------------------


def test_a_controller_flag_is_looked_up_next_to_the_spec(d):
    """check, run from another folder, found the module only in the working directory."""
    with pytest.raises(Ran):  # it resolved, and reached its computation
        main(["check", "--controller", "bad_input_law:control", "--spec", "specs/spec.toml", "--out", "o"], d)


def test_a_controller_module_found_nowhere_says_where_it_looked(d):
    err = refused(
        ["check", "--controller", "no_such_law:control", "--spec", "specs/spec.toml", "--out", "o"], d
    )
    assert err == (
        f"auvjax: error: controller 'no_such_law:control': no module 'no_such_law' (looked in "
        f"{d / 'specs'}, then {d}, then on sys.path)"
    )


def test_the_working_directory_is_looked_in_after_the_spec(d, tmp_path):
    (tmp_path / "bad_input_law_cwd.py").write_text(LAW)
    found = registry.resolve_controller("bad_input_law_cwd:control", (d / "specs", tmp_path))
    assert found.gains == (("k1", 1.0), ("k2", 1.59), ("k3", 3.0), ("k4", 2.0))


def test_tune_looks_up_a_controller_flag_next_to_the_spec(d):
    """tune, run from another folder, found the module only in the working directory."""
    (d / "specs" / "tune.toml").write_text("[random]\nsamples = 8\nV_C = { uniform = [0.0, 0.3] }\n")
    with pytest.raises(Ran):  # it resolved, and reached its computation
        main(["tune", "specs/tune.toml", "--controller", "bad_input_law:control", "--out", "o"], d)
