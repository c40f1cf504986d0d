#!/usr/bin/env bash
# The study's figures and tables, rebuilt by `python -m analysis` from the committed runs
# (docs/reproduction/runs, copied there by collect_runs.py) into docs/reproduction/analysis (or $1);
# `analyse.sh OUT tables` makes only the tables, `analyse.sh OUT report` only the statistics and verdicts
# (docs/reproduction/report.py into OUT/report; the README's generated parts:
# `python docs/reproduction/report.py --readme docs/reproduction/README.md`). RUNS=FOLDER reads another edition's
# runs. tests/test_reproduction.py rebuilds the tables and the report and compares them with the committed ones.
set -euo pipefail
cd "$(dirname "$0")/../.."
R=${RUNS:-docs/reproduction/runs}
O=${1:-docs/reproduction/analysis}
if [ "${2:-all}" = report ]; then exec python docs/reproduction/report.py --runs "$R" --out "$O/report"; fi
# the table rows: the tables' parts, plus medium-replay's Latent (figure 6 at 0.5: member 0 of each seed) and
# Latent+P (figure 7 at epsilon 0.05); folders not there yet (a study still running) are left out
ROWS=()
for d in "$R/tables" "$R"/figure6/seed*/0 "$R/figure7/epsilon0.05"; do [ -d "$d" ] && ROWS+=("$d"); done
python -m analysis tables "${ROWS[@]}" --out "$O/tables"
python -m analysis tables "${ROWS[@]}" --metric last-k --out "$O/tables-last-k"
[ "${2:-all}" = tables ] && exit 0
python docs/reproduction/report.py --runs "$R" --out "$O/report"
python -m analysis sensitivity "$R/figure6" --out "$O/figure6"
if [ -d "$R/figure7" ]; then python -m analysis ablation "$R/figure6" "$R/figure7" --mla 0.5 --out "$O/figure7"; fi
python -m analysis curves "${ROWS[@]}" --out "$O/curves"
python -m analysis curves "$R/figure6" --out "$O/curves-figure6"
