#!/usr/bin/env bash
# Peak memory of a 10,000,000-case sweep against the same sweep at 2,000,000 cases (streamed
# cases, results as a Parquet dataset, figures read out of core); see benchmarks/README.md.
set -euo pipefail
cd "$(dirname "$0")/.."
make .venv/.studies >/dev/null
mkdir -p results/bench
log=results/bench/ten_million.txt
machine=$(.venv/bin/python -c "from auvjax.studies.bench import machine; print(machine(devices=False))")
echo "# $(date -u +%Y-%m-%dT%H:%MZ), $machine" > "$log"
run() {  # $1: label, rest: auvjax sweep arguments
  local label=$1; shift
  echo "== $label" | tee -a "$log"
  /usr/bin/time -v .venv/bin/auvjax sweep "$@" --no-progress 2> >(grep -E "Elapsed|Maximum resident" >> "$log") | tee -a "$log"
  sleep 1
}
sed 's/^samples = 100000$/samples = 20000/; s/^name = "ten_million"$/name = "two_million"/' sweeps/ten_million.toml > /tmp/two_million.toml
run "2,000,000 cases (samples = 20000)" /tmp/two_million.toml --out /tmp/two_million --overwrite
run "10,000,000 cases (sweeps/ten_million.toml as written)" sweeps/ten_million.toml --out /tmp/ten_million --overwrite
# the same without its last plot, the quantile line (exact quantiles gather the plotted metric)
awk '/^\[\[plot\]\]$/ {n++} n < 3' sweeps/ten_million.toml | sed 's/^name = "ten_million"$/name = "ten_million_noq"/' > /tmp/ten_million_noq.toml
run "10,000,000 cases without the quantile plot" /tmp/ten_million_noq.toml --out /tmp/ten_million_noq --overwrite
for d in /tmp/two_million /tmp/ten_million; do
  echo "$d/results: $(du -sh $d/results | cut -f1) in $(ls $d/results | grep -c part-) parts" | tee -a "$log"
done
mkdir -p results/ten_million
cp /tmp/ten_million/*.png /tmp/ten_million/*.csv /tmp/ten_million/metadata.json results/ten_million/
cat "$log"
