"""The typed configuration of a run: its parts, the single-task ``TrainConfig`` and its presets.

A run config is composed of parts by dataclass inheritance, each part declared once:

- ``DataConfig``: how named datasets are built;
- ``ArchitectureConfig`` (drwkv.models.config, also the base of the model's own ``ModelConfig``): the model;
- ``OptimConfig``: batches, optimiser and loss;
- ``EvalConfig``: rollout evaluation;
- ``RunConfig``: seed, run directory, threads and progress.

``SharedConfig`` is all of them; ``TrainConfig`` and ``LifelongConfig`` (drwkv.lifelong) add only their own
fields. Inheritance keeps ``dataclasses.asdict`` flat, one key per field, so the config.json of a run, the
config in a lifelong checkpoint and a sweep.json compare key by key whichever version wrote them. Where a
command's defaults differ from a part's, the command's ``@with_defaults(...)`` table says so; the field
itself is still declared once, in its part.

A run's settings come, later overriding earlier, from: the defaults, a named preset (``--preset``), a JSON
config file (``--config``) and flags (``--updates 500``; drwkv.flags). The resolved config is written to the
run directory, so a run is fully described by its ``config.json``.
"""
from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drwkv.flags import parse_config
from drwkv.mixed_precision import check_precision
from drwkv.models.config import KINDS, ArchitectureConfig, ModelConfig
from drwkv.models.decision import WEIGHT_DECAY_SCOPES
from drwkv.training.segments import SEGMENT_STARTS

# Evaluation reset noise on the D'Claw fingers (drwkv_envs.dclaw's reset_noise_scale, which allows 0-0.5 rad):
# the fixed task is deterministic, so without it a success "rate" is 0 or 1.
DCLAW_EVAL_NOISE = 0.1
LOSS_NORMALIZATIONS = ("real-steps", "all-slots")


def with_defaults(**defaults: Any):
    """Makes the dataclass ``cls`` with other defaults for some of the fields it inherits from its parts:
    the command's defaults table. The field stays declared once, with its type and comment, in its part."""
    def make(cls: type) -> type:
        inherited: dict[str, dataclasses.Field] = {}
        for base in reversed(cls.__mro__[1:]):
            inherited.update(getattr(base, "__dataclass_fields__", {}))
        own = dict(cls.__dict__.get("__annotations__", {}))
        for name, value in defaults.items():
            if name not in inherited:
                raise TypeError(f"{cls.__name__}: {name!r} is not a field of its parts")
            if name in own:
                raise TypeError(f"{cls.__name__}: {name!r} is its own field; give its default there")
            setattr(cls, name, value)
        # An inherited field named again in a subclass keeps its place in the field order.
        cls.__annotations__ = {**{name: inherited[name].type for name in defaults}, **own}
        cls.command_defaults = dict(defaults)
        return dataclass(cls)

    return make


# --- start-up validation -------------------------------------------------------------------------------
# Every value is checked when the config is made, so a bad one fails in the first second, not after the
# dataset build or the whole training run.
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


def as_tuples(config) -> None:
    """Tuple fields given as lists (JSON) become tuples; the items of a float tuple become floats."""
    hints = typing.get_type_hints(type(config))
    for f in dataclasses.fields(config):
        if typing.get_origin(hints[f.name]) is tuple:
            floats = float in typing.get_args(hints[f.name])
            setattr(config, f.name, tuple(float(v) if floats else v for v in getattr(config, f.name)))


def check_at_least(config, minimum: int | float, *names: str) -> None:
    for name in names:
        if getattr(config, name) < minimum:
            raise ValueError(f"{name} must be >= {minimum}, got {getattr(config, name)}")


def check_dclaw_eval_noise(value: float) -> None:
    if not 0.0 <= value <= 0.5:
        raise ValueError(f"dclaw_eval_noise must be in [0, 0.5] radians, got {value}")


def check_architecture(config: ArchitectureConfig) -> None:
    """The sizes, and what the model's own config checks (divisibility of heads, dropout range, init)."""
    if config.kind not in KINDS:
        raise ValueError(f"unknown model kind {config.kind!r}; choose one of {', '.join(KINDS)}")
    check_at_least(config, 1, "embed_dim", "n_layers", "n_heads", "head_size", "context_len", "max_ep_len")
    ModelConfig(kind=config.kind, state_dim=1, act_dim=1, **config.model_settings())


# --- the parts ---------------------------------------------------------------------------------------
@dataclass
class DataConfig:
    """Data: how a named dataset is built into the cache when a run needs it."""

    dataset_episodes: int = 300  # episodes per D'Claw dataset built for the run (a cached one is used as it is)
    dataset_steps: int | None = None  # transitions per built locomotion dataset (None: D4RL's size)
    cache_dir: str | None = None  # the dataset cache; default: $DRWKV_CACHE, else ~/.cache/drwkv

    def check_data(self) -> None:
        check_at_least(self, 1, "dataset_episodes")
        if self.dataset_steps is not None and self.dataset_steps < 1:
            raise ValueError(f"dataset_steps must be >= 1 (or unset for D4RL's size), got {self.dataset_steps}")


@dataclass
class OptimConfig:
    """Optimisation: batches, AdamW with a warmup, the loss."""

    batch_size: int = 64  # segments per update
    learning_rate: float = 8e-4  # AdamW's learning rate after the warmup
    weight_decay: float = 1e-4  # AdamW's decoupled weight decay
    weight_decay_scope: str = "matrices"  # "matrices" (RWKV-LM's rule, see weight_decay_groups) or "all" (CORL)
    betas: tuple[float, float] = (0.9, 0.999)  # AdamW's moment decays
    warmup_steps: int = 100  # linear learning-rate warmup, then constant (CORL)
    grad_clip: float = 0.25  # the gradient norm is clipped to this
    precision: str = "fp32"  # "bf16": forward under CPU autocast (drwkv.mixed_precision); fast with AMX/AVX512-BF16
    loss_normalization: str = "real-steps"  # the action MSE's mean: over "real-steps", or "all-slots" (CORL)
    # Truncated BPTT (DRWKV, single-task runs only): each batch row walks its own episode in consecutive
    # segments, starting each from the previous segment's detached final state (segments.EpisodeLanes).
    state_carry: bool = False
    # Where a training segment starts: "uniform" (any step of its episode, in proportion to length: CORL's
    # sampler) or "episode" (step 0 of a uniformly drawn episode; with K >= the episode's length every row
    # is the whole episode, the batches state_carry's lanes give a recurrent model).
    segment_starts: str = "uniform"
    reward_scale: float = 0.01  # return-to-go is multiplied by this before it enters the model

    def check_optim(self) -> None:
        check_at_least(self, 1, "batch_size")
        check_at_least(self, 0, "warmup_steps", "weight_decay")
        if self.learning_rate <= 0 or self.reward_scale <= 0 or self.grad_clip <= 0:
            raise ValueError("learning_rate, reward_scale and grad_clip must be > 0, got "
                             f"{self.learning_rate}, {self.reward_scale}, {self.grad_clip}")
        if len(self.betas) != 2 or not all(0.0 <= b < 1.0 for b in self.betas):
            raise ValueError(f"betas must be two numbers in [0, 1), got {self.betas}")
        check_precision(self.precision)
        if self.loss_normalization not in LOSS_NORMALIZATIONS:
            raise ValueError(f"loss_normalization must be one of {LOSS_NORMALIZATIONS}, got {self.loss_normalization!r}")
        if self.segment_starts not in SEGMENT_STARTS:
            raise ValueError(f"segment_starts must be one of {SEGMENT_STARTS}, got {self.segment_starts!r}")
        if self.state_carry and self.segment_starts != "uniform":
            raise ValueError("segment_starts applies to independent segments; state_carry's lanes already walk "
                             "whole episodes from step 0 (leave segment_starts at 'uniform')")
        if self.weight_decay_scope not in WEIGHT_DECAY_SCOPES:
            raise ValueError(f"weight_decay_scope must be one of {WEIGHT_DECAY_SCOPES}, got {self.weight_decay_scope!r}")


@dataclass
class EvalConfig:
    """Evaluation: seeded rollouts of the model in its dataset's environment."""

    eval_episodes: int = 20  # episodes per evaluation (per task for lifelong runs)
    eval_mode: str | None = None  # "recurrent" or "window"; None: window for dt, recurrent for drwkv
    eval_seed: int = 1_000_000  # evaluation episode i resets with eval_seed + i (disjoint from data seeds)
    dclaw_eval_noise: float = DCLAW_EVAL_NOISE  # radians of D'Claw finger reset noise at evaluation (0: exact task)

    def check_eval(self) -> None:
        from drwkv.training.evaluation import resolve_eval_mode

        check_at_least(self, 1, "eval_episodes")
        check_at_least(self, 0, "eval_seed")
        check_dclaw_eval_noise(self.dclaw_eval_noise)
        resolve_eval_mode(self.kind, self.eval_mode)


@dataclass
class RunConfig:
    """Run: the seed, the run directory, and how a session runs (threads, progress)."""

    seed: int = 0  # seeds the model's initialisation, the batches and the replay draws
    # The run directory; default: runs/<dataset>/<kind>/seed<seed> (drwkv.train) or
    # runs/lifelong/<kind>-<method>/seed<seed> (drwkv.lifelong), under the current directory.
    out: str | None = None
    num_threads: int = 0  # torch intra-op threads; 0 keeps torch's default (one per core)
    progress: bool = True  # progress bars on stderr
    tensorboard: bool = True  # TensorBoard event files in <out>/tensorboard (lifelong: per-task scalars)

    def check_run(self) -> None:
        check_at_least(self, 0, "seed", "num_threads")
        if self.out is not None and not self.out.strip():
            raise ValueError("out must name a directory, got an empty string (leave --out out for the default)")

    def default_output_dir(self) -> Path:
        raise NotImplementedError

    def output_dir(self) -> Path:
        """The directory the run writes: ``out``, else the command's default."""
        return Path(self.out) if self.out else self.default_output_dir()


# The bases are listed from the last part to the first, so the fields come as data, model, optimisation,
# evaluation, run.
@dataclass
class SharedConfig(RunConfig, EvalConfig, OptimConfig, ArchitectureConfig, DataConfig):
    """The settings every run command has: every part."""

    def check_shared(self) -> None:
        """Types first (a JSON file can hold anything), then each part's values."""
        check_field_types(self)
        as_tuples(self)
        self.check_data()
        check_architecture(self)
        self.check_optim()
        self.check_eval()
        self.check_run()
        if self.state_carry and self.kind == "dt":
            raise ValueError("state_carry needs a recurrent model: 'dt' trains on independent K-step windows and "
                             "has no state to carry across segments; use a drwkv kind")


# The quick run's model: small enough to learn a valve in a minute or two on 2 cores (the corl and paper
# presets restore the published sizes).
@with_defaults(embed_dim=64, n_layers=2, head_size=32)
class TrainConfig(SharedConfig):
    """drwkv.train: one model trained offline on one dataset, evaluated in the dataset's environment."""

    dataset: str = "dclaw-T0-expert"  # a dataset name (built into the cache if missing) or a local file/folder
    env_id: str | None = None  # the environment of a dataset file/folder that names none (or another one)
    updates: int = 1000  # optimiser updates of the run (a larger value continues a finished run)
    normalize_states: bool = True  # normalise the states by the dataset's mean and std (+1e-6)
    target_returns: tuple[float, ...] = ()  # returns to condition on at evaluation; empty: the dataset's best
    eval_every: int = 250  # updates between evaluations (0: only at the end)
    eval_at: tuple[int, ...] = ()  # further updates after which to evaluate
    # Further evaluation modes ("window", "recurrent") run at every evaluation beside eval_mode, the headline;
    # their rows go to eval_other_modes.csv and summary.json's per_mode.
    other_eval_modes: tuple[str, ...] = ()
    checkpoint_every: int = 250  # updates between checkpoints (a signal also writes one)
    log_every: int = 25  # updates between rows of metrics.csv

    def __post_init__(self):
        self.check_shared()
        if not self.dataset:
            raise ValueError("dataset must name a dataset, a D4RL file or a Minari folder")
        check_at_least(self, 1, "updates", "checkpoint_every", "log_every")
        check_at_least(self, 0, "eval_every")
        from drwkv.training.evaluation import EVAL_MODES

        unknown = [m for m in self.other_eval_modes if m not in EVAL_MODES]
        if unknown:
            raise ValueError(f"other_eval_modes must be among {EVAL_MODES}, got {unknown}")
        if self.kind == "dt" and "recurrent" in self.other_eval_modes:
            raise ValueError("other_eval_modes: 'dt' has no recurrent mode (it re-runs its K-step window)")
        late = [s for s in self.eval_at if not 1 <= s <= self.updates]
        if late:
            raise ValueError(f"eval_at steps must be in [1, updates={self.updates}], got {late}")

    def evaluates_at(self, step: int) -> bool:
        """Whether the run evaluates after ``step`` updates (it always does after the last)."""
        return step == self.updates or step in self.eval_at or bool(self.eval_every and step % self.eval_every == 0)

    def default_output_dir(self) -> Path:
        return Path("runs") / Path(self.dataset).name / self.kind / f"seed{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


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


def config_from_args(argv: list[str] | None = None, description: str = "", config_cls: type = TrainConfig,
                     presets: dict[str, dict[str, Any]] | None = None):
    """The ``drwkv.train`` config of ``argv`` (another command's with ``config_cls`` and its ``presets``)."""
    return parse_config(config_cls, PRESETS if presets is None else presets, argv, description)
