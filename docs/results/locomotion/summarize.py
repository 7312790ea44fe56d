"""Prints the README's locomotion table and draws scores.png from the summary.json files beside this script
(<env>-medium/<kind>/seed<k>/summary.json), next to the Decision-RWKV paper's and CORL's numbers."""
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

here = Path(__file__).resolve().parent
KINDS = ("dt", "drwkv4", "drwkv5", "drwkv6")
# D4RL-normalised scores reported on the original D4RL v2 files (docs/results.md lists them).
PAPER = {"hopper-medium": (62.17, 82.05, 69.86, 68.23), "halfcheetah-medium": (42.53, 42.32, 42.52, 42.59),
         "walker2d-medium": (70.26, 66.94, 68.96, 71.79)}
CORL_DT = {"hopper-medium": 65.1, "halfcheetah-medium": 42.2, "walker2d-medium": 67.6}

scores: dict[tuple[str, str], list[float]] = {}
for path in sorted(here.glob("*-medium/*/seed*/summary.json")):
    summary = json.loads(path.read_text())
    scores.setdefault((summary["dataset"], summary["kind"]), []).append(summary["normalized_score"])
datasets = [d for d in PAPER if any((d, k) in scores for k in KINDS)]


def behaviour_score(name: str) -> float:
    """The dataset's own mean episode return, normalised: what imitating its behaviour policy scores."""
    from drwkv.datasets.cached import locomotion_dataset

    return locomotion_dataset(name.split("-")[0], "medium").summary()["normalized_return_mean"]


print("| dataset | its data | " + " | ".join(f"{k} (ours)" for k in KINDS)
      + " | paper DT / DRWKV4 / DRWKV5 / DRWKV6 | CORL DT |")
print("|---|---|" + "---|" * len(KINDS) + "---|---|")
for d in datasets:
    cells = []
    for k in KINDS:
        values = scores.get((d, k), [])
        cells.append(f"{np.mean(values):.1f} ± {np.std(values):.1f} (n={len(values)})" if values else "")
    print(f"| {d} | {behaviour_score(d):.1f} | " + " | ".join(cells) + f" | {' / '.join(f'{v:.1f}' for v in PAPER[d])} | {CORL_DT[d]:.1f} |")

fig, ax = plt.subplots(figsize=(8, 4))
width = 0.2
for i, k in enumerate(KINDS):
    means = [np.mean(scores.get((d, k), [np.nan])) for d in datasets]
    stds = [np.std(scores.get((d, k), [np.nan])) for d in datasets]
    ax.bar(np.arange(len(datasets)) + (i - 1.5) * width, means, width, yerr=stds, capsize=3, label=k)
ax.set_xticks(range(len(datasets)), datasets)
ax.set_ylabel("D4RL-normalised score (3 seeds)")
ax.set_title("Reduced scale: 1,000 updates, 64-wide 2-layer models")
ax.grid(axis="y", alpha=0.3)
ax.legend()
fig.tight_layout()
fig.savefig(here / "scores.png", dpi=110)
