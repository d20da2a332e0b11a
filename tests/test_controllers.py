"""Controllers beyond the paper's: the ILOS baseline does what its integral action is for; users'
own controllers plug in by import path; controllers are compared in one sweep on identical cases."""

import tomllib

import numpy as np
import pandas as pd
import pytest
from conftest import PAPER, auvjax_together

from auvjax.sim import config, engine, kernels
from auvjax.studies import spec as spec_mod
from auvjax.studies import sweep
from auvjax.systems import ilos, registry
from auvjax.systems.schema import InvalidInput

ILOS = registry.system(ilos.CONTROLLER)


def path_errors(traj):
    """Along- and cross-track errors in the reference's path frame, from saved 12-state samples."""
    v, d = traj.y
    gamma = d.psi + np.arctan2(d.v, d.u)
    dx, dy = v.x - d.x, v.y - d.y
    return np.cos(gamma) * dx + np.sin(gamma) * dy, -np.sin(gamma) * dx + np.cos(gamma) * dy


def test_ilos_integral_action_removes_the_offset_a_constant_current_leaves_plain_los():
    """On a straight reference (r_d = 0) under a constant current, plain LOS (sigma = 0) settles
    on the cross-track offset e = Delta V_perp / (U_d - V_par) at which its heading crabs against
    the current (steady state of the closed loop, derived in the module's docstring); the integral
    of ILOS drives the cross-track and along-track errors to zero."""
    psi_d0, V, U, Delta = np.pi / 6, 0.5, 5.0, 4.0
    beta = psi_d0 + np.array([np.pi / 2, 2.0, np.pi / 2, 2.0])  # current's angle to the track
    sigma = np.array([0.5, 0.5, 0.0, 0.0])
    case = {"r_d": 0.0, "psi_d0": psi_d0, "V_C": V, "beta_C": beta, "sigma": sigma, "Delta": Delta}
    sim = config.SimConfig(t_final=300.0, dt=0.02, dtype="float64", tail=0.0)
    along, cross = path_errors(kernels.simulate(ILOS, case, sim, save_every=250))
    perp, par = V * np.sin(beta - psi_d0), V * np.cos(beta - psi_d0)
    np.testing.assert_allclose(cross[-1, :2], 0.0, atol=1e-8)  # ILOS: no offset
    np.testing.assert_allclose(cross[-1, 2:], (Delta * perp / (U - par))[2:], rtol=1e-8)  # LOS: offset
    assert np.all(np.abs(cross[-1, 2:]) > 0.3)
    np.testing.assert_allclose(along[-1], 0.0, atol=1e-8)  # the along-track integral, in both


def test_the_paper_law_refuses_a_straight_reference_and_ilos_takes_it():
    with pytest.raises(InvalidInput, match="r_d must be > 0"):
        PAPER.schema.validate({"r_d": 0.0})
    ILOS.schema.validate({"r_d": 0.0})
    table, _ = engine.run(pd.DataFrame({"r_d": [0.0, -0.3]}), {}, config.SimConfig(t_final=20.0), ILOS)
    assert (table["status"] == "ok").all()


COMPARE = """
[sim]
t_final = 20.0
dt = 0.02
tail = 5.0
guard_samples = 0
worst_trajectories = 0
[base]
gm_sigma_V = 0.05
noise_psi = 0.01
k1 = 1.3
[grid]
V_C = { values = [0.0, 0.3] }
controller = { values = ["yang-li-2016", "ilos"] }
u_d = { values = [4.0, 5.0] }
sigma = { values = [0.4] }
[random]
samples = 3
seed = 4
x0 = { uniform = [-3.0, 3.0] }
psi0 = { uniform = [-1.0, 1.0] }
"""


def test_controllers_compared_in_one_sweep_see_identical_cases(tmp_path):
    """The controller axis gives a ``controller`` column; every controller gets the same random
    poses and random stressor draws, so its rows equal those of the same spec run for it alone."""
    both = spec_mod.parse(tomllib.loads(COMPARE), "both")
    meta = sweep.run_sweep(both, tmp_path / "both", progress=False)
    assert meta["controllers"] == ["yang-li-2016", "ilos"]
    table = pd.read_parquet(tmp_path / "both" / "results.parquet")
    assert len(table) == 24 and set(table["controller"]) == {"yang-li-2016", "ilos"}
    assert table.loc[table["controller"] == "yang-li-2016", "sigma"].isna().all()  # an ILOS gain
    assert (table.loc[table["controller"] == "ilos", "sigma"] == 0.4).all()
    drop = {"yang-li-2016": "sigma = { values = [0.4] }\n", "ilos": "k1 = 1.3\n"}
    for name in ("yang-li-2016", "ilos"):
        alone_text = COMPARE.replace('controller = { values = ["yang-li-2016", "ilos"] }\n', "")
        alone_text = f'[system]\ncontroller = "{name}"\n' + alone_text.replace(drop[name], "")
        alone = spec_mod.parse(tomllib.loads(alone_text), name)
        sweep.run_sweep(alone, tmp_path / name, progress=False)
        mine = table[table["controller"] == name].reset_index(drop=True)
        solo = pd.read_parquet(tmp_path / name / "results.parquet")
        for col in ("x0", "psi0", "tail_pos_err", "peak_F_u", "energy"):
            np.testing.assert_array_equal(mine[col].to_numpy(), solo[col].to_numpy(), err_msg=(name, col))


USER_CONTROLLER = '''
"""A deliberately simple law: the paper's, ignorant of the current, with the surge gain doubled."""
from auvjax import Current, Params, Gains
from auvjax.systems.yang_li import control as paper_control


def control(y, model, *, k1=1.0, k3=3.0, k4=2.0, boost=2.0):
    gains = Gains(k1, boost * k1 * model.vehicle.m11 / model.vehicle.m22, k3, k4)
    return paper_control(y, Params(model.vehicle, gains, Current(0.0, 0.0)))
'''


def test_a_users_controller_next_to_the_spec_runs_and_its_gains_are_inputs(tmp_path):
    (tmp_path / "my_law.py").write_text(USER_CONTROLLER)
    (tmp_path / "s.toml").write_text(
        '[system]\ncontroller = "my_law:control"\n[sim]\nt_final = 20.0\ndt = 0.01\ndtype = "float64"\n'
        "guard_samples = 0\n[grid]\nboost = { values = [1.0, 2.0] }\nV_C = { values = [0.0, 0.3] }\n"
    )
    s = spec_mod.load(tmp_path / "s.toml")
    sweep.run_sweep(s, tmp_path / "out", progress=False)
    table = pd.read_parquet(tmp_path / "out" / "results.parquet")
    # boost = 1 is the paper's law without knowledge of the current: equal to it with V_C_hat = 0
    want, _ = engine.run(pd.DataFrame({"V_C": [0.0, 0.3]}), {"V_C_hat": 0.0}, s.sim, PAPER)
    got = table[table["boost"] == 1.0].reset_index(drop=True)
    np.testing.assert_allclose(got["tail_pos_err"], want["tail_pos_err"], rtol=1e-6)
    assert not np.allclose(table.loc[table["boost"] == 2.0, "tail_pos_err"], got["tail_pos_err"])


IMPORT = "from auvjax import Inputs\n\n"
BAD_MODULE = {
    "broken.py": "raise RuntimeError('boom at import')\n",
    "wrong.py": IMPORT + "def control(y, model):\n    return (y.vehicle.x, y.vehicle.y, 1.0)\n",
    "clash.py": IMPORT + "def control(y, model, *, V_C=1.0):\n    return Inputs(0.0, 0.0)\n",
    "nodefault.py": IMPORT + "def control(y, model, k):\n    return Inputs(k, k)\n",
    "fails.py": "import jax.numpy as jnp\nfrom auvjax import Inputs\n\n"
    "def control(y, model):\n    return Inputs(jnp.ones(3) @ jnp.ones(4), 0.0)\n",
}


BAD_CONTROLLERS = [
    ("pid", "unknown controller 'pid'; shipped: yang-li-2016, ilos"),
    ("nomodule:control", "no module 'nomodule'"),
    ("json:control", "module json has no attribute 'control'"),
    ("broken:control", "importing broken failed: RuntimeError: boom at import"),
    ("wrong:control", "must return Inputs(F_u, F_r)"),
    ("clash:control", "gain 'V_C' clashes with an input"),
    ("nodefault:control", "parameter 'k' needs a numeric default"),
    ("fails:control", "fails on the paper's case: TypeError"),
    ("a:b:c", "is not an import path"),
]


@pytest.fixture(scope="module")
def refused(tmp_path_factory):
    """A sweep naming each of BAD_CONTROLLERS, all run at once (conftest.auvjax_together), each in a
    folder of its own beside the modules of BAD_MODULE: controller -> (its result, its folder)."""
    folders = {c: tmp_path_factory.mktemp("ctl") for c, _ in BAD_CONTROLLERS}
    for controller, d in folders.items():
        for name, text in BAD_MODULE.items():
            (d / name).write_text(text)
        (d / "s.toml").write_text(f'[system]\ncontroller = "{controller}"\n[sim]\nt_final = 1.0\n')
    results = auvjax_together(
        [["sweep", d / "s.toml", "--out", d / "o"] for d in folders.values()], timeout=120
    )
    return {c: (res, folders[c]) for c, res in zip(folders, results, strict=True)}


@pytest.mark.parametrize(("controller", "message"), BAD_CONTROLLERS)
def test_bad_controllers_are_refused_before_compute_in_one_line(controller, message, refused):
    res, folder = refused[controller]
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in res.stderr, res.stderr
    assert not (folder / "o" / "results.parquet").exists()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[system]\ncontroller = 3", "[system].controller must be a controller name"),
        ("[system]\nkernel = 'fast'", "[system].kernel must be one of auto, generic"),
        ("[system]\ncontroller = 'ilos'\n[base]\nk1 = 1.0", "unknown input [base].k1"),
        ("[grid]\ncontroller = { values = ['ilos', 'ilos'] }", "names a controller twice"),
        ("[grid]\ncontroller = { linspace = [0, 1, 2] }", "must be {values ="),
        ("[system]\ncontroller = 'ilos'\n[grid]\ncontroller = { values = ['ilos'] }", "set in both"),
        (
            "[grid]\ncontroller = { values = ['yang-li-2016', 'ilos'] }\n[base]\nr_d = 0.0",
            "(controller yang-li",
        ),
        ("[base]\ncontroller = 'ilos'", "the controller goes in [system]"),
    ],
)
def test_bad_system_sections_are_refused_with_the_key_named(text, message):
    with pytest.raises(InvalidInput) as exc:
        spec_mod.parse(tomllib.loads(text))
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_the_generic_kernel_can_be_asked_for_and_agrees(tmp_path):
    text = "[sim]\nt_final = 10.0\ndt = 0.005\ndtype = 'float64'\n[grid]\nV_C = { values = [0.0, 0.4] }\n"
    fast = spec_mod.parse(tomllib.loads(text))
    generic = spec_mod.parse(tomllib.loads("[system]\nkernel = 'generic'\n" + text))
    assert type(fast.engine_system()).__name__ == "ErrorKernel"
    assert type(generic.engine_system()).__name__ == "TwelveState"
    assert fast.key != generic.key  # a resumed run cannot mix the two
    a, _ = engine.run(spec_mod.cases(fast), {}, fast.sim, fast.engine_system())
    b, _ = engine.run(spec_mod.cases(generic), {}, generic.sim, generic.engine_system())
    np.testing.assert_allclose(a["tail_pos_err"], b["tail_pos_err"], rtol=1e-8)


def test_ilos_heading_error_is_the_wrapped_angle_atan2_gives():
    """ILOS wraps its heading error by ``err - 2 pi round(err / 2 pi)`` (no trigonometry, for
    speed): the same angle as ``atan2(sin err, cos err)`` to rounding, over many turns, and the
    same law."""
    import jax
    import jax.numpy as jnp

    from auvjax.systems.base import Model
    from auvjax.systems.params import Current, Joint, State, Vehicle

    with jax.enable_x64(True):
        n = 20001
        psi = jnp.linspace(-40.0, 40.0, n)  # (about 13 turns either way)
        zero = jnp.zeros(n)
        y = Joint(State(zero + 3.0, zero - 2.0, psi, zero + 1.2, zero + 0.1, zero + 0.02),
                  State(zero, zero, zero + 0.3, zero + 1.5, zero, zero))  # fmt: skip
        g = dict(ilos.GAINS)
        veh = Vehicle(31.4, 59.3, 7.55, 10.0, 17.0, 9.6)
        F, _ = ilos.law(y, Model(veh, Current(0.0, 0.0)), g, (zero, zero))
        _, _, cross = ilos.path_errors(y)
        psi_los = y.ref.psi + jnp.arctan2(y.ref.v, y.ref.u) - jnp.arctan(cross / g["Delta"])
        err = psi - psi_los
        wrapped = jnp.arctan2(jnp.sin(err), jnp.cos(err))
        F_r = (veh.d33 * y.vehicle.r - (veh.m11 - veh.m22) * y.vehicle.u * y.vehicle.v
               + veh.m33 * (-g["k_psi"] * wrapped - g["k_r"] * (y.vehicle.r - y.ref.r)))  # fmt: skip
        assert float(jnp.max(jnp.abs(F.F_r - F_r))) < 1e-9 * float(jnp.max(jnp.abs(F_r)))
