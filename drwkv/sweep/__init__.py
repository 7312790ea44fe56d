"""``python -m drwkv.sweep``: grids of ``drwkv.train`` / ``drwkv.lifelong`` runs, scheduled by Ray.

    python -m drwkv.sweep train --kind dt drwkv6 --seed 0 1 2 --updates 500 --out runs/my-grid
    python -m drwkv.sweep lifelong --config lifelong --out runs/lifelong-grid      # a packaged recipe
    python -m drwkv.sweep train --config my-spec.json --out DIR --address ray://head:10001

Every flag of the run command takes one or more values, each written as the run command takes it
(drwkv.flags), and the grid is the product of the lists: ``--tasks 0,1,2 3,4,5`` is two task orders,
``--normalize-states --no-normalize-states`` both booleans. A trial is
one ordinary run directory of the run command, under ``DIR``; its log goes to ``trial.log`` there.
Re-running the same command skips finished trials and resumes interrupted ones from their checkpoints.

The modules: ``spec`` (grids, spec files and validation; no Ray), ``trials`` (what one trial runs and
reads back), ``schedule`` (Ray: resources, retries, signals, live progress), ``report`` (results.csv,
summary.md, summary.png). Ray is imported only by ``schedule``, when a sweep starts.
"""
