"""stable-baselines3 glue: the algorithm classes, their checkpoints and the actor export to numpy."""
from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from drwkv.datasets.sac_actor import SquashedGaussianActor

ALGORITHMS = ("sac", "tqc")
# The policy class module SB3 records in a checkpoint's "data" entry, for each algorithm.
_POLICY_MODULES = {"stable_baselines3.sac.policies": "sac", "sb3_contrib.tqc.policies": "tqc"}


def algorithm_class(algo: str):
    """SB3's SAC, or TQC from sb3-contrib (same maintainers, same actor; distributional critics)."""
    if algo == "sac":
        from stable_baselines3 import SAC

        return SAC
    if algo == "tqc":
        from sb3_contrib import TQC

        return TQC
    raise ValueError(f"--algo must be one of {', '.join(ALGORITHMS)}, got {algo!r}")


def algorithm_label(algo: str) -> str:
    """The algorithm and the library version that trained it, as the policies' JSON records it."""
    if algo == "tqc":
        import sb3_contrib

        return f"TQC (sb3-contrib {sb3_contrib.__version__})"
    import stable_baselines3

    return f"SAC (stable-baselines3 {stable_baselines3.__version__})"


def actor_from_sb3(model) -> SquashedGaussianActor:
    """Copies a stable-baselines3 SAC or TQC actor's weights into a numpy ``SquashedGaussianActor``."""
    import torch

    actor = model.actor
    linears = [m for m in actor.latent_pi if isinstance(m, torch.nn.Linear)]
    others = [m for m in actor.latent_pi if not isinstance(m, (torch.nn.Linear, torch.nn.ReLU))]
    if others or type(actor.features_extractor).__name__ != "FlattenExtractor":
        raise ValueError("actor_from_sb3: only ReLU MLP actors on flat Box observations can be exported")
    if getattr(actor, "use_sde", False):
        raise ValueError("actor_from_sb3: gSDE actors are not supported")

    def pair(linear):
        return (linear.weight.detach().cpu().numpy().astype(np.float32).copy(),
                linear.bias.detach().cpu().numpy().astype(np.float32).copy())

    space = model.action_space
    return SquashedGaussianActor(
        hidden=tuple(pair(linear) for linear in linears),
        mean=pair(actor.mu),
        log_std=pair(actor.log_std),
        action_low=np.asarray(space.low, dtype=np.float32),
        action_high=np.asarray(space.high, dtype=np.float32),
    )


def load_sb3_checkpoint(path: Path, env, algo: str, **kwargs):
    """Loads an SB3 checkpoint, refusing one that is corrupt or from another algorithm (files untouched)."""
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, OSError) as error:
        raise SystemExit(f"experts: checkpoint {path} is corrupt or not an SB3 model ({error}); "
                         "move it away or pass another --name") from None
    module = str(data.get("policy_class", {}).get("__module__", ""))
    found = _POLICY_MODULES.get(module)
    if found != algo:
        raise SystemExit(f"experts: checkpoint {path} holds a {found.upper() if found else module or 'unknown'} "
                         f"model, not {algo.upper()}"
                         + (f" (pass --algo {found}, or another --name)" if found else ""))
    try:
        return algorithm_class(algo).load(path, env=env, device="cpu", **kwargs)
    except Exception as error:  # noqa: BLE001 - SB3 raises many types for a damaged archive
        raise SystemExit(f"experts: cannot load checkpoint {path}: {type(error).__name__}: {error}") from None
