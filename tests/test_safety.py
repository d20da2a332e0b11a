"""Safe to leave running: one writer per output folder, killed runs resume, damaged chunks are
recomputed rather than trusted, unwritable outputs are refused."""

import json
import re
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest
from conftest import auvjax_together, run_together

from auvjax.sim import integrate
from auvjax.studies import folder
from auvjax.studies import sweep as sweep_mod

SPEC = """
name = "safe"
[sim]
t_final = 30.0
dt = 0.01
guard_samples = 0
worst_trajectories = 0
[grid]
V_C = { linspace = [0.0, 1.0, 24] }
[random]
samples = 64
seed = 5
x0 = { uniform = [-3.0, 3.0] }
"""


LINE = """
[[plot]]
kind = "line"
x = "V_C"
metric = "tail_pos_err"
reduce = "max"
"""
SUCCESS = LINE.replace('"tail_pos_err"', '"success"').replace('"max"', '"mean"')


def sweep(spec, out, *extra):
    return [sys.executable, "-m", "auvjax", "sweep", str(spec), "--out", str(out), "--chunk", "16", *extra]


def wait_for_chunks(proc, out, n):
    deadline = time.monotonic() + 120
    while len(list((out / "results").glob("part-*.parquet"))) < n:
        assert proc.poll() is None, "the sweep ended before it could be interrupted"
        assert time.monotonic() < deadline
        time.sleep(0.01)


def test_a_second_writer_into_a_running_sweeps_folder_is_refused(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC.replace("t_final = 30.0", "t_final = 600.0"))  # minutes: still running
    out = tmp_path / "out"
    first = subprocess.Popen(
        [*sweep(spec, out), "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        wait_for_chunks(first, out, 1)
        # paused, it still holds the folder's lock (an OS file lock held while its process lives)
        # and leaves the CPU to the two refused commands
        first.send_signal(signal.SIGSTOP)
        # a sweep whose step comes from an accuracy would run a pilot first: refused before it
        accurate = tmp_path / "accurate.toml"
        accurate.write_text(SPEC.replace("dt = 0.01", "accuracy = 1e-4"))
        for argv in (
            sweep(spec, out, "--overwrite"),
            sweep(accurate, out, "--overwrite"),
            [sys.executable, "-m", "auvjax", "report", str(out)],
        ):
            second = subprocess.run(argv, capture_output=True, text=True, timeout=120)
            assert second.returncode == 2, second.stderr
            assert second.stdout == "", second.stdout  # no plan or step line: nothing of it ran
            line = second.stderr.strip().splitlines()
            assert len(line) == 1 and "is being written by another auvjax run" in line[0]
            assert f"pid {first.pid}" in line[0] and "auvjax sweep" in line[0], line[0]
        assert first.poll() is None and len(list((out / "results").glob("part-*.parquet"))) >= 1
    finally:
        first.kill()
        first.wait()


def test_a_killed_run_resumes_and_recomputes_damaged_chunks(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text(SPEC)
    out = tmp_path / "out"
    first = subprocess.Popen(
        [*sweep(spec, out), "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    wait_for_chunks(first, out, 6)
    first.send_signal(signal.SIGKILL)
    first.wait()
    # damage two finished chunks: one truncated, one replaced by another chunk's rows
    parts = sorted((out / "results").glob("part-*.parquet"))
    parts[0].write_bytes(parts[0].read_bytes()[:100])
    parts[2].write_bytes(parts[1].read_bytes())
    # the resumed run and a clean one side by side (conftest.run_together)
    resumed, clean = run_together(
        [
            [*sweep(spec, out, "--resume"), "--no-progress"],
            [*sweep(spec, tmp_path / "clean"), "--no-progress"],
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stderr  # the killed run's lock does not block
    warnings = [x for x in resumed.stderr.splitlines() if "cannot be trusted" in x]
    assert len(warnings) == 2 and "chunk 0 " in warnings[0] and "chunk 2 " in warnings[1], resumed.stderr
    assert "auvjax: warning:" in warnings[0]
    assert clean.returncode == 0
    pd.testing.assert_frame_equal(
        pd.read_parquet(out / "results.parquet"), pd.read_parquet(tmp_path / "clean" / "results.parquet")
    )
    assert not (out / ".auvjax.writer").exists()


def test_an_output_folder_that_cannot_be_written_is_refused(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    (tmp_path / "s.toml").write_text("[sim]\nt_final = 1.0\n")
    results = auvjax_together(  # side by side
        [
            ["reproduce", "--out", blocker / "paper"],
            ["sweep", tmp_path / "s.toml", "--out", blocker / "x"],
        ],
        timeout=120,
    )
    for res in results:
        assert res.returncode == 2, res.stderr
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and "cannot write in the output folder" in lines[0], res.stderr


def test_a_finished_sweep_is_kept_unless_asked_and_its_stale_figures_go(tmp_path):
    """A rerun into a finished one-file sweep's folder: refused without a flag, its results and
    spec untouched; ``--resume`` keeps the table when it is this spec's (nothing recomputed),
    refuses another spec's and recomputes a damaged one with a warning; ``--overwrite`` replaces
    it. A figure the new spec no longer draws is deleted, with its CSV."""
    rows = SPEC.replace("dt = 0.01", "dt = 0.05")
    two, one, other = (tmp_path / f"{n}.toml" for n in ("two", "one", "other"))
    two.write_text(rows + LINE + SUCCESS)
    one.write_text(rows + LINE)  # the same rows, one figure fewer
    other.write_text(rows.replace("samples = 64", "samples = 32") + LINE)
    out = tmp_path / "out"
    table = out / "results.parquet"

    def run(spec, *flags):
        argv = [*sweep(spec, out), "--no-progress", *flags]
        return subprocess.run(argv, capture_output=True, text=True, timeout=300)

    assert run(two).returncode == 0
    assert (out / "line_success_mean_V_C.png").exists() and (out / "line_success_mean_V_C.csv").exists()
    first, written = pd.read_parquet(table), table.stat().st_mtime_ns
    computed = json.loads((out / "metadata.json").read_text())
    for spec, flags, says in (
        (two, (), "holds the results of a finished sweep (1,536 cases); pass --resume"),
        (other, ("--resume",), "holds another sweep's results"),
    ):
        res = run(spec, *flags)
        lines = res.stderr.strip().splitlines()
        assert res.returncode == 2 and res.stdout == "", res.stdout + res.stderr
        assert len(lines) == 1 and says in lines[0] and "--overwrite" in lines[0], res.stderr
    assert table.stat().st_mtime_ns == written and (out / "spec.toml").read_text() == two.read_text()

    res = run(one, "--resume")
    assert res.returncode == 0, res.stderr
    assert table.stat().st_mtime_ns == written  # kept as it was, not written again
    meta = json.loads((out / "metadata.json").read_text())
    assert meta["chunks_resumed"] == meta["n_chunks"] == 96 and meta["compute_s"] == 0
    assert meta["table_run"]["compute_s"] == computed["compute_s"] > 0  # how the kept table was computed
    assert meta["table_run"]["versions"] == computed["versions"]
    assert sorted(p.name for p in out.glob("*.png")) == meta["figures"] == ["line_tail_pos_err_max_V_C.png"]
    assert not (out / "line_success_mean_V_C.csv").exists()
    assert (out / "spec.toml").read_text() == one.read_text()

    table.write_bytes(table.read_bytes()[:1000])  # damaged: recomputed, never trusted
    res = run(one, "--resume")
    assert res.returncode == 0 and "results.parquet cannot be trusted" in res.stderr, res.stderr
    pd.testing.assert_frame_equal(pd.read_parquet(table), first)
    assert json.loads((out / "metadata.json").read_text())["chunks_resumed"] == 0

    res = run(other, "--overwrite")
    assert res.returncode == 0, res.stderr
    assert len(pd.read_parquet(table)) == 768 and not (out / "results").exists()


def test_only_an_earlier_runs_own_files_inside_its_folder_are_deleted(tmp_path):
    """What an earlier run's metadata names and this run did not write is deleted; a name that
    leads out of the folder, or one this run wrote, is not."""
    out = tmp_path / "out"
    out.mkdir()
    for name in ("old.png", "old.csv", "kept.png", "kept.csv", "mine.txt"):
        (out / name).write_text("x")
    (tmp_path / "outside.png").write_text("x")
    (out / "spec.toml").write_text("x")
    earlier = {
        "spec_key": "a",
        "figures": ["old.png", "kept.png", "../outside.png", 3, "spec.toml", ".png"],
        "trajectories": ["spec.toml", "trajectories/../spec.toml"],
    }
    (out / "metadata.json").write_text(json.dumps(earlier))
    folder.SweepFolder(out).remove_stale({"spec_key": "b", "figures": ["kept.png"]})
    (out / "metadata.json").unlink()
    assert sorted(p.name for p in out.iterdir()) == ["kept.csv", "kept.png", "mine.txt", "spec.toml"]
    assert (tmp_path / "outside.png").exists()
    damaged = ({"figures": 5}, {"figures": "old.png"}, {"trajectories": 3}, {"worst_trajectories": True})
    for meta in damaged:
        assert folder.outputs(meta) == set()  # (nothing named, nothing deleted, no traceback)


def test_a_kept_table_must_have_every_column_and_this_auvjaxs_version(tmp_path):
    from auvjax.studies import spec as spec_mod

    path = tmp_path / "s.toml"
    path.write_text(SPEC)
    spec = spec_mod.load(path)
    names = ["case", "sample", "status", "success", *integrate.METRIC_NAMES, "V_C", "x0"]
    whole = pd.DataFrame({n: range(spec.n_cases) for n in names})
    whole.to_parquet(tmp_path / "t.parquet")
    assert folder._unreadable(tmp_path / "t.parquet", spec) is None
    whole.drop(columns="tail_pos_err").to_parquet(tmp_path / "t.parquet")
    assert "lacks the column(s) tail_pos_err" in folder._unreadable(tmp_path / "t.parquet", spec)
    whole.iloc[1:].to_parquet(tmp_path / "t.parquet")
    assert "not one for each of the 1,536 cases" in folder._unreadable(tmp_path / "t.parquet", spec)
    now = folder.versions()["auvjax"]
    assert folder._other_version({"versions": {"auvjax": now}}) is None
    assert "computed by auvjax 0.0.1" in folder._other_version({"versions": {"auvjax": "0.0.1"}})
    assert "computed by auvjax None" in folder._other_version({"versions": "damaged"})


def test_a_damaged_manifest_is_refused_in_one_line_and_not_trusted(tmp_path):
    from auvjax.sim.store import ChunkStore
    from auvjax.systems.schema import InvalidInput

    store = ChunkStore(tmp_path, "k", 100, 4)
    store.open(resume=False)
    for damaged in ("", "[1]", '{"key": "k"}', '{"key": "k", "n_cases": "100", "chunk": 4}'):
        (store.dir / "_manifest.json").write_text(damaged)
        for resume in (False, True):
            with pytest.raises(InvalidInput, match="is damaged, so the chunks beside it cannot be trusted"):
                store.check(resume)
    assert not list(store.dir.glob(".*.tmp"))  # (the manifest is written through a temporary file)


def test_resume_and_overwrite_exclude_each_other_in_python_too(tmp_path):
    from auvjax.studies import spec as spec_mod
    from auvjax.systems.schema import InvalidInput

    (tmp_path / "s.toml").write_text(SPEC)
    with pytest.raises(InvalidInput, match="exclude each other"):
        sweep_mod.run_sweep(spec_mod.load(tmp_path / "s.toml"), tmp_path / "o", resume=True, overwrite=True)
    assert not (tmp_path / "o").exists()  # refused before the folder is made


def test_a_resume_with_another_chunk_size_is_told_which_one_resumes(tmp_path):
    from auvjax.sim.store import ChunkStore
    from auvjax.systems.schema import InvalidInput

    ChunkStore(tmp_path, "k", 100, 4).open(resume=False)
    for store, says in (
        (ChunkStore(tmp_path, "k", 100, 8), "this sweep's chunks of 4 cases (now 8); resume with chunk 4"),
        (ChunkStore(tmp_path, "j", 100, 4), "chunks of another sweep (spec key k, 100 cases; now j, 100)"),
    ):
        with pytest.raises(InvalidInput, match=re.escape(says) + ".*overwrite=True"):
            store.check(resume=True)
    ChunkStore(tmp_path, "k", 100, 4).check(resume=True)  # the same: resumed


def test_a_kept_table_starts_no_cluster(tmp_path, monkeypatch):
    from auvjax.sim import executors
    from auvjax.studies import spec as spec_mod

    (tmp_path / "s.toml").write_text(SPEC.replace("dt = 0.01", "dt = 0.1"))
    spec = spec_mod.load(tmp_path / "s.toml")
    sweep_mod.run_sweep(spec, tmp_path / "o", progress=False)

    def connect(scheduler):
        raise AssertionError(f"a cluster was started ({scheduler}) for a table that is kept")

    monkeypatch.setattr(executors, "connect", connect)
    meta = sweep_mod.run_sweep(spec, tmp_path / "o", progress=False, resume=True, scheduler="local:1")
    assert meta["chunks_resumed"] == meta["n_chunks"] and "table_run" in meta
