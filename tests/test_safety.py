"""Safe to leave running: one writer per output folder, killed runs resume, damaged chunks are
recomputed rather than trusted, unwritable outputs are refused."""

import signal
import subprocess
import sys
import time

import pandas as pd
from conftest import auvjax_together, run_together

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
