"""The typed configuration of a single-task training run, its presets, and its command line.

One dataclass holds every setting (CORL style). A run's settings come, later overriding earlier, from:
the dataclass defaults, a named preset (``--preset``), a JSON config file (``--config``), and
command-line flags (``--updates 500``). The resolved config is written to the run directory, so a run
is fully described by its ``config.json``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drwkv.mixed_precision import check_precision
from drwkv.models.config import KINDS
from drwkv.models.decision import WEIGHT_DECAY_SCOPES


# Evaluation reset noise on the D'Claw fingers (drwkv_envs.dclaw's reset_noise_scale, which allows 0-0.5 rad):
# the fixed task is deterministic, so without it a success "rate" is 0 or 1. Shared with LifelongConfig.
DCLAW_EVAL_NOISE = 0.1


def check_dclaw_eval_noise(value: float) -> None:
    """At config time, not at the first evaluation after training."""
    if not 0.0 <= value <= 0.5:
        raise ValueError(f"dclaw_eval_noise must be in [0, 0.5] radians, got {value}")


LOSS_NORMALIZATIONS = ("real-steps", "all-slots")


def check_recipe(config) -> None:
    """The recipe fields TrainConfig and LifelongConfig share: one clear error per bad value."""
    from drwkv.training.evaluation import resolve_eval_mode

    if config.loss_normalization not in LOSS_NORMALIZATIONS:
        raise ValueError(f"loss_normalization must be one of {LOSS_NORMALIZATIONS}, got {config.loss_normalization!r}")
    if config.weight_decay_scope not in WEIGHT_DECAY_SCOPES:
        raise ValueError(f"weight_decay_scope must be one of {WEIGHT_DECAY_SCOPES}, got {config.weight_decay_scope!r}")
    resolve_eval_mode(config.kind, config.eval_mode)
    if config.state_carry and config.kind == "dt":
        raise ValueError("state_carry needs a recurrent model: 'dt' trains on independent K-step windows and has "
                         "no state to carry across segments; use a drwkv kind")


# --- start-up validation shared by the single-task and lifelong configs ---------------------------------
# Every value is checked when the config is made, so a bad one fails in the first second, not after the
# dataset build or the whole training run (a NaN target return used to surface only in the env).
def check_field_types(config) -> None:
    """Each field holds its annotated type (a JSON config file can hold anything); numbers are finite."""
    hints = typing.get_type_hints(type(config))
    for f in dataclasses.fields(config):
        name, value, hint = f.name, getattr(config, f.name), hints[f.name]
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None and type(None) in typing.get_args(hint):
            continue
        if typing.get_origin(hint) is tuple:
            item = args[0] if args else float
            if not isinstance(value, (tuple, list)):
                raise ValueError(f"{name} must be a list of {item.__name__}s, got {value!r}")
            for entry in value:
                _check_scalar(f"{name} entry", entry, item)
        else:
            _check_scalar(name, value, args[0] if args else hint)


def _check_scalar(name: str, value: Any, kind: type) -> None:
    if kind is bool:
        ok = isinstance(value, bool)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if ok and not math.isfinite(value):
            raise ValueError(f"{name} must be a finite number, got {value}")
    else:
        ok = isinstance(value, kind)
    if not ok:
        raise ValueError(f"{name} must be {'a' if kind is not int else 'an'} {kind.__name__}, got {value!r}")


def check_at_least(config, minimum: int | float, *names: str) -> None:
    for name in names:
        if getattr(config, name) < minimum:
            raise ValueError(f"{name} must be >= {minimum}, got {getattr(config, name)}")


def check_learning_settings(config) -> None:
    """Model sizes (by building the model's own config), optimiser, evaluation and run settings."""
    from drwkv.models.config import ModelConfig

    if config.kind not in KINDS:
        raise ValueError(f"unknown model kind {config.kind!r}; choose one of {', '.join(KINDS)}")
    check_at_least(config, 1, "embed_dim", "n_layers", "n_heads", "head_size", "context_len", "max_ep_len",
                   "batch_size", "eval_episodes", "dataset_episodes")
    check_at_least(config, 0, "warmup_steps", "weight_decay", "seed", "eval_seed", "num_threads")
    if config.dataset_steps is not None and config.dataset_steps < 1:
        raise ValueError(f"dataset_steps must be >= 1 (or unset for D4RL's size), got {config.dataset_steps}")
    ModelConfig(config.kind, 1, 1, **model_kwargs(config))  # divisibility of heads, dropout range
    if config.learning_rate <= 0 or config.reward_scale <= 0 or config.grad_clip <= 0:
        raise ValueError("learning_rate, reward_scale and grad_clip must be > 0, got "
                         f"{config.learning_rate}, {config.reward_scale}, {config.grad_clip}")
    if len(config.betas) != 2 or not all(0.0 <= b < 1.0 for b in config.betas):
        raise ValueError(f"betas must be two numbers in [0, 1), got {config.betas}")
    check_dclaw_eval_noise(config.dclaw_eval_noise)
    check_precision(config.precision)


@dataclass
class TrainConfig:
    # --- data ----------------------------------------------------------------------------------------
    dataset: str = "dclaw-T0-expert"  # a dataset name (built into the cache if missing) or a local file/folder
    dataset_episodes: int = 300  # episodes per built D'Claw dataset when it has to be built
    dataset_steps: int | None = None  # transitions per built locomotion dataset (None: D4RL's size)
    cache_dir: str | None = None  # default: $DRWKV_CACHE or ~/.cache/drwkv
    env_id: str | None = None  # the environment of a dataset file/folder that names none (or another one)
    # --- model ---------------------------------------------------------------------------------------
    # The defaults are the embedded quick run (a small model that learns a valve in a minute or two on
    # 2 cores); the corl and paper presets restore the published sizes.
    kind: str = "drwkv6"
    embed_dim: int = 64
    n_layers: int = 2
    n_heads: int = 1  # DT attention heads
    head_size: int = 32  # RWKV v5/v6 head size
    dropout: float = 0.1  # embedding dropout, and DT's attention and residual dropout (CORL)
    rwkv_dropout: float | None = None  # the RWKV blocks' residual branches; None = dropout
    ffn_ratio: float | None = None  # RWKV channel-mix hidden / C; None = 4 (v4), 3.5 (v5, v6; RWKV-LM)
    context_len: int = 20  # K: steps per training segment (3K tokens)
    max_ep_len: int = 1000  # rows of the timestep embedding
    init: str = "rwkv-lm"  # RWKV weight init: "rwkv-lm" or "published" (the published Decision-RWKV code's)
    # --- optimisation --------------------------------------------------------------------------------
    updates: int = 1000
    batch_size: int = 64
    learning_rate: float = 8e-4
    weight_decay: float = 1e-4
    weight_decay_scope: str = "matrices"  # "matrices" (RWKV-LM's rule, see weight_decay_groups) or "all" (CORL)
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = 100  # linear learning-rate warmup, then constant (CORL)
    grad_clip: float = 0.25
    precision: str = "fp32"  # "bf16": forward under CPU autocast (drwkv.mixed_precision); fast with AMX/AVX512-BF16
    loss_normalization: str = "real-steps"  # the action MSE's mean: over "real-steps", or "all-slots" (CORL)
    # Truncated BPTT (DRWKV only): each batch row walks its own episode in consecutive segments, starting
    # each from the previous segment's detached final state (drwkv.training.segments.EpisodeLanes).
    state_carry: bool = False
    reward_scale: float = 0.01  # return-to-go is multiplied by this before it enters the model
    normalize_states: bool = True  # by the dataset's mean and std (+1e-6)
    # --- evaluation ----------------------------------------------------------------------------------
    target_returns: tuple[float, ...] = ()  # () = the best episode return in the dataset
    eval_every: int = 250  # updates between evaluations (0: only at the end)
    eval_at: tuple[int, ...] = ()  # further updates after which to evaluate
    eval_episodes: int = 20
    eval_mode: str | None = None  # "recurrent" or "window" (EVAL_MODES); None: window for dt, recurrent for drwkv
    eval_seed: int = 1_000_000  # evaluation episode i resets with eval_seed + i (disjoint from data seeds)
    dclaw_eval_noise: float = DCLAW_EVAL_NOISE  # radians of finger reset noise at D'Claw evaluation (0: none)
    # --- run -----------------------------------------------------------------------------------------
    seed: int = 0
    out: str | None = None  # run directory; default runs/<dataset>/<kind>/seed<seed>
    checkpoint_every: int = 250
    log_every: int = 25
    num_threads: int = 0  # torch intra-op threads; 0 keeps torch's default
    tensorboard: bool = True
    progress: bool = True

    def __post_init__(self):
        check_field_types(self)
        self.betas = tuple(float(b) for b in self.betas)
        self.target_returns = tuple(float(r) for r in self.target_returns)
        self.eval_at = tuple(self.eval_at)
        if not self.dataset:
            raise ValueError("dataset must name a dataset, a D4RL file or a Minari folder")
        check_at_least(self, 1, "updates", "checkpoint_every", "log_every")
        check_at_least(self, 0, "eval_every")
        check_learning_settings(self)
        check_recipe(self)
        late = [s for s in self.eval_at if not 1 <= s <= self.updates]
        if late:
            raise ValueError(f"eval_at steps must be in [1, updates={self.updates}], got {late}")

    def evaluates_at(self, step: int) -> bool:
        """Whether the run evaluates after ``step`` updates (it always does after the last)."""
        return step == self.updates or step in self.eval_at or bool(self.eval_every and step % self.eval_every == 0)

    def run_dir(self) -> Path:
        if self.out:
            return Path(self.out)
        return Path("runs") / Path(self.dataset).name / self.kind / f"seed{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# The settings a run passes on to drwkv.models.make_model (shared by TrainConfig and LifelongConfig).
MODEL_FIELDS = ("embed_dim", "n_layers", "n_heads", "head_size", "dropout", "rwkv_dropout", "ffn_ratio",
                "context_len", "max_ep_len", "init")


def model_kwargs(config) -> dict[str, Any]:
    """Keyword arguments for ``drwkv.models.make_model`` from a run config (fields it lacks keep the
    model's defaults)."""
    return {name: getattr(config, name) for name in MODEL_FIELDS if hasattr(config, name)}


# Presets: named bundles of overrides. "quick" is the embedded default of `python -m drwkv.train`.
PRESETS: dict[str, dict[str, Any]] = {
    "quick": {},
    # CORL's configs/offline/dt/hopper/medium_v2.yaml, field for field (the comment names CORL's field):
    # attention/embedding/residual_dropout (DT's dropout), embedding_dim, num_layers, num_heads, seq_len,
    # episode_len, max_action (1, our default), batch_size, learning_rate, betas, weight_decay (on every
    # parameter: CORL's AdamW gets model.parameters()), clip_grad, warmup_steps, update_steps, eval_every,
    # eval_episodes, eval_seed, train_seed, reward_scale, target_returns, env_name, and dt.py's loss (the
    # mean over every slot, padding included). The docs' fidelity table lists what still differs.
    "corl": dict(kind="dt", dataset="hopper-medium", dropout=0.1, embed_dim=128, n_layers=3,
                 n_heads=1, head_size=64, context_len=20, max_ep_len=1000, batch_size=4096, learning_rate=8e-4,
                 betas=(0.9, 0.999), weight_decay=1e-4, weight_decay_scope="all", grad_clip=0.25,
                 warmup_steps=10_000, updates=100_000, eval_every=5_000, eval_episodes=100, eval_seed=42, seed=10,
                 reward_scale=0.001, target_returns=(3_600.0, 1_800.0), loss_normalization="all-slots"),
    # The published Decision-RWKV code's D4RL recipe: CORL's DT script at 10k updates, batch 64, 12 layers,
    # target 12000 for every environment, lr 1e-4, no residual dropout in the RWKV blocks, a 4C channel
    # mix for every version, CORL's loss and optimiser, and evaluation by re-running the last 20 steps.
    "paper": dict(embed_dim=128, n_layers=12, n_heads=1, head_size=64, dropout=0.1, rwkv_dropout=0.0,
                  ffn_ratio=4.0, context_len=20, max_ep_len=1000, batch_size=64, learning_rate=1e-4,
                  weight_decay=1e-4, weight_decay_scope="all", warmup_steps=1_000, grad_clip=0.25,
                  loss_normalization="all-slots", updates=10_000, eval_every=1_000, eval_episodes=10,
                  eval_mode="window", reward_scale=0.001, target_returns=(12_000.0,), init="published"),
}

# CORL's evaluation targets for the D4RL locomotion tasks (used when a locomotion dataset is chosen
# and no target is given).
CORL_TARGET_RETURNS = {"halfcheetah": (12_000.0, 6_000.0), "hopper": (3_600.0, 1_800.0),
                       "walker2d": (5_000.0, 2_500.0)}


def _add_field(parser: argparse.ArgumentParser, name: str, hint: Any) -> None:
    flag = "--" + name.replace("_", "-")
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is bool:
        # --x / --no-x (a value such as `--x false` is an error, not silently truthy text)
        parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS)
    elif origin is tuple:
        item = args[0] if args else float
        parser.add_argument(flag, type=item, nargs="*", default=argparse.SUPPRESS)
    else:
        base = next((a for a in args if a is not type(None)), hint) if args else hint
        parser.add_argument(flag, type=base, default=argparse.SUPPRESS)


def build_parser(description: str, config_cls: type = TrainConfig,
                 presets: dict[str, dict[str, Any]] | None = None) -> argparse.ArgumentParser:
    """A flag per dataclass field (``--field-name``), plus ``--preset`` and ``--config FILE.json``."""
    presets = PRESETS if presets is None else presets
    parser = argparse.ArgumentParser(description=description,
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--preset", choices=sorted(presets), default=next(iter(presets)),
                        help="named settings applied before --config and the flags")
    parser.add_argument("--config", type=Path, help=f"JSON file of {config_cls.__name__} fields")
    hints = typing.get_type_hints(config_cls)
    for f in dataclasses.fields(config_cls):
        _add_field(parser, f.name, hints[f.name])
    return parser


def load_config_file(path: Path, config_cls: type = TrainConfig) -> dict[str, Any]:
    try:
        values = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"config file {path} does not exist") from None
    except json.JSONDecodeError as error:
        raise ValueError(f"config file {path} is not valid JSON: {error}") from None
    if not isinstance(values, dict):
        raise ValueError(f"config file {path} must hold a JSON object of {config_cls.__name__} fields")
    known = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"config file {path}: unknown settings {unknown}; known: {sorted(known)}")
    return values


def config_from_args(argv: list[str] | None = None, description: str = "", config_cls: type = TrainConfig,
                     presets: dict[str, dict[str, Any]] | None = None):
    """Defaults < preset < config file < flags."""
    presets = PRESETS if presets is None else presets
    args = vars(build_parser(description, config_cls, presets).parse_args(argv))
    values: dict[str, Any] = dict(presets[args.pop("preset")])
    config_file = args.pop("config", None)
    if config_file is not None:
        values.update(load_config_file(config_file, config_cls))
    values.update(args)
    return config_cls(**values)
