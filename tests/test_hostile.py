"""Hostile input found by a new user's review, each refused in one line with exit code 2 before
anything is computed (the computations are replaced by a sentinel: reaching one fails the test)."""

import contextlib
import io
import math

import pandas as pd
import pytest
from conftest import Ran, stop_before_computing

from auvjax import cli
from auvjax.sim import config
from auvjax.studies import iss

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


@pytest.fixture(scope="module")
def d(tmp_path_factory):
    d = tmp_path_factory.mktemp("hostile")
    files = {
        "seed_neg.toml": TINY.replace("seed = 1", "seed = -1"),
        "seed_big.toml": TINY.replace("seed = 1", "seed = 4294967296"),
        "dt_sub.toml": TINY.replace("dt = 0.05", "dt = 1e-320"),
        "dt_f32.toml": TINY.replace("t_final = 2.0", "t_final = 1e-300").replace("dt = 0.05", "dt = 1e-300"),
        "x0_big.toml": TINY.replace("[grid]", "[base]\ny0 = 1e308\n[grid]"),
        "m11_big.toml": TINY.replace("[grid]", "[base]\nm11 = 1e308\n[grid]"),
        "k1_big.toml": TINY.replace("values = [1.0, 2.0]", "values = [1.0, 1e300]"),
        "limit_big.toml": TINY.replace("[grid]", "[base]\nF_u_max = 1e15\n[grid]"),
        "ragged.csv": "k1,k2,k3,k4,r_d\n1,1.59,3,2,0.4,5\n",
        "short.csv": "k1,k2,k3,k4,r_d\n1,1.59,3,2,0.4\n\n1,1.59,3\n",  # (a blank line counted)
        "bom.toml": "\ufeff" + TINY,
    }
    for name, text in files.items():
        (d / name).write_text(text)
    (d / "folder").mkdir()
    return d


def main(words, d):
    """``(exit code, stderr)`` of ``auvjax WORDS`` in this process, every computation a sentinel."""
    err = io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        stop_before_computing(mp, d)
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            code = cli.main([str(w) for w in words])
    return code, err.getvalue().strip()


ESTIMATE = ["--metric", "tail_pos_err", "--threshold", "1"]
REFUSED = [
    (["sweep", "seed_neg.toml", "--out", "o"], "[random].seed must be an integer in [0, 4294967295]"),
    (["sweep", "seed_big.toml", "--out", "o"], "[random].seed must be an integer in [0, 4294967295]"),
    (["check", "--seed", "-1", "--out", "o"], "--seed must be an integer in [0, 4294967295]"),
    (["certify", "--seed", "99999999999", "--out", "o"], "--seed must be an integer"),
    (["falsify", "--seed", "-1", "--out", "o"], "--seed must be an integer"),
    (["sweep", "dt_sub.toml", "--out", "o"], "[sim].dt must be at least"),
    (["sweep", "dt_f32.toml", "--out", "o"], "the smallest float32 step"),
    (["sweep", "x0_big.toml", "--out", "o"], "y0 must be at most 1e+12 in magnitude"),
    (["sweep", "m11_big.toml", "--out", "o"], "m11 must be at most 1e+12 in magnitude"),
    (["sweep", "k1_big.toml", "--out", "o"], "k1 must be at most 1e+12 in magnitude"),
    (["sweep", "limit_big.toml", "--out", "o"], "quantities overflow; inf for no limit), got 1e+15"),
    (["reproduce", "--m22", "1e-300", "--out", "o"], "m22 must be at least 1e-12"),
    (["reproduce", "--rd", "1e308", "--out", "o"], "--rd must be at most 1e+12 in magnitude"),
    (["conditions", "--k1", "1e308", "--rd", "0.4"], "--k1 must be at most 1e+12 in magnitude"),
    (["iss", "--k1", "1e12", "--out", "o"], "k2 (tied: k1 m11 / m22; give --k2) must be at most 1e+12"),
    (["iss", "--vc-max", "1e308", "--out", "o"], "--vc-max must be at most 1e+12 in magnitude"),
    (["iss", "--t-final", "1e12", "--out", "o"], "steps per case, more than 400,000,000"),
    (["iss", "--t-final", "3e6", "--out", "o"], "150,000,000 steps per case is more than 100,000,000"),
    (["check", "--samples", "99999999999", "--out", "o"], "--samples must be between 1 and 50,000,000"),
    (["check", "--epsilon", "1e-300", "--out", "o"], "2.66e+301 (what --epsilon 1e-300 needs"),
    (["estimate", "bom.toml", *ESTIMATE, "--budget", "99999999999"], "--budget must be between 1 and"),
    (["check", "--gains", "ragged.csv", "--out", "o"], "a row has more values than its header"),
    (["check", "--gains", "short.csv", "--out", "o"], "short.csv, line 4: k4 must be finite"),
    (["check", "--gains", "/dev/zero", "--out", "o"], "cannot read --gains /dev/zero: not a regular file"),
    (["sweep", "/dev/zero"], "cannot read spec /dev/zero: not a regular file"),
    (["report", "folder", "--output", "folder"], "is a folder; name the page's file"),
    (["sweep", "bom.toml", "--out", ""], "--out must name a path, got an empty one"),
    (["sweep", "bom.toml", "--out", "a\nb"], "--out must not hold control characters"),
    (["trajectory", "bom.toml", "--case", "1", "--max-cases", "0"], "--max-cases must be >= 1"),
]


@pytest.mark.parametrize(("words", "says"), REFUSED, ids=[" ".join(w[:3]) for w, _ in REFUSED])
def test_hostile_input_is_refused_in_one_line(words, says, d):
    try:
        code, err = main(words, d)
    except Ran:
        pytest.fail(f"{words} reached its computation")
    assert code == 2 and len(err.splitlines()) == 1 and says in err, err
    assert err.startswith("auvjax")


def test_a_spec_with_a_utf8_byte_order_mark_is_read(d):
    with pytest.raises(Ran):  # (a BOM is what some editors on Windows write first)
        main(["sweep", "bom.toml", "--out", "o", "--no-progress"], d)


def test_a_loop_that_diverged_at_every_current_has_no_slope():
    df = pd.DataFrame({"V_C": [0.0, 0.5, 1.0], "empirical_bound": [math.inf, math.inf, 3.0]})
    assert all(math.isnan(v) for v in iss.slope(df))
    df["empirical_bound"] = [1.0, 2.0, 3.0]
    assert iss.slope(df) == pytest.approx((2.0, 1.0))


def test_a_negative_number_in_scientific_notation_is_a_value_not_a_flag():
    parser = cli.build_parser()
    args = parser.parse_args(["estimate", "s.toml", *ESTIMATE[:2], "--threshold", "-1e3"])
    assert args.threshold == -1000.0
    assert parser.parse_args(["conditions", "--k1", "-2.5e-1", "--rd", "0.4"]).k1 == -0.25
    with pytest.raises(cli.InvalidInput, match="--k1: expected one argument"):
        parser.parse_args(["conditions", "--k1", "-x"])  # (still a flag, as it was)


def test_the_guards_reruns_of_a_run_at_the_step_limit_are_not_refused():
    """A spec may ask for up to MAX_STEPS_PER_CASE steps; its accuracy guard then re-runs a sample
    at half and a quarter of the step, after the spec's cases are computed: never refused then."""
    import dataclasses

    from auvjax.studies import budget

    sim = config.SimConfig(t_final=1e4, dt=1e4 / config.MAX_STEPS_PER_CASE)
    budget.check_steps(sim.steps[0])  # accepted where a spec is read
    for fraction in (2, 4):
        dataclasses.replace(sim, dt=sim.dt / fraction, dtype="float64").validate()
    with pytest.raises(cli.InvalidInput, match="more than 400,000,000"):
        dataclasses.replace(sim, dt=sim.dt / 5).validate()


def test_a_command_refused_while_it_computes_leaves_no_empty_folder(d, tmp_path):
    """check takes its folder before it computes (a refusal there loses nothing); refused then,
    the folder it created and left empty goes, one that was there stays."""
    (d / "header.csv").write_text("k1,k2,k3,k4,r_d\n")
    code, err = main(["check", "--gains", "header.csv", "--out", tmp_path / "new"], d)
    assert code == 2 and "holds no gain sets" in err
    (tmp_path / "there").mkdir()
    with pytest.MonkeyPatch.context() as mp:  # a refusal from inside the computation
        mp.setattr("auvjax.studies.check.run_check", _refuse)
        for out in ("new", "there"):
            code, err = main(["check", "--out", tmp_path / out, "--samples", "2"], d)
            assert code == 2 and "refused while computing" in err, err
    assert not (tmp_path / "new").exists() and (tmp_path / "there").is_dir()


def _refuse(*args, **kwargs):
    raise cli.InvalidInput("refused while computing")


def test_a_refused_report_leaves_no_folder_for_its_page(d, tmp_path):
    code, err = main(["report", "folder", "--output", tmp_path / "new" / "page.html"], d)
    assert code == 2 and "holds no finished sweep" in err
    assert not (tmp_path / "new").exists()
