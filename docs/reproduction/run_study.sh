#!/usr/bin/env bash
# The reproduction study, second edition (issue 25; docs/reproduction/README.md): every run 100,000 policy steps
# on a CVAE of 100,000 steps, evaluated every 5,000 steps on 10 episodes, the CVAE width by the appendix's rule
# from the data's size (network=by-size), lmbda 1, 5 seeds. Each part is one plas-batched process (its members
# trained as one batched model, one torch thread), STUDY_JOBS of them at a time (default 2: both cores).
#
#   bash docs/reproduction/run_study.sh                 # every part, in the order below
#   bash docs/reproduction/run_study.sh figure6-seed0   # only the parts named
#
# Resumable: run it again after a stop (any signal, SIGKILL included) and it trains only what is missing:
# plas-batched skips completed members and resumes an interrupted batched policy phase from the members'
# checkpoints (every 5,000 steps, and the step a signal stopped it after); the CVAEs come from the cache, a
# partial one resumes. Runs go to $STUDY_OUT (default outputs/reproduction2), data is read from $PLAS_DATA_DIR
# (made by collect_data.sh), CVAEs are cached in $PLAS_CVAE_CACHE. Run it from a clean checkout of the commit
# the README names (every run records its commit and whether the tree was clean).
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1
OUT=${STUDY_OUT:-outputs/reproduction2}
JOBS=${STUDY_JOBS:-2}
SCALE=(network=by-size cvae.steps=100000 policy.steps=100000 eval.every=5000 eval.episodes=10 eval.last_k=10
       checkpoint.every=5000)
# STUDY_EXTRA: overrides appended to every part (tests/test_reproduction.py runs the script at debug sizes)
read -ra EXTRA <<< "${STUDY_EXTRA:-}"
SCALE+=("${EXTRA[@]}")
SEEDS=${STUDY_SEEDS:-0,1,2,3,4}
mkdir -p "$OUT/logs"

figure6() {  # max latent action 0.5, 1, 2, 3 on hopper-medium-replay, one seed: 4 members sharing its CVAE
    plas-batched --members seed="$1" --members policy.max_latent_action=0.5,1,2,3 \
        --out "$OUT/figure6/seed$1" dataset=hopper-medium-replay source=local "${SCALE[@]}"
}
table() {  # Latent (epsilon 0) or Latent+P (0.05) on one dataset: its 5 seeds as members, each with its CVAE
    plas-batched --members seed="$SEEDS" --out "$OUT/tables/$1/epsilon$2" dataset="$1" source=local-small \
        perturbation.epsilon="$2" "${SCALE[@]}"
}
figure7() {  # epsilon at medium-replay's max latent action (0.5) for 5 seeds; epsilon 0 is figure 6's 0.5
    plas-batched --members seed="$SEEDS" --out "$OUT/figure7/epsilon$1" dataset=hopper-medium-replay \
        source=local policy.max_latent_action=0.5 perturbation.epsilon="$1" "${SCALE[@]}"
}
PARTS=(figure6-seed0 figure6-seed1 figure6-seed2 figure6-seed3 figure6-seed4
       table-medium-0 table-medium-0.05 table-medium-expert-b-0 table-medium-expert-b-0.05
       figure7-0.01 figure7-0.05 figure7-0.1 figure7-0.2 figure7-0.5)
part() {
    case "$1" in
        figure6-seed*) figure6 "${1#figure6-seed}" ;;
        table-medium-expert-b-*) table hopper-medium-expert-b "${1#table-medium-expert-b-}" ;;
        table-medium-*) table hopper-medium "${1#table-medium-}" ;;
        figure7-*) figure7 "${1#figure7-}" ;;
        *) echo "unknown part $1 (parts: ${PARTS[*]})" >&2; return 2 ;;
    esac
}

parts=("$@")
[ ${#parts[@]} -gt 0 ] || parts=("${PARTS[@]}")
echo "code $(git rev-parse HEAD) ($(git status --porcelain | wc -l) paths changed), ${parts[*]}, $(date -Is)" \
    >> "$OUT/logs/study.log"
status=0
running=()
for name in "${parts[@]}"; do
    while [ ${#running[@]} -ge "$JOBS" ]; do  # wait for a free core
        wait -n || status=1
        alive=(); for pid in "${running[@]}"; do kill -0 "$pid" 2>/dev/null && alive+=("$pid"); done
        running=("${alive[@]}")
    done
    echo "start $name, $(date -Is)" >> "$OUT/logs/study.log"
    ( rc=0; part "$name" >> "$OUT/logs/$name.log" 2>&1 || rc=$?
      echo "end $name (exit $rc), $(date -Is)" >> "$OUT/logs/study.log"; exit $rc ) &
    running+=($!)
done
for pid in "${running[@]}"; do wait "$pid" || status=1; done
echo "finished (status $status) ${parts[*]}, $(date -Is)" >> "$OUT/logs/study.log"
exit $status
