"""WKV7 (RWKV-7's generalised delta rule): the op (``op``) and its per-token definition (``reference``)."""
from drwkv.ops.wkv7.op import wkv7

__all__ = ["wkv7"]
