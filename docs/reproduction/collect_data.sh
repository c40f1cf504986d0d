#!/usr/bin/env bash
# The reproduction study's data (docs/reproduction/README.md), made here with plas-collect under the locked
# installs (requirements/lock.txt), one after another on one core. Two SB3 SAC runs of seed 0:
# - the default one (evaluations every 5,000 steps) gives the medium-replay file: its replay data up to the
#   first evaluation at the medium target (REF_MAX / 3);
# - one evaluated every 1,000 steps (eval.every=1000) gives the medium and expert policies: the default's
#   coarse evaluations found its medium point only at 175,000 steps, at 2567 (normalised 80, nearly expert
#   level), and an expert budget below that would have made the expert the medium policy (plas-collect now
#   refuses it). The finer evaluations stop nearer the target; the expert is that run trained on until an
#   evaluation reaches REF_MAX or 300,000 steps.
# Resumable: run it again after a stop and plas-collect resumes a SAC run from its last checkpoint (which
# reseeds it: docs/DATASETS.md); a file already made is kept as it is. Then
# `python docs/reproduction/fingerprints.py "$DATA"` compares the files with data_fingerprints.json.
set -euo pipefail
cd "$(dirname "$0")/../.."
export OMP_NUM_THREADS=1
DATA=${PLAS_DATA_DIR:-outputs/datasets}
WORK=${PLAS_COLLECT_DIR:-outputs/collect}
mkdir -p "$DATA"

collect() {  # plas-collect ARGS...: skipped where its file is already there
    local out=$1; shift
    if [ -f "$DATA/$out.hdf5" ]; then echo "kept $DATA/$out.hdf5"; return; fi
    plas-collect "$@" data_dir="$DATA" work_dir="$WORK" progress=false
}
collect hopper-medium-replay env=hopper level=medium-replay
FINE=(eval.every=1000 expert.max_steps=300000)
collect hopper-medium-small env=hopper level=medium size=small "${FINE[@]}"
collect hopper-expert-small env=hopper level=expert size=small "${FINE[@]}"
collect hopper-medium-expert-small env=hopper level=medium-expert size=small "${FINE[@]}"
