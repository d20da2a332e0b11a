"""Whole-process time of one sweep against a plain script doing the same work, side by side.

sweeps/fixed_costs.toml (262,144 cases x 600 steps, float32) through `auvjax sweep`, twice with
an empty compilation cache (the first run compiles, the second loads the compiled kernels), and
benchmarks/plain_sweep.py (the 12-state loop under jit(vmap(scan)), one device, a parquet table).
Each command is timed from its start to its end, interpreter start included.
"""

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from auvjax.studies.bench import machine


def timed(argv, env=None) -> float:
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, env=env)
    return time.perf_counter() - t0


def main() -> None:
    import os

    spec = "sweeps/fixed_costs.toml"
    python = sys.executable
    auvjax = [python, "-m", "auvjax", "sweep", spec, "--overwrite", "--no-progress"]
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = {**os.environ, "AUVJAX_CACHE_DIR": cache}
        plain = timed([python, "benchmarks/plain_sweep.py", spec])
        cold = timed([*auvjax, "--out", out], env)
        warm = timed([*auvjax, "--out", out], env)
    lines = [
        f"machine: {machine(devices=False)} (auvjax on one host device per core, the plain script on one)",
        f"plain jit(vmap(scan)) script: {plain:.1f} s",
        f"auvjax sweep, first run (compiles): {cold:.1f} s ({plain / cold:.1f}x shorter)",
        f"auvjax sweep, second run (compiled kernels cached): {warm:.1f} s ({plain / warm:.1f}x shorter)",
    ]
    text = "\n".join(lines) + "\n"
    print(text, end="")
    Path("results/bench").mkdir(parents=True, exist_ok=True)
    Path("results/bench/fixed_costs.txt").write_text(text)


if __name__ == "__main__":
    main()
