"""Sweeps on a real dask.distributed cluster: scheduler and workers as separate processes on
loopback; the table equals the local run's, also when a worker is killed mid-sweep."""

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

distributed = pytest.importorskip("distributed")

from conftest import PAPER  # noqa: E402

from auvjax.sim import engine, executors  # noqa: E402

BIN = os.path.dirname(sys.executable)
SIM = engine.SimConfig(t_final=10.0, dt=0.01, dtype="float32", tail=3.0)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cluster():
    """A scheduler and two single-threaded workers, each its own process (no nanny: a killed
    worker stays dead)."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    procs = [
        subprocess.Popen(
            [f"{BIN}/dask", "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env=env,
        )
    ]
    for _ in range(2):
        procs.append(
            subprocess.Popen(
                [
                    f"{BIN}/dask",
                    "worker",
                    address,
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                env=env,
            )
        )
    client = distributed.Client(address, timeout=60)
    client.wait_for_workers(2, timeout=120)
    yield address, client, procs[1:]
    client.close()
    for p in procs:
        p.kill()
        p.wait()


@pytest.fixture(scope="module")
def cases():
    rng = np.random.default_rng(3)
    n = 600
    return pd.DataFrame(
        {
            "V_C": rng.uniform(0, 1, n),
            "beta_C": rng.uniform(0, 6, n),
            "x0": rng.uniform(-3, 5, n),
            "k1": rng.uniform(0.5, 2, n),
        }
    )


def test_cluster_run_equals_the_local_run(cluster, cases, tmp_path):
    _, client, _ = cluster
    local, _ = engine.run(cases, {}, SIM, PAPER, chunk=64)
    store = engine.ChunkStore(tmp_path, "k", len(cases), 64)
    remote, info = engine.run(cases, {}, SIM, PAPER, chunk=64, store=store, executor=executors.Dask(client))
    pd.testing.assert_frame_equal(local, remote)
    assert info.n_chunks == 10 and len(info.devices) == 2
    assert len(list(store.dir.glob("part-*.parquet"))) == 10  # every chunk written as it came


def test_a_killed_worker_costs_only_its_chunks(cluster, cases):
    _, client, workers = cluster
    local, _ = engine.run(cases, {}, SIM, PAPER, chunk=32)
    seen = []

    def kill_one_after_the_first_chunk(n):
        seen.append(n)
        if len(seen) == 1:
            workers[0].send_signal(signal.SIGKILL)

    remote, _ = engine.run(
        cases,
        {},
        SIM,
        PAPER,
        chunk=32,
        progress=kill_one_after_the_first_chunk,
        executor=executors.Dask(client),
    )
    assert workers[0].wait(timeout=30) == -signal.SIGKILL
    pd.testing.assert_frame_equal(local, remote)
    deadline = time.monotonic() + 30
    while len(client.scheduler_info()["workers"]) != 1 and time.monotonic() < deadline:
        time.sleep(0.2)
    assert len(client.scheduler_info()["workers"]) == 1


def test_sweep_cli_on_a_cluster(cluster, tmp_path):
    address, _, _ = cluster
    spec = tmp_path / "s.toml"
    spec.write_text(
        "[sim]\nt_final = 5.0\ndt = 0.02\nguard_samples = 0\nworst_trajectories = 0\n"
        "[grid]\nV_C = { linspace = [0.0, 1.0, 5] }\n"
        "[random]\nsamples = 20\nseed = 2\nx0 = { uniform = [-2.0, 2.0] }\n"
    )
    args = [sys.executable, "-m", "auvjax", "sweep", str(spec), "--no-progress", "--chunk", "16"]
    on_cluster = subprocess.run(
        [*args, "--out", str(tmp_path / "c"), "--scheduler", address],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert on_cluster.returncode == 0, on_cluster.stderr
    assert "dask cluster" in on_cluster.stdout
    here = subprocess.run([*args, "--out", str(tmp_path / "l")], capture_output=True, text=True, timeout=300)
    assert here.returncode == 0, here.stderr
    pd.testing.assert_frame_equal(
        pd.read_parquet(tmp_path / "c" / "results.parquet"),
        pd.read_parquet(tmp_path / "l" / "results.parquet"),
    )


def test_bad_scheduler_addresses_are_refused(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text("[sim]\nt_final = 1.0\n")
    for sched, message in (
        ("local:0", "needs N >= 1"),
        ("tcp://127.0.0.1:1", "cannot reach the dask scheduler"),
    ):
        res = subprocess.run(
            [
                sys.executable,
                "-m",
                "auvjax",
                "sweep",
                str(spec),
                "--out",
                str(tmp_path / "o"),
                "--scheduler",
                sched,
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert res.returncode == 2 and message in res.stderr and len(res.stderr.strip().splitlines()) == 1, (
            res.stderr
        )


USER_LAW = """
from auvjax import Current, Gains, Params, control as paper_control


def control(y, model, *, k1=1.0, k3=3.0, k4=2.0):
    gains = Gains(k1, k1 * model.vehicle.m11 / model.vehicle.m22, k3, k4)
    return paper_control(y, Params(model.vehicle, gains, Current(0.0, 0.0)))
"""


@pytest.mark.slow
def test_a_users_controller_file_runs_on_workers_that_cannot_import_it(cluster, tmp_path):
    """The workers run in another folder: the module next to the spec travels by value."""
    address, _, _ = cluster
    (tmp_path / "blind_law.py").write_text(USER_LAW)
    spec = tmp_path / "s.toml"
    spec.write_text(
        '[system]\ncontroller = "blind_law:control"\n[sim]\nt_final = 5.0\ndt = 0.02\nguard_samples = 0\n'
        "worst_trajectories = 0\n[grid]\nV_C = { values = [0.0, 0.5] }\nk1 = { values = [0.8, 1.2] }\n"
    )
    args = [sys.executable, "-m", "auvjax", "sweep", str(spec), "--no-progress", "--chunk", "2"]
    remote = subprocess.run(
        [*args, "--out", str(tmp_path / "c"), "--scheduler", address],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert remote.returncode == 0, remote.stderr
    here = subprocess.run([*args, "--out", str(tmp_path / "l")], capture_output=True, text=True, timeout=300)
    assert here.returncode == 0, here.stderr
    pd.testing.assert_frame_equal(
        pd.read_parquet(tmp_path / "c" / "results.parquet"),
        pd.read_parquet(tmp_path / "l" / "results.parquet"),
    )
