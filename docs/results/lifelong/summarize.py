"""Prints the README's lifelong table from the results.json files beside this script."""
import json
from pathlib import Path

here = Path(__file__).resolve().parent
print("| run | J_LRL after T9 | mean success, all 10 valves, after T9 | FWT | NBT | AUC |")
print("|---|---|---|---|---|---|")
for path in sorted(here.glob("*/results.json")):
    r = json.loads(path.read_text())
    t = r["transfer"]
    print(f"| {path.parent.name} | {r['j_lrl'][-1]:.2f} | {r['mean_success_all_tasks'][-1]:.2f} | "
          f"{t['fwt']:.2f} | {t['nbt']:.2f} | {t['auc']:.2f} |")
