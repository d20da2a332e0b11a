"""The README's "Your own controller" example runs exactly as written: its controller file, its
spec and its commands, in a fresh folder; so do the library's examples (docs/library.md)."""

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pandas as pd

README = Path(__file__).parents[1] / "README.md"
LIBRARY = README.parent / "docs" / "library.md"


def example_blocks():
    text = README.read_text()
    section = text[text.index("## Your own controller") :]
    section = section[: section.index("\n## ", 1)]
    return re.findall(r"```(\w+)\n(.*?)```", section, re.S)


def test_the_readme_example_runs_as_written(tmp_path):
    blocks = example_blocks()
    assert [lang for lang, _ in blocks] == ["python", "toml", "bash"]
    for _, body in blocks[:2]:
        name = body.splitlines()[0].lstrip("# ").strip()  # each file's first line names it
        (tmp_path / name).write_text(body)
    code = blocks[0][1]
    assert 15 <= len([line for line in code.splitlines() if line.strip()]) <= 30
    for line in blocks[2][1].strip().splitlines():
        argv = shlex.split(line)
        assert argv[0] == "auvjax"
        res = subprocess.run(
            [sys.executable, "-m", "auvjax", *argv[1:]],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert res.returncode == 0, (line, res.stderr)
    out = tmp_path / "results" / "mine"
    table = pd.read_parquet(out / "results.parquet")
    assert set(table["controller"]) == {"yang-li-2016", "ilos", "my_controller:control"}
    mine = table[table["controller"] == "my_controller:control"]
    assert (
        set(mine["lookahead"]) == {2.0, 4.0}
        and table.loc[table["controller"] == "ilos", "lookahead"].isna().all()
    )
    assert (table["status"] == "ok").all()
    line = pd.read_csv(out / "line_tail_pos_err_max_V_C_lookahead_4.csv")
    assert set(line["controller"]) == set(table["controller"]) and len(line) == 18
    record = json.loads((out / "case_800" / "case.json").read_text())
    assert record["controller"] == "my_controller:control" and record["inputs"]["lookahead"] == 4.0
    assert (out / "report.html").stat().st_size > 100_000


def test_the_library_examples_run_without_warnings(tmp_path):
    """docs/library.md's examples, in order in one session, as written (its sweep writes into
    ``out/`` of a fresh folder)."""
    code = "\n".join(re.findall(r"```python\n(.*?)```", LIBRARY.read_text(), re.S))
    check = "\nassert traj.y.vehicle.x.shape == (3001,) and len(table) == 3\n"
    check += "assert list(compared['case']) == [0, 1, 2]\n"
    check += "assert batch.y.vehicle.x.shape == (301, 2) and batch.controls.F_u.shape == (301, 2)\n"
    check += "assert len(result.table) == 24 == result.metadata['n_cases'] == checked.n_cases\n"
    check += "import os\n"
    check += "assert set(result.table['sample']) == {0, 1, 2, 3} and os.path.isdir(result.folder)\n"
    check += "assert {'V_C', 'k1', 'status', 'success'} <= set(result.table.columns)\n"
    check += "assert list(theorem.all_hold(gains, 0.4)) == [True] * 4 + [False] * 2\n"
    check += "assert abs(bound[1] - 2.887) < 1e-3\n"  # k1 = 1: the exact bound per m/s
    res = subprocess.run(
        [sys.executable, "-W", "error", "-c", code + check],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr


def test_every_function_docs_model_names_exists():
    """docs/model.md names the function implementing each equation; a rename must update it."""
    import importlib

    text = (README.parent / "docs" / "model.md").read_text()
    refs = sorted(set(re.findall(r"`([a-z_.]+):([A-Za-z_][A-Za-z_0-9.]*)`", text)))
    assert len(refs) > 40
    for mod, name in refs:
        full = mod if mod.startswith("auvjax") else f"auvjax.systems.{mod}"
        obj = importlib.import_module(full)
        for part in name.split("."):
            assert hasattr(obj, part), f"docs/model.md: {mod}:{name} does not exist"
            obj = getattr(obj, part)
