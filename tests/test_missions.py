"""Path references (issue 29): ILOS and plain LOS on a straight line under a constant current
against their closed forms, the reference on a path, and the refusals (the paper's law on a path,
the circle's inputs on a path, a malformed [path] table)."""

import math
import tomllib

import jax
import numpy as np
import pytest

from auvjax.sim import integrate
from auvjax.studies import spec as spec_mod
from auvjax.systems import ilos, paths, references, registry, yang_li
from auvjax.systems.schema import InvalidInput

LINE_CASE = dict(x0=0.0, y0=-5.0, psi0=0.0, u0=2.0, v0=0.0, r0=0.0, x_d0=0.0, y_d0=0.0, psi_d0=0.3)
LINE_CASE.update(u_d=2.0, leg_length=5000.0)


def f(a) -> float:
    """A one-case value as a float (the path's per-case constants give the case an axis of 1)."""
    return float(np.asarray(a).reshape(-1)[0])


def _final_course(system, columns, t_final=300.0, dt=0.05):
    with jax.enable_x64(True):
        x0, k = system.prepare(columns, dt, np)
        n = round(t_final / dt)
        tr = integrate.solve(system.rhs, x0, k, dt=dt, n_steps=n, save_every=n)
        last = jax.tree.map(lambda a: a[-1], tr.y)
        return system.course(last, k), system.joint(last, k)


def test_ilos_removes_the_cross_track_error_and_plain_los_keeps_its_closed_form_offset():
    """On a straight line (heading 0.3 rad) under a constant current with components across
    (V_perp, to port) and along (V_par) the line, ILOS's integral action takes the cross-track
    error to zero; plain LOS (sigma = 0) settles where the line-of-sight heading's crab angle
    cancels the current: e = Delta V_perp / (u_d - V_par), the sign of V_perp."""
    system = registry.system(ilos.CONTROLLER, reference=references.LINE)
    Delta, u_d, psi = 4.0, 2.0, 0.3
    for V, rel in ((0.3, math.pi / 2), (0.3, -math.pi / 2), (0.25, math.pi / 2 + 0.6)):
        beta = psi + rel
        V_perp, V_par = V * math.sin(rel), V * math.cos(rel)
        cols = dict(LINE_CASE, V_C=V, beta_C=beta, Delta=Delta)
        integral, _ = _final_course(system, dict(cols, sigma=0.5))
        plain, joint = _final_course(system, dict(cols, sigma=0.0, sigma_s=0.0))
        assert abs(f(integral.cross)) < 1e-6
        want = Delta * V_perp / (u_d - V_par)
        assert f(plain.cross) == pytest.approx(want, abs=1e-6)
        assert math.copysign(1.0, f(plain.cross)) == math.copysign(1.0, V_perp)
        assert f(joint.ref.r) == 0.0 and f(joint.ref.v) == 0.0  # a line: no turn, no sway


def test_the_reference_moves_along_the_path_at_u_d():
    system = registry.system(ilos.CONTROLLER, reference=references.LAWNMOWER)
    cols = dict(LINE_CASE, legs=3.0, leg_length=100.0, leg_spacing=30.0, psi_d0=0.0)
    _, joint = _final_course(system, cols, t_final=40.0)
    path = references.LAWNMOWER.build(cols)
    x, y, psi, kappa = paths.pose(path, 2.0 * 40.0)
    assert f(joint.ref.x) == pytest.approx(float(x), abs=1e-9)
    assert f(joint.ref.y) == pytest.approx(float(y), abs=1e-9)
    assert f(joint.ref.psi) == pytest.approx(float(psi), abs=1e-12)
    assert f(joint.ref.r) == pytest.approx(2.0 * float(kappa))


SURVEY = """
name = "survey"
[system]
controller = "ilos"
reference = "lawnmower"
[sim]
t_final = 20.0
dt = 0.05
tail = 5.0
[base]
legs = 3
"""


@pytest.mark.parametrize(
    "change, says",
    [
        (('controller = "ilos"', 'controller = "yang-li-2016"'), "cannot follow a lawnmower (it divides"),
        (("legs = 3", "legs = 3\nr_d = 0.2"), "r_d is the paper's circle's"),
        (("legs = 3", "legs = 2.5"), "legs must be an integer"),
        (('reference = "lawnmower"', 'reference = "lawnmowr"'), "did you mean"),
        (('reference = "lawnmower"', 'reference = "waypoints"'), "needs a [path] table"),
        (
            ("legs = 3", "legs = 3\n[path]\npoints = [[0, 0], [9, 0]]"),
            "a [path] table is for reference 'waypoints'",
        ),
        (("legs = 3", "legs = 3\n[path]\npoints = [[0, 0]]"), "[path].points must be at least two"),
        (("legs = 3", "legs = 3\n[path]\npoint = [[0, 0]]"), "[path].point"),
    ],
)
def test_a_spec_with_a_path_is_refused_in_one_line_where_it_is_wrong(change, says):
    text = SURVEY.replace(*change)
    with pytest.raises(InvalidInput) as info:
        spec = spec_mod.parse(tomllib.loads(text))
        for s in spec.systems.values():  # (validate: what a run checks before any compute)
            s.validate(dict(spec.base))
    assert says in str(info.value) and "\n" not in str(info.value)


def test_waypoints_from_a_path_table_are_flown():
    text = SURVEY.replace('reference = "lawnmower"', 'reference = "waypoints"')
    text = text.replace("legs = 3", "u_d = 2.0")
    text += "[path]\npoints = [[0, 0], [60, 0], [60, 40]]\nturn_radius = 12.0\n"
    spec = spec_mod.parse(tomllib.loads(text))
    (system,) = spec.systems.values()
    assert system.reference.points == ((0.0, 0.0), (60.0, 0.0), (60.0, 40.0))
    assert system.schema.default("turn_radius") == 12.0
    arc = system.reference.build({})[1]
    assert arc[3] == pytest.approx(1 / 12.0)  # the [path] table's radius rounds the corner
    cols = dict(LINE_CASE, psi_d0=0.0, x_d0=0.0, y_d0=0.0)
    del cols["leg_length"]
    course, joint = _final_course(system, cols, t_final=10.0)
    assert f(joint.ref.x) == pytest.approx(20.0, abs=1e-9)  # 2 m/s for 10 s along the first leg
    assert course.target_dist.shape[-1] == 2  # the second and third waypoints


def test_a_controller_declares_what_it_follows():
    assert yang_li.CONTROLLER.follows == ("circle",) and "path" in ilos.CONTROLLER.follows
    with pytest.raises(InvalidInput, match="cannot follow a line"):
        registry.system(yang_li.CONTROLLER, reference=references.LINE)


def test_a_turn_remus_cannot_fly_is_a_warning_and_one_it_can_is_silent():
    """REMUS 100's full-rudder turn at 1.5 m/s (0.070 rad/s in docs/remus.md, measured with the
    vector field) rises with speed; a lawnmower whose turns need more warns, naming both rates."""
    from auvjax.systems import actuated

    rates = actuated.max_turn_rate([1.0, 1.5, 2.0])
    assert rates[1] == pytest.approx(0.070, abs=0.002) and rates[0] < rates[1] < rates[2]
    remus = registry.system(ilos.CONTROLLER, registry.PLANTS["remus100"], reference=references.LAWNMOWER)
    tight = dict(u_d=1.5, legs=3.0, leg_length=100.0, leg_spacing=30.0)  # R = 15 m: 0.1 rad/s
    holds = r"0\.1 rad/s at u_d = 1\.5 m/s; remus100's rudder holds about 0\.07"
    with pytest.warns(RuntimeWarning, match=holds):
        remus.validate(tight)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        remus.validate(dict(tight, leg_spacing=60.0))  # R = 30 m: 0.05 rad/s, within the rudder's
        registry.system(ilos.CONTROLLER, registry.PLANTS["remus100"]).validate({})  # its circle


def test_the_mission_completes_when_every_waypoint_is_reached_and_not_when_the_current_wins():
    """Through the engine, waypoints at 2 m/s: without a current every waypoint is passed within
    arrive_radius, in order, about when the reference gets there; under a 2.5 m/s current against
    the first leg the vehicle (surge commands within U_d +- U_a) falls behind and never completes."""
    import pandas as pd

    import auvjax as aj

    text = SURVEY.replace('reference = "lawnmower"', 'reference = "waypoints"')
    text = text.replace("legs = 3", "u_d = 2.0\nx0 = 0.0\ny0 = -3.0\npsi0 = 0.0\nu0 = 2.0\nr0 = 0.0")
    text = text.replace("x0 = 0.0", "x0 = 0.0\nx_d0 = 0.0\ny_d0 = 0.0\npsi_d0 = 0.0")
    text = text.replace("t_final = 20.0", "t_final = 120.0")
    text += "[path]\npoints = [[0, 0], [60, 0], [60, 60], [120, 60]]\n"
    spec = spec_mod.parse(tomllib.loads(text))
    (system,) = spec.systems.values()
    cases = pd.DataFrame({"V_C": [0.0, 2.5], "beta_C": [0.0, math.pi]})
    with jax.enable_x64(True):
        rows, _ = aj.run(cases, spec.base, spec.sim, system)
    length = float(paths.starts(np.asarray(system.reference.build(dict(spec.base))))[-1])
    assert list(rows["mission_complete"]) == [1.0, 0.0]
    assert rows["mission_time"][0] == pytest.approx(length / 2.0, abs=6.0)
    assert rows["mission_time"][1] == np.inf
    assert (rows["status"] == "ok").all()


USER_REFERENCE = '''
import jax.numpy as jnp


def glide(t, *, speed=2.0, heading=0.3):
    """A straight line at constant speed, as a function of time."""
    c, s = jnp.cos(heading), jnp.sin(heading)
    return speed * t * c, speed * t * s, heading + 0 * t, speed + 0 * t, 0 * t, 0 * t


def broken(t, *, speed=2.0):
    return speed * t, speed * t
'''


def test_a_users_reference_as_a_function_of_time_is_flown_like_the_same_path(tmp_path):
    """reference = "module:function" next to the spec: a line written as a function of time gives
    ILOS the same reference as the shipped line, so the same final cross-track error; its own
    parameters are inputs; it has no mission (NaN); a function that returns the wrong number of
    values is refused in one line before any compute."""
    (tmp_path / "my_refs.py").write_text(USER_REFERENCE)
    text = SURVEY.replace('reference = "lawnmower"', 'reference = "my_refs:glide"').replace(
        "legs = 3", "speed = 2.0"
    )
    spec = spec_mod.parse(tomllib.loads(text), base_dir=tmp_path)
    (system,) = spec.systems.values()
    assert "speed" in system.schema and "heading" in system.schema
    cols = dict(LINE_CASE, V_C=0.3, beta_C=0.3 + math.pi / 2, sigma=0.0, sigma_s=0.0)
    mine, _ = _final_course(system, {**cols, "speed": 2.0, "heading": 0.3}, t_final=60.0)
    line, _ = _final_course(registry.system(ilos.CONTROLLER, reference=references.LINE), cols, t_final=60.0)
    assert f(mine.cross) == pytest.approx(f(line.cross), abs=1e-6) and abs(f(mine.cross)) > 0.1
    assert mine.target_dist.shape[-1] == 0
    bad = text.replace("my_refs:glide", "my_refs:broken")
    with pytest.raises(InvalidInput, match="must return .x_d, y_d, psi_d, u_d, v_d, r_d., got 2 values"):
        spec_mod.parse(tomllib.loads(bad), base_dir=tmp_path)


def test_path_inputs_on_grid_axes_of_different_lengths_are_every_combination():
    """A run checks a spec with each axis's values apart (3 legs x 2 spacings): every combination
    is built (a new user's traceback)."""
    per_axis = {"legs": np.array([1.0, 2.0, 3.0]), "leg_spacing": np.array([10.0, 20.0])}
    path, goals, shared = references.build(references.LAWNMOWER, per_axis)
    assert len(path) == 6 and not shared
    registry.system(ilos.CONTROLLER, reference=references.LAWNMOWER).validate(per_axis)


def test_no_turn_no_overshoot_and_the_run_out_is_no_leg():
    """On a line there is no turn: turn_overshoot is 0 even after the line's end, where the
    reference runs on along its tangent; cross_track_rms counts the line's own samples only (plain
    LOS under a cross current: its closed-form offset on the leg)."""
    import pandas as pd

    import auvjax as aj

    text = SURVEY.replace('reference = "lawnmower"', 'reference = "line"')
    base = "leg_length = 150.0\nu_d = 2.0\nx_d0 = 0.0\ny_d0 = 0.0\npsi_d0 = 0.0\ny0 = 0.0"
    text = text.replace("legs = 3", base)
    cases = pd.DataFrame({"V_C": [0.5], "beta_C": [math.pi / 2], "sigma": [0.0], "sigma_s": [0.0]})
    rows = {}
    for t_final in (100.0, 120.0):  # the line ends at 75 s: both run on along its tangent
        spec = spec_mod.parse(tomllib.loads(text.replace("t_final = 20.0", f"t_final = {t_final}")))
        (system,) = spec.systems.values()
        with jax.enable_x64(True):
            rows[t_final], _ = aj.run(cases, spec.base, spec.sim, system)
    r = rows[120.0]
    assert r["turn_overshoot"][0] == 0.0
    assert r["cross_track_err"][0] == pytest.approx(4.0 * 0.5 / 2.0, abs=1e-3)  # (the run-out too)
    # the rms over the line alone: the same whatever the run-out's length
    assert r["cross_track_rms"][0] == pytest.approx(rows[100.0]["cross_track_rms"][0], rel=1e-12)


def test_a_path_needs_a_forward_speed_and_a_plain_law_may_declare_what_it_follows():
    system = registry.system(ilos.CONTROLLER, reference=references.LINE)
    with pytest.raises(InvalidInput, match="u_d must be > 0"):
        system.validate({"u_d": -1.0})
    with pytest.raises(InvalidInput, match="v_d0 is the paper's reference vehicle's initial sway"):
        system.validate({"v_d0": 0.1})

    def circle_only(y, model, *, k=1.0):
        return y

    circle_only.follows = ("circle",)
    from auvjax.systems.base import stateless

    with pytest.raises(InvalidInput, match="cannot follow a line"):
        registry.system(stateless(circle_only), reference=references.LINE)


@pytest.mark.parametrize(
    "section, says",
    [
        (  # a path that cannot be built, refused before the sweep's first line, named where it is set
            "[base]\nlegs = 3\nleg_spacing = 60.0\n[grid]\nturn_radius = { values = [10.0, 50.0] }\n",
            "[grid].turn_radius must be at most [base].leg_spacing / 2 = 30 m (the turn fits between two "
            "legs), got 50",
        ),
        (  # a [random] range whose end is refused: the key, the range and what is allowed
            "[base]\nleg_spacing = 40.0\n[random]\nsamples = 2\nturn_radius = { uniform = [10.0, 30.0] }\n",
            "[random].turn_radius must be at most [base].leg_spacing / 2 = 20 m (the turn fits between two "
            "legs), got 30 (an end of its range, uniform [10, 30]: every value drawn from it must be "
            "allowed)",
        ),
        (  # a count drawn from a distribution is a fraction
            "[random]\nsamples = 2\nlegs = { uniform = [2.0, 6.0] }\n",
            "[random].legs is an integer; a distribution draws fractions: put it on a [grid] axis",
        ),
        ("[base]\nleg_spacing = -5.0\n", "[base].leg_spacing must be > 0"),
        (
            "[grid]\nlegs = { values = [0.0] }\n",
            "[grid].legs must be > 0 (an integer from 1 to 10,000), got min 0",
        ),
        ("[grid]\nlegs = { values = [2.5] }\n", "[grid].legs must be an integer from 1 to 10,000, got 2.5"),
    ],
)
def test_a_sweep_refuses_a_nonsense_path_in_one_line_before_it_prints_anything(
    tmp_path, capsys, section, says
):
    from auvjax.cli import main

    (tmp_path / "s.toml").write_text(SURVEY.split("[base]")[0] + section)  # (its own [base])
    code = main(["sweep", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o"), "--no-progress"])
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and not (tmp_path / "o").exists()
    assert len(err.strip().splitlines()) == 1 and err.startswith(f"auvjax: error: {says}"), err


@pytest.mark.parametrize(
    "where, says",
    [
        (
            "[path]\npoints = [[0, 0], [60, 0], [60, 40]]\nturn_radius = 0\n",
            "[path].turn_radius must be > 0 m",
        ),
        (
            "[base]\nturn_radius = 0.0\n[path]\npoints = [[0, 0], [60, 0], [60, 40]]\n",
            "[base].turn_radius must be > 0 (every turn is an arc of this radius; sharp corners are not",
        ),
    ],
)
def test_waypoints_with_sharp_corners_are_refused_saying_the_radius_must_be_positive(where, says):
    text = SURVEY.replace('reference = "lawnmower"', 'reference = "waypoints"').replace("legs = 3\n", "")
    with pytest.raises(InvalidInput) as info:
        spec_mod.parse(tomllib.loads(text.replace("[base]\n", "") + where))
    assert says in str(info.value) and "\n" not in str(info.value)


def test_estimate_of_a_path_metric_on_the_circle_names_the_reference_not_the_controller():
    from auvjax.studies import estimate

    text = SURVEY.replace('reference = "lawnmower"\n', "").replace("legs = 3\n", "")
    text += "[random]\nx0 = { uniform = [-4.0, 10.0] }\n"
    spec = spec_mod.parse(tomllib.loads(text))
    for metric in ("cross_track_err", "mission_complete"):
        with pytest.raises(InvalidInput) as info:
            estimate.EstimateConfig(metric, 1.0, 2000).validate(spec)
        said = str(info.value)
        assert said.startswith(f"metric {metric} is NaN on every case: the reference is the paper's circle")
        assert "ilos" not in said
    line = spec_mod.parse(
        tomllib.loads(text.replace('controller = "ilos"', 'controller = "ilos"\nreference = "line"'))
    )
    estimate.EstimateConfig("cross_track_err", 1.0, 2000).validate(line)  # (a line has it)


def test_a_path_sweep_of_one_case_runs_on_two_devices(tmp_path, capsys):
    """One case, every input shared: the path is still built per case of the padded chunk, along
    the axis it is sharded on, not on an axis of 1 (a new user's traceback on two devices)."""
    import pandas as pd

    from auvjax.cli import main
    from auvjax.sim import kernels

    assert len(kernels.local_devices()) == 2  # (conftest's two host devices)
    text = SURVEY.replace('reference = "lawnmower"', 'reference = "waypoints"')
    # 4 segments and 2 targets; 2 segments and 1 target, and none of the spec's inputs given at all
    for i, (points, base) in enumerate(
        (("[[0, 0], [30, 0], [30, 20]]", "[base]\nu_d = 2.0\n"), ("[[0, 0], [9, 0]]", ""))
    ):
        spec = text.replace("[base]\nlegs = 3\n", base) + f"[path]\npoints = {points}\n"
        (tmp_path / "s.toml").write_text(spec)
        out = tmp_path / f"o{i}"
        assert main(["sweep", str(tmp_path / "s.toml"), "--out", str(out), "--no-progress"]) == 0
        rows = pd.read_parquet(out / "results.parquet")
        assert len(rows) == 1 and rows["status"][0] == "ok" and np.isfinite(rows["cross_track_err"][0])


def test_a_corner_rounded_beyond_arrive_radius_warns_that_its_waypoint_is_never_reached():
    """A 90 degree corner rounded by R passes R (sqrt(2) - 1) from its waypoint: R = 25 m, 10.4 m,
    beyond the 5 m arrive_radius (a new user's survey never completed, silently); R = 12 m passes
    4.97 m from it, within (silent), as does R = 25 m with arrive_radius = 11 m."""
    import warnings

    ref = references.waypoints([[0, 0], [80, 0], [80, 60]], 25.0)
    system = registry.system(ilos.CONTROLLER, reference=ref)
    says = (
        r"turn_radius = 25 m rounds waypoint 1 \(80, 0\) 10\.4 m inside it, beyond arrive_radius = 5 m: "
        r".*a turn_radius of at most 12\.1 m, or an arrive_radius of at least 10\.4 m"
    )
    with pytest.warns(RuntimeWarning, match=says):
        system.validate({"u_d": 1.5})
    assert 25.0 * (math.sqrt(2) - 1) == pytest.approx(10.355, abs=1e-3) and 5 / (math.sqrt(2) - 1) > 12.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        system.validate({"u_d": 1.5, "arrive_radius": 11.0})
        system.validate({"u_d": 1.5, "turn_radius": 12.0})


@pytest.mark.parametrize(
    "body, says",
    [
        ("return t, t, t, t, t, jnp.zeros(3)", "its r_d is an array of shape (3,)"),
        ("return jnp.ones((2, 2)), t, t, t, t, t", "its x_d is an array of shape (2, 2)"),
        ("return t, t, t, t, t, 1j * t", "its r_d is of type complex128"),
        ("return 5.0", "must return (x_d, y_d, psi_d, u_d, v_d, r_d), got one float"),
    ],
)
def test_a_users_reference_of_the_wrong_shape_is_refused_in_one_line(tmp_path, body, says):
    """Six values, each one real number at a time t: an array or a complex value (which used to
    end in a traceback inside the sweep) is refused before any compute, naming the one at fault."""
    module = f"odd_refs_{abs(hash(body))}"  # (one module per case: an imported one is kept)
    (tmp_path / f"{module}.py").write_text(f"import jax.numpy as jnp\n\n\ndef ref(t):\n    {body}\n")
    text = SURVEY.replace('reference = "lawnmower"', f'reference = "{module}:ref"').replace("legs = 3\n", "")
    with pytest.raises(InvalidInput) as info:
        spec_mod.parse(tomllib.loads(text), base_dir=tmp_path)
    assert says in str(info.value) and "\n" not in str(info.value), str(info.value)


@pytest.mark.parametrize(
    "points, says",
    [
        (
            "[[0, 0], [nan, 0]]",
            "[path].points must be finite coordinates [m] of at most 1e+12 in magnitude, got nan",
        ),
        (
            "[[0, 0], [1e300, 0]]",
            "[path].points must be finite coordinates [m] of at most 1e+12 in magnitude",
        ),
        ("[[0, 0], [0, 0], [5, 5]]", "[path].points 0 and 1 are the same point"),
        ("[[0, 0], [10, 0], [0, 0]]", "[path].points: the path reverses at point 1"),
        (
            "[[0, 0], [10, 0], [10, 10]]\nturn_radius = 30.0",
            "[path].turn_radius 30 m is too large for the leg",
        ),
    ],
)
def test_nonsense_waypoints_are_refused_naming_the_path_table(points, says):
    """As the spec writes them (the builder calls them waypoints and turn_radius), before any run
    (spec.check_systems: what auvjax sweep checks before its first line)."""
    text = SURVEY.replace('reference = "lawnmower"', 'reference = "waypoints"').replace("legs = 3\n", "")
    with pytest.raises(InvalidInput) as info:
        spec_mod.check_systems(spec_mod.parse(tomllib.loads(text + f"[path]\npoints = {points}\n")))
    assert str(info.value).startswith(says) and "\n" not in str(info.value), str(info.value)


def test_a_systems_name_says_what_it_follows():
    from auvjax.systems import actuated, ilos, references
    from auvjax.systems.generic import TwelveState

    wp = references.waypoints([[0, 0], [50, 0], [50, 50]], turn_radius=5.0)
    line = references.resolve("line")
    assert TwelveState(ilos.CONTROLLER, reference=wp).name == "ilos along waypoints"
    assert TwelveState(ilos.CONTROLLER, reference=line).name == "ilos along a line"
    assert actuated.Actuated(ilos.CONTROLLER, reference=wp).name == "ilos on remus100 along waypoints"
