#!/usr/bin/env bash
# The reduced-scale locomotion grid behind the README's single-task table: DT and DRWKV4/5/6 on our
# hopper, halfcheetah and walker2d medium datasets, 3 seeds each, one run at a time on one thread.
# Resumable: finished runs (summary.json present) are skipped, interrupted ones resume from their checkpoint.
# Scale: the datasets' default 100k transitions; embedding 64 / 2 layers / head size 32, context 20,
# 1,000 updates of batch 64 (lr 8e-4, warmup 100), reward scale 0.001, CORL's first target return,
# 10 seeded evaluation episodes at the end.
set -euo pipefail
cd "$(dirname "$0")/../../.."
envs=${ENVS:-"hopper halfcheetah walker2d"}
declare -A target=([hopper]=3600 [halfcheetah]=12000 [walker2d]=5000)
for env in $envs; do
  for seed in 0 1 2; do
    for kind in dt drwkv4 drwkv5 drwkv6; do
      out="runs/locomotion-grid/$env-medium/$kind/seed$seed"
      docs="docs/results/locomotion/$env-medium/$kind/seed$seed"
      if [[ ! -f "$out/summary.json" ]]; then
        mkdir -p "$out"
        python -m drwkv.train --dataset "$env-medium" --kind "$kind" --seed "$seed" \
          --embed-dim 64 --n-layers 2 --head-size 32 --context-len 20 --updates 1000 --batch-size 64 \
          --reward-scale 0.001 --target-returns "${target[$env]}" --eval-every 0 --eval-episodes 10 \
          --num-threads 1 --no-progress --no-tensorboard --out "$out" > "$out.log" 2>&1
      fi
      mkdir -p "$docs"
      cp "$out/summary.json" "$out/curves.png" "$docs/"
      echo "$(date +%T) done $env $kind seed $seed"
    done
  done
done
