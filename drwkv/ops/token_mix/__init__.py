"""The token-shift mix: the op (``op``) and its definition in plain torch ops (``reference``)."""
from drwkv.ops.token_mix.op import token_mix, token_shift

__all__ = ["token_mix", "token_shift"]
