#!/usr/bin/env bash
# Whole-process time of a 262,144-case sweep against a plain script, side by side (see
# benchmarks/fixed_costs.py); writes results/bench/fixed_costs.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
make .venv/.studies >/dev/null
.venv/bin/python benchmarks/fixed_costs.py "$@"
