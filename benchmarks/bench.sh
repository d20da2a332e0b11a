#!/usr/bin/env bash
# Engine vs peers at equal accuracy; see benchmarks/README.md.
set -euo pipefail
cd "$(dirname "$0")/.."
make .venv/.studies >/dev/null
.venv/bin/python -m pip install --quiet -e '.[bench]'
.venv/bin/auvjax bench "$@"
