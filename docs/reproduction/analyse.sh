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
F7=$R/figure7/hopper-medium-replay-local/checkpoint.every=2000/cvae.steps=15000/eval.episodes=10/eval.every=1000/eval.last_k=3
# the table rows: the tables sweep, plus medium-replay's Latent (figure 6 at 0.5) and Latent+P (figure 7 at 0.05)
ROWS=("$R/tables" "$R/figure6/seed0/0" "$R/figure6/seed1/0" "$R/figure6/seed2/0" "$F7/perturbation=eps0.05")
python -m analysis tables "${ROWS[@]}" --out "$O/tables"
python -m analysis tables "${ROWS[@]}" --metric last-k --out "$O/tables-last3"
[ "${2:-all}" = tables ] && exit 0
python docs/reproduction/report.py --runs "$R" --out "$O/report"
python -m analysis sensitivity "$R/figure6" --out "$O/figure6"
python -m analysis ablation "$R/figure6" "$R/figure7" --mla 0.5 --out "$O/figure7"
python -m analysis curves "${ROWS[@]}" --out "$O/curves"
python -m analysis curves "$R/figure6" --out "$O/curves-figure6"
