"""Whole-process time of one sweep against a plain script doing the same work, side by side.

sweeps/fixed_costs.toml (262,144 cases x 600 steps, float32) through `auvjax sweep`, twice with
an empty compilation cache (the first run compiles, the second loads the compiled kernels), and
benchmarks/plain_sweep.py (the 12-state loop under jit(vmap(scan)), one device, a parquet table).
Each command is timed from its start to its end, interpreter start included, and its CPU time
(user + system, its threads and children together) is recorded beside. The three run in turn,
``--repeats`` times (default 5), each repeat with a fresh cache: this machine's speed moves by
10-40% between minutes (the plain script: 25-48 s), so the figures are medians and every ratio
is taken within a repeat; CPU seconds move less and show the work each run does.

    .venv/bin/python benchmarks/fixed_costs.py [--repeats N]
"""

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from auvjax.studies.bench import machine

SPEC = "sweeps/fixed_costs.toml"


CPU = {}  # command -> CPU seconds of its latest run


def timed(argv, env=None) -> float:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    CPU["last"] = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    return wall


def repeat() -> tuple[float, float, float, float, float, float]:
    """``(plain, first auvjax run, second auvjax run)`` seconds, one after the other, then their
    CPU seconds."""
    python = sys.executable
    auvjax = [python, "-m", "auvjax", "sweep", SPEC, "--overwrite", "--no-progress"]
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = {**os.environ, "AUVJAX_CACHE_DIR": cache}
        plain = timed([python, "benchmarks/plain_sweep.py", SPEC])
        cpu_plain = CPU["last"]
        cold = timed([*auvjax, "--out", out], env)
        cpu_cold = CPU["last"]
        warm = timed([*auvjax, "--out", out], env)
    return plain, cold, warm, cpu_plain, cpu_cold, CPU["last"]


def described(i: int, plain: float, cold: float, warm: float, *cpu: float) -> str:
    return (
        f"repeat {i + 1}: plain {plain:.1f} s, first {cold:.1f} s ({plain / cold:.2f}x), "
        f"second {warm:.1f} s ({plain / warm:.2f}x); CPU {cpu[0]:.1f}, {cpu[1]:.1f}, {cpu[2]:.1f} s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    runs = []
    for i in range(args.repeats):
        runs.append(repeat())
        print(described(i, *runs[-1]), flush=True)
    medians = [statistics.median(r[j] for r in runs) for j in range(6)]
    plain, cold, warm, cpu_plain, cpu_cold, cpu_warm = medians
    first = statistics.median(r[0] / r[1] for r in runs)
    second = statistics.median(r[0] / r[2] for r in runs)
    lines = [
        f"machine: {machine(devices=False)} (auvjax on one host device per core, the plain script on one)",
        f"medians of {len(runs)} repeats (plain, first, second run in turn; ratios within a repeat):",
        f"plain jit(vmap(scan)) script: {plain:.1f} s",
        f"auvjax sweep, first run (compiles): {cold:.1f} s ({first:.2f}x shorter)",
        f"auvjax sweep, second run (compiled kernels cached): {warm:.1f} s ({second:.2f}x shorter)",
        f"CPU seconds (user + system): plain {cpu_plain:.1f}, first {cpu_cold:.1f}, second {cpu_warm:.1f}",
        *(described(i, *r) for i, r in enumerate(runs)),
    ]
    text = "\n".join(lines) + "\n"
    print(text, end="")
    Path("results/bench").mkdir(parents=True, exist_ok=True)
    Path("results/bench/fixed_costs.txt").write_text(text)


if __name__ == "__main__":
    main()
