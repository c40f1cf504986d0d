#!/usr/bin/env bash
# The same run (600 CVAE + 600 policy steps, Latent+P, 64-unit networks, a 2,000-transition D4RL-layout file)
# trained by an old commit's tree and by this one: their train_log.jsonl are compared byte for byte, and eval.csv
# without its wall_seconds column. Used for the redesign (issue 11): old = c34cb38.
#   bash docs/benchmarks/ab_same_results.sh /work/bench-old     # a worktree of the old commit
set -euo pipefail
old_tree=${1:?usage: ab_same_results.sh OLD_TREE}
new_tree=$(cd "$(dirname "$0")/../.." && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python -c "import sys; sys.path.insert(0, '$new_tree/tests'); from conftest import write_d4rl_file; \
from pathlib import Path; write_d4rl_file(Path('$work/hopper_tiny.hdf5'), n=2000, episode_len=200)"
for side in old new; do
  tree=$old_tree; [ "$side" = new ] && tree=$new_tree
  (cd "$tree" && PYTHONPATH=$tree PLAS_CVAE_CACHE=$work/cache-$side python -m plas dataset=hopper-medium \
     dataset.path="$work/hopper_tiny.hdf5" cvae.hidden=[64,64] policy.hidden=[64,64] perturbation.hidden=[64,64] \
     cvae.steps=600 policy.steps=600 eval.every=200 eval.episodes=3 log.every=50 perturbation.epsilon=0.05 \
     device=cpu hydra.run.dir="$work/run-$side" | grep completed)
  cut -d, -f1-5 "$work/run-$side/eval.csv" > "$work/eval-$side.csv"
done
cmp "$work/run-old/train_log.jsonl" "$work/run-new/train_log.jsonl" && echo "train_log.jsonl: identical"
cmp "$work/eval-old.csv" "$work/eval-new.csv" && echo "eval.csv: identical (wall_seconds aside)"
