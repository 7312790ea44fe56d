"""The GroupNorm + SiLU gate: the op (``op``) and its definition in plain torch ops (``reference``)."""
from drwkv.ops.norm_gate.op import group_norm_gate

__all__ = ["group_norm_gate"]
