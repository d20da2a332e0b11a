"""``auvjax bench --plant remus100``: its ratios, its refusals, and a whole run against a stand-in
for PythonVehicleSimulator's modules (his code does not ship here)."""

import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from auvjax.studies import remus_bench as rb
from auvjax.systems.schema import InvalidInput


def test_ratios_are_cpu_time_ratios_to_the_faster_pvs_loop_and_to_numpy():
    rows = [
        rb.Timing("PythonVehicleSimulator loop (stepInput)", "", "float64", 1, 1000, 1.0, 0.5),
        rb.Timing("NumPy batch RK4 (numpy_remus)", "", "float64", 100, 10, 1.0, 0.01),
        rb.Timing("auvjax engine", "yang-li-2016", "float32", 1000, 100, 0.2, 0.05),
        rb.Timing("PythonVehicleSimulator loop (stepInput)", "", "float64", 1, 1000, 2.0, 0.25),
    ]
    t = rb.table(rows)
    pvs = 1000 / 0.25  # the faster of the two loops, by CPU time
    np.testing.assert_allclose(t["steps_per_cpu_s"], [2000, 100000, 2e6, 4000])
    np.testing.assert_allclose(t["vs_pvs_cpu"], np.array([2000, 100000, 2e6, 4000]) / pvs)
    np.testing.assert_allclose(t["vs_numpy_cpu"], np.array([2000, 100000, 2e6, 4000]) / 100000)
    assert math.isnan(rb.table(rows[1:3])["vs_pvs_cpu"].iloc[0])  # (no PVS loop timed: NaN, not 1)


def test_a_path_without_his_checkout_is_refused_in_one_line(tmp_path):
    with pytest.raises(InvalidInput, match="no PythonVehicleSimulator checkout"):
        rb.load_pvs(tmp_path)


@pytest.mark.parametrize(
    "flags, message",
    [
        (["--plant", "remus100", "--pvs", "/nonexistent/pvs"], "no PythonVehicleSimulator checkout"),
        (["--pvs", "/tmp"], "needs --plant remus100"),
        (["--plant", "remus100", "--cases", "0"], "--cases must be >= 1"),
    ],
)
def test_bad_flags_exit_2_in_one_line(flags, message, tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "auvjax", "bench", *flags, "--out", str(tmp_path / "b")],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


STAND_IN_GNC = """
import numpy as np

def attitudeEuler(eta, nu, h):
    return eta + h * np.concatenate([nu[:3], nu[3:]])
"""
STAND_IN_REMUS = """
import numpy as np

class remus100:
    def __init__(self, mode, *args):
        self.nu = np.array([1.0, 0, 0, 0, 0, 0])
        self.u_actual = np.zeros(3)
        self.calls = 0

    def stepInput(self, t):
        return np.zeros(3)

    def dynamics(self, eta, nu, u_actual, u_control, h):
        self.calls += 1
        return nu * (1 - 0.01 * h), u_actual
"""


@pytest.mark.slow
def test_a_whole_run_times_every_method_and_writes_its_table(tmp_path):
    root = tmp_path / "pvs" / "src" / "python_vehicle_simulator"
    (root / "vehicles").mkdir(parents=True)
    (root / "lib").mkdir()
    (root / "lib" / "gnc.py").write_text(textwrap.dedent(STAND_IN_GNC))
    (root / "lib" / "mainLoop.py").write_text("")
    (root / "vehicles" / "remus100.py").write_text(textwrap.dedent(STAND_IN_REMUS))
    out = tmp_path / "b"
    cmd = [sys.executable, "-m", "auvjax", "bench", "--plant", "remus100", "--cases", "64", "--repeats", "1"]
    r = subprocess.run(
        [*cmd, "--pvs", str(tmp_path / "pvs"), "--out", str(out)], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    import pandas as pd

    t = pd.read_csv(out / "bench_remus.csv")
    assert list(t["method"]) == [
        "PythonVehicleSimulator loop (stepInput)",
        "NumPy batch RK4 (numpy_remus)",
        "auvjax engine",
        "auvjax engine",
        "PythonVehicleSimulator loop (stepInput)",
    ]
    assert list(t["law"].fillna("")) == ["", "", "yang-li-2016", "ilos", ""]
    assert (t["cases"] == [1, 64, 64, 64, 1]).all() and (t["steps"] == [20000, 25, 1000, 1000, 20000]).all()
    assert max(t["vs_pvs_cpu"].iloc[[0, 4]]) == pytest.approx(1.0)
    assert "machine: " in r.stdout and "cores" in r.stdout
