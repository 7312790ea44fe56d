"""Decision models: Decision Transformer (``dt``) and Decision-RWKV (``drwkv4``, ``drwkv5``, ``drwkv6``, ``drwkv7``).

    model = make_model("drwkv6", state_dim=17, act_dim=6, embed_dim=128, n_layers=3)
    actions = model(states, actions, returns_to_go, timesteps, padding_mask)   # (B, K, act_dim)
    state = model.initial_state(1)
    a, state = model.step(state, rtg, obs, t); state = model.push_action(state, a)
    model.save("m.pt"); model = load_model("m.pt")

See ``decision.py`` for the conventions (right padding, recurrent state) and ``config.py`` for options.
"""
from __future__ import annotations

import torch

from drwkv.models.config import KINDS, ModelConfig
from drwkv.models.decision import CHECKPOINT_FORMAT, DecisionModel, InferenceState

__all__ = ["KINDS", "ModelConfig", "DecisionModel", "InferenceState", "make_model", "load_model"]


def make_model(kind: str, state_dim: int, act_dim: int, **config) -> DecisionModel:
    """A freshly initialised model of ``kind``; ``config`` overrides any ModelConfig default."""
    return DecisionModel(ModelConfig(kind=kind, state_dim=state_dim, act_dim=act_dim, **config))


def load_model(path, map_location="cpu", kind: str | None = None) -> DecisionModel:
    """Rebuilds a model saved with ``model.save(path)``: same config, same weights, same dtype. ``kind``:
    the kind the caller expects; a checkpoint of another kind is refused, naming the kind it holds."""
    try:
        checkpoint = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as error:  # truncated or garbled files fail inside torch.load in many ways
        raise ValueError(f"{path} is not a readable drwkv.models checkpoint ({type(error).__name__}: {error})") from error
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a drwkv.models checkpoint (expected format {CHECKPOINT_FORMAT!r})")
    held = checkpoint.get("config", {}).get("kind") if isinstance(checkpoint.get("config"), dict) else None
    if kind is not None and held != kind:
        raise ValueError(f"{path} holds a {held!r} model, not {kind!r}")
    try:
        model = DecisionModel(ModelConfig.from_dict(checkpoint["config"]))
        state_dict = checkpoint["state_dict"]
        model.to(next(iter(state_dict.values())).dtype)
        model.load_state_dict(state_dict)
    except (KeyError, TypeError, RuntimeError, StopIteration, AttributeError) as error:
        raise ValueError(f"{path}: its config and weights do not make a model ({type(error).__name__}: {error})") from error
    return model
