"""The configuration of a decision model: its architecture (the part a run sets), and the full config saved
with the weights, one dataclass shared by every kind."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

KINDS = ("dt", "drwkv4", "drwkv5", "drwkv6", "drwkv7")
WKV_IMPLS = ("ops", "reference")
# How the RWKV blocks' weights start: "rwkv-lm" (RWKV-LM's layer-dependent ratios, drwkv.models.rwkv) or
# "published" (the published Decision-RWKV code's: see docs/training.md's fidelity table).
INITS = ("rwkv-lm", "published")


@dataclass
class ArchitectureConfig:
    """Model: the architecture a run chooses.

    A part of every run config, and the base of ``ModelConfig``. Every field but ``kind`` is a keyword of
    ``drwkv.models.make_model`` (``model_settings()``). Fields a kind does not use are ignored by it
    (``n_heads`` is DT's, ``head_size`` RWKV's). Defaults follow CORL's Decision Transformer.
    """

    kind: str = "drwkv6"  # the model: dt (Decision Transformer), drwkv4, drwkv5, drwkv6 or drwkv7 (Decision-RWKV)
    embed_dim: int = 128  # C: the width of every token and block
    n_layers: int = 3  # blocks (attention or RWKV layers)
    n_heads: int = 1  # DT attention heads
    head_size: int = 64  # RWKV v5/v6: channels per WKV head, H = embed_dim // head_size
    dropout: float = 0.1  # embedding dropout, and DT's attention and residual dropout (CORL)
    # Dropout on the RWKV blocks' residual branches; None = ``dropout`` (CORL's 0.1). The published
    # Decision-RWKV code and RWKV-LM use none (the paper preset sets 0). DT's blocks use ``dropout``.
    rwkv_dropout: float | None = None
    # RWKV channel-mix hidden size as a multiple of C; None = 4 (v4) or RWKV-LM's 3.5 rounded down to 32
    # (v5, v6). The published Decision-RWKV code used 4 for every version (the paper preset).
    ffn_ratio: float | None = None
    context_len: int = 20  # K: steps per training segment (3K tokens)
    max_ep_len: int = 1000  # rows of the timestep embedding; later timesteps use the last row
    init: str = "rwkv-lm"  # RWKV weight init: rwkv-lm, or published (the published Decision-RWKV code's)

    def model_settings(self) -> dict:
        """The keyword arguments of ``make_model`` (every field but ``kind``)."""
        return {f.name: getattr(self, f.name) for f in fields(ArchitectureConfig) if f.name != "kind"}


@dataclass
class ModelConfig(ArchitectureConfig):
    """Everything needed to rebuild a model: its architecture, its data's sizes and the internals no run
    sets. Saved with the weights, so ``load_model`` needs no per-kind logic."""

    state_dim: int = field(kw_only=True)  # observation size
    act_dim: int = field(kw_only=True)  # action size
    max_action: float = 1.0  # the tanh head's output is scaled by this
    ffn_dim: int | None = None  # channel-mix hidden size; None = ffn_ratio * C
    mix_lora_rank: int = 32  # v6: rank of the data-dependent token shift
    decay_lora_rank: int = 64  # v6: rank of the data-dependent decay
    wkv_impl: str = "ops"  # "ops" (C++ kernels) or "reference" (per-token PyTorch loops, slow)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        for name in ("state_dim", "act_dim", "embed_dim", "n_layers", "max_ep_len", "context_len"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        for name in ("dropout", "rwkv_dropout"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= value < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {value}")
        if self.ffn_ratio is not None and not self.ffn_ratio > 0:
            raise ValueError(f"ffn_ratio must be > 0, got {self.ffn_ratio}")
        if self.ffn_dim is not None and (not isinstance(self.ffn_dim, int) or self.ffn_dim < 1):
            raise ValueError(f"ffn_dim must be a positive int, got {self.ffn_dim!r}")
        if self.init not in INITS:
            raise ValueError(f"init must be one of {INITS}, got {self.init!r}")
        if self.wkv_impl not in WKV_IMPLS:
            raise ValueError(f"wkv_impl must be one of {WKV_IMPLS}, got {self.wkv_impl!r}")
        if self.kind == "dt" and self.embed_dim % self.n_heads:
            raise ValueError(f"embed_dim ({self.embed_dim}) must be divisible by n_heads ({self.n_heads})")
        if self.kind in ("drwkv5", "drwkv6", "drwkv7") and self.embed_dim % self.head_size:
            raise ValueError(
                f"embed_dim ({self.embed_dim}) must be divisible by head_size ({self.head_size}) for {self.kind}"
            )

    @property
    def n_wkv_heads(self) -> int:
        return self.embed_dim // self.head_size

    @property
    def rwkv_residual_dropout(self) -> float:
        """The residual-branch dropout of an RWKV block."""
        return self.dropout if self.rwkv_dropout is None else self.rwkv_dropout

    @property
    def channel_mix_dim(self) -> int:
        if self.ffn_dim is not None:
            return self.ffn_dim
        if self.ffn_ratio is not None:
            return max(1, int(self.embed_dim * self.ffn_ratio))
        if self.kind in ("drwkv4", "drwkv7"):  # RWKV-LM v4 and x070: 4C
            return 4 * self.embed_dim
        return max(32, int(self.embed_dim * 3.5) // 32 * 32)  # RWKV-LM v5/v6: 3.5C rounded down to 32

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown model config keys: {sorted(unknown)}")
        return cls(**d)
