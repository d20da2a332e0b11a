"""Sweeps on a real dask.distributed cluster: scheduler and workers as separate processes on
loopback; the table equals the local run's, also when a worker is killed mid-sweep, which costs
only the chunks that worker had (the scheduler's record says which)."""

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pandas as pd
import pytest
from conftest import PAPER, auvjax_together, require, require_module

HOW = "pip install 'auvjax[distributed]'"
distributed = require_module("distributed", HOW)

from auvjax.sim import config, engine, executors, store  # noqa: E402

BIN = os.path.dirname(sys.executable)
SIM = config.SimConfig(t_final=10.0, dt=0.01, dtype="float32", tail=3.0)


@pytest.fixture(autouse=True, scope="module")
def _needs_distributed():
    """Under CI a missing dask.distributed fails every test here (elsewhere the module skips)."""
    require(distributed, "the Python package 'distributed'", HOW)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def running_cluster():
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
    try:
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
        try:
            client.wait_for_workers(2, timeout=120)
            yield address, client, procs[1:]
        finally:
            client.close()
    finally:
        for p in procs:
            p.kill()
            p.wait()


@pytest.fixture
def cluster():
    with running_cluster() as c:
        yield c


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
    chunks = store.ChunkStore(tmp_path, "k", len(cases), 64)
    remote, info = engine.run(cases, {}, SIM, PAPER, chunk=64, store=chunks, executor=executors.Dask(client))
    pd.testing.assert_frame_equal(local, remote)
    assert info.n_chunks == 10 and len(info.devices) == 2
    assert len(list(chunks.dir.glob("part-*.parquet"))) == 10  # every chunk written as it came


@pytest.fixture(scope="module")
def killed(cases):
    """A sweep of 19 chunks on a cluster of its own, whose worker that computed the first chunk
    collected is killed (SIGKILL) as soon as the engine has that chunk's rows; with the
    scheduler's record of it: its transition log (every chunk task assigned to a worker, to
    ``processing``, and finished, ``processing -> memory``) and its ``remove-worker`` event (the
    dead worker's ``processing-tasks`` and ``lost-computed-tasks``: the chunks it was running and
    the finished ones whose only copy it held)."""

    def first_finished(dask_scheduler):
        """On the scheduler (defined here so that it travels by value): the first chunk task that
        finished."""
        for key, start, finish, *_ in dask_scheduler.transition_log:
            if str(key).startswith("_chunk_task") and (start, finish) == ("processing", "memory"):
                return str(key)

    def executed(dask_worker):
        """On a worker: the tasks it has run to the end."""
        return [str(e[0]) for e in dask_worker.state.log if len(e) > 2 and e[1:3] == ("executing", "memory")]

    def chunk_transitions(dask_scheduler):
        log = dask_scheduler.transition_log
        return [(str(k), a, b) for k, a, b, *_ in log if str(k).startswith("_chunk_task")]

    local, _ = engine.run(cases, {}, SIM, PAPER, chunk=32)
    with running_cluster() as (_, client, workers):
        pid_of = client.run(os.getpid)  # worker address -> process id
        process = {p.pid: p for p in workers}
        seen, victim = [], {}

        def kill_the_first_chunks_worker(n):
            seen.append(n)
            if len(seen) == 1:
                key = client.run_on_scheduler(first_finished)
                (address,) = [a for a, keys in client.run(executed).items() if key in keys]
                victim.update(key=key, address=address, process=process[pid_of[address]])
                victim["process"].send_signal(signal.SIGKILL)

        remote, info = engine.run(
            cases,
            {},
            SIM,
            PAPER,
            chunk=32,
            progress=kill_the_first_chunks_worker,
            executor=executors.Dask(client),
        )
        returncode = victim["process"].wait(timeout=30)
        deadline = time.monotonic() + 30
        while len(client.scheduler_info()["workers"]) != 1 and time.monotonic() < deadline:
            time.sleep(0.2)
        n_workers = len(client.scheduler_info()["workers"])
        removed = [
            e
            for _, e in client.get_events("all")
            if e.get("action") == "remove-worker" and e.get("worker") == victim["address"]
        ]
        log = client.run_on_scheduler(chunk_transitions)
    return {
        "local": local,
        "remote": remote,
        "info": info,
        "seen": seen,
        "victim": victim,
        "returncode": returncode,
        "n_workers": n_workers,
        "removed": removed,
        "log": log,
    }


def test_a_killed_worker_costs_only_its_chunks(killed, cases):
    k = killed
    assert k["returncode"] == -signal.SIGKILL and k["n_workers"] == 1
    pd.testing.assert_frame_equal(k["local"], k["remote"])  # every row, as computed locally
    n_chunks = k["info"].n_chunks
    assert n_chunks == 19 and k["info"].chunks_resumed == 0
    # the engine received each chunk once: 19 progress calls, every case once
    assert len(k["seen"]) == n_chunks and sum(k["seen"]) == len(cases)
    # what the scheduler says the dead worker had: the chunks it was running and those it held
    assert len(k["removed"]) == 1 and k["removed"][0]["expected"] is False
    running = set(k["removed"][0]["processing-tasks"])
    held = set(k["removed"][0]["lost-computed-tasks"])
    its = running | held
    keys = {key for key, _, _ in k["log"]}
    assert len(keys) == n_chunks and its <= keys
    started = Counter(key for key, _, to in k["log"] if to == "processing")
    finished = Counter(key for key, frm, to in k["log"] if (frm, to) == ("processing", "memory"))
    # recomputed: exactly its chunks, each once more; a running one finished once, a held one twice
    assert {key for key in keys if started[key] > 1} == its and its
    assert all(started[key] == 2 for key in its)
    assert all(finished[key] == 1 for key in running - held)
    assert all(finished[key] == 2 for key in held)
    # kept: every other chunk ran once, on a worker that stayed
    kept = keys - its
    assert all(started[key] == 1 and finished[key] == 1 for key in kept)
    assert len(kept) == n_chunks - len(its) and len(its) <= 4  # one worker's share in flight: a few
    assert sum(started.values()) == n_chunks + len(its)


def test_a_killed_worker_does_not_cost_the_chunks_already_collected(killed):
    """The executor's docstring: "a worker that dies loses only the chunks it was running". The
    chunk whose rows the engine had when its worker was killed is not recomputed."""
    held = set(killed["removed"][0]["lost-computed-tasks"])
    assert killed["victim"]["key"] not in held


@pytest.mark.slow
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
    bad = (("local:0", "needs N >= 1"), ("tcp://127.0.0.1:1", "cannot reach the dask scheduler"))
    results = auvjax_together(  # side by side, each with an output folder of its own
        [["sweep", spec, "--out", tmp_path / f"o{i}", "--scheduler", s] for i, (s, _) in enumerate(bad)],
        timeout=120,
    )
    for (_, message), res in zip(bad, results, strict=True):
        assert res.returncode == 2 and message in res.stderr and len(res.stderr.strip().splitlines()) == 1, (
            res.stderr
        )


USER_LAW = """
from auvjax import Current, Gains, Params
from auvjax.systems.yang_li import control as paper_control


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
