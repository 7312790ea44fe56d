#!/usr/bin/env bash
# The reduced-scale lifelong grid behind the README's table: one thread per run, resumable (a rerun
# skips finished runs and resumes an interrupted one after its last finished task).
#   bash docs/results/lifelong/run_grid.sh            # everything, one run at a time
#   bash docs/results/lifelong/run_grid.sh main &     # seed 0 of every method ...
#   bash docs/results/lifelong/run_grid.sh seeds &    # ... beside the extra seeds of DRWKV6 replay / fine-tuning
# Scale: 10 valves T0..T9 (100 episodes each), embedding 64 / 2 layers / head size 32, 300 updates of
# batch 64 per task, 10 seeded evaluation episodes per valve after every task with 0.1 rad of reset noise
# on the fingers. Seed 0 for every method; seeds 1 (and 2, if there is time: SEEDS="1 2") for the
# headline pair, DRWKV6 with replay and with plain fine-tuning.
set -euo pipefail
cd "$(dirname "$0")/../../.."
part=${1:-all}
common=(--embed-dim 64 --n-layers 2 --head-size 32 --updates-per-task 300 --eval-episodes 10
        --dataset-episodes 100 --dclaw-eval-noise 0.1 --num-threads 1 --progress false)
run() {  # name, seed, then flags
  local name=$1 seed=$2; shift 2
  local out="runs/lifelong-grid/$name/seed$seed" docs="docs/results/lifelong/$name/seed$seed"
  mkdir -p "$out" "$docs"
  python -m drwkv.lifelong "${common[@]}" --seed "$seed" "$@" --out "$out" > "$out.log" 2>&1
  cp "$out/"{results.json,success_matrix.png,j_lrl.png} "$docs/"
  echo "$(date +%T) done $name seed $seed"
}
if [[ $part == all || $part == main ]]; then
  run drwkv6-replay 0 --kind drwkv6 --strategy replay
  run drwkv6-finetune 0 --kind drwkv6 --strategy finetune
  run dt-replay 0 --kind dt --strategy replay
  run drwkv4-replay 0 --kind drwkv4 --strategy replay
  run drwkv5-replay 0 --kind drwkv5 --strategy replay
  run drwkv6-multitask 0 --kind drwkv6 --strategy multitask
  run drwkv6-ewc 0 --kind drwkv6 --strategy ewc
fi
if [[ $part == all || $part == seeds ]]; then
  for seed in ${SEEDS:-1}; do
    run drwkv6-replay "$seed" --kind drwkv6 --strategy replay
    run drwkv6-finetune "$seed" --kind drwkv6 --strategy finetune
  done
fi
