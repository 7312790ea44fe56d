#!/usr/bin/env bash
# The reduced-scale lifelong grid behind the README's table: one thread per run, resumable (a rerun
# skips nothing it need not redo: a finished run returns at once, an interrupted one resumes after its
# last finished task).
#   bash docs/results/lifelong/run_grid.sh                    # everything, one run at a time
#   bash docs/results/lifelong/run_grid.sh main               # seed 0 of every method
#   bash docs/results/lifelong/run_grid.sh seeds              # seeds 1 and 2 (SEEDS=...) of the headline pair
#   bash docs/results/lifelong/run_grid.sh drwkv4-replay drwkv6-replay@2  # named runs (seed 0 unless @seed);
#                                                             several shells can share the work
# Scale: 10 valves T0..T9 (100 episodes each), embedding 64 / 2 layers / head size 32, 300 updates of
# batch 64 per task, 10 seeded evaluation episodes per valve after every task with 0.1 rad of reset noise
# on the fingers. The headline pair is DRWKV6 with replay and with plain fine-tuning.
set -euo pipefail
cd "$(dirname "$0")/../../.."
common=(--embed-dim 64 --n-layers 2 --head-size 32 --updates-per-task 300 --eval-episodes 10
        --dataset-episodes 100 --dclaw-eval-noise 0.1 --num-threads 1 --no-progress)
declare -A flags=(
  [drwkv6-replay]="--kind drwkv6 --strategy replay"
  [drwkv6-finetune]="--kind drwkv6 --strategy finetune"
  [dt-replay]="--kind dt --strategy replay"
  [drwkv4-replay]="--kind drwkv4 --strategy replay"
  [drwkv5-replay]="--kind drwkv5 --strategy replay"
  [drwkv6-multitask]="--kind drwkv6 --strategy multitask"
  [drwkv6-ewc]="--kind drwkv6 --strategy ewc"
)
MAIN=(drwkv6-replay drwkv6-finetune dt-replay drwkv4-replay drwkv5-replay drwkv6-multitask drwkv6-ewc)
run() {  # name, seed
  local name=$1 seed=$2
  local out="runs/lifelong-grid/$name/seed$seed" docs="docs/results/lifelong/$name/seed$seed"
  mkdir -p "$out" "$docs"
  # shellcheck disable=SC2086  # the flags are words
  python -m drwkv.lifelong "${common[@]}" --seed "$seed" ${flags[$name]} --out "$out" > "$out.log" 2>&1
  cp "$out/"{results.json,success_matrix.png,j_lrl.png} "$docs/"
  echo "$(date +%T) done $name seed $seed"
}
seeds() { for seed in ${SEEDS:-1 2}; do run drwkv6-replay "$seed"; run drwkv6-finetune "$seed"; done; }
case "${1:-all}" in
  all) for name in "${MAIN[@]}"; do run "$name" 0; done; seeds ;;
  main) for name in "${MAIN[@]}"; do run "$name" 0; done ;;
  seeds) seeds ;;
  *) for spec in "$@"; do
       name=${spec%@*} seed=0; [[ $spec == *@* ]] && seed=${spec#*@}
       [[ -n ${flags[$name]:-} ]] || { echo "unknown run $name" >&2; exit 2; }
       run "$name" "$seed"
     done ;;
esac
