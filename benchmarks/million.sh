#!/usr/bin/env bash
# One million 30 s closed-loop runs: wall time and peak memory; see benchmarks/README.md.
set -euo pipefail
cd "$(dirname "$0")/.."
make .venv/.studies >/dev/null
mkdir -p results/bench
log=results/bench/million.txt
: > "$log"
run() {  # $1: label, rest: auvjax sweep arguments
  local label=$1; shift
  echo "== $label" | tee -a "$log"
  /usr/bin/time -v .venv/bin/auvjax sweep "$@" --no-progress 2> >(grep -E "Elapsed|Maximum resident" >> "$log") | tee -a "$log"
  sleep 1
}
run "dt = 0.01 s (sweeps/million.toml as written)" sweeps/million.toml --overwrite
sed 's/^dt = 0.01$/dt = 0.02/; s/^name = "million"$/name = "million_dt002"/' sweeps/million.toml > /tmp/million_dt002.toml
run "dt = 0.02 s (same cases)" /tmp/million_dt002.toml --out /tmp/million_dt002 --overwrite
cat "$log"
