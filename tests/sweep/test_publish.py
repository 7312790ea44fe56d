"""drwkv.sweep.publish: the README's and docs' tables of a grid come from the grid's files, and only the
marked blocks of a file change."""
import json
from pathlib import Path

import pytest

from drwkv.sweep.commands import get_command
from drwkv.sweep.publish import main as publish_main
from drwkv.sweep.publish import replace_blocks
from drwkv.sweep.spec import SweepSpec, expand, identity, write_identity


def lifelong_grid(out: Path) -> list:
    """A lifelong sweep's folder as the sweep leaves it: sweep.json, and results.json in finished trials."""
    command = get_command("lifelong")
    spec = SweepSpec("lifelong", None, {"tasks": (0, 1), "updates_per_task": 5, "replay_policy": "per-task-fifo"}, {"seed": [0, 1, 2]},
                     [{"kind": "dt", "strategy": "replay"}, {"kind": "dt", "strategy": "finetune"},
                      {"kind": "drwkv6", "strategy": "replay"}], "{kind}-{method}/seed{seed}", "a test grid")
    trials = expand(spec, command, out, threads=1)
    write_identity(out, identity(command, trials), spec, "0" * 40)
    return trials


def finish(trial, success: float, nbt: float, published: float) -> None:
    trial.output_dir.mkdir(parents=True, exist_ok=True)
    results = {"task_order": [0, 1], "stages_done": 2, "score_matrix": [[1.0, 2.0], [3.0, 5.0]],
               "mean_success_all_tasks": [0.5, success], "j_lrl": [0.5, success],
               "transfer": {"fwt": 0.1, "nbt": nbt, "auc": 0.4}, "published_mean_return_all_tasks": [1.0, published],
               "train_time_s": 1.0, "eval_time_s": 1.0}
    (trial.output_dir / "results.json").write_text(json.dumps(results))


def test_the_tables_are_computed_from_the_trials_files(tmp_path):
    out = tmp_path / "grid-x"
    trials = {t.name: t for t in lifelong_grid(out)}
    for seed, success in enumerate((0.6, 0.8, 0.7)):
        finish(trials[f"dt-replay-per-task-fifo/seed{seed}"], success, 0.2, 100.0 * (seed + 1))
    finish(trials["dt-finetune/seed0"], 0.3, 0.7, 50.0)
    # a trial part-way through (one of its two tasks) does not count
    trials["drwkv6-replay-per-task-fifo/seed0"].output_dir.mkdir(parents=True)
    (trials["drwkv6-replay-per-task-fifo/seed0"].output_dir / "results.json").write_text(
        json.dumps({"task_order": [0, 1], "stages_done": 1}))
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- results:grid-x -->\nstale\n<!-- /results:grid-x -->\n"
                      "<!-- results:other -->\nkept\n<!-- /results:other -->\nend\n")
    docs = tmp_path / "results.md"
    docs.write_text("<!-- cells:grid-x -->\n<!-- /cells:grid-x -->\n")
    assert publish_main([str(out), str(readme), str(docs)]) == 0

    text = readme.read_text()
    assert text.startswith("intro\n<!-- results:grid-x -->\n| kind |") and text.endswith("kept\n<!-- /results:other -->\nend\n")
    assert "stale" not in text
    rows = {line.split(" | ")[0].strip("| "): line for line in text.splitlines() if line.startswith("| d")}
    # mean 0.70 and population std 0.08 of (0.6, 0.8, 0.7); one fine-tuning seed is marked n=1
    assert "| 0.70 ± 0.08 (NBT 0.20) |" in rows["dt"] and "0.30 (NBT 0.70) (n=1)" in rows["dt"]
    assert "not run yet" in rows["drwkv6"]
    assert "4 of 9 trials done" in text
    cells = docs.read_text()
    assert "| dt | replay (per-task FIFO) | 3 of 3 | 0.70 ± 0.08 [0.60, 0.80, 0.70] |" in cells
    assert "200 ± 82 [100, 200, 300] |" in cells  # the published score, per seed
    assert "| drwkv6 | replay (per-task FIFO) | 0 of 3 | – |" in cells


def test_a_file_without_the_grids_block_is_left_alone_and_said(tmp_path, capsys):
    out = tmp_path / "grid-y"
    lifelong_grid(out)
    other = tmp_path / "other.md"
    other.write_text("no markers\n")
    assert publish_main([str(out), str(other)]) == 1
    assert other.read_text() == "no markers\n"
    assert "no block of grid-y (mark one with <!-- results:grid-y -->" in capsys.readouterr().out


@pytest.mark.parametrize("make, message", [
    (lambda p: None, "holds no readable sweep.json: not a sweep's directory"),
    (lambda p: (p / "sweep.json").write_text("{"), "holds no readable sweep.json"),
])
def test_bad_grid_folders_are_one_line_errors(tmp_path, capsys, make, message):
    out = tmp_path / "g"
    out.mkdir()
    make(out)
    readme = tmp_path / "README.md"
    readme.write_text("x\n")
    assert publish_main([str(out), str(readme)]) == 2
    assert message in capsys.readouterr().err


def test_replace_blocks_counts_and_keeps_the_markers():
    text, n = replace_blocks("a\n<!-- cells:g -->\nold\n<!-- /cells:g -->\n", "g", {"cells": "new\n", "results": "r"})
    assert n == 1 and text == "a\n<!-- cells:g -->\nnew\n<!-- /cells:g -->\n"


def test_a_locomotion_grid_has_its_dataset_and_the_published_figures_beside_it(tmp_path):
    command = get_command("train")
    out = tmp_path / "loco"
    spec = SweepSpec("train", None, {"updates": 10}, {"seed": [0, 1], "kind": ["dt", "drwkv6"]},
                     [{"dataset": "hopper-medium"}], "{dataset}/{kind}/seed{seed}", "")
    trials = {t.name: t for t in expand(spec, command, out, threads=1)}
    write_identity(out, identity(command, list(trials.values())), spec)
    for seed, score in enumerate((40.0, 50.0)):
        run = trials[f"hopper-medium/dt/seed{seed}"].output_dir
        run.mkdir(parents=True)
        (run / "summary.json").write_text(json.dumps({"normalized_score": score, "eval_mode": "window"}))
        (run / "policy.json").write_text(json.dumps({"dataset": {"normalized_return_mean": 30.64}}))
    readme = tmp_path / "README.md"
    readme.write_text("<!-- results:loco -->\n<!-- /results:loco -->\n<!-- cells:loco -->\n<!-- /cells:loco -->\n")
    assert publish_main([str(out), str(readme)]) == 0
    text = readme.read_text()
    assert "| hopper-medium | 30.6 | 45.0 ± 5.0 | not run yet | 62.17 / 82.05 / 69.86 / 68.23 | 65.1 |" in text
    assert "| hopper-medium | dt | 2 of 2 | 45.0 ± 5.0 [40.0, 50.0] | 45.0 ± 5.0 [40.0, 50.0] |" in text


def test_a_train_grid_with_more_axes_gets_one_row_per_cell(tmp_path):
    command = get_command("train")
    out = tmp_path / "maze"
    spec = SweepSpec("train", None, {"updates": 10, "dataset": "tmaze-L4"}, {"seed": [0, 1]},
                     [{"kind": "dt", "context_len": 4}, {"kind": "dt", "context_len": 4, "segment_starts": "episode"}],
                     "{kind}-{segment_starts}/seed{seed}", "")
    trials = {t.name: t for t in expand(spec, command, out, threads=1)}
    write_identity(out, identity(command, list(trials.values())), spec)
    for name, success in (("dt-uniform/seed0", 0.5), ("dt-episode/seed0", 1.0), ("dt-episode/seed1", 0.9)):
        run = trials[name].output_dir
        run.mkdir(parents=True)
        (run / "summary.json").write_text(json.dumps({"success_rate": success, "ms_per_update": 10.0,
                                                      "train_rss_increase_mb": 30.0}))
    docs = tmp_path / "results.md"
    docs.write_text("<!-- cells:maze -->\n<!-- /cells:maze -->\n")
    assert publish_main([str(out), str(docs)]) == 0
    text = docs.read_text()
    assert text.splitlines()[1].startswith("| segment_starts | n | success | ms / update | training memory, MB |")
    assert "| uniform | 1 of 2 | 0.50 | 10 | 30 |" in text
    assert "| episode | 2 of 2 | 0.95 ± 0.05 [1.00, 0.90] | 10 | 30 |" in text


def test_a_second_grid_adds_its_rows_to_the_first_grids_tables(tmp_path):
    first = lifelong_grid(tmp_path / "grid-a")
    command = get_command("lifelong")
    spec = SweepSpec("lifelong", None, {"tasks": (0, 1), "updates_per_task": 5, "replay_policy": "per-task-fifo"},
                     {"seed": [0, 1, 2]}, [{"kind": "drwkv7", "strategy": "replay"}], "{kind}-{method}/seed{seed}")
    second = expand(spec, command, tmp_path / "grid-a-drwkv7", threads=1)
    write_identity(tmp_path / "grid-a-drwkv7", identity(command, second), spec)
    finish(first[0], 0.6, 0.2, 100.0)
    finish(second[0], 0.9, 0.1, 200.0)
    readme = tmp_path / "README.md"
    readme.write_text("<!-- results:grid-a -->\n<!-- /results:grid-a -->\n")
    assert publish_main([str(tmp_path / "grid-a"), str(tmp_path / "grid-a-drwkv7"), str(readme)]) == 0
    rows = [line for line in readme.read_text().splitlines() if line.startswith("| d")]
    assert [r.split(" | ")[0] for r in rows] == ["| dt", "| drwkv6", "| drwkv7"]
    assert "0.90 (NBT 0.10) (n=1)" in rows[2]
