"""What a sweep is: its spec (from a spec file and/or flags), the grid of trials it expands to, and the checks
that run before any trial starts.

A spec file is a JSON object with these keys (all but ``command`` optional):

    command      "train" or "lifelong" (must match the sub-command)
    description  Markdown put at the top of summary.md (what the grid is, how to read it)
    preset       a preset of the run command, applied before everything else
    settings     {field: value}: fixed settings of every trial
    grid         {field: [value, ...]}: the axes; the trials are their product
    cases        [{field: value, ...}, ...]: linked settings (e.g. a dataset and its target return); the
                 grid's product is taken once per case
    run_dir      a template for each trial's run directory under --out, e.g. "{dataset}/{kind}/seed{seed}"
                 (default: "<field>=<value>/..." over the swept fields)

Field names are the run config's (``TrainConfig`` or ``LifelongConfig``); tuple settings are JSON lists.
Recipes we publish live beside this package in ``drwkv/configs/<name>.json`` and are named by ``<name>``.
"""
from __future__ import annotations

import dataclasses
import itertools
import json
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drwkv.flags import field_hints, flag
from drwkv.sweep.commands import Command
from drwkv.training.resume import SESSION_SETTINGS

SPEC_KEYS = ("command", "description", "preset", "settings", "grid", "cases", "run_dir")
RECIPE_DIR = Path(__file__).resolve().parent.parent / "configs"
# The settings a sweep fixes itself: each trial's directory, and its threads (from --cpus-per-trial).
SWEEP_OWNED = frozenset({"out"})


@dataclass
class SweepSpec:
    command: str
    preset: str | None = None
    settings: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    cases: list[dict[str, Any]] = field(default_factory=list)
    run_dir: str | None = None
    description: str = ""

    def axes(self) -> list[str]:
        """The swept fields: the cases' (in their order), then the grid's."""
        names = [name for case in self.cases for name in case]
        names += [name for name, values in self.grid.items()]
        return list(dict.fromkeys(names))

    def override(self, name: str, values: list[Any]) -> None:
        """A flag replaces whatever the spec file said about that field."""
        self.settings.pop(name, None)
        self.grid.pop(name, None)
        for case in self.cases:
            case.pop(name, None)
        self.cases = [dict(c) for c in {json.dumps(c, sort_keys=True): c for c in self.cases if c}.values()]
        if len(values) == 1:
            self.settings[name] = values[0]
        else:
            self.grid[name] = list(values)


@dataclass(frozen=True)
class Trial:
    name: str  # its run directory relative to --out
    swept: dict[str, Any]  # the value of every swept field
    config: Any  # the run config (TrainConfig / LifelongConfig), out = its run directory

    @property
    def output_dir(self) -> Path:
        return Path(self.config.out)


# --- values ------------------------------------------------------------------------------------------
def as_field_value(hint: Any, value: Any) -> Any:
    """A JSON list for a tuple setting becomes a tuple; everything else is checked by the config itself."""
    if typing.get_origin(hint) is tuple and isinstance(value, list):
        return tuple(value)
    return value


def value_text(value: Any) -> str:
    """A value as a path component: tuples joined by '-', paths by their last part, no separators."""
    if isinstance(value, (tuple, list)):
        text = "-".join(value_text(v) for v in value) or "none"
    elif isinstance(value, float):
        text = f"{value:g}"
    else:
        text = str(value)
        if "/" in text:
            text = Path(text).name or text.strip("/")
    return re.sub(r"[^A-Za-z0-9._+=-]", "_", text)


# --- spec files --------------------------------------------------------------------------------------
def recipe_names() -> list[str]:
    return sorted(p.stem for p in RECIPE_DIR.glob("*.json"))


def resolve_spec_path(text: str) -> Path:
    """A file path, or the name of a packaged recipe (drwkv/configs/<name>.json)."""
    path = Path(text).expanduser()
    if path.is_file():
        return path
    if (RECIPE_DIR / f"{text}.json").is_file():
        return RECIPE_DIR / f"{text}.json"
    if path.is_dir():
        raise ValueError(f"spec file {text} is a directory, not a JSON file")
    raise ValueError(f"spec file {text} does not exist and is not a recipe ({', '.join(recipe_names())})")


def load_spec(text: str, command: Command) -> SweepSpec:
    path = resolve_spec_path(text)
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"spec file {path} is not valid JSON: {error}") from None
    return parse_spec(raw, command, path)


def parse_spec(raw: Any, command: Command, path: Path) -> SweepSpec:
    """A spec from its JSON object (a spec file's, or the one sweep.json saved); errors name ``path``."""
    if not isinstance(raw, dict):
        raise ValueError(f"spec file {path} must hold a JSON object with keys {', '.join(SPEC_KEYS)}")
    unknown = sorted(set(raw) - set(SPEC_KEYS))
    if unknown:
        raise ValueError(f"spec file {path}: unknown key(s) {unknown}; known: {', '.join(SPEC_KEYS)}")
    if raw.get("command", command.name) != command.name:
        raise ValueError(f"spec file {path} is a {raw['command']!r} sweep, not {command.name!r}")
    hints = field_hints(command.config_cls)

    def fields(where: str, values: Any) -> dict[str, Any]:
        if not isinstance(values, dict):
            raise ValueError(f"spec file {path}: {where} must be an object of {command.config_cls.__name__} fields")
        bad = sorted(set(values) - set(hints))
        if bad:
            raise ValueError(f"spec file {path}: {where}: unknown setting(s) {bad} of {command.config_cls.__name__}")
        owned = sorted(set(values) & SWEEP_OWNED)
        if owned:
            raise ValueError(f"spec file {path}: {where}: {owned} is set by the sweep (--out)")
        return values

    settings = {k: as_field_value(hints[k], v) for k, v in fields("settings", raw.get("settings", {})).items()}
    grid = {}
    for name, values in fields("grid", raw.get("grid", {})).items():
        if not isinstance(values, list) or not values:
            raise ValueError(f"spec file {path}: grid.{name} must be a non-empty list of values")
        grid[name] = [as_field_value(hints[name], v) for v in values]
    cases = raw.get("cases", [])
    if not isinstance(cases, list):
        raise ValueError(f"spec file {path}: cases must be a list of objects")
    cases = [{k: as_field_value(hints[k], v) for k, v in fields(f"cases[{i}]", c).items()} for i, c in enumerate(cases)]
    preset = raw.get("preset")
    if preset is not None and preset not in command.presets:
        raise ValueError(f"spec file {path}: unknown preset {preset!r}; choose one of {', '.join(command.presets)}")
    run_dir = raw.get("run_dir")
    if run_dir is not None and not isinstance(run_dir, str):
        raise ValueError(f"spec file {path}: run_dir must be a string template such as \"{{kind}}/seed{{seed}}\"")
    return SweepSpec(command.name, preset, settings, grid, cases, run_dir, str(raw.get("description", "")))


# --- expansion and checks ----------------------------------------------------------------------------
def _make_config(command: Command, values: dict[str, Any], what: str):
    """The run config's own start-up validation (types, finiteness, ranges), its error prefixed with the
    swept values that caused it."""
    try:
        return command.config_cls(**values)
    except (ValueError, TypeError) as error:
        raise ValueError(f"{what}: {error}") from None


def _check_datasets(command: Command, trial_values: dict[str, Any], config) -> None:
    """Every dataset a trial names exists (a file or folder) or is one we can build, before anything trains."""
    from drwkv.training.datasets import dataset_names, is_dataset_name

    known = set(dataset_names())
    names = command.dataset_names(config)
    source = "dataset" if command.name == "train" else "datasets" if config.datasets else "tasks"
    for name in names:
        if not (Path(name).expanduser().exists() or is_dataset_name(name)):
            raise ValueError(f"{flag(source)} {trial_values.get(source, getattr(config, source))!r}: unknown "
                             f"dataset {name!r}: not a file or folder, and not one of {', '.join(sorted(known))}")


def expand(spec: SweepSpec, command: Command, out: Path, threads: int) -> list[Trial]:
    """Every trial of the spec, each config built and checked; raises ValueError before anything runs."""
    base = dict(command.presets[spec.preset]) if spec.preset else {}
    base.update(spec.settings)
    hints = field_hints(command.config_cls)
    for name in [*base, *spec.axes()]:
        if name not in hints:
            raise ValueError(f"{flag(name)}: not a setting of {command.config_cls.__name__}")
    _make_config(command, base, "settings")
    # Each swept value alone on the fixed settings: an error names the field and the value.
    for name, values in spec.grid.items():
        for value in values:
            _make_config(command, {**base, name: value}, f"{flag(name)} {value!r}")
    axes = spec.axes()
    template = spec.run_dir or "/".join(f"{name}={{{name}}}" for name in axes) or "trial"
    trials: list[Trial] = []
    by_dir: dict[str, dict] = {}
    grid_names = list(spec.grid)
    for case in spec.cases or [{}]:
        for combo in itertools.product(*(spec.grid[n] for n in grid_names)):
            values = {**base, **case, **dict(zip(grid_names, combo))}
            swept = {name: values[name] for name in axes if name in values}
            label = ", ".join(f"{flag(k)} {v!r}" for k, v in swept.items()) or "the trial"
            config = _make_config(command, values, label)
            # An axis that this trial's case leaves out takes the config's value (its default), so every
            # trial has every axis: results.csv's columns and summary.md's cells need them.
            swept = {name: swept[name] if name in swept else getattr(config, name) for name in axes}
            try:
                names = dataclasses.asdict(config)
                if hasattr(config, "method"):  # a derived label (LifelongConfig: strategy and replay policy)
                    names["method"] = config.method
                name = template.format(**{k: value_text(v) for k, v in names.items()})
            except (KeyError, IndexError, ValueError) as error:
                raise ValueError(f"run_dir template {template!r}: {error!r} is not a setting") from None
            if name in by_dir:
                raise ValueError(f"run_dir template {template!r} gives {name!r} to two trials ({by_dir[name]} and "
                                 f"{swept}); add the fields that tell them apart")
            by_dir[name] = swept
            config.out = str(out / name)
            if "num_threads" not in values:
                config.num_threads = threads  # torch's threads match the trial's CPUs
            if "progress" not in values:
                config.progress = False  # a progress bar in trial.log is noise; the sweep shows its own
            if "tensorboard" not in values and hasattr(config, "tensorboard"):
                config.tensorboard = False
            _check_datasets(command, swept, config)
            trials.append(Trial(name, swept, config))
    # Seed-major order: every cell's first seed runs before any cell's second, so a grid stopped part-way
    # has a figure for every cell (sorted() is stable, so the cells keep their order within a seed).
    if "seed" in axes:
        trials = sorted(trials, key=lambda t: json.dumps(t.swept.get("seed")) if "seed" not in spec.grid
                        else spec.grid["seed"].index(t.swept["seed"]))
    return trials


def identity(command: Command, trials: list[Trial]) -> dict[str, Any]:
    """What two sessions of one sweep must agree on: the command and every trial's directory and settings."""
    def settings(trial: Trial) -> dict[str, Any]:
        values = json.loads(json.dumps(dataclasses.asdict(trial.config)))
        return {k: v for k, v in values.items() if k not in SESSION_SETTINGS}

    return {"command": command.name, "trials": {t.name: settings(t) for t in trials}}


def check_same_sweep(out: Path, current: dict[str, Any], defaults: dict[str, Any] | None = None) -> None:
    """An --out that already holds a sweep must hold this one (``defaults``: the run config's field defaults)."""
    path = out / "sweep.json"
    if not path.exists():
        return
    saved = json.loads(path.read_text())
    if saved.get("command") != current["command"]:
        raise ValueError(f"{out} holds a {saved.get('command')!r} sweep, not {current['command']!r}; "
                         "choose another --out")
    old, new = saved.get("trials", {}), current["trials"]
    if defaults:  # a setting added to the run config since the sweep was written counts as its default
        old = {name: {**{k: v for k, v in defaults.items() if k in new.get(name, {})}, **values}
               for name, values in old.items()}
    if old == new:
        return
    added, removed = sorted(set(new) - set(old)), sorted(set(old) - set(new))
    changed = sorted(n for n in set(old) & set(new) if old[n] != new[n])
    details = []
    if added:
        details.append(f"new trials {added[:3]}" + (" ..." if len(added) > 3 else ""))
    if removed:
        details.append(f"missing trials {removed[:3]}" + (" ..." if len(removed) > 3 else ""))
    if changed:
        first = changed[0]
        diff = {k: (old[first].get(k), new[first].get(k)) for k in new[first] if old[first].get(k) != new[first].get(k)}
        details.append(f"trial {first!r} changed {', '.join(f'{k}: {a!r} -> {b!r}' for k, (a, b) in diff.items())}")
    raise ValueError(f"{out} holds a sweep with other settings ({'; '.join(details)}); "
                     "choose another --out, or delete it to start over")


def source_commit() -> str | None:
    """The git commit of the drwkv source this process runs (None outside a git checkout)."""
    import subprocess

    try:
        done = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True,
                              text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout.strip() or None if done.returncode == 0 else None


def read_commit(out: Path) -> str | None:
    """The commit the sweep in ``out`` last ran from, if it recorded one."""
    try:
        return json.loads((out / "sweep.json").read_text()).get("commit")
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def write_identity(out: Path, current: dict[str, Any], spec: SweepSpec, commit: str | None = None) -> None:
    out.mkdir(parents=True, exist_ok=True)
    payload = {**current, "spec": dataclasses.asdict(spec), "commit": commit}
    tmp = out / "sweep.json.tmp"
    tmp.write_text(json.dumps(payload, indent=2))
    tmp.replace(out / "sweep.json")
