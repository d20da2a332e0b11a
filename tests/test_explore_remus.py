"""A 6-DOF plant's saved worst trajectories (slow: compiles REMUS 100's kernels): the sweep
saves its depth, attitude, fins and propeller beside the path, and the page carries them."""

import json

import numpy as np
import pandas as pd
import pytest

SPEC = """
name = "remus_cells"
[sim]
t_final = 10.0
dt = 0.02
tail = 5.0
dtype = "float64"
worst_trajectories = 0
guard_samples = 0
[grid]
plant = { values = ["fossen-3dof", "remus100"] }
V_C = { values = [0.0, 0.3] }
[random]
samples = 3
seed = 1
x0 = { uniform = [-5.0, 5.0] }
[[plot]]
kind = "line"
x = "V_C"
metric = "tail_pos_err"
reduce = "max"
"""


@pytest.mark.slow
def test_a_remus_sweep_saves_and_draws_its_depth_attitude_fins_and_propeller(tmp_path):
    from auvjax.cli import main
    from auvjax.studies import explore

    (tmp_path / "r.toml").write_text(SPEC)
    assert main(["sweep", str(tmp_path / "r.toml"), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    out = tmp_path / "o"
    saved = pd.read_parquet(out / "trajectories.parquet")
    table = pd.read_parquet(out / "results.parquet").set_index("case")
    six = ["z", "phi", "theta", "delta_r", "delta_s", "n"]
    assert set(six) <= set(saved.columns) and len(saved["case"].unique()) == 12  # 2 x 2 cells, 3 each
    plant = table.loc[saved["case"], "plant"].to_numpy()
    assert saved.loc[plant == "fossen-3dof", six].isna().all().all()
    assert np.isfinite(saved.loc[plant == "remus100", six].to_numpy()).all()
    assert json.loads((out / "metadata.json").read_text())["cell_trajectories"]["cases"] == 12
    spec, meta, results = explore.load(out)
    data = explore.collect(out, spec, meta, results)
    assert data["why"] is None and data["source"] == "saved"
    remus = [tr for tr in data["trajectories"].values() if "remus100" in tr["label"]]
    assert len(remus) == 6 and all(len(tr["n"]) == len(data["t"]) for tr in remus)
    assert "propeller speed n" in explore.page(spec, meta, data)
