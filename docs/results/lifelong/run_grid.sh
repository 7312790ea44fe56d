#!/usr/bin/env bash
# The reduced-scale lifelong grid behind the README's table (2 runs at a time, one thread each).
# Scale: 10 valves T0..T9, 100 episodes per valve, embedding 64 / 2 layers / head size 32,
# 150 updates of batch 64 per task, 10 seeded evaluation episodes per valve after every task, seed 0.
set -euo pipefail
cd "$(dirname "$0")/../../.."
common=(--embed-dim 64 --n-layers 2 --head-size 32 --updates-per-task 150 --eval-episodes 10
        --dataset-episodes 100 --num-threads 1 --progress false --seed 0)
run() {  # name, then flags
  local name=$1; shift
  python -m drwkv.lifelong "${common[@]}" "$@" --out "runs/lifelong-grid/$name" > "runs/lifelong-grid/$name.log" 2>&1
  mkdir -p "docs/results/lifelong/$name"
  cp "runs/lifelong-grid/$name/"{results.json,success_matrix.png,j_lrl.png} "docs/results/lifelong/$name/"
}
mkdir -p runs/lifelong-grid
run drwkv6-replay --kind drwkv6 --strategy replay &
run drwkv6-finetune --kind drwkv6 --strategy finetune &
wait
run dt-replay --kind dt --strategy replay &
run drwkv4-replay --kind drwkv4 --strategy replay &
wait
run drwkv5-replay --kind drwkv5 --strategy replay &
run drwkv6-multitask --kind drwkv6 --strategy multitask &
wait
run drwkv6-ewc --kind drwkv6 --strategy ewc &
wait
