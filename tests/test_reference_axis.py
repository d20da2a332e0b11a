"""``reference`` as a grid axis, like ``controller`` and ``plant``: identical cases on each
reference, a ``reference`` column in the results, every row equal to the same case of a sweep
on that reference alone; what it cannot pair is refused in one line, before anything runs."""

import tomllib

import numpy as np
import pandas as pd
import pytest

from auvjax.sim.integrate import METRIC_NAMES
from auvjax.studies import spec as spec_mod
from auvjax.systems.schema import InvalidInput

# a lawnmower's first leg (30 m), its first turn (a 10 m semicircle) and the start of its second
# leg in the horizon: the line runs on where the lawnmower turns
AXIS = """
name = "axis"
[system]
{system}
[sim]
t_final = 60.0
dt = 0.05
tail = 5.0
dtype = "float64"
[base]
u_d = 1.5
x_d0 = 0.0
y_d0 = 0.0
psi_d0 = 0.0
leg_length = 30.0
{lawnmower}
[grid]
{axis}
V_C = {{ values = [0.0, 0.3] }}
[random]
samples = 2
seed = 7
x0 = {{ uniform = [-5.0, 0.0] }}
y0 = {{ uniform = [-3.0, 3.0] }}
"""


def _spec(axis: str, lawnmower: bool = True, system: str = 'controller = "ilos"') -> str:
    legs = "legs = 3\nleg_spacing = 20.0" if lawnmower else ""
    return AXIS.format(axis=axis, lawnmower=legs, system=system)


def _sweep(tmp_path, name: str, text: str, capsys) -> pd.DataFrame:
    from auvjax.cli import main

    (tmp_path / f"{name}.toml").write_text(text)
    out = tmp_path / name
    code = main(["sweep", str(tmp_path / f"{name}.toml"), "--out", str(out), "--no-progress"])
    said = capsys.readouterr()
    assert code == 0, said.err
    if name == "both":  # (the header says whose controller follows each reference)
        assert "of line: ilos along a line (TwelveState); lawnmower: ilos along a lawnmower" in said.out
    return pd.read_parquet(out / "results.parquet")


def test_a_reference_axis_runs_identical_cases_equal_to_one_sweep_per_reference(tmp_path, capsys):
    both = _sweep(tmp_path, "both", _spec('reference = { values = ["line", "lawnmower"] }'), capsys)
    assert list(both["reference"]) == ["line"] * 4 + ["lawnmower"] * 4  # (the grid's order)
    line, mower = (both[both["reference"] == r].reset_index(drop=True) for r in ("line", "lawnmower"))
    inputs = ["V_C", "x0", "y0"]
    np.testing.assert_array_equal(line[inputs], mower[inputs])  # identical cases on each
    # the references differ where they should: the lawnmower turns (an overshoot after it, its
    # mission not done in 60 s), the line does not (no turn: 0; its end reached)
    assert (line["turn_overshoot"] == 0).all() and (mower["turn_overshoot"] > 0).all()
    assert (line["mission_complete"] == 1).all() and (mower["mission_complete"] == 0).all()
    metrics = [m for m in METRIC_NAMES if m in both]
    for ref, rows in (("line", line), ("lawnmower", mower)):
        # (a line alone takes no lawnmower inputs; on the axis they go to the lawnmower only)
        text = _spec("", ref == "lawnmower", system=f'controller = "ilos"\nreference = "{ref}"')
        alone = _sweep(tmp_path, ref, text, capsys)
        assert "reference" not in alone
        pd.testing.assert_frame_equal(rows[inputs], alone[inputs])
        # every metric exactly (NaN where both are), and the status
        pd.testing.assert_frame_equal(rows[metrics], alone[metrics], check_exact=True)
        assert list(rows["status"]) == list(alone["status"])


def test_the_axis_labels_each_system_by_its_reference_and_a_plot_may_pick_one():
    text = _spec('reference = { values = ["line", "lawnmower"] }')
    text += '[[plot]]\nkind = "line"\nx = "V_C"\nmetric = "cross_track_rms"\nwhere = { reference = "line" }\n'
    spec = spec_mod.parse(tomllib.loads(text))
    assert spec.choices == ("reference",) and set(spec.systems) == {"line", "lawnmower"}
    assert (
        spec.systems["line"].reference.name == "line"
        and spec.systems["lawnmower"].reference.name == "lawnmower"
    )
    assert "legs" in spec.systems["lawnmower"].schema and "legs" not in spec.systems["line"].schema
    assert spec.plots[0].where == (("reference", "line"),)
    # one reference on the axis is the same sweep as [system] reference (not the same key: the
    # results carry the axis' column)
    one = spec_mod.parse(tomllib.loads(_spec('reference = { values = ["lawnmower"] }')))
    assert spec_mod.cases(one)["reference"].tolist() == ["lawnmower"] * 4


def test_waypoints_on_the_axis_take_the_path_table_and_the_others_do_not():
    text = _spec('reference = { values = ["waypoints", "line"] }', lawnmower=False)
    text += "[path]\npoints = [[0, 0], [40, 0], [40, 30]]\nturn_radius = 8.0\n"
    spec = spec_mod.parse(tomllib.loads(text))
    assert spec.systems["waypoints"].reference.points == ((0.0, 0.0), (40.0, 0.0), (40.0, 30.0))
    assert spec.systems["waypoints"].schema.default("turn_radius") == 8.0
    assert spec.systems["line"].reference.name == "line"


@pytest.mark.parametrize(
    "axis, extra, says",
    [
        (  # the paper's law divides by r_d: the pairing with a straight leg is refused
            'reference = { values = ["circle", "line"] }',
            "",
            "controller 'yang-li-2016' cannot follow a line (it divides by r_d",
        ),
        ('reference = { values = ["line", "lawnmowr"] }', "", "[grid].reference.values[1] must be one of"),
        ('reference = { values = ["line", "line"] }', "", "names a reference twice"),
        ("reference = { linspace = [0, 1, 2] }", "", "[grid].reference must be {values ="),
        (
            'reference = { values = ["line", "lawnmower"] }\n'
            'controller = { values = ["ilos", "yang-li-2016"] }',
            "",
            "controller 'yang-li-2016' cannot follow a line",
        ),
        (
            'reference = { values = ["line", "lawnmower"] }',
            "[path]\npoints = [[0, 0], [9, 0]]\n",
            "a [path] table is for reference 'waypoints'",
        ),
        ('reference = { values = ["line", "lawnmower"] }', "[random]\nreference = 1\n", "not drawn"),
    ],
)
def test_what_a_reference_axis_cannot_run_is_refused_in_one_line(axis, extra, says):
    text = _spec(axis, system="" if "controller =" in axis else 'controller = "ilos"')
    if "circle" in axis:  # (the paper's law; no lawnmower inputs for the line and circle)
        text = _spec(axis, lawnmower=False, system='controller = "yang-li-2016"')
    if "[random]" in extra:
        text = text.replace("[random]\n", extra)
        extra = ""
    with pytest.raises(InvalidInput) as info:
        spec_mod.parse(tomllib.loads(text + extra))
    assert says in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_a_reference_in_both_system_and_grid_is_refused():
    text = _spec('reference = { values = ["line", "lawnmower"] }', system='reference = "line"')
    with pytest.raises(InvalidInput, match=r"reference is set in both \[system\] and \[grid\]"):
        spec_mod.parse(tomllib.loads(text))


def test_the_paper_law_on_a_path_axis_is_refused_by_the_command_with_exit_2(tmp_path, capsys):
    from auvjax.cli import main

    text = _spec('reference = { values = ["circle", "lawnmower"] }', system='controller = "yang-li-2016"')
    (tmp_path / "s.toml").write_text(text)
    code = main(["sweep", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o"), "--no-progress"])
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1, err
    assert "cannot follow a lawnmower" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_a_reference_axis_beside_a_controller_axis_runs_every_pair_on_the_same_cases(tmp_path, capsys):
    """ILOS and plain LOS (a user's controller, sweeps/survey_laws.py) on a line and a lawnmower:
    four Systems, identical cases, each pair's rows those of a sweep of that controller alone."""
    import shutil
    from pathlib import Path

    shutil.copy(Path(__file__).resolve().parents[1] / "sweeps" / "survey_laws.py", tmp_path)
    refs = 'reference = { values = ["line", "lawnmower"] }'
    axis = refs + '\ncontroller = { values = ["ilos", "survey_laws:LOS"] }'
    both = _sweep(tmp_path, "pairs", _spec(axis, system=""), capsys)
    pairs = list(zip(both["reference"], both["controller"], strict=True))
    assert sorted(set(pairs)) == sorted(
        {(r, c) for r in ("line", "lawnmower") for c in ("ilos", "survey_laws:LOS")}
    )
    metrics = [m for m in METRIC_NAMES if m in both]
    for c in ("ilos", "survey_laws:LOS"):
        mine = both[both["controller"] == c].drop(columns="controller").reset_index(drop=True)
        alone = _sweep(tmp_path, f"alone{len(c)}", _spec(refs, system=f'controller = "{c}"'), capsys)
        pd.testing.assert_frame_equal(
            mine[["reference", "V_C", "x0", "y0"]], alone[["reference", "V_C", "x0", "y0"]]
        )
        pd.testing.assert_frame_equal(mine[metrics], alone[metrics], check_exact=True)
    los, ilos_ = (
        both[(both["controller"] == c) & (both["reference"] == "line")] for c in ("survey_laws:LOS", "ilos")
    )
    assert not np.array_equal(los["cross_track_rms"].to_numpy(), ilos_["cross_track_rms"].to_numpy())
