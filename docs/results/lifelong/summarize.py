"""Prints the README's lifelong table from the results.json files beside this script (<run>/seed<k>/).

Each row is one method; with several seeds it shows mean +- std over them (population std).
"""
import json
from pathlib import Path

import numpy as np

here = Path(__file__).resolve().parent


def cell(values) -> str:
    values = [v for v in values if v is not None]
    if not values:
        return "n/a"
    return f"{np.mean(values):.2f}" + (f" ± {np.std(values):.2f}" if len(values) > 1 else "")


print("| run | seeds | mean success, all 10 valves, after T9 | J_LRL after T9 | FWT | NBT | AUC | time per run |")
print("|---|---|---|---|---|---|---|---|")
for folder in sorted(p for p in here.iterdir() if p.is_dir()):
    runs = [json.loads(path.read_text()) for path in sorted(folder.glob("seed*/results.json"))]
    runs = [r for r in runs if r["stages_done"] == len(r["task_order"])]
    if not runs:
        continue
    minutes = np.mean([(r["train_time_s"] + r["eval_time_s"]) / 60 for r in runs])
    print(f"| {folder.name} | {len(runs)} | {cell(r['mean_success_all_tasks'][-1] for r in runs)} | "
          f"{cell(r['j_lrl'][-1] for r in runs)} | {cell(r['transfer']['fwt'] for r in runs)} | "
          f"{cell(r['transfer']['nbt'] for r in runs)} | {cell(r['transfer']['auc'] for r in runs)} | "
          f"{minutes:.0f} min |")
