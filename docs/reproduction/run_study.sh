#!/usr/bin/env bash
# The reproduction study's runs (issue 15; docs/reproduction/README.md), as six processes side by side, one
# torch thread each (`run_study.sh` runs all six; `run_study.sh figure7 tables-medium` only those). Resumable:
# run it again after a stop and it trains only what is missing (the sweeps skip completed jobs and resume
# interrupted ones from their checkpoints, plas-batched skips completed members, CVAEs come from the cache).
# figure7 and the tables reuse figure6's CVAEs when figure6 has trained them (same data, settings and seed).
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1
OUT=${STUDY_OUT:-outputs/reproduction}
STEPS=(cvae.steps=15000 policy.steps=10000 eval.every=1000 eval.episodes=10 eval.last_k=3 checkpoint.every=2000)
mkdir -p "$OUT/logs"

figure6() {  # max latent action x one seed on medium-replay: 4 members of one batched process, one CVAE
    plas-batched --members seed="$1" --members policy.max_latent_action=0.5,1,2,3 \
        --out "$OUT/figure6/seed$1" dataset=hopper-medium-replay source=local "${STEPS[@]}"
}
figure6-seed0() { figure6 0; }
figure6-seed1() { figure6 1; }
figure6-seed2() { figure6 2; }
figure7() {  # epsilon at medium-replay's max latent action (0.5); epsilon 0 is figure 6's 0.5
    plas -m +sweep=figure7 dataset=hopper-medium-replay source=local perturbation=eps0.05,eps0.2,eps0.5 \
        hydra.sweep.dir="$OUT/figure7" "${STEPS[@]}"
}
tables() {  # Latent and Latent+P (epsilon 0.05) on one dataset; seeds 0 and 1 (TABLE_SEEDS=0,1,2 for all 3:
            # on the shared 2 cores of the study's session the third seed's paper-size CVAEs did not fit)
    plas -m +sweep=tables2-3 dataset="$1" source=local-small seed="${TABLE_SEEDS:-0,1}" \
        hydra.sweep.dir="$OUT/tables" "${STEPS[@]}"
}
tables-medium() { tables hopper-medium; }
tables-medium-expert() { tables hopper-medium-expert-b; }

parts=("$@")
[ ${#parts[@]} -gt 0 ] || parts=(figure6-seed0 figure6-seed1 figure6-seed2 figure7 tables-medium tables-medium-expert)
echo "code $(git rev-parse HEAD) ($(git status --porcelain --untracked-files=no | wc -l) files changed), \
${parts[*]}, $(date -Is)" >> "$OUT/logs/study.log"
pids=()
for part in "${parts[@]}"; do
    "$part" >> "$OUT/logs/$part.log" 2>&1 &
    pids+=($!)
done
status=0
for pid in "${pids[@]}"; do wait "$pid" || status=1; done
echo "finished (status $status) ${parts[*]}, $(date -Is)" >> "$OUT/logs/study.log"
exit $status
