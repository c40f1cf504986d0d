#!/usr/bin/env bash
# The reproduction study's runs (issue 15; docs/reproduction/README.md). Resumable: run it again after a stop
# and it trains only what is missing (the sweeps skip completed jobs and resume from checkpoints, plas-batched
# skips completed members, the CVAEs come from the cache). Two processes at a time, one thread each.
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1
OUT=${STUDY_OUT:-outputs/reproduction}
STEPS=(cvae.steps=15000 policy.steps=20000 eval.every=2500 eval.episodes=10 eval.last_k=3 checkpoint.every=5000)
mkdir -p "$OUT/logs"
echo "code $(git rev-parse HEAD) ($(git status --porcelain --untracked-files=no | wc -l) files changed), $(date -Is)" \
    >> "$OUT/logs/study.log"

figure6() {  # max latent action x seed: 12 members of one batched process, 3 CVAEs (one per seed)
    plas-batched --members seed=0,0,0,0,1,1,1,1,2,2,2,2 \
        --members policy.max_latent_action=0.5,1,2,3,0.5,1,2,3,0.5,1,2,3 \
        --out "$OUT/figure6" dataset=hopper-medium-replay source=local "${STEPS[@]}"
}
figure7() {  # epsilon at the dataset's max latent action (0.5); epsilon 0 is figure 6's 0.5; CVAEs reused
    plas -m +sweep=figure7 dataset=hopper-medium-replay source=local perturbation=eps0.05,eps0.2,eps0.5 \
        hydra.sweep.dir="$OUT/figure7" "${STEPS[@]}"
}
tables() {  # Latent and Latent+P (epsilon 0.05) on the medium and medium-expert (b) data
    plas -m +sweep=tables2-3 dataset=hopper-medium,hopper-medium-expert-b source=local-small \
        hydra.sweep.dir="$OUT/tables" "${STEPS[@]}"
}

{ figure6 && figure7; } > "$OUT/logs/figures.log" 2>&1 &
a=$!
tables > "$OUT/logs/tables.log" 2>&1 &
b=$!
wait $a && wait $b && echo "done $(date -Is)" >> "$OUT/logs/study.log"
