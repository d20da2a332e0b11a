#!/usr/bin/env bash
# Rare events: cross-entropy importance sampling and plain Monte Carlo on 2,000 simulations against
# brute force (a 1,000,000-case sweep of the same spec) and the exact p = 1e-3 of sweeps/rare.toml;
# writes results/bench/estimate.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
make .venv/.studies >/dev/null
mkdir -p results/bench
log=results/bench/estimate.txt
x=$(.venv/bin/python -c "from auvjax.systems import theorem; from auvjax.systems.params import Gains; print(repr(float(theorem.analytic_bound(Gains.tied(), 0.4, 1.0)) * 0.4995))")
{
  echo "== $(lscpu | sed -n 's/^Model name: *//p'), threshold $x m (exact p = 1e-3)"
  for m in ce mc; do
    /usr/bin/time -f "wall %e s" .venv/bin/auvjax estimate sweeps/rare.toml --metric tail_pos_err --threshold "$x" \
      --budget 2000 --seed 1 --method $m --out /tmp/rare-$m 2>&1
  done
  echo "== brute force: 1,000,000 cases"
  /usr/bin/time -f "wall %e s" .venv/bin/auvjax sweep sweeps/rare.toml --out /tmp/rare-brute --overwrite --no-progress 2>&1
  .venv/bin/python - "$x" <<'PY'
import sys
import pandas as pd
from auvjax.studies import confidence
x = float(sys.argv[1])
t = pd.read_parquet("/tmp/rare-brute/results.parquet", columns=["tail_pos_err"])
k, n = int((t["tail_pos_err"] > x).sum()), len(t)
lo, hi = confidence.interval(k, n)
print(f"brute force: {k} of {n:,} exceed: p = {k / n:.4g}, exact 95% [{lo:.4g}, {hi:.4g}]")
PY
} | tee "$log"
