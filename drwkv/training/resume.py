"""Whether a run directory may be resumed with a config: the saved config and the current one compared key by
key, as JSON (configs are flat: one key per field, see drwkv.training.config)."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

# Settings a resuming session may change: they say how a session runs, not what the run computes.
SESSION_SETTINGS = frozenset({"progress", "tensorboard", "num_threads", "cache_dir", "out"})


def config_defaults(config_cls: type) -> dict:
    """Every field's default, as JSON values (tuples as lists)."""
    values = {}
    for f in dataclasses.fields(config_cls):
        if f.default is not dataclasses.MISSING:
            values[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            values[f.name] = f.default_factory()
    return json.loads(json.dumps(values))


def changed_settings(saved: dict, current: dict, defaults: dict | None = None) -> list[str]:
    """The settings (not ``SESSION_SETTINGS``) in which two configs differ, compared as JSON. A setting the
    saved config does not have (a field added since it was written) counts as its default there."""
    saved, current = json.loads(json.dumps(saved)), json.loads(json.dumps(current))
    defaults = defaults or {}
    return sorted(k for k in current if k not in SESSION_SETTINGS
                  and saved.get(k, defaults.get(k)) != current[k])


def check_resumable(out: Path, saved: dict, current: dict, what: str = "run", defaults: dict | None = None) -> None:
    """Refuses to resume the run saved in ``out`` with settings other than those it was started with.

    ``saved`` and ``current`` are the two configs as dicts; they are compared as JSON (tuples as lists),
    leaving out the ``SESSION_SETTINGS``; ``defaults`` (``config_defaults``) stand in for settings that
    ``saved`` lacks.
    """
    changed = changed_settings(saved, current, defaults)
    saved, current = json.loads(json.dumps(saved)), json.loads(json.dumps(current))
    if changed:
        details = ", ".join(f"{k}: {saved.get(k)!r} -> {current[k]!r}" for k in changed)
        raise ValueError(f"run directory {out} holds a {what} with other settings ({details}); "
                         "choose another --out, or delete the directory to start over")
