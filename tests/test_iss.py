"""`auvjax iss` chooses a horizon long enough for an ultimate bound, and warns about a short one."""

import numpy as np
import pandas as pd
import pytest
from conftest import auvjax_together

from auvjax.studies import iss
from auvjax.systems import theorem
from auvjax.systems.params import Gains


def test_the_chosen_horizon_reaches_the_exact_bound_where_a_fixed_one_does_not(tmp_path):
    # with r_d = 0.1 the slowest linear mode's time constant is 9.3 s and the circle's period
    # 62.8 s: 80 s with a 30 s tail (the old fixed horizon) is short for both; the two runs side by
    # side (conftest.auvjax_together), each in a folder of its own
    runs = {"short": ["--t-final", "80", "--tail", "30"], "chosen": []}
    for name in runs:
        (tmp_path / name).mkdir()
    short, chosen = auvjax_together(
        [
            (["iss", "--rd", "0.1", "--vc-max", "0.2", *flags], {"cwd": tmp_path / name})
            for name, flags in runs.items()
        ]
    )
    # the short horizon is undecided (its slowest mode has not decayed): no slope, no bound, exit 1
    assert short.returncode == 1 and chosen.returncode == 0, (short.stderr, chosen.stderr)
    assert "stability: undecided" in short.stdout and "no ultimate bound and no ISS gain" in short.stdout
    assert "empirical slope" not in short.stdout
    assert "stability: converges" in chosen.stdout and "empirical slope" in chosen.stdout
    fixed, adapted = (pd.read_csv(tmp_path / name / "results" / "iss" / "iss.csv") for name in runs)
    assert "warning: the horizon t_final = 80 s is short" in short.stderr
    assert "shorter than the period 2 pi / r_d = 62.8 s" in short.stderr
    assert "warning" not in chosen.stderr and "tail window 62.83 s" in chosen.stdout
    # the analytic bound is the exact asymptotic one (the same for every current direction): the
    # chosen horizon reaches it to what is left of the transient, the short one is 0.9 m off
    np.testing.assert_allclose(
        adapted["analytic_bound"], theorem.analytic_bound(Gains.tied(), 0.1, adapted["V_C"]), rtol=1e-5
    )
    assert np.abs(adapted["empirical_bound"] - adapted["analytic_bound"]).max() < 2e-3
    assert (fixed["empirical_bound"] - fixed["analytic_bound"]).max() > 0.3


@pytest.mark.parametrize("r_d", [0.4, 0.1, 0.05])
def test_the_horizon_covers_the_period_and_the_slowest_mode(r_d):
    g = Gains.tied()
    t_final, tail, warning = iss.horizon(g, r_d)
    settle = theorem.settle_time_linear(g, r_d, iss.DECADES)
    assert warning is None and tail >= 2 * np.pi / r_d and t_final - tail >= settle * (1 - 1e-9)
    assert iss.horizon(g, r_d, t_final=t_final, tail=tail)[2] is None  # the chosen one is not warned of
    assert (
        iss.horizon(g, r_d, t_final=0.9 * t_final, tail=tail)[2] is not None
        or t_final - tail == iss.MIN_SETTLE
    )


def test_bad_horizons_are_refused(tmp_path):
    bad = (
        (["--t-final", "0"], "--t-final must be a finite number > 0"),
        (["--tail", "nan"], "--tail must be a finite number > 0"),
        (["--t-final", "30", "--tail", "40"], "--tail must be shorter than --t-final"),
    )
    results = auvjax_together(
        [["iss", *flags, "--out", tmp_path / f"o{i}"] for i, (flags, _) in enumerate(bad)], timeout=120
    )
    for (_, message), res in zip(bad, results, strict=True):
        assert (
            res.returncode == 2
            and res.stderr.strip().splitlines()[-1].endswith(message)
            or message in res.stderr
        )
        assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
