#!/usr/bin/env bash
# The reproduction study's data (docs/reproduction/README.md), made here with plas-collect under the locked
# installs (requirements/lock.txt), one after another on one core: one SB3 SAC run (seed 0) gives the
# medium-replay file, the medium point's rollouts and, trained on, the expert's. Resumable: run it again after a
# stop and plas-collect resumes the SAC run from its last checkpoint; a file already made is kept as it is.
# Then `python docs/reproduction/fingerprints.py "$DATA"` compares the files with data_fingerprints.json.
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
collect hopper-medium-small env=hopper level=medium size=small
collect hopper-expert-small env=hopper level=expert size=small expert.max_steps=170000
collect hopper-medium-expert-small env=hopper level=medium-expert size=small expert.max_steps=170000
