#!/usr/bin/env bash
# The same runs trained by an old commit's tree and by this one, their train_log.jsonl compared byte for byte,
# and eval.csv without its wall_seconds column: a Latent+P run (600 CVAE + 600 policy steps, epsilon 0.05,
# 64-unit networks, a 2,000-transition D4RL-layout file), and a plas-batched run of two members (seeds 0, 1;
# 300 + 300 steps), each member's files compared. Used for the redesigns (issue 11: old = c34cb38; issue 22:
# old = 7e18dd8).
#   bash docs/benchmarks/ab_same_results.sh /work/bench-old     # a worktree of the old commit
set -euo pipefail
old_tree=${1:?usage: ab_same_results.sh OLD_TREE}
new_tree=$(cd "$(dirname "$0")/../.." && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
python -c "import sys; sys.path.insert(0, '$new_tree/tests'); from conftest import write_d4rl_file; \
from pathlib import Path; write_d4rl_file(Path('$work/hopper_tiny.hdf5'), n=2000, episode_len=200)"
small="dataset=hopper-medium dataset.path=$work/hopper_tiny.hdf5 cvae.hidden=[64,64] policy.hidden=[64,64]
       perturbation.hidden=[64,64] eval.episodes=3 log.every=50 device=cpu"
for side in old new; do
  tree=$old_tree; [ "$side" = new ] && tree=$new_tree
  # shellcheck disable=SC2086  # $small: the overrides, one word each
  (cd "$tree" && PYTHONPATH=$tree PLAS_CVAE_CACHE=$work/cache-$side python -m plas $small \
     cvae.steps=600 policy.steps=600 eval.every=200 perturbation.epsilon=0.05 \
     hydra.run.dir="$work/run-$side" | grep completed)
  # shellcheck disable=SC2086
  (cd "$tree" && PYTHONPATH=$tree PLAS_CVAE_CACHE=$work/cache-batched-$side python -m plas.cli.batched \
     --members seed=0,1 --out "$work/batched-$side" $small cvae.steps=300 policy.steps=300 eval.every=100 \
     | grep "results in")
done
same() {  # old file, new file, name
  cmp "$1" "$2" && echo "$3: identical"
}
strip() { cut -d, -f1-5 "$1"; }  # eval.csv without wall_seconds
same "$work/run-old/train_log.jsonl" "$work/run-new/train_log.jsonl" "train_log.jsonl"
same <(strip "$work/run-old/eval.csv") <(strip "$work/run-new/eval.csv") "eval.csv (wall_seconds aside)"
for k in 0 1; do
  same "$work/batched-old/$k/train_log.jsonl" "$work/batched-new/$k/train_log.jsonl" \
    "plas-batched member $k train_log.jsonl"
  same <(strip "$work/batched-old/$k/eval.csv") <(strip "$work/batched-new/$k/eval.csv") \
    "plas-batched member $k eval.csv (wall_seconds aside)"
done
