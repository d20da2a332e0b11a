#!/usr/bin/env bash
# On a machine with an accelerator (the device tool): the same engine, unchanged code.
# Assumes a carried .venv with jax[cuda]; writes everything under $OUT.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu-out}
mkdir -p "$OUT"
.venv/bin/python -c "import jax; print(jax.devices())" | tee "$OUT/devices.txt"
.venv/bin/auvjax bench --out "$OUT/bench" --cases 262144 | tee "$OUT/bench.txt"
.venv/bin/auvjax sweep sweeps/million.toml --out "$OUT/million" --chunk 262144 --no-progress | tee "$OUT/million.txt"
